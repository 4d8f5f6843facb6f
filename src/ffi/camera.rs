//! Cameras and poses through the C ABI.

use super::*;
use crate::camera::Camera;
use nalgebra::Matrix3;

/// Parses a COLMAP / hloc camera string `"MODEL W H params…"`, e.g.
/// `"PINHOLE 640 480 525 525 320 240"`.
#[no_mangle]
pub unsafe extern "C" fn rl_camera_parse(text: *const c_char, out: *mut rl_camera) -> rl_status {
    guard(|| {
        let s = arg_str(text, "text")?;
        let out = arg_mut(out, "out")?;
        let cam = Camera::parse(s)?;
        *out = rl_camera::from_camera(&cam)?;
        Ok(())
    })
}

/// A camera from OpenCV's row-major 3×3 matrix `K` (OpenCV pixel convention: the centre of the
/// top-left pixel is (0, 0)) and `num_dist` distortion coefficients (0, 4, 5, 8, …); the result is
/// in the COLMAP convention.
#[no_mangle]
pub unsafe extern "C" fn rl_camera_from_opencv(
    k: *const f64,
    dist: *const f64,
    num_dist: usize,
    width: u32,
    height: u32,
    out: *mut rl_camera,
) -> rl_status {
    guard(|| {
        let k = arg_slice(k, 9, "K")?;
        let d = arg_slice(dist, num_dist, "dist")?;
        let out = arg_mut(out, "out")?;
        let m = Matrix3::from_row_slice(k);
        let cam = Camera::from_opencv(&m, d, width, height)?;
        *out = rl_camera::from_camera(&cam)?;
        Ok(())
    })
}

/// A camera from an mrcal `.cameramodel` file (LENSMODEL_PINHOLE, OPENCV4/5/8).
#[no_mangle]
pub unsafe extern "C" fn rl_camera_from_mrcal(path: *const c_char, out: *mut rl_camera) -> rl_status {
    guard(|| {
        let p = arg_str(path, "path")?;
        let out = arg_mut(out, "out")?;
        let cam = Camera::from_mrcal_file(std::path::Path::new(p))?;
        *out = rl_camera::from_camera(&cam)?;
        Ok(())
    })
}

/// Projects `n` world points (`xyz`, n×3) with `pose` and `camera` to pixels (`uv_out`, n×2,
/// COLMAP convention). Points behind the camera or outside the valid region get NaN.
#[no_mangle]
pub unsafe extern "C" fn rl_camera_project(
    camera: *const rl_camera,
    pose: *const rl_pose,
    xyz: *const f64,
    n: usize,
    uv_out: *mut f64,
) -> rl_status {
    guard(|| {
        let cam = arg(camera, "camera")?.to_camera()?;
        let pose = arg(pose, "pose")?.to_pose()?;
        let x = arg_slice(xyz, n.checked_mul(3).unwrap_or(usize::MAX), "xyz")?;
        if n > 0 && uv_out.is_null() {
            return err(RL_ERR_NULL_POINTER, "uv_out is NULL");
        }
        let mut uv = vec![f64::NAN; 2 * n];
        for i in 0..n {
            let p = nalgebra::Vector3::new(x[3 * i], x[3 * i + 1], x[3 * i + 2]);
            if let Some(q) = cam.project(&pose.transform(&p)) {
                uv[2 * i] = q.x;
                uv[2 * i + 1] = q.y;
            }
        }
        if n > 0 {
            std::ptr::copy_nonoverlapping(uv.as_ptr(), uv_out, 2 * n);
        }
        Ok(())
    })
}
