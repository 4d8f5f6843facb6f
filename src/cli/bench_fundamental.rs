//! `renderloc bench fundamental`: seeded two-view problems (matched points with outliers, 1 px
//! noise); prints, per outlier ratio, the share of true inliers recovered, the share of returned
//! inliers that are outliers and the median time, for ours and for OpenCV's
//! `cv2.findFundamentalMat(USAC_MAGSAC)` run in the same invocation (the reference Python from
//! `RENDERLOC_PYTHON`, default `<crate>/.venv/bin/python`). Figures only; nothing is asserted.
//!
//! Timing runs in rounds (`--rounds`, default 3), ours on every problem then OpenCV on every
//! problem, so that a slow spell of a shared machine falls on both; each problem's time is its
//! median over the rounds. Both solvers are deterministic: the recovery figures are the first
//! round's (the others are checked to agree).

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};
use renderloc::estimate::sampler::SplitMix64;
use renderloc::estimate::{estimate_fundamental, RansacOptions};
use renderloc::{Error, Result};
use std::io::Write;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Problems per outlier ratio.
    #[arg(long, default_value_t = 30)]
    problems: usize,
    /// Correspondences per problem.
    #[arg(long, default_value_t = 1000)]
    n: usize,
    /// Outlier ratios to test.
    #[arg(long, value_delimiter = ',', default_values_t = vec![0.6, 0.85])]
    outliers: Vec<f64>,
    /// Pixel noise (standard deviation per coordinate).
    #[arg(long, default_value_t = 1.0)]
    noise_px: f64,
    /// Sampson-distance threshold in pixels (ours and OpenCV's).
    #[arg(long, default_value_t = 3.0)]
    threshold_px: f64,
    /// RANSAC confidence (ours and OpenCV's).
    #[arg(long, default_value_t = 0.999)]
    confidence: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Iteration cap (ours and OpenCV's maxIters).
    #[arg(long, default_value_t = 10000)]
    max_iterations: usize,
    /// Disable the SPRT early rejection.
    #[arg(long)]
    no_sprt: bool,
    /// Skip the OpenCV reference.
    #[arg(long)]
    no_opencv: bool,
    /// Also print one line per problem (recovered share, iterations, time).
    #[arg(long)]
    per_problem: bool,
    /// Timing rounds, alternating ours and OpenCV (each problem's time: its median over rounds).
    #[arg(long, default_value_t = 3)]
    rounds: usize,
}

struct Problem {
    x0: Vec<Vector2<f64>>,
    x1: Vec<Vector2<f64>>,
    inlier: Vec<bool>,
}

fn make_problem(rng: &mut SplitMix64, n: usize, outliers: f64, noise: f64) -> Problem {
    let (w, h) = (1024.0, 768.0);
    let f = 600.0 + 400.0 * rng.uniform();
    let k = Matrix3::new(f, 0.0, w / 2.0, 0.0, f, h / 2.0, 0.0, 0.0, 1.0);
    let project = |p: &Vector3<f64>| {
        let q = k * p;
        Vector2::new(q.x / q.z, q.y / q.z)
    };
    loop {
        let r = Rotation3::from_scaled_axis(
            Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.15,
        )
        .into_inner();
        let t = Vector3::new(rng.normal(), rng.normal() * 0.3, rng.normal() * 0.3).normalize()
            * (0.5 + 1.5 * rng.uniform());
        let mut x0 = Vec::with_capacity(n);
        let mut x1 = Vec::with_capacity(n);
        let mut tries = 0;
        while x0.len() < n && tries < 100 * n {
            tries += 1;
            let px = Vector2::new(rng.uniform() * w, rng.uniform() * h);
            let ray = Vector3::new((px.x - w / 2.0) / f, (px.y - h / 2.0) / f, 1.0);
            let p = ray * (4.0 + 40.0 * rng.uniform());
            let q = r * p + t;
            if q.z <= 0.5 {
                continue;
            }
            let px1 = project(&q);
            if !(px1.x >= 0.0 && px1.x < w && px1.y >= 0.0 && px1.y < h) {
                continue;
            }
            x0.push(px + Vector2::new(rng.normal(), rng.normal()) * noise);
            x1.push(px1 + Vector2::new(rng.normal(), rng.normal()) * noise);
        }
        if x0.len() < n {
            continue;
        }
        let m = (outliers * n as f64).round() as usize;
        let mut inlier = vec![true; n];
        // The first m of a random permutation become outliers (random pixel in image 1).
        let mut perm: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            perm.swap(i, rng.below(i + 1));
        }
        for &i in &perm[..m] {
            inlier[i] = false;
            x1[i] = Vector2::new(rng.uniform() * w, rng.uniform() * h);
        }
        return Problem { x0, x1, inlier };
    }
}

const OPENCV_SCRIPT: &str = r#"
import sys, time
import numpy as np
import cv2
cv2.setNumThreads(1)
th, conf, iters = float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
lines = open(sys.argv[1]).read().split("\n")
i, idx = 0, 0
while i < len(lines):
    head = lines[i].split(); i += 1
    if not head:
        continue
    n = int(head[1])
    d = np.array([list(map(float, l.split())) for l in lines[i:i + n]]); i += n
    p0 = np.ascontiguousarray(d[:, 0:2]); p1 = np.ascontiguousarray(d[:, 2:4])
    t0 = time.perf_counter()
    F, mask = cv2.findFundamentalMat(p0, p1, cv2.USAC_MAGSAC, th, conf, iters)
    dt = (time.perf_counter() - t0) * 1e3
    m = "".join("1" if v else "0" for v in (mask.ravel() if mask is not None else np.zeros(n)))
    print(idx, "%.6f" % dt, m)
    idx += 1
"#;

fn shares(mask: &[bool], truth: &[bool]) -> (f64, f64) {
    let true_in = truth.iter().filter(|&&b| b).count().max(1);
    let got_true = mask.iter().zip(truth).filter(|(&m, &t)| m && t).count();
    let got = mask.iter().filter(|&&b| b).count();
    let got_false = got - got_true;
    (
        got_true as f64 / true_in as f64,
        if got > 0 {
            got_false as f64 / got as f64
        } else {
            0.0
        },
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn python() -> std::path::PathBuf {
    std::env::var_os("RENDERLOC_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python")
        })
}

/// One round of a solver over the problems: per problem its (recovered, false) shares, its time
/// and (ours only) the RANSAC stats.
#[derive(Clone)]
struct Outcome {
    shares: Vec<(f64, f64)>,
    times: Vec<f64>,
    stats: Vec<Option<renderloc::estimate::RansacStats>>,
}

fn run_ours(problems: &[Problem], opts: &RansacOptions) -> Outcome {
    let mut o = Outcome {
        shares: Vec::new(),
        times: Vec::new(),
        stats: Vec::new(),
    };
    for p in problems {
        let t0 = Instant::now();
        let r = estimate_fundamental(&p.x0, &p.x1, opts);
        o.times.push(t0.elapsed().as_secs_f64() * 1e3);
        let (mask, st) = match r {
            Ok(r) => (r.inliers, Some(r.stats)),
            Err(_) => (vec![false; p.x0.len()], None),
        };
        o.shares.push(shares(&mask, &p.inlier));
        o.stats.push(st);
    }
    o
}

fn write_problems(path: &std::path::Path, problems: &[Problem]) -> Result<()> {
    let mut fo = std::io::BufWriter::new(std::fs::File::create(path).map_err(|e| Error::io(path, e))?);
    for p in problems {
        writeln!(fo, "P {}", p.x0.len()).map_err(|e| Error::io(path, e))?;
        for (u, v) in p.x0.iter().zip(&p.x1) {
            writeln!(fo, "{:.6} {:.6} {:.6} {:.6}", u.x, u.y, v.x, v.y)
                .map_err(|e| Error::io(path, e))?;
        }
    }
    fo.flush().map_err(|e| Error::io(path, e))
}

fn run_opencv(path: &std::path::Path, problems: &[Problem], a: &Args) -> Result<Outcome> {
    let py = python();
    let out = std::process::Command::new(&py)
        .arg("-c")
        .arg(OPENCV_SCRIPT)
        .arg(path)
        .arg(a.threshold_px.to_string())
        .arg(a.confidence.to_string())
        .arg(a.max_iterations.to_string())
        .output()
        .map_err(|e| Error::io(&py, e))?;
    if !out.status.success() {
        return Err(Error::Unsupported(format!(
            "OpenCV reference failed: {}",
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    let mut o = Outcome {
        shares: Vec::new(),
        times: Vec::new(),
        stats: Vec::new(),
    };
    for (line, p) in String::from_utf8_lossy(&out.stdout).lines().zip(problems) {
        let tok: Vec<&str> = line.split_whitespace().collect();
        if tok.len() != 3 {
            return Err(Error::parse(
                "<opencv output>",
                0,
                format!("unexpected line {line:?}"),
            ));
        }
        o.times.push(
            tok[1]
                .parse::<f64>()
                .map_err(|_| Error::parse("<opencv output>", 0, "bad time"))?,
        );
        let mask: Vec<bool> = tok[2].bytes().map(|b| b == b'1').collect();
        if mask.len() != p.x0.len() {
            return Err(Error::parse("<opencv output>", 0, "mask length"));
        }
        o.shares.push(shares(&mask, &p.inlier));
    }
    if o.times.len() != problems.len() {
        return Err(Error::parse(
            "<opencv output>",
            0,
            format!("{} results for {} problems", o.times.len(), problems.len()),
        ));
    }
    Ok(o)
}

/// Keeps the first round's outcome; a later round must find the same shares (both solvers are
/// seeded, so a difference is a bug, not noise).
fn check_same(first: &mut Option<Outcome>, o: &Outcome, who: &str) -> Result<()> {
    match first {
        None => {
            *first = Some(o.clone());
            Ok(())
        }
        Some(f) if f.shares == o.shares => Ok(()),
        Some(_) => Err(Error::Unsupported(format!(
            "{who}: the rounds disagree on the inliers (not deterministic)"
        ))),
    }
}

/// Each problem's median time over the rounds.
fn per_problem_median(rounds: &[Vec<f64>]) -> Vec<f64> {
    let n = rounds.first().map_or(0, |r| r.len());
    (0..n)
        .map(|i| median(rounds.iter().map(|r| r[i]).collect()))
        .collect()
}

pub fn run(a: Args) -> Result<()> {
    if a.problems == 0 || a.n < 8 {
        return Err(Error::invalid(
            "need at least one problem of 8 correspondences",
        ));
    }
    if a.rounds == 0 {
        return Err(Error::invalid("--rounds must be at least 1"));
    }
    let opts = RansacOptions {
        threshold_px: a.threshold_px,
        confidence: a.confidence,
        seed: a.seed,
        max_iterations: a.max_iterations,
        sprt: !a.no_sprt,
        ..Default::default()
    };
    opts.validate()?;
    println!("bench fundamental: {} problems x {} correspondences per outlier ratio, noise {} px, threshold {} px, confidence {}, {} timing round(s)", a.problems, a.n, a.noise_px, a.threshold_px, a.confidence, a.rounds);
    for &ratio in &a.outliers {
        if !(0.0..1.0).contains(&ratio) {
            return Err(Error::invalid(format!(
                "outlier ratio {ratio} must be in [0, 1)"
            )));
        }
        let mut rng = SplitMix64::new(
            a.seed
                .wrapping_mul(1_000_003)
                .wrapping_add((ratio * 1000.0) as u64),
        );
        let problems: Vec<Problem> = (0..a.problems)
            .map(|_| make_problem(&mut rng, a.n, ratio, a.noise_px))
            .collect();
        let (mut ours_rounds, mut cv_rounds) = (Vec::new(), Vec::new());
        let mut ours_first: Option<Outcome> = None;
        let mut cv_first: Option<Outcome> = None;
        let path = std::env::temp_dir().join(format!(
            "renderloc-bench-fundamental-{}.txt",
            std::process::id()
        ));
        if !a.no_opencv {
            write_problems(&path, &problems)?;
        }
        for _ in 0..a.rounds {
            let o = run_ours(&problems, &opts);
            check_same(&mut ours_first, &o, "ours")?;
            ours_rounds.push(o.times);
            if a.no_opencv {
                continue;
            }
            let c = run_opencv(&path, &problems, &a);
            let c = match c {
                Ok(c) => c,
                Err(e) => {
                    let _ = std::fs::remove_file(&path);
                    return Err(e);
                }
            };
            check_same(&mut cv_first, &c, "OpenCV")?;
            cv_rounds.push(c.times);
        }
        let _ = std::fs::remove_file(&path);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let ours_times = per_problem_median(&ours_rounds);
        let Some(ours) = ours_first else { continue };
        if a.per_problem {
            for (pi, ((s, f), st)) in ours.shares.iter().zip(&ours.stats).enumerate() {
                println!(
                    "  ours   #{pi:2} recovered {:6.2}% false {:5.2}% {:8.3} ms {:?}",
                    100.0 * s,
                    100.0 * f,
                    ours_times[pi],
                    st
                );
            }
        }
        let (rec, fal): (Vec<f64>, Vec<f64>) = ours.shares.iter().copied().unzip();
        let ours_ms = median(ours_times);
        println!(
            "outliers {:4.0}%  ours    recovered {:6.2}%  false {:5.2}%  median {:8.3} ms",
            ratio * 100.0,
            100.0 * mean(&rec),
            100.0 * mean(&fal),
            ours_ms
        );
        let Some(cv) = cv_first else { continue };
        let cv_times = per_problem_median(&cv_rounds);
        if a.per_problem {
            for (pi, (s, f)) in cv.shares.iter().enumerate() {
                println!(
                    "  opencv #{pi:2} recovered {:6.2}% false {:5.2}% {:8.3} ms",
                    100.0 * s,
                    100.0 * f,
                    cv_times[pi]
                );
            }
        }
        let (rec, fal): (Vec<f64>, Vec<f64>) = cv.shares.iter().copied().unzip();
        let cv_ms = median(cv_times);
        // The ratio of each round's medians, to show the spread the rounds absorb.
        let per_round: Vec<f64> = ours_rounds
            .iter()
            .zip(&cv_rounds)
            .map(|(o, c)| median(o.clone()) / median(c.clone()))
            .collect();
        let lo = per_round.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = per_round.iter().copied().fold(0.0, f64::max);
        println!(
            "outliers {:4.0}%  opencv  recovered {:6.2}%  false {:5.2}%  median {:8.3} ms   (USAC_MAGSAC)   time ratio ours/opencv {:.3} (rounds {:.3}–{:.3})",
            ratio * 100.0,
            100.0 * mean(&rec),
            100.0 * mean(&fal),
            cv_ms,
            ours_ms / cv_ms,
            lo,
            hi
        );
    }
    Ok(())
}
