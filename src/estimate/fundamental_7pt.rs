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

/// Null space of a 7×9 matrix by Gauss–Jordan elimination with partial pivoting: the two null
/// vectors, or `None` when the rank is below 7.
pub(crate) fn null_space_7x9(a: &mut [[f64; 9]; 7]) -> Option<([f64; 9], [f64; 9])> {
    let mut pivot_col = [usize::MAX; 7];
    let mut row = 0;
    let scale = a
        .iter()
        .flat_map(|r| r.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale > 0.0) || !scale.is_finite() {
        return None;
    }
    let mut free = [0usize; 2];
    let mut nfree = 0;
    for col in 0..9 {
        if row == 7 {
            if nfree < 2 {
                free[nfree] = col;
            }
            nfree += 1;
            continue;
        }
        let (mut best, mut bv) = (row, a[row][col].abs());
        for r in row + 1..7 {
            if a[r][col].abs() > bv {
                best = r;
                bv = a[r][col].abs();
            }
        }
        if bv < 1e-12 * scale {
            if nfree < 2 {
                free[nfree] = col;
            }
            nfree += 1;
            continue;
        }
        a.swap(row, best);
        let p = a[row][col];
        for c in 0..9 {
            a[row][c] /= p;
        }
        for r in 0..7 {
            if r != row {
                let f = a[r][col];
                if f != 0.0 {
                    for c in 0..9 {
                        a[r][c] -= f * a[row][c];
                    }
                }
            }
        }
        pivot_col[row] = col;
        row += 1;
    }
    if nfree != 2 || row != 7 {
        return None;
    }
    let mut v = [[0.0; 9]; 2];
    for k in 0..2 {
        v[k][free[k]] = 1.0;
        for r in 0..7 {
            v[k][pivot_col[r]] = -a[r][free[k]];
        }
    }
    Some((v[0], v[1]))
}

/// det(A + γB) = det A + γ·tr(adj(A)B) + γ²·tr(adj(B)A) + γ³·det B, as (c3, c2, c1, c0).
pub(crate) fn det_pencil(a: &Matrix3<f64>, b: &Matrix3<f64>) -> (f64, f64, f64, f64) {
    let adj = |m: &Matrix3<f64>| -> Matrix3<f64> {
        let c = |r0: usize, r1: usize, c0: usize, c1: usize| {
            m[(r0, c0)] * m[(r1, c1)] - m[(r0, c1)] * m[(r1, c0)]
        };
        Matrix3::new(
            c(1, 2, 1, 2),
            -c(0, 2, 1, 2),
            c(0, 1, 1, 2),
            -c(1, 2, 0, 2),
            c(0, 2, 0, 2),
            -c(0, 1, 0, 2),
            c(1, 2, 0, 1),
            -c(0, 2, 0, 1),
            c(0, 1, 0, 1),
        )
    };
    (
        b.determinant(),
        (adj(b) * a).trace(),
        (adj(a) * b).trace(),
        a.determinant(),
    )
}

/// The seven-point solver on (normalised) coordinates: appends up to 3 candidate F (unit
/// Frobenius norm, `x1ᵀ F x0 = 0`) and returns the count.
pub fn fundamental_7pt(
    x0: &[Vector2<f64>; 7],
    x1: &[Vector2<f64>; 7],
    out: &mut Vec<Matrix3<f64>>,
) -> usize {
    let mut a = [[0.0; 9]; 7];
    for i in 0..7 {
        a[i] = epipolar_row(&x0[i], &x1[i]);
    }
    let Some((v1, v2)) = null_space_7x9(&mut a) else {
        return 0;
    };
    let f1 = Matrix3::from_row_slice(&v1);
    let f2 = Matrix3::from_row_slice(&v2);
    let d = f1 - f2;
    let (c3, c2, c1, c0) = det_pencil(&f2, &d);
    let mut roots = [0.0; 3];
    let k = solve_cubic_real(c3, c2, c1, c0, &mut roots);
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
