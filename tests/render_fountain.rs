//! Real data: `../shared/data/fountain` (real RGB-D frames, a vertex-coloured mesh, GT poses).
//! The render at the GT pose must match the photo far better than at perturbed poses (NCC of
//! grey values over rendered, coloured pixels), and rendered depth must agree with the sensor
//! depth to a few centimetres (median) at valid pixels.

mod common;

use nalgebra::{UnitQuaternion, Vector3};
use renderloc::render::{Map, MapOptions, RenderRequest, Rendered};
use renderloc::{Camera, Pose};
use std::collections::HashMap;
use std::path::PathBuf;

fn dir() -> PathBuf {
    common::shared().join("data/fountain")
}

fn read_lines(name: &str) -> Vec<Vec<String>> {
    let p = dir().join(name);
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    text.lines().filter(|l| !l.trim().is_empty()).map(|l| l.split_whitespace().map(String::from).collect()).collect()
}

fn poses() -> HashMap<String, Pose> {
    read_lines("gt_poses.txt")
        .into_iter()
        .map(|t| {
            let v: Vec<f64> = t[1..8].iter().map(|s| s.parse().unwrap()).collect();
            (t[0].clone(), Pose::from_wxyz([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]]).unwrap())
        })
        .collect()
}

fn cameras() -> HashMap<String, Camera> {
    read_lines("queries_intrinsics.txt").into_iter().map(|t| (t[0].clone(), Camera::parse(&t[1..].join(" ")).unwrap())).collect()
}

/// The pose rotated by `angle` about the camera axis `axis` (camera centre kept).
fn rotated(p: &Pose, axis: Vector3<f64>, angle: f64) -> Pose {
    let d = UnitQuaternion::from_scaled_axis(axis * angle);
    Pose::from_center(&(d * p.q), &p.center())
}

/// The pose with its centre moved by `delta` (camera frame).
fn shifted(p: &Pose, delta: Vector3<f64>) -> Pose {
    Pose::new(p.q, p.t - delta)
}

/// Grey-value NCC over pixels rendered with a coloured vertex (the mesh's unseen vertices are
/// exactly (128, 128, 128)).
fn ncc(r: &Rendered, photo: &image::RgbImage) -> f64 {
    let mut a = Vec::new();
    let mut b = Vec::new();
    for (i, t) in r.tri_ids.iter().enumerate() {
        if *t == u32::MAX {
            continue;
        }
        let c = &r.color[3 * i..3 * i + 3];
        if c == [128, 128, 128] {
            continue;
        }
        let x = (i % r.width as usize) as u32;
        let y = (i / r.width as usize) as u32;
        let p = photo.get_pixel(x, y).0;
        let g = |c: &[u8]| 0.299 * c[0] as f64 + 0.587 * c[1] as f64 + 0.114 * c[2] as f64;
        a.push(g(c));
        b.push(g(&p));
    }
    let n = a.len() as f64;
    assert!(n > 1000.0, "only {n} rendered pixels");
    let ma = a.iter().sum::<f64>() / n;
    let mb = b.iter().sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(&b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

#[test]
fn fountain_render_matches_photos_and_sensor_depth() {
    let map = Map::load(&dir().join("mesh.ply"), &MapOptions::default()).expect("load fountain mesh.ply");
    assert_eq!(map.stats().triangles, 557_035);
    let poses = poses();
    let cams = cameras();
    let req = RenderRequest { threads: 2, tri_ids: true, ..RenderRequest::default() };
    let mut gt_nccs = Vec::new();
    let mut depth_medians = Vec::new();
    let mut margins = Vec::new();
    for name in ["q0000.jpg", "q0005.jpg", "q0011.jpg", "q0016.jpg", "q0021.jpg"] {
        let pose = poses[name];
        let cam = &cams[name];
        let photo = image::open(dir().join("queries").join(name)).expect("decode query").to_rgb8();
        assert_eq!((photo.width(), photo.height()), (cam.width, cam.height));
        let r = map.render(cam, &pose, &req).unwrap();
        let gt = ncc(&r, &photo);
        // 10-pixel-equivalent rotations and a sideways shift of 10 px at 1.5 m.
        let a = 10.0 / cam.mean_focal();
        let perturbed = [
            rotated(&pose, Vector3::x(), a),
            rotated(&pose, Vector3::y(), -a),
            shifted(&pose, Vector3::new(10.0 * 1.5 / cam.mean_focal(), 0.0, 0.0)),
        ];
        for (k, p) in perturbed.iter().enumerate() {
            let rp = map.render(cam, p, &req).unwrap();
            let v = ncc(&rp, &photo);
            assert!(gt > v + 0.03, "{name}: NCC at GT {gt:.3} vs perturbation {k} {v:.3}");
            margins.push(gt - v);
        }
        // Sensor depth: 16-bit millimetres, 0 = none.
        let dpath = dir().join("depth").join(name.replace(".jpg", ".png"));
        let d = image::open(&dpath).expect("decode depth png").to_luma16();
        let mut diffs = Vec::new();
        for (i, z) in r.depth.iter().enumerate() {
            let s = d.as_raw()[i];
            if s > 0 && z.is_finite() {
                diffs.push((*z as f64 - s as f64 / 1000.0).abs());
            }
        }
        assert!(diffs.len() > 20_000, "{name}: {} pixels with both depths", diffs.len());
        let med = median(diffs);
        eprintln!("{name}: NCC at GT {gt:.3}, median |render − sensor depth| {med:.4} m, coverage {:.2}", r.coverage());
        assert!(med < 0.03, "{name}: median depth difference {med} m");
        gt_nccs.push(gt);
        depth_medians.push(med);
    }
    // The dataset's validation reports NCC median 0.883 and depth median 0.0069 m at GT.
    assert!(median(gt_nccs.clone()) > 0.75, "{gt_nccs:?}");
    // "Far better": the GT's NCC lead over 10-px perturbations is large in the typical case.
    assert!(median(margins.clone()) > 0.15, "NCC margins {margins:?}");
    eprintln!("NCC margins GT − perturbed: median {:.3}, min {:.3}", median(margins.clone()), margins.iter().cloned().fold(1.0, f64::min));
    assert!(median(depth_medians.clone()) < 0.015, "{depth_medians:?}");
}
