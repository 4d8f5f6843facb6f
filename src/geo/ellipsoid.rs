//! Reference ellipsoids (WGS84, CGCS2000) and their derived constants.

use crate::error::{Error, Result};

/// A reference ellipsoid of revolution given by its semi-major axis and flattening.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ellipsoid {
    /// Semi-major axis in metres.
    pub a_m: f64,
    /// Flattening `f = (a − b) / a`.
    pub f: f64,
}

impl Ellipsoid {
    /// WGS84 (EPSG:7030): a = 6378137 m, 1/f = 298.257223563.
    pub const WGS84: Ellipsoid = Ellipsoid {
        a_m: 6_378_137.0,
        f: 1.0 / 298.257_223_563,
    };
    /// CGCS2000 (EPSG:1024), the GRS80 shape: a = 6378137 m, 1/f = 298.257222101.
    pub const CGCS2000: Ellipsoid = Ellipsoid {
        a_m: 6_378_137.0,
        f: 1.0 / 298.257_222_101,
    };

    /// A validated ellipsoid: `a > 0` finite and `0 ≤ f < 1`.
    pub fn new(a_m: f64, f: f64) -> Result<Self> {
        if !(a_m.is_finite() && a_m > 0.0 && f.is_finite() && (0.0..1.0).contains(&f)) {
            return Err(Error::invalid(format!(
                "ellipsoid a = {a_m} m, f = {f}: need a > 0 and 0 ≤ f < 1"
            )));
        }
        Ok(Ellipsoid { a_m, f })
    }

    /// Semi-minor axis `b = a (1 − f)`.
    pub fn b_m(&self) -> f64 {
        self.a_m * (1.0 - self.f)
    }

    /// First eccentricity squared `e² = f (2 − f)`.
    pub fn e2(&self) -> f64 {
        self.f * (2.0 - self.f)
    }

    /// Third flattening `n = f / (2 − f)` (the small parameter of Krüger's series).
    pub fn n(&self) -> f64 {
        self.f / (2.0 - self.f)
    }

    /// Prime-vertical radius of curvature `N(φ) = a / √(1 − e² sin²φ)` at geodetic latitude φ (radians).
    pub fn prime_vertical_radius(&self, lat_rad: f64) -> f64 {
        let s = lat_rad.sin();
        self.a_m / (1.0 - self.e2() * s * s).sqrt()
    }
}
