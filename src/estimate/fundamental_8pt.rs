//! Normalised eight-point algorithm (Longuet-Higgins 1981; Hartley, "In Defense of the
//! Eight-Point Algorithm", PAMI 1997), with optional per-correspondence weights.
//!
//! Each correspondence gives one linear equation `aᵢ·vec(F) = 0` with
//! `aᵢ = [u₁u₀, u₁v₀, u₁, v₁u₀, v₁v₀, v₁, u₀, v₀, 1]` (row-major F, `x̃₁ᵀFx̃₀ = 0`). After Hartley
//! normalisation of each image (centroid to the origin, mean distance √2), `vec(F)` is the
//! eigenvector of the smallest eigenvalue of `Σ wᵢ aᵢaᵢᵀ` (9×9, no n×9 matrix is formed); the rank
//! is then forced to 2 by zeroing the smallest singular value, and F is de-normalised.
//!
//! Preconditions: at least 8 correspondences in general position (not all on a plane seen by
//! both cameras, which makes F ambiguous).

use crate::error::{Error, Result};
use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector2};

/// A similarity `x ↦ s·(x − c)` as a 3×3 matrix on homogeneous coordinates.
pub fn hartley_normalisation(pts: &[Vector2<f64>]) -> Matrix3<f64> {
    let n = pts.len().max(1) as f64;
    let c = pts.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mean_d = pts.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    let s = if mean_d > 1e-300 {
        std::f64::consts::SQRT_2 / mean_d
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * c.x, 0.0, s, -s * c.y, 0.0, 0.0, 1.0)
}

/// Applies a normalisation from [`hartley_normalisation`].
#[inline]
pub fn apply(t: &Matrix3<f64>, p: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(t[(0, 0)] * p.x + t[(0, 2)], t[(1, 1)] * p.y + t[(1, 2)])
}

/// The epipolar equation row of one correspondence.
#[inline]
pub fn epipolar_row(x0: &Vector2<f64>, x1: &Vector2<f64>) -> [f64; 9] {
    [
        x1.x * x0.x,
        x1.x * x0.y,
        x1.x,
        x1.y * x0.x,
        x1.y * x0.y,
        x1.y,
        x0.x,
        x0.y,
        1.0,
    ]
}

/// Forces rank 2 (smallest singular value to zero).
pub fn enforce_rank2(f: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = f.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return *f;
    };
    let mut s = svd.singular_values;
    // nalgebra sorts singular values in descending order.
    s[2] = 0.0;
    u * Matrix3::from_diagonal(&s) * vt
}

/// Least-squares F on already-normalised coordinates (weights optional); rank not enforced.
pub(crate) fn eight_point_raw(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    w: Option<&[f64]>,
) -> Option<Matrix3<f64>> {
    if idx.len() < 8 {
        return None;
    }
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (k, &i) in idx.iter().enumerate() {
        let a = epipolar_row(&x0[i], &x1[i]);
        let wi = w.map_or(1.0, |w| w[k]);
        for r in 0..9 {
            let ar = a[r] * wi;
            for c in r..9 {
                ata[(r, c)] += ar * a[c];
            }
        }
    }
    for r in 0..9 {
        for c in 0..r {
            ata[(r, c)] = ata[(c, r)];
        }
    }
    let eig = SymmetricEigen::new(ata);
    let k = eig.eigenvalues.imin();
    let v = eig.eigenvectors.column(k);
    let f = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
    if f.iter().all(|x| x.is_finite()) {
        Some(f)
    } else {
        None
    }
}

/// Normalised 8-point fundamental matrix (`x1ᵀ F x0 = 0`, pixels), scaled to unit Frobenius
/// norm. Errors on mismatched lengths, fewer than 8 points, non-finite values or a degenerate
/// configuration.
pub fn fundamental_8pt(x0: &[Vector2<f64>], x1: &[Vector2<f64>]) -> Result<Matrix3<f64>> {
    if x0.len() != x1.len() {
        return Err(Error::invalid(format!(
            "{} points in image 0 but {} in image 1",
            x0.len(),
            x1.len()
        )));
    }
    if x0.len() < 8 {
        return Err(Error::Degenerate(format!(
            "8-point algorithm needs 8 correspondences, got {}",
            x0.len()
        )));
    }
    for (i, (a, b)) in x0.iter().zip(x1).enumerate() {
        if !(a.iter().chain(b.iter()).all(|v| v.is_finite())) {
            return Err(Error::invalid(format!("correspondence #{i} is not finite")));
        }
    }
    let t0 = hartley_normalisation(x0);
    let t1 = hartley_normalisation(x1);
    let n0: Vec<Vector2<f64>> = x0.iter().map(|p| apply(&t0, p)).collect();
    let n1: Vec<Vector2<f64>> = x1.iter().map(|p| apply(&t1, p)).collect();
    let idx: Vec<usize> = (0..x0.len()).collect();
    let fn_ = eight_point_raw(&n0, &n1, &idx, None)
        .ok_or_else(|| Error::Numerical("8-point eigen-solve failed".into()))?;
    // The null space must be one-dimensional: check the conditioning of the design matrix.
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..n0.len() {
        let a = SMatrix::<f64, 9, 1>::from_row_slice(&epipolar_row(&n0[i], &n1[i]));
        ata += a * a.transpose();
    }
    let mut ev: Vec<f64> = SymmetricEigen::new(ata)
        .eigenvalues
        .iter()
        .copied()
        .collect();
    ev.sort_by(|a, b| a.total_cmp(b));
    if ev[1] < 1e-10 * ev[8] {
        return Err(Error::Degenerate(
            "8-point: the correspondences do not determine F (null space of dimension ≥ 2)".into(),
        ));
    }
    let f = t1.transpose() * enforce_rank2(&fn_) * t0;
    let n = f.norm();
    if !(n > 0.0) || !f.iter().all(|v| v.is_finite()) {
        return Err(Error::Numerical("8-point: F is zero or not finite".into()));
    }
    Ok(f / n)
}
