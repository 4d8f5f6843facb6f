//! Direct linear transform for calibrated PnP (Hartley & Zisserman, §7.1), the non-minimal
//! absolute-pose solver.
//!
//! With normalised image points `(u, v)` and 3D points normalised by a similarity `T` (centroid to
//! the origin, mean distance √3), each correspondence gives two rows of `A·vec(P) = 0`:
//! `[0ᵀ, −X̃ᵀ, vX̃ᵀ]` and `[X̃ᵀ, 0ᵀ, −uX̃ᵀ]`. `vec(P)` is the eigenvector of the smallest eigenvalue
//! of the 12×12 `AᵀA`; after `P ← P·T`, the left 3×3 block is `s·R`: R is its nearest rotation
//! (SVD), `s` its mean singular value, `t = p₄ / s`, with the sign fixed so `det > 0`.
//!
//! Preconditions: at least 6 correspondences with non-coplanar 3D points (a planar scene makes
//! the 12-dimensional problem rank-deficient; use P3P + refinement there).

use super::PoseRt;
use crate::error::{Error, Result};
use nalgebra::{Matrix3, Matrix4, SMatrix, Vector2, Vector3, Vector4};

/// DLT pose from normalised image coordinates `x` (`u = X_c/Z_c`) and world points `xw`.
pub fn pnp_dlt(x: &[Vector2<f64>], xw: &[Vector3<f64>]) -> Result<PoseRt> {
    if x.len() != xw.len() {
        return Err(Error::invalid(format!(
            "{} image points but {} world points",
            x.len(),
            xw.len()
        )));
    }
    if x.len() < 6 {
        return Err(Error::Degenerate(format!(
            "DLT needs 6 correspondences, got {}",
            x.len()
        )));
    }
    if !x.iter().all(|p| p.iter().all(|v| v.is_finite()))
        || !xw.iter().all(|p| p.iter().all(|v| v.is_finite()))
    {
        return Err(Error::invalid("DLT: non-finite input"));
    }
    let n = xw.len() as f64;
    let c = xw.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let d = xw.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    if !(d > 0.0) {
        return Err(Error::Degenerate("DLT: all 3D points coincide".into()));
    }
    let s = 3f64.sqrt() / d;
    let mut t_norm = Matrix4::identity() * s;
    t_norm[(3, 3)] = 1.0;
    t_norm.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-c * s));
    let mut ata = SMatrix::<f64, 12, 12>::zeros();
    for (p2, p3) in x.iter().zip(xw) {
        let q = (p3 - c) * s;
        let xh = Vector4::new(q.x, q.y, q.z, 1.0);
        let mut r1 = SMatrix::<f64, 12, 1>::zeros();
        let mut r2 = SMatrix::<f64, 12, 1>::zeros();
        for k in 0..4 {
            r1[4 + k] = -xh[k];
            r1[8 + k] = p2.y * xh[k];
            r2[k] = xh[k];
            r2[8 + k] = -p2.x * xh[k];
        }
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = ata.symmetric_eigen();
    let mut ord: [usize; 12] = std::array::from_fn(|i| i);
    ord.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    if eig.eigenvalues[ord[1]] < 1e-10 * eig.eigenvalues[ord[11]] {
        return Err(Error::Degenerate(
            "DLT: the correspondences do not determine P (coplanar or too few distinct points)"
                .into(),
        ));
    }
    let v = eig.eigenvectors.column(ord[0]);
    let pn = SMatrix::<f64, 3, 4>::from_row_slice(v.as_slice());
    let mut p = pn * t_norm;
    let mut m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    if m.determinant() < 0.0 {
        p = -p;
        m = -m;
    }
    let svd = m.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Err(Error::Numerical("DLT: SVD failed".into()));
    };
    let r = u * vt;
    let scale = svd.singular_values.mean();
    if !(scale > 0.0) {
        return Err(Error::Numerical("DLT: zero scale".into()));
    }
    let t = p.column(3).into_owned() / scale;
    Ok(PoseRt { r, t })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;
    use nalgebra::Rotation3;

    #[test]
    fn exact_data_recovers_the_pose() {
        let mut rng = SplitMix64::new(5);
        for _ in 0..50 {
            let r =
                Rotation3::from_scaled_axis(Vector3::new(rng.normal(), rng.normal(), rng.normal()))
                    .into_inner();
            let t = Vector3::new(rng.normal(), rng.normal(), rng.normal());
            let mut x = Vec::new();
            let mut xw = Vec::new();
            for _ in 0..20 {
                let pc = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, 1.0)
                    * (2.0 + 10.0 * rng.uniform());
                xw.push(r.transpose() * (pc - t));
                x.push(Vector2::new(pc.x / pc.z, pc.y / pc.z));
            }
            let p = pnp_dlt(&x, &xw).unwrap();
            assert!(
                (p.r - r).amax() < 1e-9 && (p.t - t).amax() < 1e-9,
                "{} {}",
                (p.r - r).amax(),
                (p.t - t).amax()
            );
        }
    }

    #[test]
    fn degenerate_input_is_an_error() {
        let x = vec![Vector2::new(0.1, 0.2); 6];
        let coplanar: Vec<Vector3<f64>> = (0..8)
            .map(|i| Vector3::new(i as f64, (i * i) as f64 * 0.1, 0.0))
            .collect();
        let xc: Vec<Vector2<f64>> = coplanar
            .iter()
            .map(|p| Vector2::new(p.x / (p.z + 5.0), p.y / (p.z + 5.0)))
            .collect();
        assert!(pnp_dlt(&xc, &coplanar).is_err());
        assert!(pnp_dlt(&x[..5], &coplanar[..5]).is_err());
        assert!(pnp_dlt(&x, &coplanar[..7]).is_err());
    }
}
