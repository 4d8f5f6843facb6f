//! A prior camera pose from phone or UAV sensors, in map coordinates.
//!
//! # Inputs and frames
//! - Position: latitude/longitude (degrees, in the map CRS's datum — GNSS WGS84 is taken as is)
//!   and an optional altitude (metres, in the map's vertical datum for projected CRSs, which is
//!   passed through unchanged; ellipsoidal height for an `ENU:` CRS).
//! - Attitude of the **camera** in the convention of [`super::orientation`]: `heading_deg` is the
//!   compass heading of the optical axis relative to **true** north, clockwise (EXIF
//!   GPSImgDirection with reference "T", a DJI gimbal yaw); looking straight down it is the
//!   direction of the image top. A magnetometer heading is relative to magnetic north: add the
//!   local declination first (e.g. Android's `GeomagneticField`). Pitch and roll come either from `pitch_deg`/`roll_deg` (camera
//!   pitch up positive, roll clockwise as seen from behind; each defaults to 0) or from `gravity`.
//! - `gravity` is an accelerometer reading at rest in the **device** frame: the measured specific
//!   force, which points **up** (away from the Earth), as Android's `TYPE_GRAVITY` and
//!   `TYPE_ACCELEROMETER` report it (a phone lying face up reads ≈ (0, 0, +9.81)). iOS's
//!   `CMAccelerometerData` / `CMDeviceMotion.gravity` use the opposite sign: negate them first.
//!   Only its direction is used. It is turned into the camera frame by
//!   `device_to_camera` (`v_cam = device_to_camera · v_dev`); then with `u` the unit up vector in
//!   camera axes, `u = (−sin φ cos θ, −cos φ cos θ, sin θ)`, so pitch θ = atan2(u_z, |u_xy|) and roll
//!   φ = atan2(−u_x, −u_y). With the default identity mounting the device frame *is* the OpenCV
//!   camera frame (x right, y down, z forward): a level camera reads gravity ≈ (0, −9.81, 0).
//!   For an Android phone (sensor frame x right, y up the screen, z out of the screen) and its
//!   back camera, with the photo upright in the natural (portrait) orientation, use
//!   [`android_back_camera_mounting`] (a half turn about x).
//!
//! # Grid north
//! A Transverse Mercator grid's +y is grid north, which differs from true north by the meridian
//! convergence γ (grid bearing = true bearing − γ; up to ~±2° at the edge of a UTM zone in mid
//! latitudes). The camera attitude is built in the local ENU frame at the camera and rotated into
//! the map by [`Crs::rotation_from_enu_at`], which applies `Rz(γ)` for grids and the curvature
//! rotation for an `ENU:` map, so the heading is corrected for convergence.
//!
//! # Height
//! [`PriorKind::Phone`]: the camera is `height_above_ground_m` (default 1.5 m) above the map
//! surface under its x-y, given by the `surface_height` callback in map coordinates; `None`
//! there means the position is outside the map → [`Error::PriorOutsideMap`].
//! [`PriorKind::Uav`]: the altitude is kept (and required).

use super::crs::Crs;
use super::ecef::Geodetic;
use super::orientation::{pitch_roll_deg_from_up, rotation_from_ypr_deg};
use crate::error::{Error, Result};
use crate::pose::Pose;
use nalgebra::{UnitQuaternion, Vector3};

/// Sensor readings for a prior (see the module docs for frames and signs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorPrior {
    /// Latitude, degrees, [−90, 90].
    pub latitude_deg: f64,
    /// Longitude, degrees east.
    pub longitude_deg: f64,
    /// Altitude, metres (required for [`PriorKind::Uav`]).
    pub altitude_m: Option<f64>,
    /// Compass heading of the optical axis, degrees clockwise from true north.
    pub heading_deg: f64,
    /// Specific force at rest in the device frame (points up); any non-zero length.
    pub gravity: Option<[f64; 3]>,
    /// Camera pitch, degrees, up positive (only without `gravity`; default 0).
    pub pitch_deg: Option<f64>,
    /// Camera roll, degrees, clockwise seen from behind (only without `gravity`; default 0).
    pub roll_deg: Option<f64>,
    /// Device → camera rotation (`v_cam = device_to_camera · v_dev`), used on `gravity`.
    pub device_to_camera: UnitQuaternion<f64>,
}

impl Default for SensorPrior {
    fn default() -> Self {
        SensorPrior {
            latitude_deg: 0.0,
            longitude_deg: 0.0,
            altitude_m: None,
            heading_deg: 0.0,
            gravity: None,
            pitch_deg: None,
            roll_deg: None,
            device_to_camera: UnitQuaternion::identity(),
        }
    }
}

/// The mounting rotation of an Android phone's back camera in the natural (portrait) orientation:
/// sensor frame (x right, y up the screen, z out of the screen) → OpenCV camera frame
/// (x right, y down, z away from the user), a half turn about x.
pub fn android_back_camera_mounting() -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
}

impl SensorPrior {
    /// Checks every field: finite values, |lat| ≤ 90°, |lon| ≤ 360°, non-zero gravity, pitch in
    /// [−90°, 90°], and not both gravity and pitch/roll.
    pub fn validate(&self) -> Result<()> {
        crate::error::ensure_finite("prior latitude/longitude", &[self.latitude_deg, self.longitude_deg])?;
        crate::error::ensure_finite("prior heading", &[self.heading_deg])?;
        if self.latitude_deg.abs() > 90.0 {
            return Err(Error::invalid(format!(
                "prior latitude {}° is outside [-90, 90]",
                self.latitude_deg
            )));
        }
        if self.longitude_deg.abs() > 360.0 {
            return Err(Error::invalid(format!(
                "prior longitude {}° is outside [-360, 360]",
                self.longitude_deg
            )));
        }
        if let Some(a) = self.altitude_m {
            crate::error::ensure_finite("prior altitude", &[a])?;
        }
        if let Some(g) = self.gravity {
            crate::error::ensure_finite("prior gravity", &g)?;
            if !(Vector3::from(g).norm() > 1e-9) {
                return Err(Error::invalid(format!("prior gravity {g:?} has zero length")));
            }
            if self.pitch_deg.is_some() || self.roll_deg.is_some() {
                return Err(Error::invalid("prior: give either gravity or pitch/roll, not both"));
            }
        }
        if let Some(p) = self.pitch_deg {
            crate::error::ensure_finite("prior pitch", &[p])?;
            if p.abs() > 90.0 {
                return Err(Error::invalid(format!("prior pitch {p}° is outside [-90, 90]")));
            }
        }
        if let Some(r) = self.roll_deg {
            crate::error::ensure_finite("prior roll", &[r])?;
        }
        crate::error::ensure_finite("prior device_to_camera", self.device_to_camera.coords.as_slice())?;
        Ok(())
    }

    /// Camera pitch and roll in degrees, from gravity when given, else from the fields (default 0).
    pub fn pitch_roll_deg(&self) -> Result<(f64, f64)> {
        self.validate()?;
        match self.gravity {
            Some(g) => pitch_roll_deg_from_up(&(self.device_to_camera * Vector3::from(g))),
            None => Ok((self.pitch_deg.unwrap_or(0.0), self.roll_deg.unwrap_or(0.0))),
        }
    }
}

/// How the prior's height is found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PriorKind {
    /// A hand-held phone: the map surface under the camera plus this height (metres).
    Phone {
        /// Camera height above the map surface, metres (default 1.5).
        height_above_ground_m: f64,
    },
    /// A UAV: the sensor altitude is kept.
    Uav,
}

impl Default for PriorKind {
    fn default() -> Self {
        PriorKind::Phone {
            height_above_ground_m: 1.5,
        }
    }
}

impl PriorKind {
    /// A finite height within ±10 km.
    pub fn validate(&self) -> Result<()> {
        if let PriorKind::Phone {
            height_above_ground_m: h,
        } = self
        {
            if !(h.is_finite() && h.abs() <= 1e4) {
                return Err(Error::invalid(format!(
                    "phone height above ground {h} m must be finite and within ±10 km"
                )));
            }
        }
        Ok(())
    }
}

/// The world-to-camera prior pose in **map** coordinates (map = CRS coordinates − `map_origin`).
///
/// `surface_height(x, y)` takes map x-y and returns the map z of the surface there, `None`
/// outside the map (→ [`Error::PriorOutsideMap`] for a phone prior; not called for a UAV).
pub fn prior_pose(
    sensor: &SensorPrior,
    map_crs: &Crs,
    map_origin: Vector3<f64>,
    kind: PriorKind,
    surface_height: &dyn Fn(f64, f64) -> Result<Option<f64>>,
) -> Result<Pose> {
    sensor.validate()?;
    kind.validate()?;
    crate::error::ensure_finite("map origin", map_origin.as_slice())?;
    let (pitch, roll) = sensor.pitch_roll_deg()?;
    let altitude = match (kind, sensor.altitude_m) {
        (PriorKind::Uav, None) => return Err(Error::invalid("UAV prior needs an altitude")),
        (_, a) => a,
    };
    // Without altitude (phone) the height only matters for an ENU map's x-y, by < 1e-4 m per metre.
    let geo = Geodetic::new(sensor.latitude_deg, sensor.longitude_deg, altitude.unwrap_or(0.0))?;
    let mut center = map_crs.from_geodetic(&geo)? - map_origin;
    if let PriorKind::Phone { height_above_ground_m } = kind {
        let z = surface_height(center.x, center.y)?.ok_or_else(|| {
            Error::PriorOutsideMap(format!(
                "no map surface under lat {}°, lon {}° (map x {:.3}, y {:.3})",
                sensor.latitude_deg, sensor.longitude_deg, center.x, center.y
            ))
        })?;
        if !z.is_finite() {
            return Err(Error::Numerical(format!(
                "surface height at map ({}, {}) is {z}",
                center.x, center.y
            )));
        }
        center.z = z + height_above_ground_m;
    }
    // Attitude in the ENU frame at the camera, then into map axes (meridian convergence).
    let q_cw_enu = rotation_from_ypr_deg(sensor.heading_deg, pitch, roll)?;
    let map_from_enu = UnitQuaternion::from_rotation_matrix(&map_crs.rotation_from_enu_at(&geo)?);
    let q_cw_map = q_cw_enu * map_from_enu.inverse();
    Ok(Pose::from_center(&q_cw_map, &center))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::orientation::ypr_deg_from_rotation;

    fn flat(z: f64) -> impl Fn(f64, f64) -> Result<Option<f64>> {
        move |_, _| Ok(Some(z))
    }

    #[test]
    fn phone_prior_on_utm_corrects_convergence() {
        let crs = Crs::parse("EPSG:32650").unwrap();
        // 2° east of the central meridian 117°E at 40°N: γ ≈ 2·sin 40° ≈ 1.29°.
        let s = SensorPrior {
            latitude_deg: 40.0,
            longitude_deg: 119.0,
            heading_deg: 0.0,
            ..Default::default()
        };
        let origin = Vector3::new(600_000.0, 4_400_000.0, 10.0);
        let p = prior_pose(&s, &crs, origin, PriorKind::default(), &flat(5.0)).unwrap();
        let Crs::Projected { tm, .. } = crs else { panic!() };
        let (e, n) = tm.forward(40.0, 119.0).unwrap();
        let c = p.center();
        assert!(
            (c - Vector3::new(e - origin.x, n - origin.y, 6.5)).norm() < 1e-9,
            "{c:?}"
        );
        let gamma = tm.convergence_deg(40.0, 119.0).unwrap();
        assert!((gamma - 1.2856).abs() < 0.01, "{gamma}");
        // The camera looks true north, which in the grid is bearing −γ.
        let (yaw, pitch, roll) = ypr_deg_from_rotation(&p.q);
        assert!(
            (yaw + gamma).abs() < 1e-9 && pitch.abs() < 1e-9 && roll.abs() < 1e-9,
            "{yaw} {pitch} {roll}"
        );
        // And the true-north direction, projected: a point 100 m north along the meridian lies
        // straight ahead of the camera.
        let (e2, n2) = tm.forward(40.0 + 100.0 / 111_000.0, 119.0).unwrap();
        let ahead = p.transform(&Vector3::new(e2 - origin.x, n2 - origin.y, 6.5));
        assert!(ahead.z > 99.0 && (ahead.x / ahead.z).abs() < 1e-6, "{ahead:?}");
    }

    #[test]
    fn gravity_gives_pitch_and_roll() {
        let crs = Crs::parse("ENU:30,114").unwrap();
        let (t, g) = (20f64.to_radians(), 9.81);
        // Camera pitched up 20° and level otherwise: up in camera axes is (0, −cos θ, sin θ).
        let s = SensorPrior {
            latitude_deg: 30.0,
            longitude_deg: 114.0,
            heading_deg: 90.0,
            gravity: Some([0.0, -g * t.cos(), g * t.sin()]),
            ..Default::default()
        };
        let p = prior_pose(&s, &crs, Vector3::zeros(), PriorKind::default(), &flat(0.0)).unwrap();
        let f = p.forward();
        assert!((f - Vector3::new(t.cos(), 0.0, t.sin())).norm() < 1e-9, "{f:?}");
        assert!((p.center() - Vector3::new(0.0, 0.0, 1.5)).norm() < 1e-6);
        // The same with an Android reading: phone upright in portrait, pitched up 20°, rolled 5°.
        let q = rotation_from_ypr_deg(90.0, 20.0, 5.0).unwrap();
        let up_cam = q * Vector3::z();
        let mount = android_back_camera_mounting();
        let up_dev = mount.inverse() * up_cam;
        assert!(up_dev.y > 0.9, "portrait phone reads +y up: {up_dev:?}");
        let s2 = SensorPrior {
            gravity: Some([up_dev.x * g, up_dev.y * g, up_dev.z * g]),
            device_to_camera: mount,
            ..s
        };
        let (pitch, roll) = s2.pitch_roll_deg().unwrap();
        assert!((pitch - 20.0).abs() < 1e-9 && (roll - 5.0).abs() < 1e-9);
        let p2 = prior_pose(&s2, &crs, Vector3::zeros(), PriorKind::default(), &flat(0.0)).unwrap();
        assert!(p2.angle_deg_to(&Pose::from_center(&q, &p2.center())) < 1e-6);
    }

    #[test]
    fn uav_keeps_altitude_and_phone_outside_map() {
        let crs = Crs::parse("EPSG:4547").unwrap();
        let s = SensorPrior {
            latitude_deg: 22.5,
            longitude_deg: 114.05,
            altitude_m: Some(120.0),
            heading_deg: 45.0,
            pitch_deg: Some(-90.0),
            ..Default::default()
        };
        let origin = Vector3::new(500_000.0, 2_490_000.0, 0.0);
        let never = |_: f64, _: f64| -> Result<Option<f64>> { panic!("not called for a UAV") };
        let p = prior_pose(&s, &crs, origin, PriorKind::Uav, &never).unwrap();
        assert!((p.center().z - 120.0).abs() < 1e-12);
        assert!((p.forward() - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9);
        let outside = |_: f64, _: f64| -> Result<Option<f64>> { Ok(None) };
        assert!(matches!(
            prior_pose(&s, &crs, origin, PriorKind::default(), &outside),
            Err(Error::PriorOutsideMap(_))
        ));
        let s_no_alt = SensorPrior { altitude_m: None, ..s };
        assert!(matches!(
            prior_pose(&s_no_alt, &crs, origin, PriorKind::Uav, &never),
            Err(Error::InvalidArgument(_))
        ));
        let nan_surface = |_: f64, _: f64| -> Result<Option<f64>> { Ok(Some(f64::NAN)) };
        assert!(prior_pose(&s, &crs, origin, PriorKind::default(), &nan_surface).is_err());
    }

    #[test]
    fn bad_sensor_input_is_invalid_argument() {
        let crs = Crs::parse("EPSG:32650").unwrap();
        let ok = SensorPrior {
            latitude_deg: 40.0,
            longitude_deg: 117.0,
            ..Default::default()
        };
        assert!(prior_pose(&ok, &crs, Vector3::zeros(), PriorKind::default(), &flat(0.0)).is_ok());
        let bad = [
            SensorPrior {
                latitude_deg: f64::NAN,
                ..ok
            },
            SensorPrior {
                latitude_deg: 90.5,
                ..ok
            },
            SensorPrior {
                heading_deg: f64::NAN,
                ..ok
            },
            SensorPrior {
                gravity: Some([0.0; 3]),
                ..ok
            },
            SensorPrior {
                gravity: Some([0.0, f64::NAN, 1.0]),
                ..ok
            },
            SensorPrior {
                gravity: Some([0.0, -1.0, 0.0]),
                pitch_deg: Some(1.0),
                ..ok
            },
            SensorPrior {
                pitch_deg: Some(91.0),
                ..ok
            },
            SensorPrior {
                roll_deg: Some(f64::INFINITY),
                ..ok
            },
            SensorPrior {
                altitude_m: Some(f64::NAN),
                ..ok
            },
        ];
        for b in bad {
            let r = prior_pose(&b, &crs, Vector3::zeros(), PriorKind::default(), &flat(0.0));
            assert!(matches!(r, Err(Error::InvalidArgument(_))), "{b:?}: {r:?}");
        }
        let r = prior_pose(
            &ok,
            &crs,
            Vector3::new(f64::NAN, 0.0, 0.0),
            PriorKind::default(),
            &flat(0.0),
        );
        assert!(matches!(r, Err(Error::InvalidArgument(_))));
        let r = prior_pose(
            &ok,
            &crs,
            Vector3::zeros(),
            PriorKind::Phone {
                height_above_ground_m: f64::NAN,
            },
            &flat(0.0),
        );
        assert!(matches!(r, Err(Error::InvalidArgument(_))));
        // Far outside the zone: the projection refuses.
        let far = SensorPrior {
            longitude_deg: 10.0,
            ..ok
        };
        assert!(matches!(
            prior_pose(&far, &crs, Vector3::zeros(), PriorKind::default(), &flat(0.0)),
            Err(Error::InvalidArgument(_))
        ));
    }
}
