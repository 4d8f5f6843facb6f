//! Relative-pose refinement on the essential manifold: Levenberg–Marquardt over `(R, t)` with
//! `|t| = 1`, minimising a robust loss of the Sampson distance (Hartley & Zisserman §11.4.3) of
//! `E = [t]ₓR` on normalised image coordinates, `x₁ = R·x₀ + t`.
//!
//! Why not only the linear 8-point on the inliers followed by the projection onto the manifold:
//! that fit minimises an algebraic error over all 3×3 matrices and the projection moves the
//! translation direction, which leaves LO-RANSAC in a wrong basin when the inlier set is noisy;
//! here every step stays an essential matrix.
//!
//! Parametrisation (5 DoF): `R ← exp([ω]ₓ)·R`, `t ← normalise(t + a·b₁ + b·b₂)` with `b₁, b₂` an
//! orthonormal basis of the tangent plane at `t`. Residual `rᵢ = x̃₁ᵀEx̃₀ / ‖(PEx̃₀, PEᵀx̃₁)‖`,
//! `P = diag(1, 1, 0)`; its gradient with respect to `E` is
//! `∂r/∂E = x̃₁x̃₀ᵀ/n − (c/n³)·(PEx̃₀·x̃₀ᵀ + x̃₁·(PEᵀx̃₁)ᵀ)` (`c = x̃₁ᵀEx̃₀`, `n` the norm), and
//! `∂E/∂ω_k = [t]ₓ[e_k]ₓR`, `∂E/∂a = [b₁]ₓR`, `∂E/∂b = [b₂]ₓR`.
//!
//! Preconditions: `R` a rotation, `t` non-zero; at least five correspondences with non-zero
//! weight.

use super::refine::Loss;
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, Vector2, Vector3};

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// An orthonormal basis of the plane orthogonal to the unit vector `t`.
fn tangent_basis(t: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if t.x.abs() < 0.6 {
        Vector3::x()
    } else if t.y.abs() < 0.6 {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let b1 = t.cross(&a).normalize();
    let b2 = t.cross(&b1);
    (b1, b2)
}

/// Signed Sampson residual of one correspondence under `e` and its gradient `∂r/∂E`; `None` at
/// an epipole (zero gradient norm).
#[inline]
fn sampson_and_gradient(
    e: &Matrix3<f64>,
    x0: &Vector2<f64>,
    x1: &Vector2<f64>,
) -> Option<(f64, Matrix3<f64>)> {
    let a = Vector3::new(x0.x, x0.y, 1.0);
    let b = Vector3::new(x1.x, x1.y, 1.0);
    let ea = e * a;
    let etb = e.transpose() * b;
    let c = b.dot(&ea);
    let n2 = ea.x * ea.x + ea.y * ea.y + etb.x * etb.x + etb.y * etb.y;
    if !(n2 > 1e-300) {
        return None;
    }
    let n = n2.sqrt();
    let pea = Vector3::new(ea.x, ea.y, 0.0);
    let petb = Vector3::new(etb.x, etb.y, 0.0);
    let d = b * a.transpose() / n - (pea * a.transpose() + b * petb.transpose()) * (c / (n2 * n));
    Some((c / n, d))
}

/// Robust cost `½ Σ ρ(rᵢ²)` of `(r, t)`.
fn cost_of(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    loss: &Loss,
) -> f64 {
    let e = skew(t) * r;
    let far = loss.eval(1e6 * loss.scale * loss.scale).0;
    let mut c = 0.0;
    for (p, q) in x0.iter().zip(x1) {
        c += match super::sampson::sampson_sq(&e, p, q) {
            s if s.is_finite() => loss.eval(s).0,
            _ => far,
        };
    }
    0.5 * c
}

/// Output of [`refine_relative_pose`].
pub(crate) struct RelativeRefine {
    pub r: Matrix3<f64>,
    /// Unit translation direction.
    pub t: Vector3<f64>,
    pub cost: f64,
    /// Correspondences with non-zero weight at the end.
    pub num_used: usize,
}

/// LM refinement of the relative pose `(r, t)` on all correspondences under `loss` (its scale
/// in normalised units). Returns the start when no step lowers the cost.
pub(crate) fn refine_relative_pose(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    loss: &Loss,
    max_iterations: usize,
) -> RelativeRefine {
    let mut r = *r;
    let mut t = t.normalize();
    let mut cost = cost_of(&r, &t, x0, x1, loss);
    let mut mu = 1e-4;
    let mut used = 0;
    for _ in 0..max_iterations {
        let e = skew(&t) * r;
        let (b1, b2) = tangent_basis(&t);
        let st = skew(&t);
        let gens: [Matrix3<f64>; 5] = [
            st * skew(&Vector3::x()) * r,
            st * skew(&Vector3::y()) * r,
            st * skew(&Vector3::z()) * r,
            skew(&b1) * r,
            skew(&b2) * r,
        ];
        let mut h = SMatrix::<f64, 5, 5>::zeros();
        let mut g = SVector::<f64, 5>::zeros();
        used = 0;
        for (p, q) in x0.iter().zip(x1) {
            let Some((res, d)) = sampson_and_gradient(&e, p, q) else {
                continue;
            };
            let (_, w) = loss.eval(res * res);
            if w <= 0.0 {
                continue;
            }
            used += 1;
            let j = SVector::<f64, 5>::from_fn(|k, _| d.dot(&gens[k]));
            h += j * j.transpose() * w;
            g += j * (res * w);
        }
        if used < 5 || g.amax() < 1e-16 {
            break;
        }
        let mut accepted = false;
        let mut small = false;
        for _ in 0..8 {
            let mut a = h;
            for k in 0..5 {
                a[(k, k)] += mu * h[(k, k)].max(1e-12);
            }
            let Some(ch) = a.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let dx = ch.solve(&(-g));
            let rc =
                Rotation3::from_scaled_axis(Vector3::new(dx[0], dx[1], dx[2])).into_inner() * r;
            let tc = (t + b1 * dx[3] + b2 * dx[4]).normalize();
            let c = cost_of(&rc, &tc, x0, x1, loss);
            if c <= cost {
                let rel = (cost - c) / cost.max(1e-300);
                r = rc;
                t = tc;
                cost = c;
                mu = (mu * 0.1).max(1e-10);
                accepted = true;
                small = dx.norm() < 1e-12 || rel < 1e-12;
                break;
            }
            mu *= 10.0;
        }
        if !accepted || small {
            break;
        }
    }
    RelativeRefine {
        r,
        t,
        cost,
        num_used: used,
    }
}

/// `E = [t]ₓR`, unit Frobenius norm.
pub(crate) fn essential_from_pose(r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix3<f64> {
    let e = skew(t) * r;
    let n = e.norm();
    if n > 0.0 {
        e / n
    } else {
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::refine::LossKind;
    use crate::estimate::sampler::SplitMix64;

    fn data(
        n: usize,
        noise: f64,
        seed: u64,
    ) -> (
        Matrix3<f64>,
        Vector3<f64>,
        Vec<Vector2<f64>>,
        Vec<Vector2<f64>>,
    ) {
        let mut rng = SplitMix64::new(seed);
        let r = Rotation3::from_scaled_axis(Vector3::new(0.1, -0.2, 0.05)).into_inner();
        let t = Vector3::new(0.8, 0.1, -0.3).normalize();
        let (mut x0, mut x1) = (Vec::new(), Vec::new());
        while x0.len() < n {
            let p = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, 1.0)
                * (3.0 + 10.0 * rng.uniform());
            let q = r * p + t;
            if q.z < 0.5 {
                continue;
            }
            x0.push(
                Vector2::new(p.x / p.z, p.y / p.z)
                    + Vector2::new(rng.normal(), rng.normal()) * noise,
            );
            x1.push(
                Vector2::new(q.x / q.z, q.y / q.z)
                    + Vector2::new(rng.normal(), rng.normal()) * noise,
            );
        }
        (r, t, x0, x1)
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let (r, t, x0, x1) = data(5, 1e-3, 3);
        let e = skew(&t) * r;
        for i in 0..5 {
            let (res, d) = sampson_and_gradient(&e, &x0[i], &x1[i]).unwrap();
            assert!(
                (res * res - super::super::sampson::sampson_sq(&e, &x0[i], &x1[i])).abs() < 1e-15
            );
            for k in 0..9 {
                let mut ep = e;
                let h = 1e-7;
                ep[(k / 3, k % 3)] += h;
                let (rp, _) = sampson_and_gradient(&ep, &x0[i], &x1[i]).unwrap();
                let fd = (rp - res) / h;
                assert!(
                    (fd - d[(k / 3, k % 3)]).abs() < 1e-5 * (1.0 + fd.abs()),
                    "{k}: {fd} vs {}",
                    d[(k / 3, k % 3)]
                );
            }
        }
    }

    #[test]
    fn converges_from_a_perturbed_pose() {
        let (r, t, x0, x1) = data(200, 0.0, 4);
        let r0 = Rotation3::from_scaled_axis(Vector3::new(0.01, 0.02, -0.015)).into_inner() * r;
        let t0 = (t + Vector3::new(0.05, -0.08, 0.03)).normalize();
        let loss = Loss {
            kind: LossKind::Trivial,
            scale: 1.0,
        };
        let out = refine_relative_pose(&r0, &t0, &x0, &x1, &loss, 50);
        assert!((out.r - r).amax() < 1e-9, "{}", (out.r - r).amax());
        assert!((out.t - t).amax() < 1e-9, "{}", (out.t - t).amax());
        assert!(out.cost < 1e-20 && cost_of(&r0, &t0, &x0, &x1, &loss) > 1e-8);
        assert_eq!(out.num_used, 200);
        assert!((out.t.norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn truncated_loss_ignores_gross_outliers() {
        let (r, t, x0, mut x1) = data(300, 1e-3, 5);
        let mut rng = SplitMix64::new(6);
        for q in x1.iter_mut().take(100) {
            *q = Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5);
        }
        let r0 = Rotation3::from_scaled_axis(Vector3::new(0.002, -0.001, 0.002)).into_inner() * r;
        let loss = Loss {
            kind: LossKind::Truncated,
            scale: 5e-3,
        };
        let out = refine_relative_pose(&r0, &t, &x0, &x1, &loss, 50);
        let ang = (out.t.dot(&t)).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(ang < 0.3, "{ang}");
        // Small fields of view couple rotation and translation: the rotation bound matches the
        // translation one (0.3° ≈ 5e-3).
        let dr = (out.r - r).amax();
        assert!(dr < 5e-3, "{dr}");
        assert!(out.cost <= cost_of(&r0, &t, &x0, &x1, &loss));
    }
}
