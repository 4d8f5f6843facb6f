//! The localizer through the C ABI.

use super::*;
use crate::localize::{HeightMode, Localizer, LocalizerConfig, MatcherKind, NotLocalized};

/// Profiles of `rl_localizer_config.profile`.
pub const RL_PROFILE_PHONE: i32 = 0;
pub const RL_PROFILE_UAV: i32 = 1;

/// Matchers of `rl_localizer_config.fine_matcher` / `coarse_matcher`.
pub const RL_MATCHER_MNN: i32 = 0;
pub const RL_MATCHER_LIGHTERGLUE: i32 = 1;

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
    /// Render threads (0: all cores).
    pub threads: u32,
    pub rng_seed: u64,
    /// Largest query image accepted (width × height); bigger ones are `RL_ERR_RESOURCE_LIMIT`.
    pub max_image_pixels: u64,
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
    /// 1 when `covariance` holds the 6×6 covariance (row-major; rotation [rad²] then translation [m²]).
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
    guard(|| {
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
        let r = loc.localize(m, &view, &cam, &prior)?;
        let (outcome, pose) = match &r.outcome {
            Ok(p) => (RL_LOCALIZED, *p),
            Err(NotLocalized::NoMatches) => (RL_NOT_LOCALIZED_NO_MATCHES, r.prior),
            Err(NotLocalized::TooFewInliers { .. }) => (RL_NOT_LOCALIZED_TOO_FEW_INLIERS, r.prior),
            Err(NotLocalized::SeedsDisagree { .. }) => (RL_NOT_LOCALIZED_SEEDS_DISAGREE, r.prior),
            Err(NotLocalized::PoseJumped { .. }) => (RL_NOT_LOCALIZED_POSE_JUMPED, r.prior),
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
    })
}
