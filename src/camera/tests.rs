//! Unit tests of the camera models: round trips, Jacobians, valid regions, parsing, bad input.

use super::*;

/// SplitMix64: a tiny seeded generator so the tests are deterministic.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
}

/// Angle between two vectors, accurate near zero (acos is not).
fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// One realistic camera of every model, plus strongly distorted ones.
fn cameras() -> Vec<Camera> {
    let c = |s: &str| Camera::parse(s).unwrap();
    vec![
        c("SIMPLE_PINHOLE 640 480 500 320.5 240.5"),
        c("PINHOLE 640 480 500 510 320.5 240.5"),
        c("SIMPLE_RADIAL 640 480 500 320 240 -0.08"),
        c("SIMPLE_RADIAL 640 480 500 320 240 0.12"),
        c("RADIAL 640 480 500 320 240 -0.1 0.02"),
        c("OPENCV 1280 960 1000 1010 640.3 480.7 -0.12 0.03 0.001 -0.0015"),
        c("FULL_OPENCV 1280 960 1000 1010 640.3 480.7 -0.2 0.05 0.0008 -0.0012 -0.01 0.1 0.01 0.002"),
        c("OPENCV_FISHEYE 1280 960 400 402 640 480 0.05 -0.01 0.002 -0.0003"),
        c("OPENCV_FISHEYE 1280 960 400 402 640 480 0 0 0 0"),
        // Strong barrel distortion: the valid region ends inside the image diagonal.
        c("SIMPLE_RADIAL 1000 1000 500 500 500 -0.3"),
        c("OPENCV 1000 1000 500 500 500 500 -0.35 0.05 0.002 0.001"),
    ]
}

/// Random points in front of the camera inside 95 % of the valid region (and the image).
fn sample_points(cam: &Camera, rng: &mut Rng, n: usize) -> Vec<Vector3<f64>> {
    let vr = cam.valid_region();
    let mut out = Vec::new();
    while out.len() < n {
        let px = Vector2::new(
            rng.range(0.0, cam.width as f64),
            rng.range(0.0, cam.height as f64),
        );
        let (fx, fy) = cam.focal();
        let (cx, cy) = cam.principal_point();
        let rd = ((px.x - cx) / fx).hypot((px.y - cy) / fy);
        if rd > 0.95 * vr.max_distorted {
            continue;
        }
        let b = cam
            .unproject(&px)
            .expect("pixel inside valid region unprojects");
        out.push(b * rng.range(0.5, 50.0));
    }
    out
}

#[test]
fn project_unproject_round_trip_every_model() {
    let mut rng = Rng(7);
    for cam in cameras() {
        for p in sample_points(&cam, &mut rng, 300) {
            let px = cam
                .project(&p)
                .unwrap_or_else(|| panic!("{:?} {p:?}", cam.model));
            let b = cam.unproject(&px).unwrap();
            let ang = angle(&b, &p);
            assert!(ang < 1e-11, "{} angle {ang}", cam.to_colmap_string());
            let px2 = cam.project(&b).unwrap();
            assert!(
                (px2 - px).norm() < 1e-8,
                "{} px {}",
                cam.to_colmap_string(),
                (px2 - px).norm()
            );
            if p.z > 0.0 {
                let n = cam.unproject_normalized(&px).unwrap();
                assert!((n - Vector2::new(p.x / p.z, p.y / p.z)).norm() < 1e-10 * (1.0 + n.norm()));
            }
        }
    }
}

#[test]
fn jacobian_matches_finite_differences() {
    let mut rng = Rng(11);
    for cam in cameras() {
        for p in sample_points(&cam, &mut rng, 50) {
            let (px, j) = cam.project_with_jacobian(&p).unwrap();
            assert!((px - cam.project(&p).unwrap()).norm() < 1e-12 * (1.0 + px.norm()));
            for c in 0..3 {
                let h = 1e-6 * p.norm();
                let mut a = p;
                let mut b = p;
                a[c] += h;
                b[c] -= h;
                let d = (cam.project(&a).unwrap() - cam.project(&b).unwrap()) / (2.0 * h);
                let jc = j.column(c);
                let err = (d - jc).norm();
                assert!(
                    err < 1e-5 * (1.0 + jc.norm()),
                    "{} col {c}: fd {d:?} vs {jc:?}",
                    cam.to_colmap_string()
                );
            }
        }
    }
    // The fisheye on (and next to) the axis uses the first-order branch.
    let cam = Camera::parse("OPENCV_FISHEYE 640 480 300 300 320 240 0.1 0.01 0 0").unwrap();
    let (_, j) = cam
        .project_with_jacobian(&Vector3::new(0.0, 0.0, 2.0))
        .unwrap();
    assert!((j[(0, 0)] - 150.0).abs() < 1e-9 && (j[(1, 1)] - 150.0).abs() < 1e-9);
}

#[test]
fn distortion_formulas_match_colmap() {
    // Hand-evaluated COLMAP formulas at one point, independent of the implementation.
    let (u, v) = (0.3_f64, -0.2_f64);
    let r2 = u * u + v * v;
    let cam = Camera::parse("OPENCV 100 100 100 110 50 60 -0.1 0.01 0.002 -0.003").unwrap();
    let radial = -0.1 * r2 + 0.01 * r2 * r2;
    let du = u * radial + 2.0 * 0.002 * u * v + -0.003 * (r2 + 2.0 * u * u);
    let dv = v * radial + 2.0 * -0.003 * u * v + 0.002 * (r2 + 2.0 * v * v);
    let px = cam.project(&Vector3::new(u, v, 1.0)).unwrap();
    assert!((px - Vector2::new(100.0 * (u + du) + 50.0, 110.0 * (v + dv) + 60.0)).norm() < 1e-12);

    let cam =
        Camera::parse("OPENCV_FISHEYE 100 100 100 110 50 60 0.1 -0.02 0.003 -0.0004").unwrap();
    let r = r2.sqrt();
    let t = r.atan();
    let t2 = t * t;
    let td = t * (1.0 + 0.1 * t2 - 0.02 * t2 * t2 + 0.003 * t2.powi(3) - 0.0004 * t2.powi(4));
    let px = cam.project(&Vector3::new(2.0 * u, 2.0 * v, 2.0)).unwrap();
    assert!(
        (px - Vector2::new(100.0 * u * td / r + 50.0, 110.0 * v * td / r + 60.0)).norm() < 1e-12
    );

    let cam = Camera::parse(
        "FULL_OPENCV 100 100 100 110 50 60 -0.1 0.01 0.002 -0.003 0.001 0.05 0.004 0.0001",
    )
    .unwrap();
    let num = 1.0 - 0.1 * r2 + 0.01 * r2 * r2 + 0.001 * r2.powi(3);
    let den = 1.0 + 0.05 * r2 + 0.004 * r2 * r2 + 0.0001 * r2.powi(3);
    let rho = num / den;
    let x = u * rho + 2.0 * 0.002 * u * v + -0.003 * (r2 + 2.0 * u * u);
    let y = v * rho + 2.0 * -0.003 * u * v + 0.002 * (r2 + 2.0 * v * v);
    let px = cam.project(&Vector3::new(u, v, 1.0)).unwrap();
    assert!((px - Vector2::new(100.0 * x + 50.0, 110.0 * y + 60.0)).norm() < 1e-12);
}

#[test]
fn valid_region_of_strong_distortion() {
    // SIMPLE_RADIAL: d/dr (r + k r³) = 1 + 3 k r² vanishes at r = √(−1/(3k)).
    let cam = Camera::parse("SIMPLE_RADIAL 1000 1000 500 500 500 -0.3").unwrap();
    let vr = cam.valid_region();
    let r_max = (1.0_f64 / 0.9).sqrt();
    assert!((vr.max_undistorted - r_max).abs() < 1e-9, "{vr:?}");
    assert!((vr.max_distorted - r_max * (1.0 - 0.3 * r_max * r_max)).abs() < 1e-9);
    // Inside: fine; beyond the turning point: None, although the formula would give a pixel.
    assert!(cam.project(&Vector3::new(0.99 * r_max, 0.0, 1.0)).is_some());
    assert!(cam.project(&Vector3::new(1.01 * r_max, 0.0, 1.0)).is_none());
    assert!(cam
        .project_with_jacobian(&Vector3::new(1.01 * r_max, 0.0, 1.0))
        .is_none());
    // A pixel beyond the largest distorted radius has no ray.
    let far = Vector2::new(500.0 + 500.0 * vr.max_distorted * 1.01, 500.0);
    assert!(cam.unproject(&far).is_none());
    assert!(cam.unproject_normalized(&far).is_none());
    let near = Vector2::new(500.0 + 500.0 * vr.max_distorted * 0.99, 500.0);
    assert!(cam.unproject(&near).is_some());

    // Fisheye with negative k1: θ_d' = 1 + 3 k1 θ² vanishes at θ = √(−1/(3 k1)).
    let cam = Camera::parse("OPENCV_FISHEYE 1000 1000 300 300 500 500 -0.2 0 0 0").unwrap();
    let t_max = (1.0_f64 / 0.6).sqrt();
    assert!((cam.valid_region().max_undistorted - t_max).abs() < 1e-9);
    let dir = |t: f64| Vector3::new(t.sin(), 0.0, t.cos());
    assert!(cam.project(&dir(0.99 * t_max)).is_some());
    assert!(cam.project(&dir(1.01 * t_max)).is_none());

    // Undistorted pinhole: capped at 89.94°, NaN rejected.
    let cam = Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap();
    assert!(cam.project(&Vector3::new(2000.0, 0.0, 1.0)).is_none());
    assert!(cam.project(&Vector3::new(f64::NAN, 0.0, 1.0)).is_none());
    assert!(cam.unproject(&Vector2::new(f64::NAN, 1.0)).is_none());
}

#[test]
fn behind_camera() {
    for cam in cameras() {
        assert!(
            cam.project(&Vector3::new(0.1, 0.1, -1.0)).is_none()
                || cam.model == CameraModel::OpenCvFisheye
        );
        assert!(cam.project(&Vector3::new(0.0, 0.0, 0.0)).is_none());
        assert!(
            cam.project(&Vector3::new(0.0, 0.0, -1.0)).is_none(),
            "{:?}",
            cam.model
        );
    }
    // An equidistant fisheye sees past 90°: θ_max = π, so a point slightly behind projects and
    // unprojects to a ray with z < 0, which has no normalised coordinates.
    let cam = Camera::parse("OPENCV_FISHEYE 2000 2000 300 300 1000 1000 0 0 0 0").unwrap();
    let p = Vector3::new(1.0, 0.5, -0.2);
    let px = cam.project(&p).unwrap();
    let b = cam.unproject(&px).unwrap();
    assert!(angle(&b, &p) < 1e-12 && b.z < 0.0);
    assert!(cam.unproject_normalized(&px).is_none());
}

#[test]
fn newton_reports_failure_instead_of_garbage() {
    // Extreme tangential distortion folds the map: either we return a consistent ray or None.
    let cam = Camera::parse("OPENCV 1000 1000 500 500 500 500 -0.5 0.2 0.2 -0.2").unwrap();
    let mut rng = Rng(3);
    let mut none = 0;
    for _ in 0..500 {
        let px = Vector2::new(rng.range(-500.0, 1500.0), rng.range(-500.0, 1500.0));
        match cam.unproject(&px) {
            Some(b) => {
                let back = cam.project(&b).unwrap();
                assert!((back - px).norm() < 1e-8, "{px:?} -> {back:?}");
            }
            None => none += 1,
        }
    }
    assert!(none > 0, "far pixels of a folded map must be rejected");
}

#[test]
fn parse_and_write_round_trip() {
    for cam in cameras() {
        let s = cam.to_colmap_string();
        let back = Camera::parse(&s).unwrap();
        assert_eq!(back, cam);
    }
    let cam = Camera::parse("OPENCV 640 480 500.123456789012 501 320 240 -0.1 1e-17 0 0").unwrap();
    assert_eq!(Camera::parse(&cam.to_colmap_string()).unwrap(), cam);
}

#[test]
fn bad_input_is_an_error() {
    let bad = [
        "PINHOLE 640 480 500 NaN 320 240",
        "PINHOLE 640 480 500 inf 320 240",
        "PINHOLE 640 480 500 500 320",
        "PINHOLE 640 480 500 500 320 240 1",
        "PINHOLE 0 480 500 500 320 240",
        "PINHOLE 640 0 500 500 320 240",
        "PINHOLE -640 480 500 500 320 240",
        "PINHOLE 640 480 -500 500 320 240",
        "FOO 640 480 500 500 320 240",
        "SIMPLE_RADIAL 640 480 500 320 240 x",
        "",
        "OPENCV 640",
    ];
    for s in bad {
        assert!(Camera::parse(s).is_err(), "{s:?} must fail");
    }
    assert!(matches!(
        Camera::parse("THIN_PRISM_FISHEYE 640 480 1 2 3"),
        Err(Error::Unsupported(_))
    ));
    assert!(Camera::new(
        CameraModel::Radial,
        10,
        10,
        vec![1.0, 2.0, 3.0, f64::NAN, 0.0]
    )
    .is_err());
    // A hand-built camera with the wrong parameter count never panics.
    let broken = Camera {
        model: CameraModel::FullOpenCv,
        width: 10,
        height: 10,
        params: vec![1.0, 1.0],
    };
    assert!(broken.project(&Vector3::new(0.0, 0.0, 1.0)).is_none());
    assert!(broken.unproject(&Vector2::new(1.0, 1.0)).is_none());
    assert!(broken
        .project_with_jacobian(&Vector3::new(0.0, 0.0, 1.0))
        .is_none());
    assert!(broken.principal_point().0.is_nan());
    let _ = broken.valid_region();
}

#[test]
fn distortion_flags() {
    assert!(Camera::parse("PINHOLE 10 10 5 5 5 5").unwrap().is_pinhole());
    assert!(Camera::parse("OPENCV 10 10 5 5 5 5 0 0 0 0")
        .unwrap()
        .is_pinhole());
    assert!(Camera::parse("OPENCV 10 10 5 5 5 5 0 0 0 1e-4")
        .unwrap()
        .has_distortion());
    assert!(Camera::parse("OPENCV_FISHEYE 10 10 5 5 5 5 0 0 0 0")
        .unwrap()
        .has_distortion());
    let c = Camera::parse("RADIAL 10 10 5 4 3 0.1 0.2").unwrap();
    assert_eq!(c.distortion_params(), &[0.1, 0.2]);
    assert_eq!(
        c.k_matrix(),
        Matrix3::new(5.0, 0.0, 4.0, 0.0, 5.0, 3.0, 0.0, 0.0, 1.0)
    );
}
