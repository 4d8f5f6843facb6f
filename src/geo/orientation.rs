//! The yaw/pitch/roll convention used for priors.
//!
//! World frame: local East-North-Up (x east, y north, z up). Camera frame: OpenCV (+x right,
//! +y down, +z forward). Rotations returned are **world → camera**, as [`Pose::q`].
//!
//! - **Reference attitude** (yaw = pitch = roll = 0): the camera looks north (+z_cam = +Y),
//!   its right (+x_cam) points east (+X) and its down (+y_cam) points to −Z. The camera-to-world
//!   matrix is `R0 = [e_x, −e_z, e_y]` (columns = camera axes in world coordinates).
//! - **Yaw** ψ: the compass heading of the optical axis, clockwise from north seen from above:
//!   ψ = 90° looks east (+X), 180° south, −90° west. A rotation by −ψ about world +Z.
//! - **Pitch** θ: elevation of the optical axis above the horizon, up positive, in [−90°, 90°]:
//!   the forward axis is `(sin ψ cos θ, cos ψ cos θ, sin θ)`; θ = −90° looks straight down
//!   (nadir), and then the top of the image (−y_cam) points along the heading ψ.
//! - **Roll** φ: rotation about the optical axis, positive **clockwise as seen from behind the
//!   camera** (by the photographer), i.e. the right side dips like an aircraft banking right:
//!   at θ = 0 the right axis is `cos φ·right₀ − sin φ·e_z`. Level world lines then appear turned
//!   counter-clockwise in the image (the horizon rises on the right).
//!
//! So, camera to world, `R_wc = Rz(−ψ) · R0 · Rx(θ) · Rz(φ)` (an intrinsic yaw–pitch–roll
//! sequence; `Rx`, `Rz` are the right-handed elementary rotations), and the world → camera
//! rotation is `R_wcᵀ`. Ranges returned: ψ ∈ (−180°, 180°], θ ∈ [−90°, 90°], φ ∈ (−180°, 180°].
//! At θ = ±90° yaw and roll are one degree of freedom; [`ypr_deg_from_rotation`] then reports roll 0.
//!
//! [`Pose::q`]: crate::pose::Pose

use crate::error::Result;
use crate::pose::Pose;
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// `R0`, the camera-to-world rotation of the reference attitude (columns: camera x, y, z in ENU).
pub fn reference_camera_to_world() -> Rotation3<f64> {
    #[rustfmt::skip]
    let m = Matrix3::new(
        1.0, 0.0,  0.0,
        0.0, 0.0,  1.0,
        0.0, -1.0, 0.0,
    );
    Rotation3::from_matrix_unchecked(m)
}

/// The world → camera rotation for yaw, pitch, roll in degrees (see the module docs).
/// Non-finite angles give `InvalidArgument`.
pub fn rotation_from_ypr_deg(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Result<UnitQuaternion<f64>> {
    crate::error::ensure_finite("yaw/pitch/roll", &[yaw_deg, pitch_deg, roll_deg])?;
    Ok(camera_to_world_from_ypr_deg(yaw_deg, pitch_deg, roll_deg).inverse())
}

/// The camera → world rotation `Rz(−ψ)·R0·Rx(θ)·Rz(φ)` (angles assumed finite).
fn camera_to_world_from_ypr_deg(yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> UnitQuaternion<f64> {
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -yaw_deg.to_radians());
    let r0 = UnitQuaternion::from_rotation_matrix(&reference_camera_to_world());
    let pitch = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), pitch_deg.to_radians());
    let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_deg.to_radians());
    yaw * r0 * pitch * roll
}

/// Yaw, pitch, roll in degrees of a world → camera rotation (inverse of [`rotation_from_ypr_deg`]).
pub fn ypr_deg_from_rotation(q_cw: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let r_wc = q_cw.inverse().to_rotation_matrix().into_inner();
    let right: Vector3<f64> = r_wc.column(0).into();
    let down: Vector3<f64> = r_wc.column(1).into();
    let fwd: Vector3<f64> = r_wc.column(2).into();
    let horiz = fwd.x.hypot(fwd.y);
    let pitch = fwd.z.atan2(horiz);
    let (yaw, roll) = if horiz > 1e-12 {
        // right_z = −sin φ cos θ and down_z = −cos φ cos θ.
        (fwd.x.atan2(fwd.y), (-right.z).atan2(-down.z))
    } else {
        // Gimbal lock: put everything into yaw; the right axis is then (cos ψ, −sin ψ, 0).
        ((-right.y).atan2(right.x), 0.0)
    };
    (
        wrap_deg(yaw.to_degrees()),
        pitch.to_degrees(),
        wrap_deg(roll.to_degrees()),
    )
}

/// The world-to-camera pose of a camera at `center` (world ENU coordinates) with the given attitude.
pub fn pose_from_center_ypr(center: Vector3<f64>, yaw_deg: f64, pitch_deg: f64, roll_deg: f64) -> Result<Pose> {
    crate::error::ensure_finite("camera centre", center.as_slice())?;
    let q = rotation_from_ypr_deg(yaw_deg, pitch_deg, roll_deg)?;
    Ok(Pose::from_center(&q, &center))
}

/// Pitch and roll in degrees from the world up direction expressed in camera coordinates
/// (`up_cam = R_cw·e_z = (−sin φ cos θ, −cos φ cos θ, sin θ)`); need not be unit length.
/// Looking straight up or down the roll is undefined and reported as 0. A zero or non-finite
/// vector gives `InvalidArgument`.
pub fn pitch_roll_deg_from_up(up_cam: &Vector3<f64>) -> Result<(f64, f64)> {
    crate::error::ensure_finite("up vector", up_cam.as_slice())?;
    let n = up_cam.norm();
    if !(n > 1e-12) {
        return Err(crate::error::Error::invalid(format!(
            "up/gravity vector {up_cam:?} has zero length"
        )));
    }
    let u = up_cam / n;
    let h = u.x.hypot(u.y);
    let pitch = u.z.atan2(h);
    let roll = if h > 1e-12 { (-u.x).atan2(-u.y) } else { 0.0 };
    Ok((pitch.to_degrees(), wrap_deg(roll.to_degrees())))
}

/// Wraps an angle in degrees to (−180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let mut d = a % 360.0;
    if d > 180.0 {
        d -= 360.0;
    } else if d <= -180.0 {
        d += 360.0;
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Camera;
    use nalgebra::Vector2;

    /// Camera axes (right, down, forward) in world coordinates.
    fn axes(yaw: f64, pitch: f64, roll: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let p = pose_from_center_ypr(Vector3::new(1.0, 2.0, 3.0), yaw, pitch, roll).unwrap();
        let inv = p.q.inverse();
        (inv * Vector3::x(), inv * Vector3::y(), inv * Vector3::z())
    }

    fn close(a: Vector3<f64>, b: [f64; 3]) -> bool {
        (a - Vector3::from(b)).norm() < 1e-12
    }

    #[test]
    fn worked_examples_of_yaw() {
        let (r, d, f) = axes(0.0, 0.0, 0.0);
        assert!(close(f, [0.0, 1.0, 0.0]) && close(r, [1.0, 0.0, 0.0]) && close(d, [0.0, 0.0, -1.0]));
        let (r, d, f) = axes(90.0, 0.0, 0.0);
        assert!(close(f, [1.0, 0.0, 0.0]) && close(r, [0.0, -1.0, 0.0]) && close(d, [0.0, 0.0, -1.0]));
        let (r, _, f) = axes(180.0, 0.0, 0.0);
        assert!(close(f, [0.0, -1.0, 0.0]) && close(r, [-1.0, 0.0, 0.0]));
        let (r, _, f) = axes(-90.0, 0.0, 0.0);
        assert!(close(f, [-1.0, 0.0, 0.0]) && close(r, [0.0, 1.0, 0.0]));
        // 45°: north-east.
        let (_, _, f) = axes(45.0, 0.0, 0.0);
        let s = 0.5f64.sqrt();
        assert!(close(f, [s, s, 0.0]));
    }

    #[test]
    fn worked_examples_of_pitch_and_roll() {
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let (r, d, f) = axes(0.0, 30.0, 0.0);
        assert!(close(f, [0.0, c, s]) && close(r, [1.0, 0.0, 0.0]) && close(d, [0.0, s, -c]));
        let (_, _, f) = axes(0.0, -30.0, 0.0);
        assert!(close(f, [0.0, c, -s]));
        // Yaw 90, pitch 30: looking east and up.
        let (_, _, f) = axes(90.0, 30.0, 0.0);
        assert!(close(f, [c, 0.0, s]));
        // Nadir: looking down, the image top (−y) points along the heading.
        let (_, d, f) = axes(90.0, -90.0, 0.0);
        assert!(close(f, [0.0, 0.0, -1.0]) && close(-d, [1.0, 0.0, 0.0]));
        // Roll 10°: the right side dips and the down axis swings west; forward unchanged.
        let (c10, s10) = (10f64.to_radians().cos(), 10f64.to_radians().sin());
        let (r, d, f) = axes(0.0, 0.0, 10.0);
        assert!(close(f, [0.0, 1.0, 0.0]) && close(r, [c10, 0.0, -s10]) && close(d, [-s10, 0.0, -c10]));
    }

    #[test]
    fn roll_turns_the_horizon_counter_clockwise_in_the_image() {
        let cam = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap();
        let p = pose_from_center_ypr(Vector3::zeros(), 0.0, 0.0, 10.0).unwrap();
        // Two far points on the horizon, left and right of the view direction.
        let right = cam.project(&p.transform(&Vector3::new(300.0, 1000.0, 0.0))).unwrap();
        let left = cam.project(&p.transform(&Vector3::new(-300.0, 1000.0, 0.0))).unwrap();
        assert!(right.y < 240.0 && left.y > 240.0, "{right:?} {left:?}");
        let slope_deg = (-(right.y - left.y)).atan2(right.x - left.x).to_degrees();
        assert!((slope_deg - 10.0).abs() < 1e-9, "{slope_deg}");
        // Pitch up 30°: a horizon point straight ahead drops below the image centre.
        let p = pose_from_center_ypr(Vector3::zeros(), 0.0, 30.0, 0.0).unwrap();
        let ahead = cam.project(&p.transform(&Vector3::new(0.0, 1000.0, 0.0))).unwrap();
        assert!((ahead - Vector2::new(320.0, 240.0 + 500.0 * 30f64.to_radians().tan())).norm() < 1e-9);
    }

    #[test]
    fn ypr_round_trip_and_up_vector() {
        let mut s: u64 = 0x1234_5678_9abc_def1;
        let mut next = || {
            s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = s;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..500 {
            let (y, p, r) = (360.0 * next() - 179.9, 179.0 * next() - 89.5, 359.0 * next() - 179.5);
            let q = rotation_from_ypr_deg(y, p, r).unwrap();
            let (y2, p2, r2) = ypr_deg_from_rotation(&q);
            assert!((wrap_deg(y2 - y)).abs() < 1e-8 && (p2 - p).abs() < 1e-8 && wrap_deg(r2 - r).abs() < 1e-8);
            let (p3, r3) = pitch_roll_deg_from_up(&(q * Vector3::z() * 9.81)).unwrap();
            assert!((p3 - p).abs() < 1e-8 && wrap_deg(r3 - r).abs() < 1e-8);
        }
        // Gimbal lock keeps the rotation.
        let q = rotation_from_ypr_deg(30.0, -90.0, 0.0).unwrap();
        let (y, p, r) = ypr_deg_from_rotation(&q);
        assert!(rotation_from_ypr_deg(y, p, r).unwrap().angle_to(&q) < 1e-9);
        assert!((y - 30.0).abs() < 1e-9 && r == 0.0);
    }

    #[test]
    fn bad_angles_are_errors() {
        assert!(rotation_from_ypr_deg(f64::NAN, 0.0, 0.0).is_err());
        assert!(pose_from_center_ypr(Vector3::new(f64::INFINITY, 0.0, 0.0), 0.0, 0.0, 0.0).is_err());
        assert!(pitch_roll_deg_from_up(&Vector3::zeros()).is_err());
        assert!(pitch_roll_deg_from_up(&Vector3::new(0.0, f64::NAN, 1.0)).is_err());
    }
}
