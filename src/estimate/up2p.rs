//! Upright two-point absolute pose (gravity known): the minimal problem of Kukelova, Bujnak &
//! Pajdla ("Closed-form solutions to minimal absolute pose problems with known vertical
//! direction", ACCV 2010), solved here by a linear null space and one quadratic.
//!
//! With the world +Z up and the camera tilt `R_g` known from gravity, every world-to-camera
//! rotation is `R = R_g·R_z(θ)`. On gravity-aligned bearings `y' = R_gᵀ·y` the unknowns are
//! `u = (cos θ, sin θ, t'ₓ, t'ᵧ, t'_z, 1)` with `t' = R_gᵀ·t`, and each correspondence gives
//! `y' × (R_z(θ)·X + t') = 0`, linear in `u` (two independent rows per point). Two points give a
//! rank-4 6×6 system; on its 2-D null space `u = αv₁ + βv₂` the constraint `cos²θ + sin²θ = 1`
//! (homogenised with the last entry) is a quadratic in `α : β`, hence up to two poses.
//!
//! Preconditions: two distinct world points, bearings not parallel; the tilt is exact.

use super::p3p_lambda_twist::solve_quadratic_real;
use super::PoseRt;
use nalgebra::{Matrix3, SMatrix, Vector3};

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Upright 2-point solver on gravity-aligned bearings `y` (i.e. already rotated by `R_gᵀ`):
/// appends poses `(R_z(θ), t')` with `λᵢ·yᵢ = R_z(θ)·xᵢ + t'`, `λᵢ > 0`; returns the count.
pub fn up2p_aligned(y: &[Vector3<f64>; 2], x: &[Vector3<f64>; 2], out: &mut Vec<PoseRt>) -> usize {
    let mut b = SMatrix::<f64, 6, 6>::zeros();
    for k in 0..2 {
        let (xx, xy, xz) = (x[k].x, x[k].y, x[k].z);
        let a = SMatrix::<f64, 3, 6>::from_row_slice(&[
            xx, -xy, 1.0, 0.0, 0.0, 0.0, xy, xx, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, xz,
        ]);
        let rows = skew(&y[k]) * a;
        b.fixed_view_mut::<3, 6>(3 * k, 0).copy_from(&rows);
    }
    if !b.iter().all(|v| v.is_finite()) {
        return 0;
    }
    let svd = (b.transpose() * b).symmetric_eigen();
    let mut ord = [0usize, 1, 2, 3, 4, 5];
    ord.sort_by(|&i, &j| svd.eigenvalues[i].total_cmp(&svd.eigenvalues[j]));
    let ev_max = svd.eigenvalues[ord[5]].abs().max(1e-300);
    // A rank below 4 (e.g. identical points) leaves the pose undetermined.
    if svd.eigenvalues[ord[2]].abs() < 1e-12 * ev_max {
        return 0;
    }
    let v1 = svd.eigenvectors.column(ord[0]).into_owned();
    let v2 = svd.eigenvectors.column(ord[1]).into_owned();
    // (αa₁+βa₂)² + (αb₁+βb₂)² − (αe₁+βe₂)² = 0.
    let qa = v1[0] * v1[0] + v1[1] * v1[1] - v1[5] * v1[5];
    let qb = 2.0 * (v1[0] * v2[0] + v1[1] * v2[1] - v1[5] * v2[5]);
    let qc = v2[0] * v2[0] + v2[1] * v2[1] - v2[5] * v2[5];
    let mut roots = [0.0; 2];
    let mut cands: [Option<SMatrix<f64, 6, 1>>; 2] = [None, None];
    if qa.abs() >= qc.abs() {
        // β = 1, α = r: qa r² + qb r + qc = 0.
        let k = solve_quadratic_real(qa, qb, qc, &mut roots);
        for i in 0..k {
            cands[i] = Some(v1 * roots[i] + v2);
        }
    } else {
        let k = solve_quadratic_real(qc, qb, qa, &mut roots);
        for i in 0..k {
            cands[i] = Some(v1 + v2 * roots[i]);
        }
    }
    let start = out.len();
    for u in cands.iter().flatten() {
        if u[5].abs() < 1e-12 {
            continue;
        }
        let u = u / u[5];
        let n = (u[0] * u[0] + u[1] * u[1]).sqrt();
        let (c, s) = (u[0] / n, u[1] / n);
        let r = Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0);
        let t = Vector3::new(u[2], u[3], u[4]);
        if (0..2).all(|k| y[k].dot(&(r * x[k] + t)) > 0.0) {
            out.push(PoseRt { r, t });
        }
    }
    out.len() - start
}

/// Upright 2-point pose with camera tilt `r_tilt` (`R = R_tilt·R_z(θ)`) on camera bearings:
/// appends world-to-camera poses; returns the count.
pub fn up2p(
    y: &[Vector3<f64>; 2],
    x: &[Vector3<f64>; 2],
    r_tilt: &Matrix3<f64>,
    out: &mut Vec<PoseRt>,
) -> usize {
    let ya = [r_tilt.transpose() * y[0], r_tilt.transpose() * y[1]];
    let start = out.len();
    up2p_aligned(&ya, x, out);
    for p in out[start..].iter_mut() {
        p.r = r_tilt * p.r;
        p.t = r_tilt * p.t;
    }
    out.len() - start
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;
    use nalgebra::Rotation3;

    #[test]
    fn exact_data_recovers_the_pose() {
        let mut rng = SplitMix64::new(21);
        let mut worst: f64 = 0.0;
        for _ in 0..300 {
            let tilt = Rotation3::from_euler_angles(rng.normal() * 0.3, rng.normal() * 0.3, 0.0)
                .into_inner();
            let theta = (rng.uniform() * 2.0 - 1.0) * std::f64::consts::PI;
            let r = tilt * Rotation3::from_axis_angle(&Vector3::z_axis(), theta).into_inner();
            let t = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 3.0;
            let mut x = [Vector3::zeros(); 2];
            let mut y = [Vector3::zeros(); 2];
            for k in 0..2 {
                let pc = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, 1.0)
                    * (2.0 + 10.0 * rng.uniform());
                x[k] = r.transpose() * (pc - t);
                y[k] = pc.normalize();
            }
            let mut out = Vec::new();
            assert!(up2p(&y, &x, &tilt, &mut out) >= 1);
            let best = out
                .iter()
                .map(|p| (p.r - r).amax().max((p.t - t).amax()))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(best);
        }
        assert!(worst < 1e-9, "worst {worst}");
    }

    #[test]
    fn identical_points_give_nothing() {
        let x = [Vector3::new(1.0, 2.0, 3.0); 2];
        let y = [Vector3::new(0.1, 0.0, 1.0).normalize(); 2];
        let mut out = Vec::new();
        assert_eq!(up2p(&y, &x, &Matrix3::identity(), &mut out), 0);
    }
}
