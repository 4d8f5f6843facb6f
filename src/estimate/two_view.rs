//! Two-view geometry by LO-RANSAC: the fundamental matrix (7-point minimal solver, Sampson
//! distance in pixels) and the essential matrix (5-point minimal solver on normalised
//! coordinates, Sampson distance converted from pixels with the mean focal length).
//!
//! Local optimisation is iteratively reweighted 8-point least squares on the inliers with
//! Sampson weights (each equation divided by its gradient norm, so the algebraic error becomes
//! the Sampson error at convergence), after Hartley normalisation.

use super::essential_5pt::{essential_5pt, pose_from_essential};
use super::fundamental_7pt::fundamental_7pt;
use super::fundamental_8pt::{apply, eight_point_raw, enforce_rank2, hartley_normalisation};
use super::ransac::{ransac, Estimator, RansacOptions, RansacStats};
use super::sampson::sampson_sq;
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::pose::Pose;
use nalgebra::{Matrix3, Vector2};

/// Output of [`estimate_fundamental`] and [`estimate_essential`].
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewResult {
    /// Fundamental matrix on pixels, `x̃₁ᵀ·F·x̃₀ = 0`, unit Frobenius norm. For
    /// [`estimate_essential`] this is `K₁⁻ᵀ·E·K₀⁻¹` (exact for undistorted cameras).
    pub f: Matrix3<f64>,
    /// Essential matrix on normalised coordinates (only from [`estimate_essential`]).
    pub e: Option<Matrix3<f64>>,
    /// Relative pose camera 0 → camera 1 (`x₁ = R·x₀ + t`, `|t| = 1`), only from
    /// [`estimate_essential`]: the decomposition with the most inliers in front of both cameras.
    pub relative_pose: Option<Pose>,
    /// Inlier mask in input order (Sampson distance below the threshold).
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    pub stats: RansacStats,
}

fn check_pairs(x0: &[Vector2<f64>], x1: &[Vector2<f64>], min: usize) -> Result<()> {
    if x0.len() != x1.len() {
        return Err(Error::invalid(format!(
            "{} points in image 0 but {} in image 1",
            x0.len(),
            x1.len()
        )));
    }
    if x0.len() < min {
        return Err(Error::Degenerate(format!(
            "{} correspondences, at least {min} needed",
            x0.len()
        )));
    }
    for (i, (a, b)) in x0.iter().zip(x1).enumerate() {
        if !(a.iter().chain(b.iter()).all(|v| v.is_finite())) {
            return Err(Error::invalid(format!("correspondence #{i} is not finite")));
        }
    }
    Ok(())
}

/// Whether the model is an essential matrix (LO projects onto the essential manifold).
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    Fundamental,
    Essential,
}

/// RANSAC estimator for F or E. Models live in the *input* coordinates (pixels for F,
/// normalised for E) so the hot loop scores without transforming.
struct TwoViewEstimator<'a> {
    kind: Kind,
    x0: &'a [Vector2<f64>],
    x1: &'a [Vector2<f64>],
    // Hartley-normalised copies and their transforms.
    n0: Vec<Vector2<f64>>,
    n1: Vec<Vector2<f64>>,
    t0: Matrix3<f64>,
    t1: Matrix3<f64>,
    th_sq: f64,
    idx: Vec<usize>,
    w: Vec<f64>,
    cands: Vec<Matrix3<f64>>,
}

impl<'a> TwoViewEstimator<'a> {
    fn new(kind: Kind, x0: &'a [Vector2<f64>], x1: &'a [Vector2<f64>], threshold: f64) -> Self {
        let t0 = hartley_normalisation(x0);
        let t1 = hartley_normalisation(x1);
        let n0 = x0.iter().map(|p| apply(&t0, p)).collect();
        let n1 = x1.iter().map(|p| apply(&t1, p)).collect();
        let n = x0.len();
        TwoViewEstimator {
            kind,
            x0,
            x1,
            n0,
            n1,
            t0,
            t1,
            th_sq: threshold * threshold,
            idx: Vec::with_capacity(n),
            w: Vec::with_capacity(n),
            cands: Vec::with_capacity(10),
        }
    }

    /// From normalised to input coordinates: `F = T₁ᵀ·F̂·T₀`.
    fn denormalise(&self, f: &Matrix3<f64>) -> Matrix3<f64> {
        let g = self.t1.transpose() * f * self.t0;
        g / g.norm()
    }

    fn to_normalised(&self, f: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        let a = self.t1.transpose().try_inverse()?;
        let b = self.t0.try_inverse()?;
        Some(a * f * b)
    }

    fn project(&self, f_in: &Matrix3<f64>) -> Matrix3<f64> {
        match self.kind {
            Kind::Fundamental => enforce_rank2(f_in),
            Kind::Essential => project_essential(f_in),
        }
    }
}

/// Nearest essential matrix (singular values (1, 1, 0)).
fn project_essential(e: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = e.svd(true, true);
    match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => {
            u * Matrix3::from_diagonal(&nalgebra::Vector3::new(1.0, 1.0, 0.0)) * vt
        }
        _ => *e,
    }
}

impl Estimator for TwoViewEstimator<'_> {
    type Model = Matrix3<f64>;
    const SAMPLE_SIZE: usize = 7;
    const MAX_MODELS: usize = 10;

    fn num_data(&self) -> usize {
        self.x0.len()
    }
    fn threshold_sq(&self) -> f64 {
        self.th_sq
    }
    fn minimal_solve(&mut self, s: &[usize], models: &mut Vec<Matrix3<f64>>) {
        self.cands.clear();
        match self.kind {
            Kind::Fundamental => {
                let a: [Vector2<f64>; 7] = std::array::from_fn(|k| self.n0[s[k]]);
                let b: [Vector2<f64>; 7] = std::array::from_fn(|k| self.n1[s[k]]);
                fundamental_7pt(&a, &b, &mut self.cands);
                for f in &self.cands {
                    models.push(self.denormalise(f));
                }
            }
            Kind::Essential => {
                // The first five of the sample feed the solver (E is in input coordinates).
                let a: [Vector2<f64>; 5] = std::array::from_fn(|k| self.x0[s[k]]);
                let b: [Vector2<f64>; 5] = std::array::from_fn(|k| self.x1[s[k]]);
                essential_5pt(&a, &b, &mut self.cands);
                models.extend(self.cands.iter().copied());
            }
        }
    }
    #[inline(always)]
    fn residual_sq(&self, f: &Matrix3<f64>, i: usize) -> f64 {
        sampson_sq(f, &self.x0[i], &self.x1[i])
    }
    fn refine(&mut self, model: &Matrix3<f64>, final_pass: bool) -> Option<Matrix3<f64>> {
        let mut f_in = *model;
        let rounds = if final_pass { 10 } else { 4 };
        let mut prev_inl = 0;
        for _ in 0..rounds {
            let fnorm = self.to_normalised(&f_in)?;
            self.idx.clear();
            self.w.clear();
            for i in 0..self.x0.len() {
                if sampson_sq(&f_in, &self.x0[i], &self.x1[i]) < self.th_sq {
                    self.idx.push(i);
                    // Sampson weight in the normalised frame: 1 / |∇(x̃₁ᵀF̂x̃₀)|².
                    let (a, b) = (self.n0[i], self.n1[i]);
                    let fa = fnorm * nalgebra::Vector3::new(a.x, a.y, 1.0);
                    let fb = fnorm.transpose() * nalgebra::Vector3::new(b.x, b.y, 1.0);
                    let g = fa.x * fa.x + fa.y * fa.y + fb.x * fb.x + fb.y * fb.y;
                    self.w.push(if g > 1e-300 { 1.0 / g } else { 0.0 });
                }
            }
            if self.idx.len() < 8 {
                return None;
            }
            // Normalise the weights so their scale does not matter.
            let wsum: f64 = self.w.iter().sum::<f64>() / self.w.len() as f64;
            if !(wsum > 0.0) {
                return None;
            }
            for w in self.w.iter_mut() {
                *w /= wsum;
            }
            let fh = eight_point_raw(&self.n0, &self.n1, &self.idx, Some(&self.w))?;
            let f_new = self.denormalise(&fh);
            f_in = match self.kind {
                Kind::Fundamental => self.denormalise(&enforce_rank2(&fh)),
                Kind::Essential => {
                    let e = project_essential(&f_new);
                    e / e.norm()
                }
            };
            if self.idx.len() == prev_inl && !final_pass {
                break;
            }
            prev_inl = self.idx.len();
        }
        let out = self.project(&f_in);
        let n = out.norm();
        if n > 0.0 && out.iter().all(|v| v.is_finite()) {
            Some(out / n)
        } else {
            None
        }
    }
}

/// Robust fundamental matrix from pixel correspondences `x0_px[i] ↔ x1_px[i]`
/// (`x̃₁ᵀ·F·x̃₀ = 0`); `opts.threshold_px` bounds the Sampson distance. Errors: mismatched
/// lengths, fewer than 8 correspondences, non-finite values, invalid options, or no model.
pub fn estimate_fundamental(
    x0_px: &[Vector2<f64>],
    x1_px: &[Vector2<f64>],
    opts: &RansacOptions,
) -> Result<TwoViewResult> {
    opts.validate()?;
    check_pairs(x0_px, x1_px, 8)?;
    let mut est = TwoViewEstimator::new(Kind::Fundamental, x0_px, x1_px, opts.threshold_px);
    let out = ransac(&mut est, opts, None)?;
    let f = out
        .model
        .ok_or_else(|| Error::Degenerate("fundamental: no minimal sample gave a model".into()))?;
    Ok(TwoViewResult {
        f,
        e: None,
        relative_pose: None,
        num_inliers: out.stats.num_inliers,
        inliers: out.inliers,
        stats: out.stats,
    })
}

/// Robust essential matrix and relative pose for calibrated cameras (pixels are unprojected
/// with each camera). The threshold is converted from pixels with the mean focal length of the
/// two cameras.
pub fn estimate_essential(
    x0_px: &[Vector2<f64>],
    x1_px: &[Vector2<f64>],
    cam0: &Camera,
    cam1: &Camera,
    opts: &RansacOptions,
) -> Result<TwoViewResult> {
    opts.validate()?;
    check_pairs(x0_px, x1_px, 8)?;
    let n0 = super::refine::normalise_points(x0_px, cam0)?;
    let n1 = super::refine::normalise_points(x1_px, cam1)?;
    let f_mean = 0.5 * (cam0.mean_focal() + cam1.mean_focal());
    let mut est = TwoViewEstimator::new(Kind::Essential, &n0, &n1, opts.threshold_px / f_mean);
    let out = {
        // The 5-point solver uses five of the seven-point sample slots; a dedicated estimator
        // type with SAMPLE_SIZE = 5 keeps the stopping rule exact.
        let mut e5 = Essential5(&mut est);
        ransac(&mut e5, opts, None)?
    };
    let e = out
        .model
        .ok_or_else(|| Error::Degenerate("essential: no minimal sample gave a model".into()))?;
    let idx: Vec<usize> = out
        .inliers
        .iter()
        .enumerate()
        .filter(|(_, &b)| b)
        .map(|(i, _)| i)
        .collect();
    let relative_pose = match pose_from_essential(&e, &n0, &n1, &idx) {
        Some((r, t, _)) => Some(Pose::from_rt(&r, &t)?),
        None => None,
    };
    let k = |c: &Camera| {
        let (fx, fy) = c.focal();
        let (cx, cy) = c.principal_point();
        Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
    };
    let f = match (k(cam1).try_inverse(), k(cam0).try_inverse()) {
        (Some(k1i), Some(k0i)) => {
            let f = k1i.transpose() * e * k0i;
            f / f.norm()
        }
        _ => return Err(Error::Numerical("camera matrix is singular".into())),
    };
    Ok(TwoViewResult {
        f,
        e: Some(e),
        relative_pose,
        num_inliers: out.stats.num_inliers,
        inliers: out.inliers,
        stats: out.stats,
    })
}

/// Adapter giving the essential estimator its own sample size of 5.
struct Essential5<'e, 'a>(&'e mut TwoViewEstimator<'a>);

impl Estimator for Essential5<'_, '_> {
    type Model = Matrix3<f64>;
    const SAMPLE_SIZE: usize = 5;
    const MAX_MODELS: usize = 10;
    fn num_data(&self) -> usize {
        self.0.num_data()
    }
    fn threshold_sq(&self) -> f64 {
        self.0.th_sq
    }
    fn minimal_solve(&mut self, s: &[usize], models: &mut Vec<Matrix3<f64>>) {
        self.0.minimal_solve(s, models)
    }
    #[inline(always)]
    fn residual_sq(&self, m: &Matrix3<f64>, i: usize) -> f64 {
        self.0.residual_sq(m, i)
    }
    fn refine(&mut self, m: &Matrix3<f64>, final_pass: bool) -> Option<Matrix3<f64>> {
        self.0.refine(m, final_pass)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;
    use nalgebra::{Rotation3, Vector3};

    fn problem(
        n: usize,
        outliers: f64,
        noise: f64,
        seed: u64,
    ) -> (
        Camera,
        Matrix3<f64>,
        Vector3<f64>,
        Vec<Vector2<f64>>,
        Vec<Vector2<f64>>,
    ) {
        let mut rng = SplitMix64::new(seed);
        let cam = Camera::pinhole(1024, 768, 800.0, 800.0, 512.0, 384.0).unwrap();
        let r = Rotation3::from_scaled_axis(Vector3::new(0.05, -0.1, 0.03)).into_inner();
        let t = Vector3::new(1.0, 0.1, 0.2).normalize();
        let (mut x0, mut x1) = (Vec::new(), Vec::new());
        while x0.len() < n {
            let p = Vector3::new(
                rng.uniform() * 16.0 - 8.0,
                rng.uniform() * 12.0 - 6.0,
                6.0 + 20.0 * rng.uniform(),
            );
            let q = r * p + t;
            let a = cam.project(&p).unwrap();
            let Some(b) = cam.project(&q) else { continue };
            let i = x0.len();
            x0.push(a + Vector2::new(rng.normal(), rng.normal()) * noise);
            if (i as f64) < outliers * n as f64 {
                x1.push(Vector2::new(rng.uniform() * 1024.0, rng.uniform() * 768.0));
            } else {
                x1.push(b + Vector2::new(rng.normal(), rng.normal()) * noise);
            }
        }
        (cam, r, t, x0, x1)
    }

    #[test]
    fn seven_and_eight_point_are_exact() {
        let (cam, r, t, x0, x1) = problem(30, 0.0, 0.0, 1);
        let f = super::super::fundamental_8pt::fundamental_8pt(&x0, &x1).unwrap();
        for (a, b) in x0.iter().zip(&x1) {
            assert!(sampson_sq(&f, a, b).sqrt() < 1e-9);
        }
        let t0 = hartley_normalisation(&x0);
        let t1 = hartley_normalisation(&x1);
        let a: [Vector2<f64>; 7] = std::array::from_fn(|k| apply(&t0, &x0[k]));
        let b: [Vector2<f64>; 7] = std::array::from_fn(|k| apply(&t1, &x1[k]));
        let mut out = Vec::new();
        assert!(fundamental_7pt(&a, &b, &mut out) >= 1);
        // One of the candidates explains all 30 correspondences.
        let best = out
            .iter()
            .map(|fh| {
                let g = t1.transpose() * fh * t0;
                x0.iter()
                    .zip(&x1)
                    .map(|(p, q)| sampson_sq(&g, p, q).sqrt())
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-9, "{best}");
        let _ = (cam, r, t);
    }

    #[test]
    fn robust_fundamental_and_essential() {
        let (cam, r, t, x0, x1) = problem(600, 0.6, 0.5, 2);
        let o = RansacOptions {
            threshold_px: 1.5,
            ..Default::default()
        };
        let fr = estimate_fundamental(&x0, &x1, &o).unwrap();
        let rec = fr.inliers[360..].iter().filter(|&&b| b).count();
        assert!(rec > 230, "recovered {rec} of 240");
        let fr2 = estimate_fundamental(&x0, &x1, &o).unwrap();
        assert_eq!(fr.f, fr2.f);
        let er = estimate_essential(&x0, &x1, &cam, &cam, &o).unwrap();
        let p = er.relative_pose.unwrap();
        assert!(
            (p.rotation() - r).amax() < 5e-3,
            "{}",
            (p.rotation() - r).amax()
        );
        assert!(p.t.normalize().dot(&t) > 0.999);
        let rec = er.inliers[360..].iter().filter(|&&b| b).count();
        assert!(rec > 230, "recovered {rec} of 240");
    }

    #[test]
    fn bad_input_is_an_error() {
        let (cam, _, _, x0, x1) = problem(20, 0.0, 0.0, 3);
        let o = RansacOptions::default();
        assert!(estimate_fundamental(&x0[..7], &x1[..7], &o).is_err());
        assert!(estimate_fundamental(&x0, &x1[..10], &o).is_err());
        let mut bad = x0.clone();
        bad[2].x = f64::NAN;
        assert!(estimate_fundamental(&bad, &x1, &o).is_err());
        assert!(estimate_essential(&bad, &x1, &cam, &cam, &o).is_err());
        assert!(super::super::fundamental_8pt::fundamental_8pt(&x0[..7], &x1[..7]).is_err());
        // All points identical: nothing to estimate.
        let same = vec![Vector2::new(100.0, 100.0); 20];
        assert!(estimate_fundamental(&same, &same, &o).is_err());
    }
}
