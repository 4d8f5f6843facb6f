//! Where a phone stands: the ground near the prior's x-y.
//!
//! The paper puts a phone 1.5 m above the map surface under the GPS position. In a
//! photogrammetry city model that surface is often not the ground: GPS error of a few metres
//! puts the position on a tree (a blob down to the ground), a parked car, a kiosk or the edge of
//! a roof, and the seeds start metres too high. A pedestrian stands on open ground, and within
//! the seeds' radius there nearly always is some: the lowest layer of surface heights sampled
//! over the disc, as a plane (streets slope), is that ground.

use crate::error::Result;
use crate::render::Map;

/// The surface right under the prior and the ground near it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroundEstimate {
    /// Height of the first surface under the prior's x-y (the paper's rule); `None` over a hole.
    pub surface_z: Option<f64>,
    /// The ground under the prior's x-y: the plane through the lowest layer of surface heights
    /// sampled over the disc, never above `surface_z`.
    pub ground_z: f64,
    /// Samples over the disc that hit the map, and how many of them form the ground layer.
    pub samples: usize,
    pub ground_samples: usize,
}

impl GroundEstimate {
    /// The surface under the prior stands more than `min_m` above the ground: the prior is on
    /// an object (or there is no surface right under it).
    pub fn on_object(&self, min_m: f64) -> bool {
        self.surface_z.is_none_or(|s| s - self.ground_z > min_m)
    }

    /// Where a phone stands: the ground when the prior is on an object (with the object's
    /// surface as the height still worth trying, when there is one), else the surface under the
    /// prior, as the paper does. With a zero search radius the ground is that surface, so this
    /// is the paper's rule.
    pub fn stand_z(&self, min_m: f64) -> (f64, Option<f64>) {
        match self.surface_z {
            Some(s) if !self.on_object(min_m) => (s, None),
            alt => (self.ground_z, alt),
        }
    }
}

/// Samples per disc radius (a square grid of spacing radius / 6: about 113 rays in the disc).
const STEPS_PER_RADIUS: i32 = 6;
/// The share of the lowest sample heights that anchors the ground layer.
const LOW_QUANTILE: f64 = 0.1;
/// Steeper fitted ground is not a street (stairs, a ramp, a mixed layer): the layer's median.
const MAX_SLOPE: f64 = 0.3;

/// The ground near world `(x, y)` from surface heights over a disc of `radius_m`; samples higher
/// than `layer_m` above the low quantile are objects. `None` when no sample hits the map.
pub fn ground_near(map: &Map, x: f64, y: f64, radius_m: f64, layer_m: f64) -> Result<Option<GroundEstimate>> {
    if !((0.0..=1000.0).contains(&radius_m) && layer_m >= 0.0 && layer_m.is_finite()) {
        return Err(crate::error::Error::invalid(format!(
            "ground search radius must be in [0, 1000] m and the object height ≥ 0, got {radius_m} and {layer_m}"
        )));
    }
    let surface_z = map.surface_height(x, y)?;
    let step = radius_m / STEPS_PER_RADIUS as f64;
    let mut pts: Vec<[f64; 3]> = Vec::with_capacity(((2 * STEPS_PER_RADIUS + 1) * (2 * STEPS_PER_RADIUS + 1)) as usize);
    if radius_m > 0.0 {
        for j in -STEPS_PER_RADIUS..=STEPS_PER_RADIUS {
            for i in -STEPS_PER_RADIUS..=STEPS_PER_RADIUS {
                if i * i + j * j > STEPS_PER_RADIUS * STEPS_PER_RADIUS {
                    continue;
                }
                let (dx, dy) = (i as f64 * step, j as f64 * step);
                if let Some(z) = map.surface_height(x + dx, y + dy)? {
                    pts.push([dx, dy, z]);
                }
            }
        }
    }
    if pts.is_empty() {
        return Ok(surface_z.map(|z| GroundEstimate { surface_z, ground_z: z, samples: 0, ground_samples: 0 }));
    }
    let mut zs: Vec<f64> = pts.iter().map(|p| p[2]).collect();
    zs.sort_by(|a, b| a.total_cmp(b));
    let low = zs[((zs.len() - 1) as f64 * LOW_QUANTILE).round() as usize];
    let layer: Vec<[f64; 3]> = pts.iter().copied().filter(|p| p[2] <= low + layer_m).collect();
    let ground = fit_plane_at_origin(&layer).unwrap_or_else(|| {
        let mut lz: Vec<f64> = layer.iter().map(|p| p[2]).collect();
        lz.sort_by(|a, b| a.total_cmp(b));
        lz.get(lz.len() / 2).copied().unwrap_or(low)
    });
    let ground_z = surface_z.map_or(ground, |s| ground.min(s));
    Ok(Some(GroundEstimate { surface_z, ground_z, samples: pts.len(), ground_samples: layer.len() }))
}

/// Where a phone near world `(x, y)` stands and the object height still worth trying
/// ([`GroundEstimate::stand_z`] of [`ground_near`]); `None` when no sample hits the map.
pub fn stand_z_near(map: &Map, x: f64, y: f64, radius_m: f64, object_min_m: f64) -> Result<Option<(f64, Option<f64>)>> {
    Ok(ground_near(map, x, y, radius_m, object_min_m)?.map(|g| g.stand_z(object_min_m)))
}

/// Least-squares plane `z = a + b·x + c·y` through `pts`, evaluated at the origin; `None` when
/// the samples do not constrain it or it is steeper than `MAX_SLOPE`.
fn fit_plane_at_origin(pts: &[[f64; 3]]) -> Option<f64> {
    if pts.len() < 8 {
        return None;
    }
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for p in pts {
        let r = nalgebra::Vector3::new(1.0, p[0], p[1]);
        ata += r * r.transpose();
        atb += r * p[2];
    }
    let s = ata.cholesky()?.solve(&atb);
    let ok = s.iter().all(|v| v.is_finite()) && (s[1] * s[1] + s[2] * s[2]).sqrt() <= MAX_SLOPE;
    ok.then_some(s[0])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use crate::render::MapOptions;

    /// A sloped ground plane over [-20, 20]² with a box `h` high on [x0, x1] × [-2, 2].
    fn scene(slope: f64, h: f64, x0: f64, x1: f64) -> Map {
        let mut m = Mesh::default();
        let z = |x: f64, y: f64| slope * x + 0.02 * y;
        for (x, y) in [(-20.0, -20.0), (20.0, -20.0), (20.0, 20.0), (-20.0, 20.0)] {
            m.positions.push([x as f32, y as f32, z(x, y) as f32]);
        }
        m.triangles.extend([[0, 1, 2], [0, 2, 3]]);
        let b = m.positions.len() as u32;
        for (x, y) in [(x0, -2.0), (x1, -2.0), (x1, 2.0), (x0, 2.0)] {
            m.positions.push([x as f32, y as f32, (z(x, y) + h) as f32]);
        }
        m.triangles.extend([[b, b + 1, b + 2], [b, b + 2, b + 3]]);
        Map::from_mesh(m, &MapOptions::default()).expect("scene")
    }

    #[test]
    fn open_ground_is_the_surface_on_a_slope() {
        let map = scene(0.1, 3.0, 10.0, 14.0);
        let g = ground_near(&map, 0.0, 0.0, 5.0, 1.0).unwrap().unwrap();
        assert!((g.ground_z - g.surface_z.unwrap()).abs() < 1e-4, "{g:?}");
        assert!(!g.on_object(1.0));
        assert!(g.samples > 100);
    }

    #[test]
    fn a_prior_on_an_object_drops_to_the_ground_beside_it() {
        // A 3 m object under the prior on a 10 % slope: the ground is the slope's plane there.
        let map = scene(0.1, 3.0, -2.0, 2.5);
        let g = ground_near(&map, 0.0, 0.0, 5.0, 1.0).unwrap().unwrap();
        assert!((g.surface_z.unwrap() - 3.0).abs() < 1e-4, "{g:?}");
        assert!(g.ground_z.abs() < 1e-3, "{g:?}");
        assert!(g.on_object(1.0));
        assert_eq!(g.stand_z(1.0), (g.ground_z, g.surface_z));
        // Radius 0: the paper's rule, the surface itself.
        let g0 = ground_near(&map, 0.0, 0.0, 0.0, 1.0).unwrap().unwrap();
        assert_eq!(g0.ground_z, g0.surface_z.unwrap());
        assert!(!g0.on_object(1.0));
        assert_eq!(g0.stand_z(1.0), (g0.surface_z.unwrap(), None));
    }

    #[test]
    fn a_hole_under_the_prior_takes_the_ground_around_it() {
        // A flat street at z = 2 with a 2 m square hole around the origin.
        let mut m = Mesh::default();
        let xs = [-20.0f32, -1.0, 1.0, 20.0];
        for &y in &xs {
            for &x in &xs {
                m.positions.push([x, y, 2.0]);
            }
        }
        for j in 0..3u32 {
            for i in 0..3u32 {
                if (i, j) == (1, 1) {
                    continue;
                }
                let a = j * 4 + i;
                m.triangles.extend([[a, a + 1, a + 5], [a, a + 5, a + 4]]);
            }
        }
        let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
        let g = ground_near(&map, 0.0, 0.0, 5.0, 1.0).unwrap().unwrap();
        assert_eq!(g.surface_z, None);
        assert!((g.ground_z - 2.0).abs() < 1e-4 && g.on_object(1.0), "{g:?}");
        // The paper's rule finds nothing there.
        assert_eq!(ground_near(&map, 0.0, 0.0, 0.0, 1.0).unwrap(), None);
    }

    #[test]
    fn outside_the_map_and_nan() {
        let map = scene(0.0, 3.0, -2.0, 2.0);
        assert_eq!(ground_near(&map, 100.0, 100.0, 5.0, 1.0).unwrap(), None);
        assert!(ground_near(&map, f64::NAN, 0.0, 5.0, 1.0).is_err());
        assert!(ground_near(&map, 0.0, 0.0, f64::NAN, 1.0).is_err());
        assert!(ground_near(&map, 0.0, 0.0, 5.0, -1.0).is_err());
    }
}
