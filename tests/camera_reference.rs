//! Camera models against the real references: OpenCV (`cv2.projectPoints`,
//! `cv2.undistortPointsIter`, `cv2.fisheye.*`) and mrcal (`mrcal.project`, `mrcal.unproject`,
//! `mrcal.cameramodel` files in both directions). Data goes through temp files; numbers are
//! written in shortest round-trip form on both sides.

mod common;

use nalgebra::{Matrix3, Vector2, Vector3};
use renderloc::camera::mrcal::read_mrcal_file;
use renderloc::{Camera, CameraModel};
use std::fmt::Write as _;

const PROJ_TOL_PX: f64 = 1e-6;
const UNPROJ_TOL_RAD: f64 = 1e-6;

/// SplitMix64, seeded.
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

/// Random pixels inside the image and `frac` of the valid region, with points on their rays.
fn samples(cam: &Camera, rng: &mut Rng, n: usize, frac: f64) -> Vec<(Vector3<f64>, Vector2<f64>)> {
    samples_capped(cam, rng, n, frac, f64::INFINITY)
}

/// As [`samples`], with the unprojected pixels also within distorted radius `rd_cap`.
fn samples_capped(
    cam: &Camera,
    rng: &mut Rng,
    n: usize,
    frac: f64,
    rd_cap: f64,
) -> Vec<(Vector3<f64>, Vector2<f64>)> {
    let vr = cam.valid_region();
    let (fx, fy) = cam.focal();
    let (cx, cy) = cam.principal_point();
    let mut out = Vec::new();
    while out.len() < n {
        let q = Vector2::new(
            rng.range(0.0, cam.width as f64),
            rng.range(0.0, cam.height as f64),
        );
        if ((q.x - cx) / fx).hypot((q.y - cy) / fy) > frac * vr.max_distorted {
            continue;
        }
        let b = cam
            .unproject(&q)
            .expect("unproject inside the valid region");
        if b.z <= 0.05 {
            continue; // OpenCV's and mrcal's perspective maps need z > 0
        }
        // Independent pixel for the unprojection check; the 3-D point is from another pixel.
        let q2 = Vector2::new(
            rng.range(0.0, cam.width as f64),
            rng.range(0.0, cam.height as f64),
        );
        let rd2 = ((q2.x - cx) / fx).hypot((q2.y - cy) / fy);
        if rd2 > frac * vr.max_distorted || rd2 > rd_cap {
            continue;
        }
        match cam.unproject(&q2) {
            Some(b2) if b2.z > 0.05 => out.push((b * rng.range(0.3, 80.0), q2)),
            _ => continue,
        }
    }
    out
}

fn nums(line: &str) -> Vec<f64> {
    line.split_whitespace()
        .map(|t| t.parse::<f64>().unwrap_or_else(|_| panic!("number {t:?}")))
        .collect()
}

fn fmt_list(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:?}"))
        .collect::<Vec<_>>()
        .join(" ")
}

const CV_SCRIPT: &str = r#"
import sys, numpy as np, cv2
lines = open(sys.argv[1]).read().split('\n')
i = 0
ncam = int(lines[i]); i += 1
crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 2000, 1e-16)
for c in range(ncam):
    kind = lines[i].strip(); i += 1
    K = np.array([float(x) for x in lines[i].split()]).reshape(3, 3); i += 1
    D = np.array([float(x) for x in lines[i].split()], dtype=np.float64); i += 1
    if D.size == 0:
        D = np.zeros(4)
    n = int(lines[i]); i += 1
    d = np.array([[float(x) for x in lines[i + j].split()] for j in range(n)]); i += n
    X = d[:, :3].copy(); q = d[:, 3:5].copy()
    z = np.zeros((3, 1))
    if kind == 'fisheye':
        proj, _ = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), z, z, K, D)
        # cv2.fisheye marks points whose Newton step never drops below eps as invalid, so
        # its eps must be reachable (1e-13 rad in theta).
        fcrit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-13)
        und = cv2.fisheye.undistortPoints(q.reshape(-1, 1, 2), K, D, criteria=fcrit)
    else:
        proj, _ = cv2.projectPoints(X, z, z, K, D)
        und = cv2.undistortPointsIter(q.reshape(-1, 1, 2), K, D, None, None, crit)
    for a, b in zip(proj.reshape(-1, 2), und.reshape(-1, 2)):
        print(repr(float(a[0])), repr(float(a[1])), repr(float(b[0])), repr(float(b[1])))
"#;

#[test]
fn opencv_project_and_undistort_every_model() {
    let cams = [
        ("SIMPLE_PINHOLE 640 480 500 320.5 240.5", 1.0),
        ("PINHOLE 640 480 500 510 321.3 239.1", 1.0),
        ("SIMPLE_RADIAL 640 480 500 320 240 -0.08", 1.0),
        ("RADIAL 640 480 500 320 240 -0.1 0.02", 1.0),
        ("OPENCV 1280 960 1000 1010 640.3 480.7 -0.12 0.03 0.001 -0.0015", 1.0),
        ("FULL_OPENCV 1280 960 1000 1010 640.3 480.7 -0.2 0.05 0.0008 -0.0012 -0.01 0.1 0.01 0.002", 1.0),
        ("FULL_OPENCV 1280 960 1000 1010 640.3 480.7 -0.2 0.05 0.0008 -0.0012 0.01 0 0 0", 1.0),
        // Strong barrel distortion: compared inside 90 % of the valid region.
        ("SIMPLE_RADIAL 1000 1000 500 500 500 -0.3", 0.9),
        ("OPENCV_FISHEYE 1280 960 400 402 640 480 0.05 -0.01 0.002 -0.0003", 1.0),
        ("OPENCV_FISHEYE 1280 960 300 300 640 480 -0.02 0.003 0 0", 1.0),
    ];
    let n = 200;
    let mut rng = Rng(2024);
    let mut input = format!("{}\n", cams.len());
    let mut all = Vec::new();
    for (s, frac) in cams {
        let cam = Camera::parse(s).unwrap();
        let (k, d) = cam.to_opencv();
        // The camera rebuilt from OpenCV's representation is the one compared.
        let cv_cam = if cam.model == CameraModel::OpenCvFisheye {
            Camera::from_opencv_fisheye(&k, &d, cam.width, cam.height).unwrap()
        } else {
            Camera::from_opencv(&k, &d, cam.width, cam.height).unwrap()
        };
        // cv2.fisheye.undistortPoints clamps θ_d to π/2 (its domain, not ours): its
        // unprojection is compared below that; its projection everywhere.
        let rd_cap = if cam.model == CameraModel::OpenCvFisheye {
            1.55
        } else {
            f64::INFINITY
        };
        let pts = samples_capped(&cv_cam, &mut rng, n, frac, rd_cap);
        for (x, _) in &pts {
            let a = cam.project(x).unwrap();
            let b = cv_cam.project(x).unwrap();
            assert!(
                (a - b).norm() < 1e-9,
                "{s}: from_opencv(to_opencv) changes the projection"
            );
        }
        let kind = if cam.model == CameraModel::OpenCvFisheye {
            "fisheye"
        } else {
            "std"
        };
        let kt = k.transpose(); // row-major for numpy
        writeln!(
            input,
            "{kind}\n{}\n{}\n{}",
            fmt_list(kt.as_slice()),
            fmt_list(&d),
            pts.len()
        )
        .unwrap();
        for (x, q) in &pts {
            // OpenCV pixels: centre of the top-left pixel at (0, 0).
            writeln!(
                input,
                "{:?} {:?} {:?} {:?} {:?}",
                x.x,
                x.y,
                x.z,
                q.x - 0.5,
                q.y - 0.5
            )
            .unwrap();
        }
        all.push((s, cv_cam, pts));
    }
    let dir = common::scratch("camera_cv");
    let path = dir.join("in.txt");
    std::fs::write(&path, input).unwrap();
    let out = common::run_python(CV_SCRIPT, &[path.to_str().unwrap()]);
    let mut lines = out.lines();
    for (s, cam, pts) in all {
        let (mut worst_px, mut worst_rad) = (0.0_f64, 0.0_f64);
        for (x, q) in &pts {
            let v = nums(lines.next().expect("python output line"));
            let ours = cam.project(x).unwrap();
            let e_px = (ours - Vector2::new(v[0] + 0.5, v[1] + 0.5)).norm();
            let ref_ray = Vector3::new(v[2], v[3], 1.0);
            let e_rad = cam
                .unproject(q)
                .unwrap()
                .cross(&ref_ray)
                .norm()
                .atan2(cam.unproject(q).unwrap().dot(&ref_ray));
            worst_px = worst_px.max(e_px);
            worst_rad = worst_rad.max(e_rad);
        }
        eprintln!("{s}: max |proj - cv2| = {worst_px:.3e} px, max angle(unproj, cv2) = {worst_rad:.3e} rad");
        assert!(
            worst_px <= PROJ_TOL_PX,
            "{s}: projection off by {worst_px} px"
        );
        assert!(
            worst_rad <= UNPROJ_TOL_RAD,
            "{s}: unprojection off by {worst_rad} rad"
        );
    }
    assert!(lines.next().is_none(), "extra python output");
}

#[test]
fn opencv_camera_from_cv2_calibration_matrix() {
    // cv2 builds K through its own API (getDefaultNewCameraMatrix with the centre at
    // ((W-1)/2, (H-1)/2) in OpenCV pixels); we must read it as the image centre in COLMAP's.
    let out = common::run_python(
        r#"
import numpy as np, cv2
K = np.array([[700., 0, 0], [0, 700., 0], [0, 0, 1]])
N = cv2.getDefaultNewCameraMatrix(K, (641, 481), True)
print(' '.join(repr(float(x)) for x in N.ravel()))
"#,
        &[],
    );
    let v = nums(out.trim());
    let k = Matrix3::from_row_slice(&v);
    let cam = Camera::from_opencv(&k, &[], 641, 481).unwrap();
    assert_eq!(
        cam.principal_point(),
        (320.5, 240.5),
        "the image centre in COLMAP pixels is (W/2, H/2)"
    );
}

const MRCAL_READ_OURS: &str = r#"
import sys, numpy as np, mrcal
for line in open(sys.argv[1]):
    path, data = line.split()
    m = mrcal.cameramodel(path)
    lm, intr = m.intrinsics()
    d = np.loadtxt(data, ndmin=2)
    p = mrcal.project(d[:, :3], lm, intr)
    v = mrcal.unproject(d[:, 3:5].copy(), lm, intr, normalize=True)
    print('MODEL', lm, len(intr), *[repr(float(x)) for x in intr], *[int(x) for x in m.imagersize()],
          *[repr(float(x)) for x in m.extrinsics_rt_fromref()])
    for a, b in zip(p, v):
        print(*[repr(float(x)) for x in (*a, *b)])
"#;

#[test]
fn mrcal_reads_our_files_and_agrees_on_projection() {
    let cams = [
        ("PINHOLE 1280 960 1000 1010 640.3 480.7", "LENSMODEL_PINHOLE"),
        ("SIMPLE_RADIAL 640 480 500 320 240 -0.08", "LENSMODEL_OPENCV4"),
        ("RADIAL 640 480 500 320 240 -0.1 0.02", "LENSMODEL_OPENCV4"),
        ("OPENCV 1280 960 1000 1010 640.3 480.7 -0.12 0.03 0.001 -0.0015", "LENSMODEL_OPENCV4"),
        ("FULL_OPENCV 1280 960 1000 1010 640.3 480.7 -0.2 0.05 0.0008 -0.0012 0.01 0 0 0", "LENSMODEL_OPENCV5"),
        ("FULL_OPENCV 1280 960 1000 1010 640.3 480.7 -0.2 0.05 0.0008 -0.0012 -0.01 0.1 0.01 0.002", "LENSMODEL_OPENCV8"),
        ("SIMPLE_RADIAL 1000 1000 500 500 500 -0.3", "LENSMODEL_OPENCV4"),
    ];
    let dir = common::scratch("camera_mrcal_ours");
    let mut rng = Rng(99);
    let mut list = String::new();
    let mut all = Vec::new();
    for (i, (s, lm)) in cams.iter().enumerate() {
        let cam = Camera::parse(s).unwrap();
        let mut model = renderloc::camera::mrcal::MrcalModel::new(cam.clone());
        model.rt_cam_ref = [0.1, -0.2, 0.3, 1.5, -2.5, 3.25 + i as f64];
        let mpath = dir.join(format!("ours{i}.cameramodel"));
        model.write(&mpath).unwrap();
        assert!(std::fs::read_to_string(&mpath).unwrap().contains(lm));
        let pts = samples(&cam, &mut rng, 100, 0.9);
        let mut data = String::new();
        for (x, q) in &pts {
            writeln!(
                data,
                "{:?} {:?} {:?} {:?} {:?}",
                x.x,
                x.y,
                x.z,
                q.x - 0.5,
                q.y - 0.5
            )
            .unwrap();
        }
        let dpath = dir.join(format!("ours{i}.txt"));
        std::fs::write(&dpath, data).unwrap();
        writeln!(list, "{} {}", mpath.display(), dpath.display()).unwrap();
        all.push((s, lm, model, pts));
    }
    let lpath = dir.join("list.txt");
    std::fs::write(&lpath, list).unwrap();
    let out = common::run_python(MRCAL_READ_OURS, &[lpath.to_str().unwrap()]);
    let mut lines = out.lines();
    for (s, lm, model, pts) in all {
        let head: Vec<&str> = lines.next().unwrap().split_whitespace().collect();
        assert_eq!(head[0], "MODEL");
        assert_eq!(head[1], *lm, "{s}");
        let ni: usize = head[2].parse().unwrap();
        let rest: Vec<f64> = head[3..].iter().map(|t| t.parse().unwrap()).collect();
        let (k, d) = model.camera.to_opencv();
        let mut want = vec![k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]];
        want.extend_from_slice(&d[..ni - 4]);
        assert_eq!(
            &rest[..ni],
            &want[..],
            "{s}: intrinsics as mrcal reads them"
        );
        assert_eq!(
            &rest[ni..ni + 2],
            &[model.camera.width as f64, model.camera.height as f64]
        );
        for (a, b) in rest[ni + 2..].iter().zip(model.rt_cam_ref.iter()) {
            assert!((a - b).abs() < 1e-12, "{s}: extrinsics");
        }
        let (mut worst_px, mut worst_rad) = (0.0_f64, 0.0_f64);
        for (x, q) in &pts {
            let v = nums(lines.next().unwrap());
            let e_px =
                (model.camera.project(x).unwrap() - Vector2::new(v[0] + 0.5, v[1] + 0.5)).norm();
            let (ours, theirs) = (
                model.camera.unproject(q).unwrap(),
                Vector3::new(v[2], v[3], v[4]),
            );
            let e_rad = ours.cross(&theirs).norm().atan2(ours.dot(&theirs));
            worst_px = worst_px.max(e_px);
            worst_rad = worst_rad.max(e_rad);
        }
        eprintln!(
            "{s} ({lm}): max |proj - mrcal| = {worst_px:.3e} px, max angle = {worst_rad:.3e} rad"
        );
        assert!(
            worst_px <= PROJ_TOL_PX,
            "{s}: projection off by {worst_px} px"
        );
        assert!(
            worst_rad <= UNPROJ_TOL_RAD,
            "{s}: unprojection off by {worst_rad} rad"
        );
    }
}

const MRCAL_WRITE: &str = r#"
import sys, numpy as np, mrcal
rng = np.random.default_rng(12345)
out = sys.argv[1]
specs = [('LENSMODEL_PINHOLE', []),
         ('LENSMODEL_OPENCV4', [-0.1, 0.02, 0.001, -0.002]),
         ('LENSMODEL_OPENCV5', [-0.15, 0.04, 0.0005, 0.001, -0.008]),
         ('LENSMODEL_OPENCV8', [-0.2, 0.05, 0.0008, -0.0012, -0.01, 0.1, 0.01, 0.002])]
for i, (lm, d) in enumerate(specs):
    intr = np.array([rng.uniform(800, 1200), rng.uniform(800, 1200), rng.uniform(600, 680), rng.uniform(440, 520)]
                    + list(np.array(d) * rng.uniform(0.8, 1.2, len(d))))
    region = np.array([[10., 10.], [1269., 10.], [1269., 949.], [10., 949.], [10., 10.]])
    m = mrcal.cameramodel(intrinsics=(lm, intr), imagersize=np.array([1280, 960]),
                          extrinsics_rt_fromref=rng.uniform(-1, 1, 6), valid_intrinsics_region=region)
    path = f'{out}/mrcal{i}.cameramodel'
    m.write(path)
    m = mrcal.cameramodel(path)          # the values as stored in the file
    lm2, intr = m.intrinsics()
    X = np.column_stack((rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.4, 0.4, 50), np.ones(50))) * rng.uniform(1, 20, (50, 1))
    q = mrcal.project(X, lm2, intr)
    print('MODEL', path, lm2, *[repr(float(x)) for x in intr], '|', *[repr(float(x)) for x in m.extrinsics_rt_fromref()])
    print(*[repr(float(x)) for x in m.valid_intrinsics_region().ravel()])
    for x, p in zip(X, q):
        print(*[repr(float(v)) for v in (*x, *p)])
"#;

#[test]
fn we_read_files_written_by_mrcal() {
    let dir = common::scratch("camera_mrcal_theirs");
    let out = common::run_python(MRCAL_WRITE, &[dir.to_str().unwrap()]);
    let mut lines = out.lines().peekable();
    let mut models = 0;
    while let Some(head) = lines.next() {
        let tok: Vec<&str> = head.split_whitespace().collect();
        assert_eq!(tok[0], "MODEL");
        let bar = tok.iter().position(|t| *t == "|").unwrap();
        let intr: Vec<f64> = tok[3..bar].iter().map(|t| t.parse().unwrap()).collect();
        let rt: Vec<f64> = tok[bar + 1..].iter().map(|t| t.parse().unwrap()).collect();
        let m = read_mrcal_file(tok[1]).unwrap();
        let cam = &m.camera;
        assert_eq!((cam.width, cam.height), (1280, 960));
        let (k, d) = cam.to_opencv();
        let mut got = vec![k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]];
        got.extend_from_slice(&d);
        got.resize(intr.len().max(got.len()), 0.0);
        for (a, b) in got.iter().zip(intr.iter()) {
            assert!(
                (a - b).abs() <= 1e-12 * (1.0 + b.abs()),
                "{}: {got:?} vs {intr:?}",
                tok[2]
            );
        }
        assert_eq!(cam.principal_point(), (intr[2] + 0.5, intr[3] + 0.5));
        for (a, b) in m.rt_cam_ref.iter().zip(rt.iter()) {
            assert!((a - b).abs() < 1e-12);
        }
        let region = nums(lines.next().unwrap());
        let ours = m
            .valid_intrinsics_region
            .as_ref()
            .expect("valid_intrinsics_region");
        assert_eq!(ours.len() * 2, region.len());
        for (p, r) in ours.iter().zip(region.chunks(2)) {
            assert!((p[0] - (r[0] + 0.5)).abs() < 1e-9 && (p[1] - (r[1] + 0.5)).abs() < 1e-9);
        }
        let mut worst = 0.0_f64;
        while let Some(l) = lines.peek() {
            if l.starts_with("MODEL") {
                break;
            }
            let v = nums(lines.next().unwrap());
            let x = Vector3::new(v[0], v[1], v[2]);
            let e = (cam.project(&x).unwrap() - Vector2::new(v[3] + 0.5, v[4] + 0.5)).norm();
            worst = worst.max(e);
        }
        eprintln!("{}: max |proj - mrcal| = {worst:.3e} px", tok[2]);
        assert!(
            worst <= PROJ_TOL_PX,
            "{}: projection off by {worst} px",
            tok[2]
        );
        models += 1;
    }
    assert_eq!(models, 4);
}

#[test]
fn mrcal_unsupported_model_is_named() {
    let dir = common::scratch("camera_mrcal_unsupported");
    let path = dir.join("stereo.cameramodel");
    common::run_python(
        r#"
import sys, numpy as np, mrcal
m = mrcal.cameramodel(intrinsics=('LENSMODEL_STEREOGRAPHIC', np.array([500., 500., 320., 240.])), imagersize=np.array([640, 480]))
m.write(sys.argv[1])
"#,
        &[path.to_str().unwrap()],
    );
    match Camera::from_mrcal_file(&path) {
        Err(renderloc::Error::Unsupported(m)) => {
            assert!(m.contains("LENSMODEL_STEREOGRAPHIC"), "{m}")
        }
        other => panic!("expected Unsupported, got {other:?}"),
    }
}
