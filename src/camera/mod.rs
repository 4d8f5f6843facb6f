//! Camera models (COLMAP names and parameter order), projection and unprojection.
//!
//! Pixels are in the COLMAP convention: the centre of the top-left pixel is (0.5, 0.5).
//! Camera coordinates as OpenCV: +x right, +y down, +z forward.
//!
//! Every COLMAP model is projected with COLMAP's exact distortion formulas; unprojection inverts
//! them by Newton's method with the analytic Jacobian and reports failure. The valid region (where
//! the radial map is monotonic) is described in [`distortion`]. OpenCV and mrcal interop live in
//! [`opencv`] and [`mrcal`].

pub mod distortion;
pub mod mrcal;
pub mod opencv;

use crate::error::{Error, Result};
use distortion::{Fisheye, Persp, PERSPECTIVE_R_CAP};
use nalgebra::{Matrix2, Matrix2x3, Matrix3, Vector2, Vector3};

/// Where a camera model is invertible; see [`Camera::valid_region`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidRegion {
    /// Largest undistorted radius: ‖(x/z, y/z)‖ for perspective models, the angle θ (radians)
    /// from the optical axis for OPENCV_FISHEYE.
    pub max_undistorted: f64,
    /// Its image in distorted normalised coordinates ‖((px − c)/f)‖.
    pub max_distorted: f64,
    /// Largest angle from the optical axis, radians.
    pub max_angle_rad: f64,
}

#[derive(Clone, Copy)]
enum Lens {
    Pinhole,
    Persp(Persp),
    Fisheye(Fisheye),
}

#[derive(Clone, Copy)]
struct Intrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    lens: Lens,
}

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

/// Largest image side a camera may have, pixels: beyond any real sensor, and it keeps
/// `width · height` far from overflowing buffer sizes.
pub const MAX_CAMERA_SIDE: u32 = 1 << 16;

impl Camera {
    /// Validated constructor: parameter count, finite values, positive focal lengths and size.
    pub fn new(model: CameraModel, width: u32, height: u32, params: Vec<f64>) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::invalid(format!(
                "camera size {width}x{height} must be positive"
            )));
        }
        if width > MAX_CAMERA_SIDE || height > MAX_CAMERA_SIDE {
            return Err(Error::invalid(format!(
                "camera size {width}x{height} exceeds {MAX_CAMERA_SIDE} pixels per side"
            )));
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
        let cam = Camera {
            model,
            width,
            height,
            params,
        };
        let (fx, fy) = cam.focal();
        if !(fx > 0.0 && fy > 0.0) {
            return Err(Error::invalid(format!(
                "focal length must be positive, got {fx}, {fy}"
            )));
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
            return Err(Error::invalid(format!(
                "camera {s:?}: expected \"MODEL W H params…\""
            )));
        }
        let model = CameraModel::from_name(tok[0])?;
        let w: u32 = tok[1]
            .parse()
            .map_err(|_| Error::invalid(format!("camera width {:?}", tok[1])))?;
        let h: u32 = tok[2]
            .parse()
            .map_err(|_| Error::invalid(format!("camera height {:?}", tok[2])))?;
        let mut params = Vec::with_capacity(tok.len() - 3);
        for p in &tok[3..] {
            params.push(
                p.parse::<f64>()
                    .map_err(|_| Error::invalid(format!("camera parameter {p:?}")))?,
            );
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
                (self.param(0), self.param(0))
            }
            _ => (self.param(0), self.param(1)),
        }
    }

    /// Principal point (cx, cy) in COLMAP pixels.
    pub fn principal_point(&self) -> (f64, f64) {
        match self.model {
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => {
                (self.param(1), self.param(2))
            }
            _ => (self.param(2), self.param(3)),
        }
    }

    /// Parameter `i`, NaN when a hand-built camera lacks it (never panics).
    #[inline]
    fn param(&self, i: usize) -> f64 {
        self.params.get(i).copied().unwrap_or(f64::NAN)
    }

    /// Mean focal length in pixels (to turn pixel thresholds into normalised ones).
    pub fn mean_focal(&self) -> f64 {
        let (fx, fy) = self.focal();
        0.5 * (fx + fy)
    }

    /// Projects a point in camera coordinates to pixels (COLMAP convention) with the model's
    /// distortion. `None` behind the camera (z ≤ 0 for perspective models; for OPENCV_FISHEYE
    /// the angle θ = atan2(√(x²+y²), z) beyond the valid region) or outside the valid region
    /// (see [`Camera::valid_region`]). Pixels outside the image are still returned. No
    /// allocation; the valid region is memoised per thread.
    #[inline]
    pub fn project(&self, p_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        let i = self.intrinsics()?;
        let (xd, yd) = match i.lens {
            Lens::Pinhole | Lens::Persp(_) => {
                if !(p_cam.z > 0.0) {
                    return None;
                }
                let u = p_cam.x / p_cam.z;
                let v = p_cam.y / p_cam.z;
                let s = u * u + v * v;
                match i.lens {
                    Lens::Persp(d) => {
                        let r = distortion::valid_persp(&d).max_undistorted;
                        if !(s <= r * r) {
                            return None;
                        }
                        d.distort(u, v)
                    }
                    _ => {
                        if !(s <= PERSPECTIVE_R_CAP * PERSPECTIVE_R_CAP) {
                            return None;
                        }
                        (u, v)
                    }
                }
            }
            Lens::Fisheye(d) => {
                let rho = p_cam.x.hypot(p_cam.y);
                let theta = rho.atan2(p_cam.z);
                if !(theta <= distortion::valid_fisheye(&d).max_undistorted) {
                    return None;
                }
                if rho == 0.0 {
                    if !(p_cam.z > 0.0) {
                        return None;
                    }
                    (0.0, 0.0)
                } else {
                    let s = d.theta_d(theta).0 / rho;
                    (p_cam.x * s, p_cam.y * s)
                }
            }
        };
        Some(Vector2::new(i.fx * xd + i.cx, i.fy * yd + i.cy))
    }

    /// [`Camera::project`] and the Jacobian d pixel / d p_cam (2×3).
    pub fn project_with_jacobian(
        &self,
        p_cam: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let i = self.intrinsics()?;
        let (x, y, z) = (p_cam.x, p_cam.y, p_cam.z);
        let (pd, j) = match i.lens {
            Lens::Pinhole | Lens::Persp(_) => {
                if !(z > 0.0) {
                    return None;
                }
                let (u, v) = (x / z, y / z);
                let s = u * u + v * v;
                // d(u,v)/dp
                let a = Matrix2x3::new(1.0 / z, 0.0, -u / z, 0.0, 1.0 / z, -v / z);
                match i.lens {
                    Lens::Persp(d) => {
                        let r = distortion::valid_persp(&d).max_undistorted;
                        if !(s <= r * r) {
                            return None;
                        }
                        let ((xd, yd), jd) = d.distort_jac(u, v);
                        let jd = Matrix2::new(jd[0][0], jd[0][1], jd[1][0], jd[1][1]);
                        ((xd, yd), jd * a)
                    }
                    _ => {
                        if !(s <= PERSPECTIVE_R_CAP * PERSPECTIVE_R_CAP) {
                            return None;
                        }
                        ((u, v), a)
                    }
                }
            }
            Lens::Fisheye(d) => {
                let rho2 = x * x + y * y;
                let rho = rho2.sqrt();
                let theta = rho.atan2(z);
                if !(theta <= distortion::valid_fisheye(&d).max_undistorted) {
                    return None;
                }
                if rho <= 1e-9 * z.abs() {
                    // On the axis the map is the pinhole map to first order.
                    if !(z > 0.0) {
                        return None;
                    }
                    let s = if rho == 0.0 {
                        1.0 / z
                    } else {
                        d.theta_d(theta).0 / rho
                    };
                    let a = Matrix2x3::new(1.0 / z, 0.0, -x / (z * z), 0.0, 1.0 / z, -y / (z * z));
                    ((x * s, y * s), a)
                } else {
                    let (g, dg) = d.theta_d(theta);
                    let n2 = rho2 + z * z;
                    // ∇θ and ∇(x/ρ), ∇(y/ρ)
                    let gt = [z * x / (rho * n2), z * y / (rho * n2), -rho / n2];
                    let r3 = rho2 * rho;
                    let (ax, ay) = (x / rho, y / rho);
                    let gax = [y * y / r3, -x * y / r3, 0.0];
                    let gay = [-x * y / r3, x * x / r3, 0.0];
                    let mut j = Matrix2x3::zeros();
                    for c in 0..3 {
                        j[(0, c)] = dg * ax * gt[c] + g * gax[c];
                        j[(1, c)] = dg * ay * gt[c] + g * gay[c];
                    }
                    ((g * ax, g * ay), j)
                }
            }
        };
        let mut j = j;
        for c in 0..3 {
            j[(0, c)] *= i.fx;
            j[(1, c)] *= i.fy;
        }
        Some((Vector2::new(i.fx * pd.0 + i.cx, i.fy * pd.1 + i.cy), j))
    }

    /// Unprojects a pixel to a unit bearing vector in camera coordinates. `None` when the
    /// undistortion does not converge or the pixel is outside the valid region.
    pub fn unproject(&self, px: &Vector2<f64>) -> Option<Vector3<f64>> {
        let i = self.intrinsics()?;
        let xd = (px.x - i.cx) / i.fx;
        let yd = (px.y - i.cy) / i.fy;
        match i.lens {
            Lens::Pinhole | Lens::Persp(_) => {
                let (u, v) = self.undistort_perspective(&i, xd, yd)?;
                Some(Vector3::new(u, v, 1.0).normalize())
            }
            Lens::Fisheye(d) => {
                let rd = xd.hypot(yd);
                let theta = d.undistort_theta(rd, distortion::valid_fisheye(&d).max_undistorted)?;
                if rd == 0.0 {
                    return Some(Vector3::new(0.0, 0.0, 1.0));
                }
                let (st, ct) = theta.sin_cos();
                Some(Vector3::new(st * xd / rd, st * yd / rd, ct))
            }
        }
    }

    /// Unprojects a pixel to undistorted normalised coordinates (x/z, y/z). `None` as for
    /// [`Camera::unproject`], and for fisheye rays at or beyond 90° from the axis.
    pub fn unproject_normalized(&self, px: &Vector2<f64>) -> Option<Vector2<f64>> {
        let i = self.intrinsics()?;
        let xd = (px.x - i.cx) / i.fx;
        let yd = (px.y - i.cy) / i.fy;
        match i.lens {
            Lens::Pinhole | Lens::Persp(_) => {
                let (u, v) = self.undistort_perspective(&i, xd, yd)?;
                Some(Vector2::new(u, v))
            }
            Lens::Fisheye(_) => {
                let b = self.unproject(px)?;
                if !(b.z > 0.0) {
                    return None;
                }
                Some(Vector2::new(b.x / b.z, b.y / b.z))
            }
        }
    }

    fn undistort_perspective(&self, i: &Intrinsics, xd: f64, yd: f64) -> Option<(f64, f64)> {
        match i.lens {
            Lens::Persp(d) => {
                distortion::undistort_persp(&d, xd, yd, distortion::valid_persp(&d).max_undistorted)
            }
            _ => {
                if !(xd * xd + yd * yd <= PERSPECTIVE_R_CAP * PERSPECTIVE_R_CAP) {
                    return None;
                }
                Some((xd, yd))
            }
        }
    }

    /// The region where projection and unprojection are defined: the radial distortion map is
    /// strictly increasing up to its first turning point (see the `distortion` module docs).
    pub fn valid_region(&self) -> ValidRegion {
        let lens = match self.intrinsics() {
            Some(i) => i.lens,
            None => {
                return ValidRegion {
                    max_undistorted: 0.0,
                    max_distorted: 0.0,
                    max_angle_rad: 0.0,
                }
            }
        };
        match lens {
            Lens::Pinhole => ValidRegion {
                max_undistorted: PERSPECTIVE_R_CAP,
                max_distorted: PERSPECTIVE_R_CAP,
                max_angle_rad: PERSPECTIVE_R_CAP.atan(),
            },
            Lens::Persp(d) => {
                let v = distortion::valid_persp(&d);
                ValidRegion {
                    max_undistorted: v.max_undistorted,
                    max_distorted: v.max_distorted,
                    max_angle_rad: v.max_undistorted.atan(),
                }
            }
            Lens::Fisheye(d) => {
                let v = distortion::valid_fisheye(&d);
                ValidRegion {
                    max_undistorted: v.max_undistorted,
                    max_distorted: v.max_distorted,
                    max_angle_rad: v.max_undistorted,
                }
            }
        }
    }

    /// The distortion coefficients (the parameters after focal lengths and principal point).
    pub fn distortion_params(&self) -> &[f64] {
        let n = match self.model {
            CameraModel::SimplePinhole | CameraModel::SimpleRadial | CameraModel::Radial => 3,
            _ => 4,
        };
        self.params.get(n..).unwrap_or(&[])
    }

    /// Whether the model has a distortion that changes the projection: any non-zero
    /// coefficient, and always for OPENCV_FISHEYE (equidistant even with zero coefficients).
    pub fn has_distortion(&self) -> bool {
        self.model == CameraModel::OpenCvFisheye
            || self.distortion_params().iter().any(|&k| k != 0.0)
    }

    /// Whether the camera projects exactly like a pinhole (no effective distortion).
    pub fn is_pinhole(&self) -> bool {
        !self.has_distortion()
    }

    /// The 3×3 calibration matrix in the COLMAP pixel convention.
    pub fn k_matrix(&self) -> Matrix3<f64> {
        let (fx, fy) = self.focal();
        let (cx, cy) = self.principal_point();
        Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
    }

    /// Whether a pixel lies inside the image rectangle [0, W] × [0, H] (COLMAP convention).
    pub fn in_image(&self, px: &Vector2<f64>) -> bool {
        px.x >= 0.0 && px.y >= 0.0 && px.x <= self.width as f64 && px.y <= self.height as f64
    }

    /// Focal lengths, principal point and lens; `None` for a malformed parameter vector
    /// (the fields are public, so `project` must not index blindly).
    #[inline]
    fn intrinsics(&self) -> Option<Intrinsics> {
        let p = &self.params;
        if p.len() != self.model.num_params() {
            return None;
        }
        let persp = |k: [f64; 6], p1: f64, p2: f64| {
            if k.iter().all(|&c| c == 0.0) && p1 == 0.0 && p2 == 0.0 {
                Lens::Pinhole
            } else {
                Lens::Persp(Persp { k, p1, p2 })
            }
        };
        let z = 0.0;
        let (fx, fy, cx, cy, lens) = match self.model {
            CameraModel::SimplePinhole => (p[0], p[0], p[1], p[2], Lens::Pinhole),
            CameraModel::Pinhole => (p[0], p[1], p[2], p[3], Lens::Pinhole),
            CameraModel::SimpleRadial => {
                (p[0], p[0], p[1], p[2], persp([p[3], z, z, z, z, z], z, z))
            }
            CameraModel::Radial => (
                p[0],
                p[0],
                p[1],
                p[2],
                persp([p[3], p[4], z, z, z, z], z, z),
            ),
            CameraModel::OpenCv => (
                p[0],
                p[1],
                p[2],
                p[3],
                persp([p[4], p[5], z, z, z, z], p[6], p[7]),
            ),
            CameraModel::FullOpenCv => (
                p[0],
                p[1],
                p[2],
                p[3],
                persp([p[4], p[5], p[8], p[9], p[10], p[11]], p[6], p[7]),
            ),
            CameraModel::OpenCvFisheye => (
                p[0],
                p[1],
                p[2],
                p[3],
                Lens::Fisheye(Fisheye {
                    k: [p[4], p[5], p[6], p[7]],
                }),
            ),
        };
        Some(Intrinsics {
            fx,
            fy,
            cx,
            cy,
            lens,
        })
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

#[cfg(test)]
mod tests;
