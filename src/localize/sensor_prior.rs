//! A sensor prior (GNSS position, compass heading, camera pitch and roll) as the localizer's
//! start pose on a map: the map's CRS turns the position and heading into map coordinates
//! (meridian convergence, a datum shift where the CRS states one), and the profile's height rule
//! gives the height — a phone stands on the ground near its position (as the pipeline places
//! every phone prior, see [`super::ground`]), a UAV keeps its altitude.

use super::config::{HeightMode, LocalizerConfig};
use super::ground::stand_z_near;
use crate::error::{Error, Result};
use crate::geo::{prior_pose, Crs, PriorKind, SensorPrior};
use crate::pose::Pose;
use crate::render::Map;
use nalgebra::Vector3;

/// The CRS of `map`'s world coordinates: `crs` when given (an `EPSG:` code, `ENU:lat,lon[,h]` or
/// WKT text; for a map whose file carries no georeference), else the map's own (`metadata.xml`'s
/// `<SRS>`, an Earth-centred tileset's ENU frame).
pub fn map_crs(map: &Map, crs: Option<&str>) -> Result<Crs> {
    match (crs, &map.mesh().georef) {
        (Some(text), _) => Crs::parse(text),
        (None, Some(g)) if !g.srs.trim().is_empty() => Crs::parse(&g.srs),
        _ => Err(Error::invalid(
            "the map has no georeference (no metadata.xml SRS, not an Earth-centred tileset): give its CRS (CLI --crs, rl_sensor_prior.crs, Python crs=)",
        )),
    }
}

/// The prior pose (world-to-camera, map coordinates) of `sensor` on `map` in `crs`, placed by
/// `cfg`'s height rule. A phone's altitude is not used; a UAV needs one.
pub fn prior_from_sensors(map: &Map, crs: &Crs, sensor: &SensorPrior, cfg: &LocalizerConfig) -> Result<Pose> {
    match cfg.height {
        HeightMode::KeepPrior => prior_pose(sensor, crs, Vector3::zeros(), PriorKind::Uav, &|_, _| Ok(None)),
        HeightMode::AboveSurface { height_m } => {
            let surface = |x: f64, y: f64| -> Result<Option<f64>> {
                Ok(stand_z_near(map, x, y, cfg.ground_radius_m, cfg.object_min_height_m)?.map(|(z, _)| z))
            };
            prior_pose(sensor, crs, Vector3::zeros(), PriorKind::Phone { height_above_ground_m: height_m }, &surface)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geo::{ypr_deg_from_rotation, Geodetic};
    use crate::mesh::{Georef, Mesh};
    use crate::render::MapOptions;

    /// A flat square of ±200 m at z = 12 about a UTM position, with that georeference.
    fn utm_plane() -> (Map, Crs) {
        let crs = Crs::parse("EPSG:32650").unwrap();
        let c = crs.from_geodetic(&Geodetic::new(30.5, 114.3, 0.0).unwrap()).unwrap();
        let mut m = Mesh::default();
        m.origin = Vector3::new(c.x.round(), c.y.round(), 0.0);
        for (x, y) in [(-200.0, -200.0), (200.0, -200.0), (200.0, 200.0), (-200.0, 200.0)] {
            m.positions.push([x as f32, y as f32, 12.0]);
        }
        m.triangles.extend([[0, 1, 2], [0, 2, 3]]);
        m.georef = Some(Georef { srs: "EPSG:32650".into(), srs_origin: [0.0; 3] });
        (Map::from_mesh(m, &MapOptions::default()).unwrap(), crs)
    }

    #[test]
    fn phone_on_the_ground_uav_at_its_altitude() {
        let (map, crs) = utm_plane();
        assert_eq!(map_crs(&map, None).unwrap(), crs);
        let s = SensorPrior {
            latitude_deg: 30.5,
            longitude_deg: 114.3003,
            altitude_m: Some(80.0),
            heading_deg: 45.0,
            pitch_deg: Some(-30.0),
            roll_deg: Some(2.0),
            ..SensorPrior::default()
        };
        let phone = prior_from_sensors(&map, &crs, &s, &LocalizerConfig::phone()).unwrap();
        let uav = prior_from_sensors(&map, &crs, &s, &LocalizerConfig::uav()).unwrap();
        assert!((phone.center().z - 13.5).abs() < 1e-6, "{}", phone.center().z);
        assert!((uav.center().z - 80.0).abs() < 1e-9);
        let want = crs.from_geodetic(&Geodetic::new(30.5, 114.3003, 0.0).unwrap()).unwrap();
        assert!((uav.center().xy() - want.xy()).norm() < 1e-6);
        // The heading in the grid: true heading − convergence (about −1.35° here, west of 117°E).
        let gamma = match crs {
            Crs::Projected { tm, .. } => tm.convergence_deg(30.5, 114.3003).unwrap(),
            _ => unreachable!(),
        };
        let (yaw, pitch, roll) = ypr_deg_from_rotation(&uav.q);
        assert!((yaw - (45.0 - gamma)).abs() < 1e-9 && (pitch + 30.0).abs() < 1e-9 && (roll - 2.0).abs() < 1e-9, "{yaw} {pitch} {roll}");
    }

    #[test]
    fn missing_georeference_altitude_or_map_is_an_error() {
        let (mut map, crs) = utm_plane();
        let s = SensorPrior { latitude_deg: 30.5, longitude_deg: 114.3003, ..SensorPrior::default() };
        assert!(matches!(prior_from_sensors(&map, &crs, &s, &LocalizerConfig::uav()), Err(Error::InvalidArgument(_))));
        let far = SensorPrior { longitude_deg: 114.4, ..s };
        assert!(matches!(prior_from_sensors(&map, &crs, &far, &LocalizerConfig::phone()), Err(Error::PriorOutsideMap(_))));
        // The caller's CRS wins; none at all is an error naming the flag.
        assert!(matches!(map_crs(&map, Some("EPSG:2154")).unwrap(), Crs::Defined { .. }));
        map = { let mut m = map.mesh().clone(); m.georef = None; Map::from_mesh(m, &MapOptions::default()).unwrap() };
        assert!(map_crs(&map, None).unwrap_err().to_string().contains("--crs"));
        assert!(matches!(map_crs(&map, Some("EPSG:4326")), Err(Error::Unsupported(_))));
    }
}
