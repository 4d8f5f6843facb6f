//! The localization pipeline: seeds around a noisy prior, render-and-compare, PnP in
//! LO-RANSAC, iterated; with a confidence and an explicit "not localized" outcome.

pub mod accuracy;
pub mod config;
pub mod ground;
pub mod imageops;
pub mod lift;
pub mod pipeline;
pub mod result;
pub mod seeds;
pub mod sensor_prior;

pub use accuracy::PriorAccuracy;
pub use config::{HeightMode, LocalizerConfig, MatcherKind, RefineMatcher, SeedConfig, SeedScoring};
pub use pipeline::Localizer;
pub use sensor_prior::{map_crs, prior_from_sensors};
pub use result::{IterDiag, LocalizeResult, NotLocalized, SeedDiag, StageTimes};
