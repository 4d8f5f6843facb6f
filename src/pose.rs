//! World-to-camera rigid poses: `x_cam = R·X_world + t`, camera centre `C = −Rᵀt`.
//!
//! Quaternions are Hamilton `(w, x, y, z)`. All geometry is f64.

use crate::error::{Error, Result};
use nalgebra::{Matrix3, Matrix4, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// A world-to-camera rigid transform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    /// Rotation world → camera.
    pub q: UnitQuaternion<f64>,
    /// Translation: the world origin in camera coordinates.
    pub t: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Pose::identity()
    }
}

impl Pose {
    /// The identity pose (camera at the world origin looking along +Z world).
    pub fn identity() -> Self {
        Pose { q: UnitQuaternion::identity(), t: Vector3::zeros() }
    }

    /// From a unit quaternion and translation.
    pub fn new(q: UnitQuaternion<f64>, t: Vector3<f64>) -> Self {
        Pose { q, t }
    }

    /// From `(w, x, y, z)` and `t`; the quaternion is normalised. A zero or non-finite
    /// quaternion, or a non-finite translation, is an error.
    pub fn from_wxyz(q: [f64; 4], t: [f64; 3]) -> Result<Self> {
        crate::error::ensure_finite("quaternion", &q)?;
        crate::error::ensure_finite("translation", &t)?;
        // Scaled by the largest component first: squaring finite components as large as 1e200
        // would overflow the norm to infinity and normalise to a zero quaternion.
        let m = q.iter().fold(0f64, |a, v| a.max(v.abs()));
        if !(m > 1e-12) {
            return Err(Error::invalid(format!("zero quaternion {q:?}")));
        }
        let s = q.map(|v| v / m);
        let n = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + s[3] * s[3]).sqrt();
        let quat = Quaternion::new(s[0] / n, s[1] / n, s[2] / n, s[3] / n);
        Ok(Pose { q: UnitQuaternion::new_unchecked(quat), t: Vector3::from(t) })
    }

    /// The quaternion as `(w, x, y, z)` with `w ≥ 0` (the canonical sign used in files).
    pub fn wxyz(&self) -> [f64; 4] {
        let q = self.q.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }

    /// From a rotation matrix (re-orthonormalised) and translation.
    pub fn from_rt(r: &Matrix3<f64>, t: &Vector3<f64>) -> Result<Self> {
        crate::error::ensure_finite("rotation", r.as_slice())?;
        crate::error::ensure_finite("translation", t.as_slice())?;
        let rot = Rotation3::from_matrix_eps(r, 1e-12, 100, Rotation3::identity());
        Ok(Pose { q: UnitQuaternion::from_rotation_matrix(&rot), t: *t })
    }

    /// From the camera centre in world coordinates and the world → camera rotation.
    pub fn from_center(r_cw: &UnitQuaternion<f64>, center: &Vector3<f64>) -> Self {
        Pose { q: *r_cw, t: -(r_cw * center) }
    }

    /// The world → camera rotation matrix R.
    pub fn rotation(&self) -> Matrix3<f64> {
        self.q.to_rotation_matrix().into_inner()
    }

    /// The camera centre in world coordinates, `C = −Rᵀt`.
    pub fn center(&self) -> Vector3<f64> {
        -(self.q.inverse() * self.t)
    }

    /// The camera's viewing direction (+z of the camera) in world coordinates.
    pub fn forward(&self) -> Vector3<f64> {
        self.q.inverse() * Vector3::z()
    }

    /// Maps a world point into camera coordinates.
    #[inline]
    pub fn transform(&self, x_world: &Vector3<f64>) -> Vector3<f64> {
        self.q * x_world + self.t
    }

    /// The inverse transform (camera-to-world as a `Pose`-shaped value).
    pub fn inverse(&self) -> Pose {
        let qi = self.q.inverse();
        Pose { q: qi, t: -(qi * self.t) }
    }

    /// Composition `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose { q: self.q * other.q, t: self.q * other.t + self.t }
    }

    /// OpenCV `rvec` (axis × angle, radians) of R.
    pub fn rvec(&self) -> Vector3<f64> {
        self.q.scaled_axis()
    }

    /// From OpenCV `rvec`/`tvec` (the same world-to-camera convention as `cv::solvePnP`).
    pub fn from_rvec_tvec(rvec: &Vector3<f64>, tvec: &Vector3<f64>) -> Result<Self> {
        crate::error::ensure_finite("rvec", rvec.as_slice())?;
        crate::error::ensure_finite("tvec", tvec.as_slice())?;
        Ok(Pose { q: UnitQuaternion::from_scaled_axis(*rvec), t: *tvec })
    }

    /// The 4×4 world-to-camera matrix.
    pub fn matrix(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.t);
        m
    }

    /// Interpolates between two poses: slerp of the rotation, linear in the camera centre.
    /// `s = 0` gives `self`, `s = 1` gives `other`.
    pub fn interpolate(&self, other: &Pose, s: f64) -> Pose {
        let q = self.q.slerp(&other.q, s);
        let c = self.center() * (1.0 - s) + other.center() * s;
        Pose::from_center(&q, &c)
    }

    /// Rotation error in degrees between two poses (the evaluation metric).
    pub fn angle_deg_to(&self, other: &Pose) -> f64 {
        self.q.angle_to(&other.q).to_degrees()
    }

    /// Camera-centre distance in metres between two poses (the evaluation metric).
    pub fn center_dist_to(&self, other: &Pose) -> f64 {
        (self.center() - other.center()).norm()
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.q.coords.iter().chain(self.t.iter()).all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn center_and_inverse_round_trip() {
        let p = Pose::from_wxyz([0.9, 0.1, -0.3, 0.2], [1.0, -2.0, 3.0]).unwrap();
        let x = Vector3::new(0.3, 4.0, -1.0);
        let back = p.inverse().transform(&p.transform(&x));
        assert!((back - x).norm() < 1e-12);
        assert!(p.transform(&p.center()).norm() < 1e-12);
        let r = p.rotation();
        assert!(((-r.transpose() * p.t) - p.center()).norm() < 1e-12);
    }

    #[test]
    fn zero_quaternion_is_an_error() {
        assert!(Pose::from_wxyz([0.0; 4], [0.0; 3]).is_err());
        assert!(Pose::from_wxyz([f64::NAN, 0.0, 0.0, 1.0], [0.0; 3]).is_err());
        // finite but huge components (found by fuzzing): normalised, not overflowed to zero
        let p = Pose::from_wxyz([0.0, 2e211, 5.0, 0.1], [0.0; 3]).unwrap();
        assert_eq!(p.wxyz(), [0.0, 1.0, 5.0 / 2e211, 0.1 / 2e211]);
        let p = Pose::from_wxyz([1e300, 1e300, 0.0, 0.0], [0.0; 3]).unwrap();
        assert!((p.wxyz()[0] - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-15);
    }

    #[test]
    fn rvec_matches_rotation_and_wxyz_sign() {
        let p = Pose::from_wxyz([-0.5, 0.5, 0.5, 0.5], [0.0; 3]).unwrap();
        assert!(p.wxyz()[0] >= 0.0);
        let q = Pose::from_rvec_tvec(&p.rvec(), &p.t).unwrap();
        assert!(p.angle_deg_to(&q) < 1e-9);
    }

    #[test]
    fn interpolation_endpoints_and_metrics() {
        let a = Pose::from_wxyz([1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0]).unwrap();
        let b = Pose::from_center(&UnitQuaternion::from_euler_angles(0.0, 0.0, 0.5), &Vector3::new(2.0, 0.0, 0.0));
        let m = a.interpolate(&b, 0.5);
        assert!((m.center() - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((a.angle_deg_to(&m) - 0.25f64.to_degrees()).abs() < 1e-9);
        assert!((a.center_dist_to(&b) - 2.0).abs() < 1e-12);
    }
}
