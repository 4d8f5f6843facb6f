//! Geodetic coordinates ↔ Earth-centred Earth-fixed (ECEF) ↔ a local East-North-Up frame.

use super::ellipsoid::Ellipsoid;
use crate::error::{Error, Result};
use nalgebra::{Matrix3, Rotation3, Vector3};

/// A geodetic position: latitude and longitude in degrees, height above the ellipsoid in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geodetic {
    /// Geodetic latitude, degrees, in [−90, 90].
    pub lat_deg: f64,
    /// Longitude, degrees east, in [−360, 360] (not wrapped; the trigonometry does not need it).
    pub lon_deg: f64,
    /// Ellipsoidal height, metres.
    pub h_m: f64,
}

impl Geodetic {
    /// A validated geodetic position.
    pub fn new(lat_deg: f64, lon_deg: f64, h_m: f64) -> Result<Self> {
        let g = Geodetic { lat_deg, lon_deg, h_m };
        g.validate()?;
        Ok(g)
    }

    /// Finite values, `|lat| ≤ 90°`, `|lon| ≤ 360°`, `|h| ≤ 10⁷ m` (beyond that it is not a position
    /// on or near the Earth and the ECEF inversion is not specified for it).
    pub fn validate(&self) -> Result<()> {
        crate::error::ensure_finite(
            "geodetic position (lat, lon, h)",
            &[self.lat_deg, self.lon_deg, self.h_m],
        )?;
        if self.lat_deg.abs() > 90.0 {
            return Err(Error::invalid(format!(
                "latitude {}° is outside [-90, 90]",
                self.lat_deg
            )));
        }
        if self.lon_deg.abs() > 360.0 {
            return Err(Error::invalid(format!(
                "longitude {}° is outside [-360, 360]",
                self.lon_deg
            )));
        }
        if self.h_m.abs() > 1e7 {
            return Err(Error::invalid(format!("height {} m is outside ±10000 km", self.h_m)));
        }
        Ok(())
    }
}

/// Geodetic → ECEF (metres).
pub fn geodetic_to_ecef(ell: &Ellipsoid, g: &Geodetic) -> Result<Vector3<f64>> {
    g.validate()?;
    let (sp, cp) = g.lat_deg.to_radians().sin_cos();
    let (sl, cl) = g.lon_deg.to_radians().sin_cos();
    let n = ell.a_m / (1.0 - ell.e2() * sp * sp).sqrt();
    Ok(Vector3::new(
        (n + g.h_m) * cp * cl,
        (n + g.h_m) * cp * sl,
        (n * (1.0 - ell.e2()) + g.h_m) * sp,
    ))
}

/// ECEF → geodetic. Bowring's iteration on the parametric latitude: it converges to machine
/// precision in 2–3 steps for points from the Earth's centre region out to 10⁷ m height; the
/// loop stops when the latitude no longer changes. Longitude is in (−180, 180].
pub fn ecef_to_geodetic(ell: &Ellipsoid, x: &Vector3<f64>) -> Result<Geodetic> {
    crate::error::ensure_finite("ECEF position", x.as_slice())?;
    let r = x.norm();
    if !(r > 1e5) || r > 2e7 {
        // Near the centre the geodetic latitude is ill-defined; far away it is not a terrestrial point.
        return Err(Error::invalid(format!(
            "ECEF position {x:?} is not within 10⁵…2·10⁷ m of the Earth's centre"
        )));
    }
    let (a, b, e2) = (ell.a_m, ell.b_m(), ell.e2());
    let ep2 = e2 / (1.0 - e2);
    let p = x.x.hypot(x.y);
    let lon = x.y.atan2(x.x);
    let mut beta = x.z.atan2((1.0 - ell.f) * p);
    let mut lat = 0.0;
    for _ in 0..10 {
        let (sb, cb) = beta.sin_cos();
        let new_lat = (x.z + ep2 * b * sb * sb * sb).atan2(p - e2 * a * cb * cb * cb);
        let converged = (new_lat - lat).abs() < 1e-15;
        lat = new_lat;
        beta = ((1.0 - ell.f) * lat.sin()).atan2(lat.cos());
        if converged {
            break;
        }
    }
    let (sp, cp) = lat.sin_cos();
    let n = a / (1.0 - e2 * sp * sp).sqrt();
    // This form of the height is well-conditioned at every latitude (no division by cos φ).
    let h = p * cp + x.z * sp - a * a / n;
    Ok(Geodetic {
        lat_deg: lat.to_degrees(),
        lon_deg: lon.to_degrees(),
        h_m: h,
    })
}

/// The rotation taking ECEF vectors to East-North-Up vectors at (lat, lon) (degrees).
/// Its rows are the local east, north and up unit vectors in ECEF.
pub fn enu_from_ecef_rotation(lat_deg: f64, lon_deg: f64) -> Rotation3<f64> {
    let (sp, cp) = lat_deg.to_radians().sin_cos();
    let (sl, cl) = lon_deg.to_radians().sin_cos();
    #[rustfmt::skip]
    let m = Matrix3::new(
        -sl,       cl,      0.0,
        -sp * cl, -sp * sl, cp,
        cp * cl,   cp * sl, sp,
    );
    Rotation3::from_matrix_unchecked(m)
}

/// A local tangent-plane frame: x east, y north, z up (along the ellipsoid normal) at an origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LocalEnu {
    ellipsoid: Ellipsoid,
    origin: Geodetic,
    origin_ecef: Vector3<f64>,
    enu_from_ecef: Rotation3<f64>,
}

impl LocalEnu {
    /// The ENU frame at `origin` on `ellipsoid`.
    pub fn new(ellipsoid: Ellipsoid, origin: Geodetic) -> Result<Self> {
        let origin_ecef = geodetic_to_ecef(&ellipsoid, &origin)?;
        Ok(LocalEnu {
            ellipsoid,
            origin,
            origin_ecef,
            enu_from_ecef: enu_from_ecef_rotation(origin.lat_deg, origin.lon_deg),
        })
    }

    /// The origin.
    pub fn origin(&self) -> Geodetic {
        self.origin
    }

    /// The ellipsoid.
    pub fn ellipsoid(&self) -> Ellipsoid {
        self.ellipsoid
    }

    /// The rotation ECEF → this ENU frame.
    pub fn enu_from_ecef(&self) -> Rotation3<f64> {
        self.enu_from_ecef
    }

    /// ECEF → ENU (metres).
    pub fn ecef_to_enu(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.enu_from_ecef * (x - self.origin_ecef)
    }

    /// ENU → ECEF (metres).
    pub fn enu_to_ecef(&self, e: &Vector3<f64>) -> Vector3<f64> {
        self.enu_from_ecef.inverse() * e + self.origin_ecef
    }

    /// Geodetic → ENU.
    pub fn geodetic_to_enu(&self, g: &Geodetic) -> Result<Vector3<f64>> {
        Ok(self.ecef_to_enu(&geodetic_to_ecef(&self.ellipsoid, g)?))
    }

    /// ENU → geodetic.
    pub fn enu_to_geodetic(&self, e: &Vector3<f64>) -> Result<Geodetic> {
        crate::error::ensure_finite("ENU position", e.as_slice())?;
        ecef_to_geodetic(&self.ellipsoid, &self.enu_to_ecef(e))
    }

    /// The rotation taking vectors in the ENU frame at the geodetic point `at` into this frame
    /// (the two differ by the Earth's curvature between `at` and the origin).
    pub fn rotation_from_enu_at(&self, at: &Geodetic) -> Result<Rotation3<f64>> {
        at.validate()?;
        Ok(self.enu_from_ecef * enu_from_ecef_rotation(at.lat_deg, at.lon_deg).inverse())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_ecef_points() {
        let e = Ellipsoid::WGS84;
        let x = geodetic_to_ecef(&e, &Geodetic::new(0.0, 0.0, 0.0).unwrap()).unwrap();
        assert!((x - Vector3::new(6378137.0, 0.0, 0.0)).norm() < 1e-9);
        let x = geodetic_to_ecef(&e, &Geodetic::new(90.0, 0.0, 10.0).unwrap()).unwrap();
        assert!((x.z - (e.b_m() + 10.0)).abs() < 1e-9 && x.x.abs() < 1e-9);
        let g = ecef_to_geodetic(&e, &Vector3::new(0.0, 0.0, -e.b_m() - 5.0)).unwrap();
        assert!((g.lat_deg + 90.0).abs() < 1e-12 && (g.h_m - 5.0).abs() < 1e-8);
    }

    #[test]
    fn ecef_round_trip_grid() {
        let e = Ellipsoid::CGCS2000;
        for i in 0..=36 {
            for j in 0..12 {
                for h in [-400.0, 0.0, 1234.5, 35_786_000.0 / 4.0] {
                    let g = Geodetic::new(-90.0 + 5.0 * i as f64, -180.0 + 30.0 * j as f64 + 0.123, h).unwrap();
                    let b = ecef_to_geodetic(&e, &geodetic_to_ecef(&e, &g).unwrap()).unwrap();
                    let x0 = geodetic_to_ecef(&e, &g).unwrap();
                    let x1 = geodetic_to_ecef(&e, &b).unwrap();
                    assert!((x0 - x1).norm() < 1e-8, "{g:?} -> {b:?}");
                    assert!((b.h_m - h).abs() < 1e-8, "{g:?} -> {b:?}");
                }
            }
        }
    }

    #[test]
    fn enu_axes_and_round_trip() {
        let o = Geodetic::new(30.5, 114.3, 20.0).unwrap();
        let f = LocalEnu::new(Ellipsoid::WGS84, o).unwrap();
        assert!(f.geodetic_to_enu(&o).unwrap().norm() < 1e-9);
        // A point slightly north is +y, east is +x, above is +z.
        let n = f
            .geodetic_to_enu(&Geodetic::new(30.5001, 114.3, 20.0).unwrap())
            .unwrap();
        assert!(n.y > 11.0 && n.x.abs() < 1e-6);
        let ea = f
            .geodetic_to_enu(&Geodetic::new(30.5, 114.3001, 20.0).unwrap())
            .unwrap();
        assert!(ea.x > 9.0 && ea.y.abs() < 1e-3);
        let u = f.geodetic_to_enu(&Geodetic::new(30.5, 114.3, 120.0).unwrap()).unwrap();
        assert!((u - Vector3::new(0.0, 0.0, 100.0)).norm() < 1e-8);
        let p = Vector3::new(1234.5, -4321.0, 55.5);
        let back = f.geodetic_to_enu(&f.enu_to_geodetic(&p).unwrap()).unwrap();
        assert!((back - p).norm() < 1e-8);
        let r = f.rotation_from_enu_at(&o).unwrap();
        assert!(r.angle() < 1e-12);
    }

    #[test]
    fn bad_input_is_invalid_argument() {
        assert!(matches!(Geodetic::new(90.5, 0.0, 0.0), Err(Error::InvalidArgument(_))));
        assert!(matches!(
            Geodetic::new(f64::NAN, 0.0, 0.0),
            Err(Error::InvalidArgument(_))
        ));
        assert!(matches!(
            Geodetic::new(0.0, f64::INFINITY, 0.0),
            Err(Error::InvalidArgument(_))
        ));
        let e = Ellipsoid::WGS84;
        assert!(ecef_to_geodetic(&e, &Vector3::new(f64::NAN, 0.0, 0.0)).is_err());
        assert!(ecef_to_geodetic(&e, &Vector3::zeros()).is_err());
        assert!(Ellipsoid::new(-1.0, 0.0).is_err());
    }
}
