//! The localizer through the C ABI.

use super::*;
use crate::localize::{HeightMode, Localizer, LocalizerConfig, MatcherKind, NotLocalized, PriorAccuracy, RefineMatcher, SeedScoring};

/// Profiles of `rl_localizer_config.profile`.
pub const RL_PROFILE_PHONE: i32 = 0;
pub const RL_PROFILE_UAV: i32 = 1;

/// Matchers of `rl_localizer_config.fine_matcher` / `coarse_matcher`.
pub const RL_MATCHER_MNN: i32 = 0;
pub const RL_MATCHER_LIGHTERGLUE: i32 = 1;

/// `rl_localizer_config.refine_matcher`: the matcher of the iterations after the first.
/// Guided mutual nearest neighbours within `guided_radius_frac` of the image side (the default).
pub const RL_REFINE_GUIDED: i32 = 0;
/// `fine_matcher` on every iteration (the paper's schedule).
pub const RL_REFINE_FINE: i32 = 1;

/// `rl_localizer_config.seed_scoring`: how seeds are ranked.
/// Inliers of a fundamental-matrix RANSAC (the paper).
pub const RL_SEED_SCORING_FUNDAMENTAL: i32 = 0;
/// Inliers of an essential-matrix RANSAC.
pub const RL_SEED_SCORING_ESSENTIAL: i32 = 1;
/// Inliers of an absolute-pose RANSAC on the matches lifted through the render's depth (the default).
pub const RL_SEED_SCORING_PNP: i32 = 2;

/// Localizer configuration. Initialise with [`rl_localizer_config_default`], then change fields.
/// `struct_size` lets the struct grow: a library reading an older, smaller struct uses defaults
/// for the fields it lacks.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_localizer_config {
    /// `sizeof(rl_localizer_config)` as the caller compiled it (set by the default initialiser).
    pub struct_size: u32,
    /// `RL_PROFILE_PHONE` or `RL_PROFILE_UAV`: the defaults below were taken from it.
    pub profile: i32,
    /// Folder holding `xfeat_backbone.onnx` and `xfeat_lighterglue.onnx` (copied at
    /// `rl_localizer_new`; NULL: `$RENDERLOC_MODELS`).
    pub models_dir: *const c_char,
    /// Phone: 1 = height from the map surface + `height_above_ground_m`; 0 = keep the prior's.
    pub height_from_map: i32,
    pub height_above_ground_m: f64,
    pub num_seeds: u32,
    pub seed_radius_m: f64,
    pub seed_yaw_range_deg: f64,
    pub seed_pitch_range_deg: f64,
    pub iterations: u32,
    pub coarse_scale: f64,
    pub fine_scale: f64,
    pub coarse_matcher: i32,
    pub fine_matcher: i32,
    pub max_keypoints: u32,
    pub pnp_threshold_px: f64,
    pub min_inliers: u32,
    pub min_inlier_ratio: f64,
    pub max_center_jump_m: f64,
    /// Render threads (0: all cores); with two or more, also the seeds scored at once (up to 4).
    pub threads: u32,
    pub rng_seed: u64,
    /// Largest query image accepted (width × height); bigger ones are `RL_ERR_RESOURCE_LIMIT`.
    pub max_image_pixels: u64,
    // Fields below were added in 0.2.0; a caller compiled against an older header passes a smaller
    // `struct_size` and gets the profile's defaults for them.
    /// `RL_REFINE_GUIDED` or `RL_REFINE_FINE`.
    pub refine_matcher: i32,
    /// `RL_SEED_SCORING_*`.
    pub seed_scoring: i32,
    /// Seeds carried from coarse scoring to a full-resolution check.
    pub fine_seeds: u32,
    /// Keypoints per image given to the learned matcher (the strongest).
    pub learned_max_keypoints: u32,
    /// Guided-matching radius as a fraction of the larger image side.
    pub guided_radius_frac: f64,
    /// Minimum cosine similarity of a guided match.
    pub guided_min_cosine: f64,
    /// Queries whose mean level (0–1) is below this are brightened by a gamma (0 disables).
    pub brighten_below_mean: f64,
    /// The mean level a dark query is brightened to.
    pub brighten_to_mean: f64,
    /// Two-view RANSAC threshold, pixels at the matching scale.
    pub two_view_threshold_px: f64,
    pub ransac_max_iterations: u32,
    pub ransac_confidence: f64,
    /// Depth-discontinuity rejection of lifted points (relative depth jump within a pixel).
    pub max_depth_jump_ratio: f64,
    /// Grazing-surface rejection of lifted points: minimum |cos(normal, ray)|.
    pub min_view_cos: f64,
    /// Early stop when a refinement iteration after the first changes the pose by less than both
    /// of these (defaults 0.05 m, 0.25°).
    pub stop_translation_m: f64,
    pub stop_rotation_deg: f64,
    /// Not localized when the final heading differs from the prior's by more than this.
    pub max_yaw_jump_deg: f64,
    /// Seed height spread (± metres; 0 keeps the prior's or the map's height).
    pub seed_height_range_m: f64,
    /// Seeds scored more when none reached `min_inliers` (0 disables).
    pub fallback_seeds: u32,
    /// Factor on the seed radius and yaw range for the fallback seeds.
    pub fallback_expand: f64,
    // Added in 0.3.0.
    /// Coarse scoring stops at the first seed with at least this many inliers (0 scores all).
    pub seed_stop_inliers: u32,
    // Added in 0.3.1.
    /// Gaussian blur σ (pixels) of a query that was brightened, before feature extraction (0 disables).
    pub denoise_dark_sigma_px: f64,
    // Added in 0.3.2.
    /// Phone: radius (metres) over which the ground near the prior is looked for (0: the surface
    /// right under the prior, as the paper does).
    pub ground_radius_m: f64,
    /// Phone: a surface under the prior this far above that ground is an object (tree, car, roof
    /// edge); the phone is placed above the ground and the surface height is tried by more seeds.
    pub object_min_height_m: f64,
    /// Iterations beyond `iterations`, up to this many in all, while the pose still moves by more
    /// than `unconverged_translation_m` or `unconverged_rotation_deg`.
    pub max_iterations: u32,
    pub unconverged_translation_m: f64,
    pub unconverged_rotation_deg: f64,
    // Added in 0.3.3.
    /// When no track from the `fine_seeds` best seeds has support (`min_inliers`,
    /// `min_inlier_ratio`), up to this many next-best seeds are refined too (0 disables).
    pub fine_fallback_seeds: u32,
    /// A query whose longer side exceeds this (pixels) is localized at this size, its camera
    /// scaled with it (0: at its own size).
    pub max_query_side_px: u32,
    // Added in 0.3.4.
    /// A track that ends without support at the fine scale runs again with the query and the
    /// renders at this scale (relative to the working query size; 0 disables).
    pub weak_retry_scale: f64,
    // Added in 0.3.7.
    /// Factor on the reported covariance (variance units, > 0; default 16.0): the final
    /// refinement's covariance treats the matches as independent and is overconfident without it.
    pub covariance_scale: f64,
    // Added in 0.3.8.
    /// Not localized (`RL_NOT_LOCALIZED_NOT_CONVERGED`) when the best estimate came from its
    /// track's last iteration by a step above this (metres; default 1.0) or
    /// `max_final_step_deg` (default 5.0), with no render made at it.
    pub max_final_step_m: f64,
    pub max_final_step_deg: f64,
    // Added in 0.3.9.
    /// The final pose pools the inliers of the best track's renders made within
    /// `pool_within_m` (metres) and `pool_within_deg` of it; 0 in either keeps the best render's
    /// alone. Defaults: 0 / 0 for phones, 1.0 / 2.0 for UAVs.
    pub pool_within_m: f64,
    pub pool_within_deg: f64,
    // Added in 0.3.10.
    /// Standard deviation (degrees) of the prior rotation's tilt, used as a soft gravity prior
    /// by each iteration's and the final refinement; 0 turns it off. Defaults: 1.0 for phones,
    /// 0 for UAVs.
    pub gravity_sigma_deg: f64,
    // Added in 0.3.11.
    /// Not localized (`RL_NOT_LOCALIZED_NOT_CONFIRMED`) when the best estimate has fewer inliers
    /// than this and the render made at it found fewer than `min_inliers`; 0 turns it off, else
    /// ≥ `min_inliers` (default 60).
    pub confirm_below_inliers: u32,
}

fn matcher_id(m: MatcherKind) -> i32 {
    match m {
        MatcherKind::Mnn => RL_MATCHER_MNN,
        MatcherKind::LighterGlue => RL_MATCHER_LIGHTERGLUE,
    }
}

fn matcher_kind(id: i32) -> FfiResult<MatcherKind> {
    match id {
        RL_MATCHER_MNN => Ok(MatcherKind::Mnn),
        RL_MATCHER_LIGHTERGLUE => Ok(MatcherKind::LighterGlue),
        _ => err(RL_ERR_INVALID_ARGUMENT, format!("unknown matcher {id}")),
    }
}

fn refine_id(r: RefineMatcher) -> i32 {
    match r {
        RefineMatcher::Guided => RL_REFINE_GUIDED,
        RefineMatcher::Fine => RL_REFINE_FINE,
    }
}

fn refine_kind(id: i32) -> FfiResult<RefineMatcher> {
    match id {
        RL_REFINE_GUIDED => Ok(RefineMatcher::Guided),
        RL_REFINE_FINE => Ok(RefineMatcher::Fine),
        _ => err(RL_ERR_INVALID_ARGUMENT, format!("unknown refine_matcher {id}")),
    }
}

fn scoring_id(s: SeedScoring) -> i32 {
    match s {
        SeedScoring::Fundamental => RL_SEED_SCORING_FUNDAMENTAL,
        SeedScoring::Essential => RL_SEED_SCORING_ESSENTIAL,
        SeedScoring::Pnp => RL_SEED_SCORING_PNP,
    }
}

fn scoring_kind(id: i32) -> FfiResult<SeedScoring> {
    match id {
        RL_SEED_SCORING_FUNDAMENTAL => Ok(SeedScoring::Fundamental),
        RL_SEED_SCORING_ESSENTIAL => Ok(SeedScoring::Essential),
        RL_SEED_SCORING_PNP => Ok(SeedScoring::Pnp),
        _ => err(RL_ERR_INVALID_ARGUMENT, format!("unknown seed_scoring {id}")),
    }
}

fn config_from(c: &LocalizerConfig, profile: i32) -> rl_localizer_config {
    let (hfm, h) = match c.height {
        HeightMode::AboveSurface { height_m } => (1, height_m),
        HeightMode::KeepPrior => (0, 1.5),
    };
    rl_localizer_config {
        struct_size: std::mem::size_of::<rl_localizer_config>() as u32,
        profile,
        models_dir: std::ptr::null(),
        height_from_map: hfm,
        height_above_ground_m: h,
        num_seeds: c.seeds.count as u32,
        seed_radius_m: c.seeds.radius_m,
        seed_yaw_range_deg: c.seeds.yaw_range_deg,
        seed_pitch_range_deg: c.seeds.pitch_range_deg,
        iterations: c.iterations as u32,
        coarse_scale: c.coarse_scale,
        fine_scale: c.fine_scale,
        coarse_matcher: matcher_id(c.coarse_matcher),
        fine_matcher: matcher_id(c.fine_matcher),
        max_keypoints: c.max_keypoints as u32,
        pnp_threshold_px: c.pnp_threshold_px,
        min_inliers: c.min_inliers as u32,
        min_inlier_ratio: c.min_inlier_ratio,
        max_center_jump_m: c.max_center_jump_m,
        threads: c.threads as u32,
        rng_seed: c.rng_seed,
        max_image_pixels: c.max_image_pixels as u64,
        refine_matcher: refine_id(c.refine_matcher),
        seed_scoring: scoring_id(c.seed_scoring),
        fine_seeds: c.fine_seeds as u32,
        learned_max_keypoints: c.learned_max_keypoints as u32,
        guided_radius_frac: c.guided_radius_frac,
        guided_min_cosine: c.guided_min_cosine,
        brighten_below_mean: c.brighten_below_mean,
        brighten_to_mean: c.brighten_to_mean,
        two_view_threshold_px: c.two_view_threshold_px,
        ransac_max_iterations: c.ransac_max_iterations as u32,
        ransac_confidence: c.ransac_confidence,
        max_depth_jump_ratio: c.max_depth_jump_ratio,
        min_view_cos: c.min_view_cos,
        stop_translation_m: c.stop_translation_m,
        stop_rotation_deg: c.stop_rotation_deg,
        max_yaw_jump_deg: c.max_yaw_jump_deg,
        seed_height_range_m: c.seeds.height_range_m,
        fallback_seeds: c.fallback_seeds as u32,
        fallback_expand: c.fallback_expand,
        seed_stop_inliers: c.seed_stop_inliers as u32,
        denoise_dark_sigma_px: c.denoise_dark_sigma_px,
        ground_radius_m: c.ground_radius_m,
        object_min_height_m: c.object_min_height_m,
        max_iterations: c.max_iterations as u32,
        unconverged_translation_m: c.unconverged_translation_m,
        unconverged_rotation_deg: c.unconverged_rotation_deg,
        fine_fallback_seeds: c.fine_fallback_seeds as u32,
        max_query_side_px: u32::try_from(c.max_query_side_px).unwrap_or(u32::MAX),
        weak_retry_scale: c.weak_retry_scale,
        covariance_scale: c.covariance_scale,
        max_final_step_m: c.max_final_step_m,
        max_final_step_deg: c.max_final_step_deg,
        pool_within_m: c.pool_within_m,
        pool_within_deg: c.pool_within_deg,
        gravity_sigma_deg: c.gravity_sigma_deg,
        confirm_below_inliers: u32::try_from(c.confirm_below_inliers).unwrap_or(u32::MAX),
    }
}

/// Fills `*config` with the defaults of `profile` (`RL_PROFILE_PHONE` / `RL_PROFILE_UAV`).
/// `size` is `sizeof(rl_localizer_config)` as the caller knows it; only that many bytes are
/// written.
#[no_mangle]
pub unsafe extern "C" fn rl_localizer_config_default(config: *mut rl_localizer_config, size: usize, profile: i32) -> rl_status {
    guard(|| {
        if config.is_null() {
            return err(RL_ERR_NULL_POINTER, "config is NULL");
        }
        check_config_size(size)?;
        let c = match profile {
            RL_PROFILE_PHONE => LocalizerConfig::phone(),
            RL_PROFILE_UAV => LocalizerConfig::uav(),
            p => return err(RL_ERR_INVALID_ARGUMENT, format!("unknown profile {p}")),
        };
        let mut v = config_from(&c, profile);
        v.struct_size = size as u32;
        std::ptr::copy_nonoverlapping(&v as *const _ as *const u8, config as *mut u8, size);
        Ok(())
    })
}

/// A config size this library can read: 8 (size and profile only) up to ours, never cutting the
/// `models_dir` pointer in two.
fn check_config_size(size: usize) -> FfiResult<()> {
    let ours = std::mem::size_of::<rl_localizer_config>();
    let ptr_end = std::mem::offset_of!(rl_localizer_config, models_dir) + std::mem::size_of::<*const c_char>();
    if size < 8 || size > ours || (size > 8 && size < ptr_end) {
        return err(RL_ERR_VERSION_MISMATCH, format!("config struct_size {size}: this renderloc reads 8 or {ptr_end}..={ours}"));
    }
    Ok(())
}

/// Reads a caller's config: the known prefix of its `struct_size`, defaults for the rest.
unsafe fn read_config(p: *const rl_localizer_config) -> FfiResult<(LocalizerConfig, Option<String>)> {
    let size = arg(p as *const u32, "config")? as *const u32;
    let size = *size as usize;
    check_config_size(size)?;
    // The profile comes first so that missing fields take that profile's defaults.
    let profile = *(p as *const i32).add(1);
    let base = match profile {
        RL_PROFILE_PHONE => LocalizerConfig::phone(),
        RL_PROFILE_UAV => LocalizerConfig::uav(),
        x => return err(RL_ERR_INVALID_ARGUMENT, format!("unknown profile {x}")),
    };
    let mut full = config_from(&base, profile);
    std::ptr::copy_nonoverlapping(p as *const u8, &mut full as *mut _ as *mut u8, size);
    let c = &full;
    let mut cfg = base;
    cfg.height = if c.height_from_map != 0 { HeightMode::AboveSurface { height_m: c.height_above_ground_m } } else { HeightMode::KeepPrior };
    cfg.seeds.count = c.num_seeds as usize;
    cfg.seeds.radius_m = c.seed_radius_m;
    cfg.seeds.yaw_range_deg = c.seed_yaw_range_deg;
    cfg.seeds.pitch_range_deg = c.seed_pitch_range_deg;
    cfg.iterations = c.iterations as usize;
    cfg.coarse_scale = c.coarse_scale;
    cfg.fine_scale = c.fine_scale;
    cfg.coarse_matcher = matcher_kind(c.coarse_matcher)?;
    cfg.fine_matcher = matcher_kind(c.fine_matcher)?;
    cfg.max_keypoints = c.max_keypoints as usize;
    cfg.pnp_threshold_px = c.pnp_threshold_px;
    cfg.min_inliers = c.min_inliers as usize;
    cfg.min_inlier_ratio = c.min_inlier_ratio;
    cfg.max_center_jump_m = c.max_center_jump_m;
    cfg.threads = c.threads as usize;
    cfg.rng_seed = c.rng_seed;
    cfg.max_image_pixels = usize::try_from(c.max_image_pixels).unwrap_or(usize::MAX);
    cfg.refine_matcher = refine_kind(c.refine_matcher)?;
    cfg.seed_scoring = scoring_kind(c.seed_scoring)?;
    cfg.fine_seeds = c.fine_seeds as usize;
    cfg.learned_max_keypoints = c.learned_max_keypoints as usize;
    cfg.guided_radius_frac = c.guided_radius_frac;
    cfg.guided_min_cosine = c.guided_min_cosine;
    cfg.brighten_below_mean = c.brighten_below_mean;
    cfg.brighten_to_mean = c.brighten_to_mean;
    cfg.two_view_threshold_px = c.two_view_threshold_px;
    cfg.ransac_max_iterations = c.ransac_max_iterations as usize;
    cfg.ransac_confidence = c.ransac_confidence;
    cfg.max_depth_jump_ratio = c.max_depth_jump_ratio;
    cfg.min_view_cos = c.min_view_cos;
    cfg.stop_translation_m = c.stop_translation_m;
    cfg.stop_rotation_deg = c.stop_rotation_deg;
    cfg.max_yaw_jump_deg = c.max_yaw_jump_deg;
    cfg.seeds.height_range_m = c.seed_height_range_m;
    cfg.fallback_seeds = c.fallback_seeds as usize;
    cfg.fallback_expand = c.fallback_expand;
    cfg.seed_stop_inliers = c.seed_stop_inliers as usize;
    cfg.denoise_dark_sigma_px = c.denoise_dark_sigma_px;
    cfg.ground_radius_m = c.ground_radius_m;
    cfg.object_min_height_m = c.object_min_height_m;
    cfg.max_iterations = c.max_iterations as usize;
    cfg.unconverged_translation_m = c.unconverged_translation_m;
    cfg.unconverged_rotation_deg = c.unconverged_rotation_deg;
    cfg.fine_fallback_seeds = c.fine_fallback_seeds as usize;
    cfg.max_query_side_px = c.max_query_side_px as usize;
    cfg.weak_retry_scale = c.weak_retry_scale;
    cfg.covariance_scale = c.covariance_scale;
    cfg.max_final_step_m = c.max_final_step_m;
    cfg.max_final_step_deg = c.max_final_step_deg;
    cfg.pool_within_m = c.pool_within_m;
    cfg.pool_within_deg = c.pool_within_deg;
    cfg.gravity_sigma_deg = c.gravity_sigma_deg;
    cfg.confirm_below_inliers = c.confirm_below_inliers as usize;
    cfg.validate()?;
    let dir = if c.models_dir.is_null() { None } else { Some(arg_str(c.models_dir, "models_dir")?.to_string()) };
    Ok((cfg, dir))
}

/// A localizer: models loaded once; scratch buffers reused. Use from one thread at a time
/// (create one per thread); it may be moved between threads.
pub struct rl_localizer {
    pub(crate) inner: Localizer,
}

/// Creates a localizer (loads and optimises the models). `*out` is set only on success.
#[no_mangle]
pub unsafe extern "C" fn rl_localizer_new(config: *const rl_localizer_config, out: *mut *mut rl_localizer) -> rl_status {
    guard(|| {
        let (cfg, dir) = read_config(config)?;
        let out = arg_mut(out, "out")?;
        let dir = dir
            .map(std::path::PathBuf::from)
            .or_else(|| std::env::var_os("RENDERLOC_MODELS").map(std::path::PathBuf::from))
            .ok_or_else(|| FfiError { status: RL_ERR_MODEL, message: "no models_dir given and RENDERLOC_MODELS is not set".into() })?;
        #[cfg(feature = "learned")]
        {
            let loc = Localizer::from_models_dir(cfg, &dir)?;
            *out = Box::into_raw(Box::new(rl_localizer { inner: loc }));
            Ok(())
        }
        #[cfg(not(feature = "learned"))]
        {
            let _ = (cfg, dir, out);
            err(RL_ERR_UNSUPPORTED, "renderloc was built without learned matching")
        }
    })
}

/// Frees a localizer (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn rl_localizer_free(loc: *mut rl_localizer) {
    if !loc.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(loc))));
    }
}

/// Outcomes of `rl_result.outcome`.
pub const RL_LOCALIZED: i32 = 0;
pub const RL_NOT_LOCALIZED_NO_MATCHES: i32 = 1;
pub const RL_NOT_LOCALIZED_TOO_FEW_INLIERS: i32 = 2;
pub const RL_NOT_LOCALIZED_SEEDS_DISAGREE: i32 = 3;
pub const RL_NOT_LOCALIZED_POSE_JUMPED: i32 = 4;
/// The best estimate's last step was larger than `max_final_step_m` / `max_final_step_deg` and
/// no render confirmed it (added in 0.3.8).
pub const RL_NOT_LOCALIZED_NOT_CONVERGED: i32 = 5;
/// The best estimate had fewer than `confirm_below_inliers` inliers and the render made at it
/// found fewer than `min_inliers` (added in 0.3.11).
pub const RL_NOT_LOCALIZED_NOT_CONFIRMED: i32 = 6;

/// The result of `rl_localize`. Set `struct_size = sizeof(rl_result)` before the call.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_result {
    pub struct_size: u32,
    /// `RL_LOCALIZED` or an `RL_NOT_LOCALIZED_*` reason.
    pub outcome: i32,
    /// The pose when localized; the prior otherwise.
    pub pose: rl_pose,
    /// The prior actually used (after the height rule).
    pub prior: rl_pose,
    pub inliers: u32,
    pub inlier_ratio: f64,
    /// In [0, 1].
    pub confidence: f64,
    /// 1 when `covariance` holds the 6×6 covariance (row-major; rotation [rad²] then translation [m²];
    /// the final refinement's, times `covariance_scale`).
    pub has_covariance: i32,
    pub covariance: [f64; 36],
    pub time_total_ms: f64,
    pub time_render_ms: f64,
    pub time_extract_ms: f64,
    pub time_match_ms: f64,
    pub time_estimate_ms: f64,
}

/// Localizes `image` (its `camera` and a `prior`, world-to-camera in the map CRS) against `map`.
/// Returns `RL_OK` with `result->outcome` saying whether it was localized; an error status for
/// bad input (image size different from the camera, NaN prior, prior outside the map…).
#[no_mangle]
pub unsafe extern "C" fn rl_localize(
    loc: *mut rl_localizer,
    map: *const rl_map,
    image: *const rl_image,
    camera: *const rl_camera,
    prior: *const rl_pose,
    result: *mut rl_result,
) -> rl_status {
    guard(|| localize_into(loc, map, image, camera, prior, None, result))
}

/// The accuracy of a prior as location APIs report it (added in 0.3.13). Set
/// `struct_size = sizeof(rl_prior_accuracy)`.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_prior_accuracy {
    pub struct_size: u32,
    /// Horizontal accuracy, metres: the radius of 68 % confidence (Android
    /// `Location.getAccuracy()`, iOS `horizontalAccuracy`); 0 keeps the configured seed radius.
    pub horizontal_m: f64,
    /// Heading accuracy, degrees: one standard deviation (Android `getBearingAccuracyDegrees()`,
    /// iOS `headingAccuracy`); 0 keeps the configured yaw range.
    pub heading_deg: f64,
}

/// `rl_localize` with the seed search sized to the prior's `accuracy` (added in 0.3.13): the
/// seed radius becomes max(`seed_radius_m`, 1.25 × `horizontal_m`), the yaw half-range
/// max(`seed_yaw_range_deg`, 1.75 × `heading_deg`, at most 180°), the seed count grows with
/// both (at most 60, never fewer than configured), and the jump limits with them. The search
/// never narrows. `accuracy` NULL: the same as `rl_localize`. `RL_ERR_INVALID_ARGUMENT` for a
/// figure that is negative, not finite, or above 100 km / 360°; `result` is written only on success.
#[no_mangle]
pub unsafe extern "C" fn rl_localize_with_accuracy(
    loc: *mut rl_localizer,
    map: *const rl_map,
    image: *const rl_image,
    camera: *const rl_camera,
    prior: *const rl_pose,
    accuracy: *const rl_prior_accuracy,
    result: *mut rl_result,
) -> rl_status {
    guard(|| {
        let acc = if accuracy.is_null() {
            None
        } else {
            let a = arg(accuracy, "accuracy")?;
            let size = a.struct_size as usize;
            if size != std::mem::size_of::<rl_prior_accuracy>() {
                return err(
                    RL_ERR_VERSION_MISMATCH,
                    format!("rl_prior_accuracy.struct_size {size} != {}", std::mem::size_of::<rl_prior_accuracy>()),
                );
            }
            Some(PriorAccuracy { horizontal_m: a.horizontal_m, heading_deg: a.heading_deg })
        };
        localize_into(loc, map, image, camera, prior, acc.as_ref(), result)
    })
}

/// The body of `rl_localize` / `rl_localize_with_accuracy` (inside their `guard`).
unsafe fn localize_into(
    loc: *mut rl_localizer,
    map: *const rl_map,
    image: *const rl_image,
    camera: *const rl_camera,
    prior: *const rl_pose,
    accuracy: Option<&PriorAccuracy>,
    result: *mut rl_result,
) -> FfiResult<()> {
    let loc = &mut arg_mut(loc, "localizer")?.inner;
    let m = &arg(map, "map")?.inner;
    let img = arg(image, "image")?;
    let cam = arg(camera, "camera")?.to_camera()?;
    let prior = arg(prior, "prior")?.to_pose()?;
    let res = arg_mut(result, "result")?;
    let size = res.struct_size as usize;
    if size != std::mem::size_of::<rl_result>() {
        return err(RL_ERR_VERSION_MISMATCH, format!("rl_result.struct_size {size} != {}", std::mem::size_of::<rl_result>()));
    }
    let view = img.view()?;
    let r = match accuracy {
        Some(acc) => loc.localize_with_accuracy(m, &view, &cam, &prior, acc)?,
        None => loc.localize(m, &view, &cam, &prior)?,
    };
    let (outcome, pose) = match &r.outcome {
        Ok(p) => (RL_LOCALIZED, *p),
        Err(NotLocalized::NoMatches) => (RL_NOT_LOCALIZED_NO_MATCHES, r.prior),
        Err(NotLocalized::TooFewInliers { .. }) => (RL_NOT_LOCALIZED_TOO_FEW_INLIERS, r.prior),
        Err(NotLocalized::SeedsDisagree { .. }) => (RL_NOT_LOCALIZED_SEEDS_DISAGREE, r.prior),
        Err(NotLocalized::PoseJumped { .. }) => (RL_NOT_LOCALIZED_POSE_JUMPED, r.prior),
        Err(NotLocalized::NotConverged { .. }) => (RL_NOT_LOCALIZED_NOT_CONVERGED, r.prior),
        Err(NotLocalized::NotConfirmed { .. }) => (RL_NOT_LOCALIZED_NOT_CONFIRMED, r.prior),
    };
    let mut cov = [0.0; 36];
    if let Some(c) = &r.covariance {
        for i in 0..6 {
            for j in 0..6 {
                cov[i * 6 + j] = c[(i, j)];
            }
        }
    }
    *res = rl_result {
        struct_size: size as u32,
        outcome,
        pose: rl_pose::from_pose(&pose),
        prior: rl_pose::from_pose(&r.prior),
        inliers: r.inliers as u32,
        inlier_ratio: r.inlier_ratio,
        confidence: r.confidence,
        has_covariance: r.covariance.is_some() as i32,
        covariance: cov,
        time_total_ms: r.times.total_ms,
        time_render_ms: r.times.render_ms,
        time_extract_ms: r.times.extract_ms,
        time_match_ms: r.times.match_ms,
        time_estimate_ms: r.times.estimate_ms,
    };
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn defaults(profile: i32) -> rl_localizer_config {
        // SAFETY: an all-zero config is a valid bit pattern (the pointer is NULL).
        let mut c: rl_localizer_config = unsafe { std::mem::zeroed() };
        // SAFETY: a full-size struct.
        assert_eq!(unsafe { rl_localizer_config_default(&mut c, std::mem::size_of::<rl_localizer_config>(), profile) }, RL_OK);
        c
    }

    #[test]
    fn ffi_config_round_trips_every_field() {
        for (profile, want) in [(RL_PROFILE_PHONE, LocalizerConfig::phone()), (RL_PROFILE_UAV, LocalizerConfig::uav())] {
            let c = defaults(profile);
            // SAFETY: a complete struct from the default initialiser.
            let (got, dir) = unsafe { read_config(&c) }.map_err(|e| e.message).unwrap();
            assert_eq!(got, want);
            assert!(dir.is_none());
        }
        // Every field added in 0.2 reaches the Rust config.
        let mut c = defaults(RL_PROFILE_PHONE);
        c.refine_matcher = RL_REFINE_FINE;
        c.seed_scoring = RL_SEED_SCORING_ESSENTIAL;
        c.fine_seeds = 2;
        c.learned_max_keypoints = 256;
        c.guided_radius_frac = 0.03;
        c.guided_min_cosine = 0.6;
        c.brighten_below_mean = 0.2;
        c.brighten_to_mean = 0.45;
        c.two_view_threshold_px = 3.0;
        c.ransac_max_iterations = 500;
        c.ransac_confidence = 0.99;
        c.max_depth_jump_ratio = 0.05;
        c.min_view_cos = 0.2;
        c.stop_translation_m = 0.02;
        c.stop_rotation_deg = 0.1;
        c.max_yaw_jump_deg = 45.0;
        c.seed_height_range_m = 1.0;
        c.fallback_seeds = 5;
        c.fallback_expand = 2.0;
        c.seed_stop_inliers = 45;
        c.denoise_dark_sigma_px = 2.5;
        c.ground_radius_m = 3.0;
        c.object_min_height_m = 2.0;
        c.max_iterations = 8;
        c.unconverged_translation_m = 0.2;
        c.unconverged_rotation_deg = 1.5;
        c.fine_fallback_seeds = 4;
        c.max_query_side_px = 800;
        c.weak_retry_scale = 0.25;
        c.covariance_scale = 2.5;
        c.max_final_step_m = 0.3;
        c.max_final_step_deg = 3.0;
        c.pool_within_m = 0.5;
        c.pool_within_deg = 1.5;
        c.gravity_sigma_deg = 2.5;
        c.confirm_below_inliers = 50;
        // SAFETY: as above.
        let (g, _) = unsafe { read_config(&c) }.map_err(|e| e.message).unwrap();
        assert_eq!(g.refine_matcher, RefineMatcher::Fine);
        assert_eq!(g.seed_scoring, SeedScoring::Essential);
        assert_eq!((g.fine_seeds, g.learned_max_keypoints, g.ransac_max_iterations), (2, 256, 500));
        assert_eq!((g.guided_radius_frac, g.guided_min_cosine, g.brighten_below_mean, g.brighten_to_mean), (0.03, 0.6, 0.2, 0.45));
        assert_eq!((g.two_view_threshold_px, g.ransac_confidence, g.max_depth_jump_ratio, g.min_view_cos), (3.0, 0.99, 0.05, 0.2));
        assert_eq!((g.stop_translation_m, g.stop_rotation_deg, g.max_yaw_jump_deg, g.seeds.height_range_m), (0.02, 0.1, 45.0, 1.0));
        assert_eq!((g.fallback_seeds, g.fallback_expand, g.seed_stop_inliers, g.denoise_dark_sigma_px), (5, 2.0, 45, 2.5));
        assert_eq!((g.ground_radius_m, g.object_min_height_m, g.max_iterations), (3.0, 2.0, 8));
        assert_eq!((g.unconverged_translation_m, g.unconverged_rotation_deg, g.fine_fallback_seeds), (0.2, 1.5, 4));
        assert_eq!((g.max_query_side_px, g.weak_retry_scale, g.covariance_scale), (800, 0.25, 2.5));
        assert_eq!((g.max_final_step_m, g.max_final_step_deg), (0.3, 3.0));
        assert_eq!((g.pool_within_m, g.pool_within_deg, g.gravity_sigma_deg), (0.5, 1.5, 2.5));
        assert_eq!(g.confirm_below_inliers, 50);
    }

    #[test]
    fn ffi_config_of_the_older_size_gets_defaults_for_the_new_fields() {
        // A 0.1 caller's struct ends at `max_image_pixels`; the bytes after it are not its.
        let old = std::mem::offset_of!(rl_localizer_config, refine_matcher);
        let mut c = defaults(RL_PROFILE_UAV);
        c.struct_size = old as u32;
        c.num_seeds = 9;
        c.refine_matcher = 99; // beyond the caller's struct: must not be read
        c.guided_radius_frac = f64::NAN;
        // SAFETY: the struct is complete; the library reads only `old` bytes of it.
        let (g, _) = unsafe { read_config(&c) }.map_err(|e| e.message).unwrap();
        let mut want = LocalizerConfig::uav();
        want.seeds.count = 9;
        assert_eq!(g, want);
    }
}
