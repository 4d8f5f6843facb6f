//! Map coordinate reference systems: the projected EPSG grids renderloc knows, and local ENU.
//!
//! Supported strings (case-insensitive, surrounding blanks ignored):
//! - `EPSG:326zz` / `EPSG:327zz` — WGS 84 / UTM zone zz N / S (zz = 01…60).
//! - `EPSG:4491`…`4501` — CGCS2000 / Gauss-Kruger zone 13…23 (6°, CM 6·zone−3, FE zone·10⁶+500 km).
//! - `EPSG:4502`…`4512` — CGCS2000 / Gauss-Kruger CM 75E…135E (6°, FE 500 km).
//! - `EPSG:4513`…`4533` — CGCS2000 / 3-degree Gauss-Kruger zone 25…45 (CM 3·zone, FE zone·10⁶+500 km).
//! - `EPSG:4534`…`4554` — CGCS2000 / 3-degree Gauss-Kruger CM 75E…135E (FE 500 km).
//! - `EPSG:25828`…`25838` — ETRS89 / UTM zone 28N…38N (GRS80).
//! - `EPSG:2154` (RGF93 / Lambert-93) and `EPSG:3942`…`3950` (RGF93 / CC42…CC50), Lambert Conic
//!   Conformal 2SP; `EPSG:3006` (SWEREF99 TM), `EPSG:2193` (NZGD2000 / NZTM2000); `EPSG:27700`
//!   (OSGB36 / British National Grid, with the OSGB36 → WGS 84 Helmert shift EPSG:1314, ~2 m).
//! - OGC WKT of a projected CRS — WKT1 (GDAL's, with `TOWGS84`), ESRI `.prj` text, WKT2 (with
//!   `BOUNDCRS`) — in Transverse Mercator / Gauss–Krüger or Lambert Conic Conformal, in metres
//!   (see [`super::wkt`]): what a `.prj` file, `projinfo -o WKT2_2019 EPSG:…` or a ContextCapture
//!   `<SRS>` holding a definition gives.
//! - A compound `EPSG:h+v` (e.g. `EPSG:32650+5773`): the vertical part is recorded, heights pass
//!   through unchanged (no geoid model).
//! - `ENU:lat,lon` or `ENU:lat,lon,h` — a local East-North-Up frame on WGS84 about that origin
//!   (ContextCapture's metadata.xml form; h defaults to 0).
//!
//! Projected coordinates are always (x = easting, y = northing, z = height), whatever axis order
//! the EPSG definition lists (the CGCS2000 grids list northing first). Geodetic positions are taken
//! in the CRS's own datum: no datum shift is applied (WGS84 vs CGCS2000/ETRS89 differ by < 1 m,
//! far below a sensor prior's error) — except where the definition carries a shift to WGS 84
//! (`TOWGS84`, `BOUNDCRS`, EPSG:27700): there geodetic positions are WGS 84 (GNSS) and are moved
//! onto the CRS's datum (about 100 m for OSGB36) before projecting. Other codes give
//! `Unsupported` naming the code.

use super::ecef::{Geodetic, LocalEnu};
use super::ellipsoid::Ellipsoid;
use super::helmert::Helmert;
use super::lcc::LambertConic;
use super::tmerc::TransverseMercator;
use crate::error::{Error, Result};
use nalgebra::{Rotation3, Vector3};
use std::fmt;

/// A map coordinate reference system (more kinds may come: match with a wildcard arm).
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum Crs {
    /// A Transverse Mercator grid identified by its EPSG code.
    Projected {
        /// Horizontal EPSG code, e.g. 32650.
        epsg: u32,
        /// Vertical EPSG code of a compound `EPSG:h+v`, recorded only.
        vertical_epsg: Option<u32>,
        /// The projection.
        tm: TransverseMercator,
    },
    /// A local East-North-Up frame (metres) about an origin.
    Enu(LocalEnu),
    /// A projected CRS given by its definition (WKT), or a table code outside Transverse
    /// Mercator: any supported projection, an optional datum shift to WGS 84.
    Defined {
        projection: Projection,
        /// The datum's shift to WGS 84; `None`: the datum is taken as WGS 84's.
        to_wgs84: Option<Helmert>,
        /// The definition's EPSG code, if it states one (recorded only).
        epsg: Option<u32>,
        /// Vertical EPSG code of a compound CRS, recorded only.
        vertical_epsg: Option<u32>,
    },
}

/// A map projection renderloc computes (more may come).
#[derive(Clone, Copy, Debug, PartialEq)]
#[non_exhaustive]
pub enum Projection {
    TransverseMercator(TransverseMercator),
    LambertConic(LambertConic),
}

impl Projection {
    /// The ellipsoid it projects from.
    pub fn ellipsoid(&self) -> Ellipsoid {
        match self {
            Projection::TransverseMercator(t) => t.ellipsoid(),
            Projection::LambertConic(l) => l.ellipsoid(),
        }
    }
    /// Geodetic (lat, lon) in degrees → (easting, northing) in metres.
    pub fn forward(&self, lat_deg: f64, lon_deg: f64) -> Result<(f64, f64)> {
        match self {
            Projection::TransverseMercator(t) => t.forward(lat_deg, lon_deg),
            Projection::LambertConic(l) => l.forward(lat_deg, lon_deg),
        }
    }
    /// (easting, northing) → geodetic (lat, lon) in degrees.
    pub fn inverse(&self, easting_m: f64, northing_m: f64) -> Result<(f64, f64)> {
        match self {
            Projection::TransverseMercator(t) => t.inverse(easting_m, northing_m),
            Projection::LambertConic(l) => l.inverse(easting_m, northing_m),
        }
    }
    /// Meridian convergence, degrees (true north → grid north, clockwise positive).
    pub fn convergence_deg(&self, lat_deg: f64, lon_deg: f64) -> Result<f64> {
        match self {
            Projection::TransverseMercator(t) => t.convergence_deg(lat_deg, lon_deg),
            Projection::LambertConic(l) => l.convergence_deg(lat_deg, lon_deg),
        }
    }
}

impl Crs {
    /// Parses `"EPSG:32650"`, `"EPSG:4547"`, `"EPSG:32650+5773"`, `"ENU:31.2,121.5"`, `"ENU:31.2,121.5,12"`,
    /// or WKT text (`PROJCS[…]`, `PROJCRS[…]`, `COMPD_CS[…]`, `COMPOUNDCRS[…]`, `BOUNDCRS[…]`; see
    /// [`super::wkt`]).
    pub fn parse(s: &str) -> Result<Crs> {
        // A `.prj` read as text may start with a byte-order mark.
        let s = s.trim_start_matches('\u{feff}');
        if super::wkt::looks_like_wkt(s) {
            let d = super::wkt::parse(s)?;
            return Ok(Crs::Defined { projection: d.projection, to_wgs84: d.to_wgs84, epsg: d.epsg, vertical_epsg: d.vertical_epsg });
        }
        let t = s.trim();
        let (scheme, rest) = match t.split_once(':') {
            Some((a, b)) => (a.trim().to_ascii_uppercase(), b.trim()),
            None => {
                return Err(Error::invalid(format!(
                    "CRS {s:?}: expected \"EPSG:code\" or \"ENU:lat,lon[,h]\""
                )))
            }
        };
        match scheme.as_str() {
            "EPSG" => {
                let (h, v) = match rest.split_once('+') {
                    Some((h, v)) => (h.trim(), Some(v.trim())),
                    None => (rest, None),
                };
                let code: u32 = h
                    .parse()
                    .map_err(|_| Error::invalid(format!("CRS {s:?}: EPSG code {h:?} is not a number")))?;
                let vertical =
                    match v {
                        Some(v) => Some(v.parse::<u32>().map_err(|_| {
                            Error::invalid(format!("CRS {s:?}: vertical EPSG code {v:?} is not a number"))
                        })?),
                        None => None,
                    };
                let mut crs = Crs::from_epsg(code)?;
                if let Crs::Projected { vertical_epsg, .. } | Crs::Defined { vertical_epsg, .. } = &mut crs {
                    *vertical_epsg = vertical;
                }
                Ok(crs)
            }
            "ENU" => {
                let parts: Vec<&str> = rest.split(',').map(str::trim).collect();
                if !(parts.len() == 2 || parts.len() == 3) {
                    return Err(Error::invalid(format!(
                        "CRS {s:?}: expected \"ENU:lat,lon\" or \"ENU:lat,lon,h\""
                    )));
                }
                let mut v = [0.0f64; 3];
                for (i, p) in parts.iter().enumerate() {
                    v[i] = p
                        .parse()
                        .map_err(|_| Error::invalid(format!("CRS {s:?}: {p:?} is not a number")))?;
                }
                Crs::enu(Ellipsoid::WGS84, Geodetic::new(v[0], v[1], v[2])?)
            }
            _ => Err(Error::Unsupported(format!(
                "CRS {s:?}: only EPSG:code, ENU:lat,lon[,h] and WKT definitions are supported"
            ))),
        }
    }

    /// The projected CRS for an EPSG code from the table in the module docs.
    pub fn from_epsg(code: u32) -> Result<Crs> {
        let defined = |projection: Projection, to_wgs84: Option<Helmert>| {
            Ok(Crs::Defined { projection, to_wgs84, epsg: Some(code), vertical_epsg: None })
        };
        let grs80 = Ellipsoid::CGCS2000;
        match code {
            2154 => return defined(Projection::LambertConic(LambertConic::two_sp(grs80, 46.5, 3.0, 49.0, 44.0, 700_000.0, 6_600_000.0)?), None),
            3942..=3950 => {
                let z = (code - 3942 + 42) as f64;
                let lcc = LambertConic::two_sp(grs80, z, 3.0, z - 0.75, z + 0.75, 1_700_000.0, (z - 41.0) * 1e6 + 200_000.0)?;
                return defined(Projection::LambertConic(lcc), None);
            }
            3006 => return defined(Projection::TransverseMercator(TransverseMercator::new(grs80, 15.0, 0.0, 0.9996, 500_000.0, 0.0)?), None),
            2193 => {
                return defined(Projection::TransverseMercator(TransverseMercator::new(grs80, 173.0, 0.0, 0.9996, 1_600_000.0, 10_000_000.0)?), None)
            }
            27700 => {
                let airy = Ellipsoid::new(6_377_563.396, 1.0 / 299.324_964_6)?;
                let tm = TransverseMercator::new(airy, -2.0, 49.0, 0.999_601_271_7, 400_000.0, -100_000.0)?;
                let shift = Helmert {
                    translation_m: [446.448, -125.157, 542.06],
                    rotation_arcsec: [0.15, 0.247, 0.842],
                    scale_ppm: -20.489,
                    ellipsoid: airy,
                };
                return defined(Projection::TransverseMercator(tm), Some(shift));
            }
            _ => {}
        }
        let tm = match code {
            32601..=32660 => TransverseMercator::utm(Ellipsoid::WGS84, code - 32600, true)?,
            32701..=32760 => TransverseMercator::utm(Ellipsoid::WGS84, code - 32700, false)?,
            25828..=25838 => TransverseMercator::utm(Ellipsoid::CGCS2000, code - 25800, true)?,
            4491..=4501 => {
                let zone = (code - 4491 + 13) as f64;
                TransverseMercator::gauss_kruger(Ellipsoid::CGCS2000, 6.0 * zone - 3.0, zone * 1e6 + 500_000.0)?
            }
            4502..=4512 => {
                TransverseMercator::gauss_kruger(Ellipsoid::CGCS2000, 75.0 + 6.0 * (code - 4502) as f64, 500_000.0)?
            }
            4513..=4533 => {
                let zone = (code - 4513 + 25) as f64;
                TransverseMercator::gauss_kruger(Ellipsoid::CGCS2000, 3.0 * zone, zone * 1e6 + 500_000.0)?
            }
            4534..=4554 => {
                TransverseMercator::gauss_kruger(Ellipsoid::CGCS2000, 75.0 + 3.0 * (code - 4534) as f64, 500_000.0)?
            }
            _ => {
                return Err(Error::Unsupported(format!(
                    "EPSG:{code}: not in renderloc's table (UTM 326xx/327xx, ETRS89 UTM 25828–25838, CGCS2000 Gauss-Kruger 4491–4554, 2154, 3942–3950, 3006, 2193, 27700); give the CRS as WKT (e.g. `projinfo -o WKT2_2019 EPSG:{code}`, or the mesh's .prj)"
                )))
            }
        };
        Ok(Crs::Projected {
            epsg: code,
            vertical_epsg: None,
            tm,
        })
    }

    /// A local ENU frame about `origin`.
    pub fn enu(ellipsoid: Ellipsoid, origin: Geodetic) -> Result<Crs> {
        Ok(Crs::Enu(LocalEnu::new(ellipsoid, origin)?))
    }

    /// What the conversions work on: a projection with its datum's shift to WGS 84 (the table's
    /// Transverse Mercator grids have none), or a local ENU frame.
    fn kind(&self) -> Kind<'_> {
        match self {
            Crs::Projected { tm, .. } => Kind::Grid(Projection::TransverseMercator(*tm), None),
            Crs::Defined { projection, to_wgs84, .. } => Kind::Grid(*projection, *to_wgs84),
            Crs::Enu(f) => Kind::Enu(f),
        }
    }

    /// The ellipsoid of the CRS's datum.
    pub fn ellipsoid(&self) -> Ellipsoid {
        match self.kind() {
            Kind::Grid(p, _) => p.ellipsoid(),
            Kind::Enu(f) => f.ellipsoid(),
        }
    }

    /// Geodetic position → CRS coordinates (metres). Projected: (easting, northing, h).
    pub fn from_geodetic(&self, g: &Geodetic) -> Result<Vector3<f64>> {
        g.validate()?;
        match self.kind() {
            Kind::Grid(p, shift) => {
                // On the CRS's datum (shifted from WGS 84 where it says how); heights pass
                // through (the map's vertical datum is its own).
                let d = match shift {
                    Some(h) => h.from_wgs84(g)?,
                    None => *g,
                };
                let (e, n) = p.forward(d.lat_deg, d.lon_deg)?;
                Ok(Vector3::new(e, n, g.h_m))
            }
            Kind::Enu(f) => f.geodetic_to_enu(g),
        }
    }

    /// CRS coordinates → geodetic position.
    pub fn to_geodetic(&self, x: &Vector3<f64>) -> Result<Geodetic> {
        crate::error::ensure_finite("CRS coordinates", x.as_slice())?;
        match self.kind() {
            Kind::Grid(p, shift) => {
                let (lat, lon) = p.inverse(x.x, x.y)?;
                let g = Geodetic::new(lat, lon, x.z)?;
                match shift {
                    Some(h) => Ok(Geodetic { h_m: x.z, ..h.to_wgs84(&g)? }),
                    None => Ok(g),
                }
            }
            Kind::Enu(f) => f.enu_to_geodetic(x),
        }
    }

    /// The rotation taking directions in the local ENU frame at `at` into CRS axes.
    ///
    /// Projected grids are conformal, so this is a turn about +Z by the meridian convergence γ
    /// (at `at` on the CRS's datum): true north (bearing 0) has grid bearing −γ, so `Rz(+γ)`
    /// (counter-clockwise seen from above). A local ENU CRS differs from the ENU at `at` by the
    /// Earth's curvature between the two.
    pub fn rotation_from_enu_at(&self, at: &Geodetic) -> Result<Rotation3<f64>> {
        at.validate()?;
        match self.kind() {
            Kind::Grid(p, shift) => {
                let d = match shift {
                    Some(h) => h.from_wgs84(at)?,
                    None => *at,
                };
                let gamma = p.convergence_deg(d.lat_deg, d.lon_deg)?;
                Ok(Rotation3::from_axis_angle(&Vector3::z_axis(), gamma.to_radians()))
            }
            Kind::Enu(f) => f.rotation_from_enu_at(at),
        }
    }
}

/// See [`Crs::kind`].
enum Kind<'a> {
    Grid(Projection, Option<Helmert>),
    Enu(&'a LocalEnu),
}

impl fmt::Display for Crs {
    /// The string [`Crs::parse`] reads back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Crs::Projected {
                epsg,
                vertical_epsg: Some(v),
                ..
            } => write!(f, "EPSG:{epsg}+{v}"),
            Crs::Projected { epsg, .. } => write!(f, "EPSG:{epsg}"),
            Crs::Enu(e) => {
                let o = e.origin();
                write!(f, "ENU:{:?},{:?},{:?}", o.lat_deg, o.lon_deg, o.h_m)
            }
            Crs::Defined { projection, to_wgs84, epsg, vertical_epsg } => {
                // A table code prints as the code; any other definition as WKT1 that parses back.
                let plain = Crs::Defined { projection: *projection, to_wgs84: *to_wgs84, epsg: *epsg, vertical_epsg: None };
                match epsg.filter(|c| Crs::from_epsg(*c).ok() == Some(plain)) {
                    Some(c) => match vertical_epsg {
                        Some(v) => write!(f, "EPSG:{c}+{v}"),
                        None => write!(f, "EPSG:{c}"),
                    },
                    None => f.write_str(&super::wkt::write(&super::wkt::Definition {
                        projection: *projection,
                        to_wgs84: *to_wgs84,
                        epsg: *epsg,
                        vertical_epsg: *vertical_epsg,
                    })),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_table() {
        match Crs::parse("EPSG:32650").unwrap() {
            Crs::Projected {
                epsg: 32650,
                tm,
                vertical_epsg: None,
            } => {
                assert_eq!((tm.lon0_deg, tm.k0, tm.false_northing_m), (117.0, 0.9996, 0.0));
            }
            other => panic!("{other:?}"),
        }
        match Crs::parse(" epsg:32733 ").unwrap() {
            Crs::Projected { tm, .. } => assert_eq!((tm.lon0_deg, tm.false_northing_m), (15.0, 1e7)),
            other => panic!("{other:?}"),
        }
        for (code, cm, fe) in [
            (4547, 114.0, 5e5),
            (4534, 75.0, 5e5),
            (4554, 135.0, 5e5),
            (4513, 75.0, 25.5e6),
            (4533, 135.0, 45.5e6),
            (4491, 75.0, 13.5e6),
            (4501, 135.0, 23.5e6),
            (4502, 75.0, 5e5),
            (4512, 135.0, 5e5),
        ] {
            match Crs::from_epsg(code).unwrap() {
                Crs::Projected { tm, .. } => {
                    assert_eq!((tm.lon0_deg, tm.false_easting_m, tm.k0), (cm, fe, 1.0), "{code}");
                    assert_eq!(tm.ellipsoid(), Ellipsoid::CGCS2000);
                }
                other => panic!("{other:?}"),
            }
        }
        let c = Crs::parse("EPSG:32650+5773").unwrap();
        assert_eq!(c.to_string(), "EPSG:32650+5773");
        let e = Crs::parse("ENU:31.25,121.5").unwrap();
        assert_eq!(Crs::parse(&e.to_string()).unwrap(), e);
    }

    #[test]
    fn unknown_and_malformed() {
        match Crs::parse("EPSG:4326") {
            Err(Error::Unsupported(m)) => assert!(m.contains("4326"), "{m}"),
            other => panic!("{other:?}"),
        }
        assert!(matches!(Crs::parse("EPSG:32661"), Err(Error::Unsupported(_))));
        assert!(matches!(Crs::parse("EPSG:abc"), Err(Error::InvalidArgument(_))));
        assert!(matches!(Crs::parse("32650"), Err(Error::InvalidArgument(_))));
        assert!(matches!(Crs::parse("ENU:91,0"), Err(Error::InvalidArgument(_))));
        assert!(matches!(Crs::parse("ENU:nan,0"), Err(Error::InvalidArgument(_))));
        assert!(matches!(Crs::parse("ENU:1"), Err(Error::InvalidArgument(_))));
        assert!(matches!(Crs::parse("WKT:x"), Err(Error::Unsupported(_))));
        assert!(matches!(Crs::parse("PROJCS[\"x\""), Err(Error::InvalidArgument(_))));
    }

    #[test]
    fn enu_crs_round_trip_and_rotation() {
        let c = Crs::parse("ENU:47.1,8.5,400").unwrap();
        let g = Geodetic::new(47.11, 8.52, 420.0).unwrap();
        let x = c.from_geodetic(&g).unwrap();
        let b = c.to_geodetic(&x).unwrap();
        assert!((b.lat_deg - g.lat_deg).abs() < 1e-11 && (b.h_m - g.h_m).abs() < 1e-7);
        // ~1.5 km east: the local up tilts by ~ distance / R ≈ 0.014°.
        let r = c.rotation_from_enu_at(&g).unwrap();
        assert!(r.angle().to_degrees() > 0.005 && r.angle().to_degrees() < 0.03);
    }
}
