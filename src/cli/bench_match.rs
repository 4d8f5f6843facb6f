//! `renderloc bench match`: matching quality and speed (figures only, nothing asserted).
//!
//! - Quality: XFeat + LighterGlue and XFeat + MNN on `opencv_graf` (graf1 → graf3, ground-truth
//!   homography) and on fountain query → nearest map image pairs (query depth + GT poses give the
//!   true correspondence): matches, share consistent with the ground truth, time.
//! - Speed at 640×480: the XFeat backbone and LighterGlue at 512 keypoints in tract and in
//!   onnxruntime (a child venv Python, the same ONNX files and inputs, the same thread count).
//!   The two alternate run by run (tract, onnxruntime, tract, …), so a drift in the machine's load
//!   falls on both alike; printed: medians, fastest runs, and the median of the per-pair ratios.
//!   Neither's idle worker threads may spin into the other's time: tract's (rayon's) sleep within
//!   microseconds, and a 25 ms pause follows each run; onnxruntime's spin for 40–60 ms after a run
//!   (its default `allow_spinning`, measured on this 2-core machine), taking one of the two cores
//!   from the next tract run, so the child answers only once its process has gone idle.
//!   Output parity: heatmap, LighterGlue log-scores, probabilities and the matches both give.
//! - Peak memory of the matching stage (load both models, extract two 640×480 images, match)
//!   as VmHWM of a child process that does only that.

use std::path::{Path, PathBuf};

// fields are read only with the `learned` feature
#[allow(dead_code)]
#[derive(clap::Args)]
pub struct Args {
    /// The shared data directory (default $RENDERLOC_SHARED, else ../shared).
    #[arg(long)]
    shared: Option<PathBuf>,
    /// XFeat backbone ONNX (default: find_model, else <shared>/models/xfeat_backbone_dyn.onnx).
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// LighterGlue ONNX (default: find_model, else <shared>/models/xfeat_lighterglue_dyn.onnx).
    #[arg(long)]
    lighterglue: Option<PathBuf>,
    /// Python with onnxruntime (default $RENDERLOC_PYTHON, else .venv/bin/python).
    #[arg(long)]
    python: Option<PathBuf>,
    /// Threads for tract and onnxruntime.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Timed repetitions per speed figure.
    #[arg(long, default_value_t = 10)]
    reps: usize,
    /// Keypoints per image for the quality pairs.
    #[arg(long, default_value_t = 1024)]
    max_keypoints: usize,
    /// Skip the onnxruntime comparison.
    #[arg(long)]
    no_ort: bool,
    /// Time tract right after onnxruntime's run and the fixed pause, without waiting for
    /// onnxruntime's spinning workers to go idle (the timing of sessions 17–20, for comparison).
    #[arg(long)]
    no_settle: bool,
    /// Also print the slowest backbone and LighterGlue nodes, in tract and (by its own profiler) in onnxruntime.
    #[arg(long)]
    profile: bool,
    /// Internal: run only the matching stage and print VmHWM.
    #[arg(long, hide = true)]
    memory_child: bool,
}

#[cfg(not(feature = "learned"))]
pub fn run(_a: Args) -> renderloc::Result<()> {
    Err(renderloc::Error::Unsupported("renderloc was built without the `learned` feature (tract)".into()))
}

#[allow(dead_code)]
fn shared_dir(a: &Args) -> PathBuf {
    a.shared
        .clone()
        .or_else(|| std::env::var_os("RENDERLOC_SHARED").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("../shared"))
}

#[allow(dead_code)]
fn model(flag: &Option<PathBuf>, file: &str, fallback: PathBuf) -> PathBuf {
    if let Some(p) = flag {
        return p.clone();
    }
    renderloc::features::find_model(file).unwrap_or(fallback)
}

/// `VmHWM` / `VmRSS` of this process in kB.
#[allow(dead_code)]
fn proc_status(key: &str) -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines().find(|l| l.starts_with(key)).and_then(|l| l.split_whitespace().nth(1)).and_then(|v| v.parse().ok())
}

#[allow(dead_code)]
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

#[allow(dead_code)]
fn write_f32(path: &Path, v: &[f32]) -> renderloc::Result<()> {
    let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    std::fs::write(path, b).map_err(|e| renderloc::Error::io(path, e))
}

/// onnxruntime timing of the same models on the same inputs (files written by the parent).
#[allow(dead_code)]
const ORT_SCRIPT: &str = r#"
import sys, time, numpy as np, onnxruntime as ort
bb, lg, d, threads, m, n, h, w = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6]), int(sys.argv[7]), int(sys.argv[8])
def sess(p):
    o = ort.SessionOptions(); o.intra_op_num_threads = threads; o.inter_op_num_threads = 1
    o.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    return ort.InferenceSession(p, o, providers=["CPUExecutionProvider"])
def f(name, shape): return np.fromfile(f"{d}/{name}.f32", dtype="<f4").reshape(shape)
sb = sess(bb)
feed_b = {"image": f("image", (1, 1, h, w))}
for _ in range(2): out = sb.run(None, feed_b)
names = [o.name for o in sb.get_outputs()]
heat = out[names.index("heatmap")]
print("backbone_heatmap_maxdiff", float(np.abs(heat - f("tract_heatmap", heat.shape)).max()))
sl = sess(lg)
feed_l = {"kpts0": f("kpts0", (1, m, 2)), "kpts1": f("kpts1", (1, n, 2)), "desc0": f("desc0", (1, m, 64)), "desc1": f("desc1", (1, n, 64))}
for _ in range(2): out = sl.run(None, feed_l)
ts = f("tract_scores", out[0].shape)
print("lighterglue_scores_maxdiff", float(np.abs(out[0] - ts).max()))
# log-scores of hopeless pairs (≈ −20) carry large absolute rounding; probabilities and matches are what count
print("lighterglue_prob_maxdiff", float(np.abs(np.exp(out[0]) - np.exp(ts)).max()))
def matches(s):
    s = s[0, :-1, :-1]; i = s.argmax(1); j = s.argmax(0); r = np.arange(len(i))
    ok = (j[i] == r) & (np.exp(s[r, i]) > 0.1)
    return set(zip(r[ok].tolist(), i[ok].tolist()))
a, b = matches(out[0]), matches(ts)
print("lighterglue_matches", len(a), len(b), len(a & b))
print("ready", flush=True)
# per node, from onnxruntime's own profiler: a fresh profiling session, `reps` runs, then one line per
# node "node <ms per run> <name> <op>" and "end"
def profile(path, feed, reps):
    import json, os, shutil, tempfile
    tmp = tempfile.mkdtemp(prefix="renderloc-ort-profile-")
    try:
        o = ort.SessionOptions(); o.intra_op_num_threads = threads; o.inter_op_num_threads = 1
        o.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        o.enable_profiling = True; o.profile_file_prefix = os.path.join(tmp, "ort")
        s = ort.InferenceSession(path, o, providers=["CPUExecutionProvider"])
        for _ in range(reps + 1): s.run(None, feed)
        evs = json.load(open(s.end_profiling()))
        # the first run warms up: its nodes are left out
        runs = sorted((e["ts"], e["ts"] + e["dur"]) for e in evs if e.get("cat") == "Session" and e.get("name") == "model_run")
        first_end = runs[0][1] if runs else -1
        tot, ops = {}, {}
        for e in evs:
            if e.get("cat") == "Node" and e.get("name", "").endswith("_kernel_time") and e.get("ts", 0) > first_end:
                n = e["name"][: -len("_kernel_time")]
                tot[n] = tot.get(n, 0.0) + e.get("dur", 0) / 1e3
                ops[n] = e.get("args", {}).get("op_name", "?")
        for n, t in tot.items(): print("node", t / max(len(runs) - 1, 1), n, ops[n])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("end", flush=True)
# onnxruntime's workers spin for tens of ms after a run (its default `allow_spinning`), on one of
# the cores the next tract run needs. With "settle", answer only once this process has used no CPU
# for two 10 ms windows in a row (CPU time is accounted at the kernel's tick, ≥ 100 Hz; at most 1 s).
def settle():
    t0 = time.perf_counter(); c = time.process_time(); quiet = 0
    while quiet < 2 and time.perf_counter() - t0 < 1.0:
        time.sleep(0.01); c2 = time.process_time()
        quiet = quiet + 1 if c2 - c < 5e-4 else 0
        c = c2
    return (time.perf_counter() - t0) * 1e3
# one timed run per request line ("bb" / "lg", optionally "settle"), answered with its time in ms
# and the settling wait in ms (0 without "settle"); "pbb N" / "plg N" profile
for line in sys.stdin:
    k = line.split()
    if len(k) == 2 and k[0] in ("pbb", "plg"):
        profile(bb if k[0] == "pbb" else lg, feed_b if k[0] == "pbb" else feed_l, int(k[1])); continue
    if not k or k[0] not in ("bb", "lg") or k[1:] not in ([], ["settle"]): break
    s, feed = (sb, feed_b) if k[0] == "bb" else (sl, feed_l)
    t0 = time.perf_counter(); s.run(None, feed); t = (time.perf_counter() - t0) * 1e3
    wait = settle() if k[1:] == ["settle"] else 0.0
    print(t, wait, flush=True)
"#;

#[cfg(feature = "learned")]
pub fn run(a: Args) -> renderloc::Result<()> {
    learned::run(a)
}

#[cfg(feature = "learned")]
mod learned {
    use super::*;
    use nalgebra::{Matrix3, Vector2, Vector3};
    use renderloc::features::image::{load_rgb, prepare, OwnedImage, Planes};
    use renderloc::features::lighterglue::normalize_keypoints;
    use renderloc::features::{
        Extractor, Features, LighterGlue, LighterGlueOptions, Match, Matcher, MutualNearest, XFeat, XFeatOptions,
        BACKBONE_FILE, LIGHTERGLUE_FILE,
    };
    use renderloc::files::{read_intrinsics, read_poses};
    use renderloc::{Error, Result};
    use std::time::Instant;

    struct Models {
        backbone: PathBuf,
        lighterglue: PathBuf,
    }

    fn models(a: &Args, shared: &Path) -> Models {
        Models {
            backbone: model(&a.backbone, BACKBONE_FILE, shared.join("models/xfeat_backbone_dyn.onnx")),
            lighterglue: model(&a.lighterglue, LIGHTERGLUE_FILE, shared.join("models/xfeat_lighterglue_dyn.onnx")),
        }
    }

    fn ms(t: Instant) -> f64 {
        t.elapsed().as_secs_f64() * 1e3
    }

    pub fn run(a: Args) -> Result<()> {
        if a.threads == 0 || a.reps == 0 {
            return Err(Error::invalid("--threads and --reps must be > 0"));
        }
        let shared = shared_dir(&a);
        let m = models(&a, &shared);
        if a.memory_child {
            return memory_child(&a, &shared, &m);
        }
        println!("models: {} , {}", m.backbone.display(), m.lighterglue.display());
        println!("threads {}", a.threads);
        quality(&a, &shared, &m)?;
        speed(&a, &shared, &m)?;
        memory(&a, &shared)?;
        Ok(())
    }

    fn xfeat(a: &Args, m: &Models, k: usize) -> Result<XFeat> {
        XFeat::new(&m.backbone, XFeatOptions { max_keypoints: k, threads: a.threads, ..Default::default() })
    }

    fn lighterglue(a: &Args, m: &Models) -> Result<LighterGlue> {
        LighterGlue::new(&m.lighterglue, LighterGlueOptions { threads: a.threads, ..Default::default() })
    }

    struct PairResult {
        name: String,
        kpts: (usize, usize),
        lg: (usize, usize, f64),
        mnn: (usize, usize, f64),
        extract_ms: f64,
    }

    /// Matches one pair with both matchers; `check(p0, p1)` says whether a correspondence is
    /// consistent with the ground truth (None = no ground truth at p0).
    fn pair(
        name: &str,
        i0: &OwnedImage,
        i1: &OwnedImage,
        xf: &mut XFeat,
        lg: &mut LighterGlue,
        check: &dyn Fn([f32; 2], [f32; 2]) -> Option<bool>,
    ) -> Result<PairResult> {
        let t = Instant::now();
        let f0 = xf.extract(&i0.view()?)?;
        let f1 = xf.extract(&i1.view()?)?;
        let extract_ms = ms(t) / 2.0;
        let score = |mm: &[Match], f0: &Features, f1: &Features| {
            let (mut ok, mut n) = (0, 0);
            for x in mm {
                if let Some(c) = check(f0.keypoints[x.i0 as usize], f1.keypoints[x.i1 as usize]) {
                    n += 1;
                    ok += c as usize;
                }
            }
            (ok, n)
        };
        let t = Instant::now();
        let ml = lg.match_pair(&f0, &f1)?;
        let tl = ms(t);
        let t = Instant::now();
        let mm = MutualNearest::default().match_pair(&f0, &f1)?;
        let tm = ms(t);
        let (okl, nl) = score(&ml, &f0, &f1);
        let (okm, nm) = score(&mm, &f0, &f1);
        let _ = (nl, nm);
        Ok(PairResult {
            name: name.into(),
            kpts: (f0.len(), f1.len()),
            lg: (ml.len(), okl, tl),
            mnn: (mm.len(), okm, tm),
            extract_ms,
        })
    }

    fn print_pair(r: &PairResult, with_gt: &str) {
        let share = |ok: usize, n: usize| if n == 0 { 0.0 } else { 100.0 * ok as f64 / n as f64 };
        println!(
            "  {:<22} kpts {:>4}/{:<4} | LighterGlue {:>4} matches, {:>5.1} % {with_gt}, {:>5.0} ms | MNN {:>4} matches, {:>5.1} % {with_gt}, {:>4.0} ms | extract {:>4.0} ms/img",
            r.name,
            r.kpts.0,
            r.kpts.1,
            r.lg.0,
            share(r.lg.1, r.lg.0),
            r.lg.2,
            r.mnn.0,
            share(r.mnn.1, r.mnn.0),
            r.mnn.2,
            r.extract_ms
        );
    }

    fn quality(a: &Args, shared: &Path, m: &Models) -> Result<()> {
        let mut xf = xfeat(a, m, a.max_keypoints)?;
        let mut lg = lighterglue(a, m)?;
        println!(
            "quality ({} keypoints per image; share of matches consistent with the ground truth):",
            a.max_keypoints
        );
        // graf: H maps OpenCV pixels of graf1 to graf3
        let g = shared.join("data/opencv_graf");
        let text = std::fs::read_to_string(g.join("H1to3p.txt")).map_err(|e| Error::io(g.join("H1to3p.txt"), e))?;
        let v: Vec<f64> = text.split_whitespace().filter_map(|s| s.parse().ok()).collect();
        if v.len() != 9 {
            return Err(Error::parse(g.join("H1to3p.txt"), 0, "expected 9 numbers"));
        }
        let h = Matrix3::from_row_slice(&v);
        let i0 = load_rgb(&g.join("graf1.png"))?;
        let i1 = load_rgb(&g.join("graf3.png"))?;
        let check = |p: [f32; 2], q: [f32; 2]| {
            let x = h * Vector3::new(p[0] as f64 - 0.5, p[1] as f64 - 0.5, 1.0);
            let e = ((x.x / x.z) - (q[0] as f64 - 0.5)).hypot((x.y / x.z) - (q[1] as f64 - 0.5));
            Some(e <= 3.0)
        };
        // warm-up (optimisation of both resolutions) outside the timings
        xf.warm_up(i0.width, i0.height)?;
        xf.warm_up(640, 480)?;
        let r = pair("graf1-graf3", &i0, &i1, &mut xf, &mut lg, &check)?;
        print_pair(&r, "≤3px(H)");
        // fountain: query depth + GT poses → where the point lands in the map image
        let f = shared.join("data/fountain");
        let qcams = read_intrinsics(f.join("queries_intrinsics.txt"))?;
        let mcams = read_intrinsics(f.join("map_intrinsics.txt"))?;
        let qposes = read_poses(f.join("gt_poses.txt"))?;
        let mposes = read_poses(f.join("map_poses.txt"))?;
        let (mut tot_l, mut ok_l, mut tot_m, mut ok_m) = (0, 0, 0, 0);
        for qi in [0usize, 4, 8, 12, 16, 20] {
            let Some((qname, qpose)) = qposes.get(qi) else { continue };
            let qcam = &qcams
                .iter()
                .find(|(n, _)| n == qname)
                .ok_or_else(|| Error::invalid(format!("no intrinsics for {qname}")))?
                .1;
            // nearest map image by camera centre
            let (mname, mpose) = mposes
                .iter()
                .min_by(|x, y| qpose.center_dist_to(&x.1).total_cmp(&qpose.center_dist_to(&y.1)))
                .ok_or_else(|| Error::invalid("no map poses"))?;
            let mcam = &mcams
                .iter()
                .find(|(n, _)| n == mname)
                .ok_or_else(|| Error::invalid(format!("no intrinsics for {mname}")))?
                .1;
            let stem = qname.trim_end_matches(".jpg");
            let dpath = f.join(format!("depth/{stem}.png"));
            let depth =
                ::image::open(&dpath).map_err(|e| Error::Image(format!("{}: {e}", dpath.display())))?.into_luma16();
            let qinv = qpose.inverse();
            let check = |p: [f32; 2], q: [f32; 2]| -> Option<bool> {
                let (u, v) = (p[0].floor() as i64, p[1].floor() as i64);
                if u < 0 || v < 0 || u >= depth.width() as i64 || v >= depth.height() as i64 {
                    return None;
                }
                let z = depth.get_pixel(u as u32, v as u32)[0] as f64 / 1000.0;
                if z <= 0.0 {
                    return None;
                }
                let ray = qcam.unproject(&Vector2::new(p[0] as f64, p[1] as f64))?;
                let xw = qinv.transform(&(ray / ray.z * z));
                let px = mcam.project(&mpose.transform(&xw))?;
                Some((px.x - q[0] as f64).hypot(px.y - q[1] as f64) <= 5.0)
            };
            let i0 = load_rgb(&f.join("queries").join(qname))?;
            let i1 = load_rgb(&f.join("map").join(mname))?;
            let r = pair(&format!("{}-{}", stem, mname.trim_end_matches(".jpg")), &i0, &i1, &mut xf, &mut lg, &check)?;
            print_pair(&r, "≤5px(depth)");
            tot_l += r.lg.0;
            ok_l += r.lg.1;
            tot_m += r.mnn.0;
            ok_m += r.mnn.1;
        }
        println!(
            "  fountain total: LighterGlue {tot_l} matches, {:.1} % ≤5px; MNN {tot_m} matches, {:.1} % ≤5px \
             (matches without depth count as inconsistent)",
            100.0 * ok_l as f64 / tot_l.max(1) as f64,
            100.0 * ok_m as f64 / tot_m.max(1) as f64
        );
        Ok(())
    }

    fn speed(a: &Args, shared: &Path, m: &Models) -> Result<()> {
        let f = shared.join("data/fountain");
        let i0 = load_rgb(&f.join("queries/q0000.jpg"))?;
        let i1 = load_rgb(&f.join("map/m0000.jpg"))?;
        if (i0.width, i0.height) != (640, 480) {
            return Err(Error::invalid("q0000.jpg is not 640×480"));
        }
        let t = Instant::now();
        let mut xf = xfeat(a, m, 512)?;
        let load_bb = ms(t);
        let prep = prepare(&i0.view()?, Planes::Gray, 1600, 32)?;
        let t = Instant::now();
        let out = xf.backbone(&prep)?;
        let first = ms(t);
        let t = Instant::now();
        let mut lg = lighterglue(a, m)?;
        let load_lg = ms(t);
        let f0 = xf.extract(&i0.view()?)?;
        let f1 = xf.extract(&i1.view()?)?;
        let scores = lg.log_assignment(&f0, &f1)?;
        // The symbolic plan (any size) timed for reference; the localizer runs LighterGlue on a
        // plan optimised for its usual keypoint counts, which is what is compared below.
        let mut tsym = vec![];
        for _ in 0..a.reps {
            let t = Instant::now();
            lg.log_assignment(&f0, &f1)?;
            tsym.push(ms(t));
        }
        let lg_symbolic = median(&mut tsym);
        let t = Instant::now();
        lg.prepare_shape(f0.len(), f1.len())?;
        let shape_ms = ms(t);
        let shaped_scores = lg.log_assignment(&f0, &f1)?;
        let shaped_diff = scores.iter().zip(&shaped_scores).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        let mut post = vec![];
        for _ in 0..a.reps {
            let t = Instant::now();
            let _ = xf.sparse(&prep, &out);
            post.push(ms(t));
        }
        println!("speed at 640×480, {} threads, median of {} runs:", a.threads, a.reps);
        if a.profile {
            print_profile("backbone", &xf.profile_backbone(&prep, a.reps)?);
            print_profile("lighterglue", &lg.profile_pair(&f0, &f1, a.reps)?);
        }
        println!(
            "  tract: backbone model load {load_bb:.0} ms, first run (incl. optimisation) {first:.0} ms; LighterGlue load+optimise {load_lg:.0} ms"
        );
        let mut ort = if a.no_ort {
            None
        } else {
            let files = OrtInputs {
                image: &prep.data,
                heatmap: &out.heatmap,
                kpts0: normalize_keypoints(&f0),
                kpts1: normalize_keypoints(&f1),
                desc0: &f0.descriptors,
                desc1: &f1.descriptors,
                scores: &scores,
            };
            let dims = [f0.len(), f1.len(), prep.height as usize, prep.width as usize];
            match OrtChild::start(a, m, &files, dims) {
                Ok(c) => Some(c),
                Err(e) => {
                    println!("  onnxruntime: {e}");
                    None
                }
            }
        };
        // Alternating runs: tract, pause, onnxruntime, pause, … (see the module comment).
        let pause = || std::thread::sleep(std::time::Duration::from_millis(25));
        let (mut tb, mut ob, mut tl, mut ol) = (vec![], vec![], vec![], vec![]);
        let mut waits = vec![];
        // The first settle also covers the child's warm-up runs.
        if let Some(c) = ort.as_mut().filter(|_| !a.no_settle) {
            let _ = c.time("bb", true);
        }
        for which in ["bb", "lg"] {
            for _ in 0..a.reps {
                let t = Instant::now();
                if which == "bb" {
                    xf.backbone(&prep)?;
                    tb.push(ms(t));
                } else {
                    lg.log_assignment(&f0, &f1)?;
                    tl.push(ms(t));
                }
                pause();
                if let Some(c) = ort.as_mut() {
                    match c.time(which, !a.no_settle) {
                        Ok((v, w)) => {
                            if which == "bb" { &mut ob } else { &mut ol }.push(v);
                            waits.push(w);
                        }
                        Err(e) => {
                            println!("  onnxruntime failed: {e}");
                            ort = None;
                        }
                    }
                    pause();
                }
            }
        }
        // onnxruntime's per-node profile beside tract's (after the timed runs, so as not to disturb them).
        if a.profile {
            for (which, what) in [("bb", "onnxruntime backbone"), ("lg", "onnxruntime lighterglue")] {
                match ort.as_mut().map(|c| c.profile(which, a.reps)) {
                    Some(Ok(nodes)) => print_profile(what, &nodes),
                    Some(Err(e)) => println!("  {what} profile failed: {e}"),
                    None => {}
                }
            }
        }
        let fastest = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        // Per-pair ratios: each tract run against the onnxruntime run right after it.
        let pair_ratio = |t: &[f64], o: &[f64]| median(&mut t.iter().zip(o).map(|(t, o)| t / o).collect::<Vec<_>>());
        let (bmin, lmin) = (fastest(&tb), fastest(&tl));
        let (mb, ml, mp) = (median(&mut tb.clone()), median(&mut tl.clone()), median(&mut post));
        println!(
            "  tract backbone {mb:.1} ms (fastest {bmin:.1}), sparse post-processing {mp:.1} ms; LighterGlue {}×{} \
             keypoints {ml:.1} ms (fastest {lmin:.1})",
            f0.len(),
            f1.len()
        );
        println!(
            "  LighterGlue plan shaped for {}×{}: optimised in {shape_ms:.0} ms; symbolic plan {lg_symbolic:.1} ms; \
             log-scores max |shaped − symbolic| {shaped_diff:.2e}",
            f0.len(),
            f1.len()
        );
        if let Some(c) = ort.filter(|_| ob.len() == a.reps && ol.len() == a.reps) {
            let (mob, mol) = (median(&mut ob.clone()), median(&mut ol.clone()));
            println!(
                "  onnxruntime backbone {mob:.1} ms (fastest {:.1}); LighterGlue {mol:.1} ms (fastest {:.1})",
                fastest(&ob),
                fastest(&ol)
            );
            if a.no_settle {
                println!("  tract timed 25 ms after each onnxruntime run, whether or not its workers still spun (--no-settle)");
            } else {
                let longest = waits.iter().copied().fold(0f64, f64::max);
                println!(
                    "  after each onnxruntime run its process went idle within {:.0} ms (median; longest {longest:.0} ms, \
                     incl. 20 ms of quiet), then a 25 ms pause before tract",
                    median(&mut waits.clone())
                );
            }
            println!(
                "  ratio tract/onnxruntime, alternating runs (median of the per-pair ratios; of the medians; of the fastest): \
                 backbone {:.2}×; {:.2}×; {:.2}× (goal ≤ 1.5×), LighterGlue@512 {:.2}×; {:.2}×; {:.2}× (goal ≤ 1.5×)",
                pair_ratio(&tb, &ob),
                mb / mob,
                bmin / fastest(&ob),
                pair_ratio(&tl, &ol),
                ml / mol,
                lmin / fastest(&ol)
            );
            println!(
                "  tract vs onnxruntime outputs: heatmap max |Δ| {:.2e}; LighterGlue log-scores max |Δ| {:.2e}, \
                 probabilities max |Δ| {:.2e}, matches {} (onnxruntime) / {} (tract), {} shared",
                c.heatmap_diff, c.scores_diff, c.prob_diff, c.matches[0], c.matches[1], c.matches[2]
            );
        }
        Ok(())
    }

    /// What the onnxruntime child is given: the tract run's inputs and outputs.
    struct OrtInputs<'a> {
        image: &'a [f32],
        heatmap: &'a [f32],
        kpts0: Vec<f32>,
        kpts1: Vec<f32>,
        desc0: &'a [f32],
        desc1: &'a [f32],
        scores: &'a [f32],
    }

    /// The onnxruntime child (`ORT_SCRIPT`): its parity figures, then one timed run per request.
    struct OrtChild {
        child: std::process::Child,
        stdin: std::process::ChildStdin,
        lines: std::io::Lines<std::io::BufReader<std::process::ChildStdout>>,
        /// Drains the child's stderr as it comes (a full pipe would block onnxruntime's warnings,
        /// and so the child) and returns its last line, for the error message when it fails.
        stderr: Option<std::thread::JoinHandle<String>>,
        heatmap_diff: f64,
        scores_diff: f64,
        prob_diff: f64,
        matches: [f64; 3],
    }

    impl OrtChild {
        fn start(a: &Args, m: &Models, inp: &OrtInputs, dims: [usize; 4]) -> std::result::Result<Self, String> {
            use std::io::BufRead;
            use std::process::{Command, Stdio};
            let dir = std::env::temp_dir().join(format!("renderloc-bench-match-{}", std::process::id()));
            let write = || -> Result<()> {
                std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
                write_f32(&dir.join("image.f32"), inp.image)?;
                write_f32(&dir.join("tract_heatmap.f32"), inp.heatmap)?;
                write_f32(&dir.join("kpts0.f32"), &inp.kpts0)?;
                write_f32(&dir.join("kpts1.f32"), &inp.kpts1)?;
                write_f32(&dir.join("desc0.f32"), inp.desc0)?;
                write_f32(&dir.join("desc1.f32"), inp.desc1)?;
                write_f32(&dir.join("tract_scores.f32"), inp.scores)
            };
            let started = write().map_err(|e| e.to_string()).and_then(|()| {
                let py = a
                    .python
                    .clone()
                    .or_else(|| std::env::var_os("RENDERLOC_PYTHON").map(PathBuf::from))
                    .unwrap_or_else(|| PathBuf::from(".venv/bin/python"));
                let mut cmd = Command::new(&py);
                cmd.arg("-c").arg(ORT_SCRIPT).arg(&m.backbone).arg(&m.lighterglue).arg(&dir).arg(a.threads.to_string());
                for d in dims {
                    cmd.arg(d.to_string());
                }
                let mut child = cmd
                    .stdin(Stdio::piped())
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped())
                    .spawn()
                    .map_err(|e| format!("cannot run {}: {e}", py.display()))?;
                let (Some(stdin), Some(stdout), Some(err)) = (child.stdin.take(), child.stdout.take(), child.stderr.take()) else {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err("no pipes to the child".to_string());
                };
                let stderr = std::thread::spawn(move || {
                    let mut last = String::new();
                    for line in std::io::BufReader::new(err).lines().map_while(|l| l.ok()) {
                        if !line.trim().is_empty() {
                            last = line;
                        }
                    }
                    last
                });
                Ok((child, stdin, std::io::BufReader::new(stdout).lines(), stderr))
            });
            let mut c = match started {
                Ok((child, stdin, lines, stderr)) => OrtChild {
                    child,
                    stdin,
                    lines,
                    stderr: Some(stderr),
                    heatmap_diff: f64::NAN,
                    scores_diff: f64::NAN,
                    prob_diff: f64::NAN,
                    matches: [f64::NAN; 3],
                },
                Err(e) => {
                    let _ = std::fs::remove_dir_all(&dir);
                    return Err(e);
                }
            };
            // Parity figures up to "ready"; the child has read its input files by then.
            let ready = loop {
                let Some(Ok(line)) = c.lines.next() else { break false };
                let v: Vec<&str> = line.split_whitespace().collect();
                let num = |i: usize| v.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(f64::NAN);
                match v.first().copied() {
                    Some("ready") => break true,
                    Some("backbone_heatmap_maxdiff") => c.heatmap_diff = num(1),
                    Some("lighterglue_scores_maxdiff") => c.scores_diff = num(1),
                    Some("lighterglue_prob_maxdiff") => c.prob_diff = num(1),
                    Some("lighterglue_matches") => c.matches = [num(1), num(2), num(3)],
                    _ => {}
                }
            };
            let _ = std::fs::remove_dir_all(&dir);
            if !ready {
                let _ = c.child.kill();
                let _ = c.child.wait();
                let last = c.stderr.take().and_then(|h| h.join().ok()).unwrap_or_default();
                return Err(format!("failed: {}", if last.is_empty() { "no output" } else { last.as_str() }));
            }
            Ok(c)
        }

        /// onnxruntime's own per-node profile of `reps` runs of the backbone ("bb") or LighterGlue
        /// ("lg"): (node, op, ms per run), slowest first, as tract's profile.
        fn profile(&mut self, which: &str, reps: usize) -> std::result::Result<Vec<(String, String, f64)>, String> {
            use std::io::Write;
            writeln!(self.stdin, "p{which} {reps}").and_then(|()| self.stdin.flush()).map_err(|e| e.to_string())?;
            let mut nodes = vec![];
            loop {
                let Some(Ok(l)) = self.lines.next() else { return Err("the child stopped".to_string()) };
                let v: Vec<&str> = l.split_whitespace().collect();
                match v.as_slice() {
                    ["end"] => break,
                    // A node name may hold spaces: it is everything between the time and the op.
                    ["node", t, name @ .., op] if !name.is_empty() => {
                        let t = t.parse::<f64>().map_err(|_| format!("unexpected reply {l:?}"))?;
                        nodes.push((name.join(" "), op.to_string(), t));
                    }
                    _ => return Err(format!("unexpected reply {l:?}")),
                }
            }
            nodes.sort_by(|a, b| b.2.total_cmp(&a.2));
            Ok(nodes)
        }

        /// One timed onnxruntime run of the backbone ("bb") or LighterGlue ("lg"): its ms, and
        /// the ms the child then waited for its process to go idle (with `settle`; else 0).
        fn time(&mut self, which: &str, settle: bool) -> std::result::Result<(f64, f64), String> {
            use std::io::Write;
            let req = if settle { format!("{which} settle") } else { which.to_string() };
            writeln!(self.stdin, "{req}").and_then(|()| self.stdin.flush()).map_err(|e| e.to_string())?;
            match self.lines.next() {
                Some(Ok(l)) => {
                    let v: Vec<f64> = l.split_whitespace().filter_map(|x| x.parse().ok()).collect();
                    match v[..] {
                        [t, wait] => Ok((t, wait)),
                        _ => Err(format!("unexpected reply {l:?}")),
                    }
                }
                _ => Err("the child stopped".to_string()),
            }
        }
    }

    impl Drop for OrtChild {
        fn drop(&mut self) {
            use std::io::Write;
            let _ = writeln!(self.stdin, "quit");
            let _ = self.stdin.flush();
            let _ = self.child.wait();
            // The child has exited, so its stderr is at its end.
            if let Some(h) = self.stderr.take() {
                let _ = h.join();
            }
        }
    }

    fn memory_child(a: &Args, shared: &Path, m: &Models) -> Result<()> {
        let f = shared.join("data/fountain");
        let i0 = load_rgb(&f.join("queries/q0000.jpg"))?;
        let i1 = load_rgb(&f.join("map/m0000.jpg"))?;
        let before = proc_status("VmHWM:").unwrap_or(0);
        let mut xf = xfeat(a, m, a.max_keypoints)?;
        let mut lg = lighterglue(a, m)?;
        let f0 = xf.extract(&i0.view()?)?;
        let f1 = xf.extract(&i1.view()?)?;
        let n = lg.match_pair(&f0, &f1)?.len();
        let after = proc_status("VmHWM:").unwrap_or(0);
        println!("hwm_before_kb {before}");
        println!("hwm_after_kb {after}");
        println!("matches {n}");
        Ok(())
    }

    fn memory(a: &Args, shared: &Path) -> Result<()> {
        let exe = std::env::current_exe().map_err(|e| Error::io("<current exe>", e))?;
        let mut cmd = std::process::Command::new(exe);
        cmd.args(["bench", "match", "--memory-child", "--threads", &a.threads.to_string()]);
        cmd.args(["--max-keypoints", &a.max_keypoints.to_string()]);
        cmd.arg("--shared").arg(shared);
        if let Some(p) = &a.backbone {
            cmd.arg("--backbone").arg(p);
        }
        if let Some(p) = &a.lighterglue {
            cmd.arg("--lighterglue").arg(p);
        }
        let o = cmd.output().map_err(|e| Error::io("<bench child>", e))?;
        let text = String::from_utf8_lossy(&o.stdout);
        let get = |k: &str| {
            text.lines()
                .find(|l| l.starts_with(k))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<f64>().ok())
        };
        match (get("hwm_before_kb"), get("hwm_after_kb")) {
            (Some(b), Some(h)) => println!(
                "memory: matching stage (load XFeat + LighterGlue, 2 × 640×480 at {} keypoints, match) peak RSS {:.1} MB \
                 (process before the stage {:.1} MB; goal ≤ 150 MB)",
                a.max_keypoints,
                h / 1024.0,
                b / 1024.0
            ),
            _ => println!("memory: child failed: {}", String::from_utf8_lossy(&o.stderr)),
        }
        Ok(())
    }
}

#[cfg(feature = "learned")]
/// The slowest nodes and the totals per operator kind (where a graph rewrite would pay).
fn print_profile(what: &str, nodes: &[(String, String, f64)]) {
    for (node, op, t) in nodes.iter().take(30) {
        println!("  profile {what} {t:7.2} ms  {node:<24} {op}");
    }
    let mut by_op: Vec<(String, f64, usize)> = vec![];
    for (_, op, t) in nodes {
        // Group by the op's kind, without its per-node description.
        let op = &op.split(" [").next().unwrap_or(op).to_string();
        match by_op.iter_mut().find(|e| &e.0 == op) {
            Some(e) => {
                e.1 += t;
                e.2 += 1
            }
            None => by_op.push((op.clone(), *t, 1)),
        }
    }
    by_op.sort_by(|a, b| b.1.total_cmp(&a.1));
    let total: f64 = by_op.iter().map(|e| e.1).sum();
    for (op, t, n) in by_op.iter().take(12) {
        println!("  profile {what} by op {t:7.2} ms  {op:<28} ({n} nodes)");
    }
    println!("  profile {what} total {total:7.2} ms over {} nodes", nodes.len());
}
