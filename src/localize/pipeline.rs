//! The render-and-compare localizer.
//!
//! 1. Prior: the height rule of the profile (map surface + 1.5 m for a phone, kept for a UAV).
//! 2. Seeds around the prior, each rendered at a reduced scale and matched with the cheap
//!    matcher; scored by inliers (PnP on lifted matches, or the paper's F/E pruning).
//! 3. The best seed(s): render at full scale, match with the learned matcher, lift through the
//!    render's depth, absolute pose in LO-RANSAC; repeat from the new pose (early stop when the
//!    update is small).
//! 4. A pose only when the evidence suffices; otherwise "not localized" with the reason.

use super::accuracy::PriorAccuracy;
use super::config::{HeightMode, LocalizerConfig, MatcherKind, RefineMatcher, SeedConfig, SeedScoring};
use super::ground::stand_z_near;
use super::imageops::Rgb8;
use super::lift::{lift_point, LiftStats};
use super::result::{confidence, IterDiag, LocalizeResult, NotLocalized, SeedDiag, StageTimes};
use super::seeds::{heading_diff_deg, seed_poses, seed_poses_range};
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::estimate::{self, AbsolutePoseOptions, RansacOptions};
use crate::features::{guided_mutual_nearest, Extractor, Features, ImageView, Match, Matcher, MutualNearest};
use crate::pose::Pose;
use crate::render::{Map, RenderRequest, Rendered};
use nalgebra::{Vector2, Vector3};
use std::time::Instant;

/// A localizer: its configuration, feature extractor and matchers (models loaded once).
///
/// Not `Sync`: one per thread (it owns model state and scratch buffers); the [`Map`] it
/// localizes against is shared.
pub struct Localizer {
    config: LocalizerConfig,
    extractor: Box<dyn Extractor>,
    /// Single-threaded forks of `extractor` for the parallel coarse round (made on first use).
    workers: Vec<Box<dyn Extractor>>,
    mnn: MutualNearest,
    learned: Option<Box<dyn Matcher>>,
}

/// The most seed workers of a coarse round (one per core up to this).
const MAX_SEED_WORKERS: usize = 4;

/// 2-D–3-D correspondences of one render, with the match index each came from.
struct Lifted {
    x2d: Vec<Vector2<f64>>,
    x3d: Vec<Vector3<f64>>,
    stats: LiftStats,
}

/// What the coarse rounds hand on: the query features at both scales, the scored seeds
/// (inliers, seed index, start pose from the seed's PnP, the seed's own pose) and their
/// diagnostics.
#[derive(Default)]
struct Coarse {
    fq_c: Features,
    fq_f: Features,
    starts: Vec<(usize, usize, Pose, Pose)>,
    seeds: Vec<SeedDiag>,
    times: StageTimes,
}

impl Coarse {
    /// Whether the query gave features to score seeds with (a blank image does not).
    fn has_query_features(&self) -> bool {
        !self.fq_c.keypoints.is_empty() && self.fq_f.keypoints.len() >= 4
    }
}

/// What one seed's fine refinement reached.
/// A track's best pose is either unseen — only the update (metres, degrees) that produced it
/// is known (its track's last estimate) — or a later iteration rendered there and found this
/// many inliers (0 when it failed).
#[derive(Clone, Copy)]
enum Check {
    Step(f64, f64),
    Rendered(usize),
}

impl Check {
    fn rendered(self) -> Option<usize> {
        match self {
            Check::Rendered(n) => Some(n),
            Check::Step(..) => None,
        }
    }
}

struct Track {
    seed: usize,
    pose: Pose,
    inliers: usize,
    ratio: f64,
    x2d: Vec<Vector2<f64>>,
    x3d: Vec<Vector3<f64>>,
    /// The camera of the iteration that found this pose (`x2d` are in its pixels).
    cam: Camera,
    /// What has checked this pose so far.
    check: Check,
    /// Whether the track's pass ran at `weak_retry_scale` (its iterations share `cam`).
    low: bool,
    /// The inliers of every iteration of the pass that found this pose, with the pose each was
    /// rendered at (for `pool_within_m`; empty when pooling is off), and which entry is this
    /// pose's own.
    pool: Vec<Pooled>,
    pool_own: usize,
}

/// One iteration's PnP inliers and the pose its render was made at.
struct Pooled {
    rendered_at: Pose,
    x2d: Vec<Vector2<f64>>,
    x3d: Vec<Vector3<f64>>,
}

/// The robust refinement of `pose` on its inliers and, when `gravity_sigma_deg` is set, the
/// maximum a posteriori pose under the prior's tilt `up_cam`. The prior is weighed against the
/// image by the unconstrained fit's residual spread per coordinate times √`covariance_scale`:
/// that scale is how much less one render's inliers know than their count says (their errors
/// are correlated), so the posterior covariance times it is calibrated too. `None` when the
/// refinement fails or runs off (≥ 1 m from `pose`).
fn refine_on_inliers(cfg: &LocalizerConfig, up_cam: &Vector3<f64>, pose: &Pose, x2d: &[Vector2<f64>], x3d: &[Vector3<f64>], cam: &Camera) -> Option<estimate::RefineResult> {
    let keep = |rr: estimate::RefineResult| (rr.pose.is_finite() && rr.pose.center_dist_to(pose) < 1.0).then_some(rr);
    let opts = estimate::RefineOptions::default();
    let rr = estimate::refine_pose(pose, x2d, x3d, cam, &opts).ok().and_then(keep)?;
    if cfg.gravity_sigma_deg <= 0.0 {
        return Some(rr);
    }
    let g = estimate::GravityPrior {
        up_cam: *up_cam,
        sigma_deg: cfg.gravity_sigma_deg,
        pixel_sigma_px: (rr.rms_px * std::f64::consts::FRAC_1_SQRT_2 * cfg.covariance_scale.sqrt()).max(1e-6),
    };
    Some(estimate::refine_pose_with_gravity(&rr.pose, x2d, x3d, cam, &opts, &g).ok().and_then(keep).unwrap_or(rr))
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Applies the config's keypoint count to the extractor (one with a fixed count keeps its own).
fn keep_keypoints(e: &mut dyn Extractor, k: usize) -> Result<()> {
    match e.set_max_keypoints(k) {
        Ok(()) | Err(Error::Unsupported(_)) => Ok(()),
        Err(err) => Err(err),
    }
}

impl Localizer {
    /// A localizer from an extractor and, optionally, a learned matcher (needed when a stage's
    /// matcher is [`MatcherKind::LighterGlue`]). Also optimises the learned matcher's plan for
    /// pairs of `learned_max_keypoints` (~0.5 s), so the first localization does not pay for it.
    pub fn new(config: LocalizerConfig, mut extractor: Box<dyn Extractor>, mut learned: Option<Box<dyn Matcher>>) -> Result<Self> {
        config.validate()?;
        let needs_learned = config.fine_matcher == MatcherKind::LighterGlue || config.coarse_matcher == MatcherKind::LighterGlue;
        if needs_learned && learned.is_none() {
            return Err(Error::invalid("the configuration uses LighterGlue but no learned matcher was given"));
        }
        keep_keypoints(extractor.as_mut(), config.max_keypoints)?;
        // The learned matcher's plan for its usual pair size is optimised here (~0.5 s) rather
        // than inside the first localization, whose latency would otherwise carry it.
        if let Some(m) = learned.as_mut() {
            m.prepare_shape(config.learned_max_keypoints, config.learned_max_keypoints)?;
        }
        Ok(Localizer { config, extractor, workers: Vec::new(), mnn: MutualNearest::default(), learned })
    }

    /// A localizer with XFeat and LighterGlue loaded from `dir` (`xfeat_backbone.onnx`,
    /// `xfeat_lighterglue.onnx`, as written by `make models`).
    #[cfg(feature = "learned")]
    pub fn from_models_dir(config: LocalizerConfig, dir: &std::path::Path) -> Result<Self> {
        use crate::features::{LighterGlue, LighterGlueOptions, XFeat, XFeatOptions};
        let backbone = dir.join("xfeat_backbone.onnx");
        let lg = dir.join("xfeat_lighterglue.onnx");
        for p in [&backbone, &lg] {
            if !p.is_file() {
                return Err(Error::Model(format!("model file {} not found (run `make models`)", p.display())));
            }
        }
        let xopts = XFeatOptions { max_keypoints: config.max_keypoints, ..XFeatOptions::default() };
        let extractor = Box::new(XFeat::new(&backbone, xopts)?);
        let needs_learned = config.fine_matcher == MatcherKind::LighterGlue || config.coarse_matcher == MatcherKind::LighterGlue;
        let learned: Option<Box<dyn Matcher>> =
            if needs_learned { Some(Box::new(LighterGlue::new(&lg, LighterGlueOptions::default())?)) } else { None };
        Localizer::new(config, extractor, learned)
    }

    /// The configuration in use.
    pub fn config(&self) -> &LocalizerConfig {
        &self.config
    }

    /// Replaces the configuration (validated first; the models stay loaded).
    pub fn set_config(&mut self, config: LocalizerConfig) -> Result<()> {
        config.validate()?;
        let needs_learned = config.fine_matcher == MatcherKind::LighterGlue || config.coarse_matcher == MatcherKind::LighterGlue;
        if needs_learned && self.learned.is_none() {
            return Err(Error::invalid("the configuration uses LighterGlue but this localizer has no learned matcher"));
        }
        if config.max_keypoints != self.config.max_keypoints {
            keep_keypoints(self.extractor.as_mut(), config.max_keypoints)?;
            self.workers.clear(); // forked with the old count
        }
        self.config = config;
        Ok(())
    }

    /// The prior after the profile's height rule, or `PriorOutsideMap`.
    pub fn prepare_prior(&self, map: &Map, prior: &Pose) -> Result<Pose> {
        Ok(self.placed_prior(map, prior, &self.config)?.0)
    }

    /// The prior after the height rule and, when the surface under it is an object (the phone
    /// was placed on the ground beside it), the prior at that surface's height, which more
    /// seeds try (a pedestrian may stand on a bridge or a terrace after all).
    fn placed_prior(&self, map: &Map, prior: &Pose, cfg: &LocalizerConfig) -> Result<(Pose, Option<Pose>)> {
        if !prior.is_finite() {
            return Err(Error::invalid("prior pose has non-finite values"));
        }
        let c = prior.center();
        let (lo, hi) = map.bounds();
        // A phone stands on the map (its surface decides below); a camera keeping its own height
        // (UAV, or a handheld camera in front of an object model) may look at the map from
        // outside its footprint, up to about one map size away.
        let margin = match cfg.height {
            HeightMode::AboveSurface { .. } => cfg.seeds.radius_m,
            HeightMode::KeepPrior => cfg.seeds.radius_m + (hi.x - lo.x).max(hi.y - lo.y),
        };
        if c.x < lo.x - margin || c.x > hi.x + margin || c.y < lo.y - margin || c.y > hi.y + margin {
            return Err(Error::PriorOutsideMap(format!(
                "prior centre ({:.2}, {:.2}) is outside the map's x-y bounds [{:.2}, {:.2}] × [{:.2}, {:.2}]",
                c.x, c.y, lo.x, hi.x, lo.y, hi.y
            )));
        }
        match cfg.height {
            HeightMode::KeepPrior => Ok((*prior, None)),
            HeightMode::AboveSurface { height_m } => {
                let Some((z, alt)) = stand_z_near(map, c.x, c.y, cfg.ground_radius_m, cfg.object_min_height_m)? else {
                    return Err(Error::PriorOutsideMap(format!("no map surface under the prior at ({:.2}, {:.2})", c.x, c.y)));
                };
                let at = |z: f64| Pose::from_center(&prior.q, &Vector3::new(c.x, c.y, z + height_m));
                Ok((at(z), alt.map(at)))
            }
        }
    }

    fn run_matcher(&mut self, kind: MatcherKind, f0: &Features, f1: &Features) -> Result<Vec<Match>> {
        let cap = self.config.learned_max_keypoints;
        self.run_matcher_capped(kind, f0, f1, cap)
    }

    /// `run_matcher` with the learned matcher limited to the `cap` strongest keypoints.
    fn run_matcher_capped(&mut self, kind: MatcherKind, f0: &Features, f1: &Features, cap: usize) -> Result<Vec<Match>> {
        if f0.keypoints.is_empty() || f1.keypoints.is_empty() {
            return Ok(Vec::new());
        }
        match kind {
            MatcherKind::Mnn => self.mnn.match_pair(f0, f1),
            MatcherKind::LighterGlue => {
                let Some(m) = self.learned.as_mut() else {
                    return Err(Error::invalid("LighterGlue requested but not loaded"));
                };
                // The learned matcher is quadratic in the keypoints: it gets the strongest ones.
                let (k0, k1) = (f0.len().min(cap), f1.len().min(cap));
                if k0 == cap && k1 == cap && cap == self.config.learned_max_keypoints {
                    // the usual size: a plan optimised for it (once; same results, faster)
                    m.prepare_shape(cap, cap)?;
                }
                if f0.len() <= cap && f1.len() <= cap {
                    return m.match_pair(f0, f1);
                }
                let ((s0, i0), (s1, i1)) = (f0.strongest(cap), f1.strongest(cap));
                let mut out = m.match_pair(&s0, &s1)?;
                for x in &mut out {
                    x.i0 = i0.get(x.i0 as usize).copied().ok_or_else(|| Error::Model("matcher returned an index out of range".into()))?;
                    x.i1 = i1.get(x.i1 as usize).copied().ok_or_else(|| Error::Model("matcher returned an index out of range".into()))?;
                }
                Ok(out)
            }
        }
    }

    fn render(map: &Map, cam: &Camera, pose: &Pose, threads: usize) -> Result<Rendered> {
        let req = RenderRequest { color: true, depth: true, normals: true, scale: 1.0, threads, ..RenderRequest::default() };
        map.render(cam, pose, &req)
    }

    fn lift(&self, fq: &Features, fr: &Features, matches: &[Match], r: &Rendered, pose: &Pose) -> Lifted {
        let mut out = Lifted { x2d: Vec::with_capacity(matches.len()), x3d: Vec::with_capacity(matches.len()), stats: LiftStats::default() };
        for m in matches {
            let (Some(q), Some(k)) = (fq.keypoints.get(m.i0 as usize), fr.keypoints.get(m.i1 as usize)) else { continue };
            let px = Vector2::new(k[0] as f64, k[1] as f64);
            if let Some(x) = lift_point(r, pose, &px, self.config.max_depth_jump_ratio, self.config.min_view_cos, &mut out.stats) {
                out.x2d.push(Vector2::new(q[0] as f64, q[1] as f64));
                out.x3d.push(x);
            }
        }
        out
    }

    fn pnp_options(&self, threshold_px: f64, seed: u64) -> AbsolutePoseOptions {
        let mut o = AbsolutePoseOptions::default();
        o.ransac = RansacOptions {
            threshold_px,
            max_iterations: self.config.ransac_max_iterations,
            confidence: self.config.ransac_confidence,
            seed,
            ..RansacOptions::default()
        };
        // The maximum-likelihood polish assumes Gaussian inliers and uniform outliers; render-lifted
        // matches are neither. On the full town it moved results both ways (one night phone query
        // became a 4.5 m false positive), so the localizer keeps the robust-loss refinement alone.
        o.mixture_rounds = 0;
        o
    }

    /// The query's features at the size of `cam` (timed into `times.extract_ms`).
    fn query_features(&mut self, query: &Rgb8, cam: &Camera, times: &mut StageTimes) -> Result<Features> {
        let t = Instant::now();
        let f = self.extractor.extract(&query.resized(cam.width, cam.height).view()?)?;
        times.extract_ms += ms(t);
        Ok(f)
    }

    /// Scores one seed from its render and the render's features: the coarse matcher, then the
    /// seed scoring rule. Returns (matches, inliers, start pose) and fills the match / estimate
    /// times of `st`.
    #[allow(clippy::too_many_arguments)]
    fn score_seed(
        &mut self,
        fq_c: &Features,
        fr: &Features,
        r: &Rendered,
        cam_c: &Camera,
        seed: &Pose,
        i: usize,
        cfg: &LocalizerConfig,
        st: &mut StageTimes,
    ) -> Result<(usize, usize, Pose)> {
        let coarse_thr = (cfg.pnp_threshold_px * cfg.coarse_scale).max(1.5);
        let t = Instant::now();
        let matches = self.run_matcher(cfg.coarse_matcher, fq_c, fr)?;
        st.match_ms = ms(t);
        let t = Instant::now();
        let mut start = *seed;
        let inliers = match cfg.seed_scoring {
            SeedScoring::Pnp => {
                let l = self.lift(fq_c, fr, &matches, r, seed);
                match estimate::estimate_absolute_pose(&l.x2d, &l.x3d, cam_c, &self.pnp_options(coarse_thr, cfg.rng_seed.wrapping_add(i as u64))) {
                    Ok(res) => {
                        if res.num_inliers >= cfg.min_inliers.min(12) {
                            start = res.pose;
                        }
                        res.num_inliers
                    }
                    Err(_) => 0,
                }
            }
            SeedScoring::Essential | SeedScoring::Fundamental => {
                let (xq, xr): (Vec<_>, Vec<_>) = matches
                    .iter()
                    .filter_map(|m| {
                        let q = fq_c.keypoints.get(m.i0 as usize)?;
                        let k = fr.keypoints.get(m.i1 as usize)?;
                        Some((Vector2::new(q[0] as f64, q[1] as f64), Vector2::new(k[0] as f64, k[1] as f64)))
                    })
                    .unzip();
                let ro = RansacOptions {
                    threshold_px: cfg.two_view_threshold_px,
                    max_iterations: cfg.ransac_max_iterations,
                    confidence: cfg.ransac_confidence,
                    seed: cfg.rng_seed.wrapping_add(i as u64),
                    ..RansacOptions::default()
                };
                let res = if cfg.seed_scoring == SeedScoring::Essential {
                    estimate::estimate_essential(&xq, &xr, cam_c, &r.camera, &ro)
                } else {
                    estimate::estimate_fundamental(&xq, &xr, &ro)
                };
                res.map(|r| r.num_inliers).unwrap_or(0)
            }
        };
        st.estimate_ms = ms(t);
        Ok((matches.len(), inliers, start))
    }

    /// Records a scored seed; true when it ends the round (the early stop).
    fn record_seed(out: &mut Coarse, cfg: &LocalizerConfig, i: usize, seed: &Pose, keypoints: usize, scored: (usize, usize, Pose), st: StageTimes) -> bool {
        let (matches, inliers, start) = scored;
        out.times.add_stages(&st);
        out.seeds.push(SeedDiag { pose: *seed, keypoints, matches, inliers, time_ms: st.total_ms, times: st });
        if inliers > 0 {
            out.starts.push((inliers, i, start, *seed));
        }
        cfg.seed_stop_inliers > 0 && inliers >= cfg.seed_stop_inliers
    }

    fn render_features(extractor: &mut dyn Extractor, r: &Rendered) -> Result<Features> {
        extractor.extract(&ImageView::new(&r.color, r.width, r.height, r.width as usize * 3, crate::features::PixelFormat::Rgb8)?)
    }

    /// One round of coarse scoring, one seed at a time: every seed's render (received from the
    /// render thread in seed order) matched against the query features and scored. Seeds are
    /// numbered from `first` (diagnostics, RANSAC seeds).
    fn coarse_stage(
        &mut self,
        cam_c: &Camera,
        seeds: &[Pose],
        first: usize,
        renders: &std::sync::mpsc::Receiver<(Result<Rendered>, f64)>,
        cfg: &LocalizerConfig,
        out: &mut Coarse,
    ) -> Result<()> {
        if !out.has_query_features() {
            return Ok(());
        }
        let fq_c = std::mem::take(&mut out.fq_c);
        let r = (|| {
            for (i, seed) in (first..).zip(seeds) {
                let (r, render_ms) = renders.recv().map_err(|_| Error::invalid("seed renderer stopped"))?;
                let r = r?;
                let t_seed = Instant::now();
                let mut st = StageTimes { render_ms, ..StageTimes::default() };
                let t = Instant::now();
                let fr = Self::render_features(self.extractor.as_mut(), &r)?;
                st.extract_ms = ms(t);
                let scored = self.score_seed(&fq_c, &fr, &r, cam_c, seed, i, cfg, &mut st)?;
                // the render overlapped the previous seed's work: its own time, not the wait
                st.total_ms = ms(t_seed) + render_ms;
                // Dropping the receiver on return stops the renderer after its queued renders.
                if Self::record_seed(out, cfg, i, seed, fr.keypoints.len(), scored, st) {
                    break;
                }
            }
            Ok(())
        })();
        out.fq_c = fq_c;
        r
    }

    /// Renders `seeds` on a second thread (two in flight) while this one runs
    /// [`Self::coarse_stage`] on them, so both cores stay busy through the single-threaded parts
    /// of extraction, matching and RANSAC.
    #[allow(clippy::too_many_arguments)]
    fn coarse_round_sequential(
        &mut self,
        map: &Map,
        cam_c: &Camera,
        seeds: &[Pose],
        first: usize,
        cfg: &LocalizerConfig,
        out: &mut Coarse,
    ) -> Result<()> {
        let threads = cfg.threads;
        let (tx, rx) = std::sync::mpsc::sync_channel::<(Result<Rendered>, f64)>(2);
        std::thread::scope(|sc| {
            let rx = rx;
            sc.spawn(move || {
                for s in seeds {
                    let t = Instant::now();
                    let r = Self::render(map, cam_c, s, threads);
                    if tx.send((r, ms(t))).is_err() {
                        break; // the consumer stopped early (error or nothing to match)
                    }
                }
            });
            let r = self.coarse_stage(cam_c, seeds, first, &rx, cfg, out);
            drop(rx); // unblocks the renderer if it is still sending
            r
        })
    }

    /// Single-threaded extractors for the seed workers, forked from the main one on first use;
    /// empty when the extractor cannot fork, one core is all there is, or the coarse matcher is
    /// the learned one (a single model instance).
    fn seed_workers(&mut self, cfg: &LocalizerConfig) -> Result<Vec<Box<dyn Extractor>>> {
        let cores = if cfg.threads == 0 { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) } else { cfg.threads };
        let n = cores.min(MAX_SEED_WORKERS);
        if n < 2 || cfg.coarse_matcher != MatcherKind::Mnn {
            return Ok(Vec::new());
        }
        if self.workers.len() != n {
            self.workers.clear();
            for _ in 0..n {
                match self.extractor.fork(1)? {
                    Some(e) => self.workers.push(e),
                    None => {
                        self.workers.clear();
                        break;
                    }
                }
            }
        }
        Ok(std::mem::take(&mut self.workers))
    }

    /// One round of coarse scoring (see [`Self::coarse_stage`]). With two or more cores and an
    /// extractor that forks, each core renders and extracts whole seeds on one thread (for
    /// renders at the coarse scale, two single-threaded extractions outrun one on two threads
    /// by ~1.7×) while this thread extracts the query and then matches and scores the seeds in
    /// seed order, so the results and the early stop are those of the one-at-a-time round.
    #[allow(clippy::too_many_arguments)]
    fn coarse_round(
        &mut self,
        map: &Map,
        query: Option<(&Rgb8, &Camera)>,
        cam_c: &Camera,
        seeds: &[Pose],
        first: usize,
        cfg: &LocalizerConfig,
        out: &mut Coarse,
    ) -> Result<()> {
        // The coarse query features first: a new image size optimises its plan here, and the
        // forked workers then share it.
        let mut fine_query = None;
        if let Some((q, cam_f)) = query {
            out.fq_c = self.query_features(q, cam_c, &mut out.times)?;
            if cam_f.width == cam_c.width && cam_f.height == cam_c.height {
                out.fq_f = out.fq_c.clone();
            } else {
                fine_query = Some((q, cam_f));
            }
        }
        let mut workers = self.seed_workers(cfg)?;
        if workers.is_empty() {
            if let Some((q, cam_f)) = fine_query {
                out.fq_f = self.query_features(q, cam_f, &mut out.times)?;
            }
            return self.coarse_round_sequential(map, cam_c, seeds, first, cfg, out);
        }
        let r = self.coarse_round_parallel(map, fine_query, cam_c, seeds, first, cfg, out, &mut workers);
        self.workers = workers;
        r
    }

    #[allow(clippy::too_many_arguments)]
    fn coarse_round_parallel(
        &mut self,
        map: &Map,
        fine_query: Option<(&Rgb8, &Camera)>,
        cam_c: &Camera,
        seeds: &[Pose],
        first: usize,
        cfg: &LocalizerConfig,
        out: &mut Coarse,
        workers: &mut [Box<dyn Extractor>],
    ) -> Result<()> {
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
        type Job = (usize, Result<(Rendered, Features)>, f64, f64);
        let scoring = !out.fq_c.keypoints.is_empty();
        let next = AtomicUsize::new(0);
        let stop = AtomicBool::new(!scoring);
        let (tx, rx) = std::sync::mpsc::channel::<Job>();
        std::thread::scope(|sc| {
            for w in workers.iter_mut() {
                let (tx, next, stop) = (tx.clone(), &next, &stop);
                sc.spawn(move || loop {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(seed) = seeds.get(k) else { break };
                    let t = Instant::now();
                    let r = Self::render(map, cam_c, seed, 1);
                    let render_ms = ms(t);
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let t = Instant::now();
                    let job = r.and_then(|r| Self::render_features(w.as_mut(), &r).map(|f| (r, f)));
                    if tx.send((k, job, render_ms, ms(t))).is_err() {
                        break;
                    }
                });
            }
            drop(tx);
            let r = (|| {
                // The fine query features while the workers start on the seeds.
                if let Some((q, cam_f)) = fine_query {
                    out.fq_f = self.query_features(q, cam_f, &mut out.times)?;
                }
                if !out.has_query_features() {
                    return Ok(());
                }
                let fq_c = std::mem::take(&mut out.fq_c);
                let r = (|| {
                    let mut pending: std::collections::BTreeMap<usize, Job> = std::collections::BTreeMap::new();
                    for (k, seed) in seeds.iter().enumerate() {
                        let (_, job, render_ms, extract_ms) = loop {
                            if let Some(j) = pending.remove(&k) {
                                break j;
                            }
                            let j = rx.recv().map_err(|_| Error::invalid("seed workers stopped"))?;
                            pending.insert(j.0, j);
                        };
                        let (r, fr) = job?;
                        let t = Instant::now();
                        let mut st = StageTimes { render_ms, extract_ms, ..StageTimes::default() };
                        let i = first + k;
                        let scored = self.score_seed(&fq_c, &fr, &r, cam_c, seed, i, cfg, &mut st)?;
                        st.total_ms = render_ms + extract_ms + ms(t);
                        if Self::record_seed(out, cfg, i, seed, fr.keypoints.len(), scored, st) {
                            break;
                        }
                    }
                    Ok(())
                })();
                out.fq_c = fq_c;
                r
            })();
            // Whatever ended the round, the workers start no further seed.
            stop.store(true, Ordering::Relaxed);
            r
        })
    }

    /// Localizes one query image with its camera and prior (world-to-camera, map CRS).
    ///
    /// Errors for bad input (image size different from the camera's, NaN prior, prior outside
    /// the map); an `Ok` result whose `outcome` says "not localized" when evidence is lacking.
    pub fn localize(&mut self, map: &Map, image: &ImageView, camera: &Camera, prior: &Pose) -> Result<LocalizeResult> {
        let cfg = self.config.clone();
        self.localize_as(map, image, camera, prior, cfg)
    }

    /// [`Localizer::localize`] with the seed search sized to the accuracy the sensors report
    /// for this prior ([`LocalizerConfig::widened_for`]: the region only grows, and the seed
    /// count with it). Errors for an accuracy that is negative, not finite or beyond
    /// [`PriorAccuracy::validate`]'s limits.
    pub fn localize_with_accuracy(
        &mut self,
        map: &Map,
        image: &ImageView,
        camera: &Camera,
        prior: &Pose,
        accuracy: &PriorAccuracy,
    ) -> Result<LocalizeResult> {
        let cfg = self.config.widened_for(accuracy)?;
        self.localize_as(map, image, camera, prior, cfg)
    }

    /// `localize` with `cfg` (this localizer's configuration or one derived from it that keeps
    /// its keypoint counts and matchers) in place of `self.config`.
    fn localize_as(&mut self, map: &Map, image: &ImageView, camera: &Camera, prior: &Pose, cfg: LocalizerConfig) -> Result<LocalizeResult> {
        let t_all = Instant::now();
        let mut times = StageTimes::default();
        let pixels = image.width as usize * image.height as usize;
        if pixels > cfg.max_image_pixels {
            return Err(Error::ResourceLimit(format!(
                "query image {}x{} has more than max_image_pixels = {} pixels",
                image.width, image.height, cfg.max_image_pixels
            )));
        }
        if image.width != camera.width || image.height != camera.height {
            return Err(Error::invalid(format!(
                "image size {}x{} differs from its intrinsics {}x{}",
                image.width, image.height, camera.width, camera.height
            )));
        }
        let t = Instant::now();
        let (prior, prior_on_object) = self.placed_prior(map, prior, &cfg)?;
        // World up in the camera as the prior's gravity has it (for `gravity_sigma_deg`).
        let up_cam = prior.rotation() * Vector3::z();
        times.prior_ms = ms(t);
        let threads = cfg.threads;

        let mut query = Rgb8::from_view(image)?;
        // A photo larger than the working size is localized at that size, with its camera scaled
        // to match: a 12-megapixel phone photo would otherwise cost 40× the renders and
        // extractions of a 640×480 one, for a pose the network's detail cannot sharpen.
        let cam_w = cfg.working_camera(camera)?;
        if cam_w.width != camera.width || cam_w.height != camera.height {
            query = query.resized(cam_w.width, cam_w.height);
        }
        let query_gamma = if cfg.brighten_below_mean > 0.0 { query.brighten_dark(cfg.brighten_below_mean, cfg.brighten_to_mean) } else { None };
        if query_gamma.is_some() && cfg.denoise_dark_sigma_px > 0.0 {
            query.blur(cfg.denoise_dark_sigma_px);
        }
        let cam_c = cam_w.scaled(cfg.coarse_scale)?;
        let cam_f = cam_w.scaled(cfg.fine_scale)?;
        let seeds = seed_poses(&prior, &cfg.seeds);

        // The seed renders do not depend on the matching: they run on a second thread ahead.
        let mut coarse = Coarse::default();
        self.coarse_round(map, Some((&query, &cam_f)), &cam_c, &seeds, 0, &cfg, &mut coarse)?;
        let mut scored = seeds.len();
        // The prior stood on an object and the seeds on the ground beside it: seeds at the
        // object's height too, so the evidence decides (unless a seed was already good enough
        // to stop the scoring).
        let stopped = cfg.seed_stop_inliers > 0 && coarse.starts.iter().any(|s| s.0 >= cfg.seed_stop_inliers);
        if let Some(alt) = prior_on_object.filter(|_| !stopped && cfg.fallback_seeds > 0 && coarse.has_query_features()) {
            let more = seed_poses(&alt, &SeedConfig { count: cfg.fallback_seeds, ..cfg.seeds.clone() });
            self.coarse_round(map, None, &cam_c, &more, scored, &cfg, &mut coarse)?;
            scored += more.len();
        }
        // Nothing matched well: the truth is between the seeds or beyond their range. More
        // seeds, the sequence continued over a wider range (only hard queries pay for them).
        let supported = coarse.starts.iter().any(|s| s.0 >= cfg.min_inliers);
        if !supported && cfg.fallback_seeds > 0 && coarse.has_query_features() {
            let mut wide = cfg.seeds.clone();
            wide.radius_m *= cfg.fallback_expand;
            wide.yaw_range_deg = (wide.yaw_range_deg * cfg.fallback_expand).min(180.0);
            let more = seed_poses_range(&prior, &wide, seeds.len(), cfg.fallback_seeds);
            self.coarse_round(map, None, &cam_c, &more, scored, &cfg, &mut coarse)?;
        }
        times.add_stages(&coarse.times);
        let fq_f = coarse.fq_f;
        let fq_c = coarse.fq_c;
        // The weak-track retry's camera, and its query features: the coarse ones when the scales
        // agree (the default), else made on first use.
        let cam_low = if cfg.weak_retry_scale > 0.0 { Some(cam_w.scaled(cfg.weak_retry_scale)?) } else { None };
        let low_is_coarse = (cfg.weak_retry_scale - cfg.coarse_scale).abs() < 1e-12;
        let mut fq_low: Option<Features> = None;
        let mut starts = coarse.starts;
        let mut result = LocalizeResult {
            outcome: Err(NotLocalized::NoMatches),
            prior,
            best_guess: None,
            inliers: 0,
            inliers_at_estimate: None,
            inlier_ratio: 0.0,
            confidence: 0.0,
            covariance: None,
            inlier_points_px: Vec::new(),
            seeds: coarse.seeds,
            iterations: Vec::new(),
            query_gamma,
            times,
        };
        // Best first; ties by seed index, so the order is deterministic.
        starts.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        starts.truncate(cfg.fine_seeds + cfg.fine_fallback_seeds);
        if starts.is_empty() {
            result.times.total_ms = ms(t_all);
            return Ok(result);
        }

        // Fine refinement from each selected seed.
        let fine_thr = cfg.pnp_threshold_px * cfg.fine_scale;
        let low_thr = cfg.pnp_threshold_px * cfg.weak_retry_scale;
        let mut tracks: Vec<Track> = Vec::new();
        // An estimate its track reached by a jump of metres in the last iteration was never
        // rendered at, so nothing has checked it: on unseen towns such jumps were the wrong poses
        // (8.6 m and 3.0 m from the truth), while correct tracks end with steps below 0.8 m.
        // The step that makes a track unconverged, if one does.
        let unconverged = |t: &Track| match t.check {
            Check::Step(m, d) if m > cfg.max_final_step_m || d > cfg.max_final_step_deg => Some((m, d)),
            _ => None,
        };
        let enough = |t: &Track| t.inliers >= cfg.min_inliers && t.ratio >= cfg.min_inlier_ratio;
        // A weak estimate whose own render found no support is not confirmed (its inliers, those there).
        let unconfirmed = |t: &Track| cfg.not_confirmed(t.inliers, t.check.rendered());
        let supported = |t: &Track| enough(t) && unconverged(t).is_none() && unconfirmed(t).is_none();
        let pooling = cfg.pool_within_m > 0.0 && cfg.pool_within_deg > 0.0;
        for (k, &(_, seed_idx, start, seed_pose)) in starts.iter().enumerate() {
            // Seeds past the `fine_seeds` best are refined only while no track has support: the
            // best coarse score can be a seed from which the fine matcher finds nothing (full
            // town: a night photo where LighterGlue found no match from the seed MNN ranked first).
            if k >= cfg.fine_seeds && tracks.iter().any(supported) {
                break;
            }
            let mut best: Option<Track> = None;
            // A track that ends without support runs again with the query and the renders at
            // `weak_retry_scale`: near facades, the map's magnified texture is blurrier than the
            // photo, and downscaled together they have the same detail.
            for low in [false, true] {
                let (cam_i, thr_i, scale_i) = match (low, &cam_low) {
                    (false, _) => (&cam_f, fine_thr, cfg.fine_scale),
                    (true, Some(c)) if !best.as_ref().is_some_and(supported) => (c, low_thr, cfg.weak_retry_scale),
                    _ => break,
                };
                if low && !low_is_coarse && fq_low.is_none() {
                    fq_low = Some(self.query_features(&query, cam_i, &mut result.times)?);
                }
                let fq_i: &Features = match (low, &fq_low) {
                    (false, _) => &fq_f,
                    (true, Some(f)) => f,
                    (true, None) => &fq_c,
                };
                let mut pose = start;
                let mut hist: Vec<Pooled> = Vec::new();
                let mut prev_inliers = 0usize;
                let mut prev_delta: Option<(f64, f64)> = None;
                // The coarse estimate of a weakly supported seed can be metres off; when the first
                // iteration from it finds no support, that iteration runs again from the seed itself.
                let mut restart = (start != seed_pose).then_some(seed_pose);
                let mut it = 0;
                while it < cfg.iterations.max(cfg.max_iterations).max(1) {
                    let t_it = Instant::now();
                    let mut st = StageTimes::default();
                    let t = Instant::now();
                    let r = Self::render(map, cam_i, &pose, threads)?;
                    st.render_ms = ms(t);
                    // This iteration renders at the track's best estimate: what it finds confirms it or not.
                    let at_best = best.as_ref().is_some_and(|b| b.pose == pose);
                    let t = Instant::now();
                    let fr = Self::render_features(self.extractor.as_mut(), &r)?;
                    st.extract_ms = ms(t);
                    let t = Instant::now();
                    // The first iteration starts from a seed that may be metres off: the fine matcher.
                    // Later ones render at an estimate that overlays the query (guided matching), once
                    // that estimate has the support of a localized pose; before, the fine matcher again.
                    let guided = it > 0 && cfg.refine_matcher == RefineMatcher::Guided && prev_inliers >= cfg.min_inliers;
                    let (mut matches, matcher) = if guided {
                        (guided_mutual_nearest(fq_i, &fr, &cfg.guided_options(cam_i.width, cam_i.height))?, "guided")
                    } else {
                        (self.run_matcher(cfg.fine_matcher, fq_i, &fr)?, cfg.fine_matcher.name())
                    };
                    st.match_ms = ms(t);
                    let t = Instant::now();
                    let pnp = self.pnp_options(thr_i, cfg.rng_seed.wrapping_add(1000 + it as u64));
                    let mut l = self.lift(fq_i, &fr, &matches, &r, &pose);
                    let mut est = estimate::estimate_absolute_pose(&l.x2d, &l.x3d, cam_i, &pnp);
                    st.estimate_ms = ms(t);
                    // A weak result from the learned matcher on its capped keypoints: the same pair
                    // again with all keypoints (hard queries pay for it, easy ones do not). Not when
                    // the capped run found next to no matches: the images hardly overlap (full town:
                    // 23 → 8 retries with this gate, the same recall).
                    let weak = est.as_ref().map_or(true, |e| e.num_inliers < cfg.min_inliers);
                    let capped = fq_i.len().max(fr.len()) > cfg.learned_max_keypoints;
                    let overlap = matches.len() >= (cfg.min_inliers / 3).max(4);
                    let retry = weak && capped && overlap && !guided && cfg.fine_matcher == MatcherKind::LighterGlue;
                    if retry {
                        let t = Instant::now();
                        let all = self.run_matcher_capped(cfg.fine_matcher, fq_i, &fr, usize::MAX)?;
                        st.match_ms += ms(t);
                        let t = Instant::now();
                        let l2 = self.lift(fq_i, &fr, &all, &r, &pose);
                        let est2 = estimate::estimate_absolute_pose(&l2.x2d, &l2.x3d, cam_i, &pnp);
                        st.estimate_ms += ms(t);
                        let better = match (&est, &est2) {
                            (_, Err(_)) => false,
                            (Err(_), Ok(_)) => true,
                            (Ok(a), Ok(b)) => b.num_inliers > a.num_inliers,
                        };
                        if better {
                            (matches, l, est) = (all, l2, est2);
                        }
                    }
                    st.total_ms = ms(t_it);
                    result.times.add_stages(&st);
                    if let Some(b) = best.as_mut().filter(|_| at_best) {
                        b.check = Check::Rendered(est.as_ref().map_or(0, |e| e.num_inliers));
                    }
                    let Ok(est) = est else {
                        result.iterations.push(IterDiag {
                            from_seed: seed_idx,
                            pose,
                            matches: matches.len(),
                            lifted: l.x2d.len(),
                            time_ms: st.total_ms,
                            times: st,
                            matcher,
                            learned_retry: retry,
                            scale: scale_i,
                            ..IterDiag::default()
                        });
                        if it == 0 {
                            if let Some(p) = restart.take() {
                                pose = p;
                                continue;
                            }
                        }
                        break;
                    };
                    let (x2d, x3d): (Vec<_>, Vec<_>) =
                        l.x2d.iter().zip(&l.x3d).zip(&est.inliers).filter(|(_, &inl)| inl).map(|((a, b), _)| (*a, *b)).unzip();
                    // With a gravity prior, the next render is made at the pose the prior holds
                    // (an estimate whose tilt the view leaves loose would otherwise jitter).
                    let mut est = est;
                    if cfg.gravity_sigma_deg > 0.0 {
                        let t = Instant::now();
                        if let Some(rr) = refine_on_inliers(&cfg, &up_cam, &est.pose, &x2d, &x3d, cam_i) {
                            est.pose = rr.pose;
                        }
                        // Timed into the estimate stage (the stages were added up above).
                        let dt = ms(t);
                        st.estimate_ms += dt;
                        st.total_ms += dt;
                        result.times.estimate_ms += dt;
                    }
                    let delta_m = est.pose.center_dist_to(&pose);
                    let delta_deg = est.pose.angle_deg_to(&pose);
                    result.iterations.push(IterDiag {
                        from_seed: seed_idx,
                        pose,
                        matches: matches.len(),
                        lifted: l.x2d.len(),
                        inliers: est.num_inliers,
                        delta_m,
                        delta_deg,
                        time_ms: st.total_ms,
                        times: st,
                        matcher,
                        learned_retry: retry,
                        scale: scale_i,
                    });
                    let ratio = est.num_inliers as f64 / l.x2d.len().max(1) as f64;
                    // Keep the iteration with the most support: a later render can be worse if the
                    // pose degraded, and the last one is not always the best.
                    let own = hist.len();
                    if pooling {
                        hist.push(Pooled { rendered_at: pose, x2d: x2d.clone(), x3d: x3d.clone() });
                    }
                    if best.as_ref().map_or(true, |b| est.num_inliers >= b.inliers) {
                        best = Some(Track {
                            seed: seed_idx,
                            pose: est.pose,
                            inliers: est.num_inliers,
                            ratio,
                            x2d,
                            x3d,
                            cam: cam_i.clone(),
                            check: Check::Step(delta_m, delta_deg),
                            low,
                            pool: Vec::new(),
                            pool_own: own,
                        });
                    }
                    if it == 0 && est.num_inliers < cfg.min_inliers {
                        if let Some(p) = restart.take() {
                            pose = p;
                            continue;
                        }
                    }
                    pose = est.pose;
                    prev_inliers = est.num_inliers;
                    // Not after the first iteration: its update is measured from the coarse
                    // estimate, which can sit as far off as the first fine estimate (both tens of
                    // centimetres from the pose the guided iterations then find).
                    if it > 0 && delta_m < cfg.stop_translation_m && delta_deg < cfg.stop_rotation_deg {
                        break;
                    }
                    it += 1;
                    // Beyond `iterations` only while the pose still moves far but less than before: a
                    // start metres off converging over more renders, not an estimate jittering
                    // about a poor fit.
                    let moving = delta_m > cfg.unconverged_translation_m || delta_deg > cfg.unconverged_rotation_deg;
                    let contracting = prev_delta.is_none_or(|(m, d)| delta_m < m && delta_deg < d);
                    if it >= cfg.iterations.max(1) && !(moving && contracting) {
                        break;
                    }
                    prev_delta = Some((delta_m, delta_deg));
                }
                if let Some(b) = best.as_mut().filter(|b| b.low == low) {
                    b.pool = std::mem::take(&mut hist);
                }
            }
            if let Some(b) = best {
                tracks.push(b);
            }
        }
        tracks.sort_by(|a, b| b.inliers.cmp(&a.inliers).then(a.seed.cmp(&b.seed)));
        let Some(best) = tracks.first() else {
            result.times.total_ms = ms(t_all);
            return Ok(result);
        };
        result.best_guess = Some(best.pose);
        result.inliers = best.inliers;
        result.inliers_at_estimate = best.check.rendered();
        result.inlier_ratio = best.ratio;
        result.confidence = confidence(best.inliers, best.ratio);
        // Back to the caller's pixels (the track's camera is the working query's, scaled).
        let (sx, sy) = (camera.width as f64 / best.cam.width as f64, camera.height as f64 / best.cam.height as f64);
        result.inlier_points_px = best.x2d.iter().map(|p| [p.x * sx, p.y * sy]).collect();

        // Covariance from a final refinement on the inliers.
        let t = Instant::now();
        let refine = |x2d: &[Vector2<f64>], x3d: &[Vector3<f64>]| refine_on_inliers(&cfg, &up_cam, &best.pose, x2d, x3d, &best.cam);
        if best.x2d.len() >= 6 {
            if let Some(rr) = refine(&best.x2d, &best.x3d) {
                result.best_guess = Some(rr.pose);
                result.covariance = Some(rr.covariance * cfg.covariance_scale);
            }
            // The pose from the pooled inliers of the renders near the estimate; the covariance
            // stays the best render's (`covariance_scale` is calibrated on one render's inliers).
            let near = |p: &Pooled| {
                p.rendered_at.center_dist_to(&best.pose) <= cfg.pool_within_m && p.rendered_at.angle_deg_to(&best.pose) <= cfg.pool_within_deg
            };
            let others: Vec<&Pooled> = best.pool.iter().enumerate().filter(|(i, p)| *i != best.pool_own && near(p)).map(|(_, p)| p).collect();
            if !others.is_empty() && result.covariance.is_some() {
                let mut x2d = best.x2d.clone();
                let mut x3d = best.x3d.clone();
                for p in others {
                    x2d.extend_from_slice(&p.x2d);
                    x3d.extend_from_slice(&p.x3d);
                }
                if let Some(rr) = refine(&x2d, &x3d) {
                    result.best_guess = Some(rr.pose);
                }
            }
        }
        result.times.estimate_ms += ms(t);
        let final_pose = result.best_guess.unwrap_or(best.pose);

        // Too few inliers is the first reason; "not converged" only for a track that has them.
        result.outcome = if !enough(best) {
            Err(NotLocalized::TooFewInliers { inliers: best.inliers, ratio: best.ratio })
        } else if let Some((step_m, step_deg)) = unconverged(best) {
            Err(NotLocalized::NotConverged { step_m, step_deg })
        } else if let Some(n) = unconfirmed(best) {
            Err(NotLocalized::NotConfirmed { inliers: best.inliers, inliers_at_estimate: n })
        } else if let Some(second) =
            tracks.get(1).filter(|s| s.inliers as f64 >= 0.8 * best.inliers as f64 && supported(s))
        {
            // Only a second track with support of its own competes: one below the thresholds
            // (a failed start before a fallback seed) is not a second answer.
            let d = second.pose.center_dist_to(&best.pose);
            let a = second.pose.angle_deg_to(&best.pose);
            if d > 1.0 || a > 5.0 {
                Err(NotLocalized::SeedsDisagree { distance_m: d, angle_deg: a })
            } else {
                Ok(final_pose)
            }
        } else {
            Ok(final_pose)
        };
        if result.outcome.is_ok() {
            let jump = (final_pose.center() - prior.center()).xy().norm();
            let yaw = heading_diff_deg(&final_pose, &prior);
            if jump > cfg.max_center_jump_m || yaw > cfg.max_yaw_jump_deg {
                result.outcome = Err(NotLocalized::PoseJumped { distance_m: jump, yaw_deg: yaw });
            }
        }
        result.times.total_ms = ms(t_all);
        Ok(result)
    }
}
