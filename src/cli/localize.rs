//! `renderloc localize`: a batch of queries against one map; results in the pose format.
#![cfg_attr(not(feature = "learned"), allow(unused_imports, dead_code))]

use renderloc::eval::dataset::load_rgb8;
use renderloc::eval::{evaluate, format_table, Dataset, DEFAULT_THRESHOLDS};
use renderloc::features::{ImageView, PixelFormat};
use renderloc::localize::{LocalizerConfig, PriorAccuracy};
use renderloc::render::{Map, MapOptions};
use renderloc::{Error, Result};
use std::collections::{BTreeMap, HashMap};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The inputs `localize` and `bench localize` share: map, queries, priors, profile, models.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Map: a mesh file (.obj, .ply, .glb, .gltf), a 3D Tiles tileset.json or a tile folder
    /// (with optional metadata.xml).
    #[arg(long)]
    pub map: PathBuf,
    /// Folder with the query images (names relative to it, as in the intrinsics list).
    #[arg(long)]
    pub queries: PathBuf,
    /// Intrinsics list, hloc format `name MODEL W H params…`.
    #[arg(long)]
    pub intrinsics: PathBuf,
    /// Priors, `name qw qx qy qz tx ty tz` (world-to-camera, map CRS).
    #[arg(long, required_unless_present = "sensor_priors", conflicts_with = "sensor_priors")]
    pub priors: Option<PathBuf>,
    /// Sensor priors instead of poses: `name lat_deg lon_deg alt_m|- heading_deg pitch_deg
    /// roll_deg` (WGS 84 position; a phone's height comes from the map, a UAV keeps its
    /// altitude; heading clockwise from true north, pitch up positive, roll clockwise seen from
    /// behind — a DJI photo's gimbal yaw, pitch and roll), turned into map poses through the
    /// map's CRS.
    #[arg(long)]
    pub sensor_priors: Option<PathBuf>,
    /// The map's CRS for `--sensor-priors`, for a map whose files carry none or to override
    /// theirs: `EPSG:code`, `ENU:lat,lon[,h]`, WKT text, or `@FILE` (e.g. the mesh's `.prj`).
    #[arg(long, requires = "sensor_priors")]
    pub crs: Option<String>,
    /// Ground-truth poses: print the recall table at the end.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// `phone`, `uav`, or `auto` (names starting with `uav`/`drone` use uav, others phone).
    #[arg(long, default_value = "auto")]
    pub profile: String,
    /// Config file of `key = value` lines applied over the profile.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Folder with xfeat_backbone.onnx and xfeat_lighterglue.onnx (default: $RENDERLOC_MODELS,
    /// else ./build/models).
    #[arg(long)]
    pub models: Option<PathBuf>,
    #[command(flatten)]
    pub map_args: super::map_args::MapArgs,
    /// The accuracy of every prior, `HORIZONTAL_M,HEADING_DEG`: the 68 % horizontal radius and
    /// the heading's standard deviation, as phone location APIs report them. The seed search
    /// widens to cover it (never narrows; see `LocalizerConfig::widened_for`).
    #[arg(long, value_name = "HORIZONTAL_M,HEADING_DEG")]
    pub prior_accuracy: Option<String>,
    /// Per-query prior accuracies, lines `name horizontal_m heading_deg` (queries listed there
    /// use theirs instead of `--prior-accuracy`).
    #[arg(long)]
    pub prior_accuracy_file: Option<PathBuf>,
}

/// Per-query configurations: the profile rule plus the config file, read once.
pub struct Configs {
    profile: String,
    file: Option<(String, String)>,
    accuracy_all: Option<PriorAccuracy>,
    accuracy: HashMap<String, PriorAccuracy>,
}

/// The priors as given: poses, or sensor readings with the CRS text to read them in.
pub enum PriorInput {
    Poses(Vec<(String, renderloc::Pose)>),
    Sensors(Vec<(String, renderloc::geo::SensorPrior)>, Option<String>),
}

/// The lists of a run, read once (before the map).
pub struct Lists {
    cameras: Vec<(String, renderloc::Camera)>,
    gt: Vec<(String, renderloc::Pose)>,
    priors: PriorInput,
}

/// `--crs` text (inline, or `@FILE`'s contents), checked to parse.
pub fn checked_crs(arg: Option<&str>) -> Result<Option<String>> {
    let Some(arg) = arg else { return Ok(None) };
    let text = match arg.strip_prefix('@') {
        Some(p) => std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?,
        None => arg.to_string(),
    };
    renderloc::geo::Crs::parse(&text)?;
    Ok(Some(text))
}

/// Sensor priors made into map poses with each query's configuration; a query whose prior
/// cannot be placed (outside the map, a UAV without altitude) is reported and left without one.
pub fn sensor_poses(
    sensors: &[(String, renderloc::geo::SensorPrior)],
    crs: Option<&str>,
    map: &Map,
    configs: &Configs,
) -> Result<Vec<(String, renderloc::Pose)>> {
    let crs = renderloc::localize::map_crs(map, crs)?;
    let mut out = Vec::with_capacity(sensors.len());
    for (name, s) in sensors {
        match renderloc::localize::prior_from_sensors(map, &crs, s, &configs.for_query(name)?) {
            Ok(p) => out.push((name.clone(), p)),
            Err(e) => eprintln!("{name}: no prior: {e}"),
        }
    }
    Ok(out)
}

impl Configs {
    /// The profile rule and the config file (read once; both checked here).
    pub fn load(profile: &str, config: Option<&Path>) -> Result<Configs> {
        let file = match config {
            Some(p) => Some((std::fs::read_to_string(p).map_err(|e| Error::io(p, e))?, p.display().to_string())),
            None => None,
        };
        let c = Configs { profile: profile.to_string(), file, accuracy_all: None, accuracy: HashMap::new() };
        c.for_query("")?;
        Ok(c)
    }

    /// The configuration of query `name` (validated).
    pub fn for_query(&self, name: &str) -> Result<LocalizerConfig> {
        let mut c = profile_for(&self.profile, name)?;
        if let Some((text, origin)) = &self.file {
            c.apply_text(text, origin)?;
        }
        match self.accuracy.get(name).or(self.accuracy_all.as_ref()) {
            Some(acc) => c.widened_for(acc),
            None => Ok(c),
        }
    }
}

/// `HORIZONTAL_M,HEADING_DEG` of `--prior-accuracy`.
fn parse_accuracy(s: &str) -> Result<PriorAccuracy> {
    let bad = || Error::invalid(format!("--prior-accuracy wants HORIZONTAL_M,HEADING_DEG (e.g. 8,40), got {s:?}"));
    let (h, d) = s.split_once(',').ok_or_else(bad)?;
    let num = |v: &str| v.trim().parse::<f64>().map_err(|_| bad());
    let acc = PriorAccuracy { horizontal_m: num(h)?, heading_deg: num(d)? };
    acc.validate()?;
    Ok(acc)
}

impl RunArgs {
    /// Reads the config file once; the profile and file are checked here, before slow steps.
    pub fn configs(&self) -> Result<Configs> {
        let mut c = Configs::load(&self.profile, self.config.as_deref())?;
        c.accuracy_all = self.prior_accuracy.as_deref().map(parse_accuracy).transpose()?;
        c.accuracy = match &self.prior_accuracy_file {
            Some(p) => renderloc::files::read_prior_accuracies(p)?.into_iter().collect(),
            None => HashMap::new(),
        };
        c.for_query("")?;
        Ok(c)
    }

    /// The map options these arguments ask for.
    pub fn map_options(&self) -> MapOptions {
        self.map_args.options()
    }

    /// Every list read once and checked before the map is loaded: the query folder, the
    /// intrinsics, the GT, and the priors — poses, or sensor readings with a `--crs` that parses.
    pub fn read_lists(&self) -> Result<Lists> {
        renderloc::eval::dataset::check_query_dir(&self.queries)?;
        let cameras = renderloc::files::read_intrinsics(&self.intrinsics)?;
        let gt = self.gt.as_deref().map(renderloc::files::read_poses).transpose()?.unwrap_or_default();
        let priors = match (&self.priors, &self.sensor_priors) {
            (Some(p), _) => PriorInput::Poses(renderloc::files::read_poses(p)?),
            (None, Some(p)) => PriorInput::Sensors(renderloc::files::read_sensor_priors(p)?, checked_crs(self.crs.as_deref())?),
            (None, None) => return Err(Error::invalid("give --priors or --sensor-priors")),
        };
        Ok(Lists { cameras, gt, priors })
    }

    /// The dataset of `lists`, sensor priors placed on `map`.
    pub fn dataset(&self, lists: Lists, map: &Map, configs: &Configs) -> Result<Dataset> {
        let (poses, source) = match lists.priors {
            PriorInput::Poses(p) => (p, self.priors.as_ref()),
            PriorInput::Sensors(s, crs) => (sensor_poses(&s, crs.as_deref(), map, configs)?, self.sensor_priors.as_ref()),
        };
        let source = source.map(|p| p.display().to_string()).unwrap_or_default();
        Dataset::from_lists(&self.queries, lists.cameras, poses, lists.gt, (&self.intrinsics.display().to_string(), &source))
    }
}

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    run: RunArgs,
    /// Results file (same pose format; only localized queries are written).
    #[arg(long)]
    out: PathBuf,
    /// Write per-query pictures (query | render | blend) into this folder.
    #[arg(long)]
    viz: Option<PathBuf>,
    /// Localize at most this many queries.
    #[arg(long)]
    limit: Option<usize>,
    /// Print per-seed and per-iteration diagnostics.
    #[arg(long)]
    verbose: bool,
}

/// The models folder: explicit, else $RENDERLOC_MODELS, else ./build/models.
pub fn models_dir(explicit: &Option<PathBuf>) -> PathBuf {
    explicit
        .clone()
        .or_else(|| std::env::var_os("RENDERLOC_MODELS").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from("build/models"))
}

/// The profile's config for query `name` (`auto`: `uav` for names starting with uav/drone).
pub fn profile_for(profile: &str, name: &str) -> Result<LocalizerConfig> {
    if profile != "auto" {
        return LocalizerConfig::profile(profile);
    }
    let base = name.rsplit('/').next().unwrap_or(name).to_ascii_lowercase();
    if base.starts_with("uav") || base.starts_with("drone") {
        Ok(LocalizerConfig::uav())
    } else {
        Ok(LocalizerConfig::phone())
    }
}

struct Progress {
    tty: bool,
    start: Instant,
    total: usize,
}

impl Progress {
    fn update(&self, done: usize, line: &str) {
        let el = self.start.elapsed().as_secs_f64();
        let eta = if done > 0 { el / done as f64 * (self.total - done) as f64 } else { 0.0 };
        if self.tty {
            let w = 30;
            let fill = w * done / self.total.max(1);
            eprint!("\r[{}{}] {}/{} ETA {:.0}s  {:<60}", "#".repeat(fill), " ".repeat(w - fill), done, self.total, eta, truncate(line, 60));
            if done == self.total {
                eprintln!();
            }
        } else {
            eprintln!("[{done}/{}] {line} (ETA {eta:.0}s)", self.total);
        }
        let _ = std::io::stderr().flush();
    }
}

fn truncate(s: &str, n: usize) -> String {
    s.chars().take(n).collect()
}

#[cfg(not(feature = "learned"))]
pub fn run(_a: Args) -> Result<()> {
    Err(Error::Unsupported("this renderloc was built without learned matching (feature `learned`)".into()))
}

#[cfg(feature = "learned")]
pub fn run(a: Args) -> Result<()> {
    use renderloc::localize::Localizer;
    // Validate the profile and config before the slow steps.
    let configs = a.run.configs()?;
    let lists = a.run.read_lists()?;
    let t = Instant::now();
    let map = Map::load(&a.run.map, &a.run.map_options())?;
    let st = &map.mesh().stats;
    let skipped = st.lod_files_skipped;
    let outside = if st.region_files_skipped + st.region_triangles_dropped > 0 {
        format!(", outside the region: {} tile files not read, {} triangles dropped", st.region_files_skipped, st.region_triangles_dropped)
    } else {
        String::new()
    };
    let points = match st.point_cloud_contents_skipped {
        0 => String::new(),
        n => format!(", {n} point-cloud tiles (pnts) skipped"),
    };
    eprintln!(
        "map: {} triangles ({} on closed solids){}{outside}{points}, loaded in {:.2} s",
        map.mesh().num_triangles(),
        map.stats().solid_triangles,
        if skipped > 0 { format!(", {skipped} level-of-detail files not loaded (--lod)") } else { String::new() },
        t.elapsed().as_secs_f64()
    );
    let ds = a.run.dataset(lists, &map, &configs)?;
    let t = Instant::now();
    let mut loc = Localizer::from_models_dir(configs.for_query("")?, &models_dir(&a.run.models))?;
    eprintln!("models loaded in {:.2} s", t.elapsed().as_secs_f64());
    if let Some(v) = &a.viz {
        std::fs::create_dir_all(v).map_err(|e| Error::io(v, e))?;
    }

    let queries: Vec<_> = ds.queries.iter().take(a.limit.unwrap_or(usize::MAX)).collect();
    let prog = Progress { tty: std::io::stderr().is_terminal(), start: Instant::now(), total: queries.len() };
    let mut results = Vec::new();
    let mut failures: BTreeMap<String, usize> = BTreeMap::new();
    let mut times = Vec::new();
    let mut stage = renderloc::localize::StageTimes::default();
    for (i, q) in queries.iter().enumerate() {
        let outcome = (|| -> Result<renderloc::localize::LocalizeResult> {
            loc.set_config(configs.for_query(&q.name)?)?;
            let (w, h, rgb) = load_rgb8(&q.image_path)?;
            let view = ImageView::new(&rgb, w, h, w as usize * 3, PixelFormat::Rgb8)?;
            let r = loc.localize(&map, &view, &q.camera, &q.prior)?;
            if let Some(dir) = &a.viz {
                if let Err(e) = write_viz(&map, dir, &q.name, &q.camera, &r, &rgb) {
                    eprintln!("warning: {}: picture not written: {e}", q.name);
                }
            }
            Ok(r)
        })();
        let line = match outcome {
            Ok(r) => {
                times.push(r.times.total_ms);
                stage.render_ms += r.times.render_ms;
                stage.extract_ms += r.times.extract_ms;
                stage.match_ms += r.times.match_ms;
                stage.estimate_ms += r.times.estimate_ms;
                stage.total_ms += r.times.total_ms;
                if a.verbose {
                    let split = |t: &renderloc::localize::StageTimes| {
                        format!("(render {:.0}, extract {:.0}, match {:.0}, estimate {:.0})", t.render_ms, t.extract_ms, t.match_ms, t.estimate_ms)
                    };
                    for (k, s) in r.seeds.iter().enumerate() {
                        eprintln!(
                            "  seed {k:2}: kp {:4} matches {:4} inliers {:4} {:6.1} ms {}",
                            s.keypoints,
                            s.matches,
                            s.inliers,
                            s.time_ms,
                            split(&s.times)
                        );
                    }
                    for it in &r.iterations {
                        let c = it.pose.center();
                        eprintln!(
                            "  iter from seed {:2} ({:<17}): matches {:4} lifted {:4} inliers {:4} Δ {:.3} m {:.2}° {:6.1} ms {} at ({:.3}, {:.3}, {:.3})",
                            it.from_seed,
                            {
                                let m = if it.learned_retry { format!("{}+retry", it.matcher) } else { it.matcher.to_string() };
                                if (it.scale - loc.config().fine_scale).abs() > 1e-9 { format!("{m} @{:.2}", it.scale) } else { m }
                            },
                            it.matches,
                            it.lifted,
                            it.inliers,
                            it.delta_m,
                            it.delta_deg,
                            it.time_ms,
                            split(&it.times),
                            c.x,
                            c.y,
                            c.z
                        );
                    }
                }
                match &r.outcome {
                    Ok(p) => {
                        results.push((q.name.clone(), *p));
                        format!("{}: localized, {} inliers, {:.0} ms", q.name, r.inliers, r.times.total_ms)
                    }
                    Err(why) => {
                        *failures.entry(format!("not localized ({})", why.to_string().split(" (").next().unwrap_or(""))).or_default() += 1;
                        format!("{}: not localized: {why}, {:.0} ms", q.name, r.times.total_ms)
                    }
                }
            }
            Err(e) => {
                *failures.entry("error".into()).or_default() += 1;
                format!("{}: error: {e}", q.name)
            }
        };
        prog.update(i + 1, &line);
    }
    renderloc::files::write_poses(&a.out, &results)?;

    let n = queries.len();
    println!("localized {}/{} queries; results in {}", results.len(), n, a.out.display());
    for (k, v) in &failures {
        println!("  {k}: {v}");
    }
    for name in &ds.without_prior {
        println!("  no prior: {name}");
    }
    if !times.is_empty() {
        let mut s = times.clone();
        s.sort_by(|x, y| x.total_cmp(y));
        let m = times.len() as f64;
        println!(
            "time per query: median {:.0} ms, max {:.0} ms; mean per stage: render {:.0}, extract {:.0}, match {:.0}, estimate {:.0} ms",
            s[s.len() / 2],
            s[s.len() - 1],
            stage.render_ms / m,
            stage.extract_ms / m,
            stage.match_ms / m,
            stage.estimate_ms / m
        );
    }
    if !ds.gt.is_empty() {
        let names: std::collections::HashSet<&str> = queries.iter().map(|q| q.name.as_str()).collect();
        let gt: Vec<_> = ds.gt.iter().filter(|(n, _)| names.contains(n.as_str())).cloned().collect();
        print!("{}", format_table(&evaluate(&results, &gt, &DEFAULT_THRESHOLDS), &DEFAULT_THRESHOLDS));
    }
    if let Some(v) = &a.viz {
        println!("pictures: {}", v.display());
    }
    Ok(())
}

/// query | render at the final (or best-guess) pose | 50 % blend, inliers drawn on the query.
#[cfg(feature = "learned")]
fn write_viz(map: &Map, dir: &Path, name: &str, cam: &renderloc::Camera, r: &renderloc::localize::LocalizeResult, rgb: &[u8]) -> Result<()> {
    let pose = match (&r.outcome, &r.best_guess) {
        (Ok(p), _) => *p,
        (Err(_), Some(p)) => *p,
        (Err(_), None) => r.prior,
    };
    let ren = map.render(cam, &pose, &renderloc::render::RenderRequest { color: true, depth: false, ..Default::default() })?;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut out = image::RgbImage::new((3 * w) as u32, h as u32);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let q = [rgb[i], rgb[i + 1], rgb[i + 2]];
            let c = [ren.color[i], ren.color[i + 1], ren.color[i + 2]];
            out.put_pixel(x as u32, y as u32, image::Rgb(q));
            out.put_pixel((w + x) as u32, y as u32, image::Rgb(c));
            let b = [((q[0] as u16 + c[0] as u16) / 2) as u8, ((q[1] as u16 + c[1] as u16) / 2) as u8, ((q[2] as u16 + c[2] as u16) / 2) as u8];
            out.put_pixel((2 * w + x) as u32, y as u32, image::Rgb(b));
        }
    }
    let mark = if r.outcome.is_ok() { [0, 255, 0] } else { [255, 0, 0] };
    for p in &r.inlier_points_px {
        let (cx, cy) = (p[0] as i64, p[1] as i64);
        for d in -2i64..=2 {
            for (x, y) in [(cx + d, cy), (cx, cy + d)] {
                if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                    out.put_pixel(x as u32, y as u32, image::Rgb(mark));
                }
            }
        }
    }
    let file = dir.join(format!("{}.png", name.replace('/', "_").rsplit_once('.').map(|x| x.0).unwrap_or(name)));
    out.save(&file).map_err(|e| Error::Image(format!("{}: {e}", file.display())))
}
