//! Sampson distance (Sampson 1982; Hartley & Zisserman §11.4.3): the first-order geometric
//! error of a correspondence `(x₀, x₁)` under the epipolar constraint `x̃₁ᵀ·F·x̃₀ = 0`:
//!
//! `d² = (x̃₁ᵀFx̃₀)² / ((Fx̃₀)₁² + (Fx̃₀)₂² + (Fᵀx̃₁)₁² + (Fᵀx̃₁)₂²)`,
//!
//! in the units of the coordinates (pixels for F on pixels, normalised units for E).

use nalgebra::{Matrix3, Vector2};

/// Squared Sampson distance of `(x0, x1)` under `f` (`x1ᵀ f x0 = 0`). Infinite when the
/// gradient vanishes (a point at an epipole).
#[inline(always)]
pub fn sampson_sq(f: &Matrix3<f64>, x0: &Vector2<f64>, x1: &Vector2<f64>) -> f64 {
    let fx0 = [
        f[(0, 0)] * x0.x + f[(0, 1)] * x0.y + f[(0, 2)],
        f[(1, 0)] * x0.x + f[(1, 1)] * x0.y + f[(1, 2)],
        f[(2, 0)] * x0.x + f[(2, 1)] * x0.y + f[(2, 2)],
    ];
    let ftx1_0 = f[(0, 0)] * x1.x + f[(1, 0)] * x1.y + f[(2, 0)];
    let ftx1_1 = f[(0, 1)] * x1.x + f[(1, 1)] * x1.y + f[(2, 1)];
    let e = x1.x * fx0[0] + x1.y * fx0[1] + fx0[2];
    let den = fx0[0] * fx0[0] + fx0[1] * fx0[1] + ftx1_0 * ftx1_0 + ftx1_1 * ftx1_1;
    if !(den > 0.0) {
        return f64::INFINITY;
    }
    e * e / den
}

/// The algebraic epipolar residual `x̃₁ᵀFx̃₀`.
#[inline]
pub fn epipolar_residual(f: &Matrix3<f64>, x0: &Vector2<f64>, x1: &Vector2<f64>) -> f64 {
    let a = nalgebra::Vector3::new(x0.x, x0.y, 1.0);
    let b = nalgebra::Vector3::new(x1.x, x1.y, 1.0);
    b.dot(&(f * a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sampson_of_a_pure_translation_is_the_distance_to_the_epipolar_line() {
        // F for a pure x-translation between identical pinhole cameras: epipolar lines are rows
        // (y₁ = y₀). A point offset by d in y in image 1: Sampson distance d/√2 (split over both).
        let f = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        let x0 = Vector2::new(3.0, 2.0);
        let x1 = Vector2::new(7.0, 2.0 + 0.8);
        let d2 = sampson_sq(&f, &x0, &x1);
        assert!((d2 - 0.8 * 0.8 / 2.0).abs() < 1e-12, "{d2}");
        assert!(epipolar_residual(&f, &x0, &Vector2::new(9.0, 2.0)).abs() < 1e-15);
    }
}
