//! Absolute pose (PnP) by LO-RANSAC: Lambda Twist P3P on minimal samples, MSAC scoring of the
//! reprojection error, local optimisation by truncated-loss LM on every improvement, and a final
//! robust refinement on the inliers.
//!
//! Internally everything is in normalised image coordinates (pixels unprojected once); the pixel
//! threshold is converted with the camera's mean focal length.

use super::p3p_lambda_twist::p3p_lambda_twist;
use super::ransac::{ransac, Estimator, RansacOptions, RansacStats};
use super::reprojection_score::{reprojection_scoring_methods, ReprojectionData};
use super::refine::{
    check_correspondences, grow_inliers, normalise_points, polish_mixture, polish_on_inliers, refine_core, Loss, LossKind,
    RefineOptions,
};
use super::PoseRt;
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::pose::Pose;
use nalgebra::{Vector2, Vector3};

/// Options of [`estimate_absolute_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct AbsolutePoseOptions {
    /// RANSAC options; `threshold_px` is the reprojection-error inlier threshold.
    pub ransac: RansacOptions,
    /// LM iterations of each local optimisation inside RANSAC.
    pub lo_iterations: usize,
    /// Final refinement on the inliers (skipped when `final_refine` is false).
    pub refine: RefineOptions,
    pub final_refine: bool,
    /// Rounds of the maximum-likelihood polish after the final refinement: EM on Gaussian inliers
    /// and outliers uniform over the image (see `polish_mixture`); 0 turns it off. It uses the
    /// inliers a hard threshold cuts off: at 2 px noise and a 4 px threshold it gave 17–33 % lower
    /// median centre errors on the pnp_problems sets.
    pub mixture_rounds: usize,
    /// After the final refinement, let points outside the threshold (within 4× of it) join the
    /// inliers where a refit with them brings them inside and lowers the MSAC score: sets of at
    /// most 60 inliers whose residual spread is at most a third of the threshold (see
    /// `refine::grow_inliers`). With 10–20 inliers at 1 px noise it brought the poses LO had left
    /// off one true inlier back to the least squares on the true inliers.
    pub grow_inliers: bool,
}

impl Default for AbsolutePoseOptions {
    fn default() -> Self {
        AbsolutePoseOptions {
            // PoseLib's margin on the stopping rule (×3): it pays for itself at ≥ 85 % outliers.
            ransac: RansacOptions {
                trials_mult: 3.0,
                ..RansacOptions::default()
            },
            lo_iterations: 25,
            // Huber at 2 px on the inliers measured best on the pnp_problems sets (vs truncated at
            // 4 px and Cauchy at 1–2 px), mostly at 2 px noise.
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

impl AbsolutePoseOptions {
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

/// Output of [`estimate_absolute_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct AbsolutePoseResult {
    /// World-to-camera pose.
    pub pose: Pose,
    /// Inlier mask in input order (reprojection error below `threshold_px`).
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    pub stats: RansacStats,
}

/// The P3P estimator on normalised coordinates.
pub(crate) struct AbsolutePoseEstimator<'a> {
    xs: &'a [Vector2<f64>],
    xw: &'a [Vector3<f64>],
    bearings: Vec<Vector3<f64>>,
    // The data in score order for the scoring kernel.
    scored: ReprojectionData,
    th_sq: f64,
    lo_iterations: usize,
    final_iterations: usize,
}

impl<'a> AbsolutePoseEstimator<'a> {
    pub(crate) fn new(
        xs: &'a [Vector2<f64>],
        xw: &'a [Vector3<f64>],
        threshold: f64,
        lo_iterations: usize,
        final_iterations: usize,
    ) -> Self {
        let bearings = xs
            .iter()
            .map(|x| Vector3::new(x.x, x.y, 1.0).normalize())
            .collect();
        AbsolutePoseEstimator {
            xs,
            xw,
            bearings,
            scored: ReprojectionData::new(),
            th_sq: threshold * threshold,
            lo_iterations,
            final_iterations,
        }
    }
}

impl Estimator for AbsolutePoseEstimator<'_> {
    type Model = PoseRt;
    const SAMPLE_SIZE: usize = 3;
    const MAX_MODELS: usize = 4;

    reprojection_scoring_methods!();
    fn minimal_solve(&mut self, s: &[usize], models: &mut Vec<PoseRt>) {
        let y = [
            self.bearings[s[0]],
            self.bearings[s[1]],
            self.bearings[s[2]],
        ];
        let x = [self.xw[s[0]], self.xw[s[1]], self.xw[s[2]]];
        p3p_lambda_twist(&y, &x, models);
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
        let c = refine_core(m, self.xs, self.xw, &loss, iters, 1e-16, 1e-12);
        if c.num_used < 3 {
            return None;
        }
        Some(c.pose)
    }
}

/// Robust absolute pose from 2D pixels and 3D world points. Errors: mismatched lengths, fewer
/// than 4 correspondences, non-finite values, invalid options, or no pose found.
pub fn estimate_absolute_pose(
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    opts: &AbsolutePoseOptions,
) -> Result<AbsolutePoseResult> {
    estimate_impl(points2d_px, points3d, camera, opts, None)
}

/// As [`estimate_absolute_pose`], with per-correspondence match scores (higher is better) for
/// PROSAC ordering (used when `opts.ransac.prosac`).
pub fn estimate_absolute_pose_scored(
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    scores: &[f64],
    camera: &Camera,
    opts: &AbsolutePoseOptions,
) -> Result<AbsolutePoseResult> {
    if scores.len() != points3d.len() {
        return Err(Error::invalid(format!(
            "{} scores for {} correspondences",
            scores.len(),
            points3d.len()
        )));
    }
    crate::error::ensure_finite("match scores", scores)?;
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    estimate_impl(points2d_px, points3d, camera, opts, Some(&order))
}

fn estimate_impl(
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    opts: &AbsolutePoseOptions,
    order: Option<&[usize]>,
) -> Result<AbsolutePoseResult> {
    opts.validate()?;
    check_correspondences(points2d_px, points3d, 4)?;
    let xs = normalise_points(points2d_px, camera)?;
    // Solved about the points' centroid (georeferenced maps are ~10⁶ m from the origin).
    let (centred_points, origin) = super::centring::centred(points3d);
    let points3d = &centred_points[..];
    let f = camera.mean_focal();
    let th = opts.ransac.threshold_px / f;
    let mut est = AbsolutePoseEstimator::new(
        &xs,
        points3d,
        th,
        opts.lo_iterations,
        opts.refine.max_iterations,
    );
    let out = ransac(&mut est, &opts.ransac, order)?;
    let Some(mut model) = out.model else {
        return Err(Error::Degenerate(
            "absolute pose: no minimal sample gave a pose".into(),
        ));
    };
    let mut stats = out.stats;
    let mut inliers = out.inliers;
    if opts.final_refine && stats.num_inliers >= 4 {
        polish_on_inliers(&mut model, &xs, points3d, &mut inliers, &mut stats, &opts.refine, f, th * th, 4, None);
        if opts.grow_inliers {
            grow_inliers(&mut model, &xs, points3d, &mut inliers, &mut stats, &opts.refine, f, th * th, 4, None);
        }
        if opts.mixture_rounds > 0 {
            // The outliers' density: uniform over the image, in normalised units².
            let area = camera.width as f64 * camera.height as f64 / (f * f);
            polish_mixture(&mut model, &xs, points3d, &mut inliers, &mut stats, area, th, opts.mixture_rounds, None);
        }
    }
    let pose = super::centring::from_centred(&model.to_pose()?, &origin);
    if !pose.is_finite() {
        return Err(Error::Numerical("absolute pose is not finite".into()));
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
    use crate::estimate::{refine_pose, RefineOptions, RefineResult};
    use nalgebra::UnitQuaternion;

    fn problem(
        n: usize,
        outlier_ratio: f64,
        noise: f64,
        seed: u64,
    ) -> (Pose, Camera, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let mut rng = SplitMix64::new(seed);
        let cam = Camera::pinhole(1024, 768, 800.0, 800.0, 512.0, 384.0).unwrap();
        let gt = Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.normal(),
                rng.normal(),
                rng.normal(),
            )),
            Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 5.0,
        );
        let (mut x2, mut x3) = (Vec::new(), Vec::new());
        for i in 0..n {
            let px = Vector2::new(rng.uniform() * 1024.0, rng.uniform() * 768.0);
            let b = cam.unproject(&px).unwrap();
            x3.push(
                gt.inverse()
                    .transform(&(b / b.z * (5.0 + 75.0 * rng.uniform()))),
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

    #[test]
    fn exact_data_gives_the_exact_pose() {
        let (gt, cam, x2, x3) = problem(100, 0.0, 0.0, 1);
        let r = estimate_absolute_pose(&x2, &x3, &cam, &AbsolutePoseOptions::default()).unwrap();
        assert!(r.pose.angle_deg_to(&gt) < 1e-9 && (r.pose.t - gt.t).norm() < 1e-9);
        assert_eq!(r.num_inliers, 100);
    }

    /// The same problem moved 3.4·10⁶ m away (a UTM northing): the same pose, moved (see
    /// `estimate::centring` for why it was not before).
    #[test]
    fn a_problem_far_from_the_origin_gives_the_same_pose() {
        let far = Vector3::new(529_100.0, 3_424_900.0, 40.0);
        for seed in [3, 4, 5] {
            let (gt, cam, x2, x3) = problem(400, 0.5, 1.5, seed);
            let moved: Vec<Vector3<f64>> = x3.iter().map(|p| p + far).collect();
            let o = AbsolutePoseOptions::default();
            let near = estimate_absolute_pose(&x2, &x3, &cam, &o).unwrap();
            let away = estimate_absolute_pose(&x2, &moved, &cam, &o).unwrap();
            let back = crate::estimate::centring::to_centred(&away.pose, &far);
            assert_eq!(near.inliers, away.inliers, "seed {seed}");
            assert!(back.center_dist_to(&near.pose) < 1e-6 && back.angle_deg_to(&near.pose) < 1e-7, "seed {seed}: {} m", back.center_dist_to(&near.pose));
            assert!(near.pose.center_dist_to(&gt) < 0.2);
            // Refinement from a pose 0.6 m and 1.6° off, and its covariance, moved alike (the
            // covariance in the camera-centred form, which does not depend on the world origin).
            // In the far frame without centring this refinement ended 0.38 m from where it ends
            // near the origin (and the estimate above 2.3 µm).
            let start = Pose::new(UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.02, 0.015)) * near.pose.q, near.pose.t + Vector3::new(0.3, -0.2, 0.5));
            let start_far = crate::estimate::centring::to_centred(&start, &(-far));
            let ro = RefineOptions::default();
            let a = refine_pose(&start, &x2, &x3, &cam, &ro).unwrap();
            let b = refine_pose(&start_far, &x2, &moved, &cam, &ro).unwrap();
            let b_back = crate::estimate::centring::to_centred(&b.pose, &far);
            assert!(b_back.center_dist_to(&a.pose) < 1e-6, "seed {seed}: refined {} m apart", b_back.center_dist_to(&a.pose));
            let centre_cov = |r: &RefineResult| {
                // The covariance in the frame centred at the camera (world = that frame − C).
                crate::estimate::centring::covariance_from_centred(&r.covariance, &r.pose, &(-r.pose.center())).fixed_view::<3, 3>(3, 3).into_owned()
            };
            let (ca, cb) = (centre_cov(&a), centre_cov(&b));
            assert!((ca - cb).abs().max() < 1e-4 * ca.abs().max(), "seed {seed}:\n{ca}\n{cb}");
        }
    }

    #[test]
    fn outliers_and_noise_are_handled_deterministically() {
        let (gt, cam, x2, x3) = problem(500, 0.7, 1.0, 2);
        let o = AbsolutePoseOptions::default();
        let a = estimate_absolute_pose(&x2, &x3, &cam, &o).unwrap();
        let b = estimate_absolute_pose(&x2, &x3, &cam, &o).unwrap();
        assert_eq!(a.pose, b.pose);
        assert_eq!(a.inliers, b.inliers);
        assert!(
            a.pose.center_dist_to(&gt) < 0.1 && a.pose.angle_deg_to(&gt) < 0.2,
            "{} {}",
            a.pose.center_dist_to(&gt),
            a.pose.angle_deg_to(&gt)
        );
        let true_in = a.inliers[350..].iter().filter(|&&v| v).count();
        assert!(true_in > 140, "{true_in}");
        // PROSAC with the true inliers ranked first.
        let scores: Vec<f64> = (0..500).map(|i| if i >= 350 { 1.0 } else { 0.0 }).collect();
        let mut op = o.clone();
        op.ransac.prosac = true;
        let p = estimate_absolute_pose_scored(&x2, &x3, &scores, &cam, &op).unwrap();
        assert!(p.pose.center_dist_to(&gt) < 0.1 && p.pose.angle_deg_to(&gt) < 0.2);
    }

    /// Ten inliers among 100 points, placed where the driver's first score order visits them
    /// last: a good model meets 90 outliers before its first inlier, and the SPRT rejects it. With
    /// that order kept for the whole run every all-inlier sample was rejected (a 6-inlier pose
    /// came back); the order redrawn every `RESHUFFLE_ITERATIONS` finds all ten.
    #[test]
    fn inliers_late_in_the_score_order_are_found() {
        let (gt, cam, x2, x3) = problem(100, 0.9, 1.0, 7);
        let o = AbsolutePoseOptions::default();
        let n = x2.len();
        // The driver's first order (its shuffle of 0..n with the RANSAC seed).
        let mut rng = SplitMix64::new(o.ransac.seed);
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = rng.below(i + 1);
            order.swap(i, j);
        }
        // Point p of the problem goes where the order visits at position p: inliers (90..100) last.
        let (mut y2, mut y3) = (x2.clone(), x3.clone());
        for p in 0..n {
            y2[order[p]] = x2[p];
            y3[order[p]] = x3[p];
        }
        let r = estimate_absolute_pose(&y2, &y3, &cam, &o).unwrap();
        assert_eq!(r.num_inliers, 10);
        assert!(r.pose.center_dist_to(&gt) < 0.5 && r.pose.angle_deg_to(&gt) < 1.0, "{} m", r.pose.center_dist_to(&gt));
    }

    #[test]
    fn bad_input_is_an_error() {
        let (_, cam, x2, x3) = problem(20, 0.0, 0.0, 3);
        let o = AbsolutePoseOptions::default();
        assert!(estimate_absolute_pose(&x2[..3], &x3[..3], &cam, &o).is_err());
        assert!(estimate_absolute_pose(&x2, &x3[..10], &cam, &o).is_err());
        let mut bad = x3.clone();
        bad[4].y = f64::NAN;
        assert!(estimate_absolute_pose(&x2, &bad, &cam, &o).is_err());
        let mut bad2 = x2.clone();
        bad2[0].x = f64::INFINITY;
        assert!(estimate_absolute_pose(&bad2, &x3, &cam, &o).is_err());
        // Collinear world points: no pose.
        let line: Vec<Vector3<f64>> = (0..20).map(|i| Vector3::new(i as f64, 0.0, 10.0)).collect();
        let pix: Vec<Vector2<f64>> = line
            .iter()
            .map(|p| Vector2::new(800.0 * p.x / p.z + 512.0, 384.0))
            .collect();
        assert!(estimate_absolute_pose(&pix, &line, &cam, &o).is_err());
        assert!(estimate_absolute_pose_scored(&x2, &x3, &[1.0; 3], &cam, &o).is_err());
    }

    /// With 20 inliers among 100 at 1 px noise, LO sometimes settles in a pose that leaves a true
    /// inlier out; growing the inlier set must bring such poses to the least squares on the true
    /// inliers (the oracle) and move no other pose away from it.
    #[test]
    fn small_inlier_sets_are_grown_to_the_true_inliers() {
        let on = AbsolutePoseOptions::default();
        let off = AbsolutePoseOptions { grow_inliers: false, ..on.clone() };
        let trivial = RefineOptions { loss: LossKind::Trivial, ..RefineOptions::default() };
        let (mut d_on, mut d_off, mut grown) = (0.0, 0.0, 0);
        for seed in 0..40 {
            let (gt, cam, x2, x3) = problem(100, 0.8, 1.0, 300 + seed);
            // The oracle: least squares from the truth on the points within 4 px of their true
            // projection.
            let truth = PoseRt::from_pose(&gt);
            let f = cam.mean_focal();
            let xs = normalise_points(&x2, &cam).unwrap();
            let keep: Vec<usize> = (0..x2.len()).filter(|&i| reprojection_sq(&truth, &x3[i], &xs[i]) * f * f < 16.0).collect();
            let k2: Vec<_> = keep.iter().map(|&i| x2[i]).collect();
            let k3: Vec<_> = keep.iter().map(|&i| x3[i]).collect();
            let oracle = crate::estimate::refine_pose(&gt, &k2, &k3, &cam, &trivial).unwrap().pose;
            let a = estimate_absolute_pose(&x2, &x3, &cam, &on).unwrap();
            let b = estimate_absolute_pose(&x2, &x3, &cam, &off).unwrap();
            let (da, db) = (a.pose.center_dist_to(&oracle), b.pose.center_dist_to(&oracle));
            assert!(da <= db + 1e-4, "seed {seed}: {da} m from the oracle grown, {db} m not");
            grown += (a.num_inliers > b.num_inliers) as usize;
            d_on += da;
            d_off += db;
        }
        assert!(grown >= 1, "no set was grown");
        assert!(d_on < 0.2 * d_off, "mean distance to the oracle {} m grown, {} m not", d_on / 40.0, d_off / 40.0);
        eprintln!("grown {grown}/40; mean distance to the oracle {:.3} mm grown, {:.3} mm not", 1e3 * d_on / 40.0, 1e3 * d_off / 40.0);
    }

    /// The maximum-likelihood polish must beat the robust-loss refinement alone at 2 px noise
    /// (where the 4 px threshold cuts 13 % of the inliers off), keep every inlier, and change
    /// nothing on exact data.
    #[test]
    fn mixture_polish_lowers_the_error_at_2px_noise() {
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let on = AbsolutePoseOptions::default();
        let off = AbsolutePoseOptions { mixture_rounds: 0, ..on.clone() };
        let (mut e_on, mut e_off) = (Vec::new(), Vec::new());
        for seed in 0..15 {
            let (gt, cam, x2, x3) = problem(600, 0.5, 2.0, 100 + seed);
            let a = estimate_absolute_pose(&x2, &x3, &cam, &on).unwrap();
            let b = estimate_absolute_pose(&x2, &x3, &cam, &off).unwrap();
            assert!(a.num_inliers as f64 >= 0.99 * b.num_inliers as f64, "{} {}", a.num_inliers, b.num_inliers);
            assert_eq!(a.num_inliers, a.inliers.iter().filter(|&&v| v).count());
            e_on.push(a.pose.center_dist_to(&gt));
            e_off.push(b.pose.center_dist_to(&gt));
        }
        let (m_on, m_off) = (median(e_on), median(e_off));
        assert!(m_on < 0.9 * m_off, "median centre error {m_on} with the polish, {m_off} without");
        let (gt, cam, x2, x3) = problem(100, 0.3, 0.0, 9);
        let r = estimate_absolute_pose(&x2, &x3, &cam, &on).unwrap();
        assert!(r.pose.angle_deg_to(&gt) < 1e-9 && (r.pose.t - gt.t).norm() < 1e-9);
        assert!(AbsolutePoseOptions { mixture_rounds: 101, ..on }.validate().is_err());
    }
}
