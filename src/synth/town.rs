//! Assembles the town: layout → buildings → props → painted textures → DETAIL, DETAIL-night and
//! MAP meshes.

use super::buildings::{self, Building, LotParams};
use super::geom::{Builder, Owner, Tex};
use super::props::{self, Props};
use super::rng::{hash01, Rng};
use super::terrain::{self, Layout};
use super::textures::{self, AtlasSet};
use crate::mesh::{Mesh, TextureImage};

/// Town sizes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TownSize {
    /// ≈ 80 m square, coarse textures: for tests (seconds in debug builds).
    Tiny,
    /// ≈ 150 m square.
    Small,
    /// ≈ 300 m square.
    Full,
}

impl TownSize {
    /// From `"tiny" | "small" | "full"`.
    pub fn parse(s: &str) -> crate::Result<TownSize> {
        match s {
            "tiny" => Ok(TownSize::Tiny),
            "small" => Ok(TownSize::Small),
            "full" => Ok(TownSize::Full),
            _ => Err(crate::Error::invalid(format!(
                "town size {s:?}: expected tiny, small or full"
            ))),
        }
    }
    /// The name accepted by [`TownSize::parse`].
    pub fn name(&self) -> &'static str {
        match self {
            TownSize::Tiny => "tiny",
            TownSize::Small => "small",
            TownSize::Full => "full",
        }
    }
}

/// Generator parameters derived from the size.
#[derive(Clone, Debug)]
pub struct TownParams {
    pub size_m: f64,
    pub blocks_per_side: usize,
    pub park_prob: f64,
    pub lots: LotParams,
    /// DETAIL facade texel size (MAP: twice that).
    pub facade_texel_m: f64,
    pub ground_tiles: usize,
    pub ground_px: usize,
    pub apron_px: usize,
    pub terrain_cell_m: f64,
    pub atlas_px: usize,
    /// MAP vertex noise amplitude (uniform ±, per axis).
    pub map_noise_m: f64,
}

impl TownParams {
    /// Parameters of a size.
    pub fn of(size: TownSize) -> TownParams {
        match size {
            TownSize::Tiny => TownParams {
                size_m: 80.0,
                blocks_per_side: 2,
                park_prob: 0.0,
                lots: LotParams {
                    lot_w: (9.0, 16.0),
                    depth: (10.0, 13.0),
                    empty_prob: 0.05,
                },
                facade_texel_m: 0.14,
                ground_tiles: 1,
                ground_px: 512,
                apron_px: 64,
                terrain_cell_m: 4.0,
                atlas_px: 1024,
                map_noise_m: 0.03,
            },
            TownSize::Small => TownParams {
                size_m: 150.0,
                blocks_per_side: 3,
                park_prob: 0.0,
                lots: LotParams {
                    lot_w: (7.0, 15.0),
                    depth: (11.0, 16.0),
                    empty_prob: 0.1,
                },
                facade_texel_m: 0.06,
                ground_tiles: 3,
                ground_px: 1024,
                apron_px: 128,
                terrain_cell_m: 2.0,
                atlas_px: 2048,
                map_noise_m: 0.03,
            },
            TownSize::Full => TownParams {
                size_m: 300.0,
                blocks_per_side: 5,
                park_prob: 0.15,
                lots: LotParams {
                    // Wide lots keep the full town at 40–80 buildings.
                    lot_w: (18.0, 32.0),
                    depth: (12.0, 18.0),
                    empty_prob: 0.3,
                },
                facade_texel_m: 0.08,
                ground_tiles: 6,
                ground_px: 768,
                apron_px: 128,
                terrain_cell_m: 2.5,
                atlas_px: 2048,
                map_noise_m: 0.03,
            },
        }
    }
}

/// The generated town.
pub struct Town {
    pub params: TownParams,
    pub layout: Layout,
    pub buildings: Vec<Building>,
    pub props: Props,
    /// DETAIL mesh (day textures), its night twin (same geometry, night textures) and the
    /// owner of each DETAIL triangle.
    pub detail: Mesh,
    pub detail_night: Mesh,
    pub detail_owner: Vec<Owner>,
    /// MAP mesh (photogrammetry-like), local frame.
    pub map: Mesh,
}

fn tile_mesh(l: &Layout, b: &mut Builder, x0: f64, y0: f64, tile: f64, cell: f64, k: u16) {
    let n = (tile / cell).round().max(1.0) as usize;
    let v0 = b.pos.len() as u32;
    let t0 = b.uv.len() as u32;
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (
                x0 + tile * i as f64 / n as f64,
                y0 + tile * j as f64 / n as f64,
            );
            b.pos.push([x, y, l.height(x, y)]);
            b.uv.push([(i as f64 / n as f64) as f32, (j as f64 / n as f64) as f32]);
        }
    }
    let row = (n + 1) as u32;
    for j in 0..n as u32 {
        for i in 0..n as u32 {
            let a = j * row + i;
            let q = [a, a + 1, a + 1 + row, a + row];
            b.tri_idx(
                [v0 + q[0], v0 + q[1], v0 + q[2]],
                [t0 + q[0], t0 + q[1], t0 + q[2]],
                Tex::Ground(k),
                Owner::Ground,
            );
            b.tri_idx(
                [v0 + q[0], v0 + q[2], v0 + q[3]],
                [t0 + q[0], t0 + q[2], t0 + q[3]],
                Tex::Ground(k),
                Owner::Ground,
            );
        }
    }
}

/// A few centimetres of deterministic noise per vertex position (identical positions get
/// identical noise, so shared edges do not crack).
fn vertex_noise(p: [f64; 3], amp: f64, seed: u64) -> [f64; 3] {
    let q = |v: f64| (v * 1000.0).round() as i64;
    let (a, b, c) = (q(p[0]), q(p[1]), q(p[2]));
    let h = |k: u64| {
        let u = hash01(
            seed ^ k,
            a.wrapping_mul(31).wrapping_add(c),
            b.wrapping_mul(17).wrapping_sub(c),
        );
        let w = hash01(seed ^ (k + 99), b.wrapping_add(c.wrapping_mul(7)), a);
        (u + w - 1.0) * amp
    };
    [p[0] + h(1), p[1] + h(2), p[2] + h(3)]
}

/// Generates the town for `seed`.
pub fn generate(seed: u64, size: TownSize) -> crate::Result<Town> {
    let params = TownParams::of(size);
    let layout = Layout::new(
        seed,
        params.size_m,
        params.blocks_per_side,
        params.park_prob,
    );
    let buildings = buildings::plan(&layout, seed, &params.lots);
    let props = props::plan(&layout, &buildings, seed);

    // Ground tiles: the town square, and one ring of coarse tiles (fields) around it.
    let tile = params.size_m / params.ground_tiles as f64;
    let n = params.ground_tiles as i64;
    let mut ground_day: Vec<TextureImage> = Vec::new();
    let mut ground_night: Vec<TextureImage> = Vec::new();
    let mut gb = Builder::default();
    for j in -1..=n {
        for i in -1..=n {
            let x0 = -layout.half + i as f64 * tile;
            let y0 = -layout.half + j as f64 * tile;
            let inside = i >= 0 && j >= 0 && i < n && j < n;
            let px = if inside {
                params.ground_px
            } else {
                params.apron_px
            };
            let (d, nt) = terrain::paint_tile(&layout, x0, y0, tile, px, &props.lamps);
            let k = ground_day.len();
            ground_day.push(d.to_texture(&format!("ground{k}")));
            ground_night.push(nt.to_texture(&format!("ground{k}_night")));
            let cell = if inside {
                params.terrain_cell_m
            } else {
                tile / 4.0
            };
            tile_mesh(&layout, &mut gb, x0, y0, tile, cell, k as u16);
        }
    }

    // Facades and roofs.
    let mut rng = Rng::fork(seed, 5);
    let mut atlas_day = AtlasSet::new(params.atlas_px, 4);
    let mut atlas_night = AtlasSet::new(params.atlas_px, 4);
    let painted: Vec<_> = buildings
        .iter()
        .map(|b| {
            buildings::paint(
                &layout,
                b,
                &mut rng,
                params.facade_texel_m,
                &mut atlas_day,
                &mut atlas_night,
            )
        })
        .collect();
    let (props_day, props_night, swatches) = props::paint_atlas(seed);

    let mut detail = gb.clone();
    let mut map = gb;
    for (b, p) in buildings.iter().zip(&painted) {
        buildings::build(b, p, &atlas_day, &mut detail, false);
        buildings::build(b, p, &atlas_day, &mut map, true);
    }
    props::build(&props, &props_day, &swatches, &mut detail, false);
    props::build(&props, &props_day, &swatches, &mut map, true);
    for p in map.pos.iter_mut() {
        *p = vertex_noise(*p, params.map_noise_m, seed);
    }

    let n_ground = ground_day.len();
    let n_atlas = atlas_day.atlases.len();
    let mut tex_day = ground_day.clone();
    tex_day.extend(atlas_day.atlases.iter().cloned());
    tex_day.extend(props_day.atlases.iter().take(1).cloned());
    let mut tex_night = ground_night;
    tex_night.extend(atlas_night.atlases);
    tex_night.extend(props_night.atlases.into_iter().take(1));
    // MAP textures: half resolution, blurred, other white balance.
    let tex_map: Vec<TextureImage> = tex_day
        .iter()
        .enumerate()
        .map(|(i, t)| {
            textures::photogrammetry_look(&textures::canvas_of(t), 0.7)
                .to_texture(&format!("map{i}"))
        })
        .collect();
    let detail_owner = detail.tri_owner.clone();
    let detail_mesh = detail.to_mesh(tex_day, n_ground, n_atlas);
    let mut detail_night = detail_mesh.clone();
    detail_night.textures = tex_night;
    let map_mesh = map.to_mesh(tex_map, n_ground, n_atlas);
    detail_mesh.validate()?;
    map_mesh.validate()?;
    Ok(Town {
        params,
        layout,
        buildings,
        props,
        detail: detail_mesh,
        detail_night,
        detail_owner,
        map: map_mesh,
    })
}
