//! What a localization returns: the outcome (a pose, or "not localized" with its reason), the
//! confidence, and per-seed / per-iteration diagnostics.

use crate::pose::Pose;
use nalgebra::Matrix6;

/// Why a query was not localized.
#[derive(Clone, Debug, PartialEq)]
pub enum NotLocalized {
    /// No seed produced usable matches (e.g. a textureless query).
    NoMatches,
    /// The best pose has fewer inliers than `min_inliers`, or too low an inlier ratio.
    TooFewInliers { inliers: usize, ratio: f64 },
    /// The two best seeds converged to clearly different poses with similar support.
    SeedsDisagree { distance_m: f64, angle_deg: f64 },
    /// The pose left the prior's plausible range.
    PoseJumped { distance_m: f64, yaw_deg: f64 },
    /// The best estimate came from a last iteration that moved it farther than
    /// `max_final_step_m` / `max_final_step_deg`, and no render at it confirmed it.
    NotConverged { step_m: f64, step_deg: f64 },
    /// The best estimate had fewer than `confirm_below_inliers` inliers and the render made at
    /// it found only `inliers_at_estimate` (below `min_inliers`).
    NotConfirmed { inliers: usize, inliers_at_estimate: usize },
}

impl std::fmt::Display for NotLocalized {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotLocalized::NoMatches => write!(f, "no matches"),
            NotLocalized::TooFewInliers { inliers, ratio } => {
                write!(f, "too few inliers ({inliers}, ratio {ratio:.2})")
            }
            NotLocalized::SeedsDisagree { distance_m, angle_deg } => {
                write!(f, "seeds disagree ({distance_m:.2} m, {angle_deg:.1} deg apart)")
            }
            NotLocalized::PoseJumped { distance_m, yaw_deg } => {
                write!(f, "pose jumped out of the prior's range ({distance_m:.1} m, yaw {yaw_deg:.0} deg)")
            }
            NotLocalized::NotConverged { step_m, step_deg } => {
                write!(f, "not converged (last step {step_m:.2} m, {step_deg:.1} deg)")
            }
            NotLocalized::NotConfirmed { inliers, inliers_at_estimate } => {
                write!(f, "not confirmed ({inliers} inliers, {inliers_at_estimate} in the render at the estimate)")
            }
        }
    }
}

/// Per-seed diagnostics (coarse scoring).
#[derive(Clone, Debug, Default)]
pub struct SeedDiag {
    pub pose: Pose,
    pub keypoints: usize,
    pub matches: usize,
    pub inliers: usize,
    pub time_ms: f64,
    /// This seed's time per stage (`total_ms` = `time_ms`).
    pub times: StageTimes,
}

/// Per-iteration diagnostics (fine refinement).
#[derive(Clone, Debug, Default)]
pub struct IterDiag {
    pub from_seed: usize,
    /// The pose this iteration rendered at.
    pub pose: Pose,
    pub matches: usize,
    pub lifted: usize,
    pub inliers: usize,
    pub delta_m: f64,
    pub delta_deg: f64,
    pub time_ms: f64,
    /// This iteration's time per stage (`total_ms` = `time_ms`).
    pub times: StageTimes,
    /// The matcher this iteration used: `mnn`, `lighterglue` or `guided`.
    pub matcher: &'static str,
    /// The learned matcher ran a second time on all keypoints (its capped result was weak).
    pub learned_retry: bool,
    /// The render scale of this iteration (relative to the working query size): `fine_scale`,
    /// or `weak_retry_scale` on a track that found no support at the fine scale.
    pub scale: f64,
}

/// Wall time per stage, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    pub prior_ms: f64,
    pub render_ms: f64,
    pub extract_ms: f64,
    pub match_ms: f64,
    pub estimate_ms: f64,
    pub total_ms: f64,
}

impl StageTimes {
    /// Adds another span's stage times (not `prior_ms` / `total_ms`, which are query-wide).
    pub fn add_stages(&mut self, o: &StageTimes) {
        self.render_ms += o.render_ms;
        self.extract_ms += o.extract_ms;
        self.match_ms += o.match_ms;
        self.estimate_ms += o.estimate_ms;
    }
}

/// The outcome of one localization.
#[derive(Clone, Debug)]
pub struct LocalizeResult {
    /// `Ok(pose)` when localized, else the reason.
    pub outcome: std::result::Result<Pose, NotLocalized>,
    /// The prior actually used (after the height rule).
    pub prior: Pose,
    /// The best pose found even when not localized (for diagnostics only; never use it as a result).
    pub best_guess: Option<Pose>,
    pub inliers: usize,
    pub inlier_ratio: f64,
    /// The PnP inliers of the iteration rendered at the best estimate (the evidence that
    /// confirms it, `LocalizerConfig::confirm_below_inliers`); `None` when no render was made
    /// at it (it came from its track's last iteration).
    pub inliers_at_estimate: Option<usize>,
    /// In [0, 1]: grows with inliers and inlier ratio (documented heuristic, see `confidence`).
    pub confidence: f64,
    /// Covariance of the final refinement (rotation [rad²] then translation [m²]), if computed,
    /// times `LocalizerConfig::covariance_scale` (default 16: the refinement alone is
    /// overconfident, see that field).
    pub covariance: Option<Matrix6<f64>>,
    /// Query pixels (COLMAP convention, full query resolution) of the final inliers.
    pub inlier_points_px: Vec<[f64; 2]>,
    pub seeds: Vec<SeedDiag>,
    pub iterations: Vec<IterDiag>,
    /// The gamma a dark query was brightened with before matching (`None`: used as is).
    pub query_gamma: Option<f64>,
    pub times: StageTimes,
}

impl LocalizeResult {
    /// The pose if localized.
    pub fn pose(&self) -> Option<&Pose> {
        self.outcome.as_ref().ok()
    }
}

/// Confidence heuristic: `(1 − e^{−inliers/40}) · min(1, ratio / 0.4)`. 100 inliers at a 40 %
/// ratio gives 0.92; 30 inliers at 20 % gives 0.26.
pub fn confidence(inliers: usize, ratio: f64) -> f64 {
    let a = 1.0 - (-(inliers as f64) / 40.0).exp();
    let b = (ratio / 0.4).clamp(0.0, 1.0);
    (a * b).clamp(0.0, 1.0)
}
