//! OpenCV interop: camera matrix + `distCoeffs` ↔ [`Camera`].
//!
//! OpenCV puts the centre of the top-left pixel at (0, 0), COLMAP at (0.5, 0.5), so
//! `cx_colmap = cx_opencv + 0.5` (same for cy); focal lengths and distortion are identical.
//! `distCoeffs` of the standard model are `k1 k2 p1 p2 [k3 [k4 k5 k6 [s1 s2 s3 s4 [τx τy]]]]`,
//! which is COLMAP's FULL_OPENCV order; `cv2.fisheye` uses `k1 k2 k3 k4`, COLMAP's OPENCV_FISHEYE.

use super::{Camera, CameraModel};
use crate::error::{ensure_finite, Error, Result};
use nalgebra::Matrix3;

/// Checks an OpenCV camera matrix (no skew, last row (0, 0, 1)) and returns fx, fy, cx, cy in
/// OpenCV pixels.
fn check_k(k: &Matrix3<f64>) -> Result<(f64, f64, f64, f64)> {
    ensure_finite("camera matrix", k.as_slice())?;
    if k[(0, 1)] != 0.0 {
        return Err(Error::Unsupported(format!(
            "camera matrix with skew {} (COLMAP models have none)",
            k[(0, 1)]
        )));
    }
    if k[(1, 0)] != 0.0 || k[(2, 0)] != 0.0 || k[(2, 1)] != 0.0 || (k[(2, 2)] - 1.0).abs() > 1e-12 {
        return Err(Error::invalid(format!(
            "camera matrix must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got rows {:?} {:?}",
            [k[(1, 0)], k[(1, 1)], k[(1, 2)]],
            [k[(2, 0)], k[(2, 1)], k[(2, 2)]]
        )));
    }
    Ok((k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]))
}

impl Camera {
    /// A camera from OpenCV's camera matrix and `distCoeffs` (0, 4, 5, 8, 12 or 14 values) of
    /// the standard (non-fisheye) model. Picks the simplest COLMAP model that represents it
    /// exactly: PINHOLE when all coefficients are zero, OPENCV when only k1 k2 p1 p2 are
    /// non-zero, FULL_OPENCV otherwise (k4..k6 = 0 for 5 coefficients). The thin-prism
    /// s1..s4 and tilt τx τy of 12/14 coefficients have no COLMAP counterpart: they must be
    /// zero, else `Error::Unsupported`.
    pub fn from_opencv(k: &Matrix3<f64>, dist: &[f64], width: u32, height: u32) -> Result<Camera> {
        let (fx, fy, cx, cy) = check_k(k)?;
        ensure_finite("distortion coefficients", dist)?;
        if !matches!(dist.len(), 0 | 4 | 5 | 8 | 12 | 14) {
            return Err(Error::invalid(format!(
                "OpenCV distCoeffs must have 0, 4, 5, 8, 12 or 14 values, got {}",
                dist.len()
            )));
        }
        if dist.len() > 8 && dist[8..].iter().any(|&c| c != 0.0) {
            return Err(Error::Unsupported(format!(
                "OpenCV thin-prism/tilt coefficients {:?} (no COLMAP model has them)",
                &dist[8..]
            )));
        }
        let mut d = [0.0; 8];
        d[..dist.len().min(8)].copy_from_slice(&dist[..dist.len().min(8)]);
        let (cx, cy) = (cx + 0.5, cy + 0.5);
        if d.iter().all(|&c| c == 0.0) {
            Camera::new(CameraModel::Pinhole, width, height, vec![fx, fy, cx, cy])
        } else if d[4..].iter().all(|&c| c == 0.0) {
            Camera::new(
                CameraModel::OpenCv,
                width,
                height,
                vec![fx, fy, cx, cy, d[0], d[1], d[2], d[3]],
            )
        } else {
            let mut p = vec![fx, fy, cx, cy];
            p.extend_from_slice(&d);
            Camera::new(CameraModel::FullOpenCv, width, height, p)
        }
    }

    /// A camera from `cv2.fisheye`'s camera matrix and its 4 coefficients k1..k4
    /// (COLMAP's OPENCV_FISHEYE).
    pub fn from_opencv_fisheye(
        k: &Matrix3<f64>,
        dist: &[f64],
        width: u32,
        height: u32,
    ) -> Result<Camera> {
        let (fx, fy, cx, cy) = check_k(k)?;
        if dist.len() != 4 {
            return Err(Error::invalid(format!(
                "cv2.fisheye takes 4 coefficients, got {}",
                dist.len()
            )));
        }
        let p = vec![
            fx,
            fy,
            cx + 0.5,
            cy + 0.5,
            dist[0],
            dist[1],
            dist[2],
            dist[3],
        ];
        Camera::new(CameraModel::OpenCvFisheye, width, height, p)
    }

    /// OpenCV's camera matrix (pixel centres at integers) and distortion coefficients:
    /// empty for pinhole models, `k1 k2 p1 p2` for SIMPLE_RADIAL / RADIAL / OPENCV,
    /// `k1 k2 p1 p2 k3 k4 k5 k6` for FULL_OPENCV, and `k1 k2 k3 k4` for OPENCV_FISHEYE (to be
    /// used with `cv2.fisheye`).
    pub fn to_opencv(&self) -> (Matrix3<f64>, Vec<f64>) {
        let (fx, fy) = self.focal();
        let (cx, cy) = self.principal_point();
        let k = Matrix3::new(fx, 0.0, cx - 0.5, 0.0, fy, cy - 0.5, 0.0, 0.0, 1.0);
        let d = self.distortion_params();
        let dist = match self.model {
            CameraModel::SimplePinhole | CameraModel::Pinhole => vec![],
            CameraModel::SimpleRadial => vec![d.first().copied().unwrap_or(0.0), 0.0, 0.0, 0.0],
            CameraModel::Radial => {
                vec![
                    d.first().copied().unwrap_or(0.0),
                    d.get(1).copied().unwrap_or(0.0),
                    0.0,
                    0.0,
                ]
            }
            _ => d.to_vec(),
        };
        (k, dist)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opencv_round_trip_and_model_choice() {
        let k = Matrix3::new(800.0, 0.0, 319.5, 0.0, 810.0, 239.5, 0.0, 0.0, 1.0);
        let c = Camera::from_opencv(&k, &[], 640, 480).unwrap();
        assert_eq!(c.model, CameraModel::Pinhole);
        assert_eq!(c.principal_point(), (320.0, 240.0));
        let c = Camera::from_opencv(&k, &[-0.1, 0.01, 0.001, 0.002], 640, 480).unwrap();
        assert_eq!(c.model, CameraModel::OpenCv);
        assert_eq!(c.to_opencv(), (k, vec![-0.1, 0.01, 0.001, 0.002]));
        let c = Camera::from_opencv(&k, &[-0.1, 0.01, 0.001, 0.002, 0.003], 640, 480).unwrap();
        assert_eq!(c.model, CameraModel::FullOpenCv);
        assert_eq!(c.params[8..], [0.003, 0.0, 0.0, 0.0]);
        let d8 = [-0.1, 0.01, 0.001, 0.002, 0.003, 0.1, 0.01, 0.001];
        let c = Camera::from_opencv(&k, &d8, 640, 480).unwrap();
        assert_eq!(c.to_opencv(), (k, d8.to_vec()));
        let mut d14 = [0.0; 14];
        d14[..8].copy_from_slice(&d8);
        assert_eq!(Camera::from_opencv(&k, &d14, 640, 480).unwrap(), c);
        assert_eq!(Camera::from_opencv(&k, &d14[..12], 640, 480).unwrap(), c);
        d14[9] = 1e-3;
        assert!(matches!(
            Camera::from_opencv(&k, &d14, 640, 480),
            Err(Error::Unsupported(_))
        ));
        // Zero trailing terms reduce to the simpler model.
        let c = Camera::from_opencv(&k, &[0.0, 0.0, 0.0, 0.0, 0.0], 640, 480).unwrap();
        assert_eq!(c.model, CameraModel::Pinhole);
        // SIMPLE_RADIAL exports as 4 coefficients.
        let c = Camera::parse("SIMPLE_RADIAL 640 480 500 320 240 -0.1").unwrap();
        assert_eq!(c.to_opencv().1, vec![-0.1, 0.0, 0.0, 0.0]);
        let f = Camera::from_opencv_fisheye(&k, &[0.1, 0.01, 0.001, 0.0001], 640, 480).unwrap();
        assert_eq!(f.model, CameraModel::OpenCvFisheye);
        assert_eq!(f.to_opencv(), (k, vec![0.1, 0.01, 0.001, 0.0001]));
    }

    #[test]
    fn opencv_bad_input() {
        let k = Matrix3::new(800.0, 0.0, 319.5, 0.0, 810.0, 239.5, 0.0, 0.0, 1.0);
        assert!(Camera::from_opencv(&k, &[0.1, 0.2, 0.3], 640, 480).is_err());
        assert!(Camera::from_opencv(&k, &[0.1, f64::NAN, 0.3, 0.0], 640, 480).is_err());
        assert!(Camera::from_opencv(&k, &[], 0, 480).is_err());
        let mut skew = k;
        skew[(0, 1)] = 1.0;
        assert!(matches!(
            Camera::from_opencv(&skew, &[], 640, 480),
            Err(Error::Unsupported(_))
        ));
        let mut bad = k;
        bad[(2, 2)] = 2.0;
        assert!(Camera::from_opencv(&bad, &[], 640, 480).is_err());
        bad = k;
        bad[(0, 0)] = f64::INFINITY;
        assert!(Camera::from_opencv(&bad, &[], 640, 480).is_err());
        assert!(Camera::from_opencv_fisheye(&k, &[0.1], 640, 480).is_err());
    }
}
