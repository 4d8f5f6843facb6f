//! The scoring kernel of the absolute-pose RANSAC estimators (P3P and the upright 2-point): the
//! squared reprojection error of [`reprojection_sq`](super::refine::reprojection_sq), eight
//! correspondences at a time from a copy of the data laid out in the driver's score order.
//!
//! Why: on small, outlier-heavy problems (100 points, 10 % inliers) the RANSAC runs ~30 000
//! iterations and scoring the models was half the time, spent gathering points one by one. The
//! per-lane arithmetic is the scalar function's, operation for operation, and the block's sums are
//! taken in the scalar loop's order, so the counts and scores are bit for bit those of the
//! driver's default loop (tested below) and the search is unchanged.

use super::ransac::{score_blocks, BlockScorer, ScoreOutcome, SprtTest, SCORE_BLOCK};
use super::PoseRt;
use nalgebra::{Vector2, Vector3};

/// The [`Estimator`](super::ransac::Estimator) methods an absolute-pose estimator shares with
/// every other: data count, threshold, residual and the three scoring entry points, all on its
/// fields `xs` (normalised points), `xw` (world points), `scored` ([`ReprojectionData`]) and
/// `th_sq`. Expanded inside each estimator's `impl Estimator` so that the P3P and the upright
/// estimators cannot drift apart in how they score.
macro_rules! reprojection_scoring_methods {
    () => {
        fn num_data(&self) -> usize {
            self.xs.len()
        }
        fn threshold_sq(&self) -> f64 {
            self.th_sq
        }
        #[inline(always)]
        fn residual_sq(&self, m: &$crate::estimate::PoseRt, i: usize) -> f64 {
            $crate::estimate::refine::reprojection_sq(m, &self.xw[i], &self.xs[i])
        }
        fn set_score_order(&mut self, order: &[u32]) {
            self.scored.set_order(self.xw, self.xs, order);
        }
        #[inline(always)]
        fn score_block(&self, m: &$crate::estimate::PoseRt, pos: usize, idx: &[u32], th_sq: f64) -> (usize, f64) {
            self.scored.score_block(m, pos, idx.len(), th_sq)
        }
        #[inline(always)]
        fn score_model(
            &self,
            m: &$crate::estimate::PoseRt,
            order: &[u32],
            th_sq: f64,
            bound: f64,
            test: Option<&$crate::estimate::ransac::SprtTest>,
        ) -> $crate::estimate::ransac::ScoreOutcome {
            self.scored.score_model(m, order.len(), th_sq, bound, test)
        }
    };
}
pub(crate) use reprojection_scoring_methods;

/// World points and normalised image points in score order, one vector per coordinate.
pub(crate) struct ReprojectionData {
    /// `X, Y, Z, u, v`.
    c: [Vec<f64>; 5],
    avx2: bool,
}

impl ReprojectionData {
    /// An empty layout; [`ReprojectionData::set_order`] fills it.
    pub(crate) fn new() -> Self {
        ReprojectionData {
            c: Default::default(),
            avx2: super::avx2_detected(),
        }
    }

    /// Lays out `xw`, `xs` in `order` (the driver's score order, given at the start of a run and
    /// on each redraw).
    pub(crate) fn set_order(&mut self, xw: &[Vector3<f64>], xs: &[Vector2<f64>], order: &[u32]) {
        let n = order.len();
        for c in self.c.iter_mut() {
            c.resize(n, 0.0);
        }
        let [x, y, z, u, v] = &mut self.c;
        for (p, &i) in order.iter().enumerate() {
            let (w, s) = (xw[i as usize], xs[i as usize]);
            (x[p], y[p], z[p], u[p], v[p]) = (w.x, w.y, w.z, s.x, s.y);
        }
    }

    /// Consistent count and MSAC score of positions `pos..pos + len` (the default
    /// `Estimator::score_block`'s result for those positions).
    pub(crate) fn score_block(&self, m: &PoseRt, pos: usize, len: usize, th_sq: f64) -> (usize, f64) {
        let mut b = Blocks { m: coefficients(m), th: th_sq, c: &self.c };
        b.score(pos, len)
    }

    /// `Estimator::score_model` over the first `n` positions.
    pub(crate) fn score_model(
        &self,
        m: &PoseRt,
        n: usize,
        th_sq: f64,
        bound: f64,
        test: Option<&SprtTest>,
    ) -> ScoreOutcome {
        let n = n.min(self.c[0].len());
        #[cfg(target_arch = "x86_64")]
        {
            if self.avx2 {
                // SAFETY: `avx2` is set only where the feature was detected.
                return unsafe { score_model_avx2(m, &self.c, n, th_sq, bound, test) };
            }
        }
        score_model_portable(m, &self.c, n, th_sq, bound, test)
    }
}

/// `R` row-major, then `t`.
#[inline(always)]
fn coefficients(m: &PoseRt) -> [f64; 12] {
    let r = &m.r;
    [
        r[(0, 0)], r[(0, 1)], r[(0, 2)],
        r[(1, 0)], r[(1, 1)], r[(1, 2)],
        r[(2, 0)], r[(2, 1)], r[(2, 2)],
        m.t.x, m.t.y, m.t.z,
    ]
}

/// The squared reprojection errors of `L` points (infinite behind the camera), with the scalar
/// function's operations in its order, so that each lane equals it bit for bit.
#[inline(always)]
fn residual_lanes<const L: usize>(m: &[f64; 12], c: &[Vec<f64>; 5], pos: usize, out: &mut [f64; L]) {
    let (x, y, z) = (&c[0][pos..pos + L], &c[1][pos..pos + L], &c[2][pos..pos + L]);
    let (u, v) = (&c[3][pos..pos + L], &c[4][pos..pos + L]);
    for k in 0..L {
        let pz = m[6] * x[k] + m[7] * y[k] + m[8] * z[k] + m[11];
        let px = m[0] * x[k] + m[1] * y[k] + m[2] * z[k] + m[9];
        let py = m[3] * x[k] + m[4] * y[k] + m[5] * z[k] + m[10];
        let iz = 1.0 / pz;
        let du = px * iz - u[k];
        let dv = py * iz - v[k];
        let r = du * du + dv * dv;
        out[k] = if pz > 0.0 { r } else { f64::INFINITY };
    }
}

/// One model's blocks for [`score_blocks`]: its coefficients gathered once.
struct Blocks<'a> {
    m: [f64; 12],
    th: f64,
    c: &'a [Vec<f64>; 5],
}

impl BlockScorer for Blocks<'_> {
    #[inline(always)]
    fn score(&mut self, pos: usize, len: usize) -> (usize, f64) {
        let (mut n, mut s) = (0usize, 0.0f64);
        let mut tally = |r: f64| {
            let ok = r < self.th;
            n += ok as usize;
            s += if ok { r } else { self.th };
        };
        if len == SCORE_BLOCK {
            let mut r = [0.0; SCORE_BLOCK];
            residual_lanes(&self.m, self.c, pos, &mut r);
            // The scalar loop's summation order: the MSAC scores stay bit-identical.
            r.iter().for_each(|&r| tally(r));
        } else {
            for k in pos..pos + len {
                let mut r = [0.0; 1];
                residual_lanes(&self.m, self.c, k, &mut r);
                tally(r[0]);
            }
        }
        (n, s)
    }
}

#[inline(always)]
fn score_model_portable(
    m: &PoseRt,
    c: &[Vec<f64>; 5],
    n: usize,
    th_sq: f64,
    bound: f64,
    test: Option<&SprtTest>,
) -> ScoreOutcome {
    score_blocks(n, bound, test, Blocks { m: coefficients(m), th: th_sq, c })
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn score_model_avx2(
    m: &PoseRt,
    c: &[Vec<f64>; 5],
    n: usize,
    th_sq: f64,
    bound: f64,
    test: Option<&SprtTest>,
) -> ScoreOutcome {
    score_model_portable(m, c, n, th_sq, bound, test)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::refine::reprojection_sq;
    use crate::estimate::sampler::SplitMix64;
    use nalgebra::Rotation3;

    fn uniform(rng: &mut SplitMix64, a: f64, b: f64) -> f64 {
        a + (b - a) * rng.uniform()
    }

    /// The kernel against the scalar residual in the driver's default block loop: every count,
    /// score and exit bit for bit, with points behind the camera, one on the threshold and a NaN,
    /// for lengths that leave a tail, with and without AVX2.
    #[test]
    fn the_kernel_is_the_scalar_loop_bit_for_bit() {
        let mut rng = SplitMix64::new(5);
        for trial in 0..40 {
            let n = 1 + trial * 7;
            let axis = Vector3::new(uniform(&mut rng, -1.0, 1.0), uniform(&mut rng, -1.0, 1.0), uniform(&mut rng, -1.0, 1.0));
            let m = PoseRt {
                r: Rotation3::from_scaled_axis(axis).into_inner(),
                t: Vector3::new(uniform(&mut rng, -3.0, 3.0), uniform(&mut rng, -3.0, 3.0), uniform(&mut rng, 5.0, 9.0)),
            };
            let (mut xw, mut xs) = (Vec::new(), Vec::new());
            for i in 0..n {
                // Depths from −2 m: some points are behind the camera.
                let xc = Vector3::new(uniform(&mut rng, -4.0, 4.0), uniform(&mut rng, -3.0, 3.0), uniform(&mut rng, -2.0, 30.0));
                let mut p = Vector2::new(xc.x / xc.z, xc.y / xc.z);
                if i % 3 == 0 {
                    p += Vector2::new(uniform(&mut rng, -0.01, 0.01), uniform(&mut rng, -0.01, 0.01));
                }
                xw.push(m.r.transpose() * (xc - m.t));
                xs.push(p);
            }
            if n > 5 {
                xw[4].x = f64::NAN;
            }
            // The threshold is the residual of point 0 when that is usable: a point on it.
            let r0 = reprojection_sq(&m, &xw[0], &xs[0]);
            let th_sq = if r0.is_finite() && r0 > 0.0 { r0 } else { 1e-5 };
            let mut order: Vec<u32> = (0..n as u32).collect();
            for i in (1..n).rev() {
                order.swap(i, rng.below(i + 1));
            }
            let scalar = |pos: usize, len: usize| {
                let (mut c, mut s) = (0usize, 0.0);
                for &i in &order[pos..pos + len] {
                    let r = reprojection_sq(&m, &xw[i as usize], &xs[i as usize]);
                    let ok = r < th_sq;
                    c += ok as usize;
                    s += if ok { r } else { th_sq };
                }
                (c, s)
            };
            for avx2 in [false, true] {
                let mut d = ReprojectionData::new();
                d.avx2 &= avx2;
                d.set_order(&xw, &xs, &order);
                let tests = [
                    None,
                    Some(SprtTest { ln_in: -0.5, ln_out: 0.3, ln_a: 2.0 }),
                    Some(SprtTest { ln_in: -2.0, ln_out: 0.05, ln_a: 40.0 }),
                ];
                for t in tests.iter() {
                    for bound in [f64::INFINITY, th_sq * n as f64 * 0.5, 0.0] {
                        let a = d.score_model(&m, n, th_sq, bound, t.as_ref());
                        let b = score_blocks(n, bound, t.as_ref(), scalar);
                        assert_eq!((a.tested, a.inliers, a.rejected), (b.tested, b.inliers, b.rejected), "trial {trial}");
                        assert_eq!(a.score.to_bits(), b.score.to_bits(), "trial {trial}");
                    }
                }
                for pos in [0, n / 2] {
                    let len = SCORE_BLOCK.min(n - pos);
                    let (c, s) = d.score_block(&m, pos, len, th_sq);
                    let (c2, s2) = scalar(pos, len);
                    assert_eq!((c, s.to_bits()), (c2, s2.to_bits()), "trial {trial}");
                }
            }
        }
    }
}
