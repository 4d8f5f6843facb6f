//! Helpers shared by the integration tests: paths to `../shared` and the reference Python.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

/// The crate root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `../shared` beside the checkout (CI lays it there); for a git worktree nested deeper, the first
/// `shared` beside an ancestor directory. Override with `RENDERLOC_SHARED`.
pub fn shared() -> PathBuf {
    if let Some(p) = std::env::var_os("RENDERLOC_SHARED") {
        return PathBuf::from(p);
    }
    let root = root();
    root.ancestors()
        .skip(1)
        .map(|a| a.join("shared"))
        .find(|p| p.is_dir())
        .unwrap_or_else(|| root.join("../shared"))
}

/// The reference Python (numpy, opencv-python-headless, poselib, pyproj, onnx, onnxruntime, and
/// Debian's mrcal through system site packages) set up by `make setup`. Override with
/// `RENDERLOC_PYTHON`. A missing interpreter fails the test: reference tests never skip silently.
pub fn python() -> PathBuf {
    let p = std::env::var_os("RENDERLOC_PYTHON").map(PathBuf::from).unwrap_or_else(|| root().join(".venv/bin/python"));
    assert!(p.exists(), "reference Python {} not found: run `make setup` first", p.display());
    p
}

/// Runs `python -c script args…` and returns stdout; panics with stderr on failure.
pub fn run_python(script: &str, args: &[&str]) -> String {
    let out = Command::new(python()).arg("-c").arg(script).args(args).output().expect("spawn python");
    assert!(out.status.success(), "python failed:\n{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout).expect("utf8")
}

/// A fresh scratch directory under the target dir, unique per test name.
pub fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("renderloc-test-{}-{}", name, std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("mkdir scratch");
    d
}

/// The models `make models` converts (`$RENDERLOC_MODELS`, else `build/models`), checked present.
pub fn converted_models() -> PathBuf {
    let d = std::env::var_os("RENDERLOC_MODELS").map(PathBuf::from).unwrap_or_else(|| root().join("build/models"));
    assert!(d.join("xfeat_backbone.onnx").is_file(), "models not found in {} (run `make models`)", d.display());
    d
}

/// A synthetic town generated into a scratch directory `name`, with its query lists and its map loaded.
pub fn synth_town(name: &str, opts: &renderloc::synth::dataset::SynthOptions) -> (renderloc::eval::Dataset, renderloc::render::Map) {
    let out = scratch(name);
    renderloc::synth::dataset::generate_dataset(&out, opts).expect("synth");
    let ds = renderloc::eval::Dataset::load(&out.join("queries"), &out.join("queries_intrinsics.txt"), &out.join("priors.txt"), Some(&out.join("gt_poses.txt")))
        .expect("dataset lists");
    let map = renderloc::render::Map::load(&out.join("map/town.obj"), &renderloc::render::MapOptions::default()).expect("map");
    (ds, map)
}
