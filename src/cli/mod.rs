//! Command-line dispatch. Every subcommand is a module with `Args` (clap) and `run`.

use clap::{Parser, Subcommand};

mod bench_fundamental;
mod bench_localize;
mod bench_match;
mod bench_pnp;
mod bench_render;
mod bench_soak;
mod eval;
mod height;
mod localize;
mod map_args;
mod match_cmd;
mod priors;
mod render;
mod synth;

#[derive(Parser)]
#[command(name = "renderloc", version, about = "Localize photos against a textured 3D mesh by render-and-compare")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Localize query photos against a map from noisy priors.
    Localize(localize::Args),
    /// Recall table of results against ground-truth poses.
    Eval(eval::Args),
    /// Render colour and depth of a map at a pose.
    Render(render::Args),
    /// Height of the map surface under (x, y).
    Height(height::Args),
    /// Prior poses from sensor readings (GNSS, compass, pitch, roll) on a map.
    Priors(priors::Args),
    /// Match two images with learned features.
    Match(match_cmd::Args),
    /// Generate a synthetic cross-view town dataset.
    Synth(synth::Args),
    /// Benchmarks (print figures; never assert times).
    #[command(subcommand)]
    Bench(BenchCmd),
}

#[derive(Subcommand)]
enum BenchCmd {
    /// PnP RANSAC on a problem file of ../shared/bench/pnp_problems.py (JSON lines out).
    Pnp(bench_pnp::Args),
    /// Fundamental-matrix RANSAC against OpenCV's USAC_MAGSAC.
    Fundamental(bench_fundamental::Args),
    /// Renderer throughput against raw Embree rays.
    Render(bench_render::Args),
    /// Matching quality and speed.
    Match(bench_match::Args),
    /// Localization stage breakdown.
    Localize(bench_localize::Args),
    /// Many localizations in one process through the C ABI: memory, descriptors, map integrity.
    Soak(bench_soak::Args),
}

pub fn main() -> i32 {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Localize(a) => localize::run(a),
        Cmd::Eval(a) => eval::run(a),
        Cmd::Render(a) => render::run(a),
        Cmd::Height(a) => height::run(a),
        Cmd::Priors(a) => priors::run(a),
        Cmd::Match(a) => match_cmd::run(a),
        Cmd::Synth(a) => synth::run(a),
        Cmd::Bench(b) => match b {
            BenchCmd::Pnp(a) => bench_pnp::run(a),
            BenchCmd::Fundamental(a) => bench_fundamental::run(a),
            BenchCmd::Render(a) => bench_render::run(a),
            BenchCmd::Match(a) => bench_match::run(a),
            BenchCmd::Localize(a) => bench_localize::run(a),
            BenchCmd::Soak(a) => bench_soak::run(a),
        },
    };
    match r {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("renderloc: error: {e}");
            1
        }
    }
}
