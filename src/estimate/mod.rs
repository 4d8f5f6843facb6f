//! Robust estimation: the RANSAC driver, minimal and non-minimal solvers, pose refinement and
//! the public estimators for absolute pose (PnP) and two-view geometry (F, E).
//!
//! Layout (one paper-named solver per file): [`ransac`] (driver, traits, options, stats),
//! [`sampler`] (uniform, PROSAC, the seeded RNG), [`p3p_lambda_twist`], [`dlt`] (non-minimal PnP),
//! [`up2p`] (upright 2-point pose), [`refine`] (robust LM with covariance), `reprojection_score` (the PnP estimators' scoring kernel), [`gravity_prior`] (a
//! soft tilt prior for it),
//! [`fundamental_7pt`], [`fundamental_8pt`], [`essential_5pt`], [`sampson`], and the entry points
//! in [`absolute_pose`], [`upright_pose`] (gravity known) and [`two_view`].

pub mod absolute_pose;
pub(crate) mod centring;
pub mod dlt;
pub mod essential_5pt;
pub mod fundamental_7pt;
pub mod fundamental_8pt;
pub mod gravity_prior;
pub mod p3p_lambda_twist;
pub mod ransac;
pub mod refine;
pub(crate) mod reprojection_score;
pub(crate) mod refine_relative;
pub mod sampler;
pub mod sampson;
pub mod two_view;
pub mod up2p;
pub mod upright_pose;

pub use absolute_pose::{
    estimate_absolute_pose, estimate_absolute_pose_scored, AbsolutePoseOptions, AbsolutePoseResult,
};
pub use ransac::{RansacOptions, RansacStats};
pub use gravity_prior::GravityPrior;
pub use refine::{refine_pose, refine_pose_with_gravity, LossKind, RefineOptions, RefineResult};
pub use two_view::{estimate_essential, estimate_fundamental, TwoViewResult};
pub use upright_pose::{estimate_upright_pose, UprightPoseOptions};

use crate::error::Result;

/// Whether the vectorised scoring kernels (two-view and reprojection) may take their AVX2 path.
#[cfg(target_arch = "x86_64")]
pub(crate) fn avx2_detected() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}
#[cfg(not(target_arch = "x86_64"))]
pub(crate) fn avx2_detected() -> bool {
    false
}
use crate::pose::Pose;
use nalgebra::{Matrix3, Vector3};

/// A world-to-camera pose as a rotation matrix and translation (`x_cam = R·X + t`): the form the
/// solvers and the hot RANSAC loop work in (no quaternion conversions per residual).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRt {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl PoseRt {
    /// From a [`Pose`].
    pub fn from_pose(p: &Pose) -> Self {
        PoseRt {
            r: p.rotation(),
            t: p.t,
        }
    }
    /// To a [`Pose`] (the rotation is re-orthonormalised).
    pub fn to_pose(&self) -> Result<Pose> {
        Pose::from_rt(&self.r, &self.t)
    }
}
