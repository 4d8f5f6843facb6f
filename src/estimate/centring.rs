//! Absolute-pose problems solved about the 3D points' centroid.
//!
//! A georeferenced map puts its points ~10⁶ m from the world origin (UTM, Gauss–Krüger) while
//! they span ~10² m. With the update `R ← exp([ω]ₓ)·R, t ← t + δt` the rotation's Jacobian
//! `−[R·X]ₓ` is then 10⁴–10⁵ times the translation's: the normal equations lose most of their
//! digits, and the LM damping and stopping tests (in mixed units) act on a badly scaled problem:
//! refining 400 points from a pose 0.6 m and 1.6° off ran into the 100-iteration cap 0.30 m from
//! the optimum (11 iterations near the origin), and the localizer on the synthetic town moved to
//! UTM lost 8.7 points of recall at 25 cm / 2°. About the centroid `o` the problem is that of
//! a local frame: `X' = X − o`, `t' = t + R·o`, and back `t = t' − R·o` — the same pose in exact
//! arithmetic, well conditioned in floating point.

use crate::pose::Pose;
use nalgebra::{Matrix3, Matrix6, Vector3};

/// `points` about their centroid, and the centroid.
pub(crate) fn centred(points: &[Vector3<f64>]) -> (Vec<Vector3<f64>>, Vector3<f64>) {
    if points.is_empty() {
        return (Vec::new(), Vector3::zeros());
    }
    let o = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    (points.iter().map(|p| p - o).collect(), o)
}

/// A world pose in the frame centred at `o`.
pub(crate) fn to_centred(p: &Pose, o: &Vector3<f64>) -> Pose {
    Pose::new(p.q, p.t + p.q * o)
}

/// A pose of the frame centred at `o` back in the world.
pub(crate) fn from_centred(p: &Pose, o: &Vector3<f64>) -> Pose {
    Pose::new(p.q, p.t - p.q * o)
}

/// The covariance of (ω, t) in the world from the centred frame's: `t = t' − exp([ω]ₓ)·R·o`
/// gives `∂t/∂ω = [R·o]ₓ`, `∂t/∂t' = I`, so `Σ = J Σ' Jᵀ` with `J = [[I, 0], [[R·o]ₓ, I]]`.
pub(crate) fn covariance_from_centred(cov: &Matrix6<f64>, pose_centred: &Pose, o: &Vector3<f64>) -> Matrix6<f64> {
    let ro = pose_centred.q * o;
    let mut j = Matrix6::identity();
    j.fixed_view_mut::<3, 3>(3, 0).copy_from(&Matrix3::new(0.0, -ro.z, ro.y, ro.z, 0.0, -ro.x, -ro.y, ro.x, 0.0));
    j * cov * j.transpose()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn the_pose_maps_points_alike_in_both_frames() {
        let p = Pose::new(UnitQuaternion::from_euler_angles(0.3, -1.1, 2.0), Vector3::new(-3.4e6, 5e5, 12.0));
        let pts = vec![Vector3::new(5.3e5, 3.42e6, 40.0), Vector3::new(5.3e5 + 80.0, 3.42e6 - 20.0, 10.0)];
        let (c, o) = centred(&pts);
        let pc = to_centred(&p, &o);
        for (x, xc) in pts.iter().zip(&c) {
            assert!((p.transform(x) - pc.transform(xc)).norm() < 1e-8);
        }
        let back = from_centred(&pc, &o);
        assert!((back.t - p.t).norm() < 1e-8 && back.q == p.q);
    }

    #[test]
    fn covariance_jacobian_matches_finite_differences() {
        // t(ω, t') = t' − exp([ω]ₓ)·R·o: perturb each centred parameter, difference the world
        // (ω, t), compare with J; then Σ = J Σ' Jᵀ on a random Σ'.
        let pc = Pose::new(UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3), Vector3::new(1.0, 2.0, 30.0));
        let o = Vector3::new(4e5, 3e6, 50.0);
        let t0 = from_centred(&pc, &o).t;
        let h = 1e-9;
        let mut j = Matrix6::zeros();
        for k in 0..6 {
            let mut d = [0.0; 6];
            d[k] = h;
            let q = UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])) * pc.q;
            let p = Pose::new(q, pc.t + Vector3::new(d[3], d[4], d[5]));
            let dt = (from_centred(&p, &o).t - t0) / h;
            for r in 0..3 {
                j[(r, k)] = d[r] / h;
                j[(3 + r, k)] = dt[r];
            }
        }
        let mut a = Matrix6::zeros();
        for (i, v) in a.iter_mut().enumerate() {
            *v = ((i * 37 % 11) as f64 - 5.0) * 1e-4;
        }
        let cov = a * a.transpose();
        let want = j * cov * j.transpose();
        let got = covariance_from_centred(&cov, &pc, &o);
        let scale = want.abs().max();
        assert!((got - want).abs().max() < 1e-4 * scale, "{got}\n{want}");
    }
}
