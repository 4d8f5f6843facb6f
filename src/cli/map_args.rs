//! The map-loading flags `localize`, `bench localize`, `render` and `height` share.

use renderloc::mesh::LodSelection;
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
}

impl MapArgs {
    /// The map options these flags ask for.
    pub fn options(&self) -> MapOptions {
        let mut o = MapOptions { exit_solids: !self.keep_solid_walls, ..MapOptions::default() };
        o.load.lod = self.lod;
        o.load.max_texture_side_px = self.max_texture_side;
        o
    }
}
