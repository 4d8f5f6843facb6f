//! Evaluation and datasets: recall at position/rotation thresholds, median errors, split by
//! name prefix; the Render2Loc / hloc dataset layout.

pub mod dataset;
pub mod recall;

pub use dataset::{Dataset, QueryItem};
pub use recall::{evaluate, format_table, EvalGroup, Threshold, DEFAULT_THRESHOLDS};
