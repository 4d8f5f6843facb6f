//! Two-view geometry by LO-RANSAC: the fundamental matrix (7-point minimal solver, Sampson
//! distance in pixels) and the essential matrix (5-point minimal solver on normalised
//! coordinates, Sampson distance converted from pixels with the mean focal length).
//!
//! Local optimisation is iteratively reweighted 8-point least squares on the inliers with
//! Sampson weights (each equation divided by its gradient norm, so the algebraic error becomes
//! the Sampson error at convergence), after Hartley normalisation.

use super::essential_5pt::{essential_5pt, pose_from_essential};
use super::fundamental_7pt::pencil_7pt;
use super::fundamental_8pt::{
    apply, eight_point_raw, eight_point_warm, enforce_rank2, hartley_normalisation,
};
use super::ransac::{
    ransac, score_blocks, BlockScorer, Estimator, RansacOptions, RansacStats, ScoreOutcome,
    SprtTest, SCORE_BLOCK,
};
use super::refine::{Loss, LossKind};
use super::refine_relative::{essential_from_pose, refine_relative_pose};
use super::sampler::SplitMix64;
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

// Local optimisation of F (see `TwoViewEstimator::inner_lo`), tuned on `bench fundamental`
// (85 % outliers: recall of true inliers against time): at most this many LO repeats while the
// score improves,
const LO_REPEATS: usize = 5;
// inner samples per repeat, of this many inliers (10 ≥ 8 for the linear fit: fewer points make
// an all-inlier draw likelier when the pool is still contaminated),
const LO_INNER_SAMPLES: usize = 10;
const LO_SAMPLE_SIZE: usize = 10;
/// Five-point samples of the inner RANSAC of LO for E.
const LO_INNER_MINIMAL_SAMPLES: usize = 20;
// and iteratively reweighted rounds with the threshold shrinking from this multiple.
const LO_ROUNDS: usize = 6;
const LO_THRESHOLD_MULT: f64 = 2.0;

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
    // Inner-RANSAC samples of the local optimisation (seeded: the run stays deterministic).
    rng: SplitMix64,
    pool: Vec<usize>,
    sample: Vec<usize>,
    // The points in the driver's score order, coordinate by coordinate (x₀, y₀, x₁, y₁), for the
    // vectorised Sampson kernel (see `sampson_score`): f64 for the scores of local optimisation,
    // f32 for the minimal models of the hot loop (eight lanes to a register, half the cache).
    soa: [Vec<f64>; 4],
    soa32: [Vec<f32>; 4],
    // The same in input order, for the inlier selection of the iteratively reweighted fits.
    soa_in: [Vec<f64>; 4],
    avx2: bool,
}

impl<'a> TwoViewEstimator<'a> {
    fn new(
        kind: Kind,
        x0: &'a [Vector2<f64>],
        x1: &'a [Vector2<f64>],
        threshold: f64,
        seed: u64,
    ) -> Self {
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
            rng: SplitMix64::new(seed ^ 0x5DEE_CE66_D1CE_4E5B),
            pool: Vec::with_capacity(n),
            sample: Vec::with_capacity(16),
            soa: [
                x0.iter().map(|p| p.x).collect(),
                x0.iter().map(|p| p.y).collect(),
                x1.iter().map(|p| p.x).collect(),
                x1.iter().map(|p| p.y).collect(),
            ],
            soa_in: [
                x0.iter().map(|p| p.x).collect(),
                x0.iter().map(|p| p.y).collect(),
                x1.iter().map(|p| p.x).collect(),
                x1.iter().map(|p| p.y).collect(),
            ],
            soa32: [
                x0.iter().map(|p| p.x as f32).collect(),
                x0.iter().map(|p| p.y as f32).collect(),
                x1.iter().map(|p| p.x as f32).collect(),
                x1.iter().map(|p| p.y as f32).collect(),
            ],
            avx2: super::avx2_detected(),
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

/// The parts of the Sampson distance (see [`sampson_sq`]): the epipolar residual `x̃₁ᵀFx̃₀` and
/// the squared norms of the first two entries of `Fx̃₀` and of `Fᵀx̃₁`.
#[inline(always)]
fn sampson_parts(f: &Matrix3<f64>, x0: &Vector2<f64>, x1: &Vector2<f64>) -> (f64, f64, f64) {
    let fc: [f64; 9] = std::array::from_fn(|k| f[(k / 3, k % 3)]);
    epipolar_parts(&fc, x0.x, x0.y, x1.x, x1.y)
}

/// [`sampson_parts`] on a row-major `f` in any [`Lane`] type: the one copy of the arithmetic
/// that the scalar form and the vectorised kernels share (inlined into each lane).
#[inline(always)]
fn epipolar_parts<T: Lane>(f: &[T; 9], x: T, y: T, u: T, v: T) -> (T, T, T) {
    let [f00, f01, f02, f10, f11, f12, f20, f21, f22] = *f;
    let a0 = f00 * x + f01 * y + f02;
    let a1 = f10 * x + f11 * y + f12;
    let a2 = f20 * x + f21 * y + f22;
    let b0 = f00 * u + f10 * v + f20;
    let b1 = f01 * u + f11 * v + f21;
    let e = u * a0 + v * a1 + a2;
    (e, a0 * a0 + a1 * a1, b0 * b0 + b1 * b1)
}

/// The squared Sampson distance when below `th_sq`, else `f64::INFINITY`, deciding with
/// `e² < th²·den` so that outliers (most points in the hot loop) cost no division.
#[inline(always)]
fn sampson_capped(f: &Matrix3<f64>, x0: &Vector2<f64>, x1: &Vector2<f64>, th_sq: f64) -> f64 {
    let (e, g0, g1) = sampson_parts(f, x0, x1);
    let den = g0 + g1;
    let e2 = e * e;
    if den > 0.0 && e2 < th_sq * den {
        inlier_ratio(e2, den)
    } else {
        f64::INFINITY
    }
}

/// `a / b` out of line: inlined, the compiler turns the branch above into a select and pays
/// the division for every point.
#[cold]
#[inline(never)]
fn inlier_ratio(a: f64, b: f64) -> f64 {
    a / b
}


/// The float type of a Sampson kernel: f64 for local optimisation, f32 for the minimal models.
/// In f32 the classification of a point moves only within ~1e-4 px of the threshold: the
/// epipolar residual's terms are ≲ 10³ times the residual at the threshold and f32 keeps 7 digits.
trait Lane:
    Copy
    + PartialOrd
    + std::ops::Add<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
{
    const ZERO: Self;
    fn of(v: f64) -> Self;
    fn to_f64(self) -> f64;
}

impl Lane for f64 {
    const ZERO: f64 = 0.0;
    #[inline(always)]
    fn of(v: f64) -> f64 {
        v
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
}

impl Lane for f32 {
    const ZERO: f32 = 0.0;
    #[inline(always)]
    fn of(v: f64) -> f32 {
        v as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

/// Points between the bound checks of [`sampson_score_portable`] (a multiple of [`SCORE_BLOCK`]).
const BOUND_CHECK: usize = 16 * SCORE_BLOCK;

/// Consistent count and MSAC score (`Σ min(d², th_sq)`, [`sampson_capped`] below the threshold)
/// of the points `soa[·][pos..pos + len]`, branch-free so that it vectorises (the division is
/// paid for every point, but a register at a time). The same IEEE operations per point as the
/// scalar form (no FMA contraction), in `T`; only the order of the sum differs.
///
/// Every [`BOUND_CHECK`] points the partial score is compared with `bound`: once it reaches it
/// the rest is skipped and the partial score (`≥ bound`) returned, with a partial count. The
/// terms are non-negative and rounding is monotone, so the full score would be `≥ bound` too;
/// below the bound the result is bit for bit the unbounded one.
#[inline(always)]
fn sampson_score_portable<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    pos: usize,
    len: usize,
    th_sq: f64,
    bound: f64,
) -> (usize, f64) {
    let end = (pos + len).min(soa[0].len());
    let (ax, ay, bx, by) = (
        &soa[0][pos..end],
        &soa[1][pos..end],
        &soa[2][pos..end],
        &soa[3][pos..end],
    );
    let fc: [T; 9] = std::array::from_fn(|k| T::of(f[(k / 3, k % 3)]));
    let th = T::of(th_sq);
    let mut c = [0u32; SCORE_BLOCK];
    let mut s = [T::ZERO; SCORE_BLOCK];
    let mut k0 = 0;
    // Full blocks with a constant length, lane-wise sums: no loop left after unrolling.
    while k0 + SCORE_BLOCK <= ax.len() {
        sampson_lanes(
            &fc,
            &ax[k0..k0 + SCORE_BLOCK],
            &ay[k0..k0 + SCORE_BLOCK],
            &bx[k0..k0 + SCORE_BLOCK],
            &by[k0..k0 + SCORE_BLOCK],
            th,
            &mut c,
            &mut s,
        );
        k0 += SCORE_BLOCK;
        if k0 % BOUND_CHECK == 0 {
            let h = [s[0] + s[4], s[1] + s[5], s[2] + s[6], s[3] + s[7]];
            let partial = ((h[0] + h[2]) + (h[1] + h[3])).to_f64();
            if partial >= bound {
                return (c.iter().sum::<u32>() as usize, partial);
            }
        }
    }
    // A pairwise sum of the lanes in `T` and one conversion: in the hot loop a block is one
    // kernel application, and a chain of eight conversions and dependent adds cost more than it.
    let mut ct = c.iter().sum::<u32>() as usize;
    let h = [s[0] + s[4], s[1] + s[5], s[2] + s[6], s[3] + s[7]];
    let mut st = ((h[0] + h[2]) + (h[1] + h[3])).to_f64();
    for k in k0..ax.len() {
        let (mut c1, mut s1) = ([0u32; 1], [T::ZERO; 1]);
        sampson_lanes(
            &fc,
            &ax[k..=k],
            &ay[k..=k],
            &bx[k..=k],
            &by[k..=k],
            th,
            &mut c1,
            &mut s1,
        );
        ct += c1[0] as usize;
        st += s1[0].to_f64();
    }
    (ct, st)
}

/// The kernel on `L` points (coordinates `ax, ay` in image 0, `bx, by` in image 1; `f` row-major),
/// adding each lane's consistency and capped score to `c`, `s`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn sampson_lanes<T: Lane, const L: usize>(
    f: &[T; 9],
    ax: &[T],
    ay: &[T],
    bx: &[T],
    by: &[T],
    th_sq: T,
    c: &mut [u32; L],
    s: &mut [T; L],
) {
    let (ax, ay, bx, by) = (&ax[..L], &ay[..L], &bx[..L], &by[..L]);
    for k in 0..L {
        let (e, g0, g1) = epipolar_parts(f, ax[k], ay[k], bx[k], by[k]);
        let den = g0 + g1;
        let e2 = e * e;
        let r = e2 / den;
        let ok = e2 < th_sq * den;
        c[k] += ok as u32;
        s[k] = s[k] + if ok { r } else { th_sq };
    }
}

/// [`Estimator::score_model`] with the Sampson kernel: the model's coefficients are converted
/// once, then [`score_blocks`] drives one kernel application per block.
#[inline(always)]
fn sampson_model_portable<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    n: usize,
    th_sq: f64,
    bound: f64,
    test: Option<&SprtTest>,
) -> ScoreOutcome {
    let blocks = SampsonBlocks {
        f: std::array::from_fn(|k| T::of(f[(k / 3, k % 3)])),
        th: T::of(th_sq),
        soa,
    };
    score_blocks(n.min(soa[0].len()), bound, test, blocks)
}

/// One model's blocks for [`score_blocks`]: its coefficients converted once.
struct SampsonBlocks<'a, T> {
    f: [T; 9],
    th: T,
    soa: &'a [Vec<T>; 4],
}

impl<T: Lane> BlockScorer for SampsonBlocks<'_, T> {
    #[inline(always)]
    fn score(&mut self, pos: usize, len: usize) -> (usize, f64) {
        let [ax, ay, bx, by] = self.soa;
        if len == SCORE_BLOCK {
            let end = pos + SCORE_BLOCK;
            let (mut c, mut s) = ([0u32; SCORE_BLOCK], [T::ZERO; SCORE_BLOCK]);
            sampson_lanes(
                &self.f,
                &ax[pos..end],
                &ay[pos..end],
                &bx[pos..end],
                &by[pos..end],
                self.th,
                &mut c,
                &mut s,
            );
            let h = [s[0] + s[4], s[1] + s[5], s[2] + s[6], s[3] + s[7]];
            (
                c.iter().sum::<u32>() as usize,
                ((h[0] + h[2]) + (h[1] + h[3])).to_f64(),
            )
        } else {
            let (mut ct, mut st) = (0usize, 0.0f64);
            for k in pos..pos + len {
                let (mut c1, mut s1) = ([0u32; 1], [T::ZERO; 1]);
                sampson_lanes(
                    &self.f,
                    &ax[k..=k],
                    &ay[k..=k],
                    &bx[k..=k],
                    &by[k..=k],
                    self.th,
                    &mut c1,
                    &mut s1,
                );
                ct += c1[0] as usize;
                st += s1[0].to_f64();
            }
            (ct, st)
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sampson_model_avx2<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    n: usize,
    th_sq: f64,
    bound: f64,
    test: Option<&SprtTest>,
) -> ScoreOutcome {
    sampson_model_portable(f, soa, n, th_sq, bound, test)
}

#[inline(always)]
fn sampson_model<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    n: usize,
    th_sq: f64,
    bound: f64,
    test: Option<&SprtTest>,
    avx2: bool,
) -> ScoreOutcome {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2 {
            // SAFETY: `avx2` is set only where the feature was detected.
            return unsafe { sampson_model_avx2(f, soa, n, th_sq, bound, test) };
        }
    }
    let _ = avx2;
    sampson_model_portable(f, soa, n, th_sq, bound, test)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sampson_score_avx2<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    pos: usize,
    len: usize,
    th_sq: f64,
    bound: f64,
) -> (usize, f64) {
    sampson_score_portable(f, soa, pos, len, th_sq, bound)
}

#[inline(always)]
fn sampson_score<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    pos: usize,
    len: usize,
    th_sq: f64,
    avx2: bool,
) -> (usize, f64) {
    sampson_score_bounded(f, soa, pos, len, th_sq, f64::INFINITY, avx2)
}

/// [`sampson_score`] with an early exit at `bound` (see [`sampson_score_portable`]).
#[inline(always)]
fn sampson_score_bounded<T: Lane>(
    f: &Matrix3<f64>,
    soa: &[Vec<T>; 4],
    pos: usize,
    len: usize,
    th_sq: f64,
    bound: f64,
    avx2: bool,
) -> (usize, f64) {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2 {
            // SAFETY: `avx2` is set only where the feature was detected.
            return unsafe { sampson_score_avx2(f, soa, pos, len, th_sq, bound) };
        }
    }
    let _ = avx2;
    sampson_score_portable(f, soa, pos, len, th_sq, bound)
}

/// The inliers of `f` (squared Sampson distance below `th_sq`) in input order, into `idx`, with
/// their Sampson weights `1 / |∇(x̃₁ᵀF̂x̃₀)|²` in the normalised frame into `w` (`is = (1/s₀²,
/// 1/s₁²)`, the gradient halves in pixels divided by the other image's normalisation scale).
/// Eight points at a time, so that the arithmetic (that of [`sampson_parts`]) vectorises; the
/// selection is then a scalar pass over the eight.
#[inline(always)]
fn irls_select_portable(
    f: &Matrix3<f64>,
    soa: &[Vec<f64>; 4],
    th_sq: f64,
    is: (f64, f64),
    idx: &mut Vec<usize>,
    w: &mut Vec<f64>,
) {
    let [ax, ay, bx, by] = soa;
    let n = ax.len().min(ay.len()).min(bx.len()).min(by.len());
    let (is0, is1) = is;
    let fc: [f64; 9] = std::array::from_fn(|k| f[(k / 3, k % 3)]);
    let mut i0 = 0;
    // No closures here: one would be compiled apart from the caller's `target_feature`.
    while i0 + 8 <= n {
        let (mut ok, mut wk) = ([false; 8], [0.0f64; 8]);
        irls_lanes(
            &fc,
            [&ax[i0..i0 + 8], &ay[i0..i0 + 8], &bx[i0..i0 + 8], &by[i0..i0 + 8]],
            th_sq,
            (is0, is1),
            &mut ok,
            &mut wk,
        );
        for k in 0..8 {
            if ok[k] {
                idx.push(i0 + k);
                w.push(wk[k]);
            }
        }
        i0 += 8;
    }
    for i in i0..n {
        let (mut ok, mut wk) = ([false; 1], [0.0f64; 1]);
        irls_lanes(
            &fc,
            [&ax[i..=i], &ay[i..=i], &bx[i..=i], &by[i..=i]],
            th_sq,
            (is0, is1),
            &mut ok,
            &mut wk,
        );
        if ok[0] {
            idx.push(i);
            w.push(wk[0]);
        }
    }
}

/// The arithmetic of [`irls_select_portable`] on `L` points ([`epipolar_parts`], then the test
/// and the weight).
#[inline(always)]
fn irls_lanes<const L: usize>(
    f: &[f64; 9],
    [ax, ay, bx, by]: [&[f64]; 4],
    th_sq: f64,
    (is0, is1): (f64, f64),
    ok: &mut [bool; L],
    w: &mut [f64; L],
) {
    let (ax, ay, bx, by) = (&ax[..L], &ay[..L], &bx[..L], &by[..L]);
    for k in 0..L {
        let (e, g0, g1) = epipolar_parts(f, ax[k], ay[k], bx[k], by[k]);
        let den = g0 + g1;
        ok[k] = (den > 0.0) & (e * e < th_sq * den);
        let g = g0 * is1 + g1 * is0;
        w[k] = if g > 1e-300 { 1.0 / g } else { 0.0 };
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn irls_select_avx2(
    f: &Matrix3<f64>,
    soa: &[Vec<f64>; 4],
    th_sq: f64,
    is: (f64, f64),
    idx: &mut Vec<usize>,
    w: &mut Vec<f64>,
) {
    irls_select_portable(f, soa, th_sq, is, idx, w)
}

fn irls_select(
    f: &Matrix3<f64>,
    soa: &[Vec<f64>; 4],
    th_sq: f64,
    is: (f64, f64),
    idx: &mut Vec<usize>,
    w: &mut Vec<f64>,
    avx2: bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2 {
            // SAFETY: `avx2` is set only where the feature was detected.
            return unsafe { irls_select_avx2(f, soa, th_sq, is, idx, w) };
        }
    }
    let _ = avx2;
    irls_select_portable(f, soa, th_sq, is, idx, w)
}

/// `T₁ᵀ·F·T₀` for two Hartley normalisations (`T = [s 0 a; 0 s b; 0 0 1]`, see
/// [`hartley_normalisation`]) without multiplying their zeros: once per minimal sample.
#[inline]
fn denormalise_hartley(t0: &Matrix3<f64>, t1: &Matrix3<f64>, f: &Matrix3<f64>) -> Matrix3<f64> {
    let (s0, a0, b0) = (t0[(0, 0)], t0[(0, 2)], t0[(1, 2)]);
    let (s1, a1, b1) = (t1[(0, 0)], t1[(0, 2)], t1[(1, 2)]);
    // M = F·T₀: columns s₀f₀, s₀f₁, a₀f₀ + b₀f₁ + f₂.
    let m = Matrix3::from_fn(|r, c| match c {
        0 | 1 => s0 * f[(r, c)],
        _ => a0 * f[(r, 0)] + b0 * f[(r, 1)] + f[(r, 2)],
    });
    // T₁ᵀ·M: rows s₁m₀, s₁m₁, a₁m₀ + b₁m₁ + m₂.
    Matrix3::from_fn(|r, c| match r {
        0 | 1 => s1 * m[(r, c)],
        _ => a1 * m[(0, c)] + b1 * m[(1, c)] + m[(2, c)],
    })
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
                // The pencil goes to pixels once; each root's F is then a combination of the two.
                if let Some(p) = pencil_7pt(&a, &b) {
                    let g2 = denormalise_hartley(&self.t0, &self.t1, &p.f2);
                    let gd = denormalise_hartley(&self.t0, &self.t1, &p.d);
                    for &al in &p.roots[..p.k] {
                        let g = g2 + gd * al;
                        let n = g.norm();
                        if n > 0.0 && n.is_finite() {
                            models.push(g / n);
                        }
                    }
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
    #[inline(always)]
    fn residual_sq_capped(&self, f: &Matrix3<f64>, i: usize, th_sq: f64) -> f64 {
        sampson_capped(f, &self.x0[i], &self.x1[i], th_sq)
    }
    fn set_score_order(&mut self, order: &[u32]) {
        // One pass over the order (the driver redraws it during a run).
        let n = order.len();
        for c in self.soa.iter_mut() {
            c.resize(n, 0.0);
        }
        for c in self.soa32.iter_mut() {
            c.resize(n, 0.0);
        }
        let [a0, a1, a2, a3] = &mut self.soa;
        let [b0, b1, b2, b3] = &mut self.soa32;
        for (p, &i) in order.iter().enumerate() {
            let (u, v) = (self.x0[i as usize], self.x1[i as usize]);
            (a0[p], a1[p], a2[p], a3[p]) = (u.x, u.y, v.x, v.y);
            (b0[p], b1[p], b2[p], b3[p]) = (u.x as f32, u.y as f32, v.x as f32, v.y as f32);
        }
    }
    #[inline(always)]
    fn score_block(&self, f: &Matrix3<f64>, pos: usize, idx: &[u32], th_sq: f64) -> (usize, f64) {
        sampson_score(f, &self.soa32, pos, idx.len(), th_sq, self.avx2)
    }
    #[inline(always)]
    fn score_model(
        &self,
        f: &Matrix3<f64>,
        order: &[u32],
        th_sq: f64,
        bound: f64,
        test: Option<&SprtTest>,
    ) -> ScoreOutcome {
        sampson_model(f, &self.soa32, order.len(), th_sq, bound, test, self.avx2)
    }
    fn refine(&mut self, model: &Matrix3<f64>, final_pass: bool) -> Option<Matrix3<f64>> {
        match self.kind {
            Kind::Fundamental => self.refine_fundamental(model, final_pass),
            Kind::Essential => self.refine_essential(model, final_pass),
        }
    }
}

impl TwoViewEstimator<'_> {
    /// LO for E: the linear IRLS fit can move the translation direction when it projects back
    /// onto the manifold, so both the minimal model and its linear refinement seed an LM on the
    /// essential manifold (truncated Sampson loss at the threshold, the MSAC score's shape), each
    /// from the decomposition with the most inliers in front of both cameras; the lower cost wins.
    fn refine_essential(&mut self, model: &Matrix3<f64>, final_pass: bool) -> Option<Matrix3<f64>> {
        let loss = Loss {
            kind: LossKind::Truncated,
            scale: self.th_sq.sqrt(),
        };
        let iters = if final_pass { 30 } else { 10 };
        let linear = self.refine_linear(model, final_pass);
        let inner = if final_pass { None } else { self.inner_minimal_essential(model) };
        let mut best: Option<(f64, Matrix3<f64>)> = None;
        for start in std::iter::once(*model).chain(linear).chain(inner) {
            self.idx.clear();
            for i in 0..self.x0.len() {
                if sampson_sq(&start, &self.x0[i], &self.x1[i]) < self.th_sq {
                    self.idx.push(i);
                }
            }
            if self.idx.len() < 5 {
                continue;
            }
            let Some((r, t, _)) = pose_from_essential(&start, self.x0, self.x1, &self.idx) else {
                continue;
            };
            let out = refine_relative_pose(&r, &t, self.x0, self.x1, &loss, iters);
            if out.num_used < 5 {
                continue;
            }
            if best.as_ref().is_none_or(|b| out.cost < b.0) {
                best = Some((out.cost, essential_from_pose(&out.r, &out.t)));
            }
        }
        best.map(|b| b.1)
            .filter(|e| e.iter().all(|v| v.is_finite()))
    }

    /// The inner RANSAC of LO for E (Chum, Matas & Kittler, "Locally Optimized RANSAC", 2003):
    /// five-point samples drawn from the inliers of `model`, scored on all correspondences.
    /// Nearly every such sample is all-inlier, so this explores in a few dozen samples what the
    /// outer loop reaches only by luck: on a narrow view the cost has a long flat valley (the
    /// rotation–translation ambiguity) with more than one basin, and the LMs from `model` and its
    /// linear fit stay in the basin they start in. Returns the best model when it beats `model`.
    fn inner_minimal_essential(&mut self, model: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        let mut pool = std::mem::take(&mut self.pool);
        pool.clear();
        pool.extend((0..self.x0.len()).filter(|&i| sampson_sq(model, &self.x0[i], &self.x1[i]) < self.th_sq));
        let mut best = None;
        if pool.len() >= 2 * 5 {
            let mut best_sc = self.score(model);
            let mut sample = [0usize; 5];
            let mut models = Vec::with_capacity(10);
            for _ in 0..LO_INNER_MINIMAL_SAMPLES {
                draw_from_pool(&mut self.rng, &mut pool, &mut sample);
                models.clear();
                self.minimal_solve(&sample, &mut models);
                for e in &models {
                    let sc = self.score(e);
                    if sc < best_sc {
                        best_sc = sc;
                        best = Some(*e);
                    }
                }
            }
        }
        self.pool = pool;
        best
    }

    /// MSAC score of `f` on every correspondence (in the score order: a sum does not care), in
    /// f64: local optimisation compares scores of near-equal models (in f32 it saved no time we
    /// could measure, and `bench fundamental`'s recovery at 85 % outliers was 0.9 points lower
    /// over 12 seeds).
    fn score(&self, f: &Matrix3<f64>) -> f64 {
        sampson_score(f, &self.soa, 0, self.x0.len(), self.th_sq, self.avx2).1
    }

    /// [`Self::score`] when it is below `bound`; otherwise some value `≥ bound`, found early.
    fn score_below(&self, f: &Matrix3<f64>, bound: f64) -> f64 {
        sampson_score_bounded(f, &self.soa, 0, self.x0.len(), self.th_sq, bound, self.avx2).1
    }

    /// LO for F (after Lebeda, Matas & Chum, "Fixing the Locally Optimized RANSAC", BMVC 2012),
    /// repeated while it improves the MSAC score: see [`Self::inner_lo`]. The final pass is the
    /// plain iteratively reweighted 8-point on the inliers.
    fn refine_fundamental(
        &mut self,
        model: &Matrix3<f64>,
        final_pass: bool,
    ) -> Option<Matrix3<f64>> {
        if final_pass {
            return self.refine_schedule(model, 10, 1.0);
        }
        let mut best = *model;
        let mut best_sc = self.score(model);
        let mut any = false;
        for _ in 0..LO_REPEATS {
            let Some((c, sc)) = self.inner_lo(&best, best_sc) else {
                break;
            };
            // A repeat only pays when the last one moved the model.
            if sc < best_sc * (1.0 - 1e-9) {
                best = c;
                best_sc = sc;
                any = true;
            } else {
                break;
            }
        }
        if any {
            Some(best)
        } else {
            self.refine_schedule(model, 4, 1.0)
        }
    }

    /// One LO step for F: iteratively reweighted 8-point from `model` with the inlier threshold
    /// shrinking from `m·τ` to `τ` (a wide first step lets a partly right model collect the
    /// inliers it is near), then an inner RANSAC of non-minimal samples drawn from the inliers
    /// of the better of the two, each fitted by the linear 8-point. A model from a sample with a few
    /// outliers explains only part of the true inliers; inner samples from that part land
    /// closer to the truth and the repeats of [`Self::refine_fundamental`] climb the rest of the
    /// way. Returns the best model and its MSAC score when one beats `score`.
    fn inner_lo(&mut self, model: &Matrix3<f64>, score: f64) -> Option<(Matrix3<f64>, f64)> {
        let (mult, rounds, ss) = (LO_THRESHOLD_MULT, LO_ROUNDS, LO_SAMPLE_SIZE);
        let mut best: Option<(Matrix3<f64>, f64)> = None;
        if let Some(c) = self.refine_schedule(model, rounds, mult) {
            let sc = self.score_below(&c, score);
            if sc < score {
                best = Some((c, sc));
            }
        }
        let base = best.as_ref().map_or(*model, |b| b.0);
        let mut pool = std::mem::take(&mut self.pool);
        pool.clear();
        pool.extend(
            (0..self.x0.len())
                .filter(|&i| sampson_sq(&base, &self.x0[i], &self.x1[i]) < self.th_sq),
        );
        if pool.len() >= 2 * ss {
            let mut sample = std::mem::take(&mut self.sample);
            sample.clear();
            sample.resize(ss, 0);
            // Inner samples are drawn from the base model's inliers, so their least-squares F
            // lies near it: inverse iteration from it finds the smallest eigenvector of the
            // normal equations in a few solves, where a full eigendecomposition per sample was
            // the largest cost of local optimisation (the same vector; eigen stays the fallback).
            let start = self.to_normalised(&base);
            for _ in 0..LO_INNER_SAMPLES {
                draw_from_pool(&mut self.rng, &mut pool, &mut sample);
                let fit = match &start {
                    Some(st) => eight_point_warm(&self.n0, &self.n1, &sample, None, st),
                    None => eight_point_raw(&self.n0, &self.n1, &sample, None),
                };
                let Some(fh) = fit else {
                    continue;
                };
                // Scored as fitted: polishing every inner sample cost more time than it won
                // recall on `bench fundamental`; the best one seeds the next repeat instead.
                let c = self.denormalise(&enforce_rank2(&fh));
                let bound = best.as_ref().map_or(score, |b| b.1);
                let sc = self.score_below(&c, bound);
                if sc < bound {
                    best = Some((c, sc));
                }
            }
            self.sample = sample;
        }
        self.pool = pool;
        best
    }

    /// LO by iteratively reweighted 8-point least squares on the inliers (Sampson weights).
    fn refine_linear(&mut self, model: &Matrix3<f64>, final_pass: bool) -> Option<Matrix3<f64>> {
        self.refine_schedule(model, if final_pass { 10 } else { 4 }, 1.0)
    }

    /// Iteratively reweighted 8-point: `rounds` fits on the inliers of the current model, the
    /// threshold multiplier falling linearly from `mult` to 1 over the first half of the rounds.
    /// Stops early once the inlier set repeats at the final threshold.
    fn refine_schedule(
        &mut self,
        model: &Matrix3<f64>,
        rounds: usize,
        mult: f64,
    ) -> Option<Matrix3<f64>> {
        let mut f_in = *model;
        let mut prev_inl = 0;
        let shrink = (rounds / 2).max(1);
        for round in 0..rounds {
            let m = if round >= shrink {
                1.0
            } else {
                mult + (1.0 - mult) * round as f64 / shrink as f64
            };
            let th_sq = self.th_sq * m * m;
            let fnorm = self.to_normalised(&f_in)?;
            self.idx.clear();
            self.w.clear();
            // Sampson weight in the normalised frame, 1 / |∇(x̃₁ᵀF̂x̃₀)|²: the gradient halves
            // are those in pixels divided by the other image's normalisation scale.
            let (is0, is1) = (
                1.0 / (self.t0[(0, 0)] * self.t0[(0, 0)]),
                1.0 / (self.t1[(0, 0)] * self.t1[(0, 0)]),
            );
            irls_select(
                &f_in,
                &self.soa_in,
                th_sq,
                (is0, is1),
                &mut self.idx,
                &mut self.w,
                self.avx2,
            );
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
            let fh = eight_point_warm(&self.n0, &self.n1, &self.idx, Some(&self.w), &fnorm)?;
            let f_new = self.denormalise(&fh);
            f_in = match self.kind {
                Kind::Fundamental => self.denormalise(&enforce_rank2(&fh)),
                Kind::Essential => {
                    let e = project_essential(&f_new);
                    e / e.norm()
                }
            };
            if m == 1.0 && self.idx.len() == prev_inl && rounds < 10 {
                break;
            }
            prev_inl = if m == 1.0 { self.idx.len() } else { 0 };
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

/// `sample.len()` distinct entries of `pool` (a partial Fisher–Yates shuffle of its front).
fn draw_from_pool(rng: &mut SplitMix64, pool: &mut [usize], sample: &mut [usize]) {
    for k in 0..sample.len() {
        let j = k + rng.below(pool.len() - k);
        pool.swap(k, j);
        sample[k] = pool[k];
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
    let mut est = TwoViewEstimator::new(
        Kind::Fundamental,
        x0_px,
        x1_px,
        opts.threshold_px,
        opts.seed,
    );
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
    let mut est = TwoViewEstimator::new(
        Kind::Essential,
        &n0,
        &n1,
        opts.threshold_px / f_mean,
        opts.seed,
    );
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
    #[inline(always)]
    fn residual_sq_capped(&self, m: &Matrix3<f64>, i: usize, th_sq: f64) -> f64 {
        self.0.residual_sq_capped(m, i, th_sq)
    }
    fn refine(&mut self, m: &Matrix3<f64>, final_pass: bool) -> Option<Matrix3<f64>> {
        self.0.refine(m, final_pass)
    }
    fn set_score_order(&mut self, order: &[u32]) {
        self.0.set_score_order(order)
    }
    #[inline(always)]
    fn score_block(&self, m: &Matrix3<f64>, pos: usize, idx: &[u32], th_sq: f64) -> (usize, f64) {
        self.0.score_block(m, pos, idx, th_sq)
    }
    #[inline(always)]
    fn score_model(
        &self,
        m: &Matrix3<f64>,
        order: &[u32],
        th_sq: f64,
        bound: f64,
        test: Option<&SprtTest>,
    ) -> ScoreOutcome {
        self.0.score_model(m, order, th_sq, bound, test)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::fundamental_7pt::fundamental_7pt;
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

    /// True inliers of `f` among indices `from..` (the problem's inliers) at `th` px.
    fn recovered(
        f: &Matrix3<f64>,
        x0: &[Vector2<f64>],
        x1: &[Vector2<f64>],
        from: usize,
        th: f64,
    ) -> f64 {
        let k = (from..x0.len())
            .filter(|&i| sampson_sq(f, &x0[i], &x1[i]) < th * th)
            .count();
        k as f64 / (x0.len() - from) as f64
    }

    #[test]
    fn lo_climbs_from_models_of_contaminated_samples() {
        // At 85 % outliers all-inlier 7-samples are too rare for a 10 000-sample budget; models
        // from samples with two outliers that still explain 25–70 of the 150 true inliers are
        // what the search finds. The repeated inner-RANSAC LO must take most of them all the way.
        let (_, _, _, x0, x1) = problem(1000, 0.85, 1.0, 11);
        let mut est = TwoViewEstimator::new(Kind::Fundamental, &x0, &x1, 3.0, 1);
        let mut rng = SplitMix64::new(12);
        let mut starts = Vec::new();
        let mut models = Vec::new();
        while starts.len() < 12 {
            let mut s = [0usize; 7];
            for (k, v) in s.iter_mut().enumerate() {
                *v = if k < 5 {
                    850 + rng.below(150)
                } else {
                    rng.below(850)
                };
            }
            if (0..7).any(|a| (0..a).any(|b| s[a] == s[b])) {
                continue;
            }
            models.clear();
            est.minimal_solve(&s, &mut models);
            for m in &models {
                let r = recovered(m, &x0, &x1, 850, 3.0);
                if (25.0 / 150.0..=70.0 / 150.0).contains(&r) && starts.len() < 12 {
                    starts.push(*m);
                }
            }
        }
        let (mut ok_lo, mut ok_plain) = (0, 0);
        for m in &starts {
            if est
                .refine(m, false)
                .is_some_and(|f| recovered(&f, &x0, &x1, 850, 3.0) > 0.9)
            {
                ok_lo += 1;
            }
            if est
                .refine_schedule(m, 4, 1.0)
                .is_some_and(|f| recovered(&f, &x0, &x1, 850, 3.0) > 0.9)
            {
                ok_plain += 1;
            }
        }
        assert!(ok_lo >= 9, "LO reached the truth from {ok_lo} of 12 starts");
        assert!(ok_plain < ok_lo, "plain IRLS {ok_plain} vs LO {ok_lo}");
    }

    #[test]
    fn fundamental_at_85_percent_outliers_within_10000_samples() {
        let o = RansacOptions {
            threshold_px: 3.0,
            confidence: 0.999,
            max_iterations: 10_000,
            ..Default::default()
        };
        let mut sum = 0.0;
        for seed in 20..26 {
            let (_, _, _, x0, x1) = problem(1000, 0.85, 1.0, seed);
            let r = estimate_fundamental(&x0, &x1, &o).unwrap();
            sum += recovered(&r.f, &x0, &x1, 850, 3.0);
        }
        assert!(sum / 6.0 > 0.75, "mean recovered {}", sum / 6.0);
    }

    #[test]
    fn capped_sampson_agrees_below_the_threshold() {
        let (_, _, _, x0, x1) = problem(300, 0.5, 1.0, 13);
        let f = super::super::fundamental_8pt::fundamental_8pt(&x0[150..], &x1[150..]).unwrap();
        let th_sq = 4.0;
        let (mut below, mut above) = (0, 0);
        for (a, b) in x0.iter().zip(&x1) {
            let r = sampson_sq(&f, a, b);
            let c = sampson_capped(&f, a, b, th_sq);
            if r < th_sq {
                assert!((c - r).abs() <= 1e-12 * r.max(1e-300), "{c} vs {r}");
                below += 1;
            } else {
                assert!(c >= th_sq);
                above += 1;
            }
        }
        assert!(below > 100 && above > 100, "{below} {above}");
        // The vectorised block kernel (both code paths) gives the same count and score as the
        // scalar form, block by block and over everything.
        let mut est = TwoViewEstimator::new(Kind::Fundamental, &x0, &x1, 2.0, 1);
        let order: Vec<u32> = (0..x0.len() as u32).rev().collect();
        est.set_score_order(&order);
        for avx2 in [false, est.avx2] {
            let mut pos = 0;
            let (mut ct, mut st) = (0, 0.0);
            while pos < order.len() {
                let len = SCORE_BLOCK.min(order.len() - pos);
                let (c, sc) = sampson_score(&f, &est.soa, pos, len, th_sq, avx2);
                let (mut c_ref, mut s_ref) = (0, 0.0);
                for &i in &order[pos..pos + len] {
                    let r = sampson_capped(&f, &x0[i as usize], &x1[i as usize], th_sq);
                    c_ref += (r < th_sq) as usize;
                    s_ref += r.min(th_sq);
                }
                assert_eq!(c, c_ref);
                assert!((sc - s_ref).abs() <= 1e-12 * s_ref, "{sc} vs {s_ref}");
                ct += c;
                st += sc;
                pos += len;
            }
            let (c_all, s_all) = sampson_score(&f, &est.soa, 0, order.len(), th_sq, avx2);
            assert_eq!(c_all, ct);
            assert!((s_all - st).abs() <= 1e-9 * st);
            assert!((est.score(&f) - st).abs() <= 1e-9 * st);
        }
    }

    #[test]
    fn irls_selection_is_the_scalar_one() {
        // 301 points: 37 blocks of eight and a tail of five; inliers of a model from a few points.
        let (_, _, _, x0, x1) = problem(301, 0.4, 1.0, 41);
        let est = TwoViewEstimator::new(Kind::Fundamental, &x0, &x1, 3.0, 1);
        let f = super::super::fundamental_8pt::fundamental_8pt(&x0[200..], &x1[200..]).unwrap();
        let (th_sq, is) = (16.0, (0.3, 0.7));
        let (mut idx_ref, mut w_ref) = (Vec::new(), Vec::new());
        for i in 0..x0.len() {
            let (e, g0, g1) = sampson_parts(&f, &x0[i], &x1[i]);
            let den = g0 + g1;
            if den > 0.0 && e * e < th_sq * den {
                idx_ref.push(i);
                let g = g0 * is.1 + g1 * is.0;
                w_ref.push(if g > 1e-300 { 1.0 / g } else { 0.0 });
            }
        }
        assert!(idx_ref.len() > 150 && idx_ref.len() < 301, "{}", idx_ref.len());
        assert!(idx_ref.iter().any(|&i| i >= 296), "the tail holds an inlier");
        for avx2 in [false, est.avx2] {
            let (mut idx, mut w) = (vec![7usize], vec![0.5]);
            irls_select(&f, &est.soa_in, th_sq, is, &mut idx, &mut w, avx2);
            // Appended after what was there, bit for bit the scalar selection.
            assert_eq!(idx[1..], idx_ref[..]);
            assert_eq!(w[1..], w_ref[..]);
        }
    }

    #[test]
    fn hartley_denormalisation_is_the_matrix_product() {
        let (_, _, _, x0, x1) = problem(50, 0.3, 1.0, 3);
        let (t0, t1) = (hartley_normalisation(&x0), hartley_normalisation(&x1));
        let mut rng = SplitMix64::new(1);
        let f = Matrix3::from_fn(|_, _| rng.normal());
        let d = denormalise_hartley(&t0, &t1, &f) - t1.transpose() * f * t0;
        assert!(d.amax() < 1e-12 * f.amax(), "{d}");
    }

    #[test]
    fn f32_kernel_classifies_as_f64_away_from_the_threshold() {
        // Pixel coordinates of a 1024 × 768 pair: the f32 kernel of the hot loop against the
        // scalar f64 Sampson distance, on the true model and on models fitted to few points.
        let (_, _, _, x0, x1) = problem(2000, 0.5, 1.0, 17);
        let th_sq = 9.0;
        let mut est = TwoViewEstimator::new(Kind::Fundamental, &x0, &x1, 3.0, 1);
        let order: Vec<u32> = (0..x0.len() as u32).collect();
        est.set_score_order(&order);
        let mut rng = SplitMix64::new(5);
        let mut models = vec![super::super::fundamental_8pt::fundamental_8pt(&x0[1000..], &x1[1000..]).unwrap()];
        for _ in 0..20 {
            let idx: Vec<usize> = (0..8).map(|_| rng.below(x0.len())).collect();
            let a: Vec<_> = idx.iter().map(|&i| x0[i]).collect();
            let b: Vec<_> = idx.iter().map(|&i| x1[i]).collect();
            if let Ok(f) = super::super::fundamental_8pt::fundamental_8pt(&a, &b) {
                models.push(f);
            }
        }
        assert!(models.len() > 15);
        let (mut near, mut inl) = (0, 0);
        for f in &models {
            for avx2 in [false, est.avx2] {
                let (mut c_ref, mut s_ref, mut slack) = (0usize, 0.0, 0usize);
                for (a, b) in x0.iter().zip(&x1) {
                    let r = sampson_sq(f, a, b);
                    c_ref += (r < th_sq) as usize;
                    s_ref += r.min(th_sq);
                    // Within 1e-4 px of the threshold a point may fall either way.
                    slack += ((r.sqrt() - 3.0).abs() < 1e-4) as usize;
                }
                let (c, sc) = sampson_score(f, &est.soa32, 0, order.len(), th_sq, avx2);
                assert!(c.abs_diff(c_ref) <= slack, "{c} vs {c_ref} (slack {slack})");
                assert!((sc - s_ref).abs() <= 1e-5 * s_ref, "{sc} vs {s_ref}");
                near += slack;
                inl += c_ref;
            }
        }
        assert!(inl > 2000 && near < 5, "{inl} {near}");
    }

    #[test]
    fn score_model_matches_the_block_by_block_driver() {
        // The estimator's own block loop against the driver's default (score_block per block):
        // the same exits, counts and scores, bit for bit, with and without AVX2.
        let (_, _, _, x0, x1) = problem(1003, 0.7, 1.0, 23);
        let mut est = TwoViewEstimator::new(Kind::Fundamental, &x0, &x1, 3.0, 1);
        let mut rng = SplitMix64::new(9);
        let mut order: Vec<u32> = (0..x0.len() as u32).collect();
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i + 1));
        }
        est.set_score_order(&order);
        let good = super::super::fundamental_8pt::fundamental_8pt(&x0[700..], &x1[700..]).unwrap();
        let bad = super::super::fundamental_8pt::fundamental_8pt(&x0[..20], &x1[..20]).unwrap();
        let th_sq = est.th_sq;
        let sprt = SprtTest {
            ln_in: (0.01f64 / 0.3).ln(),
            ln_out: (0.99f64 / 0.7).ln(),
            ln_a: 3.0,
        };
        let mut exits = [0usize; 3];
        for f in [good, bad] {
            for bound in [f64::INFINITY, 4000.0, 100.0] {
                for test in [None, Some(&sprt)] {
                    for avx2 in [false, est.avx2] {
                        let ours = sampson_model(&f, &est.soa32, order.len(), th_sq, bound, test, avx2);
                        let driver = super::super::ransac::score_blocks(order.len(), bound, test, |pos, len| {
                            sampson_score(&f, &est.soa32, pos, len, th_sq, avx2)
                        });
                        assert_eq!(ours, driver);
                        let e = if ours.rejected { 0 } else if ours.tested < order.len() { 1 } else { 2 };
                        exits[e] += 1;
                    }
                }
            }
        }
        // Every kind of exit was exercised: SPRT, bound, and the end of the data (incl. the tail).
        assert!(exits.iter().all(|&k| k > 0), "{exits:?}");
        assert_eq!(order.len() % SCORE_BLOCK, 3);
    }

    #[test]
    fn sprt_keeps_every_inlier_of_a_clean_problem_and_is_seeded() {
        let (_, _, _, x0, x1) = problem(1000, 0.0, 1.0, 31);
        let o = RansacOptions {
            threshold_px: 3.0,
            confidence: 0.999,
            ..Default::default()
        };
        let a = estimate_fundamental(&x0, &x1, &o).unwrap();
        // 1 px noise, 3 px threshold: all but the odd far tail.
        assert!(recovered(&a.f, &x0, &x1, 0, 3.0) > 0.99, "{:?}", a.stats);
        let b = estimate_fundamental(&x0, &x1, &o).unwrap();
        assert_eq!(a.f, b.f);
        assert_eq!(a.inliers, b.inliers);
        assert_eq!(a.stats.iterations, b.stats.iterations);
        assert_eq!(a.stats.residuals, b.stats.residuals);
        // At 60 % outliers the SPRT scores a rejected model on a few blocks, not on all points.
        let (_, _, _, x0, x1) = problem(1000, 0.6, 1.0, 32);
        let r = estimate_fundamental(&x0, &x1, &o).unwrap();
        assert!(r.stats.sprt_rejections > 1000, "{:?}", r.stats);
        assert!(
            r.stats.residuals < 40 * r.stats.sprt_rejections + 200_000,
            "{:?}",
            r.stats
        );
        assert!(recovered(&r.f, &x0, &x1, 600, 3.0) > 0.95, "{:?}", r.stats);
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
