//! Seven-point fundamental matrix (Hartley & Zisserman §11.1.2, after Sturm 1869).
//!
//! Seven equations `aᵢ·vec(F) = 0` (see [`super::fundamental_8pt::epipolar_row`]) leave a
//! two-dimensional null space spanned by `F₁, F₂`, so `F(α) = F₂ + α(F₁ − F₂)`; the rank-2
//! constraint `det F(α) = 0` is a cubic in `α` with one or three real roots, each a candidate F.
//!
//! Preconditions: seven correspondences in general position (coordinates should be normalised,
//! e.g. by Hartley's normalisation, for conditioning). Returns 0–3 candidates.

use nalgebra::Matrix3;
use nalgebra::Vector2;

use super::fundamental_8pt::epipolar_row;
use super::p3p_lambda_twist::solve_cubic_real;

/// Null space of a 7×9 matrix: forward elimination with partial pivoting to an upper
/// triangle in the first seven columns, then back substitution for the two free columns (half
/// the work of Gauss–Jordan; this runs once per RANSAC sample). The basis is the Gauss–Jordan one
/// (free entries (1, 0) and (0, 1)); when a pivot of the first seven columns is tiny the general
/// elimination takes over. `None` when the rank is below 7.
pub(crate) fn null_space_7x9(a: &mut [[f64; 9]; 7]) -> Option<([f64; 9], [f64; 9])> {
    // Plain comparisons, not `f64::max` (its NaN rules cost more than the rest of the loop), column
    // by column so that they vectorise; a NaN entry fails the finiteness checks of the caller's
    // candidates.
    let mut col_max = [0.0f64; 9];
    for row in a.iter() {
        for (m, v) in col_max.iter_mut().zip(row) {
            let v = v.abs();
            *m = if v > *m { v } else { *m };
        }
    }
    let mut scale = 0.0f64;
    for v in col_max {
        if v > scale {
            scale = v;
        }
    }
    if !(scale > 0.0) || !scale.is_finite() {
        return None;
    }
    // Row operations keep the null space, so the fallback may start from a partly reduced `a`.
    let u = a;
    // Fraction-free elimination (row ← p·row − m·pivot row, which keeps the null space): no
    // division on the chain from one pivot to the next, where a division per step was the
    // solver's longest dependency. The rows below the pivot share one scale, `cum`, so
    // partial pivoting compares them as before and the rank test scales with them.
    let mut cum = 1.0f64;
    for col in 0..7 {
        let (mut best, mut bv) = (col, u[col][col].abs());
        for r in col + 1..7 {
            if u[r][col].abs() > bv {
                best = r;
                bv = u[r][col].abs();
            }
        }
        if bv < 1e-12 * scale * cum || !bv.is_finite() {
            return general_null_space(u);
        }
        u.swap(col, best);
        let pivot = u[col];
        let p = pivot[col];
        for row in u[col + 1..].iter_mut() {
            let m = row[col];
            // All nine columns, a fixed width that vectorises: left of `col` the pivot row holds
            // only rounding residues of earlier steps, and those entries are never read again.
            for (x, q) in row.iter_mut().zip(&pivot) {
                *x = p * *x - m * q;
            }
        }
        cum *= bv;
    }
    // Reciprocal pivots, independent of each other, so that back substitution multiplies.
    let inv: [f64; 7] = std::array::from_fn(|k| 1.0 / u[k][k]);
    // Both free columns at once: (v₇, v₈) = (1, 0) and (0, 1).
    let (mut v, mut w) = ([0.0; 9], [0.0; 9]);
    v[7] = 1.0;
    w[8] = 1.0;
    for k in (0..7).rev() {
        let (mut s, mut t) = (u[k][7], u[k][8]);
        for j in k + 1..7 {
            s += u[k][j] * v[j];
            t += u[k][j] * w[j];
        }
        v[k] = -s * inv[k];
        w[k] = -t * inv[k];
    }
    Some((v, w))
}

fn general_null_space(a: &mut [[f64; 9]; 7]) -> Option<([f64; 9], [f64; 9])> {
    let mut out = [[0.0; 9]; 2];
    super::essential_5pt::null_space_rows(a, &mut out).then_some((out[0], out[1]))
}

/// det(A + γB) = det A + γ·tr(adj(A)B) + γ²·tr(adj(B)A) + γ³·det B, as (c3, c2, c1, c0).
pub(crate) fn det_pencil(a: &Matrix3<f64>, b: &Matrix3<f64>) -> (f64, f64, f64, f64) {
    let adj = super::p3p_lambda_twist::adjugate;
    (
        b.determinant(),
        (adj(b) * a).trace(),
        (adj(a) * b).trace(),
        a.determinant(),
    )
}

/// The solver's pencil `F(α) = F₂ + α·D` and the real roots of `det F(α) = 0` (the first `k`
/// of `roots`). A caller that maps every candidate through the same linear map (e.g. from
/// normalised to pixel coordinates) can map `F₂` and `D` once instead.
pub(crate) struct Pencil {
    pub f2: Matrix3<f64>,
    pub d: Matrix3<f64>,
    pub roots: [f64; 3],
    pub k: usize,
}

/// The pencil of seven correspondences; `None` when their equations have rank below 7.
pub(crate) fn pencil_7pt(x0: &[Vector2<f64>; 7], x1: &[Vector2<f64>; 7]) -> Option<Pencil> {
    let mut a = [[0.0; 9]; 7];
    for i in 0..7 {
        a[i] = epipolar_row(&x0[i], &x1[i]);
    }
    let (v1, v2) = null_space_7x9(&mut a)?;
    let f1 = Matrix3::from_row_slice(&v1);
    let f2 = Matrix3::from_row_slice(&v2);
    let d = f1 - f2;
    let (c3, c2, c1, c0) = det_pencil(&f2, &d);
    let mut roots = [0.0; 3];
    let k = solve_cubic_real(c3, c2, c1, c0, &mut roots);
    Some(Pencil { f2, d, roots, k })
}

/// The seven-point solver on (normalised) coordinates: appends up to 3 candidate F (unit
/// Frobenius norm, `x1ᵀ F x0 = 0`) and returns the count.
pub fn fundamental_7pt(
    x0: &[Vector2<f64>; 7],
    x1: &[Vector2<f64>; 7],
    out: &mut Vec<Matrix3<f64>>,
) -> usize {
    let Some(Pencil { f2, d, roots, k }) = pencil_7pt(x0, x1) else {
        return 0;
    };
    let start = out.len();
    for &al in roots.iter().take(k) {
        let f = f2 + d * al;
        let n = f.norm();
        if n > 0.0 && n.is_finite() {
            out.push(f / n);
        }
    }
    out.len() - start
}
