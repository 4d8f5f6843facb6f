//! `renderloc render` / `renderloc height` end to end: the depth EXR is read back by the reference
//! OpenCV (`cv2.imread(..., IMREAD_UNCHANGED)`) as float32 and equals the library's render.

mod common;

use renderloc::render::{io, Map, MapOptions, RenderRequest};
use renderloc::{Camera, Pose};
use std::process::Command;

const POSE: &str = "0.746948938923 0.631497577460 -0.199405761509 0.059291100352 0.094984579 0.111890183 1.339039033";
const CAMERA: &str = "PINHOLE 640 480 525 525 320 240";

#[test]
fn render_cli_writes_exr_npy_png_that_opencv_reads() {
    let mesh = common::shared().join("data/fountain/mesh.ply");
    let dir = common::scratch("render_cli");
    let (png, exr, npy) = (dir.join("c.png"), dir.join("d.exr"), dir.join("d.npy"));
    let bin = env!("CARGO_BIN_EXE_renderloc");
    let out = Command::new(bin)
        .args(["render", "--map"])
        .arg(&mesh)
        .args(["--camera", CAMERA, "--pose", POSE, "--scale", "0.5", "--color"])
        .arg(&png)
        .arg("--depth")
        .arg(&exr)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = Command::new(bin)
        .args(["render", "--map"])
        .arg(&mesh)
        .args(["--camera", CAMERA, "--pose", POSE, "--scale", "0.5", "--depth"])
        .arg(&npy)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    // The library's own render at the same pose.
    let map = Map::load(&mesh, &MapOptions::default()).unwrap();
    let v: Vec<f64> = POSE.split_whitespace().map(|s| s.parse().unwrap()).collect();
    let pose = Pose::from_wxyz([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]).unwrap();
    let r = map.render(&Camera::parse(CAMERA).unwrap(), &pose, &RenderRequest { scale: 0.5, ..RenderRequest::default() }).unwrap();
    let (w, h, d) = io::read_depth(&exr).unwrap();
    assert_eq!((w, h), (320, 240));
    assert!(d.iter().zip(&r.depth).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())));
    let (_, _, dn) = io::read_depth(&npy).unwrap();
    assert!(dn.iter().zip(&r.depth).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())));

    // OpenCV reads the EXR as one float32 channel with the same values (NaN where no hit).
    let script = r#"
import os, sys
os.environ["OPENCV_IO_ENABLE_OPENEXR"] = "1"
import cv2, numpy as np
d = cv2.imread(sys.argv[1], cv2.IMREAD_UNCHANGED)
n = np.load(sys.argv[2])
c = cv2.imread(sys.argv[3], cv2.IMREAD_COLOR)
assert d is not None and d.dtype == np.float32 and d.shape == (240, 320), (None if d is None else (d.dtype, d.shape))
assert n.dtype == np.float32 and n.shape == (240, 320)
assert np.array_equal(np.isnan(d), np.isnan(n)) and np.allclose(d[~np.isnan(d)], n[~np.isnan(n)], rtol=0, atol=0)
assert c.shape == (240, 320, 3)
print(float(np.nanmedian(d)), float(np.isnan(d).mean()), int(c.sum()))
"#;
    let out = common::run_python(script, &[exr.to_str().unwrap(), npy.to_str().unwrap(), png.to_str().unwrap()]);
    let vals: Vec<f64> = out.split_whitespace().map(|s| s.parse().unwrap()).collect();
    let finite: Vec<f32> = r.depth.iter().copied().filter(|v| v.is_finite()).collect();
    let mut sorted = finite.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let med = sorted[sorted.len() / 2] as f64;
    assert!((vals[0] - med).abs() < 0.01, "cv2 median {} vs {med}", vals[0]);
    assert!((vals[1] - (1.0 - r.coverage())).abs() < 1e-9);
    let rgb_sum: u64 = r.color.iter().map(|&c| c as u64).sum();
    assert_eq!(vals[2] as u64, rgb_sum);

    // `renderloc height` prints the surface height under a point of the map, errors outside.
    let (lo, hi) = map.bounds();
    let (x, y) = ((lo.x + hi.x) / 2.0, (lo.y + hi.y) / 2.0);
    let expect = map.surface_height(x, y).unwrap();
    let out = Command::new(bin).args(["height", "--map"]).arg(&mesh).args(["--xy", &x.to_string(), &y.to_string()]).output().unwrap();
    match expect {
        Some(z) => {
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let got: f64 = String::from_utf8_lossy(&out.stdout).trim().parse().unwrap();
            assert!((got - z).abs() < 1e-3);
        }
        None => assert!(!out.status.success()),
    }
    let out = Command::new(bin).args(["height", "--map"]).arg(&mesh).args(["--xy", "1000", "1000"]).output().unwrap();
    assert!(!out.status.success());
    // Bad pose on the command line: a clear error, not a panic.
    let out = Command::new(bin).args(["render", "--map"]).arg(&mesh).args(["--camera", CAMERA, "--pose", "nan 0 0 0 0 0 0", "--depth"]).arg(&npy).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("error"));
}
