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
use nalgebra::{Matrix3, SMatrix, SVector, SymmetricEigen, Vector2};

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

/// `Σ wᵢ aᵢaᵢᵀ` (9×9) over the correspondences `idx` (weights optional, aligned with `idx`).
fn design_normal(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    w: Option<&[f64]>,
) -> SMatrix<f64, 9, 9> {
    // The whole square at a fixed width vectorises, where the triangle's ragged rows did not;
    // the upper triangle is the same sums in the same order, mirrored below.
    let mut acc = [[0.0f64; 9]; 9];
    for (k, &i) in idx.iter().enumerate() {
        let a = epipolar_row(&x0[i], &x1[i]);
        let wi = w.map_or(1.0, |w| w[k]);
        for (row, &ar) in acc.iter_mut().zip(&a) {
            let ar = ar * wi;
            for (x, &ac) in row.iter_mut().zip(&a) {
                *x += ar * ac;
            }
        }
    }
    SMatrix::<f64, 9, 9>::from_fn(|r, c| if r <= c { acc[r][c] } else { acc[c][r] })
}

fn to_f(v: &[f64]) -> Option<Matrix3<f64>> {
    let f = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
    f.iter().all(|x| x.is_finite()).then_some(f)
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
    let eig = SymmetricEigen::new(design_normal(x0, x1, idx, w));
    let k = eig.eigenvalues.imin();
    to_f(eig.eigenvectors.column(k).as_slice())
}

/// As [`eight_point_raw`], warm-started from `start` (normalised, e.g. the previous fit of an
/// iteratively reweighted loop): inverse iteration on `Σ wᵢaᵢaᵢᵀ + μI` (Cholesky, a few solves)
/// instead of a full 9×9 eigen-decomposition, which is what the local optimisation of RANSAC
/// spends most of its time on. Each solve shrinks the error by `(λ₁ + μ)/(λ₂ + μ)`; from a near
/// start three or four suffice. Falls back to the eigen-decomposition when the factorisation
/// fails or the iteration has not settled.
pub(crate) fn eight_point_warm(
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    idx: &[usize],
    w: Option<&[f64]>,
    start: &Matrix3<f64>,
) -> Option<Matrix3<f64>> {
    if idx.len() < 8 {
        return None;
    }
    let ata = design_normal(x0, x1, idx, w);
    let tr = ata.trace();
    if !(tr > 0.0 && tr.is_finite()) {
        return None;
    }
    let mut shifted = ata;
    for k in 0..9 {
        shifted[(k, k)] += 1e-12 * tr;
    }
    if let Some(ch) = shifted.cholesky() {
        let mut v = SVector::<f64, 9>::from_iterator(start.transpose().iter().copied());
        let n0 = v.norm();
        if n0 > 0.0 {
            v /= n0;
            for _ in 0..6 {
                let mut u = ch.solve(&v);
                let n = u.norm();
                if !(n > 0.0 && n.is_finite()) {
                    break;
                }
                u /= n;
                if u.dot(&v) < 0.0 {
                    u = -u;
                }
                let moved = (u - v).norm();
                v = u;
                if moved < 1e-9 {
                    return to_f(v.as_slice());
                }
            }
        }
    }
    let eig = SymmetricEigen::new(ata);
    let k = eig.eigenvalues.imin();
    to_f(eig.eigenvectors.column(k).as_slice())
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;

    #[test]
    fn warm_start_matches_the_eigen_solution() {
        let mut rng = SplitMix64::new(3);
        let f_true = Matrix3::new(0.1, -0.4, 0.3, 0.5, 0.05, -0.2, -0.3, 0.25, 0.1);
        let f_true = enforce_rank2(&f_true);
        let (mut x0, mut x1) = (Vec::new(), Vec::new());
        while x0.len() < 60 {
            // A point on its epipolar line in image 1, plus noise.
            let a = Vector2::new(rng.normal(), rng.normal());
            let l = f_true * nalgebra::Vector3::new(a.x, a.y, 1.0);
            if l.y.abs() < 1e-3 {
                continue;
            }
            let u = rng.normal();
            let b = Vector2::new(u, -(l.x * u + l.z) / l.y);
            x0.push(a + Vector2::new(rng.normal(), rng.normal()) * 1e-3);
            x1.push(b + Vector2::new(rng.normal(), rng.normal()) * 1e-3);
        }
        let idx: Vec<usize> = (0..60).collect();
        let w: Vec<f64> = (0..60).map(|i| 0.5 + (i % 3) as f64).collect();
        let exact = eight_point_raw(&x0, &x1, &idx, Some(&w)).unwrap();
        let exact = exact / exact.norm();
        // From a start 10 % off.
        let start = f_true + Matrix3::from_fn(|r, c| 0.03 * ((r * 3 + c) as f64).sin());
        let warm = eight_point_warm(&x0, &x1, &idx, Some(&w), &start).unwrap();
        let warm = warm / warm.norm();
        let d = (warm - exact).norm().min((warm + exact).norm());
        assert!(d < 1e-8, "{d}");
        // Too few correspondences.
        assert!(eight_point_warm(&x0, &x1, &idx[..7], None, &start).is_none());
    }
}
