//! A datum's seven-parameter Helmert shift to WGS84, as WKT1's `TOWGS84[dx, dy, dz, rx, ry, rz, ds]`
//! gives it (EPSG 9606, *position vector* convention; WKT2's `BOUNDCRS` abridged transformations
//! are read into the same form, a *coordinate frame* one with its rotations negated).
//!
//! X_wgs84 = T + (1 + s)·R·X_datum with R = [[1, −rz, ry], [rz, 1, −rx], [−ry, rx, 1]] on ECEF
//! coordinates (small-angle form). WGS84 → datum uses Rᵀ and 1/(1 + s), as PROJ's `helmert` does
//! for its inverse. GNSS positions are WGS84; a map CRS on a datum metres to ~100 m away from it
//! (OSGB36, DHDN, CH1903, Bessel-based grids) needs this to put a GPS prior in the right street.

use super::ecef::{ecef_to_geodetic, geodetic_to_ecef, Geodetic};
use super::ellipsoid::Ellipsoid;
use crate::error::{Error, Result};
use nalgebra::{Matrix3, Vector3};

/// One arc-second in radians.
const ARC_SECOND_RAD: f64 = std::f64::consts::PI / (180.0 * 3600.0);

/// A datum → WGS84 shift (position vector convention) and the datum's ellipsoid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Helmert {
    /// Translation, metres.
    pub translation_m: [f64; 3],
    /// Rotations about x, y, z, arc-seconds (position vector convention).
    pub rotation_arcsec: [f64; 3],
    /// Scale difference, parts per million.
    pub scale_ppm: f64,
    /// The datum's ellipsoid (the WGS84 side is WGS84's).
    pub ellipsoid: Ellipsoid,
}

impl Helmert {
    /// Checks every value is finite and of a plausible size (|T| ≤ 10 km, rotations ≤ 1000″,
    /// scale ≤ 10⁴ ppm): larger ones are not a datum shift but a misread definition.
    pub fn validate(&self) -> Result<()> {
        let all: Vec<f64> = self.translation_m.iter().chain(self.rotation_arcsec.iter()).copied().chain([self.scale_ppm]).collect();
        crate::error::ensure_finite("datum shift (TOWGS84)", &all)?;
        let t = Vector3::from(self.translation_m).norm();
        let r = self.rotation_arcsec.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if t > 1e4 || r > 1e3 || self.scale_ppm.abs() > 1e4 {
            return Err(Error::invalid(format!(
                "datum shift {:?} m, {:?}″, {} ppm is not a datum shift (|T| ≤ 10 km, rotations ≤ 1000″, scale ≤ 10⁴ ppm)",
                self.translation_m, self.rotation_arcsec, self.scale_ppm
            )));
        }
        Ellipsoid::new(self.ellipsoid.a_m, self.ellipsoid.f).map(|_| ())
    }

    /// Whether it changes nothing (a datum already WGS84's: `TOWGS84[0,0,0,0,0,0,0]`).
    pub fn is_identity(&self) -> bool {
        self.translation_m.iter().chain(self.rotation_arcsec.iter()).all(|v| *v == 0.0) && self.scale_ppm == 0.0
    }

    fn rotation(&self) -> Matrix3<f64> {
        let [rx, ry, rz] = self.rotation_arcsec.map(|v| v * ARC_SECOND_RAD);
        Matrix3::new(1.0, -rz, ry, rz, 1.0, -rx, -ry, rx, 1.0)
    }

    /// A WGS84 position in the datum (ellipsoidal heights on each side's ellipsoid).
    pub fn from_wgs84(&self, g: &Geodetic) -> Result<Geodetic> {
        let x = geodetic_to_ecef(&Ellipsoid::WGS84, g)?;
        let t = Vector3::from(self.translation_m);
        let d = self.rotation().transpose() * (x - t) / (1.0 + self.scale_ppm * 1e-6);
        ecef_to_geodetic(&self.ellipsoid, &d)
    }

    /// A datum position in WGS84.
    pub fn to_wgs84(&self, g: &Geodetic) -> Result<Geodetic> {
        let x = geodetic_to_ecef(&self.ellipsoid, g)?;
        let w = Vector3::from(self.translation_m) + (1.0 + self.scale_ppm * 1e-6) * (self.rotation() * x);
        ecef_to_geodetic(&Ellipsoid::WGS84, &w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn osgb36() -> Helmert {
        // OSGB36 → WGS84 (EPSG:1314), Airy 1830.
        Helmert {
            translation_m: [446.448, -125.157, 542.06],
            rotation_arcsec: [0.15, 0.247, 0.842],
            scale_ppm: -20.489,
            ellipsoid: Ellipsoid::new(6_377_563.396, 1.0 / 299.324_964_6).unwrap(),
        }
    }

    #[test]
    fn shift_is_about_a_hundred_metres_and_inverts() {
        let h = osgb36();
        let w = Geodetic::new(51.5, -0.12, 50.0).unwrap();
        let d = h.from_wgs84(&w).unwrap();
        let back = h.to_wgs84(&d).unwrap();
        // The small-angle inverse (Rᵀ) is exact to O(r²): micrometres here.
        assert!((back.lat_deg - w.lat_deg).abs() < 1e-9 && (back.lon_deg - w.lon_deg).abs() < 1e-9, "{back:?}");
        assert!((back.h_m - w.h_m).abs() < 1e-4);
        let moved = geodetic_to_ecef(&Ellipsoid::WGS84, &Geodetic::new(d.lat_deg, d.lon_deg, 0.0).unwrap()).unwrap()
            - geodetic_to_ecef(&Ellipsoid::WGS84, &Geodetic::new(w.lat_deg, w.lon_deg, 0.0).unwrap()).unwrap();
        assert!(moved.norm() > 50.0 && moved.norm() < 200.0, "{}", moved.norm());
    }

    #[test]
    fn bad_shifts_are_refused() {
        let mut h = osgb36();
        assert!(h.validate().is_ok() && !h.is_identity());
        h.translation_m[0] = f64::NAN;
        assert!(h.validate().is_err());
        let mut h = osgb36();
        h.rotation_arcsec[2] = 1e6;
        assert!(h.validate().is_err());
    }
}
