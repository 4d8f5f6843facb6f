//! Localizer configuration: profiles with documented defaults, every constant configurable.
//!
//! Defaults follow the paper (k = 15 seeds, ±5 m in x-y, ±60° yaw, 3 iterations) and add a
//! coarse-to-fine schedule: seeds are scored on reduced-scale renders with the cheap matcher,
//! full resolution and the learned matcher are spent on the best seed and the refinement.

use crate::error::{Error, Result};

/// How the prior's height is obtained.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum HeightMode {
    /// Map surface under the prior's x-y plus this height (phone: 1.5 m).
    AboveSurface { height_m: f64 },
    /// Keep the prior's own height (UAV altitude, or a prior that already has a good height).
    KeepPrior,
}

/// What decides the best seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SeedScoring {
    /// Inliers of a fundamental-matrix RANSAC between query and render (the paper).
    Fundamental,
    /// Inliers of an essential-matrix RANSAC (intrinsics known).
    Essential,
    /// Inliers of an absolute-pose RANSAC on the matches lifted through the render's depth.
    Pnp,
}

/// Which matcher a stage uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatcherKind {
    /// Mutual nearest neighbour on cosine similarity (cheap).
    Mnn,
    /// LighterGlue (learned, slower, better across domains).
    LighterGlue,
}

impl MatcherKind {
    /// The name used in config files and diagnostics: `mnn` or `lighterglue`.
    pub fn name(self) -> &'static str {
        match self {
            MatcherKind::Mnn => "mnn",
            MatcherKind::LighterGlue => "lighterglue",
        }
    }
}

/// Which matcher the refinement iterations after the first use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefineMatcher {
    /// `fine_matcher` on every iteration (the paper's schedule).
    Fine,
    /// Guided mutual nearest neighbours within a pixel radius: after the first iteration the
    /// render at the current estimate overlays the query to a few pixels, and the radius gate
    /// makes the cheap matcher robust (see `features::guided`).
    Guided,
}

/// Seed pattern around the prior.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedConfig {
    /// Number of seeds k (the prior itself is always seed 0).
    pub count: usize,
    /// Radius of the x-y disc around the prior, metres.
    pub radius_m: f64,
    /// Half range of yaw offsets, degrees (seeds span ±yaw_range_deg).
    pub yaw_range_deg: f64,
    /// Half range of pitch offsets, degrees (0: keep the prior's pitch).
    pub pitch_range_deg: f64,
    /// Half range of height offsets, metres.
    pub height_range_m: f64,
}

/// Full localizer configuration.
#[derive(Clone, Debug, PartialEq)]
pub struct LocalizerConfig {
    pub height: HeightMode,
    pub seeds: SeedConfig,
    /// Render → match → PnP iterations after seed selection.
    pub iterations: usize,
    /// More iterations, up to this many in all, while the last pose update is still larger
    /// than `unconverged_translation_m` or `unconverged_rotation_deg` and smaller than the one
    /// before it in both (a start metres off converging over more renders, not an estimate
    /// jittering about a poor fit); a value below `iterations` adds none.
    pub max_iterations: usize,
    pub unconverged_translation_m: f64,
    pub unconverged_rotation_deg: f64,
    /// Render scale for scoring seeds (relative to the query size).
    pub coarse_scale: f64,
    /// Render scale for the refinement iterations.
    pub fine_scale: f64,
    pub coarse_matcher: MatcherKind,
    /// The matcher of the first refinement iteration (from the selected seed).
    pub fine_matcher: MatcherKind,
    /// The matcher of the refinement iterations after the first.
    pub refine_matcher: RefineMatcher,
    /// Guided matching radius as a fraction of the larger image side at the fine scale
    /// (0.02: 12.8 px at 640 × 480).
    pub guided_radius_frac: f64,
    /// Minimum cosine similarity of a guided match.
    pub guided_min_cosine: f64,
    pub seed_scoring: SeedScoring,
    /// Seeds carried from coarse scoring to a full-resolution check (best first).
    pub fine_seeds: usize,
    /// When no track from the `fine_seeds` best seeds reaches `min_inliers` and
    /// `min_inlier_ratio`, up to this many next-best seeds are refined too, in coarse order,
    /// until one does; 0 disables.
    pub fine_fallback_seeds: usize,
    /// When a track's iterations at `fine_scale` end without support, it runs again with the
    /// query and the renders both at this scale (relative to the working query size); 0
    /// disables. A facade a few metres away shows the map's texture magnified, blurrier than the
    /// photo: downscaled together, both have the same detail and the learned matcher finds them
    /// alike (full town: phone_day_0050, 5 m from a wall).
    pub weak_retry_scale: f64,
    /// When no seed reaches `min_inliers` in coarse scoring, this many more are scored (the
    /// seed sequence continued over a range widened by `fallback_expand`); 0 disables.
    pub fallback_seeds: usize,
    /// Factor on the seed radius and yaw range for the fallback seeds (≥ 1; yaw capped at 180°).
    pub fallback_expand: f64,
    /// Coarse scoring stops at the first seed with at least this many inliers (later seeds are
    /// neither rendered nor matched): such a seed already overlaps the query well, and the
    /// refinement from it does not need a better one. 0 scores all k seeds, as the paper does.
    /// Must be 0 or ≥ `min_inliers`.
    pub seed_stop_inliers: usize,
    /// Factor on the final refinement's covariance in [`LocalizeResult::covariance`]
    /// (variance units; 1 reports it as computed). That covariance treats the matches as
    /// independent, but the matches of one render share its misregistration, so it is
    /// overconfident: on the full town and the fountain the centre errors' median squared
    /// Mahalanobis distance was far above the χ²₃ median (see README). The default brings it
    /// to about that median. With `gravity_sigma_deg` set it also weighs the image against the
    /// tilt prior (by the same deflation). Must be finite and > 0.
    ///
    /// [`LocalizeResult::covariance`]: crate::localize::LocalizeResult::covariance
    pub covariance_scale: f64,
    /// A query whose mean level (0–1) is below this is brightened by a gamma before matching
    /// (night photos against day textures); 0 disables.
    pub brighten_below_mean: f64,
    /// The mean level a dark query is brightened to.
    pub brighten_to_mean: f64,
    /// Gaussian blur (σ, query pixels) of a query that was brightened, before its features are
    /// extracted: the gamma amplifies a dark photo's sensor noise, on which XFeat finds keypoints
    /// that match nothing. 0 disables; at most 10.
    pub denoise_dark_sigma_px: f64,
    /// With `HeightMode::AboveSurface`: the radius (metres) over which surface heights are
    /// sampled to find the ground near the prior (see `localize::ground`); 0 takes the surface
    /// right under the prior, as the paper does.
    pub ground_radius_m: f64,
    /// A surface under the prior more than this above the ground near it (metres) is an object
    /// — a tree, a car, a roof edge — and the phone is placed above the ground instead; the
    /// surface height is then also tried, by `fallback_seeds` more seeds.
    pub object_min_height_m: f64,
    /// A query whose longer side exceeds this many pixels is localized at this size (its image
    /// and camera scaled together; the pose is the same, `inlier_points_px` are in the caller's
    /// pixels). The pixel thresholds and the render scales are relative to that working size.
    /// 0 works at the query's own size.
    pub max_query_side_px: usize,
    /// Keypoints per image.
    pub max_keypoints: usize,
    /// Keypoints per image given to the learned matcher (the strongest): its cost grows with
    /// the square of the count, while guided refinement uses all `max_keypoints`.
    pub learned_max_keypoints: usize,
    /// RANSAC threshold for two-view pruning, pixels at the matching scale.
    pub two_view_threshold_px: f64,
    /// RANSAC threshold for the absolute pose, pixels at the working resolution (the query's
    /// own unless `max_query_side_px` scales it down).
    pub pnp_threshold_px: f64,
    pub ransac_max_iterations: usize,
    pub ransac_confidence: f64,
    /// Reject lifted points where the render's depth changes by more than this fraction within
    /// one pixel (depth discontinuities).
    pub max_depth_jump_ratio: f64,
    /// Reject lifted points on surfaces seen at a grazing angle: |cos(normal, ray)| below this.
    pub min_view_cos: f64,
    /// Early stop when a refinement iteration after the first changes the pose by less than
    /// both of these (metres and degrees). The defaults (5 cm, 0.25°) sit below the spread of
    /// city-scale estimates, so a further render would only re-draw the noise; scale them down
    /// for small scenes (`configs/fountain.cfg`: 1 mm).
    pub stop_translation_m: f64,
    pub stop_rotation_deg: f64,
    /// Not localized below this many PnP inliers…
    pub min_inliers: usize,
    /// …or below this inlier ratio of the lifted matches.
    pub min_inlier_ratio: f64,
    /// Not localized when the final camera centre is farther than this from the prior (metres);
    /// default: twice the seed radius plus 5 m.
    pub max_center_jump_m: f64,
    /// Not localized when the final heading differs from the prior's by more than this.
    pub max_yaw_jump_deg: f64,
    /// Not localized ("not converged") when the best estimate came from its track's last
    /// iteration by a step larger than this (metres) or `max_final_step_deg`: no render was made
    /// at it, so nothing confirmed it. Such a track does not count as supported, so further
    /// seeds are still tried. Scale it to the scene (`configs/fountain.cfg`: 0.1 m).
    pub max_final_step_m: f64,
    pub max_final_step_deg: f64,
    /// Not localized ("not confirmed") when the best estimate has fewer inliers than this and
    /// the render made at it found fewer than `min_inliers`: a weak estimate that its own render
    /// does not reproduce (on the towns, three wrong poses reported as localized had 32–39
    /// inliers and their renders 18–27; the correct ones had ≥ 55). Such a track does not count as
    /// supported, so further seeds are still tried. 0 turns it off; else ≥ `min_inliers`.
    pub confirm_below_inliers: usize,
    /// The final refinement pools the PnP inliers of every iteration of the best track whose
    /// render was made within `pool_within_m` and `pool_within_deg` of the best estimate (each
    /// render's 3-D points carry its own misregistration, so their mean is closer than one
    /// render's); 0 in either keeps the best iteration's inliers alone. Off for phones (views of
    /// facades metres away: the earlier, farther renders' matches are less precise than the
    /// last), 1 m / 2° for UAVs (towns of seeds 1, 3: see README).
    pub pool_within_m: f64,
    pub pool_within_deg: f64,
    /// A soft prior on the camera's tilt for the refinements: the prior rotation's gravity
    /// direction with this standard deviation (degrees), weighed against the image by the
    /// calibrated spread of the inliers' residuals (`covariance_scale`); 0 turns it off. It
    /// holds each iteration's estimate (the next render's pose) and the final pose. Phone 1° (an
    /// accelerometer), where a facade seen straight on leaves tilt and height interchangeable;
    /// UAV off (from above, the image fixes the tilt far better than a sensor).
    pub gravity_sigma_deg: f64,
    /// Seed for every random choice (RANSAC), so results are reproducible.
    pub rng_seed: u64,
    /// Threads for rendering (0: all cores). With two or more, the coarse round also scores that
    /// many seeds at once (up to 4), each rendered and extracted on one thread.
    pub threads: usize,
    /// Largest query image accepted (width × height); bigger ones are `Error::ResourceLimit`.
    pub max_image_pixels: usize,
}

/// Upper cap of the seed counts: each seed is a render and a matching, so beyond it a typo
/// would run for hours.
pub const MAX_SEEDS: usize = 1000;

/// Upper cap of `max_keypoints`: beyond it the matchers' memory grows without a gain.
pub const MAX_KEYPOINTS_CAP: usize = 16384;

impl LocalizerConfig {
    /// The "not confirmed" rule (`confirm_below_inliers`): for a best estimate with `inliers`
    /// whose own render found `at_estimate` inliers (`None`: no render was made at it), the
    /// inliers found there when they do not confirm it.
    pub fn not_confirmed(&self, inliers: usize, at_estimate: Option<usize>) -> Option<usize> {
        at_estimate.filter(|&n| self.confirm_below_inliers > 0 && inliers < self.confirm_below_inliers && n < self.min_inliers)
    }

    /// Guided-matching options for images of `width × height` at the fine scale.
    pub fn guided_options(&self, width: u32, height: u32) -> crate::features::GuidedOptions {
        crate::features::GuidedOptions {
            radius_px: (self.guided_radius_frac * width.max(height) as f64) as f32,
            min_cosine: self.guided_min_cosine as f32,
        }
    }

    /// The camera at the working resolution: `camera` scaled so that its longer side is at most
    /// `max_query_side_px` (the camera itself when it is within, or the cap is 0).
    pub fn working_camera(&self, camera: &crate::camera::Camera) -> Result<crate::camera::Camera> {
        let longest = camera.width.max(camera.height) as usize;
        if self.max_query_side_px == 0 || longest <= self.max_query_side_px {
            return Ok(camera.clone());
        }
        camera.scaled(self.max_query_side_px as f64 / longest as f64)
    }

    /// Phone profile: height = map surface + 1.5 m, ±5 m x-y, ±60° yaw, k = 15 (the paper).
    pub fn phone() -> Self {
        let seeds = SeedConfig { count: 15, radius_m: 5.0, yaw_range_deg: 60.0, pitch_range_deg: 0.0, height_range_m: 0.0 };
        LocalizerConfig {
            height: HeightMode::AboveSurface { height_m: 1.5 },
            max_center_jump_m: 2.0 * seeds.radius_m + 5.0,
            max_yaw_jump_deg: seeds.yaw_range_deg + 30.0,
            max_final_step_m: 1.0,
            max_final_step_deg: 5.0,
            confirm_below_inliers: 60,
            pool_within_m: 0.0,
            pool_within_deg: 0.0,
            gravity_sigma_deg: 1.0,
            seeds,
            iterations: 3,
            max_iterations: 6,
            unconverged_translation_m: 0.1,
            unconverged_rotation_deg: 0.5,
            coarse_scale: 0.5,
            fine_scale: 1.0,
            coarse_matcher: MatcherKind::Mnn,
            fine_matcher: MatcherKind::LighterGlue,
            refine_matcher: RefineMatcher::Guided,
            guided_radius_frac: 0.02,
            guided_min_cosine: 0.5,
            seed_scoring: SeedScoring::Pnp,
            fine_seeds: 1,
            fine_fallback_seeds: 3,
            weak_retry_scale: 0.5,
            fallback_seeds: 15,
            fallback_expand: 1.5,
            seed_stop_inliers: 60,
            covariance_scale: 16.0,
            brighten_below_mean: 0.25,
            brighten_to_mean: 0.5,
            // Phone views of facades a few metres away, where the map's texture is blurrier
            // than the photo, gain from more smoothing than UAV views (full town: see README).
            denoise_dark_sigma_px: 1.3,
            // The seeds' radius: the ground is looked for where the seeds may stand.
            ground_radius_m: 5.0,
            object_min_height_m: 1.0,
            // The profiles were tuned on 640×480 and 768×512 queries. Six full-town queries
            // enlarged 4× (2560 px): all localized at 640 and 800 px (median 0.59 and 0.86 s),
            // 5 of 6 at 1024 px (1.7 s) and 3 of 6 at their own size (5.7 s, 0.97 GB).
            max_query_side_px: 800,
            max_keypoints: 1024,
            learned_max_keypoints: 512,
            two_view_threshold_px: 2.0,
            pnp_threshold_px: 4.0,
            ransac_max_iterations: 2000,
            ransac_confidence: 0.9999,
            max_depth_jump_ratio: 0.03,
            min_view_cos: 0.1,
            stop_translation_m: 0.05,
            stop_rotation_deg: 0.25,
            min_inliers: 30,
            min_inlier_ratio: 0.15,
            rng_seed: 0,
            threads: 0,
            max_image_pixels: 100_000_000,
        }
    }

    /// UAV profile: altitude kept, ±5 m x-y, ±30° yaw.
    pub fn uav() -> Self {
        let mut c = LocalizerConfig::phone();
        c.height = HeightMode::KeepPrior;
        c.seeds.yaw_range_deg = 30.0;
        c.seeds.count = 15;
        c.max_yaw_jump_deg = c.seeds.yaw_range_deg + 30.0;
        c.denoise_dark_sigma_px = 1.0;
        // From 20–60 m up, a pose update of 0.1–0.3 m is the jitter of a converged estimate
        // (a fraction of a pixel), not a start still converging.
        c.max_iterations = c.iterations;
        c.pool_within_m = 1.0;
        c.pool_within_deg = 2.0;
        // Looking down on the ground's relief, the image fixes the tilt to a few hundredths of a
        // degree; a 1° prior only leaked its own error in (centimetres at 60 m; see README).
        c.gravity_sigma_deg = 0.0;
        c
    }

    /// A profile by name: `phone` or `uav`.
    pub fn profile(name: &str) -> Result<Self> {
        match name {
            "phone" => Ok(Self::phone()),
            "uav" | "drone" => Ok(Self::uav()),
            _ => Err(Error::invalid(format!("unknown profile {name:?} (expected phone or uav)"))),
        }
    }

    /// Checks every value's domain.
    pub fn validate(&self) -> Result<()> {
        let pos = |name: &str, v: f64| -> Result<()> {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(Error::invalid(format!("{name} must be positive, got {v}"))) }
        };
        let nonneg = |name: &str, v: f64| -> Result<()> {
            if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(Error::invalid(format!("{name} must be ≥ 0, got {v}"))) }
        };
        if let HeightMode::AboveSurface { height_m } = self.height {
            if !height_m.is_finite() {
                return Err(Error::invalid(format!("height above surface must be finite, got {height_m}")));
            }
        }
        if self.seeds.count == 0 {
            return Err(Error::invalid("seed count must be ≥ 1"));
        }
        nonneg("seeds.radius_m", self.seeds.radius_m)?;
        nonneg("seeds.yaw_range_deg", self.seeds.yaw_range_deg)?;
        nonneg("seeds.pitch_range_deg", self.seeds.pitch_range_deg)?;
        nonneg("seeds.height_range_m", self.seeds.height_range_m)?;
        if !(self.coarse_scale > 0.0 && self.coarse_scale <= 2.0) || !(self.fine_scale > 0.0 && self.fine_scale <= 2.0) {
            return Err(Error::invalid(format!("render scales must be in (0, 2], got {} and {}", self.coarse_scale, self.fine_scale)));
        }
        if self.fine_seeds == 0 {
            return Err(Error::invalid("fine_seeds must be ≥ 1"));
        }
        if self.fine_seeds > MAX_SEEDS || self.fine_fallback_seeds > MAX_SEEDS {
            return Err(Error::invalid(format!(
                "fine_seeds and fine_fallback_seeds must be ≤ {MAX_SEEDS}, got {} and {}",
                self.fine_seeds, self.fine_fallback_seeds
            )));
        }
        if self.seeds.count > MAX_SEEDS || self.fallback_seeds > MAX_SEEDS {
            return Err(Error::invalid(format!(
                "seed counts must be ≤ {MAX_SEEDS}, got {} and fallback_seeds {}",
                self.seeds.count, self.fallback_seeds
            )));
        }
        if self.seed_stop_inliers != 0 && self.seed_stop_inliers < self.min_inliers {
            return Err(Error::invalid(format!(
                "seed_stop_inliers must be 0 or ≥ min_inliers ({}), got {}",
                self.min_inliers, self.seed_stop_inliers
            )));
        }
        if self.confirm_below_inliers != 0 && self.confirm_below_inliers < self.min_inliers {
            return Err(Error::invalid(format!(
                "confirm_below_inliers must be 0 or ≥ min_inliers ({}), got {}",
                self.min_inliers, self.confirm_below_inliers
            )));
        }
        if self.weak_retry_scale != 0.0 && !(self.weak_retry_scale > 0.0 && self.weak_retry_scale < self.fine_scale) {
            return Err(Error::invalid(format!(
                "weak_retry_scale must be 0 or in (0, fine_scale = {}), got {}",
                self.fine_scale, self.weak_retry_scale
            )));
        }
        if !(self.covariance_scale.is_finite() && self.covariance_scale > 0.0) {
            return Err(Error::invalid(format!("covariance_scale must be finite and > 0, got {}", self.covariance_scale)));
        }
        if !(self.fallback_expand >= 1.0 && self.fallback_expand <= 10.0) {
            return Err(Error::invalid(format!("fallback_expand must be in [1, 10], got {}", self.fallback_expand)));
        }
        if self.max_query_side_px != 0 && !(64..=65536).contains(&self.max_query_side_px) {
            return Err(Error::invalid(format!("max_query_side_px must be 0 or in [64, 65536], got {}", self.max_query_side_px)));
        }
        if !(8..=MAX_KEYPOINTS_CAP).contains(&self.max_keypoints) {
            return Err(Error::invalid(format!("max_keypoints must be in [8, {MAX_KEYPOINTS_CAP}], got {}", self.max_keypoints)));
        }
        if !(0.0..1.0).contains(&self.brighten_below_mean) || !(self.brighten_to_mean > 0.0 && self.brighten_to_mean < 1.0) {
            return Err(Error::invalid(format!(
                "brighten_below_mean must be in [0, 1) and brighten_to_mean in (0, 1), got {} and {}",
                self.brighten_below_mean, self.brighten_to_mean
            )));
        }
        if self.max_iterations > 100 {
            return Err(Error::invalid(format!("max_iterations must be ≤ 100, got {}", self.max_iterations)));
        }
        nonneg("unconverged_translation_m", self.unconverged_translation_m)?;
        nonneg("unconverged_rotation_deg", self.unconverged_rotation_deg)?;
        nonneg("ground_radius_m", self.ground_radius_m)?;
        if self.ground_radius_m > 100.0 {
            return Err(Error::invalid(format!("ground_radius_m must be ≤ 100, got {}", self.ground_radius_m)));
        }
        pos("object_min_height_m", self.object_min_height_m)?;
        if !(0.0..=10.0).contains(&self.denoise_dark_sigma_px) {
            return Err(Error::invalid(format!("denoise_dark_sigma_px must be in [0, 10], got {}", self.denoise_dark_sigma_px)));
        }
        if !(8..=MAX_KEYPOINTS_CAP).contains(&self.learned_max_keypoints) {
            return Err(Error::invalid(format!(
                "learned_max_keypoints must be in [8, {MAX_KEYPOINTS_CAP}], got {}",
                self.learned_max_keypoints
            )));
        }
        if self.max_image_pixels == 0 {
            return Err(Error::invalid("max_image_pixels must be ≥ 1"));
        }
        if self.threads > 1024 {
            return Err(Error::invalid(format!("threads must be ≤ 1024, got {}", self.threads)));
        }
        if !(self.guided_radius_frac > 0.0 && self.guided_radius_frac <= 0.5) {
            return Err(Error::invalid(format!("guided_radius_frac must be in (0, 0.5], got {}", self.guided_radius_frac)));
        }
        if !(-1.0..=1.0).contains(&self.guided_min_cosine) {
            return Err(Error::invalid(format!("guided_min_cosine must be in [-1, 1], got {}", self.guided_min_cosine)));
        }
        pos("two_view_threshold_px", self.two_view_threshold_px)?;
        pos("pnp_threshold_px", self.pnp_threshold_px)?;
        if self.ransac_max_iterations == 0 {
            return Err(Error::invalid("ransac_max_iterations must be ≥ 1"));
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            return Err(Error::invalid(format!("ransac_confidence must be in (0, 1), got {}", self.ransac_confidence)));
        }
        pos("max_depth_jump_ratio", self.max_depth_jump_ratio)?;
        nonneg("min_view_cos", self.min_view_cos)?;
        nonneg("stop_translation_m", self.stop_translation_m)?;
        nonneg("stop_rotation_deg", self.stop_rotation_deg)?;
        if self.min_inliers < 4 {
            return Err(Error::invalid(format!("min_inliers must be ≥ 4, got {}", self.min_inliers)));
        }
        nonneg("min_inlier_ratio", self.min_inlier_ratio)?;
        pos("max_center_jump_m", self.max_center_jump_m)?;
        pos("max_yaw_jump_deg", self.max_yaw_jump_deg)?;
        pos("max_final_step_m", self.max_final_step_m)?;
        pos("max_final_step_deg", self.max_final_step_deg)?;
        nonneg("pool_within_m", self.pool_within_m)?;
        nonneg("pool_within_deg", self.pool_within_deg)?;
        nonneg("gravity_sigma_deg", self.gravity_sigma_deg)?;
        Ok(())
    }

    /// Applies `key = value` lines (a config file; `#` starts a comment). Keys are the field
    /// names, with `seeds.` for the seed pattern; `height = surface:1.5` or `height = prior`;
    /// matchers `mnn` / `lighterglue`; `refine_matcher` `guided` / `fine`; scoring `fundamental` / `essential` / `pnp`.
    pub fn apply_text(&mut self, text: &str, origin: &str) -> Result<()> {
        for (i, raw) in text.lines().enumerate() {
            let line = raw.split('#').next().unwrap_or("").trim();
            if line.is_empty() {
                continue;
            }
            let (k, v) = line
                .split_once('=')
                .ok_or_else(|| Error::parse(origin, i + 1, format!("expected `key = value`, got {line:?}")))?;
            self.set(k.trim(), v.trim()).map_err(|e| Error::parse(origin, i + 1, e.to_string()))?;
        }
        self.validate()
    }

    /// Sets one value by key (see [`LocalizerConfig::apply_text`]).
    pub fn set(&mut self, key: &str, v: &str) -> Result<()> {
        let f = || v.parse::<f64>().map_err(|_| Error::invalid(format!("{key}: {v:?} is not a number")));
        let u = || v.parse::<usize>().map_err(|_| Error::invalid(format!("{key}: {v:?} is not a count")));
        let matcher = || match v {
            "mnn" => Ok(MatcherKind::Mnn),
            "lighterglue" => Ok(MatcherKind::LighterGlue),
            _ => Err(Error::invalid(format!("{key}: unknown matcher {v:?} (mnn, lighterglue)"))),
        };
        match key {
            "height" => {
                self.height = if v == "prior" {
                    HeightMode::KeepPrior
                } else if let Some(h) = v.strip_prefix("surface:") {
                    HeightMode::AboveSurface { height_m: h.trim().parse().map_err(|_| Error::invalid(format!("height: {v:?}")))? }
                } else {
                    return Err(Error::invalid(format!("height: expected `prior` or `surface:<m>`, got {v:?}")));
                }
            }
            "seeds.count" => self.seeds.count = u()?,
            "seeds.radius_m" => self.seeds.radius_m = f()?,
            "seeds.yaw_range_deg" => self.seeds.yaw_range_deg = f()?,
            "seeds.pitch_range_deg" => self.seeds.pitch_range_deg = f()?,
            "seeds.height_range_m" => self.seeds.height_range_m = f()?,
            "iterations" => self.iterations = u()?,
            "coarse_scale" => self.coarse_scale = f()?,
            "fine_scale" => self.fine_scale = f()?,
            "coarse_matcher" => self.coarse_matcher = matcher()?,
            "fine_matcher" => self.fine_matcher = matcher()?,
            "refine_matcher" => {
                self.refine_matcher = match v {
                    "guided" => RefineMatcher::Guided,
                    "fine" => RefineMatcher::Fine,
                    _ => return Err(Error::invalid(format!("refine_matcher: {v:?} (guided, fine)"))),
                }
            }
            "guided_radius_frac" => self.guided_radius_frac = f()?,
            "guided_min_cosine" => self.guided_min_cosine = f()?,
            "seed_scoring" => {
                self.seed_scoring = match v {
                    "fundamental" => SeedScoring::Fundamental,
                    "essential" => SeedScoring::Essential,
                    "pnp" => SeedScoring::Pnp,
                    _ => return Err(Error::invalid(format!("seed_scoring: {v:?} (fundamental, essential, pnp)"))),
                }
            }
            "fine_seeds" => self.fine_seeds = u()?,
            "fine_fallback_seeds" => self.fine_fallback_seeds = u()?,
            "weak_retry_scale" => self.weak_retry_scale = f()?,
            "fallback_seeds" => self.fallback_seeds = u()?,
            "fallback_expand" => self.fallback_expand = f()?,
            "seed_stop_inliers" => self.seed_stop_inliers = u()?,
            "confirm_below_inliers" => self.confirm_below_inliers = u()?,
            "covariance_scale" => self.covariance_scale = f()?,
            "max_keypoints" => self.max_keypoints = u()?,
            "max_query_side_px" => self.max_query_side_px = u()?,
            "learned_max_keypoints" => self.learned_max_keypoints = u()?,
            "brighten_below_mean" => self.brighten_below_mean = f()?,
            "brighten_to_mean" => self.brighten_to_mean = f()?,
            "denoise_dark_sigma_px" => self.denoise_dark_sigma_px = f()?,
            "ground_radius_m" => self.ground_radius_m = f()?,
            "max_iterations" => self.max_iterations = u()?,
            "unconverged_translation_m" => self.unconverged_translation_m = f()?,
            "unconverged_rotation_deg" => self.unconverged_rotation_deg = f()?,
            "object_min_height_m" => self.object_min_height_m = f()?,
            "two_view_threshold_px" => self.two_view_threshold_px = f()?,
            "pnp_threshold_px" => self.pnp_threshold_px = f()?,
            "ransac_max_iterations" => self.ransac_max_iterations = u()?,
            "ransac_confidence" => self.ransac_confidence = f()?,
            "max_depth_jump_ratio" => self.max_depth_jump_ratio = f()?,
            "min_view_cos" => self.min_view_cos = f()?,
            "stop_translation_m" => self.stop_translation_m = f()?,
            "stop_rotation_deg" => self.stop_rotation_deg = f()?,
            "min_inliers" => self.min_inliers = u()?,
            "min_inlier_ratio" => self.min_inlier_ratio = f()?,
            "max_center_jump_m" => self.max_center_jump_m = f()?,
            "max_yaw_jump_deg" => self.max_yaw_jump_deg = f()?,
            "max_final_step_m" => self.max_final_step_m = f()?,
            "max_final_step_deg" => self.max_final_step_deg = f()?,
            "pool_within_m" => self.pool_within_m = f()?,
            "pool_within_deg" => self.pool_within_deg = f()?,
            "gravity_sigma_deg" => self.gravity_sigma_deg = f()?,
            "rng_seed" => self.rng_seed = v.parse().map_err(|_| Error::invalid(format!("rng_seed: {v:?}")))?,
            "threads" => self.threads = u()?,
            "max_image_pixels" => self.max_image_pixels = u()?,
            _ => return Err(Error::invalid(format!("unknown key {key:?}"))),
        }
        Ok(())
    }
}

impl Default for LocalizerConfig {
    fn default() -> Self {
        LocalizerConfig::phone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_weak_estimate_needs_the_support_of_its_own_render() {
        let c = LocalizerConfig::phone();
        assert_eq!((c.min_inliers, c.confirm_below_inliers), (30, 60));
        // weak, and its render found too little: not confirmed, with what that render found
        assert_eq!(c.not_confirmed(39, Some(18)), Some(18));
        assert_eq!(c.not_confirmed(59, Some(0)), Some(0));
        // the render supports it, or it is strong enough on its own, or no render was made at it
        assert_eq!(c.not_confirmed(39, Some(30)), None);
        assert_eq!(c.not_confirmed(60, Some(5)), None);
        assert_eq!(c.not_confirmed(39, None), None);
        // off
        let off = LocalizerConfig { confirm_below_inliers: 0, ..LocalizerConfig::phone() };
        assert_eq!(off.not_confirmed(39, Some(0)), None);
        // must be 0 or at least min_inliers, and it reads from config files
        assert!(LocalizerConfig { confirm_below_inliers: 29, ..LocalizerConfig::phone() }.validate().is_err());
        let mut f = LocalizerConfig::phone();
        f.apply_text("confirm_below_inliers = 45\n", "cfg").unwrap();
        assert_eq!(f.confirm_below_inliers, 45);
        assert!(f.apply_text("confirm_below_inliers = -1\n", "cfg").is_err());
    }

    #[test]
    fn profiles_validate_and_config_text_applies() {
        LocalizerConfig::phone().validate().unwrap();
        LocalizerConfig::uav().validate().unwrap();
        let mut c = LocalizerConfig::phone();
        c.apply_text("# fountain\nheight = prior\nseeds.radius_m = 0.3\nfine_matcher = mnn\n", "cfg").unwrap();
        assert_eq!(c.height, HeightMode::KeepPrior);
        assert_eq!(c.seeds.radius_m, 0.3);
        assert_eq!(c.fine_matcher, MatcherKind::Mnn);
        c.apply_text("refine_matcher = fine\nguided_radius_frac = 0.05\n", "cfg").unwrap();
        assert_eq!((c.refine_matcher, c.guided_radius_frac), (RefineMatcher::Fine, 0.05));
    }

    #[test]
    fn bad_config_lines_name_the_line() {
        let mut c = LocalizerConfig::phone();
        let e = c.apply_text("iterations = 2\nseeds.count = x\n", "f.cfg").unwrap_err().to_string();
        assert!(e.contains("f.cfg:2"), "{e}");
        assert!(c.apply_text("bogus = 1", "f").is_err());
        assert!(c.apply_text("pnp_threshold_px = nan", "f").is_err());
        assert!(c.apply_text("refine_matcher = lighterglue", "f").is_err());
        assert!(c.apply_text("guided_radius_frac = 0", "f").is_err());
        assert!(LocalizerConfig::profile("boat").is_err());
    }
}
