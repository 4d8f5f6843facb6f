//! Lifting 2-D matches to 2-D–3-D correspondences through a render's depth.
//!
//! Points are not lifted where the depth is undefined (sky), jumps within the 3×3 pixel
//! neighbourhood (a silhouette: the keypoint may belong to either side), or where the surface is
//! seen at a grazing angle (depth is ill-conditioned there).

use crate::pose::Pose;
use crate::render::Rendered;
use nalgebra::{Vector2, Vector3};

/// Why lifting rejected a point (counted in diagnostics).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LiftStats {
    pub lifted: usize,
    pub no_depth: usize,
    pub discontinuity: usize,
    pub grazing: usize,
}

/// World point seen at render pixel `px` (COLMAP convention), or the reason it is not usable.
pub fn lift_point(
    r: &Rendered,
    pose: &Pose,
    px: &Vector2<f64>,
    max_jump_ratio: f64,
    min_view_cos: f64,
    stats: &mut LiftStats,
) -> Option<Vector3<f64>> {
    let (w, h) = (r.width as i64, r.height as i64);
    let ix = px.x.floor() as i64;
    let iy = px.y.floor() as i64;
    if ix < 0 || iy < 0 || ix >= w || iy >= h || r.depth.len() != (w * h) as usize {
        stats.no_depth += 1;
        return None;
    }
    let d0 = r.depth[(iy * w + ix) as usize] as f64;
    if !(d0.is_finite() && d0 > 0.0) {
        stats.no_depth += 1;
        return None;
    }
    let (mut lo, mut hi) = (d0, d0);
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (x, y) = (ix + dx, iy + dy);
            if x < 0 || y < 0 || x >= w || y >= h {
                continue;
            }
            let d = r.depth[(y * w + x) as usize] as f64;
            if !d.is_finite() {
                stats.discontinuity += 1;
                return None;
            }
            lo = lo.min(d);
            hi = hi.max(d);
        }
    }
    if hi > lo * (1.0 + max_jump_ratio) {
        stats.discontinuity += 1;
        return None;
    }
    let bearing = r.camera.unproject(px)?;
    if !(bearing.z > 1e-9) {
        stats.no_depth += 1;
        return None;
    }
    // Bilinear depth would blur across tiny steps; the nearest pixel centre is what was rendered.
    let x_cam = bearing * (d0 / bearing.z);
    if r.normals.len() == r.depth.len() && min_view_cos > 0.0 {
        let n = r.normals[(iy * w + ix) as usize];
        let n_world = Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64);
        let ray_world = pose.q.inverse() * bearing;
        if n_world.dot(&ray_world).abs() < min_view_cos * n_world.norm().max(1e-12) {
            stats.grazing += 1;
            return None;
        }
    }
    stats.lifted += 1;
    Some(pose.q.inverse() * (x_cam - pose.t))
}
