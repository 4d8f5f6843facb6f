//! `renderloc synth`: tiny-town generation, determinism, GT conventions and prior statistics.

mod common;

use nalgebra::{Vector2, Vector3};
use renderloc::files::{read_intrinsics, read_poses};
use renderloc::geo::orientation::ypr_deg_from_rotation;
use renderloc::render::{Map, MapOptions, RenderRequest};
use renderloc::synth::geom::Owner;
use renderloc::synth::queries::{self, Kind, PriorNoise, QuerySpec};
use renderloc::synth::rng::Rng;
use renderloc::synth::{generate_dataset, generate_town, SynthOptions, TownSize};
use std::collections::BTreeMap;
use std::path::Path;

fn files_of(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).unwrap().display().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn wrap180(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// Tiny town, twice with the same seed: every file byte-identical; the layout is complete and
/// the files parse with the crate's readers. Release only: three generations take ~3 min in a
/// debug build on a loaded 2-core machine.
#[test]
#[cfg_attr(debug_assertions, ignore)]
fn tiny_town_is_complete_and_deterministic() {
    let a = common::scratch("synth_det_a");
    let b = common::scratch("synth_det_b");
    let opts = SynthOptions {
        seed: 11,
        size: TownSize::Tiny,
        queries: Some(4),
        ply: true,
        georef: true,
        ..Default::default()
    };
    let s = generate_dataset(&a, &opts).unwrap();
    generate_dataset(&b, &opts).unwrap();
    assert!(s.buildings >= 5, "{s:?}");
    let fa = files_of(&a);
    let fb = files_of(&b);
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(
            v == &fb[k],
            "{k} differs between two runs with the same seed"
        );
    }
    for f in [
        "README.md",
        "map/town.obj",
        "map/town.mtl",
        "map/town.ply",
        "map_geo/town.obj",
        "map_geo/metadata.xml",
        "map_geo/gt_poses.txt",
        "queries_intrinsics.txt",
        "gt_poses.txt",
        "priors.txt",
        "priors_hard.txt",
        "queries_meta.txt",
    ] {
        assert!(
            fa.contains_key(f),
            "missing {f}: {:?}",
            fa.keys().collect::<Vec<_>>()
        );
    }
    let cams = read_intrinsics(a.join("queries_intrinsics.txt")).unwrap();
    let gt = read_poses(a.join("gt_poses.txt")).unwrap();
    assert_eq!(cams.len(), 4);
    assert_eq!(gt.len(), 4);
    for (name, cam) in &cams {
        let jpg = image::open(a.join("queries").join(name)).unwrap();
        assert_eq!((jpg.width(), jpg.height()), (cam.width, cam.height));
        assert!(name.starts_with("phone_") || name.starts_with("uav_"));
    }
    // A different seed gives a different town.
    let c = common::scratch("synth_det_c");
    generate_dataset(
        &c,
        &SynthOptions {
            seed: 12,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_ne!(files_of(&c)["map/town.obj"], fa["map/town.obj"]);
    // The georeferenced poses are the local ones shifted by the UTM-like offset.
    let geo = read_poses(a.join("map_geo/gt_poses.txt")).unwrap();
    for ((_, p), (_, g)) in gt.iter().zip(&geo) {
        let d = g.center() - p.center();
        assert!(d.x > 500_000.0 && d.y > 3_400_000.0, "{d:?}");
        assert!(p.q.angle_to(&g.q) < 1e-9);
    }
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Projected building corners (GT pose + camera module) land where the DETAIL render shows
/// that building at that depth.
#[test]
fn gt_poses_project_building_corners_onto_the_rendered_building() {
    let town = generate_town(5, TownSize::Tiny).unwrap();
    let map = Map::from_mesh(town.detail.clone(), &MapOptions::default()).unwrap();
    let specs = queries::plan(&town, &map, 6, 5).unwrap();
    let mut checked = 0;
    let mut agree = 0;
    for q in &specs {
        let r = map
            .render(
                &q.camera,
                &q.pose,
                &RenderRequest {
                    color: false,
                    depth: true,
                    tri_ids: true,
                    ..Default::default()
                },
            )
            .unwrap();
        for b in &town.buildings {
            let n = b.outline.len();
            for i in 0..n {
                let (p0, p1) = (b.outline[i], b.outline[(i + 1) % n]);
                // Points on the wall just inside its corners (bottom and top), so the pixel is
                // on the facade, not on its silhouette edge.
                let e = Vector3::new(p1[0] - p0[0], p1[1] - p0[1], 0.0).normalize();
                for (z, s) in [
                    (b.eave_z - 0.4, 0.4),
                    (b.base_z + 2.0, 0.4),
                    (b.eave_z - 0.4, -0.4),
                ] {
                    let c = if s > 0.0 {
                        Vector3::new(p0[0], p0[1], z) + e * s
                    } else {
                        Vector3::new(p1[0], p1[1], z) + e * s
                    };
                    let x_cam = q.pose.transform(&c);
                    let Some(px) = q.camera.project(&x_cam) else {
                        continue;
                    };
                    if !(px.x > 2.0
                        && px.y > 2.0
                        && px.x < q.camera.width as f64 - 2.0
                        && px.y < q.camera.height as f64 - 2.0)
                    {
                        continue;
                    }
                    // Back-facing walls are hidden by the building itself.
                    let nrm = Vector3::new(e.y, -e.x, 0.0);
                    if nrm.dot(&(q.pose.center() - c)) <= 0.0 {
                        continue;
                    }
                    let Some(d) = r.depth_at(&px) else { continue };
                    if d < x_cam.z - 0.3 {
                        continue; // occluded by something in front
                    }
                    checked += 1;
                    let i_px = r.pixel_index(&px).unwrap();
                    let owner = town.detail_owner[r.tri_ids[i_px] as usize];
                    if owner == Owner::Building(b.id) && (d - x_cam.z).abs() < 0.02 * x_cam.z + 0.05
                    {
                        agree += 1;
                    }
                }
            }
        }
    }
    assert!(checked >= 10, "only {checked} visible corner points");
    assert!(
        agree as f64 >= 0.9 * checked as f64,
        "{agree} of {checked} corner points agree with the render"
    );
}

/// The prior noise has the documented distribution (disc radius, yaw range, pitch/roll sigma).
#[test]
fn prior_noise_statistics() {
    let cam = renderloc::Camera::pinhole(640, 480, 500.0, 500.0, 320.0, 240.0).unwrap();
    let mut rng = Rng::new(3);
    for (kind, yaw_h) in [(Kind::Phone, 60.0), (Kind::Uav, 30.0)] {
        let noise = PriorNoise::normal();
        let n = 4000;
        let (mut sum_r, mut max_r, mut sum_y2, mut max_y, mut sum_p2, mut sum_r2, mut sum_dz2) =
            (0.0, 0.0f64, 0.0, 0.0f64, 0.0, 0.0, 0.0);
        for i in 0..n {
            let yaw = rng.range(-180.0, 180.0);
            let pitch = if kind == Kind::Phone {
                rng.range(-5.0, 20.0)
            } else {
                rng.range(-60.0, -30.0)
            };
            let roll = rng.range(-2.0, 2.0);
            let center = Vector3::new(
                rng.range(-50.0, 50.0),
                rng.range(-50.0, 50.0),
                rng.range(0.0, 60.0),
            );
            let pose = renderloc::geo::pose_from_center_ypr(center, yaw, pitch, roll).unwrap();
            let q = QuerySpec {
                name: format!("q{i}"),
                kind,
                night: false,
                camera: cam.clone(),
                pose,
                center,
                yaw_deg: yaw,
                pitch_deg: pitch,
                roll_deg: roll,
                agl_m: 1.5,
                seed: 0,
            };
            let p = queries::prior(&q, &noise, &mut rng).unwrap();
            let d = p.center() - center;
            let r = Vector2::new(d.x, d.y).norm();
            sum_r += r;
            max_r = max_r.max(r);
            sum_dz2 += d.z * d.z;
            let (y2, p2, r2) = ypr_deg_from_rotation(&p.q);
            let dy = wrap180(y2 - yaw);
            sum_y2 += dy * dy;
            max_y = max_y.max(dy.abs());
            sum_p2 += (p2 - pitch).powi(2);
            sum_r2 += wrap180(r2 - roll).powi(2);
        }
        let nf = n as f64;
        // Uniform in a disc of radius R: mean radius 2R/3.
        assert!(max_r <= noise.xy_radius_m + 1e-9, "{max_r}");
        assert!(
            (sum_r / nf - 2.0 / 3.0 * noise.xy_radius_m).abs() < 0.1,
            "{}",
            sum_r / nf
        );
        // Uniform yaw in ±h: standard deviation h/√3.
        assert!(max_y <= yaw_h + 1e-6 && max_y > 0.95 * yaw_h, "{max_y}");
        let sy = (sum_y2 / nf).sqrt();
        assert!(
            (sy - yaw_h / 3f64.sqrt()).abs() < 0.05 * yaw_h,
            "{kind:?} yaw sd {sy}"
        );
        let (sp, sr) = ((sum_p2 / nf).sqrt(), (sum_r2 / nf).sqrt());
        assert!(
            (sp - 1.0).abs() < 0.08 && (sr - 1.0).abs() < 0.08,
            "pitch sd {sp}, roll sd {sr}"
        );
        let sz = (sum_dz2 / nf).sqrt();
        let want = if kind == Kind::Phone {
            noise.height_sigma_phone_m
        } else {
            noise.height_sigma_uav_m
        };
        assert!((sz - want).abs() < 0.08 * want, "height sd {sz}");
    }
}
