//! `renderloc height --map PATH --xy X Y`: height of the map surface under (x, y) (map CRS),
//! printed as one number, or an error when no surface lies under the point.

use renderloc::render::Map;
use renderloc::{Error, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Map: an .obj, .ply, .glb or .gltf file, a 3D Tiles tileset.json, or a folder of tiles.
    #[arg(long)]
    map: PathBuf,
    /// World (map CRS) x and y.
    #[arg(long, num_args = 2, value_names = ["X", "Y"], allow_hyphen_values = true)]
    xy: Vec<f64>,
    #[command(flatten)]
    map_args: super::map_args::MapArgs,
}

pub fn run(a: Args) -> Result<()> {
    if a.xy.len() != 2 {
        return Err(Error::invalid("--xy takes two numbers"));
    }
    let map = Map::load(&a.map, &a.map_args.options())?;
    match map.surface_height(a.xy[0], a.xy[1])? {
        Some(z) => {
            println!("{z:.4}");
            Ok(())
        }
        None => Err(Error::PriorOutsideMap(format!("no surface under ({}, {})", a.xy[0], a.xy[1]))),
    }
}
