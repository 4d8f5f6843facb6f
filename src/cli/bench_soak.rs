//! `renderloc bench soak`: many localizations in one process through the C ABI (as an embedding
//! host calls it), with bad inputs interleaved and a localizer created and freed now and then.
//! Prints resident memory and open file descriptors after warm-up and at the end (goal: growth
//! ≤ 5 MB, no descriptor leaked), the latency drift (last tenth vs the tenth after warm-up), and
//! whether the map still renders bit-identically (not corrupted by the run).

use renderloc::ffi::*;
use renderloc::{Error, Result};
use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// A synthetic town folder (generated there, tiny, when it has no `gt_poses.txt`).
    #[arg(long, default_value = "build/soak_town")]
    town: PathBuf,
    #[arg(long, default_value_t = 1000)]
    iterations: usize,
    /// Localizations before the reference memory reading: one full cycle of the interleaved
    /// pattern (the extra localizer at i % 100 == 50 sets the allocator's high-water mark).
    #[arg(long, default_value_t = 100)]
    warmup: usize,
    #[arg(long)]
    models: Option<PathBuf>,
}

/// Resident set size in bytes (Linux `/proc/self/status`).
fn rss_bytes() -> Result<u64> {
    let s = std::fs::read_to_string("/proc/self/status").map_err(|e| Error::io("/proc/self/status", e))?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map(|kb| kb * 1024)
        .ok_or_else(|| Error::invalid("VmRSS not found in /proc/self/status"))
}

/// CPU time of the whole process (all threads), milliseconds: unlike wall time it does not
/// grow when other processes load the machine, so drift in it means drift in our work.
fn cpu_ms() -> f64 {
    // SAFETY: getrusage writes one rusage struct.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 * 1e3 + t.tv_usec as f64 / 1e3;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

fn open_fds() -> Result<usize> {
    Ok(std::fs::read_dir("/proc/self/fd").map_err(|e| Error::io("/proc/self/fd", e))?.count())
}

fn check(what: &str, st: rl_status) -> Result<()> {
    if st == RL_OK {
        return Ok(());
    }
    let mut buf = vec![0 as std::ffi::c_char; 512];
    // SAFETY: buf is 512 writable bytes.
    unsafe { rl_last_error_message(buf.as_mut_ptr(), buf.len()) };
    // SAFETY: rl_last_error_message NUL-terminates within len.
    let msg = unsafe { std::ffi::CStr::from_ptr(buf.as_ptr()) }.to_string_lossy().into_owned();
    Err(Error::invalid(format!("{what}: status {st}: {msg}")))
}

fn cstr(p: &Path) -> Result<CString> {
    CString::new(p.display().to_string()).map_err(|_| Error::invalid("path with a NUL byte"))
}

/// The map's render at a fixed pose, as raw bytes (colour then depth bits).
fn fingerprint(map: *const rl_map, cam: &rl_camera, pose: &rl_pose) -> Result<Vec<u8>> {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth = vec![0f32; w * h];
    // SAFETY: buffers sized for the camera; stride w*3.
    check("render", unsafe { rl_map_render(map, cam, pose, rgb.as_mut_ptr(), w * 3, depth.as_mut_ptr()) })?;
    rgb.extend(depth.iter().flat_map(|d| d.to_bits().to_le_bytes()));
    Ok(rgb)
}

pub fn run(a: Args) -> Result<()> {
    if !a.town.join("gt_poses.txt").is_file() {
        use renderloc::synth::dataset::{generate_dataset, SynthOptions};
        let opts = SynthOptions { seed: 5, size: renderloc::synth::town::TownSize::Tiny, queries: Some(4), ..SynthOptions::default() };
        generate_dataset(&a.town, &opts)?;
    }
    let ds = renderloc::eval::Dataset::load(&a.town.join("queries"), &a.town.join("queries_intrinsics.txt"), &a.town.join("priors.txt"), None)?;
    let mut queries = Vec::new();
    for q in &ds.queries {
        let (w, h, rgb) = renderloc::eval::dataset::load_rgb8(&q.image_path)?;
        let line = CString::new(q.camera.to_colmap_string()).map_err(|_| Error::invalid("camera string"))?;
        let mut cam = std::mem::MaybeUninit::<rl_camera>::zeroed();
        // SAFETY: valid C string and out pointer.
        check("camera", unsafe { rl_camera_parse(line.as_ptr(), cam.as_mut_ptr()) })?;
        // SAFETY: written on RL_OK.
        let cam = unsafe { cam.assume_init() };
        queries.push((w, h, rgb, cam, rl_pose { q: q.prior.wxyz(), t: [q.prior.t.x, q.prior.t.y, q.prior.t.z] }, q.name.starts_with("uav")));
    }
    if queries.is_empty() {
        return Err(Error::invalid("the soak town has no queries"));
    }
    let models = super::localize::models_dir(&a.models);
    let models_c = cstr(&models)?;
    let map_path = cstr(&a.town.join("map/town.obj"))?;

    let fds_start = open_fds()?;
    let mut map: *mut rl_map = std::ptr::null_mut();
    // SAFETY: valid C string and out pointer.
    check("map", unsafe { rl_map_load(map_path.as_ptr(), &mut map) })?;
    let new_localizer = |profile: i32| -> Result<*mut rl_localizer> {
        let mut cfg = std::mem::MaybeUninit::<rl_localizer_config>::zeroed();
        // SAFETY: cfg has the full struct size.
        check("config", unsafe { rl_localizer_config_default(cfg.as_mut_ptr(), std::mem::size_of::<rl_localizer_config>(), profile) })?;
        // SAFETY: initialised by the call above.
        let mut cfg = unsafe { cfg.assume_init() };
        // A light configuration (same code paths) so 1000 runs take minutes, not hours.
        cfg.models_dir = models_c.as_ptr();
        cfg.max_keypoints = 256;
        cfg.num_seeds = 4;
        cfg.iterations = 1;
        let mut loc: *mut rl_localizer = std::ptr::null_mut();
        // SAFETY: cfg valid, out pointer valid.
        check("localizer", unsafe { rl_localizer_new(&cfg, &mut loc) })?;
        Ok(loc)
    };
    let phone = new_localizer(RL_PROFILE_PHONE)?;
    let uav = new_localizer(RL_PROFILE_UAV)?;
    let ref_cam = queries[0].3;
    let ref_pose = queries[0].4;
    let before = fingerprint(map, &ref_cam, &ref_pose)?;

    let (mut rss_warm, mut fds_warm) = (0u64, 0usize);
    let mut times = Vec::with_capacity(a.iterations);
    let mut cpu = Vec::with_capacity(a.iterations);
    let (mut localized, mut rejected) = (0usize, 0usize);
    let t_all = Instant::now();
    let outcome: Result<()> = (|| {
        for i in 0..a.iterations {
            if i == a.warmup {
                rss_warm = rss_bytes()?;
                fds_warm = open_fds()?;
            }
            let (w, h, rgb, cam, prior, is_uav) = &queries[i % queries.len()];
            let img = rl_image { data: rgb.as_ptr(), width: *w, height: *h, stride_bytes: *w as usize * 3, format: RL_PIXEL_RGB8 };
            // SAFETY: zeroed rl_result is a valid value; struct_size set below.
            let mut res: rl_result = unsafe { std::mem::zeroed() };
            res.struct_size = std::mem::size_of::<rl_result>() as u32;
            let loc = if *is_uav { uav } else { phone };
            // Every 10th call: a bad input (NaN prior, stride too small), which must fail cleanly.
            if i % 10 == 9 {
                let mut bad = *prior;
                bad.t[0] = f64::NAN;
                // SAFETY: all pointers valid for the call.
                let st = unsafe { rl_localize(loc, map, &img, cam, &bad, &mut res) };
                let bad_img = rl_image { stride_bytes: 1, ..img };
                // SAFETY: as above; the stride is checked before any read.
                let st2 = unsafe { rl_localize(loc, map, &bad_img, cam, prior, &mut res) };
                if st == RL_OK || st2 == RL_OK {
                    return Err(Error::invalid("a bad input was accepted"));
                }
                rejected += 2;
            }
            // Every 100th: a short-lived localizer too (model load and free).
            if i % 100 == 50 {
                let extra = new_localizer(RL_PROFILE_PHONE)?;
                // SAFETY: created above, freed once.
                unsafe { rl_localizer_free(extra) };
            }
            let t = Instant::now();
            let c0 = cpu_ms();
            // SAFETY: all pointers valid for the call.
            check("localize", unsafe { rl_localize(loc, map, &img, cam, prior, &mut res) })?;
            times.push(t.elapsed().as_secs_f64() * 1e3);
            cpu.push(cpu_ms() - c0);
            localized += (res.outcome == RL_LOCALIZED) as usize;
            if (i + 1) % 100 == 0 {
                eprintln!("  {} localizations, RSS {:.1} MB", i + 1, rss_bytes()? as f64 / 1e6);
            }
        }
        Ok(())
    })();
    let rss_end = rss_bytes()?;
    let fds_end = open_fds()?;
    let after = fingerprint(map, &ref_cam, &ref_pose);
    // SAFETY: created above, freed once each.
    unsafe {
        rl_localizer_free(phone);
        rl_localizer_free(uav);
        rl_map_free(map);
    }
    outcome?;
    let fds_freed = open_fds()?;
    let n = times.len();
    let tenth = (n / 10).max(1);
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len().max(1) as f64;
    let early = mean(&times[a.warmup.min(n)..(a.warmup + tenth).min(n)]);
    let late = mean(&times[n.saturating_sub(tenth)..]);
    let cpu_early = mean(&cpu[a.warmup.min(n)..(a.warmup + tenth).min(n)]);
    let cpu_late = mean(&cpu[n.saturating_sub(tenth)..]);
    let growth_mb = (rss_end as f64 - rss_warm as f64) / 1e6;
    println!("soak: {n} localizations ({localized} localized) + {rejected} bad inputs rejected, {:.0} s", t_all.elapsed().as_secs_f64());
    println!("RSS after {} warm-up: {:.1} MB; at the end: {:.1} MB; growth {:+.2} MB (goal ≤ 5 MB: {})", a.warmup, rss_warm as f64 / 1e6, rss_end as f64 / 1e6, growth_mb, if growth_mb <= 5.0 { "met" } else { "NOT met" });
    println!("open fds: start {fds_start}, after warm-up {fds_warm}, end {fds_end}, after freeing the map {fds_freed} (leaked: {})", fds_freed as i64 - fds_start as i64);
    println!("wall time per localization: {early:.0} ms after warm-up, {late:.0} ms in the last tenth (ratio {:.2}; depends on machine load)", late / early);
    println!("CPU time per localization: {cpu_early:.0} ms after warm-up, {cpu_late:.0} ms in the last tenth (ratio {:.2})", cpu_late / cpu_early);
    println!("map unchanged after the run: {}", if after? == before { "yes (bit-identical render)" } else { "NO" });
    Ok(())
}
