//! End to end: a tiny synthetic town (generated here, seeded), localized from its noisy priors
//! with the real renderer, XFeat + LighterGlue on tract and our LO-RANSAC.
#![cfg(feature = "learned")]

mod common;

use renderloc::eval::dataset::load_rgb8;
use renderloc::eval::{evaluate, Dataset, Threshold};
use renderloc::features::{ImageView, PixelFormat};
use renderloc::localize::{Localizer, LocalizerConfig};
use renderloc::render::{Map, MapOptions};
use renderloc::synth::dataset::{generate_dataset, SynthOptions};
use renderloc::synth::town::TownSize;

/// The tiny town (seed 7, 4 queries) the tests here share, generated once per test binary.
fn tiny_town() -> &'static (Dataset, Map) {
    static TOWN: std::sync::OnceLock<(Dataset, Map)> = std::sync::OnceLock::new();
    TOWN.get_or_init(|| {
        let opts = SynthOptions { seed: 7, size: TownSize::Tiny, queries: Some(4), ..SynthOptions::default() };
        common::synth_town("e2e_town", &opts)
    })
}

#[test]
fn tiny_town_queries_localize_within_1m_10deg() {
    let (ds, map) = tiny_town();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::phone(), &common::converted_models()).unwrap();
    let mut results = Vec::new();
    let mut stopped = 0;
    for q in &ds.queries {
        let cfg = if q.name.starts_with("uav") { LocalizerConfig::uav() } else { LocalizerConfig::phone() };
        loc.set_config(cfg).unwrap();
        let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
        let r = loc.localize(&map, &ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap(), &q.camera, &q.prior).unwrap();
        eprintln!("{}: {:?} inliers {} ({:.0} ms)", q.name, r.outcome.as_ref().map(|_| "localized"), r.inliers, r.times.total_ms);
        // A round of seeds ends at its first seed with `seed_stop_inliers`; the fallback round
        // runs exactly when no seed of the first round had support, and continues the numbering.
        let c = loc.config().clone();
        let round_len = |seeds: &[renderloc::localize::SeedDiag], n: usize| {
            seeds.iter().take(n).position(|s| s.inliers >= c.seed_stop_inliers).map_or(n, |k| k + 1)
        };
        let first = round_len(&r.seeds, c.seeds.count);
        // A phone prior on an object adds a round at the object's height, unless the first round
        // stopped early.
        let stopped_early = c.seed_stop_inliers > 0 && r.seeds.iter().take(first).any(|s| s.inliers >= c.seed_stop_inliers);
        let on_object = matches!(c.height, renderloc::localize::HeightMode::AboveSurface { .. }) && {
            let pc = q.prior.center();
            let g = renderloc::localize::ground::ground_near(&map, pc.x, pc.y, c.ground_radius_m, c.object_min_height_m).unwrap().unwrap();
            g.stand_z(c.object_min_height_m).1.is_some()
        };
        let alt = if on_object && !stopped_early { round_len(&r.seeds[first.min(r.seeds.len())..], c.fallback_seeds) } else { 0 };
        let first = first + alt;
        let supported = r.seeds.iter().take(first).any(|s| s.inliers >= c.min_inliers);
        let want = if supported { first } else { first + round_len(&r.seeds[first.min(r.seeds.len())..], c.fallback_seeds) };
        assert_eq!(r.seeds.len(), want, "{}: seed rounds", q.name);
        if first < c.seeds.count {
            stopped += 1;
            // Without the early stop every seed is scored, and the best of them is at least as good.
            let all = LocalizerConfig { seed_stop_inliers: 0, ..c.clone() };
            loc.set_config(all).unwrap();
            let r0 = loc.localize(&map, &ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap(), &q.camera, &q.prior).unwrap();
            assert_eq!(r0.seeds.len(), c.seeds.count, "{}: seed_stop_inliers = 0 scores all seeds", q.name);
            assert_eq!(r0.seeds[..first].iter().map(|s| s.inliers).collect::<Vec<_>>(), r.seeds.iter().map(|s| s.inliers).collect::<Vec<_>>());
        }
        // One thread (seeds scored one at a time) and the parallel seed workers give the same result.
        let one = LocalizerConfig { threads: 1, ..c.clone() };
        loc.set_config(one).unwrap();
        let r1 = loc.localize(&map, &ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap(), &q.camera, &q.prior).unwrap();
        assert_eq!(r1.seeds.iter().map(|s| (s.keypoints, s.matches, s.inliers)).collect::<Vec<_>>(), r.seeds.iter().map(|s| (s.keypoints, s.matches, s.inliers)).collect::<Vec<_>>(), "{}: seeds with one thread", q.name);
        assert_eq!(r1.outcome, r.outcome, "{}: result with one thread", q.name);
        if let Ok(p) = r.outcome {
            results.push((q.name.clone(), p));
        }
    }
    assert!(stopped > 0, "no query stopped its seed round early");
    let th = [Threshold { meters: 1.0, degrees: 10.0 }];
    let g = evaluate(&results, &ds.gt, &th);
    eprintln!("{}", renderloc::eval::format_table(&g, &th));
    let all = &g[0];
    assert!(all.recall[0] >= 0.75, "recall at (1 m, 10°) {} < 75 % on the tiny town", all.recall[0]);
}

#[test]
fn textureless_query_is_not_localized_and_bad_inputs_are_errors() {
    let out = common::scratch("e2e_blank");
    let opts = SynthOptions { seed: 3, size: TownSize::Tiny, queries: Some(1), ..SynthOptions::default() };
    generate_dataset(&out, &opts).expect("synth");
    let ds = Dataset::load(&out.join("queries"), &out.join("queries_intrinsics.txt"), &out.join("priors.txt"), None).unwrap();
    let map = Map::load(&out.join("map/town.obj"), &MapOptions::default()).unwrap();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::phone(), &common::converted_models()).unwrap();
    let q = &ds.queries[0];
    let (w, h) = (q.camera.width, q.camera.height);
    let grey = vec![128u8; (w * h * 3) as usize];
    let view = ImageView::new(&grey, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let r = loc.localize(&map, &view, &q.camera, &q.prior).unwrap();
    assert!(r.outcome.is_err(), "a blank image must not be localized");
    assert!(r.pose().is_none());
    // Image size different from its intrinsics.
    let small = vec![0u8; 30 * 20 * 3];
    let v = ImageView::new(&small, 30, 20, 90, PixelFormat::Rgb8).unwrap();
    let e = loc.localize(&map, &v, &q.camera, &q.prior).unwrap_err().to_string();
    assert!(e.contains("differs from its intrinsics"), "{e}");
    // A prior far outside the map.
    let far = renderloc::Pose::from_center(&q.prior.q, &(q.prior.center() + nalgebra::Vector3::new(1e5, 0.0, 0.0)));
    let e = loc.localize(&map, &view, &q.camera, &far).unwrap_err();
    assert!(matches!(e, renderloc::Error::PriorOutsideMap(_)), "{e}");
    // NaN prior.
    let mut nan = q.prior;
    nan.t.x = f64::NAN;
    assert!(loc.localize(&map, &view, &q.camera, &nan).is_err());
}

/// A phone prior over an object (a 3 m block on a sloped street) is placed 1.5 m above the
/// street beside it; with `ground_radius_m = 0`, above the block's top, as the paper does.
#[test]
fn phone_prior_on_an_object_is_placed_on_the_ground() {
    use renderloc::mesh::Mesh;
    let mut m = Mesh::default();
    let z = |x: f64, y: f64| 0.05 * x - 0.03 * y;
    for (x, y) in [(-30.0, -30.0), (30.0, -30.0), (30.0, 30.0), (-30.0, 30.0)] {
        m.positions.push([x as f32, y as f32, z(x, y) as f32]);
    }
    m.triangles.extend([[0, 1, 2], [0, 2, 3]]);
    // The block's top, 3 m over the street, 4 m × 2 m (a van): the prior lands on it.
    for (x, y) in [(-2.0, -1.0), (2.0, -1.0), (2.0, 1.0), (-2.0, 1.0)] {
        m.positions.push([x as f32, y as f32, (z(x, y) + 3.0) as f32]);
    }
    m.triangles.extend([[4, 5, 6], [4, 6, 7]]);
    let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
    let q = nalgebra::UnitQuaternion::from_euler_angles(-1.5, 0.0, 0.3);
    let prior = renderloc::Pose::from_center(&q, &nalgebra::Vector3::new(0.5, 0.2, 40.0));
    let mut loc = Localizer::from_models_dir(LocalizerConfig::phone(), &common::converted_models()).unwrap();
    let placed = loc.prepare_prior(&map, &prior).unwrap();
    let want = z(0.5, 0.2) + 1.5;
    assert!((placed.center().z - want).abs() < 0.02, "placed at {} (street + 1.5 m = {want})", placed.center().z);
    assert!((placed.center().xy() - prior.center().xy()).norm() < 1e-9);
    assert!(placed.q.angle_to(&prior.q) < 1e-12);
    // The paper's rule: on the block.
    loc.set_config(LocalizerConfig { ground_radius_m: 0.0, ..LocalizerConfig::phone() }).unwrap();
    let top = loc.prepare_prior(&map, &prior).unwrap();
    assert!((top.center().z - (want + 3.0)).abs() < 1e-3, "{}", top.center().z);
    // Off the block, both rules agree.
    let beside = renderloc::Pose::from_center(&q, &nalgebra::Vector3::new(8.0, -6.0, 40.0));
    let a = loc.prepare_prior(&map, &beside).unwrap();
    loc.set_config(LocalizerConfig::phone()).unwrap();
    let b = loc.prepare_prior(&map, &beside).unwrap();
    assert!((a.center().z - b.center().z).abs() < 1e-6 && (b.center().z - (z(8.0, -6.0) + 1.5)).abs() < 1e-3);
}

/// The real LighterGlue behind a gate: a pair the gate refuses gets no matches, as when the fine
/// matcher finds nothing between a photo and a render.
struct Gated {
    inner: renderloc::features::LighterGlue,
    answers: Box<dyn FnMut(&renderloc::features::Features, &renderloc::features::Features) -> bool + Send>,
}

impl renderloc::features::Matcher for Gated {
    fn match_pair(&mut self, f0: &renderloc::features::Features, f1: &renderloc::features::Features) -> renderloc::Result<Vec<renderloc::features::Match>> {
        if !(self.answers)(f0, f1) {
            return Ok(Vec::new());
        }
        self.inner.match_pair(f0, f1)
    }
    fn prepare_shape(&mut self, m: usize, n: usize) -> renderloc::Result<()> {
        self.inner.prepare_shape(m, n)
    }
}

/// When the best seed's refinement finds no support, the next-best seeds are refined
/// (`fine_fallback_seeds`); without them the query is not localized.
#[test]
fn next_best_seed_is_refined_when_the_best_finds_no_support() {
    use renderloc::features::{LighterGlue, LighterGlueOptions, XFeat, XFeatOptions};
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;
    let (ds, map) = tiny_town();
    let models = common::converted_models();
    // Every seed scored, so that there are next-best seeds to fall back on.
    let profile = |name: &str| if name.starts_with("uav") { LocalizerConfig::uav() } else { LocalizerConfig::phone() };
    // One localizer (models loaded once); each run sets the profile, the fallback count and how
    // many matcher calls fail, and counts the calls anew.
    let (calls, fail) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let lg = LighterGlue::new(&models.join("xfeat_lighterglue.onnx"), LighterGlueOptions::default()).unwrap();
    let x = XFeat::new(&models.join("xfeat_backbone.onnx"), XFeatOptions::default()).unwrap();
    // Answers nothing for its first `fail` pairs, then as the real one: the best seed's
    // refinement then finds no support, as a night photo's did on the full town.
    let (c, f) = (calls.clone(), fail.clone());
    let matcher = Gated { inner: lg, answers: Box::new(move |_, _| c.fetch_add(1, Ordering::SeqCst) >= f.load(Ordering::SeqCst)) };
    let loc = std::cell::RefCell::new(Localizer::new(LocalizerConfig::phone(), Box::new(x), Some(Box::new(matcher))).unwrap());
    let run = |q: &renderloc::eval::QueryItem, n_fail: usize, fallback: usize| {
        let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
        let view = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
        let mut loc = loc.borrow_mut();
        loc.set_config(LocalizerConfig { fine_fallback_seeds: fallback, seed_stop_inliers: 0, ..profile(&q.name) }).unwrap();
        calls.store(0, Ordering::SeqCst);
        fail.store(n_fail, Ordering::SeqCst);
        let r = loc.localize(map, &view, &q.camera, &q.prior).unwrap();
        (r, calls.load(Ordering::SeqCst))
    };
    // A query with at least two well-supported seeds.
    let q = ds
        .queries
        .iter()
        .find(|q| {
            let (r, _) = run(q, 0, 0);
            r.outcome.is_ok() && r.seeds.iter().filter(|s| s.inliers >= profile(&q.name).min_inliers).count() >= 2
        })
        .expect("a query with two supported seeds");
    // A matcher that never answers: the calls the best seed's track makes before it gives up.
    let (r_none, n_first) = run(q, usize::MAX, 0);
    assert!(r_none.outcome.is_err() && n_first >= 1, "{:?}, {n_first} calls", r_none.outcome);
    let first_seed = r_none.iterations.first().map(|i| i.from_seed);
    // The real matcher fails the best seed only: without fallback seeds, not localized …
    let (r0, _) = run(q, n_first, 0);
    assert!(r0.outcome.is_err(), "{}: localized without a fallback seed", q.name);
    // … with them, the next-best seed localizes the query.
    let (r2, _) = run(q, n_first, 2);
    let pose = r2.outcome.expect("localized from a fallback seed");
    let from: Vec<usize> = r2.iterations.iter().map(|i| i.from_seed).collect();
    let supported = r2.iterations.iter().filter(|i| i.inliers > 0).map(|i| i.from_seed).next_back();
    assert!(supported.is_some() && supported != first_seed, "iterations from seeds {from:?}, the best seed {first_seed:?}");
    let gt = ds.gt.iter().find(|(n, _)| n == &q.name).map(|(_, p)| *p).expect("GT pose");
    assert!(pose.center_dist_to(&gt) < 1.0 && pose.angle_deg_to(&gt) < 10.0, "{}: {:.2} m", q.name, pose.center_dist_to(&gt));
}

/// A query larger than `max_query_side_px` is localized at the working size: the same query
/// enlarged 2× (camera scaled with it) gives the pose of the original within centimetres, and
/// its inlier points come back in the enlarged image's pixels.
#[test]
fn a_large_query_is_localized_at_the_working_size() {
    use renderloc::localize::imageops::Rgb8;
    let (ds, map) = tiny_town();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::uav(), &common::converted_models()).unwrap();
    let q = ds.queries.iter().find(|q| q.name.starts_with("uav")).expect("a UAV query");
    let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
    let view = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let r1 = loc.localize(&map, &view, &q.camera, &q.prior).unwrap();
    let p1 = r1.outcome.clone().expect("the original size localizes");
    // Twice the size, capped back to the original's longer side.
    let big_cam = q.camera.scaled(2.0).unwrap();
    let big = Rgb8::from_view(&view).unwrap().resized(big_cam.width, big_cam.height);
    let cfg = LocalizerConfig { max_query_side_px: w.max(h) as usize, ..LocalizerConfig::uav() };
    assert_eq!(cfg.working_camera(&big_cam).unwrap(), q.camera, "the working camera is the original one");
    loc.set_config(cfg).unwrap();
    let r2 = loc.localize(&map, &big.view().unwrap(), &big_cam, &q.prior).unwrap();
    let p2 = r2.outcome.clone().expect("the enlarged query localizes");
    let gt = ds.gt.iter().find(|(n, _)| n == &q.name).map(|(_, p)| *p).expect("GT pose");
    eprintln!("{}: original {:.3} m, enlarged {:.3} m from GT; {:.3} m apart", q.name, p1.center_dist_to(&gt), p2.center_dist_to(&gt), p1.center_dist_to(&p2));
    assert!(p1.center_dist_to(&p2) < 0.25 && p1.angle_deg_to(&p2) < 0.5, "{:.3} m, {:.3}°", p1.center_dist_to(&p2), p1.angle_deg_to(&p2));
    // The seeds were rendered at the working size: the same renders, so the same keypoints.
    let kp = |r: &renderloc::localize::LocalizeResult| r.seeds.iter().map(|s| s.keypoints).collect::<Vec<_>>();
    let n = r1.seeds.len().min(r2.seeds.len());
    assert!(n > 0 && kp(&r1)[..n] == kp(&r2)[..n], "seed render keypoints {:?} vs {:?}", kp(&r1), kp(&r2));
    // Inlier points in the enlarged image's pixels, and on the enlarged image.
    let (bw, bh) = (big_cam.width as f64, big_cam.height as f64);
    assert!(!r2.inlier_points_px.is_empty());
    assert!(r2.inlier_points_px.iter().all(|p| p[0] >= 0.0 && p[0] <= bw && p[1] >= 0.0 && p[1] <= bh));
    assert!(r2.inlier_points_px.iter().any(|p| p[0] > w as f64 || p[1] > h as f64), "points not rescaled to the enlarged image");
    let maxx = r2.inlier_points_px.iter().map(|p| p[0]).fold(0.0, f64::max);
    assert!(maxx > 0.5 * bw, "inliers only in the left half: max x {maxx}");
}

/// A track that finds no support at the fine scale runs again with the query and the renders
/// at `weak_retry_scale`; without the retry the query is not localized.
#[test]
fn a_track_without_support_is_retried_at_the_weak_retry_scale() {
    use renderloc::features::{LighterGlue, LighterGlueOptions, XFeat, XFeatOptions};
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::sync::Arc;
    let (ds, map) = tiny_town();
    let models = common::converted_models();
    // The matcher, blind to images wider than a limit: at the fine scale it answers nothing, as
    // LighterGlue does between a photo and the blurred render of a near facade.
    let max_width = Arc::new(AtomicU32::new(u32::MAX));
    let lg = LighterGlue::new(&models.join("xfeat_lighterglue.onnx"), LighterGlueOptions::default()).unwrap();
    let x = XFeat::new(&models.join("xfeat_backbone.onnx"), XFeatOptions::default()).unwrap();
    let m = max_width.clone();
    let matcher = Gated { inner: lg, answers: Box::new(move |f0, f1| f0.image_width.max(f1.image_width) <= m.load(Ordering::SeqCst)) };
    let mut loc = Localizer::new(LocalizerConfig::uav(), Box::new(x), Some(Box::new(matcher))).unwrap();
    let q = ds.queries.iter().find(|q| q.name.starts_with("uav")).expect("a UAV query");
    let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
    let view = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let gt = ds.gt.iter().find(|(n, _)| n == &q.name).map(|(_, p)| *p).expect("GT pose");
    let mut run = |retry_scale: f64, blind_above: u32| {
        loc.set_config(LocalizerConfig { weak_retry_scale: retry_scale, ..LocalizerConfig::uav() }).unwrap();
        max_width.store(blind_above, Ordering::SeqCst);
        loc.localize(map, &view, &q.camera, &q.prior).unwrap()
    };
    // The matcher sees: a supported track is not retried.
    let r_sees = run(0.5, u32::MAX);
    assert!(r_sees.outcome.is_ok(), "{:?}", r_sees.outcome);
    assert!(r_sees.iterations.iter().all(|i| i.scale == 1.0), "a supported track is not retried");
    // Blind at the fine scale (the query's width; the retry's is half of it): without the
    // retry, not localized …
    let r_off = run(0.0, w - 1);
    assert!(r_off.outcome.is_err(), "localized by a blind matcher");
    // … with it, localized from iterations at half scale, its inliers in the query's pixels.
    let r = run(0.5, w - 1);
    let pose = r.outcome.clone().expect("localized at the retry scale");
    let scales: Vec<f64> = r.iterations.iter().map(|i| i.scale).collect();
    assert!(scales.contains(&1.0) && scales.contains(&0.5), "iteration scales {scales:?}");
    eprintln!("{}: {:.3} m, {:.2}° from GT at half scale; {} inliers", q.name, pose.center_dist_to(&gt), pose.angle_deg_to(&gt), r.inliers);
    assert!(pose.center_dist_to(&gt) < 1.0 && pose.angle_deg_to(&gt) < 10.0, "{:.2} m", pose.center_dist_to(&gt));
    let maxx = r.inlier_points_px.iter().map(|p| p[0]).fold(0.0, f64::max);
    assert!(maxx > 0.5 * w as f64 && maxx <= w as f64, "inliers not in the query's pixels: max x {maxx}");
}

#[test]
fn the_early_stop_never_ends_a_track_after_its_first_iteration() {
    // The first iteration's update is measured from the coarse estimate, which can be as far off
    // as the first fine estimate; a track with support always gets a refinement after it. With
    // stop thresholds no update can exceed, every supported track stops at exactly two.
    let (ds, map) = tiny_town();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::phone(), &common::converted_models()).unwrap();
    let mut tracks_seen = 0;
    for q in &ds.queries {
        let base = if q.name.starts_with("uav") { LocalizerConfig::uav() } else { LocalizerConfig::phone() };
        let cfg = LocalizerConfig { stop_translation_m: 1e6, stop_rotation_deg: 1e6, ..base };
        let min_inliers = cfg.min_inliers;
        loc.set_config(cfg).unwrap();
        let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
        let r = loc.localize(&map, &ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap(), &q.camera, &q.prior).unwrap();
        // consecutive iterations from one seed at one scale form a track
        let mut tracks: Vec<Vec<&renderloc::localize::IterDiag>> = Vec::new();
        for it in &r.iterations {
            match tracks.last_mut() {
                Some(t) if t[0].from_seed == it.from_seed && t[0].scale == it.scale => t.push(it),
                _ => tracks.push(vec![it]),
            }
        }
        for t in tracks.iter().filter(|t| t[0].inliers >= min_inliers) {
            tracks_seen += 1;
            assert_eq!(t.len(), 2, "{}: a supported track from seed {} ran {} iterations", q.name, t[0].from_seed, t.len());
        }
    }
    assert!(tracks_seen > 0, "no supported track in the tiny town");
}

/// The tiny town's map, its UAV query and that query's RGB pixels (width, height).
fn tiny_uav_query() -> (&'static Map, &'static renderloc::eval::dataset::QueryItem, Vec<u8>, u32, u32) {
    let (ds, map) = tiny_town();
    let q = ds.queries.iter().find(|q| q.name.starts_with("uav")).expect("a UAV query in the tiny town");
    let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
    (map, q, rgb, w, h)
}

#[test]
fn the_reported_covariance_is_the_refinement_covariance_times_covariance_scale() {
    // The scale changes only what is reported: the same poses, the covariance multiplied.
    let (map, q, rgb, w, h) = tiny_uav_query();
    let img = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::uav(), &common::converted_models()).unwrap();
    let mut run = |scale: f64| {
        loc.set_config(LocalizerConfig { covariance_scale: scale, ..LocalizerConfig::uav() }).unwrap();
        loc.localize(&map, &img, &q.camera, &q.prior).unwrap()
    };
    let (one, four) = (run(1.0), run(4.0));
    let (p1, p4) = (one.pose().expect("localized"), four.pose().expect("localized"));
    assert_eq!((p1.q, p1.t), (p4.q, p4.t));
    let (c1, c4) = (one.covariance.expect("a covariance"), four.covariance.expect("a covariance"));
    assert!(c1.iter().all(|v| v.is_finite()) && c1[(3, 3)] > 0.0);
    for (a, b) in c1.iter().zip(c4.iter()) {
        assert!((b - 4.0 * a).abs() <= 1e-12 * a.abs().max(1e-30), "{b} != 4 × {a}");
    }
    assert!(loc.set_config(LocalizerConfig { covariance_scale: 0.0, ..LocalizerConfig::uav() }).is_err());
    assert!(loc.set_config(LocalizerConfig { covariance_scale: f64::NAN, ..LocalizerConfig::uav() }).is_err());
}

#[test]
fn an_estimate_reached_by_a_final_step_above_max_final_step_is_not_converged() {
    // With a threshold below any real step, a track whose best estimate is its last iteration's
    // (no render made at it) cannot count as supported; the UAV query of the tiny town converges
    // onto its final estimate in its last iteration, so it is reported as not converged, with
    // the step that produced it and the estimate kept as the best guess.
    let (map, q, rgb, w, h) = tiny_uav_query();
    let img = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::uav(), &common::converted_models()).unwrap();
    let default = loc.localize(&map, &img, &q.camera, &q.prior).unwrap();
    assert!(default.outcome.is_ok(), "{:?}", default.outcome);
    let tight = LocalizerConfig { max_final_step_m: 1e-9, max_final_step_deg: 1e-9, ..LocalizerConfig::uav() };
    loc.set_config(tight).unwrap();
    let r = loc.localize(&map, &img, &q.camera, &q.prior).unwrap();
    match r.outcome {
        Err(renderloc::localize::NotLocalized::NotConverged { step_m, step_deg }) => {
            assert!(step_m > 1e-9 || step_deg > 1e-9, "{step_m} m {step_deg} deg");
            assert!(step_m < 1.0 && step_deg < 5.0, "the default would have accepted it: {step_m} m {step_deg} deg");
        }
        other => panic!("expected NotConverged, got {other:?}"),
    }
    assert!(r.best_guess.is_some());
    assert!(loc.set_config(LocalizerConfig { max_final_step_m: 0.0, ..LocalizerConfig::uav() }).is_err());
    assert!(loc.set_config(LocalizerConfig { max_final_step_deg: f64::NAN, ..LocalizerConfig::uav() }).is_err());
}

#[test]
fn the_render_at_the_best_estimate_is_what_confirms_it() {
    // The evidence `confirm_below_inliers` reads, on every tiny-town query: when the best
    // iteration (most inliers, ties to the later) is followed by another of its track, that one
    // was rendered at its estimate and its inliers are `inliers_at_estimate`; when it is its
    // track's last, no render was made at it (`None`), and the rule cannot apply. With the
    // threshold above any count every estimate counts as weak, so the outcome then rests on
    // that render alone: unchanged where it found ≥ `min_inliers` or none was made.
    // (The rule's cases: `config::tests::a_weak_estimate_needs_the_support_of_its_own_render`.)
    let (ds, map) = tiny_town();
    let mut checked = 0;
    for q in &ds.queries {
        let base = if q.name.starts_with("uav") { LocalizerConfig::uav() } else { LocalizerConfig::phone() };
        let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
        let img = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
        let mut loc = Localizer::from_models_dir(base.clone(), &common::converted_models()).unwrap();
        let default = loc.localize(map, &img, &q.camera, &q.prior).unwrap();
        let Some(p0) = default.pose().copied() else { continue };
        let its = &default.iterations;
        let k = (0..its.len()).filter(|&i| its[i].inliers == default.inliers).last().expect("the best iteration");
        let next = its.get(k + 1).filter(|n| n.from_seed == its[k].from_seed && n.scale == its[k].scale);
        assert_eq!(default.inliers_at_estimate, next.map(|n| n.inliers), "{}: {its:?}", q.name);
        // A localized result obeys the rule.
        assert_eq!(base.not_confirmed(default.inliers, default.inliers_at_estimate), None, "{}", q.name);
        if default.inliers_at_estimate.is_none_or(|n| n >= base.min_inliers) {
            loc.set_config(LocalizerConfig { confirm_below_inliers: usize::MAX, ..base.clone() }).unwrap();
            let strict = loc.localize(map, &img, &q.camera, &q.prior).unwrap();
            let p1 = strict.pose().expect("still localized");
            assert_eq!((p0.q, p0.t), (p1.q, p1.t), "{}", q.name);
        }
        checked += 1;
        assert!(loc.set_config(LocalizerConfig { confirm_below_inliers: 5, ..base }).is_err());
    }
    assert!(checked >= 2, "only {checked} tiny-town queries localized");
}

#[test]
fn the_uav_final_pose_pools_the_inliers_of_the_renders_near_it() {
    // Pooling changes only the final pose: the same track, inliers and covariance (from the best
    // render alone); the tiny town's UAV query has more than one render of its track near the
    // estimate, so the pooled pose differs, by little, and is still within 1 m, 10° of the truth.
    let (map, q, rgb, w, h) = tiny_uav_query();
    let (ds, _) = tiny_town();
    let gt = ds.gt.iter().find(|(n, _)| *n == q.name).map(|(_, p)| *p).expect("a true pose");
    let img = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let uav = LocalizerConfig::uav();
    assert!(uav.pool_within_m > 0.0 && uav.pool_within_deg > 0.0 && LocalizerConfig::phone().pool_within_m == 0.0);
    let mut loc = Localizer::from_models_dir(uav.clone(), &common::converted_models()).unwrap();
    let pooled = loc.localize(&map, &img, &q.camera, &q.prior).unwrap();
    loc.set_config(LocalizerConfig { pool_within_m: 0.0, ..uav.clone() }).unwrap();
    let single = loc.localize(&map, &img, &q.camera, &q.prior).unwrap();
    assert_eq!((pooled.inliers, pooled.covariance), (single.inliers, single.covariance));
    let (pp, ps) = (pooled.pose().expect("localized pooled"), single.pose().expect("localized alone"));
    assert!(pp != ps, "no other render was pooled");
    assert!(pp.center_dist_to(&ps) < 0.5 && pp.angle_deg_to(&ps) < 1.0, "{} m {} deg", pp.center_dist_to(&ps), pp.angle_deg_to(&ps));
    for p in [pp, ps] {
        assert!(p.center_dist_to(&gt) < 1.0 && p.angle_deg_to(&gt) < 10.0, "{} m {} deg from the truth", p.center_dist_to(&gt), p.angle_deg_to(&gt));
    }
    eprintln!("pooled {:.3} m, alone {:.3} m from the truth", pp.center_dist_to(&gt), ps.center_dist_to(&gt));
    for bad in [-1.0, f64::NAN] {
        assert!(loc.set_config(LocalizerConfig { pool_within_m: bad, ..uav.clone() }).is_err());
        assert!(loc.set_config(LocalizerConfig { pool_within_deg: bad, ..uav.clone() }).is_err());
    }
}

#[test]
fn a_gravity_prior_holds_the_tilt_of_the_estimate() {
    // The prior's gravity is used as a soft tilt prior: stated as near-certain, the estimate's
    // tilt follows it, whether it is the truth's or 2° off it; the image alone gives a third.
    let (map, q, rgb, w, h) = tiny_uav_query();
    let (ds, _) = tiny_town();
    let gt = ds.gt.iter().find(|(n, _)| *n == q.name).map(|(_, p)| *p).expect("a true pose");
    let img = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
    let up = |p: &renderloc::Pose| p.rotation() * nalgebra::Vector3::z();
    let tilt = |a: &renderloc::Pose, b: &renderloc::Pose| up(a).angle(&up(b)).to_degrees();
    // The truth's tilt with the prior's centre and a heading 10° off (a turn about world up).
    let turn = nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::z() * 10f64.to_radians());
    let level = renderloc::Pose::from_center(&(gt.q * turn), &q.prior.center());
    let tipped_q = nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::x() * 2f64.to_radians()) * level.q;
    let tipped = renderloc::Pose::from_center(&tipped_q, &q.prior.center());
    assert!(tilt(&level, &gt) < 1e-6 && (1.9..=2.0).contains(&tilt(&tipped, &gt)), "{}", tilt(&tipped, &gt));
    assert_eq!(LocalizerConfig::uav().gravity_sigma_deg, 0.0);
    assert!(LocalizerConfig::phone().gravity_sigma_deg > 0.0);
    let held = LocalizerConfig { gravity_sigma_deg: 0.01, ..LocalizerConfig::uav() };
    let mut loc = Localizer::from_models_dir(held.clone(), &common::converted_models()).unwrap();
    let mut run = |prior: &renderloc::Pose| loc.localize(&map, &img, &q.camera, prior).unwrap().best_guess.expect("an estimate");
    let (a, b) = (run(&level), run(&tipped));
    eprintln!("tilt from the truth: held at the truth {:.4}°, held 2° off {:.3}°", tilt(&a, &gt), tilt(&b, &gt));
    assert!(tilt(&a, &gt) < 0.05, "{}", tilt(&a, &gt));
    assert!(tilt(&b, &tipped) < 0.1 && tilt(&b, &gt) > 1.5, "{} {}", tilt(&b, &tipped), tilt(&b, &gt));
    let free = LocalizerConfig { gravity_sigma_deg: 0.0, ..held.clone() };
    loc.set_config(free).unwrap();
    let c = loc.localize(&map, &img, &q.camera, &tipped).unwrap().best_guess.expect("an estimate");
    eprintln!("tilt from the truth without the prior: {:.3}°", tilt(&c, &gt));
    assert!(tilt(&c, &gt) < 0.5, "{}", tilt(&c, &gt));
    for bad in [-1.0, f64::NAN] {
        assert!(loc.set_config(LocalizerConfig { gravity_sigma_deg: bad, ..held.clone() }).is_err());
    }
}

#[test]
fn a_prior_accuracy_widens_the_seed_search_to_reach_a_poor_prior() {
    // Phone priors 10 m and 80° off (a street-canyon fix): beyond the profile's seeds (5 m,
    // ±60°) and its fallback (7.5 m, ±90°). Given the accuracy the sensors would report, the
    // search covers them.
    use renderloc::localize::seeds::rotate_seed;
    use renderloc::localize::PriorAccuracy;
    let (ds, map) = tiny_town();
    let mut loc = Localizer::from_models_dir(LocalizerConfig::phone(), &common::converted_models()).unwrap();
    let acc = PriorAccuracy { horizontal_m: 8.0, heading_deg: 46.0 };
    let wide = LocalizerConfig::phone().widened_for(&acc).unwrap();
    let (lo, hi) = map.bounds();
    let mid = (lo + hi) / 2.0;
    let (mut rescued, mut phones) = (0, 0);
    for q in ds.queries.iter().filter(|q| q.name.starts_with("phone")) {
        phones += 1;
        let gt = ds.gt.iter().find(|(n, _)| *n == q.name).unwrap().1;
        // 10 m towards the town's middle (so the prior stays on the map), heading 80° off.
        let c = gt.center();
        let mut d = (mid - c).xy();
        d /= d.norm();
        let at = c + nalgebra::Vector3::new(10.0 * d.x, 10.0 * d.y, 0.0);
        let prior = rotate_seed(&gt, &at, 80f64.to_radians(), 0.0);
        let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
        let view = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8).unwrap();
        let err = |r: &renderloc::localize::LocalizeResult| r.pose().map(|p| (p.center_dist_to(&gt), p.angle_deg_to(&gt)));
        let r0 = loc.localize(&map, &view, &q.camera, &prior).unwrap();
        let r1 = loc.localize_with_accuracy(&map, &view, &q.camera, &prior, &acc).unwrap();
        eprintln!("{}: default {:?} ({} seeds), with accuracy {:?} ({} seeds)", q.name, err(&r0), r0.seeds.len(), err(&r1), r1.seeds.len());
        // The widened seeds stand within the widened radius (times the fallback's factor), and
        // some beyond the profile's reach.
        let placed = loc.prepare_prior(&map, &prior).unwrap();
        let dist: Vec<f64> = r1.seeds.iter().map(|s| (s.pose.center() - placed.center()).xy().norm()).collect();
        assert!(dist.iter().all(|&x| x <= wide.seeds.radius_m * wide.fallback_expand + 1e-9), "{}: {dist:?}", q.name);
        let profile_reach = LocalizerConfig::phone().seeds.radius_m * LocalizerConfig::phone().fallback_expand;
        assert!(dist.iter().any(|&x| x > profile_reach), "{}: no seed beyond {profile_reach} m", q.name);
        // The widened count is scored unless a seed good enough to stop the round came first.
        let stopped = r1.seeds.iter().any(|s| s.inliers >= wide.seed_stop_inliers);
        assert!(wide.seeds.count > 15 && (r1.seeds.len() >= wide.seeds.count || stopped), "{}: {} seeds", q.name, r1.seeds.len());
        let good = |e: Option<(f64, f64)>| e.is_some_and(|(m, deg)| m < 1.0 && deg < 10.0);
        // Not asserted per query: other seeds can end another track elsewhere (here one query the
        // profile's fallback had found to 0.18 m ended 1.2 m off; on the full towns the widened
        // search moved results both ways, see README).
        rescued += (good(err(&r1)) && !good(err(&r0))) as usize;
    }
    assert!(phones > 0);
    assert!(rescued >= 1, "no phone query lost with the profile's search was localized with the widened one");
}
