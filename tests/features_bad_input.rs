//! Bad input to the learned features: documented errors or empty results, never panics.
#![cfg(feature = "learned")]

mod common;

use renderloc::features::lightglue_onnx::{OnnxExtractor, OnnxLightGlue};
use renderloc::features::{
    Extractor, Features, ImageView, LighterGlue, LighterGlueOptions, Matcher, MutualNearest, PixelFormat, XFeat,
    XFeatOptions,
};
use renderloc::Error;
use std::path::PathBuf;

fn models() -> PathBuf {
    common::shared().join("models")
}

fn backbone() -> PathBuf {
    models().join("xfeat_backbone_dyn.onnx")
}

fn lg_model() -> PathBuf {
    models().join("xfeat_lighterglue_dyn.onnx")
}

/// A deterministic textured grey image (xorshift noise blurred a little, plus blocks).
fn texture(w: usize, h: usize, seed: u64) -> Vec<u8> {
    let mut s = seed | 1;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let noise: Vec<f32> = (0..w * h).map(|_| (next() % 256) as f32).collect();
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let mut acc = 0.0;
            let mut n = 0.0;
            for dy in 0..3 {
                for dx in 0..3 {
                    let (xx, yy) = ((x + dx).min(w - 1), (y + dy).min(h - 1));
                    acc += noise[yy * w + xx];
                    n += 1.0;
                }
            }
            let block = if ((x / 16) + (y / 16)) % 2 == 0 { 60.0 } else { -60.0 };
            (acc / n + block).clamp(0.0, 255.0) as u8
        })
        .collect()
}

#[test]
fn features_missing_model_names_path_and_make_models() {
    let p = PathBuf::from("/nonexistent/xfeat_backbone.onnx");
    match XFeat::new(&p, XFeatOptions::default()) {
        Err(Error::Model(m)) => {
            assert!(m.contains("/nonexistent/xfeat_backbone.onnx") && m.contains("make models"), "{m}")
        }
        other => panic!("expected Error::Model, got {other:?}"),
    }
    assert!(matches!(LighterGlue::new(&p, LighterGlueOptions::default()), Err(Error::Model(_))));
}

#[test]
fn features_corrupt_model_is_an_error() {
    let d = common::scratch("features_corrupt");
    let p = d.join("garbage.onnx");
    std::fs::write(&p, b"this is not a protobuf \x00\x01\x02\xff\xfe").unwrap();
    assert!(matches!(XFeat::new(&p, XFeatOptions::default()), Err(Error::Model(_))));
    assert!(matches!(LighterGlue::new(&p, LighterGlueOptions::default()), Err(Error::Model(_))));
    // a truncated real model
    let bytes = std::fs::read(backbone()).unwrap();
    let t = d.join("truncated.onnx");
    std::fs::write(&t, &bytes[..bytes.len() / 3]).unwrap();
    assert!(XFeat::new(&t, XFeatOptions::default()).is_err());
}

#[test]
fn features_unexpected_contract_lists_expected_names() {
    // the matcher given as extractor and vice versa
    match XFeat::new(&lg_model(), XFeatOptions::default()) {
        Err(Error::Unsupported(m)) => assert!(m.contains("`image` (1,1,H,W)") && m.contains("kpts0"), "{m}"),
        other => panic!("expected Unsupported, got {other:?}"),
    }
    match LighterGlue::new(&backbone(), LighterGlueOptions::default()) {
        Err(Error::Unsupported(m)) => assert!(m.contains("`kpts0` (1,M,2)") && m.contains("heatmap"), "{m}"),
        other => panic!("expected Unsupported, got {other:?}"),
    }
    let fine = models().join("xfeat_fine_matcher.onnx");
    match OnnxExtractor::new(&fine, 1024, 1024, 1) {
        Err(Error::Unsupported(m)) => assert!(m.contains("`keypoints`") && m.contains("pair_desc"), "{m}"),
        other => panic!("expected Unsupported, got {other:?}"),
    }
    assert!(matches!(OnnxLightGlue::new(&fine, 0.1, 1), Err(Error::Unsupported(_))));
    // the XFeat backbone is not a LightGlue-ONNX extractor either (no keypoints output)
    assert!(matches!(OnnxExtractor::new(&backbone(), 1024, 1024, 1), Err(Error::Unsupported(_))));
}

#[test]
#[cfg_attr(debug_assertions, ignore = "tract in debug is slow: run with --release")]
fn features_blank_small_and_huge_images() {
    let mut xf =
        XFeat::new(&backbone(), XFeatOptions { max_image_side: 640, threads: 1, ..Default::default() }).unwrap();
    // blank → no keypoints, and matching empty sets → no matches
    let blank = vec![128u8; 320 * 240 * 3];
    let f = xf.extract(&ImageView::packed(&blank, 320, 240, PixelFormat::Bgr8).unwrap()).unwrap();
    assert!(f.is_empty(), "{} keypoints on a blank image", f.len());
    assert_eq!((f.image_width, f.image_height, f.dim), (320, 240, 64));
    f.validate().unwrap();
    let mut lg = LighterGlue::new(&lg_model(), LighterGlueOptions { threads: 1, ..Default::default() }).unwrap();
    let tex = texture(320, 240, 7);
    let ft = xf.extract(&ImageView::packed(&tex, 320, 240, PixelFormat::Gray8).unwrap()).unwrap();
    assert!(ft.len() > 50, "{} keypoints on texture", ft.len());
    assert!(lg.match_pair(&f, &ft).unwrap().is_empty());
    assert!(lg.match_pair(&ft, &f).unwrap().is_empty());
    assert!(MutualNearest::default().match_pair(&f, &f).unwrap().is_empty());
    // the same image matched to itself: nearly every keypoint to itself
    let m = lg.match_pair(&ft, &ft).unwrap();
    let same = m.iter().filter(|m| m.i0 == m.i1).count();
    assert!(same as f64 >= 0.9 * ft.len() as f64, "{same} of {}", ft.len());
    // smaller than 32 px: padded, keypoints inside the image
    let small = texture(20, 12, 3);
    let fs = xf.extract(&ImageView::packed(&small, 20, 12, PixelFormat::Gray8).unwrap()).unwrap();
    fs.validate().unwrap();
    assert!(fs.keypoints.iter().all(|k| k[0] >= 0.0 && k[0] <= 20.0 && k[1] >= 0.0 && k[1] <= 12.0));
    let one = [0u8; 3];
    assert!(xf.extract(&ImageView::packed(&one, 1, 1, PixelFormat::Rgb8).unwrap()).unwrap().len() <= 1);
    // huge: downscaled to 640 on the long side, keypoints back in original pixels
    let (w, h) = (4000usize, 3000usize);
    let big: Vec<u8> = texture(400, 300, 11).iter().flat_map(|&v| [v; 10]).collect::<Vec<u8>>();
    // rows of 4000 from 400-wide rows repeated 10× horizontally; repeat each row 10× vertically
    let mut huge = Vec::with_capacity(w * h);
    for r in big.chunks_exact(w) {
        for _ in 0..10 {
            huge.extend_from_slice(r);
        }
    }
    let fh = xf.extract(&ImageView::packed(&huge, w as u32, h as u32, PixelFormat::Gray8).unwrap()).unwrap();
    assert_eq!(xf.last_stats().input_size, (640, 480));
    assert!(!fh.is_empty());
    assert!(fh.keypoints.iter().all(|k| k[0] > 0.0 && k[0] < w as f32 && k[1] > 0.0 && k[1] < h as f32));
    // a view with a short buffer is an error, not a panic
    assert!(ImageView::new(&blank[..100], 320, 240, 960, PixelFormat::Rgb8).is_err());
    // mismatched descriptor lengths
    let mut other = ft.clone();
    other.dim = 32;
    other.descriptors.truncate(other.len() * 32);
    assert!(lg.match_pair(&ft, &other).is_err());
    let bad = Features {
        keypoints: vec![[f32::NAN, 1.0]],
        scores: vec![1.0],
        descriptors: vec![0.125; 64],
        dim: 64,
        image_width: 10,
        image_height: 10,
    };
    assert!(lg.match_pair(&bad, &ft).is_err());
}

#[test]
#[cfg_attr(debug_assertions, ignore = "tract in debug is slow: run with --release")]
fn features_generic_lightglue_reads_lighterglue_contract() {
    // OnnxLightGlue recognises the `scores` log-assignment contract and gives LighterGlue's matches
    let mut xf =
        XFeat::new(&backbone(), XFeatOptions { max_keypoints: 256, threads: 1, ..Default::default() }).unwrap();
    let a = texture(320, 256, 5);
    // the second image: the first shifted by (7, 4) px
    let b: Vec<u8> = (0usize..320 * 256)
        .map(|i| {
            let (x, y) = (i % 320, i / 320);
            a[(y.saturating_sub(4)) * 320 + x.saturating_sub(7)]
        })
        .collect();
    let fa = xf.extract(&ImageView::packed(&a, 320, 256, PixelFormat::Gray8).unwrap()).unwrap();
    let fb = xf.extract(&ImageView::packed(&b, 320, 256, PixelFormat::Gray8).unwrap()).unwrap();
    let mut lg = LighterGlue::new(&lg_model(), LighterGlueOptions { threads: 1, ..Default::default() }).unwrap();
    let mut g = OnnxLightGlue::new(&lg_model(), 0.1, 1).unwrap();
    let m1 = lg.match_pair(&fa, &fb).unwrap();
    let m2 = g.match_pair(&fa, &fb).unwrap();
    assert_eq!(m1, m2);
    // A synthetic texture shifted by (7, 4) px: enough matches to check the geometry below.
    assert!(m1.len() > 30, "{} matches", m1.len());
    let good = m1
        .iter()
        .filter(|m| {
            let (p, q) = (fa.keypoints[m.i0 as usize], fb.keypoints[m.i1 as usize]);
            ((q[0] - p[0] - 7.0).hypot(q[1] - p[1] - 4.0)) < 1.5
        })
        .count();
    // The synthetic texture repeats, so some matches are ambiguous; most must follow the shift.
    assert!(good as f64 >= 0.6 * m1.len() as f64, "{good} of {} follow the shift", m1.len());
}
