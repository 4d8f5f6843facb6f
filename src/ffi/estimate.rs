//! Robust estimators through the C ABI.

use super::*;
use crate::estimate::{self, AbsolutePoseOptions, RansacOptions, RansacStats, UprightPoseOptions};
use nalgebra::{Vector2, Vector3};

/// RANSAC options (NULL wherever accepted: the defaults).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_ransac_config {
    /// `sizeof(rl_ransac_config)`.
    pub struct_size: u32,
    /// Inlier threshold in pixels.
    pub threshold_px: f64,
    pub max_iterations: u32,
    pub min_iterations: u32,
    pub confidence: f64,
    pub seed: u64,
    /// 1: local optimisation whenever the best model improves (LO-RANSAC).
    pub local_optimization: i32,
}

/// Statistics of a RANSAC run.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default)]
pub struct rl_ransac_stats {
    pub iterations: u32,
    pub num_inliers: u32,
    pub inlier_ratio: f64,
    pub refinements: u32,
    pub model_score: f64,
    pub time_ms: f64,
}

/// Fills `*config` with the defaults.
#[no_mangle]
pub unsafe extern "C" fn rl_ransac_config_default(config: *mut rl_ransac_config) -> rl_status {
    guard(|| {
        let c = arg_mut(config, "config")?;
        let d = RansacOptions::default();
        *c = rl_ransac_config {
            struct_size: std::mem::size_of::<rl_ransac_config>() as u32,
            threshold_px: d.threshold_px,
            max_iterations: d.max_iterations.min(u32::MAX as usize) as u32,
            min_iterations: d.min_iterations.min(u32::MAX as usize) as u32,
            confidence: d.confidence,
            seed: d.seed,
            local_optimization: d.lo as i32,
        };
        Ok(())
    })
}

unsafe fn ransac_options(c: *const rl_ransac_config) -> FfiResult<RansacOptions> {
    let mut o = RansacOptions::default();
    if let Some(c) = c.as_ref() {
        if c.struct_size as usize != std::mem::size_of::<rl_ransac_config>() {
            return err(RL_ERR_VERSION_MISMATCH, format!("rl_ransac_config.struct_size {} != {}", c.struct_size, std::mem::size_of::<rl_ransac_config>()));
        }
        o.threshold_px = c.threshold_px;
        o.max_iterations = c.max_iterations as usize;
        o.min_iterations = c.min_iterations as usize;
        o.confidence = c.confidence;
        o.seed = c.seed;
        o.lo = c.local_optimization != 0;
    }
    o.validate()?;
    Ok(o)
}

fn stats_out(s: &RansacStats) -> rl_ransac_stats {
    rl_ransac_stats {
        iterations: s.iterations as u32,
        num_inliers: s.num_inliers as u32,
        inlier_ratio: s.inlier_ratio,
        refinements: s.refinements as u32,
        model_score: s.model_score,
        time_ms: s.time_ms,
    }
}

unsafe fn points2(p: *const f64, n: usize, name: &str) -> FfiResult<Vec<Vector2<f64>>> {
    let s = arg_slice(p, n.checked_mul(2).ok_or_else(|| FfiError { status: RL_ERR_INVALID_ARGUMENT, message: "n too large".into() })?, name)?;
    Ok(s.chunks_exact(2).map(|c| Vector2::new(c[0], c[1])).collect())
}

/// The `n` correspondences of the PnP entry points (`points2d` n×2, `points3d` n×3).
unsafe fn correspondences(points2d: *const f64, points3d: *const f64, n: usize) -> FfiResult<(Vec<Vector2<f64>>, Vec<Vector3<f64>>)> {
    let x2 = points2(points2d, n, "points2d")?;
    let s3 = arg_slice(points3d, n.saturating_mul(3), "points3d")?;
    Ok((x2, s3.chunks_exact(3).map(|c| Vector3::new(c[0], c[1], c[2])).collect()))
}

/// Writes a PnP result to the caller's outputs (after every check has passed).
unsafe fn write_pose_result(r: &estimate::AbsolutePoseResult, pose_out: &mut rl_pose, inlier_mask: *mut u8, stats: *mut rl_ransac_stats) {
    *pose_out = rl_pose::from_pose(&r.pose);
    if !inlier_mask.is_null() {
        for (i, &b) in r.inliers.iter().enumerate() {
            *inlier_mask.add(i) = b as u8;
        }
    }
    if let Some(s) = stats.as_mut() {
        *s = stats_out(&r.stats);
    }
}

/// Absolute pose from `n` 2D-3D correspondences (`points2d` n×2 pixels, COLMAP convention;
/// `points3d` n×3 world) with LO-RANSAC (P3P + non-minimal refinement), a robust refinement on
/// the inliers (sets of at most 60 then grown by the points a refit brings inside the threshold,
/// where that lowers the MSAC score) and a maximum-likelihood polish (Gaussian inliers, uniform
/// outliers). Outputs: `pose` (required), `inlier_mask` (n bytes, optional), `stats` (optional);
/// written only on success.
#[no_mangle]
pub unsafe extern "C" fn rl_estimate_absolute_pose(
    points2d: *const f64,
    points3d: *const f64,
    n: usize,
    camera: *const rl_camera,
    config: *const rl_ransac_config,
    pose_out: *mut rl_pose,
    inlier_mask: *mut u8,
    stats: *mut rl_ransac_stats,
) -> rl_status {
    guard(|| {
        let (x2, x3) = correspondences(points2d, points3d, n)?;
        let cam = arg(camera, "camera")?.to_camera()?;
        let pose_out = arg_mut(pose_out, "pose_out")?;
        let opts = AbsolutePoseOptions { ransac: ransac_options(config)?, ..AbsolutePoseOptions::default() };
        let r = estimate::estimate_absolute_pose(&x2, &x3, &cam, &opts)?;
        write_pose_result(&r, pose_out, inlier_mask, stats);
        Ok(())
    })
}

/// Absolute pose with known gravity from `n` 2D-3D correspondences (added in 0.3.14; as
/// [`rl_estimate_absolute_pose`]; world +Z up): `world_up_in_camera` (3 doubles, any positive
/// length) is the world's up direction in camera coordinates (`R·e_z`; e.g. an accelerometer
/// reading at rest, which points up — iOS's gravity points down: negate it —, rotated into the
/// OpenCV camera axes). LO-RANSAC on the upright two-point solver, then the same refinement,
/// inlier growing and maximum-likelihood polish, all turning about up only: the returned rotation
/// keeps `R·e_z = up` (to rounding, ~1e-12) and only the yaw and the position are estimated (two points per sample instead of three, so far fewer iterations at high outlier
/// rates). Outputs as `rl_estimate_absolute_pose`; written only on success.
#[no_mangle]
pub unsafe extern "C" fn rl_estimate_upright_pose(
    points2d: *const f64,
    points3d: *const f64,
    n: usize,
    world_up_in_camera: *const f64,
    camera: *const rl_camera,
    config: *const rl_ransac_config,
    pose_out: *mut rl_pose,
    inlier_mask: *mut u8,
    stats: *mut rl_ransac_stats,
) -> rl_status {
    guard(|| {
        let (x2, x3) = correspondences(points2d, points3d, n)?;
        let u = arg_slice(world_up_in_camera, 3, "world_up_in_camera")?;
        let up = Vector3::new(u[0], u[1], u[2]);
        let cam = arg(camera, "camera")?.to_camera()?;
        let pose_out = arg_mut(pose_out, "pose_out")?;
        let opts = UprightPoseOptions { ransac: ransac_options(config)?, ..UprightPoseOptions::default() };
        let r = estimate::estimate_upright_pose(&x2, &x3, &up, &cam, &opts)?;
        write_pose_result(&r, pose_out, inlier_mask, stats);
        Ok(())
    })
}

/// Fundamental matrix from `n` matches (`points0`, `points1`: n×2 pixels) with LO-RANSAC
/// (7-point, normalised 8-point, Sampson error). `f_out`: 9 doubles, row-major, with
/// `x1ᵀ F x0 = 0`. `inlier_mask` and `stats` optional.
#[no_mangle]
pub unsafe extern "C" fn rl_estimate_fundamental(
    points0: *const f64,
    points1: *const f64,
    n: usize,
    config: *const rl_ransac_config,
    f_out: *mut f64,
    inlier_mask: *mut u8,
    stats: *mut rl_ransac_stats,
) -> rl_status {
    guard(|| {
        let x0 = points2(points0, n, "points0")?;
        let x1 = points2(points1, n, "points1")?;
        if f_out.is_null() {
            return err(RL_ERR_NULL_POINTER, "f_out is NULL");
        }
        let r = estimate::estimate_fundamental(&x0, &x1, &ransac_options(config)?)?;
        for i in 0..3 {
            for j in 0..3 {
                *f_out.add(3 * i + j) = r.f[(i, j)];
            }
        }
        if !inlier_mask.is_null() {
            for (i, &b) in r.inliers.iter().enumerate() {
                *inlier_mask.add(i) = b as u8;
            }
        }
        if let Some(s) = stats.as_mut() {
            *s = stats_out(&r.stats);
        }
        Ok(())
    })
}
