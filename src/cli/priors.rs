//! `renderloc priors`: sensor readings (GNSS, compass, pitch, roll) made into the prior poses
//! `localize --sensor-priors` starts from, written as a pose file to inspect or to pass as
//! `--priors`.

use super::localize::{checked_crs, sensor_poses, Configs};
use renderloc::render::Map;
use renderloc::{Error, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Map: a mesh file, a 3D Tiles tileset.json or a tile folder (with optional metadata.xml).
    #[arg(long)]
    map: PathBuf,
    /// Sensor priors, `name lat_deg lon_deg alt_m|- heading_deg pitch_deg roll_deg` (see
    /// `localize --sensor-priors`).
    #[arg(long)]
    sensor_priors: PathBuf,
    /// The map's CRS (`EPSG:code`, `ENU:lat,lon[,h]`, WKT, or `@FILE`); default: the map's own.
    #[arg(long)]
    crs: Option<String>,
    /// `phone`, `uav`, or `auto` (names starting with `uav`/`drone` use uav): the height rule.
    #[arg(long, default_value = "auto")]
    profile: String,
    /// Config file of `key = value` lines applied over the profile (`height`, `ground_radius_m`…).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Output pose file (`name qw qx qy qz tx ty tz`, world-to-camera, map CRS).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    map_args: super::map_args::MapArgs,
}

pub fn run(a: Args) -> Result<()> {
    let configs = Configs::load(&a.profile, a.config.as_deref())?;
    let sensors = renderloc::files::read_sensor_priors(&a.sensor_priors)?;
    let crs = checked_crs(a.crs.as_deref())?;
    let map = Map::load(&a.map, &a.map_args.options())?;
    let poses = sensor_poses(&sensors, crs.as_deref(), &map, &configs)?;
    if poses.is_empty() {
        return Err(Error::invalid(format!("no prior of {} could be placed on the map", a.sensor_priors.display())));
    }
    renderloc::files::write_poses(&a.out, &poses)?;
    eprintln!("{} of {} priors written to {}", poses.len(), sensors.len(), a.out.display());
    Ok(())
}
