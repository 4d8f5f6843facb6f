//! Sensor priors end to end, on the tiny town written in UTM coordinates (`map_geo/`, EPSG:32650
//! with an SRSOrigin): PROJ (pyproj) turns its prior poses into GNSS / compass / pitch / roll
//! readings; `renderloc priors` turns them back into the same poses; `renderloc localize
//! --sensor-priors` localizes as `--priors` does; and the georeferenced map localizes about as
//! well as the local one (the estimators solve about the points' centroid, see
//! `estimate::centring`).
#![cfg(feature = "learned")]

mod common;

use renderloc::eval::Dataset;
use renderloc::files::read_poses;
use renderloc::synth::dataset::{generate_dataset, SynthOptions};
use renderloc::synth::town::TownSize;
use renderloc::Pose;
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

/// Poses (world-to-camera, EPSG grid) → `name lat lon alt heading pitch roll` through PROJ: the
/// camera centre's latitude / longitude, heading = grid bearing of the optical axis + meridian
/// convergence, pitch and roll from the world's up in camera axes (u = R·ẑ:
/// pitch = atan2(u_z, |u_xy|), roll = atan2(−u_x, −u_y)). One extra reading 20 km away.
const TO_SENSORS: &str = r#"
import sys, math, numpy as np, pyproj
poses, code, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
crs = pyproj.CRS.from_epsg(code)
tr = pyproj.Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
pj = pyproj.Proj(crs)
def rot(w, x, y, z):
    return np.array([[1-2*(y*y+z*z), 2*(x*y-w*z), 2*(x*z+w*y)],
                     [2*(x*y+w*z), 1-2*(x*x+z*z), 2*(y*z-w*x)],
                     [2*(x*z-w*y), 2*(y*z+w*x), 1-2*(x*x+y*y)]])
lines = []
for l in open(poses):
    t = l.split()
    if not t or t[0].startswith('#'):
        continue
    q = list(map(float, t[1:5])); tv = np.array(list(map(float, t[5:8])))
    R = rot(*q); C = -R.T @ tv
    lon, lat = tr.transform(C[0], C[1])
    g = pj.get_factors(lon, lat).meridian_convergence
    f, u = R[2], R[:, 2]
    heading = (math.degrees(math.atan2(f[0], f[1])) + g) % 360.0
    pitch = math.degrees(math.atan2(u[2], math.hypot(u[0], u[1])))
    roll = math.degrees(math.atan2(-u[0], -u[1]))
    alt = '-' if t[0].startswith('phone') else repr(C[2])
    lines.append('%s %r %r %s %r %r %r' % (t[0], lat, lon, alt, heading, pitch, roll))
lon, lat = tr.transform(C[0] + 20000.0, C[1])
lines.append('far_away.jpg %r %r - 10.0 0.0 0.0' % (lat, lon))
open(out, 'w').write('\n'.join(lines) + '\n')
"#;

fn renderloc(args: &[&str], dir: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_renderloc"))
        .args(args)
        .current_dir(dir)
        .env("RENDERLOC_MODELS", common::converted_models())
        .output()
        .unwrap()
}

fn poses(p: &Path) -> HashMap<String, Pose> {
    read_poses(p).unwrap().into_iter().collect()
}

#[test]
fn sensor_priors_on_a_utm_map_localize_as_pose_priors_and_as_the_local_map() {
    let dir = common::scratch("sensor_priors");
    let opts = SynthOptions { seed: 7, size: TownSize::Tiny, queries: Some(4), georef: true, ..SynthOptions::default() };
    generate_dataset(&dir, &opts).unwrap();
    common::run_python(TO_SENSORS, &[dir.join("map_geo/priors.txt").to_str().unwrap(), "32650", dir.join("sensors.txt").to_str().unwrap()]);

    // Back to poses: the priors' rotations and x-y exactly, a UAV's altitude; a phone stands
    // 1.5 m above the ground near its position (its GT is 1.5 m above the ground too).
    let out = renderloc(&["priors", "--map", "map_geo/town.obj", "--sensor-priors", "sensors.txt", "--out", "back.txt"], &dir);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("far_away.jpg: no prior") && err.contains("4 of 5 priors"), "{err}");
    let (given, back, gt) = (poses(&dir.join("map_geo/priors.txt")), poses(&dir.join("back.txt")), poses(&dir.join("map_geo/gt_poses.txt")));
    assert_eq!(back.len(), 4);
    for (name, p) in &given {
        let b = &back[name];
        assert!(b.angle_deg_to(p) < 1e-7, "{name}: {}°", b.angle_deg_to(p));
        assert!((b.center().xy() - p.center().xy()).norm() < 1e-6, "{name}");
        if name.starts_with("uav") {
            assert!((b.center().z - p.center().z).abs() < 1e-6, "{name}");
        } else {
            assert!((b.center().z - gt[name].center().z).abs() < 0.5, "{name}: z {} vs GT {}", b.center().z, gt[name].center().z);
        }
    }

    // Localized from the sensor readings as from the poses, and on the UTM map as on the local one.
    let common_args = ["--queries", "queries", "--intrinsics", "queries_intrinsics.txt"];
    let run = |map: &str, priors: &[&str], gt: &str, out: &str| {
        let mut a = vec!["localize", "--map", map];
        a.extend(common_args);
        a.extend(priors);
        a.extend(["--gt", gt, "--out", out]);
        let o = renderloc(&a, &dir);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        poses(&dir.join(out))
    };
    let from_sensors = run("map_geo/town.obj", &["--sensor-priors", "sensors.txt"], "map_geo/gt_poses.txt", "res_sensors.txt");
    let from_poses = run("map_geo/town.obj", &["--priors", "map_geo/priors.txt"], "map_geo/gt_poses.txt", "res_poses.txt");
    let local = run("map/town.obj", &["--priors", "priors.txt"], "gt_poses.txt", "res_local.txt");
    let local_gt = poses(&dir.join("gt_poses.txt"));
    let ds = Dataset::load(&dir.join("queries"), &dir.join("queries_intrinsics.txt"), &dir.join("priors.txt"), None).unwrap();
    assert!(local.len() >= 3, "{} of 4 localized on the local map", local.len());
    assert_eq!(from_sensors.keys().collect::<std::collections::BTreeSet<_>>(), from_poses.keys().collect());
    assert_eq!(from_poses.keys().collect::<std::collections::BTreeSet<_>>(), local.keys().collect());
    let mut sums = (0.0, 0.0);
    for q in &ds.queries {
        let Some(l) = local.get(&q.name) else { continue };
        let (s, p) = (&from_sensors[&q.name], &from_poses[&q.name]);
        let (el, ep) = (l.center_dist_to(&local_gt[&q.name]), p.center_dist_to(&gt[&q.name]));
        eprintln!("{}: local {el:.4} m, UTM {ep:.4} m, UTM from sensors {:.4} m", q.name, s.center_dist_to(&gt[&q.name]));
        assert!(s.center_dist_to(p) < 0.02 && s.angle_deg_to(p) < 0.05, "{}: sensors vs poses {} m", q.name, s.center_dist_to(p));
        sums.0 += el;
        sums.1 += ep;
    }
    // A sanity bound only: four queries do not measure the frames' difference (each render
    // differs in the last f32 bits, and a track may take another path; the estimator's own
    // invariance is `estimate::absolute_pose`'s far-from-the-origin test, the full town's is
    // measured in the README).
    let n = local.len() as f64;
    assert!(sums.1 / n < sums.0 / n + 0.05, "mean error {} m on the UTM map, {} m on the local one", sums.1 / n, sums.0 / n);

    // Bad input: a reading that does not parse (with its line), an unknown CRS, a map without one.
    std::fs::write(dir.join("bad.txt"), "a.jpg 30.9 117.3 - 10 0 0\nb.jpg 30.9 north - 10 0 0\n").unwrap();
    let o = renderloc(&["priors", "--map", "map_geo/town.obj", "--sensor-priors", "bad.txt", "--out", "x.txt"], &dir);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("bad.txt:2") && e.contains("\"north\""), "{e}");
    let o = renderloc(&["priors", "--map", "map_geo/town.obj", "--sensor-priors", "sensors.txt", "--crs", "EPSG:4326", "--out", "x.txt"], &dir);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("EPSG:4326"));
    let o = renderloc(&["priors", "--map", "map/town.obj", "--sensor-priors", "sensors.txt", "--out", "x.txt"], &dir);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--crs"));
    assert!(!dir.join("x.txt").exists(), "no output on failure");
    let _ = std::fs::remove_dir_all(&dir);
}
