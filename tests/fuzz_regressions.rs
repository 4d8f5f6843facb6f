//! Replays the committed fuzz seed corpus and every input that once crashed a fuzz target
//! (`fuzz/corpus/<target>/`, `fuzz/regressions/<target>/`) through the same entry points the
//! libFuzzer targets call (`renderloc::fuzzing`), in the normal test build.

mod common;

#[test]
fn fuzz_corpus_and_regressions_run_clean() {
    let mut ran = 0;
    for (name, f) in renderloc::fuzzing::TARGETS {
        let mut files = Vec::new();
        for dir in ["fuzz/corpus", "fuzz/regressions"] {
            let d = common::root().join(dir).join(name);
            if let Ok(rd) = std::fs::read_dir(&d) {
                files.extend(rd.filter_map(|e| e.ok()).map(|e| e.path()).filter(|p| p.is_file()));
            }
        }
        assert!(!files.is_empty(), "no seed corpus for fuzz target {name}");
        files.sort();
        for p in files {
            let data = std::fs::read(&p).expect("read corpus file");
            // A panic here names the input; the fuzzing entry points assert their invariants.
            eprintln!("{name}: {}", p.display());
            f(&data);
            ran += 1;
        }
    }
    eprintln!("{ran} inputs replayed");
}
