//! `renderloc synth`: generate a synthetic cross-view town dataset (MAP mesh, queries, GT poses,
//! priors) into a directory.

use renderloc::synth::{generate_dataset, SynthOptions, TownSize};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Output directory (created if needed).
    #[arg(long)]
    out: PathBuf,
    /// Seed; the same seed gives the same files.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Town size: tiny (≈80 m, for tests), small (≈150 m) or full (≈300 m).
    #[arg(long, default_value = "small")]
    size: String,
    /// Number of queries (default: 4 tiny, 20 small, 80 full).
    #[arg(long)]
    queries: Option<usize>,
    /// Also write a vertex-coloured binary PLY of the MAP.
    #[arg(long)]
    ply: bool,
    /// Also write the georeferenced MAP (map_geo/, UTM-like coordinates, metadata.xml).
    #[arg(long)]
    georef: bool,
    /// Also write the DETAIL mesh the queries are rendered from (detail/).
    #[arg(long)]
    detail: bool,
}

pub fn run(a: Args) -> renderloc::Result<()> {
    let opts = SynthOptions {
        seed: a.seed,
        size: TownSize::parse(&a.size)?,
        queries: a.queries,
        ply: a.ply,
        georef: a.georef,
        detail: a.detail,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let s = generate_dataset(&a.out, &opts)?;
    println!(
        "synth: {} buildings, {} trees, DETAIL {} / MAP {} triangles, {} textures, {} queries",
        s.buildings, s.trees, s.detail_triangles, s.map_triangles, s.textures, s.queries
    );
    println!(
        "synth: town {:.1} s, view planning {:.1} s, query rendering {:.1} s, writing {:.1} s, total {:.1} s",
        s.town_ms / 1e3,
        s.plan_ms / 1e3,
        s.render_ms / 1e3,
        s.write_ms / 1e3,
        t.elapsed().as_secs_f64()
    );
    println!(
        "synth: dataset in {} (see README.md there)",
        a.out.display()
    );
    Ok(())
}
