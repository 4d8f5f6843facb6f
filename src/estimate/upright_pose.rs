//! Gravity-known absolute pose by LO-RANSAC: the upright two-point solver ([`super::up2p`]) on
//! minimal samples of two, MSAC scoring of the reprojection error, local optimisation by
//! truncated-loss LM in 4 DoF (yaw about world up and translation, so the known gravity is kept)
//! and, as in [`super::absolute_pose`], a final robust refinement on the inliers, the growing of
//! small inlier sets and the maximum-likelihood (EM) polish, all in 4 DoF.
//!
//! Gravity is given as world up (+Z) expressed in camera coordinates, `u = R·e_z` (e.g. the
//! accelerometer reading of a camera at rest, which points up as in [`crate::geo::prior`] —
//! iOS's gravity points down: negate it —, rotated into the OpenCV camera axes). Any rotation
//! `R_tilt` with `R_tilt·e_z = u` parametrises the poses as `R = R_tilt·R_z(θ)`; the yaw `θ`
//! absorbs the choice of `R_tilt`.

use super::absolute_pose::AbsolutePoseResult;
use super::ransac::{ransac, Estimator, RansacOptions};
use super::refine::{
    check_correspondences, grow_inliers, normalise_points, polish_mixture, polish_on_inliers, refine_core_axis,
    Loss, LossKind, RefineOptions,
};
use super::reprojection_score::{reprojection_scoring_methods, ReprojectionData};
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
    /// Rounds of the maximum-likelihood polish after the final refinement (EM on Gaussian inliers
    /// and outliers uniform over the image, turning about up only); 0 turns it off. As in
    /// [`super::AbsolutePoseOptions::mixture_rounds`]: it uses the inliers a hard threshold cuts off.
    pub mixture_rounds: usize,
    /// After the final refinement, let points outside the threshold join small inlier sets where
    /// a 4-DoF refit brings them inside and lowers the MSAC score (as
    /// [`super::AbsolutePoseOptions::grow_inliers`]).
    pub grow_inliers: bool,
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
            mixture_rounds: 8,
            grow_inliers: true,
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
        if self.mixture_rounds > 100 {
            return Err(Error::invalid(format!("mixture_rounds must be at most 100, got {}", self.mixture_rounds)));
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

    reprojection_scoring_methods!();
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
    // About the points' centroid, as the 6-DoF estimator (a shift keeps the world's up).
    let (centred_points, origin) = super::centring::centred(points3d);
    let points3d = &centred_points[..];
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
        if opts.grow_inliers {
            grow_inliers(&mut model, &xs, points3d, &mut inliers, &mut stats, &opts.refine, f, est.th_sq, 3, Some(&up));
        }
        if opts.mixture_rounds > 0 {
            // The outliers' density: uniform over the image, in normalised units².
            let area = camera.width as f64 * camera.height as f64 / (f * f);
            polish_mixture(&mut model, &xs, points3d, &mut inliers, &mut stats, area, th, opts.mixture_rounds, Some(&up));
        }
    }
    let pose = super::centring::from_centred(&model.to_pose()?, &origin);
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
    use crate::estimate::refine::reprojection_sq;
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

    /// The 4-DoF least squares from the truth on the points `keep` takes (index, squared pixel
    /// distance to the true projection): the oracle the polish and the growing aim at.
    fn oracle(gt: &Pose, cam: &Camera, x2: &[Vector2<f64>], x3: &[Vector3<f64>], keep: impl Fn(usize, f64) -> bool) -> Pose {
        let truth = PoseRt::from_pose(gt);
        let f = cam.mean_focal();
        let xs = normalise_points(x2, cam).unwrap();
        let (k2, k3): (Vec<_>, Vec<_>) =
            (0..xs.len()).filter(|&i| keep(i, reprojection_sq(&truth, &x3[i], &xs[i]) * f * f)).map(|i| (xs[i], x3[i])).unzip();
        let up = up_of(gt);
        let loss = Loss { kind: LossKind::Trivial, scale: 1.0 };
        refine_core_axis(&truth, &k2, &k3, &loss, 50, 1e-16, 1e-14, Some(&up), None).pose.to_pose().unwrap()
    }

    /// The maximum-likelihood polish in 4 DoF must lower the median centre error at 2 px noise
    /// (where the 4 px threshold cuts 13 % of the inliers off), keep gravity exact and every
    /// inlier, bring the poses nearer the least squares on every true inlier, and change nothing on
    /// exact data.
    #[test]
    fn mixture_polish_lowers_the_error_at_2px_noise() {
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let on = UprightPoseOptions::default();
        let off = UprightPoseOptions { mixture_rounds: 0, ..on.clone() };
        let (mut e_on, mut e_off, mut o_on, mut o_off) = (Vec::new(), Vec::new(), 0.0, 0.0);
        for seed in 0..15 {
            let (gt, cam, x2, x3) = problem(600, 0.5, 2.0, 100 + seed);
            let up = up_of(&gt);
            let a = estimate_upright_pose(&x2, &x3, &up, &cam, &on).unwrap();
            let b = estimate_upright_pose(&x2, &x3, &up, &cam, &off).unwrap();
            assert!(a.num_inliers as f64 >= 0.99 * b.num_inliers as f64, "{} {}", a.num_inliers, b.num_inliers);
            assert_eq!(a.num_inliers, a.inliers.iter().filter(|&&v| v).count());
            assert!((up_of(&a.pose) - up).amax() < 1e-10, "gravity moved by {:e}", (up_of(&a.pose) - up).amax());
            e_on.push(a.pose.center_dist_to(&gt));
            e_off.push(b.pose.center_dist_to(&gt));
            // Every true inlier (the problem's outliers come first), however far its noise took it.
            let o = oracle(&gt, &cam, &x2, &x3, |i, _| i >= 300);
            o_on += a.pose.center_dist_to(&o);
            o_off += b.pose.center_dist_to(&o);
        }
        let (m_on, m_off) = (median(e_on), median(e_off));
        eprintln!("median centre error {:.2} mm polished, {:.2} mm not; mean distance to the oracle {:.3} / {:.3} mm",
            1e3 * m_on, 1e3 * m_off, 1e3 * o_on / 15.0, 1e3 * o_off / 15.0);
        assert!(m_on < 0.9 * m_off, "median centre error {m_on} with the polish, {m_off} without");
        assert!(o_on < 0.5 * o_off, "mean distance to the oracle {o_on} polished, {o_off} not");
        let (gt, cam, x2, x3) = problem(100, 0.3, 0.0, 9);
        let r = estimate_upright_pose(&x2, &x3, &up_of(&gt), &cam, &on).unwrap();
        assert!(r.pose.angle_deg_to(&gt) < 1e-9 && (r.pose.t - gt.t).norm() < 1e-9);
        assert!(UprightPoseOptions { mixture_rounds: 101, ..on }.validate().is_err());
    }

    /// With 15 inliers among 100 at 1 px noise, LO can leave a true inlier out. Growing must bring
    /// the poses nearer the 4-DoF least squares on the true inliers on the whole: over these 200
    /// problems it grew 3 sets, each nearer, and moved none away (at 10 % inliers, not tested here, two
    /// of three grown sets went 1–5 cm away: an outlier near its projection that a refit on ten points
    /// can pull inside is indistinguishable from an inlier; README, session 25).
    #[test]
    fn small_inlier_sets_are_grown_to_the_true_inliers() {
        let on = UprightPoseOptions { mixture_rounds: 0, ..UprightPoseOptions::default() };
        let off = UprightPoseOptions { grow_inliers: false, ..on.clone() };
        let (mut d_on, mut d_off, mut grown, mut nearer, mut away) = (0.0, 0.0, 0, 0, 0);
        for seed in 0..200 {
            let (gt, cam, x2, x3) = problem(100, 0.85, 1.0, 300 + seed);
            let up = up_of(&gt);
            let o = oracle(&gt, &cam, &x2, &x3, |_, d2| d2 < 16.0);
            let a = estimate_upright_pose(&x2, &x3, &up, &cam, &on).unwrap();
            let b = estimate_upright_pose(&x2, &x3, &up, &cam, &off).unwrap();
            assert!((up_of(&a.pose) - up).amax() < 1e-10, "gravity moved by {:e}", (up_of(&a.pose) - up).amax());
            let (da, db) = (a.pose.center_dist_to(&o), b.pose.center_dist_to(&o));
            nearer += (da < db - 1e-4) as usize;
            away += (da > db + 1e-4) as usize;
            grown += (a.num_inliers > b.num_inliers) as usize;
            d_on += da;
            d_off += db;
        }
        eprintln!("grown {grown}/200, {nearer} nearer the oracle, {away} away; mean distance to it {:.3} mm grown, {:.3} mm not",
            1e3 * d_on / 200.0, 1e3 * d_off / 200.0);
        assert!(nearer >= 3 && away == 0, "{nearer} nearer, {away} away");
        assert!(d_on < 0.9 * d_off, "mean distance to the oracle {} m grown, {} m not", d_on / 200.0, d_off / 200.0);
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
