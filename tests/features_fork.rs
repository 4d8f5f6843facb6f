//! Forked extractors (the localizer's parallel seed workers): same features as the parent, the
//! parent's optimised plans shared, and concurrent extraction from several threads.
#![cfg(feature = "learned")]

mod common;

use renderloc::features::{Extractor, Features, ImageView, PixelFormat, XFeat, XFeatOptions};

/// A deterministic textured grey image: xorshift noise plus a block pattern.
fn texture(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut s = seed | 1;
    (0..w * h)
        .map(|i| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let (x, y) = (i % w, i / w);
            let block = if ((x / 16) + (y / 16)) % 2 == 0 { 70 } else { 0 };
            ((s % 160) as u32 + block) as u8
        })
        .collect()
}

fn extract(e: &mut dyn Extractor, img: &[u8], w: u32, h: u32) -> Features {
    e.extract(&ImageView::new(img, w, h, w as usize, PixelFormat::Gray8).unwrap()).unwrap()
}

/// Asserts every `(image, features)` result equals `want[image]` bit for bit; returns how many there were.
fn assert_all_equal(got: Vec<Vec<(usize, Features)>>, want: &[Features]) -> usize {
    let mut n = 0;
    for (k, f) in got.into_iter().flatten() {
        assert_eq!(f.keypoints, want[k].keypoints, "image {k}");
        assert_eq!(f.descriptors, want[k].descriptors, "image {k}");
        n += 1;
    }
    n
}

#[test]
fn features_forks_match_the_parent_and_share_its_plans() {
    let path = common::shared().join("models/xfeat_backbone_dyn.onnx");
    let mut parent = XFeat::new(&path, XFeatOptions { max_keypoints: 512, threads: 2, ..Default::default() }).unwrap();
    let (w, h) = (320u32, 224u32);
    let imgs: Vec<Vec<u8>> = (0..4).map(|k| texture(w as usize, h as usize, 11 + k)).collect();
    let want: Vec<Features> = imgs.iter().map(|im| extract(&mut parent, im, w, h)).collect();
    assert!(want.iter().all(|f| f.keypoints.len() == 512), "the test images must give full keypoint sets");

    let mut forks: Vec<Box<dyn Extractor>> = (0..2).map(|_| parent.fork(1).unwrap().expect("XFeat forks")).collect();
    // Two threads at once, each on its own fork, each image twice: bit-identical to the parent
    // (one thread or two, tract splits the products by output tiles, not by sums).
    let got: Vec<Vec<(usize, Features)>> = std::thread::scope(|s| {
        let hs: Vec<_> = forks
            .iter_mut()
            .enumerate()
            .map(|(t, f)| {
                let imgs = &imgs;
                s.spawn(move || {
                    (0..imgs.len() * 2).filter(|k| k % 2 == t).map(|k| (k % imgs.len(), extract(f.as_mut(), &imgs[k % imgs.len()], w, h))).collect()
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(assert_all_equal(got, &want), 8);

    // Plans are shared: a size a fork optimised is the parent's too (a fresh extractor pays).
    let _ = extract(forks[0].as_mut(), &texture(256, 192, 5), 256, 192);
    let _ = extract(&mut parent, &texture(256, 192, 6), 256, 192);
    assert_eq!(parent.last_stats().optimise_ms, 0.0, "the parent optimised a size its fork had");
    let mut fresh = XFeat::new(&path, XFeatOptions { threads: 1, ..Default::default() }).unwrap();
    let _ = extract(&mut fresh, &texture(256, 192, 6), 256, 192);
    assert!(fresh.last_stats().optimise_ms > 0.0);
    // Bad fork options are errors.
    assert!(parent.fork(0).is_err());
}

/// Several two-thread extractors at once share one tract pool. A run goes into the pool's
/// workers when no other run is there, and the others run from their own threads meanwhile: no
/// run may be stolen into a worker that is inside another run's matrix product (without the
/// one-run slot, "RefCell already borrowed" aborted this test in six runs of six).
#[test]
fn concurrent_two_thread_extractors_share_the_pool_safely() {
    let path = common::shared().join("models/xfeat_backbone_dyn.onnx");
    let opts = XFeatOptions { max_keypoints: 256, threads: 2, ..Default::default() };
    let (w, h) = (320u32, 224u32);
    let imgs: Vec<Vec<u8>> = (0..3).map(|k| texture(w as usize, h as usize, 31 + k)).collect();
    let mut reference = XFeat::new(&path, opts.clone()).unwrap();
    let want: Vec<Features> = imgs.iter().map(|im| extract(&mut reference, im, w, h)).collect();
    let got: Vec<Vec<(usize, Features)>> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..4)
            .map(|t| {
                let (imgs, path, opts) = (&imgs, &path, opts.clone());
                s.spawn(move || {
                    let mut x = XFeat::new(path, opts).unwrap();
                    (0..12).map(|k| (k + t) % imgs.len()).map(|i| (i, extract(&mut x, &imgs[i], w, h))).collect()
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(assert_all_equal(got, &want), 48);
}
