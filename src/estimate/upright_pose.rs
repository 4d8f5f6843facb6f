//! Gravity-known absolute pose by LO-RANSAC: the upright two-point solver ([`super::up2p`]) on
//! minimal samples of two, MSAC scoring of the reprojection error, local optimisation by
//! truncated-loss LM in 4 DoF (yaw about world up and translation, so the known gravity is kept)
//! and a final robust refinement on the inliers, also in 4 DoF.
//!
//! Gravity is given as world up (+Z) expressed in camera coordinates, `u = R·e_z` (e.g. minus
//! the normalised accelerometer reading of a camera at rest, rotated into the OpenCV camera
//! axes). Any rotation `R_tilt` with `R_tilt·e_z = u` parametrises the poses as
//! `R = R_tilt·R_z(θ)`; the yaw `θ` absorbs the choice of `R_tilt`.

use super::absolute_pose::AbsolutePoseResult;
use super::ransac::{ransac, Estimator, RansacOptions, ScoreOutcome, SprtTest};
use super::refine::{
    check_correspondences, normalise_points, polish_on_inliers, refine_core_axis, reprojection_sq, Loss,
    LossKind, RefineOptions,
};
use super::reprojection_score::ReprojectionData;
use super::up2p::up2p;
use super::PoseRt;
use crate::camera::Camera;
use crate::error::{Error, Result};
use nalgebra::{Matrix3, Vector2, Vector3};

/// Options of [`estimate_upright_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct UprightPoseOptions {
    /// RANSAC options; `threshold_px` is the reprojection-error inlier threshold.
    pub ransac: RansacOptions,
    /// LM iterations of each local optimisation inside RANSAC.
    pub lo_iterations: usize,
    /// Final refinement on the inliers (skipped when `final_refine` is false).
    pub refine: RefineOptions,
    pub final_refine: bool,
}

impl Default for UprightPoseOptions {
    fn default() -> Self {
        UprightPoseOptions {
            // Same margins as the P3P estimator: two-point samples are cheap, the ×3 on the
            // stopping rule costs little and guards the high-outlier end.
            ransac: RansacOptions {
                trials_mult: 3.0,
                ..RansacOptions::default()
            },
            lo_iterations: 25,
            refine: RefineOptions {
                loss: LossKind::Huber,
                loss_scale_px: 2.0,
                max_iterations: 50,
                gradient_tol: 1e-14,
                step_tol: 1e-12,
            },
            final_refine: true,
        }
    }
}

impl UprightPoseOptions {
    /// Checks the ranges of every field.
    pub fn validate(&self) -> Result<()> {
        self.ransac.validate()?;
        self.refine.validate()?;
        if self.lo_iterations == 0 {
            return Err(Error::invalid("lo_iterations must be positive"));
        }
        Ok(())
    }
}

/// A tilt rotation with `R_tilt·e_z = up` (`up` unit): the columns `(x, y, up)` with `x` any
/// unit vector orthogonal to `up` and `y = up × x` (so `x × y = up`, a proper rotation). Which
/// `x` does not matter: the yaw absorbs it.
fn tilt_from_up(up: &Vector3<f64>) -> Matrix3<f64> {
    let a = if up.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x = (a - up * up.dot(&a)).normalize();
    let y = up.cross(&x);
    Matrix3::from_columns(&[x, y, *up])
}

/// The up2p estimator on normalised coordinates.
struct UprightEstimator<'a> {
    xs: &'a [Vector2<f64>],
    xw: &'a [Vector3<f64>],
    // Camera bearings (unit).
    bearings: Vec<Vector3<f64>>,
    r_tilt: Matrix3<f64>,
    up: Vector3<f64>,
    // The data in score order for the scoring kernel.
    scored: ReprojectionData,
    th_sq: f64,
    lo_iterations: usize,
    final_iterations: usize,
}

impl Estimator for UprightEstimator<'_> {
    type Model = PoseRt;
    const SAMPLE_SIZE: usize = 2;
    const MAX_MODELS: usize = 2;

    fn num_data(&self) -> usize {
        self.xs.len()
    }
    fn threshold_sq(&self) -> f64 {
        self.th_sq
    }
    fn minimal_solve(&mut self, s: &[usize], models: &mut Vec<PoseRt>) {
        let y = [self.bearings[s[0]], self.bearings[s[1]]];
        let x = [self.xw[s[0]], self.xw[s[1]]];
        up2p(&y, &x, &self.r_tilt, models);
    }
    fn sample_ok(&self, s: &[usize]) -> bool {
        // Two copies of one world point (or of one bearing) do not fix the yaw.
        (self.xw[s[0]] - self.xw[s[1]]).norm_squared() > 1e-18
            && self.bearings[s[0]].dot(&self.bearings[s[1]]) < 1.0 - 1e-14
    }
    #[inline(always)]
    fn residual_sq(&self, m: &PoseRt, i: usize) -> f64 {
        reprojection_sq(m, &self.xw[i], &self.xs[i])
    }
    fn set_score_order(&mut self, order: &[u32]) {
        self.scored.set_order(self.xw, self.xs, order);
    }
    #[inline(always)]
    fn score_block(&self, m: &PoseRt, pos: usize, idx: &[u32], th_sq: f64) -> (usize, f64) {
        self.scored.score_block(m, pos, idx.len(), th_sq)
    }
    #[inline(always)]
    fn score_model(&self, m: &PoseRt, order: &[u32], th_sq: f64, bound: f64, test: Option<&SprtTest>) -> ScoreOutcome {
        self.scored.score_model(m, order.len(), th_sq, bound, test)
    }
    fn refine(&mut self, m: &PoseRt, final_pass: bool) -> Option<PoseRt> {
        let loss = Loss {
            kind: LossKind::Truncated,
            scale: self.th_sq.sqrt(),
        };
        let iters = if final_pass {
            self.final_iterations
        } else {
            self.lo_iterations
        };
        let c = refine_core_axis(
            m,
            self.xs,
            self.xw,
            &loss,
            iters,
            1e-16,
            1e-12,
            Some(&self.up),
            None,
        );
        if c.num_used < 2 {
            return None;
        }
        Some(c.pose)
    }
}

/// Robust absolute pose with known gravity from 2D pixels and 3D world points (world +Z up).
/// `world_up_in_camera` is the world +Z axis in camera coordinates (`R·e_z`, any positive
/// length). Only the yaw and the translation are estimated; the returned rotation keeps
/// `R·e_z = up` exactly. Errors: mismatched lengths, fewer than 3 correspondences, non-finite
/// values, a zero or non-finite up vector, invalid options, or no pose found.
pub fn estimate_upright_pose(
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    world_up_in_camera: &Vector3<f64>,
    camera: &Camera,
    opts: &UprightPoseOptions,
) -> Result<AbsolutePoseResult> {
    opts.validate()?;
    check_correspondences(points2d_px, points3d, 3)?;
    let n_up = world_up_in_camera.norm();
    if !(n_up > 1e-12 && n_up.is_finite()) {
        return Err(Error::invalid(format!(
            "world_up_in_camera ({}, {}, {}) must be finite and non-zero",
            world_up_in_camera.x, world_up_in_camera.y, world_up_in_camera.z
        )));
    }
    let up = world_up_in_camera / n_up;
    let xs = normalise_points(points2d_px, camera)?;
    let f = camera.mean_focal();
    let th = opts.ransac.threshold_px / f;
    let mut est = UprightEstimator {
        xs: &xs,
        xw: points3d,
        bearings: xs
            .iter()
            .map(|x| Vector3::new(x.x, x.y, 1.0).normalize())
            .collect(),
        r_tilt: tilt_from_up(&up),
        up,
        scored: ReprojectionData::new(),
        th_sq: th * th,
        lo_iterations: opts.lo_iterations,
        final_iterations: opts.refine.max_iterations,
    };
    let out = ransac(&mut est, &opts.ransac, None)?;
    let Some(mut model) = out.model else {
        return Err(Error::Degenerate(
            "upright pose: no minimal sample gave a pose".into(),
        ));
    };
    let mut stats = out.stats;
    let mut inliers = out.inliers;
    if opts.final_refine && stats.num_inliers >= 3 {
        polish_on_inliers(&mut model, &xs, points3d, &mut inliers, &mut stats, &opts.refine, f, est.th_sq, 3, Some(&up));
    }
    let pose = model.to_pose()?;
    if !pose.is_finite() {
        return Err(Error::Numerical("upright pose is not finite".into()));
    }
    Ok(AbsolutePoseResult {
        pose,
        num_inliers: stats.num_inliers,
        inliers,
        stats,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;
    use crate::pose::Pose;
    use nalgebra::{Rotation3, UnitQuaternion};

    /// A camera tilted by up to ~20° with random yaw; the first `outlier_ratio·n` pixels are
    /// random.
    fn problem(
        n: usize,
        outlier_ratio: f64,
        noise: f64,
        seed: u64,
    ) -> (Pose, Camera, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let mut rng = SplitMix64::new(seed);
        let cam = Camera::pinhole(1024, 768, 800.0, 800.0, 512.0, 384.0).unwrap();
        // Camera looking horizontally (+z_cam ≈ world +Y) with roll/pitch noise and random yaw.
        let level = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        let tilt =
            Rotation3::from_euler_angles(rng.normal() * 0.2, rng.normal() * 0.2, 0.0).into_inner();
        let yaw =
            Rotation3::from_axis_angle(&Vector3::z_axis(), rng.uniform() * 6.283).into_inner();
        let r = tilt * level * yaw;
        let t = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 5.0;
        let gt = Pose::new(UnitQuaternion::from_matrix(&r), t);
        let (mut x2, mut x3) = (Vec::new(), Vec::new());
        for i in 0..n {
            let px = Vector2::new(rng.uniform() * 1024.0, rng.uniform() * 768.0);
            let b = cam.unproject(&px).unwrap();
            x3.push(
                gt.inverse()
                    .transform(&(b / b.z * (5.0 + 60.0 * rng.uniform()))),
            );
            let q = if (i as f64) < outlier_ratio * n as f64 {
                Vector2::new(rng.uniform() * 1024.0, rng.uniform() * 768.0)
            } else {
                px + Vector2::new(rng.normal(), rng.normal()) * noise
            };
            x2.push(q);
        }
        (gt, cam, x2, x3)
    }

    fn up_of(p: &Pose) -> Vector3<f64> {
        p.rotation() * Vector3::z()
    }

    #[test]
    fn exact_data_gives_the_exact_pose() {
        for seed in 1..6 {
            let (gt, cam, x2, x3) = problem(60, 0.0, 0.0, seed);
            let r =
                estimate_upright_pose(&x2, &x3, &up_of(&gt), &cam, &UprightPoseOptions::default())
                    .unwrap();
            let dr = (r.pose.rotation() - gt.rotation()).amax();
            let dt = (r.pose.t - gt.t).amax();
            assert!(dr < 1e-9 && dt < 1e-9, "seed {seed}: R {dr:e} t {dt:e}");
            assert_eq!(r.num_inliers, 60);
        }
    }

    #[test]
    fn outliers_are_rejected_and_gravity_is_kept() {
        let (gt, cam, x2, x3) = problem(600, 0.8, 1.0, 7);
        let up = up_of(&gt);
        let r = estimate_upright_pose(&x2, &x3, &up, &cam, &UprightPoseOptions::default()).unwrap();
        assert!(
            r.pose.center_dist_to(&gt) < 0.1 && r.pose.angle_deg_to(&gt) < 0.1,
            "{} m {}°",
            r.pose.center_dist_to(&gt),
            r.pose.angle_deg_to(&gt)
        );
        // The refinement turns about up only: gravity is unchanged to rounding.
        assert!((up_of(&r.pose) - up).amax() < 1e-12);
        let true_in = r.inliers[480..].iter().filter(|&&b| b).count();
        let false_in = r.inliers[..480].iter().filter(|&&b| b).count();
        assert!(true_in >= 115, "{true_in} of 120");
        assert!(false_in < 15, "{false_in}");
        // Far fewer samples than the 3-point rule would need at 20 % inliers.
        assert!(r.stats.iterations < 5_000, "{:?}", r.stats);
    }

    #[test]
    fn same_seed_same_result() {
        let (gt, cam, x2, x3) = problem(400, 0.6, 1.5, 8);
        let o = UprightPoseOptions::default();
        let a = estimate_upright_pose(&x2, &x3, &up_of(&gt), &cam, &o).unwrap();
        let b = estimate_upright_pose(&x2, &x3, &up_of(&gt), &cam, &o).unwrap();
        assert_eq!(a.pose, b.pose);
        assert_eq!(a.inliers, b.inliers);
        assert_eq!(a.stats.iterations, b.stats.iterations);
        let mut o2 = o.clone();
        o2.ransac.seed = 99;
        let c = estimate_upright_pose(&x2, &x3, &up_of(&gt), &cam, &o2).unwrap();
        assert!(c.pose.center_dist_to(&a.pose) < 0.02);
    }

    #[test]
    fn bad_input_is_an_error() {
        let (gt, cam, x2, x3) = problem(20, 0.0, 0.0, 9);
        let up = up_of(&gt);
        let o = UprightPoseOptions::default();
        assert!(estimate_upright_pose(&x2[..2], &x3[..2], &up, &cam, &o).is_err());
        assert!(estimate_upright_pose(&x2, &x3[..10], &up, &cam, &o).is_err());
        let mut bad = x3.clone();
        bad[3].z = f64::NAN;
        assert!(estimate_upright_pose(&x2, &bad, &up, &cam, &o).is_err());
        let mut bad2 = x2.clone();
        bad2[1].y = f64::INFINITY;
        assert!(estimate_upright_pose(&bad2, &x3, &up, &cam, &o).is_err());
        assert!(estimate_upright_pose(&x2, &x3, &Vector3::zeros(), &cam, &o).is_err());
        let nan_up = Vector3::new(f64::NAN, 0.0, 1.0);
        assert!(estimate_upright_pose(&x2, &x3, &nan_up, &cam, &o).is_err());
        let mut bo = o.clone();
        bo.lo_iterations = 0;
        assert!(bo.validate().is_err());
        assert!(estimate_upright_pose(&x2, &x3, &up, &cam, &bo).is_err());
        let mut bo = o.clone();
        bo.ransac.threshold_px = -1.0;
        assert!(estimate_upright_pose(&x2, &x3, &up, &cam, &bo).is_err());
        // One world point seen twenty times: every sample is rejected, no pose.
        let same = vec![x3[0]; 20];
        assert!(estimate_upright_pose(&x2, &same, &up, &cam, &o).is_err());
    }

    #[test]
    fn tilt_from_up_maps_e_z_onto_up() {
        for up in [
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::new(0.1, -0.9, 0.3).normalize(),
            Vector3::z(),
            -Vector3::z(),
        ] {
            let r = tilt_from_up(&up);
            assert!((r * Vector3::z() - up).amax() < 1e-12, "{up:?}");
            assert!((r.transpose() * r - Matrix3::identity()).amax() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
    }
}
