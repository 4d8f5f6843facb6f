//! Geodesy and sensor priors.
//!
//! - [`ellipsoid`]: WGS84 and CGCS2000 reference ellipsoids.
//! - [`ecef`]: geodetic ↔ ECEF ↔ local East-North-Up about an origin.
//! - [`tmerc`]: Transverse Mercator (UTM, Gauss–Krüger) by Krüger's n-series to order 6.
//! - [`lcc`]: Lambert Conic Conformal (EPSG 9801 / 9802 and the general two-parallel form).
//! - [`helmert`]: a datum's seven-parameter shift to WGS 84 (WKT's `TOWGS84`).
//! - [`wkt`]: projected CRSs from WKT1 / ESRI / WKT2 text.
//! - [`crs`]: map CRSs parsed from `EPSG:code`, `ENU:lat,lon[,h]` and WKT strings.
//! - [`orientation`]: the yaw/pitch/roll convention for priors (world ENU, compass yaw).
//! - [`prior`]: a prior world-to-camera pose in map coordinates from GNSS, compass and gravity.

pub mod crs;
pub mod ecef;
pub mod ellipsoid;
pub mod helmert;
pub mod lcc;
pub mod orientation;
pub mod prior;
pub mod tmerc;
pub(crate) mod wkt;

pub use crs::{Crs, Projection};
pub use ecef::{ecef_to_geodetic, geodetic_to_ecef, Geodetic, LocalEnu};
pub use ellipsoid::Ellipsoid;
pub use orientation::{pose_from_center_ypr, rotation_from_ypr_deg, ypr_deg_from_rotation};
pub use prior::{android_back_camera_mounting, prior_pose, PriorKind, SensorPrior};
pub use helmert::Helmert;
pub use lcc::LambertConic;
pub use tmerc::TransverseMercator;
