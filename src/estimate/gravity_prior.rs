//! A soft gravity (tilt) prior for pose refinement: the maximum a posteriori pose under the
//! reprojection residuals and an IMU's measurement of the camera's tilt.
//!
//! With `u = R·e_z` (world up in camera axes) and `p` the sensor's up direction, the prior adds
//! the residual `r_g = w·(u × p)` — `|u × p| = sin` of the tilt error, zero for any turn about
//! up, so yaw stays free — to the cost `½ Σ ρ(|rᵢ|²) + ½ ρ_g(|r_g|²)`. `w = σ_n / σ_tilt` puts it in
//! the units of one normalised image residual of spread `σ_n`. `ρ_g` is Huber at
//! [`HUBER_SIGMAS`]·σ_n: quadratic for tilt errors within 2σ, linear beyond, so a sensor's bad
//! reading (a phone accelerating) or a σ stated too small pulls with at most the force of a 2σ
//! error (town priors with 3° tilt noise under a 1° prior: see README, session 16). Under the left update
//! `R ← exp([ω]ₓ)·R`, `u ← u + ω × u`, so `∂r_g/∂ω = w·(−(p·u)·I + u·pᵀ)` and `∂r_g/∂t = 0`.
//!
//! Why: a view of one facade straight on leaves tilt and height (or tilt and distance) nearly
//! interchangeable, and the refinement then trades them on the blur of the render's texture by
//! degrees and decimetres; the phone's accelerometer knows the tilt to about a degree. Where
//! the image constrains the tilt far better than that (most views) the prior hardly moves the
//! pose.

use super::PoseRt;
use crate::error::{Error, Result};
use nalgebra::{Matrix3, Vector3};

/// Tilt errors beyond this many σ of the prior are weighed linearly (Huber), not quadratically.
pub const HUBER_SIGMAS: f64 = 2.0;

/// The sensor's tilt, as a prior for [`super::refine::refine_pose_with_gravity`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GravityPrior {
    /// World up (+Z) in camera axes as the sensor measured it: `R_prior·e_z` for a prior
    /// rotation `R_prior` (world-to-camera). Need not be unit length; must not be zero.
    pub up_cam: Vector3<f64>,
    /// Standard deviation of the sensor's tilt, in degrees (> 0).
    pub sigma_deg: f64,
    /// Standard deviation of one image coordinate's residual, in pixels (> 0): the prior's
    /// weight against the image. Correlated residuals (one misregistered render) carry less
    /// information than their count says, so a caller that calibrated its covariance by a
    /// factor `k` passes `σ̂·√k`.
    pub pixel_sigma_px: f64,
}

impl GravityPrior {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let n = self.up_cam.norm();
        if !(n.is_finite() && n > 1e-12) {
            return Err(Error::invalid(format!("gravity prior up_cam must be finite and non-zero, got {:?}", self.up_cam)));
        }
        if !(self.sigma_deg.is_finite() && self.sigma_deg > 0.0) {
            return Err(Error::invalid(format!("gravity prior sigma_deg must be positive, got {}", self.sigma_deg)));
        }
        if !(self.pixel_sigma_px.is_finite() && self.pixel_sigma_px > 0.0) {
            return Err(Error::invalid(format!("gravity prior pixel_sigma_px must be positive, got {}", self.pixel_sigma_px)));
        }
        Ok(())
    }

    /// The term in normalised image units for a camera of mean focal length `focal_px`.
    pub(crate) fn term(&self, focal_px: f64) -> TiltTerm {
        let sigma_n = self.pixel_sigma_px / focal_px;
        TiltTerm {
            up: self.up_cam.normalize(),
            weight: sigma_n / self.sigma_deg.to_radians(),
            loss: super::refine::Loss { kind: super::refine::LossKind::Huber, scale: HUBER_SIGMAS * sigma_n },
        }
    }
}

/// The prior as the refinement uses it: unit sensor up `p` and weight `w`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct TiltTerm {
    pub up: Vector3<f64>,
    pub weight: f64,
    /// `ρ_g` on `|r_g|²`.
    pub loss: super::refine::Loss,
}

impl TiltTerm {
    /// `r_g = w·(R·e_z × p)`.
    #[inline]
    pub fn residual(&self, pose: &PoseRt) -> Vector3<f64> {
        let u: Vector3<f64> = pose.r.column(2).into();
        u.cross(&self.up) * self.weight
    }

    /// `∂r_g/∂ω = w·(−(p·u)·I + u·pᵀ)` (the translation block is zero).
    #[inline]
    pub fn jacobian(&self, pose: &PoseRt) -> Matrix3<f64> {
        let u: Vector3<f64> = pose.r.column(2).into();
        (u * self.up.transpose() - Matrix3::identity() * self.up.dot(&u)) * self.weight
    }

    /// The tilt error in degrees (the angle between `R·e_z` and `p`).
    #[cfg(test)]
    pub fn angle_deg(&self, pose: &PoseRt) -> f64 {
        let u: Vector3<f64> = pose.r.column(2).into();
        u.dot(&self.up).clamp(-1.0, 1.0).acos().to_degrees()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn huber() -> crate::estimate::refine::Loss {
        crate::estimate::refine::Loss { kind: crate::estimate::refine::LossKind::Huber, scale: 1.0 }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let pose = PoseRt { r: Rotation3::from_scaled_axis(Vector3::new(1.2, -0.4, 0.3)).into_inner(), t: Vector3::zeros() };
        let term = TiltTerm { up: Vector3::new(0.2, -0.9, 0.3).normalize(), weight: 3.0, loss: huber() };
        let j = term.jacobian(&pose);
        let r0 = term.residual(&pose);
        let h = 1e-7;
        for k in 0..3 {
            let mut w = Vector3::zeros();
            w[k] = h;
            let p = PoseRt { r: Rotation3::from_scaled_axis(w).into_inner() * pose.r, t: pose.t };
            let num = (term.residual(&p) - r0) / h;
            for row in 0..3 {
                assert!((num[row] - j[(row, k)]).abs() < 1e-5, "col {k} row {row}: {} vs {}", num[row], j[(row, k)]);
            }
        }
    }

    #[test]
    fn turning_about_up_leaves_the_residual_unchanged() {
        let pose = PoseRt { r: Rotation3::from_scaled_axis(Vector3::new(1.2, -0.4, 0.3)).into_inner(), t: Vector3::zeros() };
        let up: Vector3<f64> = pose.r.column(2).into();
        let term = TiltTerm { up, weight: 1.0, loss: huber() };
        // A yaw about world up is R ← R·Rz(θ); its camera-frame axis is u itself.
        let turned = PoseRt { r: Rotation3::from_scaled_axis(up * 0.7).into_inner() * pose.r, t: pose.t };
        assert!(term.residual(&turned).norm() < 1e-12 && term.angle_deg(&turned) < 1e-5);
    }

    #[test]
    fn bad_priors_are_errors() {
        let ok = GravityPrior { up_cam: Vector3::new(0.0, -1.0, 0.0), sigma_deg: 1.0, pixel_sigma_px: 2.0 };
        assert!(ok.validate().is_ok());
        assert!(GravityPrior { up_cam: Vector3::zeros(), ..ok }.validate().is_err());
        assert!(GravityPrior { up_cam: Vector3::new(f64::NAN, 0.0, 1.0), ..ok }.validate().is_err());
        assert!(GravityPrior { sigma_deg: 0.0, ..ok }.validate().is_err());
        assert!(GravityPrior { pixel_sigma_px: f64::INFINITY, ..ok }.validate().is_err());
    }
}
