//! Determinism and concurrency: one shared map, N threads (2, 4, 8) each with its own localizer,
//! the same queries → bit-identical poses to the single-threaded run; and the same inputs and
//! seed give bit-identical poses across runs and across rendering thread counts.
#![cfg(feature = "learned")]

mod common;

use renderloc::eval::dataset::load_rgb8;
use renderloc::eval::Dataset;
use renderloc::features::{ImageView, PixelFormat};
use renderloc::localize::{Localizer, LocalizerConfig};
use renderloc::render::{Map, MapOptions};
use renderloc::synth::dataset::{generate_dataset, SynthOptions};
use renderloc::synth::town::TownSize;
use renderloc::Camera;
use std::path::PathBuf;

fn models() -> PathBuf {
    let d = std::env::var_os("RENDERLOC_MODELS").map(PathBuf::from).unwrap_or_else(|| common::root().join("build/models"));
    assert!(d.join("xfeat_backbone.onnx").is_file(), "models not found in {} (run `make models`)", d.display());
    d
}

struct Query {
    name: String,
    w: u32,
    h: u32,
    rgb: Vec<u8>,
    camera: Camera,
    prior: renderloc::Pose,
}

fn config_for(name: &str, threads: usize) -> LocalizerConfig {
    let mut c = if name.starts_with("uav") { LocalizerConfig::uav() } else { LocalizerConfig::phone() };
    c.threads = threads;
    // Lighter than the profile (same code paths) so that 34 localizations fit the test budget.
    c.max_keypoints = 512;
    c.seeds.count = 8;
    c.iterations = 2;
    c
}

/// Every number of the outcome as raw bits (pose, or the reason plus the best guess), inliers.
fn fingerprint(loc: &mut Localizer, map: &Map, q: &Query, threads: usize) -> Vec<u64> {
    loc.set_config(config_for(&q.name, threads)).expect("config");
    let view = ImageView::new(&q.rgb, q.w, q.h, q.w as usize * 3, PixelFormat::Rgb8).expect("view");
    let r = loc.localize(map, &view, &q.camera, &q.prior).expect("localize");
    let mut bits = vec![r.inliers as u64, r.outcome.is_ok() as u64];
    let p = r.pose().copied().or(r.best_guess).unwrap_or_default();
    bits.extend(p.wxyz().iter().chain(p.t.iter()).map(|v| v.to_bits()));
    bits
}

fn town() -> (Map, Vec<Query>) {
    let out = common::scratch("reliability_town");
    let opts = SynthOptions { seed: 11, size: TownSize::Tiny, queries: Some(2), ..SynthOptions::default() };
    generate_dataset(&out, &opts).expect("synth");
    let ds = Dataset::load(&out.join("queries"), &out.join("queries_intrinsics.txt"), &out.join("priors.txt"), None).expect("dataset");
    let map = Map::load(&out.join("map/town.obj"), &MapOptions::default()).expect("map");
    let queries = ds
        .queries
        .iter()
        .map(|q| {
            let (w, h, rgb) = load_rgb8(&q.image_path).expect("image");
            Query { name: q.name.clone(), w, h, rgb, camera: q.camera.clone(), prior: q.prior }
        })
        .collect();
    (map, queries)
}

#[test]
fn same_seed_same_pose_across_runs_threads_and_concurrent_localizers() {
    let (map, queries) = town();
    let dir = models();
    let mut loc = Localizer::from_models_dir(config_for("phone", 1), &dir).expect("localizer");
    // Reference: one thread everywhere.
    let reference: Vec<Vec<u64>> = queries.iter().map(|q| fingerprint(&mut loc, &map, q, 1)).collect();
    assert!(reference.iter().any(|b| b[1] == 1), "at least one query must localize for the comparison to mean something");

    // Determinism: again in the same localizer, in a fresh localizer, and with 2 render threads.
    for (q, want) in queries.iter().zip(&reference) {
        assert_eq!(&fingerprint(&mut loc, &map, q, 1), want, "{}: second run differs", q.name);
        assert_eq!(&fingerprint(&mut loc, &map, q, 2), want, "{}: 2 render threads differ from 1", q.name);
    }
    let mut fresh = Localizer::from_models_dir(config_for("phone", 1), &dir).expect("localizer");
    for (q, want) in queries.iter().zip(&reference) {
        assert_eq!(&fingerprint(&mut fresh, &map, q, 0), want, "{}: a fresh localizer differs", q.name);
    }
    drop((loc, fresh));

    // Concurrency: N localizers over one map at once, each over every query.
    for n in [2usize, 4, 8] {
        let per_thread: Vec<Vec<Vec<u64>>> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..n)
                .map(|i| {
                    let (map, queries, dir) = (&map, &queries, &dir);
                    s.spawn(move || {
                        let mut loc = Localizer::from_models_dir(config_for("phone", 1), dir).expect("localizer");
                        // Start at a different query per thread so different stages overlap.
                        (0..queries.len())
                            .map(|k| {
                                let j = (k + i) % queries.len();
                                (j, fingerprint(&mut loc, map, &queries[j], 1))
                            })
                            .fold(vec![Vec::new(); queries.len()], |mut acc, (j, b)| {
                                acc[j] = b;
                                acc
                            })
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().expect("thread panicked")).collect()
        });
        for (i, got) in per_thread.iter().enumerate() {
            for (j, want) in reference.iter().enumerate() {
                assert_eq!(&got[j], want, "N = {n}, thread {i}, {}: differs from the single-threaded run", queries[j].name);
            }
        }
        eprintln!("N = {n}: {} localizations identical to the single-threaded run", n * queries.len());
    }
}
