//! The map-loading flags `localize`, `bench localize`, `render` and `height` share.

use renderloc::mesh::{LodSelection, Region, RegionCentre};
use renderloc::render::MapOptions;

#[derive(clap::Args)]
pub struct MapArgs {
    /// Renders from inside a closed solid of the map (a tree-crown blob) stop on its inside
    /// walls instead of passing out through them (`MapOptions::exit_solids` off).
    #[arg(long)]
    pub keep_solid_walls: bool,
    /// Level of detail of a ContextCapture LOD tile folder (`Tile_*_L<level>_<key>.obj`) or a 3D
    /// Tiles tileset (level = tree depth, root 1): `finest` (each branch's last node), `all`
    /// (every file) or a level number.
    #[arg(long, default_value = "finest")]
    pub lod: LodSelection,
    /// Halve textures whose longer side exceeds this (pixels) at load: less memory, blurrier
    /// close surfaces (`LoadOptions::max_texture_side_px`; 0 keeps them whole).
    #[arg(long, default_value_t = 0)]
    pub max_texture_side: u32,
    /// Load only the map within RADIUS metres (horizontally) of map x-y `X,Y,RADIUS`
    /// (`LoadOptions::region`): tileset tiles outside are not read, other triangles dropped.
    #[arg(long, value_name = "X,Y,RADIUS", value_parser = three_numbers, conflicts_with = "region_latlon", allow_hyphen_values = true)]
    pub region: Option<[f64; 3]>,
    /// As `--region`, centred at WGS84 `LAT,LON` through the map's georeference.
    #[arg(long, value_name = "LAT,LON,RADIUS", value_parser = three_numbers, allow_hyphen_values = true)]
    pub region_latlon: Option<[f64; 3]>,
}

fn three_numbers(s: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = s.split(',').map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number"))).collect::<Result<_, _>>()?;
    <[f64; 3]>::try_from(v).map_err(|v| format!("expected three comma-separated numbers, got {}", v.len()))
}

impl MapArgs {
    /// The map options these flags ask for.
    pub fn options(&self) -> MapOptions {
        let mut o = MapOptions { exit_solids: !self.keep_solid_walls, ..MapOptions::default() };
        o.load.lod = self.lod;
        o.load.max_texture_side_px = self.max_texture_side;
        o.load.region = match (self.region, self.region_latlon) {
            (Some([x, y, r]), _) => Some(Region { centre: RegionCentre::Map { x, y }, radius_m: r }),
            (None, Some([lat_deg, lon_deg, r])) => Some(Region { centre: RegionCentre::Geodetic { lat_deg, lon_deg }, radius_m: r }),
            (None, None) => None,
        };
        o
    }
}
