//! Camera models (COLMAP names and parameter order), projection and unprojection.
//!
//! Pixels are in the COLMAP convention: the centre of the top-left pixel is (0.5, 0.5).
//! Camera coordinates as OpenCV: +x right, +y down, +z forward.
//!
//! STUB (to be completed by the camera work): distortion is ignored for now; the API below is
//! the contract other modules use and must not change shape.

use crate::error::{Error, Result};
use nalgebra::{Vector2, Vector3};

/// COLMAP camera model names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CameraModel {
    SimplePinhole,
    Pinhole,
    SimpleRadial,
    Radial,
    OpenCv,
    FullOpenCv,
    OpenCvFisheye,
}

impl CameraModel {
    /// COLMAP's name, e.g. `"PINHOLE"`.
    pub fn name(&self) -> &'static str {
        match self {
            CameraModel::SimplePinhole => "SIMPLE_PINHOLE",
            CameraModel::Pinhole => "PINHOLE",
            CameraModel::SimpleRadial => "SIMPLE_RADIAL",
            CameraModel::Radial => "RADIAL",
            CameraModel::OpenCv => "OPENCV",
            CameraModel::FullOpenCv => "FULL_OPENCV",
            CameraModel::OpenCvFisheye => "OPENCV_FISHEYE",
        }
    }
    /// From COLMAP's name.
    pub fn from_name(s: &str) -> Result<Self> {
        Ok(match s {
            "SIMPLE_PINHOLE" => CameraModel::SimplePinhole,
            "PINHOLE" => CameraModel::Pinhole,
            "SIMPLE_RADIAL" => CameraModel::SimpleRadial,
            "RADIAL" => CameraModel::Radial,
            "OPENCV" => CameraModel::OpenCv,
            "FULL_OPENCV" => CameraModel::FullOpenCv,
            "OPENCV_FISHEYE" => CameraModel::OpenCvFisheye,
            _ => return Err(Error::Unsupported(format!("camera model {s:?}"))),
        })
    }
    /// COLMAP's numeric model id (as in cameras.bin).
    pub fn colmap_id(&self) -> i32 {
        match self {
            CameraModel::SimplePinhole => 0,
            CameraModel::Pinhole => 1,
            CameraModel::SimpleRadial => 2,
            CameraModel::Radial => 3,
            CameraModel::OpenCv => 4,
            CameraModel::OpenCvFisheye => 5,
            CameraModel::FullOpenCv => 6,
        }
    }
    /// Number of parameters in COLMAP order.
    pub fn num_params(&self) -> usize {
        match self {
            CameraModel::SimplePinhole => 3,
            CameraModel::Pinhole => 4,
            CameraModel::SimpleRadial => 4,
            CameraModel::Radial => 5,
            CameraModel::OpenCv => 8,
            CameraModel::FullOpenCv => 12,
            CameraModel::OpenCvFisheye => 8,
        }
    }
}

/// A camera: model, image size in pixels and parameters in COLMAP order.
#[derive(Clone, Debug, PartialEq)]
pub struct Camera {
    pub model: CameraModel,
    pub width: u32,
    pub height: u32,
    pub params: Vec<f64>,
}

impl Camera {
    /// Validated constructor: parameter count, finite values, positive focal lengths and size.
    pub fn new(model: CameraModel, width: u32, height: u32, params: Vec<f64>) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::invalid(format!("camera size {width}x{height} must be positive")));
        }
        if params.len() != model.num_params() {
            return Err(Error::invalid(format!(
                "{} takes {} parameters, got {}",
                model.name(),
                model.num_params(),
                params.len()
            )));
        }
        crate::error::ensure_finite("camera parameters", &params)?;
        let cam = Camera { model, width, height, params };
        let (fx, fy) = cam.focal();
        if !(fx > 0.0 && fy > 0.0) {
            return Err(Error::invalid(format!("focal length must be positive, got {fx}, {fy}")));
        }
        Ok(cam)
    }

    /// A PINHOLE camera.
    pub fn pinhole(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        Camera::new(CameraModel::Pinhole, width, height, vec![fx, fy, cx, cy])
    }

    /// Parses `"MODEL W H params…"` (the part of an hloc intrinsics line after the name).
    pub fn parse(s: &str) -> Result<Self> {
        let tok: Vec<&str> = s.split_whitespace().collect();
        if tok.len() < 3 {
            return Err(Error::invalid(format!("camera {s:?}: expected \"MODEL W H params…\"")));
        }
        let model = CameraModel::from_name(tok[0])?;
        let w: u32 = tok[1].parse().map_err(|_| Error::invalid(format!("camera width {:?}", tok[1])))?;
        let h: u32 = tok[2].parse().map_err(|_| Error::invalid(format!("camera height {:?}", tok[2])))?;
        let mut params = Vec::with_capacity(tok.len() - 3);
        for p in &tok[3..] {
            params.push(p.parse::<f64>().map_err(|_| Error::invalid(format!("camera parameter {p:?}")))?);
        }
        Camera::new(model, w, h, params)
    }

    /// `"MODEL W H params…"`, the inverse of [`Camera::parse`] (round-trips exactly).
    pub fn to_colmap_string(&self) -> String {
        let mut s = format!("{} {} {}", self.model.name(), self.width, self.height);
        for p in &self.params {
            s.push_str(&format!(" {p:?}"));
        }
        s
    }

    /// Focal lengths (fx, fy) in pixels.
    pub fn focal(&self) -> (f64, f64) {
        match self.model {
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => {
                (self.params[0], self.params[0])
            }
            _ => (self.params[0], self.params[1]),
        }
    }

    /// Principal point (cx, cy) in COLMAP pixels.
    pub fn principal_point(&self) -> (f64, f64) {
        match self.model {
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => {
                (self.params[1], self.params[2])
            }
            _ => (self.params[2], self.params[3]),
        }
    }

    /// Mean focal length in pixels (to turn pixel thresholds into normalised ones).
    pub fn mean_focal(&self) -> f64 {
        let (fx, fy) = self.focal();
        0.5 * (fx + fy)
    }

    /// Projects a point in camera coordinates to pixels. `None` behind the camera or outside the
    /// model's valid region.
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if !(p_cam.z > 0.0) {
            return None;
        }
        let (fx, fy) = self.focal();
        let (cx, cy) = self.principal_point();
        Some(Vector2::new(fx * p_cam.x / p_cam.z + cx, fy * p_cam.y / p_cam.z + cy))
    }

    /// Unprojects a pixel to a unit bearing vector in camera coordinates. `None` when the
    /// undistortion does not converge or the pixel is outside the valid region.
    pub fn unproject(&self, px: &Vector2<f64>) -> Option<Vector3<f64>> {
        let (fx, fy) = self.focal();
        let (cx, cy) = self.principal_point();
        Some(Vector3::new((px.x - cx) / fx, (px.y - cy) / fy, 1.0).normalize())
    }

    /// The same camera for an image scaled by `s` (focal lengths and principal point scaled in
    /// the COLMAP pixel convention; distortion unchanged).
    pub fn scaled(&self, s: f64) -> Result<Camera> {
        if !(s > 0.0 && s.is_finite()) {
            return Err(Error::invalid(format!("scale {s} must be positive")));
        }
        let w = ((self.width as f64) * s).round().max(1.0) as u32;
        let h = ((self.height as f64) * s).round().max(1.0) as u32;
        let sx = w as f64 / self.width as f64;
        let sy = h as f64 / self.height as f64;
        let mut p = self.params.clone();
        match self.model {
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => {
                p[0] *= 0.5 * (sx + sy);
                p[1] *= sx;
                p[2] *= sy;
            }
            _ => {
                p[0] *= sx;
                p[1] *= sy;
                p[2] *= sx;
                p[3] *= sy;
            }
        }
        Camera::new(self.model, w, h, p)
    }
}
