//! `renderloc bench localize`: per-query latency, the stage breakdown, and the ratio of the total
//! to the sum of the stages timed alone (each stage replayed on its own with the same inputs).
#![cfg_attr(not(feature = "learned"), allow(unused_imports, dead_code))]

use renderloc::eval::dataset::load_rgb8;
use renderloc::eval::{evaluate, format_table, DEFAULT_THRESHOLDS};
use renderloc::features::{ImageView, PixelFormat};
use renderloc::render::{Map, RenderRequest};
use renderloc::Result;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    run: super::localize::RunArgs,
    /// Queries to time.
    #[arg(long, default_value_t = 10)]
    limit: usize,
    /// Subdivide the map's triangles 1-to-4 until it has at least this many (the same surface;
    /// measures memory and speed at a photogrammetry export's triangle count).
    #[arg(long)]
    densify_to: Option<usize>,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

#[cfg(not(feature = "learned"))]
pub fn run(_a: Args) -> Result<()> {
    Err(renderloc::Error::Unsupported("built without learned matching".into()))
}

#[cfg(feature = "learned")]
pub fn run(a: Args) -> Result<()> {
    use renderloc::features::{
        guided_mutual_nearest, Extractor, LighterGlue, LighterGlueOptions, Matcher, MutualNearest, XFeat, XFeatOptions,
    };
    use renderloc::localize::Localizer;
    let dir = super::localize::models_dir(&a.run.models);
    let configs = a.run.configs()?;
    let make_cfg = |name: &str| configs.for_query(name);
    let lists = a.run.read_lists()?;
    let mopts = a.run.map_options();
    let mut mesh = renderloc::mesh::load(&a.run.map, &mopts.load)?;
    if let Some(n) = a.densify_to {
        while mesh.num_triangles() < n {
            mesh = mesh.subdivided();
        }
    }
    let t = Instant::now();
    let map = Map::from_mesh(mesh, &mopts)?;
    let ds = a.run.dataset(lists, &map, &configs)?;
    println!("map: {} triangles, BVH and mips built in {:.1} s", map.mesh().num_triangles(), t.elapsed().as_secs_f64());
    let mut loc = Localizer::from_models_dir(make_cfg("")?, &dir)?;
    // Stand-alone stage replays use their own model instances (same files, same options).
    let mut xfeat = XFeat::new(&dir.join("xfeat_backbone.onnx"), XFeatOptions { max_keypoints: loc.config().max_keypoints, ..XFeatOptions::default() })?;
    let mut lg = LighterGlue::new(&dir.join("xfeat_lighterglue.onnx"), LighterGlueOptions::default())?;
    // Prepared up front, as the localizer's own instance is.
    lg.prepare_shape(loc.config().learned_max_keypoints, loc.config().learned_max_keypoints)?;
    let mut mnn = MutualNearest::default();

    let (mut tot, mut ren, mut ext, mut mat, mut est, mut alone, mut ratios) = (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut results = Vec::new();
    let mut names = Vec::new();
    println!("{:<28} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>6}", "query", "total", "render", "extract", "match", "estim.", "alone-sum", "ratio");
    for q in ds.queries.iter().take(a.limit) {
        let cfg = make_cfg(&q.name)?;
        loc.set_config(cfg.clone())?;
        let (w, h, rgb) = match load_rgb8(&q.image_path) {
            Ok(x) => x,
            Err(e) => {
                println!("{}: {e}", q.name);
                continue;
            }
        };
        let view = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8)?;
        let r = match loc.localize(&map, &view, &q.camera, &q.prior) {
            Ok(r) => r,
            Err(e) => {
                println!("{}: {e}", q.name);
                continue;
            }
        };
        names.push(q.name.clone());
        if let Ok(p) = &r.outcome {
            results.push((q.name.clone(), *p));
        }
        // Replay: every render, extraction and match of the run, each stage on its own.
        let cam_w = cfg.working_camera(&q.camera)?;
        let cam_c = cam_w.scaled(cfg.coarse_scale)?;
        let cam_f = cam_w.scaled(cfg.fine_scale)?;
        let req = RenderRequest { color: true, depth: true, normals: true, threads: cfg.threads, ..RenderRequest::default() };
        // The weak-track retry's iterations ran at their own scale.
        let cam_low = (cfg.weak_retry_scale > 0.0).then(|| cam_w.scaled(cfg.weak_retry_scale)).transpose()?;
        // (query features to match: 0 coarse, 1 fine, 2 weak retry — each the coarse ones when
        // its size is the coarse size; matcher of the stage, render); the iterations name the
        // matcher they used
        let mut renders = Vec::new();
        let coarse_name = cfg.coarse_matcher.name();
        let t = Instant::now();
        for s in &r.seeds {
            renders.push((0, coarse_name, map.render(&cam_c, &s.pose, &req)?));
        }
        for it in &r.iterations {
            let m = if it.learned_retry { "lighterglue+retry" } else { it.matcher };
            let (level, cam) = match &cam_low {
                Some(c) if (it.scale - cfg.fine_scale).abs() > 1e-9 => (2, c),
                _ => (1, &cam_f),
            };
            renders.push((level, m, map.render(cam, &it.pose, &req)?));
        }
        let render_alone = ms(t);
        let qc = renderloc::localize::imageops::Rgb8::from_view(&view)?;
        let qc_img = qc.resized(cam_c.width, cam_c.height);
        let qf_img = qc.resized(cam_f.width, cam_f.height);
        let t = Instant::now();
        let fqc = xfeat.extract(&qc_img.view()?)?;
        let fqf = if cam_f.width == cam_c.width { None } else { Some(xfeat.extract(&qf_img.view()?)?) };
        let fql = match &cam_low {
            Some(c) if c.width != cam_c.width && renders.iter().any(|r| r.0 == 2) => Some(xfeat.extract(&qc.resized(c.width, c.height).view()?)?),
            _ => None,
        };
        let mut feats = Vec::new();
        for (level, matcher, rr) in &renders {
            feats.push((*level, *matcher, xfeat.extract(&ImageView::new(&rr.color, rr.width, rr.height, rr.width as usize * 3, PixelFormat::Rgb8)?)?));
        }
        let extract_alone = ms(t);
        let t = Instant::now();
        for (level, matcher, f) in &feats {
            let fq = match level {
                1 => fqf.as_ref(),
                2 => fql.as_ref(),
                _ => None,
            }
            .unwrap_or(&fqc);
            if f.keypoints.is_empty() || fq.keypoints.is_empty() {
                continue;
            }
            let _ = match *matcher {
                "guided" => guided_mutual_nearest(fq, f, &cfg.guided_options(f.image_width, f.image_height))?,
                "lighterglue" | "lighterglue+retry" => {
                    let cap = cfg.learned_max_keypoints;
                    if fq.len().min(cap) == cap && f.len().min(cap) == cap {
                        lg.prepare_shape(cap, cap)?; // a no-op unless a query's config changed the size
                    }
                    let m = lg.match_pair(&fq.strongest(cap).0, &f.strongest(cap).0)?;
                    if *matcher == "lighterglue+retry" {
                        lg.match_pair(fq, f)?
                    } else {
                        m
                    }
                }
                _ => mnn.match_pair(fq, f)?,
            };
        }
        let match_alone = ms(t);
        let sum = render_alone + extract_alone + match_alone + r.times.estimate_ms;
        println!(
            "{:<28} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>8.0} {:>9.0} {:>6.2}",
            q.name, r.times.total_ms, r.times.render_ms, r.times.extract_ms, r.times.match_ms, r.times.estimate_ms, sum, r.times.total_ms / sum
        );
        tot.push(r.times.total_ms);
        ren.push(r.times.render_ms);
        ext.push(r.times.extract_ms);
        mat.push(r.times.match_ms);
        est.push(r.times.estimate_ms);
        alone.push(sum);
        ratios.push(r.times.total_ms / sum);
    }
    println!(
        "median per query: total {:.0} ms (render {:.0}, extract {:.0}, match {:.0}, estimate {:.0}); stages alone {:.0} ms; total / stages-alone = {:.2}",
        median(&mut tot), median(&mut ren), median(&mut ext), median(&mut mat), median(&mut est), median(&mut alone), median(&mut ratios)
    );
    if let Some(rss) = peak_rss_mb() {
        println!("peak RSS: {rss:.0} MB ({} triangles)", map.mesh().num_triangles());
    }
    if !ds.gt.is_empty() {
        let set: std::collections::HashSet<&str> = names.iter().map(|s| s.as_str()).collect();
        let gt: Vec<_> = ds.gt.iter().filter(|(n, _)| set.contains(n.as_str())).cloned().collect();
        print!("{}", format_table(&evaluate(&results, &gt, &DEFAULT_THRESHOLDS), &DEFAULT_THRESHOLDS));
    }
    Ok(())
}

/// VmHWM of this process in MB.
pub fn peak_rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
