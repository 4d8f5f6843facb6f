//! (in progress)
use crate::camera::Camera;
use crate::error::{Error, Result};
use super::ransac::{RansacOptions, RansacStats};
use nalgebra::{Matrix3, Vector2};

/// Output of the two-view estimators.
#[derive(Clone, Debug, PartialEq)]
pub struct TwoViewResult {
    pub f: Matrix3<f64>,
    pub inliers: Vec<bool>,
    pub num_inliers: usize,
    pub stats: RansacStats,
}

pub fn estimate_fundamental(_x0: &[Vector2<f64>], _x1: &[Vector2<f64>], _o: &RansacOptions) -> Result<TwoViewResult> {
    Err(Error::Unsupported("todo".into()))
}
pub fn estimate_essential(_x0: &[Vector2<f64>], _x1: &[Vector2<f64>], _c0: &Camera, _c1: &Camera, _o: &RansacOptions) -> Result<TwoViewResult> {
    Err(Error::Unsupported("todo".into()))
}
