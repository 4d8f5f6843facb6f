//! The LightGlue-ONNX extractor contract (SuperPoint-style: `image` → int64 `keypoints`, `scores`,
//! `descriptors`) on a real model: the XFeat 480×640 backbone with a TopK head appended by the
//! `onnx` package (top-256 NMS peaks, descriptor = the dense XFeat cell descriptor). Checked
//! against our own XFeat backbone outputs on the same image; and the manifest renaming.
#![cfg(feature = "learned")]

mod common;

use renderloc::features::image::{load_rgb, prepare, Planes};
use renderloc::features::lightglue_onnx::OnnxExtractor;
use renderloc::features::{Extractor, XFeat, XFeatOptions};

const GEN: &str = r#"
import sys, onnx, numpy as np
from onnx import helper as h, TensorProto as T, numpy_helper as nh
src, dst, k, rename = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4] == "1"
m = onnx.load(src); g = m.graph
H, W = [d.dim_value for d in g.input[0].type.tensor_type.shape.dim][2:]
w8 = W // 8
def c(name, v): g.initializer.append(nh.from_array(np.array(v, dtype=np.int64), name))
c("sp_flat", [1, H * W]); c("sp_k", [k]); c("sp_w", [W]); c("sp_8", [8]); c("sp_w8", [w8]); c("sp_ax2", [2])
c("sp_fshape", [64, (H // 8) * w8])
kp, sc, de = ("kp", "sc", "desc") if rename else ("keypoints", "scores", "descriptors")
g.node.extend([
    h.make_node("Reshape", ["nms", "sp_flat"], ["sp_nflat"]),
    h.make_node("TopK", ["sp_nflat", "sp_k"], [sc, "sp_idx"], axis=1),
    h.make_node("Mod", ["sp_idx", "sp_w"], ["sp_x"]),
    h.make_node("Div", ["sp_idx", "sp_w"], ["sp_y"]),
    h.make_node("Unsqueeze", ["sp_x", "sp_ax2"], ["sp_xu"]),
    h.make_node("Unsqueeze", ["sp_y", "sp_ax2"], ["sp_yu"]),
    h.make_node("Concat", ["sp_xu", "sp_yu"], [kp], axis=2),
    h.make_node("Div", ["sp_x", "sp_8"], ["sp_cx"]),
    h.make_node("Div", ["sp_y", "sp_8"], ["sp_cy"]),
    h.make_node("Mul", ["sp_cy", "sp_w8"], ["sp_cyw"]),
    h.make_node("Add", ["sp_cyw", "sp_cx"], ["sp_cell"]),
    h.make_node("Reshape", ["feats", "sp_fshape"], ["sp_f2"]),
    h.make_node("Transpose", ["sp_f2"], ["sp_ft"], perm=[1, 0]),
    h.make_node("Gather", ["sp_ft", "sp_cell"], [de], axis=0),
])
while len(g.output): g.output.pop()
g.output.extend([h.make_tensor_value_info(kp, T.INT64, [1, k, 2]), h.make_tensor_value_info(sc, T.FLOAT, [1, k]),
                 h.make_tensor_value_info(de, T.FLOAT, [1, k, 64])])
onnx.checker.check_model(m); onnx.save(m, dst)
"#;

#[test]
#[cfg_attr(debug_assertions, ignore = "tract in debug is slow: run with --release")]
fn features_superpoint_contract_extractor() {
    let d = common::scratch("features_lg_onnx");
    let models = common::shared().join("models");
    let src = models.join("xfeat_backbone_480x640.onnx");
    let sp = d.join("sp.onnx");
    common::run_python(GEN, &[src.to_str().unwrap(), sp.to_str().unwrap(), "256", "0"]);
    let img = load_rgb(&common::shared().join("data/fountain/queries/q0000.jpg")).unwrap();
    let mut ex = OnnxExtractor::new(&sp, 1600, 200, 1).unwrap();
    let f = ex.extract(&img.view().unwrap()).unwrap();
    assert_eq!(f.len(), 200, "max_keypoints keeps the best 200 of 256");
    assert_eq!(f.dim, 64);
    f.validate().unwrap();
    assert!(f.scores.windows(2).all(|w| w[0] >= w[1]));
    // the same network through our XFeat path
    let mut xf =
        XFeat::new(&models.join("xfeat_backbone_dyn.onnx"), XFeatOptions { threads: 1, ..Default::default() }).unwrap();
    let prep = prepare(&img.view().unwrap(), Planes::Gray, 1600, 32).unwrap();
    let b = xf.backbone(&prep).unwrap();
    for (i, k) in f.keypoints.iter().enumerate() {
        // int64 pixel index → COLMAP centre
        let (x, y) = (k[0] - 0.5, k[1] - 0.5);
        assert!((x - x.round()).abs() < 1e-5 && (y - y.round()).abs() < 1e-5, "{k:?}");
        let (x, y) = (x.round() as usize, y.round() as usize);
        assert!((b.nms[y * 640 + x] - f.scores[i]).abs() < 1e-4, "score of {k:?}");
        let cell = (y / 8) * 80 + x / 8;
        for c in 0..64 {
            let want = b.feats[c * 60 * 80 + cell];
            assert!((f.descriptors[i * 64 + c] - want).abs() < 1e-4, "descriptor of {k:?}");
        }
    }
    // renamed outputs are found through the manifest, and not without it
    let rn = d.join("renamed.onnx");
    common::run_python(GEN, &[src.to_str().unwrap(), rn.to_str().unwrap(), "64", "1"]);
    let err = OnnxExtractor::new(&rn, 1600, 1024, 1).unwrap_err();
    assert!(err.to_string().contains("`keypoints`") && err.to_string().contains("desc"), "{err}");
    std::fs::write(
        d.join("renamed.onnx.manifest"),
        "# SuperPoint-like\nkeypoints = kp\nscores = sc\ndescriptors = desc\n",
    )
    .unwrap();
    let mut ex = OnnxExtractor::new(&rn, 1600, 1024, 1).unwrap();
    let g = ex.extract(&img.view().unwrap()).unwrap();
    assert_eq!(g.len(), 64);
    assert_eq!(&g.keypoints[..10], &f.keypoints[..10]);
    // a non-640×480 image is resized to the fixed model size, keypoints come back in its pixels
    let small = renderloc::features::image::OwnedImage {
        data: img
            .data
            .chunks_exact(3)
            .step_by(2)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect::<Vec<u8>>()
            .chunks_exact(320 * 3)
            .step_by(2)
            .flatten()
            .copied()
            .collect(),
        width: 320,
        height: 240,
        format: img.format,
    };
    let h = ex.extract(&small.view().unwrap()).unwrap();
    assert!(!h.is_empty());
    assert!(h.keypoints.iter().all(|k| k[0] > 0.0 && k[0] < 320.0 && k[1] > 0.0 && k[1] < 240.0));
}
