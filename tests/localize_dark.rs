//! Dark queries: the smoothing after the gamma brightening (`denoise_dark_sigma_px`) gives more
//! correct matches on night photos — real XFeat on tract, the night queries of a synthetic town
//! (not the one the defaults were chosen on) against renders at their ground-truth poses, where
//! a correct match has the same pixel in both images.
#![cfg(feature = "learned")]

mod common;

use renderloc::eval::dataset::load_rgb8;
use renderloc::features::{Extractor, Features, ImageView, Matcher, MutualNearest, PixelFormat, XFeat, XFeatOptions};
use renderloc::localize::imageops::Rgb8;
use renderloc::localize::LocalizerConfig;
use renderloc::render::RenderRequest;
use renderloc::synth::dataset::SynthOptions;
use renderloc::synth::town::TownSize;

fn features(x: &mut XFeat, img: &Rgb8) -> Features {
    x.extract(&ImageView::new(&img.data, img.width, img.height, img.width as usize * 3, PixelFormat::Rgb8).unwrap()).unwrap()
}

/// Mutual-nearest-neighbour matches of `q` to `r`, and how many join the same pixel (≤ 4 px).
fn matches(q: &Features, r: &Features) -> (usize, usize) {
    let m = MutualNearest::default().match_pair(q, r).unwrap();
    let good = m
        .iter()
        .filter(|x| {
            let (a, b) = (q.keypoints[x.i0 as usize], r.keypoints[x.i1 as usize]);
            (a[0] - b[0]).hypot(a[1] - b[1]) < 4.0
        })
        .count();
    (m.len(), good)
}

#[test]
fn smoothing_brightened_night_queries_gives_more_correct_matches() {
    // Queries 4, 5, 10 and 11 are night photos (the generator cycles through six kinds).
    let opts = SynthOptions { seed: 7, size: TownSize::Small, queries: Some(12), ..SynthOptions::default() };
    let (ds, map) = common::synth_town("dark_town", &opts);
    let mut x = XFeat::new(&common::converted_models().join("xfeat_backbone.onnx"), XFeatOptions { max_keypoints: 1024, threads: 2, ..Default::default() }).unwrap();
    let (mut plain, mut smoothed) = ((0, 0), (0, 0));
    let mut dark = 0;
    for q in ds.queries.iter().filter(|q| q.name.contains("night")) {
        let cfg = if q.name.starts_with("uav") { LocalizerConfig::uav() } else { LocalizerConfig::phone() };
        let (w, h, rgb) = load_rgb8(&q.image_path).unwrap();
        let mut img = Rgb8 { width: w, height: h, data: rgb };
        assert!(img.brighten_dark(cfg.brighten_below_mean, cfg.brighten_to_mean).is_some(), "{}: not dark", q.name);
        dark += 1;
        let gt = ds.gt.iter().find(|g| g.0 == q.name).map(|g| g.1).unwrap();
        let mut blurred = img.clone();
        blurred.blur(cfg.denoise_dark_sigma_px);
        // At both scales the localizer matches at: seeds coarse, refinement fine.
        for scale in [cfg.coarse_scale, cfg.fine_scale] {
            let cam = q.camera.scaled(scale).unwrap();
            let r = map.render(&cam, &gt, &RenderRequest { threads: 2, ..RenderRequest::default() }).unwrap();
            let fr = features(&mut x, &Rgb8 { width: r.width, height: r.height, data: r.color.clone() });
            let a = matches(&features(&mut x, &img.resized(cam.width, cam.height)), &fr);
            let b = matches(&features(&mut x, &blurred.resized(cam.width, cam.height)), &fr);
            eprintln!("{} at {scale}, σ {}: matches {} → {}, correct {} → {}", q.name, cfg.denoise_dark_sigma_px, a.0, b.0, a.1, b.1);
            plain = (plain.0 + a.0, plain.1 + a.1);
            smoothed = (smoothed.0 + b.0, smoothed.1 + b.1);
        }
    }
    assert_eq!(dark, 4, "four night queries");
    eprintln!("all: matches {} → {}, correct {} → {}", plain.0, smoothed.0, plain.1, smoothed.1);
    // Measured: 766 → 981 correct (+28 %).
    assert!(smoothed.1 as f64 > 1.1 * plain.1 as f64, "correct matches {} smoothed against {} plain", smoothed.1, plain.1);
    let share = |m: (usize, usize)| m.1 as f64 / m.0.max(1) as f64;
    assert!(share(smoothed) > share(plain), "correct share {:.3} smoothed against {:.3}", share(smoothed), share(plain));
}
