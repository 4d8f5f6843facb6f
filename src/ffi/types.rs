//! Value types of the C ABI and their conversions to the Rust types.

use super::{err, FfiResult, RL_ERR_IMAGE, RL_ERR_INVALID_ARGUMENT, RL_ERR_UNSUPPORTED};
use crate::camera::{Camera, CameraModel};
use crate::features::{ImageView, PixelFormat};
use crate::pose::Pose;

/// A world-to-camera pose: `x_cam = R(q)·X + t`, `q` Hamilton (w, x, y, z).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct rl_pose {
    pub q: [f64; 4],
    pub t: [f64; 3],
}

/// Maximum number of camera parameters (FULL_OPENCV has 12).
pub const RL_CAMERA_MAX_PARAMS: usize = 16;

/// COLMAP camera model ids (as in COLMAP's cameras.bin).
pub const RL_CAMERA_SIMPLE_PINHOLE: i32 = 0;
pub const RL_CAMERA_PINHOLE: i32 = 1;
pub const RL_CAMERA_SIMPLE_RADIAL: i32 = 2;
pub const RL_CAMERA_RADIAL: i32 = 3;
pub const RL_CAMERA_OPENCV: i32 = 4;
pub const RL_CAMERA_OPENCV_FISHEYE: i32 = 5;
pub const RL_CAMERA_FULL_OPENCV: i32 = 6;

/// A camera: COLMAP model id, image size and parameters in COLMAP order and pixel convention
/// (centre of the top-left pixel at (0.5, 0.5)).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct rl_camera {
    pub model: i32,
    pub width: u32,
    pub height: u32,
    pub num_params: u32,
    pub params: [f64; RL_CAMERA_MAX_PARAMS],
}

/// Pixel formats of `rl_image`.
pub const RL_PIXEL_RGB8: i32 = 0;
/// B, G, R bytes: OpenCV's `cv::Mat` CV_8UC3.
pub const RL_PIXEL_BGR8: i32 = 1;
pub const RL_PIXEL_GRAY8: i32 = 2;

/// A borrowed 8-bit image (not copied where avoidable): `height` rows of `stride_bytes` bytes.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_image {
    pub data: *const u8,
    pub width: u32,
    pub height: u32,
    pub stride_bytes: usize,
    pub format: i32,
}

pub(crate) fn model_from_id(id: i32) -> FfiResult<CameraModel> {
    Ok(match id {
        RL_CAMERA_SIMPLE_PINHOLE => CameraModel::SimplePinhole,
        RL_CAMERA_PINHOLE => CameraModel::Pinhole,
        RL_CAMERA_SIMPLE_RADIAL => CameraModel::SimpleRadial,
        RL_CAMERA_RADIAL => CameraModel::Radial,
        RL_CAMERA_OPENCV => CameraModel::OpenCv,
        RL_CAMERA_OPENCV_FISHEYE => CameraModel::OpenCvFisheye,
        RL_CAMERA_FULL_OPENCV => CameraModel::FullOpenCv,
        _ => return err(RL_ERR_UNSUPPORTED, format!("unknown camera model id {id}")),
    })
}

impl rl_camera {
    pub(crate) fn from_camera(c: &Camera) -> FfiResult<rl_camera> {
        if c.params.len() > RL_CAMERA_MAX_PARAMS {
            return err(RL_ERR_UNSUPPORTED, "camera has too many parameters for rl_camera");
        }
        let mut params = [0.0; RL_CAMERA_MAX_PARAMS];
        params[..c.params.len()].copy_from_slice(&c.params);
        Ok(rl_camera { model: c.model.colmap_id(), width: c.width, height: c.height, num_params: c.params.len() as u32, params })
    }

    pub(crate) fn to_camera(&self) -> FfiResult<Camera> {
        let model = model_from_id(self.model)?;
        let n = self.num_params as usize;
        if n != model.num_params() {
            return err(
                RL_ERR_INVALID_ARGUMENT,
                format!("{} takes {} parameters, num_params is {}", model.name(), model.num_params(), n),
            );
        }
        Ok(Camera::new(model, self.width, self.height, self.params[..n].to_vec())?)
    }
}

impl rl_pose {
    pub(crate) fn from_pose(p: &Pose) -> rl_pose {
        rl_pose { q: p.wxyz(), t: [p.t.x, p.t.y, p.t.z] }
    }
    pub(crate) fn to_pose(&self) -> FfiResult<Pose> {
        Ok(Pose::from_wxyz(self.q, self.t)?)
    }
}

impl rl_image {
    /// A view of the caller's pixels after checking format, size, stride and pointer.
    pub(crate) unsafe fn view(&self) -> FfiResult<ImageView<'_>> {
        let format = match self.format {
            RL_PIXEL_RGB8 => PixelFormat::Rgb8,
            RL_PIXEL_BGR8 => PixelFormat::Bgr8,
            RL_PIXEL_GRAY8 => PixelFormat::Gray8,
            f => return err(RL_ERR_IMAGE, format!("unknown pixel format {f}")),
        };
        if self.width == 0 || self.height == 0 {
            return err(RL_ERR_IMAGE, format!("image size {}x{} must be positive", self.width, self.height));
        }
        if self.data.is_null() {
            return err(super::RL_ERR_NULL_POINTER, "image data is NULL");
        }
        let row = self.width as usize * format.channels();
        if self.stride_bytes < row {
            return err(RL_ERR_IMAGE, format!("stride {} is smaller than a row of {} bytes", self.stride_bytes, row));
        }
        let len = (self.stride_bytes)
            .checked_mul(self.height as usize - 1)
            .and_then(|v| v.checked_add(row))
            .filter(|&v| v <= isize::MAX as usize);
        let Some(len) = len else { return err(RL_ERR_IMAGE, "image too large") };
        let data = std::slice::from_raw_parts(self.data, len);
        Ok(ImageView::new(data, self.width, self.height, self.stride_bytes, format)?)
    }
}

/// An image decoded by renderloc (JPEG, PNG, …) as RGB8. Free with [`rl_owned_image_free`].
pub struct rl_owned_image {
    pub(crate) width: u32,
    pub(crate) height: u32,
    pub(crate) rgb: Vec<u8>,
}

/// Decodes an image file into RGB8 (for C programs without an image library).
#[no_mangle]
pub unsafe extern "C" fn rl_image_load(path: *const std::ffi::c_char, out: *mut *mut rl_owned_image) -> super::rl_status {
    super::guard(|| {
        let p = super::arg_str(path, "path")?;
        let out = super::arg_mut(out, "out")?;
        let (width, height, rgb) = crate::eval::dataset::load_rgb8(std::path::Path::new(p))?;
        *out = Box::into_raw(Box::new(rl_owned_image { width, height, rgb }));
        Ok(())
    })
}

/// A view of an owned image, valid until it is freed.
#[no_mangle]
pub unsafe extern "C" fn rl_owned_image_view(img: *const rl_owned_image, view: *mut rl_image) -> super::rl_status {
    super::guard(|| {
        let i = super::arg(img, "img")?;
        let v = super::arg_mut(view, "view")?;
        *v = rl_image { data: i.rgb.as_ptr(), width: i.width, height: i.height, stride_bytes: i.width as usize * 3, format: RL_PIXEL_RGB8 };
        Ok(())
    })
}

/// Frees an owned image (NULL is a no-op).
#[no_mangle]
pub unsafe extern "C" fn rl_owned_image_free(img: *mut rl_owned_image) {
    if !img.is_null() {
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| drop(Box::from_raw(img))));
    }
}
