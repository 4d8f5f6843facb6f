//! `renderloc eval`: the recall table of a results file against ground truth.

use renderloc::eval::{evaluate, format_table, Threshold, DEFAULT_THRESHOLDS};
use renderloc::{Error, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Results, `name qw qx qy qz tx ty tz`.
    #[arg(long)]
    results: PathBuf,
    /// Ground truth in the same format; every GT query missing from the results is a failure.
    #[arg(long)]
    gt: PathBuf,
    /// Thresholds as `m,deg` pairs, e.g. `--thresholds 0.25,2 0.5,5 1,10` (the default).
    #[arg(long, num_args = 1..)]
    thresholds: Vec<String>,
}

/// Parses `m,deg`.
pub fn parse_threshold(s: &str) -> Result<Threshold> {
    let (m, d) = s.split_once(',').ok_or_else(|| Error::invalid(format!("threshold {s:?}: expected `m,deg`")))?;
    let meters: f64 = m.trim().parse().map_err(|_| Error::invalid(format!("threshold {s:?}: bad metres")))?;
    let degrees: f64 = d.trim().parse().map_err(|_| Error::invalid(format!("threshold {s:?}: bad degrees")))?;
    if !(meters > 0.0 && degrees > 0.0 && meters.is_finite() && degrees.is_finite()) {
        return Err(Error::invalid(format!("threshold {s:?} must be positive")));
    }
    Ok(Threshold { meters, degrees })
}

pub fn run(a: Args) -> Result<()> {
    let th: Vec<Threshold> = if a.thresholds.is_empty() {
        DEFAULT_THRESHOLDS.to_vec()
    } else {
        a.thresholds.iter().map(|s| parse_threshold(s)).collect::<Result<_>>()?
    };
    let res = renderloc::files::read_poses(&a.results)?;
    let gt = renderloc::files::read_poses(&a.gt)?;
    print!("{}", format_table(&evaluate(&res, &gt, &th), &th));
    Ok(())
}
