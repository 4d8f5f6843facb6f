//! `renderloc bench pnp FILE`: PnP RANSAC on a problem file of `../shared/bench/pnp_problems.py gen`,
//! printing one JSON line per problem (`{"index", "ok", "q", "t", "inliers", "time_ms"}`, the format
//! `pnp_problems.py score|vs` reads). `time_ms` is the solve time only, single thread.
//! `--upright` solves with known gravity instead (the up2p LO-RANSAC), given the true up
//! direction from each problem's ground-truth rotation, as an IMU would give it.

use nalgebra::{Vector2, Vector3};
use renderloc::estimate::{estimate_absolute_pose, estimate_upright_pose, AbsolutePoseOptions, LossKind, UprightPoseOptions};
use renderloc::{Camera, Error, Result};
use std::io::Write;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Problem file written by `pnp_problems.py gen`.
    file: std::path::PathBuf,
    /// Inlier threshold in pixels.
    #[arg(long, default_value_t = 4.0)]
    threshold_px: f64,
    /// RANSAC seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Disable local optimisation.
    #[arg(long)]
    no_lo: bool,
    /// Disable the SPRT early rejection.
    #[arg(long)]
    no_sprt: bool,
    /// Minimum RANSAC iterations.
    #[arg(long)]
    min_iterations: Option<usize>,
    /// Multiplier on the adaptive iteration count.
    #[arg(long)]
    trials_mult: Option<f64>,
    /// Loss of the final refinement on the inliers: trivial, huber, cauchy, truncated.
    #[arg(long)]
    final_loss: Option<String>,
    /// Scale of that loss in pixels.
    #[arg(long)]
    final_scale_px: Option<f64>,
    /// Rounds of the maximum-likelihood (EM) polish after the final refinement (0: off).
    #[arg(long)]
    mixture_rounds: Option<usize>,
    /// Do not grow small inlier sets by the points a refit brings inside the threshold.
    #[arg(long)]
    no_grow: bool,
    /// Gravity known: the upright two-point solver with the world up of the problem's true
    /// rotation (`R·e_z`).
    #[arg(long)]
    upright: bool,
}

struct Problem {
    camera: Camera,
    /// World +Z in camera coordinates under the ground truth.
    up: Vector3<f64>,
    x2: Vec<Vector2<f64>>,
    x3: Vec<Vector3<f64>>,
}

fn parse(path: &std::path::Path) -> Result<Vec<Problem>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines().enumerate();
    let mut out = Vec::new();
    let num = |s: &str, ln: usize| -> Result<f64> {
        s.parse::<f64>()
            .map_err(|_| Error::parse(path, ln + 1, format!("bad number {s:?}")))
    };
    while let Some((ln, line)) = lines.next() {
        let tok: Vec<&str> = line.split_whitespace().collect();
        if tok.is_empty() {
            continue;
        }
        if tok[0] != "P" || tok.len() != 15 {
            return Err(Error::parse(
                path,
                ln + 1,
                "expected a problem header `P n fx fy cx cy w h qw qx qy qz tx ty tz`",
            ));
        }
        let n: usize = tok[1]
            .parse()
            .map_err(|_| Error::parse(path, ln + 1, "bad point count"))?;
        let v: Vec<f64> = tok[2..8]
            .iter()
            .map(|s| num(s, ln))
            .collect::<Result<_>>()?;
        let camera = Camera::pinhole(v[4] as u32, v[5] as u32, v[0], v[1], v[2], v[3])
            .map_err(|e| Error::parse(path, ln + 1, e.to_string()))?;
        let q: Vec<f64> = tok[8..12].iter().map(|s| num(s, ln)).collect::<Result<_>>()?;
        let quat = nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]);
        if !(quat.norm() > 1e-12) {
            return Err(Error::parse(path, ln + 1, "zero ground-truth quaternion"));
        }
        let up = nalgebra::UnitQuaternion::from_quaternion(quat) * Vector3::z();
        let mut x2 = Vec::with_capacity(n);
        let mut x3 = Vec::with_capacity(n);
        for _ in 0..n {
            let Some((pl, pline)) = lines.next() else {
                return Err(Error::parse(path, ln + 1, "file ends inside a problem"));
            };
            let p: Vec<f64> = pline
                .split_whitespace()
                .map(|s| num(s, pl))
                .collect::<Result<_>>()?;
            if p.len() != 5 {
                return Err(Error::parse(path, pl + 1, "expected `u v X Y Z`"));
            }
            x2.push(Vector2::new(p[0], p[1]));
            x3.push(Vector3::new(p[2], p[3], p[4]));
        }
        out.push(Problem { camera, up, x2, x3 });
    }
    Ok(out)
}

pub fn run(a: Args) -> Result<()> {
    let problems = parse(&a.file)?;
    let mut opts = AbsolutePoseOptions::default();
    opts.ransac.threshold_px = a.threshold_px;
    opts.ransac.seed = a.seed;
    opts.ransac.lo = !a.no_lo;
    opts.ransac.sprt = !a.no_sprt;
    if let Some(m) = a.min_iterations {
        opts.ransac.min_iterations = m;
    }
    if let Some(m) = a.trials_mult {
        opts.ransac.trials_mult = m;
    }
    if let Some(l) = &a.final_loss {
        opts.refine.loss = match l.as_str() {
            "trivial" => LossKind::Trivial,
            "huber" => LossKind::Huber,
            "cauchy" => LossKind::Cauchy,
            "truncated" => LossKind::Truncated,
            _ => return Err(Error::invalid(format!("unknown loss {l:?}"))),
        };
    }
    if let Some(s) = a.final_scale_px {
        opts.refine.loss_scale_px = s;
    }
    if let Some(m) = a.mixture_rounds {
        opts.mixture_rounds = m;
    }
    opts.grow_inliers = !a.no_grow;
    opts.validate()?;
    let upright = UprightPoseOptions {
        ransac: opts.ransac.clone(),
        lo_iterations: opts.lo_iterations,
        refine: opts.refine.clone(),
        final_refine: opts.final_refine,
        mixture_rounds: opts.mixture_rounds,
        grow_inliers: opts.grow_inliers,
    };
    upright.validate()?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let f = |v: f64| {
        if v.is_finite() {
            format!("{v:.17e}")
        } else {
            "null".into()
        }
    };
    for (i, p) in problems.iter().enumerate() {
        let t0 = Instant::now();
        let r = if a.upright {
            estimate_upright_pose(&p.x2, &p.x3, &p.up, &p.camera, &upright)
        } else {
            estimate_absolute_pose(&p.x2, &p.x3, &p.camera, &opts)
        };
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let line = match r {
            Ok(r) => {
                let q = r.pose.wxyz();
                format!(
                    "{{\"index\": {i}, \"ok\": true, \"q\": [{}, {}, {}, {}], \"t\": [{}, {}, {}], \"inliers\": {}, \"time_ms\": {ms:.6}, \"iterations\": {}, \"refinements\": {}}}",
                    f(q[0]), f(q[1]), f(q[2]), f(q[3]), f(r.pose.t.x), f(r.pose.t.y), f(r.pose.t.z), r.num_inliers, r.stats.iterations, r.stats.refinements
                )
            }
            Err(e) => format!(
                "{{\"index\": {i}, \"ok\": false, \"time_ms\": {ms:.6}, \"error\": {:?}}}",
                e.to_string()
            ),
        };
        writeln!(out, "{line}").map_err(|e| Error::io("<stdout>", e))?;
    }
    Ok(())
}
