//! The committed C header equals what the pinned cbindgen generates from src/ffi, and its version
//! macros match Cargo.toml. `RENDERLOC_UPDATE_HEADER=1 cargo test --test header_up_to_date`
//! rewrites it.

use std::path::PathBuf;

fn generate() -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let config = cbindgen::Config::from_file(root.join("cbindgen.toml")).expect("cbindgen.toml");
    // Only the C ABI module: the rest of the crate has public constants that are not C API.
    let mut builder = cbindgen::Builder::new().with_config(config);
    builder = builder.with_src(root.join("src/ffi/mod.rs"));
    let bindings = builder
        .generate()
        .expect("cbindgen generates the header");
    let mut out = Vec::new();
    bindings.write(&mut out);
    String::from_utf8(out).expect("utf8 header")
}

#[test]
fn committed_header_matches_the_source() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let path = root.join("include/renderloc.h");
    let fresh = generate();
    if std::env::var_os("RENDERLOC_UPDATE_HEADER").is_some() {
        std::fs::write(&path, &fresh).expect("write header");
    }
    let committed = std::fs::read_to_string(&path).expect("include/renderloc.h exists");
    assert!(
        committed == fresh,
        "include/renderloc.h is out of date with src/ffi: run `RENDERLOC_UPDATE_HEADER=1 cargo test --release --test header_up_to_date` and commit it"
    );
}

#[test]
fn version_macros_match_cargo_toml() {
    let h = generate();
    for (name, v) in [
        ("RL_VERSION_MAJOR", env!("CARGO_PKG_VERSION_MAJOR")),
        ("RL_VERSION_MINOR", env!("CARGO_PKG_VERSION_MINOR")),
        ("RL_VERSION_PATCH", env!("CARGO_PKG_VERSION_PATCH")),
    ] {
        assert!(h.contains(&format!("#define {name} {v}\n")), "{name} must be {v}");
    }
    assert!(h.contains(&format!("#define RL_VERSION_STRING \"{}\"", env!("CARGO_PKG_VERSION"))));
}

#[test]
fn header_exports_only_rl_names() {
    let h = generate();
    for line in h.lines() {
        let l = line.trim_start();
        if let Some(rest) = l.strip_prefix("typedef struct ") {
            assert!(rest.starts_with("rl_"), "non-rl type in header: {line}");
        }
        if let Some(rest) = l.strip_prefix("#define ") {
            assert!(rest.starts_with("RL_") || rest.starts_with("RENDERLOC_H"), "non-RL macro: {line}");
        }
    }
}
