//! Golden renders of an analytic scene (a textured ground plane and a box) at known poses:
//! depth against exact f64 ray casts, texture colours at known pixels, mip-mapping, a distorted
//! camera against `Camera::project`, the georeferenced offset, and bad input.

mod common;

use nalgebra::{Matrix3, UnitQuaternion, Vector2, Vector3};
use renderloc::mesh::{Material, Mesh, TextureImage};
use renderloc::render::{Map, MapOptions, RenderRequest};
use renderloc::{Camera, CameraModel, Error, Pose};

const HALF: f64 = 10.0; // the plane spans [-10, 10]²
const BOX_LO: [f64; 3] = [1.0, 1.0, 0.0];
const BOX_HI: [f64; 3] = [2.5, 2.0, 1.5];
const BOX_RGB: [u8; 3] = [200, 30, 40];

/// Colour of texture block (col, row-from-top) of the 4×4 block texture.
fn block_rgb(col: usize, row: usize) -> [u8; 3] {
    [(40 + 60 * col) as u8, (30 + 70 * row) as u8, (250 - 50 * ((col + row) % 4)) as u8]
}

/// The plane (2 triangles, UV over a 64×64 texture of 4×4 solid blocks) and a box (12 triangles,
/// material 1 with a flat colour), with world coordinates `offset + p` stored relative to
/// `origin` (computed in f64, as a loader does).
fn scene(offset: Vector3<f64>, origin: Vector3<f64>) -> Mesh {
    let mut m = Mesh { origin, ..Mesh::default() };
    let push = |p: [f64; 3], m: &mut Mesh| {
        let w = offset + Vector3::from(p) - origin;
        m.positions.push([w.x as f32, w.y as f32, w.z as f32]);
        (m.positions.len() - 1) as u32
    };
    let c = [[-HALF, -HALF, 0.0], [HALF, -HALF, 0.0], [HALF, HALF, 0.0], [-HALF, HALF, 0.0]];
    let ids: Vec<u32> = c.iter().map(|p| push(*p, &mut m)).collect();
    m.texcoords = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
    m.triangles.push([ids[0], ids[1], ids[2]]);
    m.triangles.push([ids[0], ids[2], ids[3]]);
    m.tri_texcoords.push([0, 1, 2]);
    m.tri_texcoords.push([0, 2, 3]);
    m.tri_material = vec![0, 0];
    // Box: 8 corners, 12 triangles.
    let (l, h) = (BOX_LO, BOX_HI);
    let mut v = Vec::new();
    for k in 0..8 {
        let p = [if k & 1 == 0 { l[0] } else { h[0] }, if k & 2 == 0 { l[1] } else { h[1] }, if k & 4 == 0 { l[2] } else { h[2] }];
        v.push(push(p, &mut m));
    }
    let faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]];
    for f in faces {
        m.triangles.push([v[f[0]], v[f[1]], v[f[2]]]);
        m.triangles.push([v[f[0]], v[f[2]], v[f[3]]]);
        m.tri_texcoords.push([0, 0, 0]);
        m.tri_texcoords.push([0, 0, 0]);
        m.tri_material.push(1);
        m.tri_material.push(1);
    }
    let n = 64usize;
    let mut rgb = vec![0u8; n * n * 3];
    for y in 0..n {
        for x in 0..n {
            let c = block_rgb(x / 16, y / 16);
            rgb[(y * n + x) * 3..(y * n + x) * 3 + 3].copy_from_slice(&c);
        }
    }
    m.textures.push(TextureImage { name: "blocks".into(), width: n as u32, height: n as u32, rgb });
    m.materials.push(Material { name: "ground".into(), diffuse: [0, 0, 0], texture: Some(0) });
    m.materials.push(Material { name: "box".into(), diffuse: BOX_RGB, texture: None });
    m
}

/// A camera at `centre` looking at `target` (+Z up).
fn look_at(centre: Vector3<f64>, target: Vector3<f64>) -> Pose {
    let f = (target - centre).normalize();
    let up = if f.z.abs() > 0.99 { Vector3::y() } else { Vector3::z() };
    let right = f.cross(&up).normalize();
    let down = f.cross(&right);
    let r = Matrix3::from_rows(&[right.transpose(), down.transpose(), f.transpose()]);
    Pose::from_center(&UnitQuaternion::from_matrix(&r), &centre)
}

/// Exact f64 first hit of a world ray with the plane ∪ box: (t, is_box).
fn analytic_hit(o: Vector3<f64>, d: Vector3<f64>) -> Option<(f64, bool)> {
    let mut best: Option<(f64, bool)> = None;
    if d.z.abs() > 1e-12 {
        let t = -o.z / d.z;
        let p = o + d * t;
        if t > 0.0 && p.x.abs() <= HALF && p.y.abs() <= HALF {
            best = Some((t, false));
        }
    }
    // Slabs.
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if o[k] < BOX_LO[k] || o[k] > BOX_HI[k] {
                return best;
            }
            continue;
        }
        let a = (BOX_LO[k] - o[k]) / d[k];
        let b = (BOX_HI[k] - o[k]) / d[k];
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    if t0 <= t1 && t0 > 0.0 && best.map_or(true, |(t, _)| t0 < t) {
        best = Some((t0, true));
    }
    best
}

fn cam() -> Camera {
    Camera::pinhole(160, 120, 100.0, 100.0, 80.0, 60.0).unwrap()
}

fn req_all() -> RenderRequest {
    RenderRequest { xyz: true, normals: true, threads: 2, tri_ids: true, ..RenderRequest::default() }
}

/// Compares every pixel's depth with the analytic scene; returns (#compared, max |error|,
/// #pixels whose hit/miss or surface disagrees).
fn compare_depth(r: &renderloc::render::Rendered, offset: Vector3<f64>) -> (usize, f64, usize) {
    let c = r.pose.center() - offset;
    let rinv = r.pose.rotation().transpose();
    let (mut n, mut worst, mut disagree) = (0, 0.0f64, 0);
    for y in 0..r.height {
        for x in 0..r.width {
            let px = Vector2::new(x as f64 + 0.5, y as f64 + 0.5);
            let b = r.camera.unproject(&px).unwrap();
            let d = rinv * b.normalize();
            let got = r.depth[(y * r.width + x) as usize];
            match analytic_hit(c, d) {
                Some((t, _)) => {
                    let z = t * b.normalize().z;
                    if got.is_finite() {
                        n += 1;
                        worst = worst.max((got as f64 - z).abs());
                    } else {
                        disagree += 1;
                    }
                }
                None => {
                    if got.is_finite() {
                        disagree += 1;
                    }
                }
            }
        }
    }
    (n, worst, disagree)
}

#[test]
fn depth_matches_analytic_scene_at_known_poses() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let poses = [
        look_at(Vector3::new(0.0, 0.0, 10.0), Vector3::new(0.0, 0.0, 0.0)),
        look_at(Vector3::new(-6.0, -9.0, 4.0), Vector3::new(1.5, 1.5, 0.5)),
        look_at(Vector3::new(7.0, -3.0, 1.2), Vector3::new(1.7, 1.5, 0.7)),
    ];
    for (k, p) in poses.iter().enumerate() {
        let r = map.render(&cam(), p, &req_all()).unwrap();
        assert_eq!((r.width, r.height), (160, 120));
        let (n, worst, disagree) = compare_depth(&r, Vector3::zeros());
        assert!(n > 5_000, "pose {k}: only {n} pixels hit");
        assert!(worst < 1e-4, "pose {k}: depth error {worst} m");
        // Only pixels whose centre ray grazes an edge may disagree.
        assert!(disagree <= 2, "pose {k}: {disagree} pixels disagree on hit/miss");
        // xyz = centre + ray·t, normals face the camera and are unit.
        for i in (0..r.depth.len()).step_by(37) {
            if r.tri_ids[i] == u32::MAX {
                assert!(r.depth[i].is_nan() && r.xyz[i][0].is_nan());
                continue;
            }
            let xyz = Vector3::new(r.xyz[i][0] as f64, r.xyz[i][1] as f64, r.xyz[i][2] as f64) + r.origin;
            let zc = p.transform(&xyz).z;
            assert!((zc - r.depth[i] as f64).abs() < 1e-4, "xyz vs depth at {i}");
            let nrm = Vector3::new(r.normals[i][0] as f64, r.normals[i][1] as f64, r.normals[i][2] as f64);
            assert!((nrm.norm() - 1.0).abs() < 1e-5);
            assert!(nrm.dot(&(xyz - p.center())) < 0.0, "normal must face the camera");
        }
    }
    // Top-down: the plane is at depth 10 exactly, the box top at 10 − 1.5.
    let r = map.render(&cam(), &poses[0], &RenderRequest::default()).unwrap();
    let box_top = Vector3::new(1.75, 1.5, 1.5);
    let px = cam().project(&poses[0].transform(&box_top)).unwrap();
    assert!((r.depth_at(&px).unwrap() - 8.5).abs() < 1e-4);
    assert!((r.point_at(&px).unwrap() - box_top).norm() < 1e-4);
    assert!((r.depth_at(&Vector2::new(3.5, 3.5)).unwrap() - 10.0).abs() < 1e-4);
    assert!(r.depth_at(&Vector2::new(-1.0, 3.0)).is_none());
    assert!(r.depth_at(&Vector2::new(160.0, 3.0)).is_none());
}

#[test]
fn texture_and_material_colours_at_known_pixels() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(0.0, 0.0, 10.0), Vector3::zeros());
    let camera = Camera::pinhole(320, 240, 40.0, 40.0, 160.0, 120.0).unwrap(); // sees |x| < 40 m: whole plane
    let r = map.render(&camera, &pose, &RenderRequest::default()).unwrap();
    let color_at = |px: &Vector2<f64>| {
        let i = r.pixel_index(px).unwrap() * 3;
        [r.color[i], r.color[i + 1], r.color[i + 2]]
    };
    // Block centres: world x = −7.5 + 5·col, y = 7.5 − 5·row (row 0 of the texture is v = 1).
    for row in 0..4 {
        for col in 0..4 {
            let w = Vector3::new(-7.5 + 5.0 * col as f64, 7.5 - 5.0 * row as f64, 0.0);
            if (w.x - 1.75).abs() < 1.5 && (w.y - 1.5).abs() < 1.0 {
                continue; // under the box
            }
            let px = camera.project(&pose.transform(&w)).unwrap();
            assert_eq!(color_at(&px), block_rgb(col, row), "block ({col}, {row}) at {px:?}");
        }
    }
    let px = camera.project(&pose.transform(&Vector3::new(1.75, 1.5, 1.5))).unwrap();
    assert_eq!(color_at(&px), BOX_RGB);
    // Outside the plane: the background.
    let bg = RenderRequest { background: [1, 2, 3], tri_ids: true, ..RenderRequest::default() };
    let r2 = map.render(&camera, &pose, &bg).unwrap();
    assert_eq!(&r2.color[..3], &[1, 2, 3]);
    assert!(r2.depth[0].is_nan() && r2.tri_ids[0] == u32::MAX);
}

/// Triangle ids only when asked for (or when depth is off); the hit mask and coverage are the
/// same either way.
#[test]
fn tri_ids_are_optional_and_the_mask_does_not_depend_on_them() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(-6.0, -9.0, 4.0), Vector3::new(1.5, 1.5, 0.5));
    let with = map.render(&cam(), &pose, &RenderRequest { tri_ids: true, ..RenderRequest::default() }).unwrap();
    let without = map.render(&cam(), &pose, &RenderRequest::default()).unwrap();
    let color_only = map.render(&cam(), &pose, &RenderRequest { depth: false, ..RenderRequest::default() }).unwrap();
    assert!(without.tri_ids.is_empty());
    assert_eq!(with.tri_ids.len(), with.depth.len());
    assert_eq!(color_only.tri_ids, with.tri_ids);
    assert_eq!(with.color, without.color);
    assert!(with.depth.iter().zip(&without.depth).all(|(x, y)| x.to_bits() == y.to_bits()));
    let m = with.mask();
    assert!(m.iter().any(|&h| h) && m.iter().any(|&h| !h));
    assert_eq!(m, without.mask());
    assert_eq!(m, color_only.mask());
    assert_eq!(with.coverage(), without.coverage());
}

#[test]
fn vertex_colours_interpolate_barycentrically() {
    let mut m = Mesh::default();
    m.positions = vec![[0.0, 0.0, 0.0], [4.0, 0.0, 0.0], [0.0, 4.0, 0.0]];
    m.triangles = vec![[0, 1, 2]];
    m.colors = vec![[255, 0, 0], [0, 255, 0], [0, 0, 255]];
    let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(1.0, 1.0, 5.0), Vector3::new(1.0, 1.0, 0.0));
    let r = map.render(&cam(), &pose, &RenderRequest::default()).unwrap();
    // At pixel centres around world (1, 1) the colour is the barycentric mix at the exact hit
    // point (barycentrics of (x, y) in this triangle: (1 − x/4 − y/4, x/4, y/4)).
    let mut checked = 0;
    for (px, py) in [(80.5, 60.5), (61.5, 77.5), (95.5, 40.5), (70.5, 52.5)] {
        let px = Vector2::new(px, py);
        let w = r.point_at(&px).unwrap();
        let expect = [255.0 * (1.0 - w.x / 4.0 - w.y / 4.0), 255.0 * w.x / 4.0, 255.0 * w.y / 4.0];
        let i = r.pixel_index(&px).unwrap() * 3;
        for k in 0..3 {
            assert!((r.color[i + k] as f64 - expect[k]).abs() <= 1.0, "{px:?} {:?} vs {expect:?}", &r.color[i..i + 3]);
        }
        checked += 1;
    }
    assert_eq!(checked, 4);
}

/// A plane with a fine 1-texel checker, seen from afar: mip-mapping averages it to grey,
/// plain bilinear sampling aliases to near black/white.
#[test]
fn mipmaps_remove_aliasing_far_away() {
    let mut m = Mesh::default();
    m.positions = vec![[-10.0, -10.0, 0.0], [10.0, -10.0, 0.0], [10.0, 10.0, 0.0], [-10.0, 10.0, 0.0]];
    m.triangles = vec![[0, 1, 2], [0, 2, 3]];
    m.texcoords = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
    m.tri_texcoords = m.triangles.clone();
    let n = 512usize;
    let rgb: Vec<u8> = (0..n * n).flat_map(|i| if (i % n + i / n) % 2 == 0 { [255u8; 3] } else { [0u8; 3] }).collect();
    m.textures.push(TextureImage { name: "checker".into(), width: n as u32, height: n as u32, rgb });
    m.materials.push(Material { name: "c".into(), diffuse: [0; 3], texture: Some(0) });
    let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(0.0, 0.0, 10.0), Vector3::zeros());
    // 0.2 m per pixel against 0.039 m per texel: ~5 texels per pixel.
    let camera = Camera::pinhole(64, 64, 50.0, 50.0, 32.0, 32.0).unwrap();
    let spread = |mip: bool| {
        let r = map.render(&camera, &pose, &RenderRequest { mipmaps: mip, ..RenderRequest::default() }).unwrap();
        let g: Vec<f64> = r.color.chunks(3).map(|c| c[0] as f64).collect();
        let mean = g.iter().sum::<f64>() / g.len() as f64;
        (g.iter().map(|v| (v - mean).abs()).fold(0.0, f64::max), mean)
    };
    let (dev_mip, mean_mip) = spread(true);
    let (dev_raw, _) = spread(false);
    assert!(dev_mip < 20.0 && (mean_mip - 127.5).abs() < 10.0, "mip: dev {dev_mip}, mean {mean_mip}");
    assert!(dev_raw > 60.0, "no mip: dev {dev_raw}");
}

#[test]
fn distorted_render_agrees_with_camera_projection() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let camera = Camera::new(CameraModel::OpenCv, 200, 150, vec![120.0, 118.0, 101.0, 74.0, -0.25, 0.08, 0.001, -0.002]).unwrap();
    let pose = look_at(Vector3::new(-3.0, -8.0, 6.0), Vector3::new(1.0, 1.0, 0.0));
    let req = RenderRequest { xyz: true, ..RenderRequest::default() };
    let r = map.render(&camera, &pose, &req).unwrap();
    let mut checked = 0;
    let mut worst_px = 0.0f64;
    // Points on the plane and the box spread over the image, corners included.
    for gy in 0..12 {
        for gx in 0..12 {
            let w = Vector3::new(-9.5 + gx as f64 * 1.7, -9.5 + gy as f64 * 1.7, 0.0);
            let pc = pose.transform(&w);
            let Some(px) = camera.project(&pc) else { continue };
            let Some(i) = r.pixel_index(&px) else { continue };
            // Skip points hidden by the box.
            if analytic_hit(pose.center(), (w - pose.center()).normalize()).map_or(true, |(_, is_box)| is_box) {
                continue;
            }
            let x = Vector3::new(r.xyz[i][0] as f64, r.xyz[i][1] as f64, r.xyz[i][2] as f64) + r.origin;
            // The rendered point at the nearest pixel projects within that pixel of px.
            let back = camera.project(&pose.transform(&x)).unwrap();
            worst_px = worst_px.max((back - px).amax());
            // The depth at the nearest pixel matches the point's depth to the slope over ½ px.
            let dz = (r.depth[i] as f64 - pc.z).abs();
            assert!(dz < 0.02 * pc.z, "depth {} vs {} at {px:?}", r.depth[i], pc.z);
            checked += 1;
        }
    }
    assert!(checked > 40, "only {checked} points visible");
    assert!(worst_px <= 0.5 + 1e-3, "rendered point off by {worst_px} px");
}

#[test]
fn georeferenced_offset_renders_the_same_depth() {
    let offset = Vector3::new(500_000.0, 3_400_000.0, 50.0);
    let local = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    // The loader's origin need not equal the offset: use a nearby rounded one.
    let geo = Map::from_mesh(scene(offset, offset + Vector3::new(3.0, -7.0, 1.0)), &MapOptions::default()).unwrap();
    let (lo, hi) = geo.bounds();
    assert!((lo - (offset + Vector3::new(-HALF, -HALF, 0.0))).norm() < 1e-6);
    assert!((hi - (offset + Vector3::new(HALF, HALF, 1.5))).norm() < 1e-6);
    for (c, t) in [
        (Vector3::new(-6.0, -9.0, 4.0), Vector3::new(1.5, 1.5, 0.5)),
        (Vector3::new(0.3, 0.2, 12.0), Vector3::new(0.0, 0.0, 0.0)),
    ] {
        let p_local = look_at(c, t);
        let p_geo = look_at(c + offset, t + offset);
        let a = local.render(&cam(), &p_local, &req_all()).unwrap();
        let b = geo.render(&cam(), &p_geo, &req_all()).unwrap();
        let mut n = 0;
        let mut worst = 0.0f32;
        for (x, y) in a.depth.iter().zip(&b.depth) {
            assert_eq!(x.is_finite(), y.is_finite());
            if x.is_finite() {
                worst = worst.max((x - y).abs());
                n += 1;
            }
        }
        assert!(n > 5000);
        assert!(worst <= 1e-3, "depth differs by {worst} m");
        let (_, worst_abs, _) = compare_depth(&b, offset);
        assert!(worst_abs < 1e-3, "geo depth vs analytic {worst_abs}");
        // Pixel-to-world in f64 lands on the georeferenced scene.
        let px = Vector2::new(80.5, 60.5);
        let wa = a.point_at(&px).unwrap();
        let wb = b.point_at(&px).unwrap();
        assert!((wb - offset - wa).norm() < 1e-3);
    }
    for (x, y) in [(0.3, -4.2), (1.7, 1.4), (-9.9, 9.9)] {
        let za = local.surface_height(x, y).unwrap().unwrap();
        let zb = geo.surface_height(x + offset.x, y + offset.y).unwrap().unwrap();
        assert!((zb - offset.z - za).abs() < 1e-3, "{za} vs {zb}");
        let expect = if (1.0..=2.5).contains(&x) && (1.0..=2.0).contains(&y) { 1.5 } else { 0.0 };
        assert!((za - expect).abs() < 1e-5);
    }
    assert_eq!(geo.surface_height(offset.x + 11.0, offset.y).unwrap(), None);
    let hit = geo.raycast(&(offset + Vector3::new(1.7, 1.4, 9.0)), &Vector3::new(0.0, 0.0, -2.0)).unwrap();
    assert!((hit.point - (offset + Vector3::new(1.7, 1.4, 1.5))).norm() < 1e-3);
    assert!((hit.t - 7.5).abs() < 1e-3 && (hit.normal.z - 1.0).abs() < 1e-6);
}

#[test]
fn scaled_render_uses_the_scaled_camera() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(-6.0, -9.0, 4.0), Vector3::new(1.5, 1.5, 0.5));
    let full = map.render(&cam(), &pose, &RenderRequest::default()).unwrap();
    let half = map.render(&cam(), &pose, &RenderRequest { scale: 0.5, ..RenderRequest::default() }).unwrap();
    assert_eq!((half.width, half.height), (80, 60));
    assert_eq!(half.camera, cam().scaled(0.5).unwrap());
    // The half-size render is exact against the analytic scene through its own (scaled) camera.
    let (n, worst, disagree) = compare_depth(&half, Vector3::zeros());
    assert!(n > 2000 && worst < 1e-4 && disagree <= 1, "{n} {worst} {disagree}");
    assert!(half.coverage() > 0.9 * full.coverage() && half.coverage() < 1.1 * full.coverage());
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(0.0, 0.0, 10.0), Vector3::zeros());
    let req = RenderRequest { tri_ids: true, ..RenderRequest::default() };
    // NaN pose (built directly, bypassing the validating constructors).
    let nan_pose = Pose { q: pose.q, t: Vector3::new(f64::NAN, 0.0, 0.0) };
    assert!(matches!(map.render(&cam(), &nan_pose, &req), Err(Error::InvalidArgument(_))));
    let nan_q = Pose { q: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0)), t: pose.t };
    assert!(map.render(&cam(), &nan_q, &req).is_err());
    // NaN camera, zero-size camera, negative focal, wrong parameter count.
    let mut c = cam();
    c.params[0] = f64::NAN;
    assert!(map.render(&c, &pose, &req).is_err());
    let mut c = cam();
    c.width = 0;
    assert!(map.render(&c, &pose, &req).is_err());
    let mut c = cam();
    c.params[1] = -5.0;
    assert!(map.render(&c, &pose, &req).is_err());
    let mut c = cam();
    c.params.pop();
    assert!(map.render(&c, &pose, &req).is_err());
    // Absurd sizes are a resource error, not an allocation abort.
    let mut c = cam();
    c.width = 1 << 20;
    c.height = 1 << 20;
    assert!(matches!(map.render(&c, &pose, &req), Err(Error::ResourceLimit(_))));
    // Bad scales.
    for s in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(map.render(&cam(), &pose, &RenderRequest { scale: s, ..req.clone() }).is_err(), "scale {s}");
    }
    assert!(map.surface_height(f64::NAN, 0.0).is_err());
    assert!(map.raycast(&Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::z()).is_none());
    assert!(map.raycast(&Vector3::zeros(), &Vector3::zeros()).is_none());

    // Bad meshes.
    let opts = MapOptions::default();
    assert!(Map::from_mesh(Mesh::default(), &opts).is_err());
    let mut m = scene(Vector3::zeros(), Vector3::zeros());
    m.positions[3][1] = f32::NAN;
    assert!(Map::from_mesh(m, &opts).is_err());
    let mut m = scene(Vector3::zeros(), Vector3::zeros());
    m.triangles[5][2] = 999;
    assert!(Map::from_mesh(m, &opts).is_err());
    let degenerate = Mesh {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
        triangles: vec![[0, 1, 2], [0, 0, 1]],
        ..Mesh::default()
    };
    assert!(matches!(Map::from_mesh(degenerate, &opts), Err(Error::Degenerate(_))));
    // Some degenerate triangles are counted and never hit.
    let mut m = scene(Vector3::zeros(), Vector3::zeros());
    m.triangles.push([0, 0, 1]);
    m.tri_texcoords.push([0, 0, 0]);
    m.tri_material.push(0);
    let map2 = Map::from_mesh(m, &opts).unwrap();
    assert_eq!(map2.stats().degenerate_triangles, 1);
    let r = map2.render(&cam(), &pose, &req).unwrap();
    assert!(r.tri_ids.iter().all(|&t| t != 14));
}

#[test]
fn renders_are_deterministic_and_thread_count_independent() {
    let map = Map::from_mesh(scene(Vector3::zeros(), Vector3::zeros()), &MapOptions::default()).unwrap();
    let pose = look_at(Vector3::new(-6.0, -9.0, 4.0), Vector3::new(1.5, 1.5, 0.5));
    let a = map.render(&cam(), &pose, &RenderRequest { threads: 1, ..req_all() }).unwrap();
    let b = map.render(&cam(), &pose, &RenderRequest { threads: 3, ..req_all() }).unwrap();
    assert_eq!(a.color, b.color);
    assert_eq!(a.tri_ids, b.tri_ids);
    assert!(a.depth.iter().zip(&b.depth).all(|(x, y)| x.to_bits() == y.to_bits()));
    let hits = map.trace_primary_rays(&cam(), &pose, 1.0, 2).unwrap();
    assert_eq!(hits as usize, a.tri_ids.iter().filter(|&&t| t != u32::MAX).count());
}

/// 8- and 16-wide packets shade the same pixels the same way, also on an image whose width is
/// not a multiple of the 4-pixel packet rows, with and without the per-pixel vectors.
#[test]
fn packet_widths_agree() {
    use renderloc::render::PacketWidth;
    let mesh = || scene(Vector3::zeros(), Vector3::zeros());
    let m8 = Map::from_mesh(mesh(), &MapOptions { packet: PacketWidth::W8, ..MapOptions::default() }).unwrap();
    let m16 = Map::from_mesh(mesh(), &MapOptions { packet: PacketWidth::W16, ..MapOptions::default() }).unwrap();
    let pose = look_at(Vector3::new(-6.0, -9.0, 4.0), Vector3::new(1.5, 1.5, 0.5));
    let camera = Camera::pinhole(161, 119, 100.0, 100.0, 80.5, 59.5).unwrap();
    for req in [RenderRequest { tri_ids: true, ..RenderRequest::default() }, req_all(), RenderRequest { trilinear: true, background: [9, 8, 7], ..req_all() }] {
        let a = m8.render(&camera, &pose, &req).unwrap();
        let b = m16.render(&camera, &pose, &req).unwrap();
        assert_eq!(a.color, b.color);
        assert_eq!(a.tri_ids, b.tri_ids);
        assert!(a.depth.iter().zip(&b.depth).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!(a.xyz.len(), b.xyz.len());
        assert!(a.xyz.iter().flatten().zip(b.xyz.iter().flatten()).all(|(x, y)| x.to_bits() == y.to_bits()));
        // Every pixel written: misses carry the background, NaN depth and no triangle.
        let misses = a.tri_ids.iter().filter(|&&t| t == u32::MAX).count();
        assert!(misses > 0 && misses < a.tri_ids.len());
        for (i, &t) in a.tri_ids.iter().enumerate() {
            if t == u32::MAX {
                assert_eq!(&a.color[3 * i..3 * i + 3], &req.background);
                assert!(a.depth[i].is_nan());
            } else {
                assert!(a.depth[i] > 0.0);
            }
        }
    }
}

/// Depth of the ground plane alone (the box left out) along pixel (x, y)'s ray.
fn plane_depth(r: &renderloc::render::Rendered, x: u32, y: u32) -> Option<f64> {
    let b = r.camera.unproject(&Vector2::new(x as f64 + 0.5, y as f64 + 0.5)).unwrap().normalize();
    let (o, d) = (r.pose.center(), r.pose.rotation().transpose() * b);
    let t = -o.z / d.z;
    let p = o + d * t;
    (d.z < 0.0 && p.x.abs() <= HALF && p.y.abs() <= HALF).then_some(t * b.z)
}

#[test]
fn a_camera_inside_a_closed_solid_sees_out_through_its_walls() {
    // Inside the box, 1.2 m up, looking over its +x wall at the ground.
    let inside = look_at(Vector3::new(1.75, 1.5, 1.2), Vector3::new(6.0, 1.5, 0.0));
    let outside = look_at(Vector3::new(7.0, -3.0, 1.2), Vector3::new(1.7, 1.5, 0.7));
    // The scene's box is wound inward; flipped, outward: either way its inside is known.
    for flip in [false, true] {
        let mut m = scene(Vector3::zeros(), Vector3::zeros());
        if flip {
            for t in &mut m.triangles[2..] {
                t.swap(1, 2);
            }
        }
        let map = Map::from_mesh(m.clone(), &MapOptions::default()).unwrap();
        assert_eq!(map.stats().solid_triangles, 12, "flip {flip}");
        let r = map.render(&cam(), &inside, &req_all()).unwrap();
        let (mut ground, mut disagree) = (0, 0);
        for y in 0..r.height {
            for x in 0..r.width {
                let got = r.depth[(y * r.width + x) as usize];
                match plane_depth(&r, x, y) {
                    Some(z) if got.is_finite() => {
                        assert!((got as f64 - z).abs() < 1e-3, "flip {flip}: ({x}, {y}) depth {got}, the ground is at {z}");
                        ground += 1;
                    }
                    None if got.is_nan() => {}
                    _ => disagree += 1,
                }
            }
        }
        assert!(ground > 8_000, "flip {flip}: {ground} pixels see the ground");
        assert!(disagree <= 2, "flip {flip}: {disagree} pixels disagree with the ground alone");
        // A single ray cast from inside does as the render does.
        let (o, target) = (inside.center(), Vector3::new(6.0, 1.5, 0.0));
        let hit = map.raycast(&o, &(target - o)).expect("the ground beyond the wall");
        assert!((hit.point - target).norm() < 1e-3, "flip {flip}: raycast hit {:?}", hit.point);
        // 8-wide packets pass the walls the same way.
        let map8 = Map::from_mesh(m.clone(), &MapOptions { packet: renderloc::render::PacketWidth::W8, ..MapOptions::default() }).unwrap();
        let r8 = map8.render(&cam(), &inside, &req_all()).unwrap();
        assert!(r8.depth.iter().zip(&r.depth).all(|(a, b)| a.to_bits() == b.to_bits()), "flip {flip}: 8- and 16-wide differ");
        // From outside, the box hides the ground as before.
        let r = map.render(&cam(), &outside, &req_all()).unwrap();
        let (n, worst, disagree) = compare_depth(&r, Vector3::zeros());
        assert!(n > 5_000 && worst < 1e-4 && disagree <= 2, "flip {flip}: outside view {n} {worst} {disagree}");
        // Without `exit_solids` the camera sees the inside of the box's walls.
        let off = Map::from_mesh(m, &MapOptions { exit_solids: false, ..MapOptions::default() }).unwrap();
        assert_eq!(off.stats().solid_triangles, 0);
        let r = off.render(&cam(), &inside, &req_all()).unwrap();
        assert!(r.depth.iter().all(|&d| d.is_finite() && d < 1.6), "flip {flip}: the walls are within 1.6 m");
        let hit = off.raycast(&o, &(target - o)).expect("the wall");
        assert!((hit.point.x - 2.5).abs() < 1e-3, "flip {flip}: raycast without exit_solids hit {:?}", hit.point);
    }
}
