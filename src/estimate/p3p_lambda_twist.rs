//! P3P by Lambda Twist (Persson & Nordberg, "Lambda Twist: An Accurate Fast Robust Perspective
//! Three Point (P3P) Solver", ECCV 2018).
//!
//! Unknowns: the depths `Λ = (λ₁, λ₂, λ₃)` of three world points `xᵢ` along unit bearings `yᵢ`.
//! The law of cosines gives, for each pair, `ΛᵀMᵢⱼΛ = aᵢⱼ` with `aᵢⱼ = |xᵢ − xⱼ|²` and
//! `Mᵢⱼ` the quadratic form `λᵢ² + λⱼ² − 2(yᵢ·yⱼ)λᵢλⱼ`. Eliminating the right-hand sides gives two
//! homogeneous conics `D₁ = a₂₃M₁₂ − a₁₂M₂₃`, `D₂ = a₂₃M₁₃ − a₁₃M₂₃` (ΛᵀD₁Λ = ΛᵀD₂Λ = 0). A real root
//! `γ` of the cubic `det(D₁ + γD₂) = 0` makes `D₀ = D₁ + γD₂` a degenerate conic, i.e. a pair of
//! planes `pᵀΛ = 0` (from its two non-zero eigenvalues of opposite sign). On each plane one depth
//! is linear in the other two, and one remaining conic gives a quadratic in their ratio `τ`. The
//! depths are polished by Gauss–Newton on the three original equations, and the pose follows
//! from `R·[x₁−x₂, x₁−x₃, (x₁−x₂)×(x₁−x₃)] = [λ₁y₁−λ₂y₂, λ₁y₁−λ₃y₃, ×]`, `t = λ₁y₁ − R·x₁`.
//!
//! Preconditions: unit (or non-zero) bearings, three non-collinear world points. Returns up to 4
//! poses with every depth positive; none for degenerate input.

use super::PoseRt;
use nalgebra::{Matrix3, Vector3};

/// Real roots of `c3·x³ + c2·x² + c1·x + c0`, Newton-polished; returns the count.
pub(crate) fn solve_cubic_real(c3: f64, c2: f64, c1: f64, c0: f64, roots: &mut [f64; 3]) -> usize {
    let (k, monic) = cubic_roots_unpolished(c3, c2, c1, c0, roots);
    if let Some(m) = monic {
        for r in roots.iter_mut().take(k) {
            *r = polish_cubic_root(*r, m);
        }
    }
    k
}

/// [`solve_cubic_real`] without the Newton polish, with the monic coefficients `(a, b, c)` of
/// `x³ + a·x² + b·x + c` to polish each root by ([`polish_cubic_root`]); `None` where the cubic
/// degenerated to a quadratic, whose roots are final. Lambda Twist needs one root, mostly the
/// first: polishing only the roots it uses saves two thirds of the steps.
pub(crate) fn cubic_roots_unpolished(
    c3: f64,
    c2: f64,
    c1: f64,
    c0: f64,
    roots: &mut [f64; 3],
) -> (usize, Option<(f64, f64, f64)>) {
    let scale = c3.abs().max(c2.abs()).max(c1.abs()).max(c0.abs());
    if !(scale > 0.0) || !scale.is_finite() {
        return (0, None);
    }
    if c3.abs() < 1e-12 * scale {
        // Quadratic (or lower).
        let mut r = [0.0; 2];
        let k = solve_quadratic_real(c2, c1, c0, &mut r);
        roots[..k].copy_from_slice(&r[..k]);
        return (k, None);
    }
    let (a, b, c) = (c2 / c3, c1 / c3, c0 / c3);
    // Depressed cubic t³ + p t + q with x = t − a/3.
    let p = b - a * a / 3.0;
    let q = 2.0 * a * a * a / 27.0 - a * b / 3.0 + c;
    let disc = q * q / 4.0 + p * p * p / 27.0;
    let k;
    if disc > 0.0 {
        let sq = disc.sqrt();
        let u = (-q / 2.0 + sq).cbrt();
        let v = (-q / 2.0 - sq).cbrt();
        roots[0] = u + v - a / 3.0;
        k = 1;
    } else {
        let r = (-p / 3.0).max(0.0).sqrt();
        let cos_arg = if r > 0.0 {
            (-q / (2.0 * r * r * r)).clamp(-1.0, 1.0)
        } else {
            0.0
        };
        // cos(θ + 2πi/3) for θ = φ/3 ∈ [0, π/3] from cos θ and sin θ ≥ 0: one cosine, not three
        // (the Newton steps below polish all three roots alike).
        let ct = (cos_arg.acos() / 3.0).cos();
        let st = (1.0 - ct * ct).max(0.0).sqrt();
        let h = 0.5 * 3f64.sqrt();
        let cs = [ct, -0.5 * ct - h * st, -0.5 * ct + h * st];
        for (root, c) in roots.iter_mut().zip(cs) {
            *root = 2.0 * r * c - a / 3.0;
        }
        k = 3;
    }
    (k, Some((a, b, c)))
}

/// Three Newton steps on the monic cubic `(a, b, c)` from `r`.
#[inline]
pub(crate) fn polish_cubic_root(mut r: f64, (a, b, c): (f64, f64, f64)) -> f64 {
    for _ in 0..3 {
        let f = ((r + a) * r + b) * r + c;
        let df = (3.0 * r + 2.0 * a) * r + b;
        if df.abs() > 1e-300 {
            r -= f / df;
        }
    }
    r
}

/// Real roots of `a·x² + b·x + c` (numerically stable form); returns the count.
pub(crate) fn solve_quadratic_real(a: f64, b: f64, c: f64, roots: &mut [f64; 2]) -> usize {
    if a.abs() < 1e-300 {
        if b.abs() < 1e-300 {
            return 0;
        }
        roots[0] = -c / b;
        return 1;
    }
    let d = b * b - 4.0 * a * c;
    if d < 0.0 {
        return 0;
    }
    let sq = d.sqrt();
    let q = -0.5 * (b + b.signum() * sq);
    if q.abs() < 1e-300 {
        roots[0] = 0.0;
        roots[1] = 0.0;
        return 2;
    }
    roots[0] = q / a;
    roots[1] = c / q;
    2
}

/// The adjugate (transposed cofactor matrix) of a 3×3 matrix.
pub(crate) fn adjugate(m: &Matrix3<f64>) -> Matrix3<f64> {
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
}

/// Eigenvector of symmetric `m` for the simple eigenvalue `s` (cross product of two rows of
/// `m − sI`, the pair with the largest cross product).
fn eigvec_for(m: &Matrix3<f64>, s: f64) -> Vector3<f64> {
    let mut a = *m;
    for d in 0..3 {
        a[(d, d)] -= s;
    }
    let r0 = Vector3::new(a[(0, 0)], a[(0, 1)], a[(0, 2)]);
    let r1 = Vector3::new(a[(1, 0)], a[(1, 1)], a[(1, 2)]);
    let r2 = Vector3::new(a[(2, 0)], a[(2, 1)], a[(2, 2)]);
    let c = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let mut best = c[0];
    for v in &c[1..] {
        if v.norm_squared() > best.norm_squared() {
            best = *v;
        }
    }
    let n = best.norm();
    if n > 0.0 {
        best / n
    } else {
        best
    }
}

/// The quadratic form of the pair (i, j): `λᵢ² + λⱼ² − 2cλᵢλⱼ`.
fn pair_form(i: usize, j: usize, c: f64) -> Matrix3<f64> {
    let mut m = Matrix3::zeros();
    m[(i, i)] = 1.0;
    m[(j, j)] = 1.0;
    m[(i, j)] = -c;
    m[(j, i)] = -c;
    m
}

/// Gauss–Newton on the three law-of-cosines equations.
fn refine_depths(l: &mut Vector3<f64>, a: &[f64; 3], c: &[f64; 3]) {
    // Pairs: 0 = (0,1), 1 = (0,2), 2 = (1,2).
    for _ in 0..5 {
        let (l0, l1, l2) = (l[0], l[1], l[2]);
        let f = Vector3::new(
            l0 * l0 + l1 * l1 - 2.0 * c[0] * l0 * l1 - a[0],
            l0 * l0 + l2 * l2 - 2.0 * c[1] * l0 * l2 - a[1],
            l1 * l1 + l2 * l2 - 2.0 * c[2] * l1 * l2 - a[2],
        );
        if f.amax() < 1e-15 * (a[0] + a[1] + a[2]) {
            break;
        }
        let j = Matrix3::new(
            2.0 * (l0 - c[0] * l1),
            2.0 * (l1 - c[0] * l0),
            0.0,
            2.0 * (l0 - c[1] * l2),
            0.0,
            2.0 * (l2 - c[1] * l0),
            0.0,
            2.0 * (l1 - c[2] * l2),
            2.0 * (l2 - c[2] * l1),
        );
        match j.try_inverse() {
            Some(ji) => {
                let d = ji * f;
                *l -= d;
            }
            None => break,
        }
    }
}

/// Lambda Twist P3P: poses `x_cam = R·x + t` with `λᵢyᵢ = R·xᵢ + t`. Appends up to 4 solutions
/// to `out` and returns how many.
pub fn p3p_lambda_twist(
    y: &[Vector3<f64>; 3],
    x: &[Vector3<f64>; 3],
    out: &mut Vec<PoseRt>,
) -> usize {
    let start = out.len();
    let yn = [y[0].normalize(), y[1].normalize(), y[2].normalize()];
    let d12 = x[0] - x[1];
    let d13 = x[0] - x[2];
    let d23 = x[1] - x[2];
    let n = d12.cross(&d13);
    let a = [d12.norm_squared(), d13.norm_squared(), d23.norm_squared()];
    let amax = a[0].max(a[1]).max(a[2]);
    if !(n.norm_squared() > 1e-20 * amax * amax)
        || !yn.iter().all(|v| v.iter().all(|c| c.is_finite()))
    {
        return 0;
    }
    let xm = Matrix3::from_columns(&[d12, d13, n]);
    let Some(xinv) = xm.try_inverse() else {
        return 0;
    };
    let c = [yn[0].dot(&yn[1]), yn[0].dot(&yn[2]), yn[1].dot(&yn[2])];
    let m12 = pair_form(0, 1, c[0]);
    let m13 = pair_form(0, 2, c[1]);
    let m23 = pair_form(1, 2, c[2]);
    let d1 = m12 * a[2] - m23 * a[0];
    let d2 = m13 * a[2] - m23 * a[1];
    // det(D1 + γD2) = det D1 + γ tr(adj(D1)D2) + γ² tr(adj(D2)D1) + γ³ det D2.
    let c3 = d2.determinant();
    let c2 = (adjugate(&d2) * d1).trace();
    let c1 = (adjugate(&d1) * d2).trace();
    let c0 = d1.determinant();
    let mut g = [0.0; 3];
    let (ng, monic) = cubic_roots_unpolished(c3, c2, c1, c0, &mut g);
    // The conic used to fix the ratio τ on a plane: D1 (any of the eliminated conics works).
    for &gamma in g.iter().take(ng) {
        let gamma = match monic {
            Some(m) => polish_cubic_root(gamma, m),
            None => gamma,
        };
        let d0 = d1 + d2 * gamma;
        // Non-zero eigenvalues σ₁, σ₂: roots of σ² − tr σ + (sum of principal 2×2 minors).
        let tr = d0.trace();
        let m2 = d0[(0, 0)] * d0[(1, 1)] - d0[(0, 1)] * d0[(1, 0)] + d0[(0, 0)] * d0[(2, 2)]
            - d0[(0, 2)] * d0[(2, 0)]
            + d0[(1, 1)] * d0[(2, 2)]
            - d0[(1, 2)] * d0[(2, 1)];
        if !(m2 < 0.0) {
            continue; // complex plane pair for this root
        }
        let disc = (tr * tr - 4.0 * m2).sqrt();
        let s1 = 0.5 * (tr + disc); // > 0
        let s2 = 0.5 * (tr - disc); // < 0
        let e1 = eigvec_for(&d0, s1);
        let e2 = eigvec_for(&d0, s2);
        let (r1, r2) = (s1.sqrt(), (-s2).sqrt());
        for sign in [1.0, -1.0] {
            let p = e1 * r1 + e2 * (sign * r2);
            // Pivot on the largest plane coefficient: λ_k = w_i λ_i + w_j λ_j, λ_j = τ λ_i.
            let k = p.iamax();
            let (i, j) = match k {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            if p[k].abs() < 1e-300 {
                continue;
            }
            let wi = -p[i] / p[k];
            let wj = -p[j] / p[k];
            // Remaining conic: a_ik·M_ij − a_ij·M_ik (homogeneous, vanishes at the solution).
            let pair_idx = |p: usize, q: usize| -> usize {
                match (p.min(q), p.max(q)) {
                    (0, 1) => 0,
                    (0, 2) => 1,
                    _ => 2,
                }
            };
            let (ij, ik) = (pair_idx(i, j), pair_idx(i, k));
            // Q = a_ik·M_ij − a_ij·M_ik, restricted to u0, u1 (u0 = e_i + w_i·e_k, u1 = e_j +
            // w_j·e_k): Q's entries written out (Q_jk = 0), the products with the zeros dropped.
            let q_ii = a[ik] - a[ij];
            let q_jj = a[ik];
            let q_kk = -a[ij];
            let q_ij = -c[ij] * a[ik];
            let q_ik = c[ik] * a[ij];
            let qa = q_jj + wj * (q_kk * wj);
            let qb = 2.0 * ((q_ij + q_ik * wj) + wi * (q_kk * wj));
            let qc = (q_ii + q_ik * wi) + wi * (q_ik + q_kk * wi);
            let mut taus = [0.0; 2];
            let nt = solve_quadratic_real(qa, qb, qc, &mut taus);
            for &tau in taus.iter().take(nt) {
                if !(tau > 0.0) {
                    continue;
                }
                let den = 1.0 + tau * tau - 2.0 * c[ij] * tau;
                if !(den > 0.0) {
                    continue;
                }
                let li = (a[ij] / den).sqrt();
                let mut l = Vector3::zeros();
                l[i] = li;
                l[j] = tau * li;
                l[k] = (wi + wj * tau) * li;
                if !(l[k] > 0.0) {
                    continue;
                }
                refine_depths(&mut l, &a, &c);
                if !(l.min() > 0.0) {
                    continue;
                }
                let v1 = yn[0] * l[0] - yn[1] * l[1];
                let v2 = yn[0] * l[0] - yn[2] * l[2];
                let ym = Matrix3::from_columns(&[v1, v2, v1.cross(&v2)]);
                let r = ym * xinv;
                let t = yn[0] * l[0] - r * x[0];
                if !(r.iter().all(|v| v.is_finite()) && t.iter().all(|v| v.is_finite())) {
                    continue;
                }
                if out.len() - start < 4 {
                    out.push(PoseRt { r, t });
                }
            }
        }
        if out.len() > start {
            // Every solution lies on the plane pair of any valid root.
            break;
        }
    }
    out.len() - start
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;
    use nalgebra::{Rotation3, Vector3};

    fn random_rot(rng: &mut SplitMix64) -> Matrix3<f64> {
        let v = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        Rotation3::from_scaled_axis(v).into_inner()
    }

    #[test]
    fn exact_data_recovers_the_pose() {
        let mut rng = SplitMix64::new(3);
        let mut worst: f64 = 0.0;
        for _ in 0..500 {
            let r = random_rot(&mut rng);
            let t = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 2.0;
            let mut x = [Vector3::zeros(); 3];
            let mut y = [Vector3::zeros(); 3];
            for k in 0..3 {
                let pc = Vector3::new(rng.uniform() * 2.0 - 1.0, rng.uniform() * 2.0 - 1.0, 1.0)
                    * (2.0 + 8.0 * rng.uniform());
                x[k] = r.transpose() * (pc - t);
                y[k] = pc.normalize();
            }
            let mut out = Vec::new();
            let n = p3p_lambda_twist(&y, &x, &mut out);
            assert!(n >= 1);
            let best = out
                .iter()
                .map(|p| (p.r - r).amax().max((p.t - t).amax()))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(best);
        }
        assert!(worst < 1e-9, "worst {worst}");
    }

    #[test]
    fn collinear_points_give_nothing() {
        let x = [
            Vector3::new(0.0, 0.0, 5.0),
            Vector3::new(1.0, 0.0, 5.0),
            Vector3::new(2.0, 0.0, 5.0),
        ];
        let y = [x[0].normalize(), x[1].normalize(), x[2].normalize()];
        let mut out = Vec::new();
        assert_eq!(p3p_lambda_twist(&y, &x, &mut out), 0);
        let yn = [Vector3::new(f64::NAN, 0.0, 1.0), y[1], y[2]];
        let x2 = [x[0], x[1], Vector3::new(0.0, 1.0, 5.0)];
        assert_eq!(p3p_lambda_twist(&yn, &x2, &mut out), 0);
    }

    #[test]
    fn cubic_roots() {
        let mut r = [0.0; 3];
        // (x−1)(x−2)(x+3) = x³ − 7x + 6
        let k = solve_cubic_real(1.0, 0.0, -7.0, 6.0, &mut r);
        assert_eq!(k, 3);
        let mut v = r.to_vec();
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert!(
            (v[0] + 3.0).abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12 && (v[2] - 2.0).abs() < 1e-12
        );
        assert_eq!(solve_cubic_real(1.0, 0.0, 1.0, 0.0, &mut r), 1);
    }
}
