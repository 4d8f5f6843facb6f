//! `renderloc bench fundamental`: seeded two-view problems (matched points with outliers, 1 px
//! noise); prints, per outlier ratio, the share of true inliers recovered, the share of returned
//! inliers that are outliers and the median time, for ours and for OpenCV's
//! `cv2.findFundamentalMat(USAC_MAGSAC)` run in the same invocation (the reference Python from
//! `RENDERLOC_PYTHON`, default `<crate>/.venv/bin/python`). Figures only; nothing is asserted.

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

pub fn run(a: Args) -> Result<()> {
    if a.problems == 0 || a.n < 8 {
        return Err(Error::invalid(
            "need at least one problem of 8 correspondences",
        ));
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
    println!("bench fundamental: {} problems x {} correspondences per outlier ratio, noise {} px, threshold {} px, confidence {}", a.problems, a.n, a.noise_px, a.threshold_px, a.confidence);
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
        let (mut rec, mut fal, mut times) = (Vec::new(), Vec::new(), Vec::new());
        for (pi, p) in problems.iter().enumerate() {
            let t0 = Instant::now();
            let r = estimate_fundamental(&p.x0, &p.x1, &opts);
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            let (mask, st) = match r {
                Ok(r) => (r.inliers, Some(r.stats)),
                Err(_) => (vec![false; p.x0.len()], None),
            };
            let (s, f) = shares(&mask, &p.inlier);
            if a.per_problem {
                println!(
                    "  ours   #{pi:2} recovered {:6.2}% false {:5.2}% {:8.3} ms {:?}",
                    100.0 * s,
                    100.0 * f,
                    times[times.len() - 1],
                    st
                );
            }
            rec.push(s);
            fal.push(f);
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let ours_ms = median(times.clone());
        println!(
            "outliers {:4.0}%  ours    recovered {:6.2}%  false {:5.2}%  median {:8.3} ms",
            ratio * 100.0,
            100.0 * mean(&rec),
            100.0 * mean(&fal),
            median(times.clone())
        );
        if a.no_opencv {
            continue;
        }
        let path = std::env::temp_dir().join(format!(
            "renderloc-bench-fundamental-{}.txt",
            std::process::id()
        ));
        {
            let mut fo = std::fs::File::create(&path).map_err(|e| Error::io(&path, e))?;
            for p in &problems {
                writeln!(fo, "P {}", p.x0.len()).map_err(|e| Error::io(&path, e))?;
                for (u, v) in p.x0.iter().zip(&p.x1) {
                    writeln!(fo, "{:.6} {:.6} {:.6} {:.6}", u.x, u.y, v.x, v.y)
                        .map_err(|e| Error::io(&path, e))?;
                }
            }
        }
        let py = python();
        let out = std::process::Command::new(&py)
            .arg("-c")
            .arg(OPENCV_SCRIPT)
            .arg(&path)
            .arg(a.threshold_px.to_string())
            .arg(a.confidence.to_string())
            .arg(a.max_iterations.to_string())
            .output()
            .map_err(|e| Error::io(&py, e))?;
        let _ = std::fs::remove_file(&path);
        if !out.status.success() {
            return Err(Error::Unsupported(format!(
                "OpenCV reference failed: {}",
                String::from_utf8_lossy(&out.stderr)
            )));
        }
        let (mut rec, mut fal, mut times) = (Vec::new(), Vec::new(), Vec::new());
        for (line, p) in String::from_utf8_lossy(&out.stdout).lines().zip(&problems) {
            let tok: Vec<&str> = line.split_whitespace().collect();
            if tok.len() != 3 {
                return Err(Error::parse(
                    "<opencv output>",
                    0,
                    format!("unexpected line {line:?}"),
                ));
            }
            times.push(
                tok[1]
                    .parse::<f64>()
                    .map_err(|_| Error::parse("<opencv output>", 0, "bad time"))?,
            );
            let mask: Vec<bool> = tok[2].bytes().map(|b| b == b'1').collect();
            if mask.len() != p.x0.len() {
                return Err(Error::parse("<opencv output>", 0, "mask length"));
            }
            let (s, f) = shares(&mask, &p.inlier);
            if a.per_problem {
                println!(
                    "  opencv #{:2} recovered {:6.2}% false {:5.2}% {:8.3} ms",
                    rec.len(),
                    100.0 * s,
                    100.0 * f,
                    times[times.len() - 1]
                );
            }
            rec.push(s);
            fal.push(f);
        }
        let cv_ms = median(times);
        println!(
            "outliers {:4.0}%  opencv  recovered {:6.2}%  false {:5.2}%  median {:8.3} ms   (USAC_MAGSAC)   time ratio ours/opencv {:.3}",
            ratio * 100.0,
            100.0 * mean(&rec),
            100.0 * mean(&fal),
            cv_ms,
            ours_ms / cv_ms
        );
    }
    Ok(())
}
