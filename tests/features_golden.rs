//! Our tract XFeat pipeline against the original PyTorch XFeat (golden outputs in
//! ../shared/models/reference, see its README): the same keypoints (≥ 98 % within 0.5 px),
//! descriptors to 1e-3, MNN and LighterGlue match counts within 2 %.
//!
//! The golden run decoded its JPEGs with libjpeg-turbo (PIL). Our `load_rgb` (the `image` crate's
//! zune-jpeg) gives pixels up to 4/255 off on ~23 % of the fountain pixels, which alone moves ~5 %
//! of the keypoints; so the asserted comparison feeds the pipeline the reference decoder's pixels
//! (OpenCV's `imread`, the same libjpeg-turbo output, checked equal to PIL's), and the figures with
//! our own decoder are printed beside them. For the PNGs both decoders must agree exactly.
#![cfg(feature = "learned")]

mod common;

use renderloc::features::image::load_rgb;
use renderloc::features::{
    Extractor, Features, ImageView, LighterGlue, LighterGlueOptions, Matcher, MutualNearest, PixelFormat, XFeat,
    XFeatOptions,
};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Dumps every array of an .npz as raw little-endian f32 (`<dir>/<key>.f32`), printing `key n` lines.
const DUMP: &str = r#"
import sys, numpy as np
d = np.load(sys.argv[1]); out = sys.argv[2]
for k in d.files:
    a = np.ascontiguousarray(d[k]).astype('<f4')
    a.tofile(f"{out}/{k}.f32")
    print(k, a.size)
"#;

fn load_npz(path: &Path, dir: &Path) -> HashMap<String, Vec<f32>> {
    std::fs::create_dir_all(dir).unwrap();
    let out = common::run_python(DUMP, &[path.to_str().unwrap(), dir.to_str().unwrap()]);
    let mut m = HashMap::new();
    for line in out.lines() {
        let mut it = line.split_whitespace();
        let (k, n): (String, usize) = (it.next().unwrap().into(), it.next().unwrap().parse().unwrap());
        let b = std::fs::read(dir.join(format!("{k}.f32"))).unwrap();
        let v: Vec<f32> = b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        assert_eq!(v.len(), n);
        m.insert(k, v);
    }
    m
}

/// Decodes each image with OpenCV (libjpeg-turbo, as the golden run's PIL) to raw RGB8
/// `<dir>/<i>.rgb`, printing `w h` lines.
const DECODE: &str = r#"
import sys, cv2
out = sys.argv[1]
for i, p in enumerate(sys.argv[2:]):
    im = cv2.imread(p, cv2.IMREAD_COLOR)
    assert im is not None, p
    open(f"{out}/{i}.rgb", "wb").write(im[:, :, ::-1].tobytes())
    print(im.shape[1], im.shape[0])
"#;

fn models() -> PathBuf {
    common::shared().join("models")
}

struct Golden {
    kp: Vec<[f32; 2]>,
    desc: Vec<f32>,
}

/// Compares ours to the golden set; returns (share within 0.5 px, max descriptor diff, our index per golden).
fn compare(ours: &Features, g: &Golden) -> (f64, f32, Vec<Option<usize>>) {
    let mut within = 0;
    let mut maxd = 0f32;
    let mut map = vec![];
    for (gi, k) in g.kp.iter().enumerate() {
        let mut best = (f32::INFINITY, 0usize);
        for (i, o) in ours.keypoints.iter().enumerate() {
            let d = (o[0] - k[0]).hypot(o[1] - k[1]);
            if d < best.0 {
                best = (d, i);
            }
        }
        if best.0 <= 0.5 {
            within += 1;
            let a = ours.descriptor(best.1);
            let b = &g.desc[gi * 64..(gi + 1) * 64];
            for (x, y) in a.iter().zip(b) {
                maxd = maxd.max((x - y).abs());
            }
            map.push(Some(best.1));
        } else {
            map.push(None);
        }
    }
    (within as f64 / g.kp.len() as f64, maxd, map)
}

/// Share of the golden index pairs that our matches reproduce (through the keypoint maps).
fn same_pairs(golden: &[f32], ours: &[(u32, u32)], map0: &[Option<usize>], map1: &[Option<usize>]) -> f64 {
    let set: std::collections::HashSet<(u32, u32)> = ours.iter().copied().collect();
    let pairs: Vec<(usize, usize)> = golden.chunks_exact(2).map(|c| (c[0] as usize, c[1] as usize)).collect();
    let hit = pairs
        .iter()
        .filter(|(a, b)| match (map0[*a], map1[*b]) {
            (Some(x), Some(y)) => set.contains(&(x as u32, y as u32)),
            _ => false,
        })
        .count();
    hit as f64 / pairs.len().max(1) as f64
}

#[test]
fn features_golden_xfeat_matches_pytorch() {
    let refdir = models().join("reference");
    if !refdir.is_dir() {
        println!("SKIPPED: {} absent (the shared models and golden outputs are not checked out)", refdir.display());
        return;
    }
    let scratch = common::scratch("features_golden");
    let data = common::shared().join("data");
    let images: [(&str, PathBuf); 6] = [
        ("fountain_q0000", data.join("fountain/queries/q0000.jpg")),
        ("fountain_m0000", data.join("fountain/map/m0000.jpg")),
        ("fountain_q0005", data.join("fountain/queries/q0005.jpg")),
        ("fountain_m0002", data.join("fountain/map/m0002.jpg")),
        ("graf1", data.join("opencv_graf/graf1.png")),
        ("graf3", data.join("opencv_graf/graf3.png")),
    ];
    let mut args = vec![scratch.to_str().unwrap()];
    args.extend(images.iter().map(|(_, p)| p.to_str().unwrap()));
    let sizes: Vec<(u32, u32)> = common::run_python(DECODE, &args)
        .lines()
        .map(|l| {
            let v: Vec<u32> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            (v[0], v[1])
        })
        .collect();
    assert_eq!(sizes.len(), images.len());
    let mut xf = XFeat::new(&models().join("xfeat_backbone_dyn.onnx"), XFeatOptions::default()).unwrap();
    let mut lg = LighterGlue::new(&models().join("xfeat_lighterglue_dyn.onnx"), LighterGlueOptions::default()).unwrap();
    // per image: (features from the reference pixels, from our decoder, golden → ours index maps)
    let mut feats: HashMap<&str, [Features; 2]> = HashMap::new();
    let mut maps: HashMap<&str, [Vec<Option<usize>>; 2]> = HashMap::new();
    for (i, (tag, path)) in images.iter().enumerate() {
        let g = load_npz(&refdir.join(format!("{tag}.npz")), &scratch.join(tag));
        let golden = Golden {
            // OpenCV convention in the file: +0.5 for COLMAP
            kp: g["keypoints"].chunks_exact(2).map(|c| [c[0] + 0.5, c[1] + 0.5]).collect(),
            desc: g["descriptors"].clone(),
        };
        let reference = std::fs::read(scratch.join(format!("{i}.rgb"))).unwrap();
        let (w, h) = sizes[i];
        let ours = load_rgb(path).unwrap();
        assert_eq!((ours.width, ours.height), (w, h), "{tag}: image size");
        let differ = ours.data.iter().zip(&reference).filter(|(a, b)| a != b).count();
        if path.extension().is_some_and(|e| e == "png") {
            assert_eq!(differ, 0, "{tag}: PNG decoded differently from OpenCV");
        }
        let fr = xf.extract(&ImageView::packed(&reference, w, h, PixelFormat::Rgb8).unwrap()).unwrap();
        let fo = xf.extract(&ours.view().unwrap()).unwrap();
        let (share, maxd, map_r) = compare(&fr, &golden);
        let (share_o, maxd_o, map_o) = compare(&fo, &golden);
        println!(
            "{tag}: ours {} golden {}: within 0.5 px {:.4}, max |Δdesc| {maxd:.2e} | with our decoder \
             ({:.1} % of the bytes differ): {:.4}, {maxd_o:.2e}",
            fr.len(),
            golden.kp.len(),
            share,
            100.0 * differ as f64 / reference.len() as f64,
            share_o
        );
        assert!(share >= 0.98, "{tag}: only {share} of the golden keypoints reproduced");
        assert!(maxd <= 1e-3, "{tag}: descriptors differ by {maxd}");
        assert!((fr.len() as f64 - golden.kp.len() as f64).abs() <= 0.02 * golden.kp.len() as f64);
        feats.insert(*tag, [fr, fo]);
        maps.insert(*tag, [map_r, map_o]);
    }
    let counts = [
        ("fountain_q0000", "fountain_m0000", 464usize, 317usize),
        ("fountain_q0005", "fountain_m0002", 136, 158),
        ("graf1", "graf3", 297, 256),
    ];
    for (a, b, mnn_ref, lg_ref) in counts {
        let g = load_npz(&refdir.join(format!("{a}__{b}.npz")), &scratch.join(format!("{a}__{b}")));
        assert_eq!(g["mnn"].len() / 2, mnn_ref, "README counts");
        assert_eq!(g["lighterglue"].len() / 2, lg_ref, "README counts");
        let mut line = vec![];
        for k in 0..2 {
            let (fa, fb) = (&feats[a][k], &feats[b][k]);
            let (ma, mb) = (&maps[a][k], &maps[b][k]);
            let mnn = MutualNearest::default().match_pair(fa, fb).unwrap();
            let lgm = lg.match_pair(fa, fb).unwrap();
            let pairs = |m: &[renderloc::features::Match]| m.iter().map(|m| (m.i0, m.i1)).collect::<Vec<_>>();
            line.push(format!(
                "MNN {} ({:.1} % of golden pairs), LighterGlue {} ({:.1} %)",
                mnn.len(),
                100.0 * same_pairs(&g["mnn"], &pairs(&mnn), ma, mb),
                lgm.len(),
                100.0 * same_pairs(&g["lighterglue"], &pairs(&lgm), ma, mb)
            ));
            if k == 0 {
                for (got, want) in [(mnn.len(), mnn_ref), (lgm.len(), lg_ref)] {
                    assert!(
                        (got as f64 - want as f64).abs() <= 0.02 * want as f64,
                        "{a}/{b}: {got} matches, golden {want}"
                    );
                }
                assert!(lgm.iter().all(|m| m.score > 0.1 && m.score <= 1.0));
            }
        }
        println!(
            "{a}/{b} (golden MNN {mnn_ref}, LighterGlue {lg_ref}): {} | with our decoder: {}",
            line[0], line[1]
        );
    }
}

/// A LighterGlue plan optimised for one keypoint count pair gives the symbolic plan's output
/// (the localizer uses it for its usual size; results must not depend on which plan ran).
#[test]
fn features_lighterglue_shaped_plan_equals_symbolic() {
    let mut xf = XFeat::new(&models().join("xfeat_backbone_dyn.onnx"), XFeatOptions { max_keypoints: 256, ..XFeatOptions::default() }).unwrap();
    let mut lg = LighterGlue::new(&models().join("xfeat_lighterglue_dyn.onnx"), LighterGlueOptions::default()).unwrap();
    let f: Vec<Features> = ["queries/q0000.jpg", "map/m0000.jpg"]
        .iter()
        .map(|p| {
            let img = load_rgb(&common::shared().join("data/fountain").join(p)).unwrap();
            xf.extract(&ImageView::new(&img.data, img.width, img.height, img.width as usize * 3, PixelFormat::Rgb8).unwrap()).unwrap()
        })
        .collect();
    assert_eq!((f[0].len(), f[1].len()), (256, 256));
    let symbolic = lg.log_assignment(&f[0], &f[1]).unwrap();
    let m_sym = lg.match_pair(&f[0], &f[1]).unwrap();
    lg.prepare_shape(256, 256).unwrap();
    let shaped = lg.log_assignment(&f[0], &f[1]).unwrap();
    let worst = symbolic.iter().zip(&shaped).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
    assert!(worst <= 1e-4, "shaped vs symbolic log-scores differ by {worst}");
    assert_eq!(lg.match_pair(&f[0], &f[1]).unwrap(), m_sym);
    // another size still runs on the symbolic plan
    let (s, _) = f[1].strongest(200);
    assert_eq!(lg.log_assignment(&f[0], &s).unwrap().len(), 257 * 201);
}
