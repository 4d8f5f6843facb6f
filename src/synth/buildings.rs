//! Buildings: lots in the blocks, footprints (rectangles and L-shapes), heights 6–60 m, flat and
//! gable roofs; their painted walls and roofs go into the atlases, their geometry into a
//! [`Builder`] (DETAIL: plain quads; MAP: subdivided so vertex noise bends them).

use super::facade::{self, Style};
use super::geom::{Builder, Owner, Tex};
use super::rng::Rng;
use super::terrain::{BlockKind, Layout};
use super::textures::{AtlasSet, Region};

/// Roof shapes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Roof {
    Flat,
    /// Gable roof with the ridge along x (`along_x`) or y at height `ridge_z`.
    Gable {
        along_x: bool,
        ridge_z: f64,
    },
}

/// One building of the town.
#[derive(Clone, Debug)]
pub struct Building {
    pub id: u32,
    /// Footprint, counter-clockwise seen from above.
    pub outline: Vec<[f64; 2]>,
    /// Axis-aligned rectangles `[x0, y0, x1, y1]` whose union is the footprint.
    pub parts: Vec<[f64; 4]>,
    /// Bottom of the walls (a little below the lowest terrain point) and top of the walls.
    pub base_z: f64,
    pub eave_z: f64,
    pub roof: Roof,
    pub style: Style,
}

impl Building {
    /// Bounding rectangle `[x0, y0, x1, y1]`.
    pub fn bbox(&self) -> [f64; 4] {
        let mut b = [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ];
        for p in &self.outline {
            b[0] = b[0].min(p[0]);
            b[1] = b[1].min(p[1]);
            b[2] = b[2].max(p[0]);
            b[3] = b[3].max(p[1]);
        }
        b
    }

    /// Whether (x, y) is inside the footprint grown by `margin`.
    pub fn contains(&self, x: f64, y: f64, margin: f64) -> bool {
        self.parts.iter().any(|r| {
            x >= r[0] - margin && x <= r[2] + margin && y >= r[1] - margin && y <= r[3] + margin
        })
    }

    /// Highest point of the building.
    pub fn top_z(&self) -> f64 {
        match self.roof {
            Roof::Flat => self.eave_z,
            Roof::Gable { ridge_z, .. } => ridge_z,
        }
    }
}

/// Lot sizes per town size.
#[derive(Clone, Copy, Debug)]
pub struct LotParams {
    pub lot_w: (f64, f64),
    pub depth: (f64, f64),
    pub empty_prob: f64,
}

/// Splits `[a, b]` into pieces with widths drawn from `w`.
fn split(rng: &mut Rng, a: f64, b: f64, w: (f64, f64)) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let mut x = a;
    while b - x > w.0 * 0.6 {
        let mut step = rng.range(w.0, w.1);
        if b - (x + step) < w.0 * 0.6 {
            step = b - x;
        }
        out.push((x, x + step));
        x += step;
    }
    out
}

/// Lots `[x0, y0, x1, y1]` of a block, each with the side facing its street (0 S, 1 E, 2 N, 3 W).
fn lots(rng: &mut Rng, b: &super::terrain::Block, p: &LotParams) -> Vec<([f64; 4], usize)> {
    let (w, h) = (b.x1 - b.x0, b.y1 - b.y0);
    let d = rng.range(p.depth.0, p.depth.1);
    let mut out = Vec::new();
    if w.min(h) < 2.0 * d + 8.0 {
        // Two rows back to back along the longer side.
        if w >= h {
            let ym = b.y0 + h * 0.5;
            for (a, c) in split(rng, b.x0, b.x1, p.lot_w) {
                out.push(([a, b.y0, c, ym], 0));
            }
            for (a, c) in split(rng, b.x0, b.x1, p.lot_w) {
                out.push(([a, ym, c, b.y1], 2));
            }
        } else {
            let xm = b.x0 + w * 0.5;
            for (a, c) in split(rng, b.y0, b.y1, p.lot_w) {
                out.push(([b.x0, a, xm, c], 3));
            }
            for (a, c) in split(rng, b.y0, b.y1, p.lot_w) {
                out.push(([xm, a, b.x1, c], 1));
            }
        }
    } else {
        // A ring of lots around a courtyard.
        for (a, c) in split(rng, b.x0, b.x1, p.lot_w) {
            out.push(([a, b.y0, c, b.y0 + d], 0));
        }
        for (a, c) in split(rng, b.x0, b.x1, p.lot_w) {
            out.push(([a, b.y1 - d, c, b.y1], 2));
        }
        for (a, c) in split(rng, b.y0 + d, b.y1 - d, p.lot_w) {
            out.push(([b.x0, a, b.x0 + d, c], 3));
        }
        for (a, c) in split(rng, b.y0 + d, b.y1 - d, p.lot_w) {
            out.push(([b.x1 - d, a, b.x1, c], 1));
        }
    }
    out
}

/// Plans all buildings of the town.
pub fn plan(layout: &Layout, seed: u64, p: &LotParams) -> Vec<Building> {
    let mut rng = Rng::fork(seed, 2);
    let mut out: Vec<Building> = Vec::new();
    for b in layout
        .blocks
        .iter()
        .filter(|b| b.kind == BlockKind::Buildings)
    {
        for (lot, street) in lots(&mut rng, b, p) {
            if rng.chance(p.empty_prob) {
                continue;
            }
            // Gaps between neighbours (no coplanar walls), a setback from the street.
            let mut r = [lot[0] + 0.25, lot[1] + 0.25, lot[2] - 0.25, lot[3] - 0.25];
            let setback = if rng.chance(0.6) {
                0.0
            } else {
                rng.range(0.5, 2.0)
            };
            match street {
                0 => r[1] += setback,
                1 => r[2] -= setback,
                2 => r[3] -= setback,
                _ => r[0] += setback,
            }
            if rng.chance(0.4) {
                // Shallower than the lot: the back is yard.
                let cut = rng.range(0.0, 0.3);
                match street {
                    0 => r[3] -= (r[3] - r[1]) * cut,
                    1 => r[0] += (r[2] - r[0]) * cut,
                    2 => r[1] += (r[3] - r[1]) * cut,
                    _ => r[2] -= (r[2] - r[0]) * cut,
                }
            }
            let (w, h) = (r[2] - r[0], r[3] - r[1]);
            if w < 5.0 || h < 5.0 {
                continue;
            }
            // L-shape: cut away one back corner.
            let (outline, parts) = if w > 10.0 && h > 10.0 && rng.chance(0.3) {
                let cw = w * rng.range(0.35, 0.6);
                let ch = h * rng.range(0.35, 0.6);
                // Back corners relative to the street side.
                let corner = match street {
                    0 => *rng.pick(&[2usize, 3]),
                    1 => *rng.pick(&[0usize, 3]),
                    2 => *rng.pick(&[0usize, 1]),
                    _ => *rng.pick(&[1usize, 2]),
                };
                l_shape(r, corner, cw, ch)
            } else {
                (
                    vec![[r[0], r[1]], [r[2], r[1]], [r[2], r[3]], [r[0], r[3]]],
                    vec![r],
                )
            };
            let cx = (r[0] + r[2]) * 0.5;
            let cy = (r[1] + r[3]) * 0.5;
            let rc = (cx * cx + cy * cy).sqrt() / layout.half;
            let tower = rng.chance(0.05 + 0.2 * (1.0 - rc).max(0.0));
            let floors = if tower { rng.int(8, 17) } else { rng.int(2, 6) };
            let mut zmin = f64::INFINITY;
            let bb = [r[0], r[1], r[2], r[3]];
            for i in 0..=4 {
                for j in 0..=4 {
                    let x = bb[0] + (bb[2] - bb[0]) * i as f64 / 4.0;
                    let y = bb[1] + (bb[3] - bb[1]) * j as f64 / 4.0;
                    zmin = zmin.min(layout.height(x, y));
                }
            }
            let base_z = zmin - 0.3;
            let mut style = Style::random(&mut rng, floors as f64 * 3.2);
            let height =
                (style.ground_h_m + (floors - 1) as f64 * style.floor_h_m).clamp(6.0, 60.0);
            if height < style.ground_h_m + style.floor_h_m {
                style.ground_h_m = height * 0.5;
            }
            let eave_z = base_z + height;
            let roof = if parts.len() == 1 && height < 22.0 && rng.chance(0.55) {
                let along_x = w >= h;
                let half_short = 0.5 * w.min(h);
                let pitch = rng.range(25.0f64, 40.0).to_radians();
                Roof::Gable {
                    along_x,
                    ridge_z: eave_z + (half_short * pitch.tan()).min(5.0),
                }
            } else {
                Roof::Flat
            };
            out.push(Building {
                id: out.len() as u32,
                outline,
                parts,
                base_z,
                eave_z,
                roof,
                style,
            });
        }
    }
    out
}

/// L-shaped outline (CCW) and its two rectangles: rectangle `r` minus the `cw × ch` corner
/// `corner` (0 SW, 1 SE, 2 NE, 3 NW).
fn l_shape(r: [f64; 4], corner: usize, cw: f64, ch: f64) -> (Vec<[f64; 2]>, Vec<[f64; 4]>) {
    let [x0, y0, x1, y1] = r;
    match corner {
        0 => (
            vec![
                [x0 + cw, y0],
                [x1, y0],
                [x1, y1],
                [x0, y1],
                [x0, y0 + ch],
                [x0 + cw, y0 + ch],
            ],
            vec![[x0 + cw, y0, x1, y0 + ch], [x0, y0 + ch, x1, y1]],
        ),
        1 => (
            vec![
                [x0, y0],
                [x1 - cw, y0],
                [x1 - cw, y0 + ch],
                [x1, y0 + ch],
                [x1, y1],
                [x0, y1],
            ],
            vec![[x0, y0, x1 - cw, y0 + ch], [x0, y0 + ch, x1, y1]],
        ),
        2 => (
            vec![
                [x0, y0],
                [x1, y0],
                [x1, y1 - ch],
                [x1 - cw, y1 - ch],
                [x1 - cw, y1],
                [x0, y1],
            ],
            vec![[x0, y0, x1, y1 - ch], [x0, y1 - ch, x1 - cw, y1]],
        ),
        _ => (
            vec![
                [x0, y0],
                [x1, y0],
                [x1, y1],
                [x0 + cw, y1],
                [x0 + cw, y1 - ch],
                [x0, y1 - ch],
            ],
            vec![[x0, y0, x1, y1 - ch], [x0 + cw, y1 - ch, x1, y1]],
        ),
    }
}

/// Texture regions of one building (walls in outline order, then roof surfaces).
#[derive(Clone, Debug)]
pub struct Painted {
    pub walls: Vec<Region>,
    /// Flat roof: one region over the bounding box. Gable: the two slopes (low-y/low-x first).
    pub roofs: Vec<Region>,
}

/// Gable height of wall `i` (edge from outline[i] to outline[i+1]); 0 when none.
fn gable_of(b: &Building, a: [f64; 2], c: [f64; 2]) -> f64 {
    match b.roof {
        Roof::Flat => 0.0,
        Roof::Gable { along_x, ridge_z } => {
            let edge_along_x = (c[1] - a[1]).abs() < 1e-9;
            if edge_along_x != along_x {
                ridge_z - b.eave_z
            } else {
                0.0
            }
        }
    }
}

/// Whether a wall faces a street (its outward side is near a road).
fn faces_street(layout: &Layout, a: [f64; 2], c: [f64; 2]) -> bool {
    let (dx, dy) = (c[0] - a[0], c[1] - a[1]);
    let len = (dx * dx + dy * dy).sqrt().max(1e-9);
    let (nx, ny) = (dy / len, -dx / len);
    let (mx, my) = ((a[0] + c[0]) * 0.5, (a[1] + c[1]) * 0.5);
    (1..=5).any(|k| {
        let d = k as f64 * 2.5;
        matches!(
            layout.ground(mx + nx * d, my + ny * d),
            super::terrain::Ground::Sidewalk
                | super::terrain::Ground::Road
                | super::terrain::Ground::Plaza
        )
    })
}

/// Paints the walls and roofs of `b` into the day and night atlases (same packing in both).
pub fn paint(
    layout: &Layout,
    b: &Building,
    rng: &mut Rng,
    texel_m: f64,
    day: &mut AtlasSet,
    night: &mut AtlasSet,
) -> Painted {
    let n = b.outline.len();
    let mut walls = Vec::with_capacity(n);
    for i in 0..n {
        let (a, c) = (b.outline[i], b.outline[(i + 1) % n]);
        let len = ((c[0] - a[0]).powi(2) + (c[1] - a[1]).powi(2)).sqrt();
        let street = faces_street(layout, a, c);
        let p = facade::paint_wall(
            rng,
            &b.style,
            len,
            b.eave_z - b.base_z,
            gable_of(b, a, c),
            street,
            texel_m,
        );
        let r = day.add(&p.day);
        let r2 = night.add(&p.night);
        debug_assert_eq!(r, r2);
        walls.push(r);
    }
    let roof_texel = texel_m * 1.5;
    let bb = b.bbox();
    let mut roofs = Vec::new();
    match b.roof {
        Roof::Flat => {
            let p =
                facade::paint_flat_roof(rng, &b.style, bb[2] - bb[0], bb[3] - bb[1], roof_texel);
            roofs.push(day.add(&p.day));
            night.add(&p.night);
        }
        Roof::Gable { along_x, ridge_z } => {
            let (len, half) = if along_x {
                (bb[2] - bb[0], (bb[3] - bb[1]) * 0.5)
            } else {
                (bb[3] - bb[1], (bb[2] - bb[0]) * 0.5)
            };
            let slope = ((half + 0.3).powi(2) + (ridge_z - b.eave_z).powi(2)).sqrt();
            for _ in 0..2 {
                let p = facade::paint_slope(rng, &b.style, len + 0.6, slope, roof_texel);
                roofs.push(day.add(&p.day));
                night.add(&p.night);
            }
        }
    }
    Painted { walls, roofs }
}

/// Adds the geometry of `b`. `map`: subdivide walls and roofs (for photogrammetry-like noise).
pub fn build(b: &Building, painted: &Painted, atlas: &AtlasSet, out: &mut Builder, map: bool) {
    let owner = Owner::Building(b.id);
    let n = b.outline.len();
    let h = b.eave_z - b.base_z;
    let cell = 2.0;
    for i in 0..n {
        let (a, c) = (b.outline[i], b.outline[(i + 1) % n]);
        let r = &painted.walls[i];
        let tex = Tex::Atlas(r.atlas as u16);
        let g = gable_of(b, a, c);
        let te = h / (h + g);
        let p = [
            [a[0], a[1], b.base_z],
            [c[0], c[1], b.base_z],
            [c[0], c[1], b.eave_z],
            [a[0], a[1], b.eave_z],
        ];
        let uv = [
            atlas.uv(r, 0.0, 0.0),
            atlas.uv(r, 1.0, 0.0),
            atlas.uv(r, 1.0, te),
            atlas.uv(r, 0.0, te),
        ];
        if map {
            let len = ((c[0] - a[0]).powi(2) + (c[1] - a[1]).powi(2)).sqrt();
            out.grid_quad(
                p,
                uv,
                (len / cell).ceil() as usize,
                (h / cell).ceil() as usize,
                tex,
                owner,
            );
        } else {
            out.quad(p, uv, tex, owner);
        }
        if g > 0.0 {
            let m = [(a[0] + c[0]) * 0.5, (a[1] + c[1]) * 0.5, b.eave_z + g];
            out.tri(
                [p[3], p[2], m],
                [uv[3], uv[2], atlas.uv(r, 0.5, 1.0)],
                tex,
                owner,
            );
        }
    }
    let bb = b.bbox();
    match b.roof {
        Roof::Flat => {
            let r = &painted.roofs[0];
            let tex = Tex::Atlas(r.atlas as u16);
            for part in &b.parts {
                let s = |x: f64| (x - bb[0]) / (bb[2] - bb[0]);
                let t = |y: f64| (y - bb[1]) / (bb[3] - bb[1]);
                let z = b.eave_z;
                let p = [
                    [part[0], part[1], z],
                    [part[2], part[1], z],
                    [part[2], part[3], z],
                    [part[0], part[3], z],
                ];
                let uv = [
                    atlas.uv(r, s(part[0]), t(part[1])),
                    atlas.uv(r, s(part[2]), t(part[1])),
                    atlas.uv(r, s(part[2]), t(part[3])),
                    atlas.uv(r, s(part[0]), t(part[3])),
                ];
                if map {
                    out.grid_quad(
                        p,
                        uv,
                        ((part[2] - part[0]) / cell).ceil() as usize,
                        ((part[3] - part[1]) / cell).ceil() as usize,
                        tex,
                        owner,
                    );
                } else {
                    out.quad(p, uv, tex, owner);
                }
            }
        }
        Roof::Gable { along_x, ridge_z } => {
            let o = 0.3;
            let rise = ridge_z - b.eave_z;
            let half = if along_x {
                (bb[3] - bb[1]) * 0.5
            } else {
                (bb[2] - bb[0]) * 0.5
            };
            let drop = o * rise / half;
            let ze = b.eave_z - drop;
            let (x0, y0, x1, y1) = (bb[0] - o, bb[1] - o, bb[2] + o, bb[3] + o);
            // Slopes as CCW quads seen from above-outside: bottom edge (eave) first.
            let slopes = if along_x {
                let ym = (bb[1] + bb[3]) * 0.5;
                [
                    [
                        [x0, y0, ze],
                        [x1, y0, ze],
                        [x1, ym, ridge_z],
                        [x0, ym, ridge_z],
                    ],
                    [
                        [x1, y1, ze],
                        [x0, y1, ze],
                        [x0, ym, ridge_z],
                        [x1, ym, ridge_z],
                    ],
                ]
            } else {
                let xm = (bb[0] + bb[2]) * 0.5;
                [
                    [
                        [x0, y1, ze],
                        [x0, y0, ze],
                        [xm, y0, ridge_z],
                        [xm, y1, ridge_z],
                    ],
                    [
                        [x1, y0, ze],
                        [x1, y1, ze],
                        [xm, y1, ridge_z],
                        [xm, y0, ridge_z],
                    ],
                ]
            };
            for (k, p) in slopes.iter().enumerate() {
                let r = &painted.roofs[k];
                let tex = Tex::Atlas(r.atlas as u16);
                let uv = [
                    atlas.uv(r, 0.0, 0.0),
                    atlas.uv(r, 1.0, 0.0),
                    atlas.uv(r, 1.0, 1.0),
                    atlas.uv(r, 0.0, 1.0),
                ];
                if map {
                    let len = if along_x { x1 - x0 } else { y1 - y0 };
                    out.grid_quad(*p, uv, (len / cell).ceil() as usize, 3, tex, owner);
                } else {
                    out.quad(*p, uv, tex, owner);
                }
            }
        }
    }
}
