//! The RANSAC driver: LO-RANSAC (Chum, Matas & Kittler 2003) with MSAC scoring (Torr & Zisserman
//! 2000), Wald's SPRT early rejection of bad models (Chum & Matas 2008), adaptive stopping from the
//! inlier ratio and a confidence, and an optional PROSAC ordering (Chum & Matas 2005).
//!
//! Estimators plug in through [`Estimator`] (minimal solver, residual, local optimisation) and the
//! sampler through [`Sampler`]. The hot loop (sample → solve → score) allocates nothing: model and
//! sample buffers are made once per call, estimators keep their own scratch space. Models are
//! scored [`SCORE_BLOCK`] correspondences at a time in a seeded random order
//! ([`Estimator::score_block`], which an estimator may vectorise, or its whole loop
//! [`Estimator::score_model`]), with the SPRT and the MSAC bound tested between blocks.
//!
//! Scoring is MSAC: `score = Σ min(r², τ²)` (lower is better), with `r²` the estimator's squared
//! residual in its own units and `τ²` the estimator's squared threshold in the same units.

use super::sampler::{ProsacSampler, Sampler, SplitMix64, UniformSampler};
use crate::error::{Error, Result};
use std::time::Instant;

/// Options of the RANSAC driver.
#[derive(Clone, Debug, PartialEq)]
pub struct RansacOptions {
    /// Hard cap on the number of minimal samples.
    pub max_iterations: usize,
    /// Minimal samples drawn before the adaptive stopping rule may end the search.
    pub min_iterations: usize,
    /// Probability of having drawn at least one all-inlier sample when the search stops.
    pub confidence: f64,
    /// Inlier threshold in pixels (reprojection error for absolute pose, Sampson distance for
    /// two-view geometry).
    pub threshold_px: f64,
    /// RNG seed: the same seed and input give the same result.
    pub seed: u64,
    /// Local optimisation whenever the best model improves (LO-RANSAC).
    pub lo: bool,
    /// PROSAC: draw samples from the best-scored correspondences first (needs scores; without
    /// scores the input order is taken as best-first).
    pub prosac: bool,
    /// Multiplier on the iteration count of the stopping rule (PoseLib uses 3; the SPRT
    /// correction already accounts for rejected good models).
    pub trials_mult: f64,
    /// Wald's sequential probability ratio test to stop scoring bad models early: `ε` from the
    /// best model's inlier ratio, `δ` from the consistency of rejected models, and the stopping
    /// rule corrected for the rejection of good models. On by default (12–50× fewer residuals on
    /// `bench fundamental`).
    pub sprt: bool,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            max_iterations: 100_000,
            min_iterations: 50,
            confidence: 0.9999,
            threshold_px: 4.0,
            seed: 0,
            lo: true,
            prosac: false,
            trials_mult: 1.0,
            sprt: true,
        }
    }
}

impl RansacOptions {
    /// Checks the ranges of every field.
    pub fn validate(&self) -> Result<()> {
        if self.max_iterations == 0 {
            return Err(Error::invalid("ransac max_iterations must be positive"));
        }
        if self.min_iterations > self.max_iterations {
            return Err(Error::invalid(format!(
                "ransac min_iterations {} exceeds max_iterations {}",
                self.min_iterations, self.max_iterations
            )));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(Error::invalid(format!(
                "ransac confidence {} must be in (0, 1)",
                self.confidence
            )));
        }
        if !(self.threshold_px > 0.0 && self.threshold_px.is_finite()) {
            return Err(Error::invalid(format!(
                "ransac threshold_px {} must be positive",
                self.threshold_px
            )));
        }
        if !(self.trials_mult >= 1.0 && self.trials_mult.is_finite()) {
            return Err(Error::invalid(format!(
                "ransac trials_mult {} must be ≥ 1",
                self.trials_mult
            )));
        }
        Ok(())
    }
}

/// What a RANSAC run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RansacStats {
    /// Minimal samples drawn.
    pub iterations: usize,
    /// Inliers of the returned model.
    pub num_inliers: usize,
    /// `num_inliers / n`.
    pub inlier_ratio: f64,
    /// Local optimisations run (including the final one).
    pub refinements: usize,
    /// MSAC score of the returned model (`Σ min(r², τ²)` in the estimator's units; lower is better).
    pub model_score: f64,
    /// Models rejected early by the SPRT.
    pub sprt_rejections: usize,
    /// The iteration that found the returned model's best minimal sample.
    pub best_iteration: usize,
    /// Residuals evaluated while scoring minimal-sample models (what the SPRT saves).
    pub residuals: usize,
    /// Wall time of the whole run in milliseconds.
    pub time_ms: f64,
}

/// A model family for the RANSAC driver.
pub trait Estimator {
    /// The hypothesis type (cheap to clone).
    type Model: Clone;
    /// Size of a minimal sample.
    const SAMPLE_SIZE: usize;
    /// Most models a minimal solver can return (buffer size).
    const MAX_MODELS: usize;
    /// Number of correspondences.
    fn num_data(&self) -> usize;
    /// Squared inlier threshold in the units of [`Estimator::residual_sq`].
    fn threshold_sq(&self) -> f64;
    /// Solves the minimal problem on `sample` (indices), appending models to `models` (which the
    /// driver clears and whose capacity is `MAX_MODELS`).
    fn minimal_solve(&mut self, sample: &[usize], models: &mut Vec<Self::Model>);
    /// Squared residual of correspondence `i` under `model` (`f64::INFINITY` when it cannot be
    /// evaluated, e.g. a point behind the camera).
    fn residual_sq(&self, model: &Self::Model, i: usize) -> f64;
    /// [`Estimator::residual_sq`] where it is below `th_sq`; elsewhere any value `≥ th_sq`. The
    /// scoring loop calls this, so an estimator may skip work for outliers (e.g. the division of
    /// the Sampson distance). Default: the residual itself.
    #[inline(always)]
    fn residual_sq_capped(&self, model: &Self::Model, i: usize, _th_sq: f64) -> f64 {
        self.residual_sq(model, i)
    }
    /// Receives the order in which the driver scores correspondences, at the start of a run and,
    /// with the SPRT on, every [`RESHUFFLE_ITERATIONS`] iterations (e.g. to lay the data out in
    /// that order for [`Estimator::score_block`]). Default: ignored.
    fn set_score_order(&mut self, _order: &[u32]) {}
    /// Consistent count (residual below `th_sq`) and MSAC score (`Σ min(r², th_sq)`) of the
    /// correspondences `idx` (at most [`SCORE_BLOCK`]; they are positions `pos..pos + idx.len()`
    /// of the score order). Default: [`Estimator::residual_sq_capped`] one by one.
    #[inline(always)]
    fn score_block(
        &self,
        model: &Self::Model,
        _pos: usize,
        idx: &[u32],
        th_sq: f64,
    ) -> (usize, f64) {
        let (mut c, mut s) = (0usize, 0.0);
        for &i in idx {
            let r = self.residual_sq_capped(model, i as usize, th_sq);
            let ok = r < th_sq;
            c += ok as usize;
            s += if ok { r } else { th_sq };
        }
        (c, s)
    }
    /// Scores `model` block by block ([`SCORE_BLOCK`] correspondences of `order` at a time, as
    /// [`Estimator::score_block`]) until the end of the data or an early exit: the MSAC bound
    /// (partial score `≥ bound`) or the SPRT (`test`: the likelihood ratio above `A`). Both are
    /// tested after every block. The default drives [`Estimator::score_block`]; an estimator may
    /// override it to keep its per-model set-up (and its registers) across the blocks.
    #[inline(always)]
    fn score_model(
        &self,
        model: &Self::Model,
        order: &[u32],
        th_sq: f64,
        bound: f64,
        test: Option<&SprtTest>,
    ) -> ScoreOutcome
    where
        Self: Sized,
    {
        score_blocks(order.len(), bound, test, |pos: usize, len: usize| {
            self.score_block(model, pos, &order[pos..pos + len], th_sq)
        })
    }
    /// Local optimisation from `model` on the data (e.g. least squares on the inliers of
    /// `model`); `None` when it fails. `final_pass` asks for the more thorough final polish.
    fn refine(&mut self, model: &Self::Model, final_pass: bool) -> Option<Self::Model>;
    /// Cheap rejection of a minimal sample before solving (e.g. collinear points); default: keep.
    fn sample_ok(&self, _sample: &[usize]) -> bool {
        true
    }
}

/// The SPRT's decision thresholds for one model (see [`Estimator::score_model`]): a consistent
/// correspondence adds `ln_in` to the log-likelihood ratio, an inconsistent one `ln_out`, and the
/// model is rejected once the sum exceeds `ln_a`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SprtTest {
    pub ln_in: f64,
    pub ln_out: f64,
    pub ln_a: f64,
}

/// What [`Estimator::score_model`] found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ScoreOutcome {
    /// Correspondences scored (all of them unless an early exit).
    pub tested: usize,
    /// Consistent correspondences among those.
    pub inliers: usize,
    /// MSAC score of those.
    pub score: f64,
    /// The SPRT rejected the model.
    pub rejected: bool,
}

/// The consistent count and MSAC score of the positions `pos..pos + len` of the score order,
/// for [`score_blocks`]. A closure is one; a vectorised estimator implements it on a struct with
/// an `#[inline(always)]` method instead, since a closure is compiled apart from a caller's
/// `#[target_feature]` and would lose its vector width.
pub trait BlockScorer {
    fn score(&mut self, pos: usize, len: usize) -> (usize, f64);
}

impl<F: FnMut(usize, usize) -> (usize, f64)> BlockScorer for F {
    #[inline(always)]
    fn score(&mut self, pos: usize, len: usize) -> (usize, f64) {
        self(pos, len)
    }
}

/// The block loop of [`Estimator::score_model`] over `n` correspondences.
#[inline(always)]
pub fn score_blocks(
    n: usize,
    bound: f64,
    test: Option<&SprtTest>,
    mut block: impl BlockScorer,
) -> ScoreOutcome {
    let mut out = ScoreOutcome::default();
    let mut log_lambda = 0.0;
    while out.tested < n {
        let len = SCORE_BLOCK.min(n - out.tested);
        let (c, sc) = block.score(out.tested, len);
        out.tested += len;
        out.inliers += c;
        out.score += sc;
        if let Some(t) = test {
            log_lambda += c as f64 * t.ln_in + (len - c) as f64 * t.ln_out;
            if log_lambda > t.ln_a {
                out.rejected = true;
                break;
            }
        }
        if out.score >= bound {
            break;
        }
    }
    out
}

/// MSAC score of `model` on every correspondence: (score, inlier count).
pub fn msac_score<E: Estimator>(est: &E, model: &E::Model) -> (f64, usize) {
    let th = est.threshold_sq();
    let mut score = 0.0;
    let mut inl = 0;
    for i in 0..est.num_data() {
        let r = est.residual_sq(model, i);
        if r < th {
            score += r;
            inl += 1;
        } else {
            score += th;
        }
    }
    (score, inl)
}

/// Iterations the stopping rule asks for: `log(1 − confidence) / log(1 − (w·η)^s)`, with `w` the
/// inlier ratio, `s` the sample size and `η` the probability that the SPRT keeps a good model.
pub fn required_iterations(
    inlier_ratio: f64,
    sample_size: usize,
    confidence: f64,
    keep_prob: f64,
) -> f64 {
    if !(inlier_ratio > 0.0) {
        return f64::INFINITY;
    }
    let p_good = inlier_ratio.min(1.0).powi(sample_size as i32) * keep_prob.clamp(1e-6, 1.0);
    if p_good >= 1.0 - 1e-15 {
        return 1.0;
    }
    ((1.0 - confidence).ln() / (1.0 - p_good).ln()).max(1.0)
}

/// Wald's SPRT state (Chum & Matas 2008): `δ` is the probability that a correspondence is
/// consistent with a bad model, `ε` the inlier ratio of a good one; a model is rejected when the
/// likelihood ratio exceeds `A`.
struct Sprt {
    delta: f64,
    epsilon: f64,
    a: f64,
    // Running estimate of δ from rejected models.
    delta_sum: f64,
    delta_n: f64,
    // Cost of one model, in residual evaluations (for the choice of A).
    t_m: f64,
    m_s: f64,
    // ln(δ/ε), ln((1 − δ)/(1 − ε)) and ln A: the scoring loop adds up log-likelihood ratios.
    ln_in: f64,
    ln_out: f64,
    ln_a: f64,
}

impl Sprt {
    fn new(t_m: f64, m_s: f64) -> Self {
        let mut s = Sprt {
            delta: 0.01,
            epsilon: 0.0,
            a: f64::INFINITY,
            delta_sum: 0.0,
            delta_n: 0.0,
            t_m,
            m_s,
            ln_in: 0.0,
            ln_out: 0.0,
            ln_a: f64::INFINITY,
        };
        s.update_a();
        s
    }

    fn active(&self) -> bool {
        self.epsilon > 1.5 * self.delta && self.a.is_finite()
    }

    fn update_a(&mut self) {
        let (d, e) = (self.delta, self.epsilon);
        if !(e > d && e < 1.0) {
            self.a = f64::INFINITY;
            self.ln_a = f64::INFINITY;
            return;
        }
        // Chum & Matas eq. 8: A* = t_M·C/m_S + 1 + ln A*, C the KL divergence of the two Bernoullis.
        let c = (1.0 - d) * ((1.0 - d) / (1.0 - e)).ln() + d * (d / e).ln();
        let a0 = self.t_m * c / self.m_s + 1.0;
        let mut a = a0;
        for _ in 0..10 {
            a = a0 + a.ln();
        }
        self.a = a.max(2.0);
        self.ln_in = (d / e).ln();
        self.ln_out = ((1.0 - d) / (1.0 - e)).ln();
        self.ln_a = self.a.ln();
    }

    fn set_epsilon(&mut self, e: f64) {
        self.epsilon = e;
        self.update_a();
    }

    fn record_rejection(&mut self, inliers: usize, tested: usize) {
        if tested == 0 {
            return;
        }
        self.delta_sum += inliers as f64 / tested as f64;
        self.delta_n += 1.0;
        let d = (self.delta_sum / self.delta_n).clamp(1e-4, 0.5);
        if (d - self.delta).abs() > 0.1 * self.delta {
            self.delta = d;
            self.update_a();
        }
    }
}

/// Correspondences the driver scores at a time (the estimator may vectorise a block); the SPRT
/// and the MSAC bound are tested between blocks.
pub const SCORE_BLOCK: usize = 8;

/// Iterations between redraws of the score order (see [`ransac`]): the copy of the data in the
/// new order (`Estimator::set_score_order`) was ~1.5 % of the two-view RANSAC's time at 85 %
/// outliers and 1000 points (perf), and at 10 inliers among 100 an all-inlier sample comes every
/// ~1 350 iterations, so successive good models meet different orders.
pub const RESHUFFLE_ITERATIONS: usize = 256;

/// Result of [`ransac`]: the best model (if any) and its inlier mask in input order.
pub struct RansacOutput<M> {
    pub model: Option<M>,
    pub inliers: Vec<bool>,
    pub stats: RansacStats,
}

/// Runs LO-RANSAC on `est`. `order` is the PROSAC order (best-first indices) when
/// `opts.prosac` is set (`None`: the input order).
pub fn ransac<E: Estimator>(
    est: &mut E,
    opts: &RansacOptions,
    order: Option<&[usize]>,
) -> Result<RansacOutput<E::Model>> {
    opts.validate()?;
    let t0 = Instant::now();
    let n = est.num_data();
    let s = E::SAMPLE_SIZE;
    if n < s {
        return Err(Error::Degenerate(format!(
            "{n} correspondences, the minimal sample needs {s}"
        )));
    }
    let mut rng = SplitMix64::new(opts.seed);
    // The scoring order for the SPRT must be random with respect to the model.
    let mut eval_order: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        let j = rng.below(i + 1);
        eval_order.swap(i, j);
    }
    let mut sampler: Box<dyn Sampler> = if opts.prosac {
        let ord: Vec<usize> = match order {
            Some(o) => o.to_vec(),
            None => (0..n).collect(),
        };
        Box::new(ProsacSampler::new(ord, s, opts.max_iterations)?)
    } else {
        Box::new(UniformSampler::new(n, s))
    };

    let th = est.threshold_sq();
    let mut stats = RansacStats {
        model_score: f64::INFINITY,
        ..Default::default()
    };
    let mut best: Option<E::Model> = None;
    let mut best_minimal_score = f64::INFINITY;
    let mut models: Vec<E::Model> = Vec::with_capacity(E::MAX_MODELS.max(1));
    let mut sample = vec![0usize; s];
    est.set_score_order(&eval_order);
    // The SPRT needs the order random with respect to each model: with one order for the whole
    // run, a good model whose inliers happen to come late is rejected every time it is drawn
    // (seen with 10 inliers among 100 points: a 7-inlier pose returned after 89 000 iterations;
    // `absolute_pose::tests::inliers_late_in_the_score_order_are_found`).
    // So the order is redrawn every `RESHUFFLE_ITERATIONS`, from its own stream: the samples drawn
    // do not change, and runs that stop before the first redraw are as before.
    let mut order_rng = SplitMix64::new(opts.seed ^ 0x9E37_79B9_7F4A_7C15);
    let mut sprt = Sprt::new(200.0, (E::MAX_MODELS as f64 * 0.5).max(1.0));
    let mut dynamic_max = opts.max_iterations as f64;

    while stats.iterations < opts.max_iterations {
        if stats.iterations >= opts.min_iterations && (stats.iterations as f64) >= dynamic_max {
            break;
        }
        stats.iterations += 1;
        if opts.sprt && stats.iterations % RESHUFFLE_ITERATIONS == 0 {
            for i in (1..n).rev() {
                let j = order_rng.below(i + 1);
                eval_order.swap(i, j);
            }
            est.set_score_order(&eval_order);
        }
        sampler.sample(&mut rng, &mut sample);
        if !est.sample_ok(&sample) {
            continue;
        }
        models.clear();
        est.minimal_solve(&sample, &mut models);
        let mut improved: Option<usize> = None;
        for (mi, m) in models.iter().enumerate() {
            // Score block by block with two early exits: the MSAC bound (partial score already
            // worse than the best minimal model) and the SPRT likelihood ratio.
            let test = (opts.sprt && sprt.active()).then_some(SprtTest {
                ln_in: sprt.ln_in,
                ln_out: sprt.ln_out,
                ln_a: sprt.ln_a,
            });
            let ScoreOutcome {
                tested,
                inliers: inl,
                score,
                rejected,
            } = est.score_model(m, &eval_order, th, best_minimal_score, test.as_ref());
            stats.residuals += tested;
            if rejected {
                sprt.record_rejection(inl, tested);
                stats.sprt_rejections += 1;
                continue;
            }
            if tested == n && score < best_minimal_score {
                best_minimal_score = score;
                improved = Some(mi);
                if score < stats.model_score {
                    stats.model_score = score;
                    stats.num_inliers = inl;
                    best = Some(m.clone());
                }
            }
        }
        let Some(mi) = improved else { continue };
        stats.best_iteration = stats.iterations;
        if opts.lo {
            let cand = models[mi].clone();
            stats.refinements += 1;
            if let Some(r) = est.refine(&cand, false) {
                let (sc, inl) = msac_score(est, &r);
                if sc < stats.model_score {
                    stats.model_score = sc;
                    stats.num_inliers = inl;
                    best = Some(r);
                }
            }
        }
        stats.inlier_ratio = stats.num_inliers as f64 / n as f64;
        if opts.sprt {
            sprt.set_epsilon(stats.inlier_ratio);
        }
        let keep = if opts.sprt && sprt.active() {
            1.0 - 1.0 / sprt.a
        } else {
            1.0
        };
        dynamic_max =
            required_iterations(stats.inlier_ratio, s, opts.confidence, keep) * opts.trials_mult;
    }

    let Some(mut model) = best else {
        stats.time_ms = t0.elapsed().as_secs_f64() * 1e3;
        return Ok(RansacOutput {
            model: None,
            inliers: vec![false; n],
            stats,
        });
    };
    if opts.lo {
        stats.refinements += 1;
        if let Some(r) = est.refine(&model, true) {
            let (sc, inl) = msac_score(est, &r);
            // The final polish minimises a smoother loss; keep it unless it is clearly worse.
            if sc <= stats.model_score * 1.000001 + 1e-300 || inl > stats.num_inliers {
                stats.model_score = sc;
                stats.num_inliers = inl;
                model = r;
            }
        }
    }
    let mut inliers = vec![false; n];
    let mut cnt = 0;
    for (i, f) in inliers.iter_mut().enumerate() {
        *f = est.residual_sq(&model, i) < th;
        cnt += *f as usize;
    }
    stats.num_inliers = cnt;
    stats.inlier_ratio = cnt as f64 / n as f64;
    stats.time_ms = t0.elapsed().as_secs_f64() * 1e3;
    Ok(RansacOutput {
        model: Some(model),
        inliers,
        stats,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mock estimator: 2D line `y = a·x + b` from two points, residual the vertical distance.
    struct Line {
        pts: Vec<(f64, f64)>,
        th: f64,
        solves: usize,
    }

    impl Estimator for Line {
        type Model = (f64, f64);
        const SAMPLE_SIZE: usize = 2;
        const MAX_MODELS: usize = 1;
        fn num_data(&self) -> usize {
            self.pts.len()
        }
        fn threshold_sq(&self) -> f64 {
            self.th * self.th
        }
        fn minimal_solve(&mut self, s: &[usize], models: &mut Vec<(f64, f64)>) {
            self.solves += 1;
            let (p, q) = (self.pts[s[0]], self.pts[s[1]]);
            if (q.0 - p.0).abs() < 1e-12 {
                return;
            }
            let a = (q.1 - p.1) / (q.0 - p.0);
            models.push((a, p.1 - a * p.0));
        }
        fn residual_sq(&self, m: &(f64, f64), i: usize) -> f64 {
            let (x, y) = self.pts[i];
            let r = y - (m.0 * x + m.1);
            r * r
        }
        fn refine(&mut self, m: &(f64, f64), _f: bool) -> Option<(f64, f64)> {
            // Least squares on the inliers.
            let th = self.threshold_sq();
            let (mut sx, mut sy, mut sxx, mut sxy, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for i in 0..self.pts.len() {
                if self.residual_sq(m, i) < th {
                    let (x, y) = self.pts[i];
                    sx += x;
                    sy += y;
                    sxx += x * x;
                    sxy += x * y;
                    n += 1.0;
                }
            }
            let d = n * sxx - sx * sx;
            if n < 2.0 || d.abs() < 1e-12 {
                return None;
            }
            let a = (n * sxy - sx * sy) / d;
            Some((a, (sy - a * sx) / n))
        }
    }

    fn line_data(n: usize, inlier_ratio: f64, seed: u64) -> Vec<(f64, f64)> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|i| {
                let x = rng.uniform() * 10.0;
                if (i as f64) < inlier_ratio * n as f64 {
                    (x, 2.0 * x - 1.0 + 0.01 * rng.normal())
                } else {
                    (x, rng.uniform() * 40.0 - 10.0)
                }
            })
            .collect()
    }

    #[test]
    fn stopping_rule_formula() {
        assert!(
            (required_iterations(0.5, 3, 0.99, 1.0) - (0.01f64.ln() / 0.875f64.ln())).abs() < 1e-9
        );
        assert_eq!(required_iterations(1.0, 3, 0.99, 1.0), 1.0);
        assert!(required_iterations(0.0, 3, 0.99, 1.0).is_infinite());
        // SPRT losses raise the count.
        assert!(required_iterations(0.3, 3, 0.99, 0.9) > required_iterations(0.3, 3, 0.99, 1.0));
    }

    #[test]
    fn adaptive_stopping_matches_the_rule_on_a_mock_estimator() {
        for (ratio, seed) in [(0.5, 1u64), (0.3, 2), (0.8, 3)] {
            let mut est = Line {
                pts: line_data(400, ratio, seed),
                th: 0.05,
                solves: 0,
            };
            let opts = RansacOptions {
                min_iterations: 0,
                confidence: 0.99,
                lo: false,
                sprt: false,
                seed,
                threshold_px: 1.0,
                ..Default::default()
            };
            let out = ransac(&mut est, &opts, None).unwrap();
            // The run stops at the first iteration past the rule for the best ratio found (or
            // right at the iteration that found it, if that came later).
            let want = (required_iterations(out.stats.inlier_ratio, 2, 0.99, 1.0).ceil() as usize)
                .max(out.stats.best_iteration);
            assert_eq!(
                out.stats.iterations, want,
                "ratio {ratio}: stats {:?}",
                out.stats
            );
            assert_eq!(est.solves, out.stats.iterations);
            assert!(
                (out.stats.inlier_ratio - ratio).abs() < 0.04,
                "{:?}",
                out.stats
            );
            let m = out.model.unwrap();
            assert!((m.0 - 2.0).abs() < 0.01 && (m.1 + 1.0).abs() < 0.05);
        }
    }

    #[test]
    fn same_seed_same_result_and_lo_sprt_agree() {
        let pts = line_data(1000, 0.2, 9);
        let run = |seed: u64, lo: bool, sprt: bool| {
            let mut est = Line {
                pts: pts.clone(),
                th: 0.05,
                solves: 0,
            };
            let opts = RansacOptions {
                seed,
                lo,
                sprt,
                threshold_px: 1.0,
                ..Default::default()
            };
            ransac(&mut est, &opts, None).unwrap()
        };
        let a = run(5, true, true);
        let b = run(5, true, true);
        assert_eq!(a.stats.iterations, b.stats.iterations);
        assert_eq!(a.inliers, b.inliers);
        assert_eq!(a.model, b.model);
        assert!(a.stats.refinements >= 2);
        for (lo, sprt) in [(false, false), (true, false), (false, true)] {
            let c = run(6, lo, sprt);
            assert!(
                (c.stats.inlier_ratio - 0.2).abs() < 0.02,
                "lo {lo} sprt {sprt}: {:?}",
                c.stats
            );
        }
        assert!(a.stats.sprt_rejections > 0);
    }

    #[test]
    fn sprt_rejects_bad_models_after_a_few_points() {
        // 50 % inliers: once the line is found, ε ≈ 0.5 against δ ≈ 0.01, so a bad model is
        // rejected on its first block or two; without the SPRT only the MSAC bound stops it
        // (near half-way through the data).
        let pts = line_data(2000, 0.5, 21);
        let run = |sprt: bool| {
            let mut est = Line {
                pts: pts.clone(),
                th: 0.05,
                solves: 0,
            };
            let opts = RansacOptions {
                sprt,
                threshold_px: 1.0,
                min_iterations: 200,
                seed: 3,
                ..Default::default()
            };
            ransac(&mut est, &opts, None).unwrap()
        };
        let on = run(true);
        let off = run(false);
        assert!(on.stats.sprt_rejections > 150, "{:?}", on.stats);
        let full = (on.stats.iterations - on.stats.sprt_rejections) * 2000;
        let per_rejected =
            (on.stats.residuals.saturating_sub(full)) as f64 / on.stats.sprt_rejections as f64;
        assert!(
            per_rejected <= 3.0 * SCORE_BLOCK as f64,
            "{per_rejected} {:?}",
            on.stats
        );
        assert_eq!(off.stats.sprt_rejections, 0);
        assert!(
            off.stats.residuals > 20 * on.stats.residuals,
            "{:?} {:?}",
            off.stats,
            on.stats
        );
        // Both keep every inlier.
        for o in [&on, &off] {
            assert!((o.stats.inlier_ratio - 0.5).abs() < 0.01, "{:?}", o.stats);
        }
    }

    #[test]
    fn too_few_points_and_bad_options_are_errors() {
        let mut est = Line {
            pts: vec![(0.0, 0.0)],
            th: 0.1,
            solves: 0,
        };
        assert!(ransac(&mut est, &RansacOptions::default(), None).is_err());
        let mut est = Line {
            pts: line_data(50, 0.5, 1),
            th: 0.1,
            solves: 0,
        };
        for o in [
            RansacOptions {
                confidence: 1.0,
                ..Default::default()
            },
            RansacOptions {
                threshold_px: f64::NAN,
                ..Default::default()
            },
            RansacOptions {
                max_iterations: 0,
                ..Default::default()
            },
            RansacOptions {
                min_iterations: 10,
                max_iterations: 5,
                ..Default::default()
            },
        ] {
            assert!(o.validate().is_err());
            assert!(ransac(&mut est, &o, None).is_err());
        }
    }

    #[test]
    fn prosac_finds_the_model_from_a_good_ordering() {
        let pts = line_data(500, 0.1, 4);
        // Inliers are the first 10 %: that order is best-first.
        let mut est = Line {
            pts,
            th: 0.05,
            solves: 0,
        };
        let opts = RansacOptions {
            prosac: true,
            threshold_px: 1.0,
            min_iterations: 0,
            ..Default::default()
        };
        let order: Vec<usize> = (0..500).collect();
        let out = ransac(&mut est, &opts, Some(&order)).unwrap();
        assert!((out.stats.inlier_ratio - 0.1).abs() < 0.01);
    }
}
