//! Seed poses around the prior.
//!
//! Seed 0 is the prior itself; the others follow a 3-D low-discrepancy sequence (Roberts' R3:
//! fractional parts of i·(1/φ₃, 1/φ₃², 1/φ₃³)) over the x-y disc and the yaw range, so that any
//! k covers position and heading evenly without clumping, deterministically.

use super::config::SeedConfig;
use crate::pose::Pose;
use nalgebra::{UnitQuaternion, Vector3};

/// The k seed poses (seed 0 = `prior`). Yaw turns the camera about world +Z through its centre;
/// pitch turns it about its own x axis.
pub fn seed_poses(prior: &Pose, cfg: &SeedConfig) -> Vec<Pose> {
    seed_poses_range(prior, cfg, 0, cfg.count)
}

/// Seeds `first .. first + count` of the sequence of [`seed_poses`] (index 0 is the prior): a
/// later range continues the same low-discrepancy pattern, filling the gaps between the
/// earlier seeds instead of repeating them.
pub fn seed_poses_range(prior: &Pose, cfg: &SeedConfig, first: usize, count: usize) -> Vec<Pose> {
    // φ₃: the real root of x⁴ = x + 1 (the generalised golden ratio for 3-D).
    let phi3 = 1.220_744_084_605_759_5_f64;
    let a = [1.0 / phi3, 1.0 / (phi3 * phi3), 1.0 / (phi3 * phi3 * phi3)];
    let c0 = prior.center();
    let mut out = Vec::with_capacity(count);
    for i in first..first + count {
        if i == 0 {
            out.push(*prior);
            continue;
        }
        let u = |k: usize| (0.5 + a[k] * i as f64).fract();
        let r = cfg.radius_m * u(0).sqrt();
        let theta = std::f64::consts::TAU * u(1);
        let yaw = cfg.yaw_range_deg.to_radians() * (2.0 * u(2) - 1.0);
        // Pitch and height use the same sequence shifted: a 4th/5th dimension is not worth it.
        let pitch = cfg.pitch_range_deg.to_radians() * (2.0 * u(1) - 1.0);
        let dz = cfg.height_range_m * (2.0 * u(0) - 1.0);
        let c = c0 + Vector3::new(r * theta.cos(), r * theta.sin(), dz);
        out.push(rotate_seed(prior, &c, yaw, pitch));
    }
    out
}

/// The prior's orientation turned by `yaw` about world +Z and `pitch` about the camera x axis,
/// placed at centre `c`.
pub fn rotate_seed(prior: &Pose, c: &Vector3<f64>, yaw_rad: f64, pitch_rad: f64) -> Pose {
    let r_world = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
    let r_cam = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch_rad);
    // world-to-camera: x_cam = Rp · Rprior · Rz⁻¹ · (X − c)
    let q = r_cam * prior.q * r_world.inverse();
    Pose::from_center(&q, c)
}

/// Heading of the camera's forward axis in the x-y plane, radians from +X counter-clockwise
/// (only differences of it are used).
pub fn heading_rad(p: &Pose) -> f64 {
    let f = p.forward();
    f.y.atan2(f.x)
}

/// Absolute heading difference in degrees, wrapped to [0, 180].
pub fn heading_diff_deg(a: &Pose, b: &Pose) -> f64 {
    let d = (heading_rad(a) - heading_rad(b)).to_degrees().rem_euclid(360.0);
    if d > 180.0 { 360.0 - d } else { d }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_stay_in_range_and_seed0_is_prior() {
        let prior = Pose::from_center(&UnitQuaternion::from_euler_angles(-1.5, 0.2, 0.3), &Vector3::new(10.0, 20.0, 1.5));
        let cfg = SeedConfig { count: 15, radius_m: 5.0, yaw_range_deg: 60.0, pitch_range_deg: 0.0, height_range_m: 0.0 };
        let s = seed_poses(&prior, &cfg);
        assert_eq!(s.len(), 15);
        assert_eq!(s[0], prior);
        let mut max_yaw: f64 = 0.0;
        for p in &s {
            let d = p.center() - prior.center();
            assert!((d.x * d.x + d.y * d.y).sqrt() <= 5.0 + 1e-9);
            assert!(d.z.abs() < 1e-9);
            let yaw = heading_diff_deg(p, &prior);
            assert!(yaw <= 60.0 + 1e-6, "{yaw}");
            max_yaw = max_yaw.max(yaw);
            // Yaw about world Z keeps the forward axis' elevation.
            assert!((p.forward().z - prior.forward().z).abs() < 1e-9);
        }
        assert!(max_yaw > 40.0, "seeds should span the yaw range, max {max_yaw}");
        // A later range continues the sequence: the first 15 of 30 are the same 15.
        let all = seed_poses_range(&prior, &cfg, 0, 30);
        assert_eq!(&all[..15], &s[..]);
        assert_eq!(seed_poses_range(&prior, &cfg, 15, 15), all[15..].to_vec());
    }
}
