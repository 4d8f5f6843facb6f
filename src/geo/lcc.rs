//! Lambert Conic Conformal on the ellipsoid: EPSG methods 9801 (1SP) and 9802 (2SP), and the
//! general form (two standard parallels, a latitude of origin and a scale factor) that ESRI's
//! `Lambert_Conformal_Conic` and PROJ's `lcc` use; formulas of EPSG Guidance Note 7-2 §3.1.1,
//! written with the isometric latitude ψ (t = e^−ψ) so that no tangent of a half angle is taken.
//!
//! Forward: ρ = a·k₀·F·e^(−nψ), θ = n(λ − λ₀), E = FE + ρ sin θ, N = FN + ρ₀ − ρ cos θ, with
//! n = (ln m₁ − ln m₂)/(ψ₂ − ψ₁) (n = sin φ₁ for one parallel) and F = m₁·e^(nψ₁)/n.
//! Conformal, so the meridian convergence is θ exactly and the scale k = ρ·n/(a·m).
//! Output is (easting, northing), whatever axis order a definition lists.

use super::ellipsoid::Ellipsoid;
use super::tmerc::ang_diff_deg;
use crate::error::{Error, Result};

/// A Lambert Conic Conformal projection and its constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LambertConic {
    ellipsoid: Ellipsoid,
    /// First and second standard parallels, degrees (equal for the one-parallel form).
    pub lat1_deg: f64,
    pub lat2_deg: f64,
    /// Latitude of the (false) origin, degrees.
    pub lat0_deg: f64,
    /// Longitude of the (false) origin, degrees east.
    pub lon0_deg: f64,
    /// Scale factor (on the standard parallel of the one-parallel form; 1 for EPSG's 2SP).
    pub k0: f64,
    pub false_easting_m: f64,
    pub false_northing_m: f64,
    e: f64,
    n: f64,
    /// a·k₀·F.
    akf: f64,
    /// ρ at the latitude of origin.
    rho0: f64,
}

/// m = cos φ / √(1 − e² sin² φ).
fn m_of(e: f64, phi: f64) -> f64 {
    let s = phi.sin();
    phi.cos() / (1.0 - e * e * s * s).sqrt()
}

/// Isometric latitude ψ = asinh(tan φ) − e·atanh(e sin φ); ±∞ at the poles.
fn psi_of(e: f64, phi: f64) -> f64 {
    phi.tan().asinh() - e * (e * phi.sin()).atanh()
}

impl LambertConic {
    /// The general form. Standard parallels |φ| < 90° and not symmetric about the equator (that
    /// cone is a cylinder: a Mercator), |lat0| ≤ 90°, 0 < k0 ≤ 2, everything finite.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        ellipsoid: Ellipsoid,
        lat1_deg: f64,
        lat2_deg: f64,
        lat0_deg: f64,
        lon0_deg: f64,
        k0: f64,
        false_easting_m: f64,
        false_northing_m: f64,
    ) -> Result<Self> {
        crate::error::ensure_finite(
            "Lambert conic parameters",
            &[lat1_deg, lat2_deg, lat0_deg, lon0_deg, k0, false_easting_m, false_northing_m],
        )?;
        let ellipsoid = Ellipsoid::new(ellipsoid.a_m, ellipsoid.f)?;
        if lat1_deg.abs() >= 90.0 || lat2_deg.abs() >= 90.0 || lat0_deg.abs() > 90.0 || lon0_deg.abs() > 360.0 {
            return Err(Error::invalid(format!(
                "Lambert conic standard parallels {lat1_deg}°, {lat2_deg}° (need |φ| < 90°), origin {lat0_deg}°, {lon0_deg}°"
            )));
        }
        if !(k0 > 0.0 && k0 <= 2.0) {
            return Err(Error::invalid(format!("Lambert conic scale factor {k0}: need 0 < k0 ≤ 2")));
        }
        let e = ellipsoid.e2().sqrt();
        let (p1, p2) = (lat1_deg.to_radians(), lat2_deg.to_radians());
        let (m1, psi1) = (m_of(e, p1), psi_of(e, p1));
        let n = if (lat1_deg - lat2_deg).abs() > 1e-10 {
            (m1.ln() - m_of(e, p2).ln()) / (psi_of(e, p2) - psi1)
        } else {
            p1.sin()
        };
        if !(n.is_finite() && n.abs() > 1e-10) {
            return Err(Error::invalid(format!(
                "Lambert conic standard parallels {lat1_deg}° and {lat2_deg}° make a cylinder (cone constant {n}); that is a Mercator"
            )));
        }
        let akf = ellipsoid.a_m * k0 * m1 * (n * psi1).exp() / n;
        let p0 = lat0_deg.to_radians();
        let rho0 = if (lat0_deg.abs() - 90.0).abs() < 1e-12 {
            // The apex (ρ = 0) when the origin is the pole the cone points to; the far pole has no image.
            if lat0_deg * n > 0.0 {
                0.0
            } else {
                return Err(Error::invalid(format!("Lambert conic origin at the pole {lat0_deg}° away from the apex")));
            }
        } else {
            akf * (-n * psi_of(e, p0)).exp()
        };
        Ok(LambertConic {
            ellipsoid,
            lat1_deg,
            lat2_deg,
            lat0_deg,
            lon0_deg,
            k0,
            false_easting_m,
            false_northing_m,
            e,
            n,
            akf,
            rho0,
        })
    }

    /// EPSG 9801, one standard parallel (the latitude of natural origin) with scale `k0` there.
    pub fn one_sp(ellipsoid: Ellipsoid, lat0_deg: f64, lon0_deg: f64, k0: f64, false_easting_m: f64, false_northing_m: f64) -> Result<Self> {
        LambertConic::new(ellipsoid, lat0_deg, lat0_deg, lat0_deg, lon0_deg, k0, false_easting_m, false_northing_m)
    }

    /// EPSG 9802, two standard parallels; the false origin's latitude and longitude and its
    /// easting and northing.
    pub fn two_sp(
        ellipsoid: Ellipsoid,
        lat_false_deg: f64,
        lon_false_deg: f64,
        lat1_deg: f64,
        lat2_deg: f64,
        easting_false_m: f64,
        northing_false_m: f64,
    ) -> Result<Self> {
        LambertConic::new(ellipsoid, lat1_deg, lat2_deg, lat_false_deg, lon_false_deg, 1.0, easting_false_m, northing_false_m)
    }

    /// The ellipsoid.
    pub fn ellipsoid(&self) -> Ellipsoid {
        self.ellipsoid
    }

    /// The cone constant n.
    pub fn cone_constant(&self) -> f64 {
        self.n
    }

    /// ρ and θ (radians) at a valid (lat, lon); the pole opposite the apex has no image.
    fn rho_theta(&self, lat_deg: f64, lon_deg: f64) -> Result<(f64, f64)> {
        crate::error::ensure_finite("latitude/longitude", &[lat_deg, lon_deg])?;
        if lat_deg.abs() > 90.0 || lon_deg.abs() > 360.0 {
            return Err(Error::invalid(format!("latitude {lat_deg}°, longitude {lon_deg}° out of range")));
        }
        let theta = self.n * ang_diff_deg(self.lon0_deg, lon_deg).to_radians();
        if lat_deg.abs() == 90.0 {
            return if lat_deg * self.n > 0.0 {
                Ok((0.0, theta))
            } else {
                Err(Error::invalid(format!("latitude {lat_deg}° is the pole a Lambert conic with n = {} cannot show", self.n)))
            };
        }
        let rho = self.akf * (-self.n * psi_of(self.e, lat_deg.to_radians())).exp();
        if !rho.is_finite() {
            return Err(Error::invalid(format!("latitude {lat_deg}° is outside the Lambert conic's domain")));
        }
        Ok((rho, theta))
    }

    /// Geodetic (lat, lon) in degrees → (easting, northing) in metres.
    pub fn forward(&self, lat_deg: f64, lon_deg: f64) -> Result<(f64, f64)> {
        let (rho, theta) = self.rho_theta(lat_deg, lon_deg)?;
        let (s, c) = theta.sin_cos();
        Ok((self.false_easting_m + rho * s, self.false_northing_m + self.rho0 - rho * c))
    }

    /// (easting, northing) in metres → geodetic (lat, lon) in degrees, lon in (−180, 180].
    pub fn inverse(&self, easting_m: f64, northing_m: f64) -> Result<(f64, f64)> {
        crate::error::ensure_finite("easting/northing", &[easting_m, northing_m])?;
        let sign = self.n.signum();
        let dx = sign * (easting_m - self.false_easting_m);
        let dy = sign * (self.rho0 - (northing_m - self.false_northing_m));
        let rho = dx.hypot(dy);
        let theta = dx.atan2(dy);
        let lam = theta / self.n;
        if !(lam.abs() <= std::f64::consts::PI + 1e-9) {
            return Err(Error::invalid(format!(
                "easting {easting_m} m, northing {northing_m} m is outside the Lambert conic's domain"
            )));
        }
        let lat = if rho == 0.0 {
            sign * std::f64::consts::FRAC_PI_2
        } else {
            // ψ from ρ, then φ by the fixed point φ = atan(sinh(ψ + e·atanh(e sin φ))), which
            // contracts by about e² per step.
            let psi = -(rho / self.akf.abs()).ln() / self.n.abs() * sign;
            let mut phi = psi.sinh().atan();
            for _ in 0..40 {
                let next = (psi + self.e * (self.e * phi.sin()).atanh()).sinh().atan();
                let done = (next - phi).abs() < 1e-15;
                phi = next;
                if done {
                    break;
                }
            }
            phi
        };
        if !lat.is_finite() {
            return Err(Error::invalid(format!(
                "easting {easting_m} m, northing {northing_m} m is outside the Lambert conic's domain"
            )));
        }
        Ok((lat.to_degrees(), ang_diff_deg(0.0, self.lon0_deg + lam.to_degrees())))
    }

    /// Meridian convergence γ in degrees (true north → grid north, clockwise positive, as
    /// [`super::tmerc::TransverseMercator::convergence_deg`]): θ = n(λ − λ₀).
    pub fn convergence_deg(&self, lat_deg: f64, lon_deg: f64) -> Result<f64> {
        Ok(self.rho_theta(lat_deg, lon_deg)?.1.to_degrees())
    }

    /// Point scale factor k = ρ·n / (a·m).
    pub fn scale(&self, lat_deg: f64, lon_deg: f64) -> Result<f64> {
        let (rho, _) = self.rho_theta(lat_deg, lon_deg)?;
        if lat_deg.abs() == 90.0 {
            return Err(Error::invalid("the Lambert conic's scale at its apex is a limit, not a value"));
        }
        Ok(rho * self.n / (self.ellipsoid.a_m * m_of(self.e, lat_deg.to_radians())))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// EPSG Guidance Note 7-2's worked examples (§3.1.1.1 and §3.1.1.2).
    #[test]
    fn guidance_note_examples() {
        // 1SP: JAD69 / Jamaica National Grid, Clarke 1866, to the worked example's printed cm.
        let clarke = Ellipsoid::new(6_378_206.400, 1.0 / 294.978_698_2).unwrap();
        let p = LambertConic::one_sp(clarke, 18.0, -77.0, 1.0, 250_000.0, 150_000.0).unwrap();
        let (e, n) = p.forward(17.932_166_666_666_67, -76.943_683_333_333_33).unwrap();
        assert!((e - 255_966.58).abs() < 0.01 && (n - 142_493.51).abs() < 0.01, "{e} {n}");
        let (lat, lon) = p.inverse(e, n).unwrap();
        assert!((lat - 17.932_166_666_666_67).abs() < 1e-10 && (lon + 76.943_683_333_333_33).abs() < 1e-10);
        // 2SP: NAD27 / Texas South Central, in metres (the note's example is in US feet).
        let ft = 0.304_800_609_601_219_2;
        let p = LambertConic::two_sp(clarke, 27.833_333_333_333_33, -99.0, 28.383_333_333_333_33, 30.283_333_333_333_33, 2_000_000.0 * ft, 0.0)
            .unwrap();
        let (e, n) = p.forward(28.5, -96.0).unwrap();
        assert!((e / ft - 2_963_503.91).abs() < 0.01 && (n / ft - 254_759.80).abs() < 0.01, "{} {}", e / ft, n / ft);
        let (lat, lon) = p.inverse(e, n).unwrap();
        assert!((lat - 28.5).abs() < 1e-10 && (lon + 96.0).abs() < 1e-10);
    }

    #[test]
    fn scale_on_the_standard_parallels_and_convergence() {
        let p = LambertConic::two_sp(Ellipsoid::CGCS2000, 46.5, 3.0, 44.0, 49.0, 700_000.0, 6_600_000.0).unwrap();
        for lat in [44.0, 49.0] {
            assert!((p.scale(lat, 7.0).unwrap() - 1.0).abs() < 1e-12);
        }
        assert!(p.scale(46.5, 3.0).unwrap() < 1.0);
        let g = p.convergence_deg(47.0, 7.0).unwrap();
        assert!((g - p.cone_constant() * 4.0).abs() < 1e-12 && g > 0.0);
        // Southern cone: n < 0, the round trip still holds.
        let s = LambertConic::two_sp(Ellipsoid::WGS84, -40.0, 140.0, -36.0, -44.0, 1e6, 1e6).unwrap();
        assert!(s.cone_constant() < 0.0);
        let (e, n) = s.forward(-38.2, 143.7).unwrap();
        let (lat, lon) = s.inverse(e, n).unwrap();
        assert!((lat + 38.2).abs() < 1e-11 && (lon - 143.7).abs() < 1e-11, "{lat} {lon}");
    }

    #[test]
    fn bad_parameters_and_points() {
        let w = Ellipsoid::WGS84;
        assert!(LambertConic::two_sp(w, 0.0, 0.0, 30.0, -30.0, 0.0, 0.0).is_err(), "a cylinder");
        assert!(LambertConic::one_sp(w, 0.0, 0.0, 1.0, 0.0, 0.0).is_err(), "one parallel on the equator");
        assert!(LambertConic::one_sp(w, 90.0, 0.0, 1.0, 0.0, 0.0).is_err());
        assert!(LambertConic::one_sp(w, 45.0, 0.0, 0.0, 0.0, 0.0).is_err());
        assert!(LambertConic::one_sp(w, f64::NAN, 0.0, 1.0, 0.0, 0.0).is_err());
        let p = LambertConic::one_sp(w, 45.0, 0.0, 1.0, 0.0, 0.0).unwrap();
        assert!(p.forward(-90.0, 0.0).is_err(), "the pole away from the apex");
        assert_eq!(p.forward(90.0, 10.0).unwrap().0, 0.0);
        assert!(p.forward(f64::NAN, 0.0).is_err() && p.forward(91.0, 0.0).is_err());
        assert!(p.inverse(f64::INFINITY, 0.0).is_err());
    }
}
