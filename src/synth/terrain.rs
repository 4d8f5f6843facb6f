//! Town layout (road grid, blocks, plaza, parks), the terrain height field and the ground
//! mesh with its painted texture tiles (asphalt, lane markings, crossings, pavers, grass).

use super::noise;
use super::rng::{hash01, Rng};
use super::textures::{mix, scale, Canvas, Rgb};

/// What a block of the grid holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BlockKind {
    Buildings,
    Plaza,
    Park,
}

/// A block between roads: the rectangle inside the sidewalks.
#[derive(Clone, Copy, Debug)]
pub struct Block {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    pub kind: BlockKind,
}

/// The ground plan of the town, in the local frame (x east, y north, metres, centre 0).
#[derive(Clone, Debug)]
pub struct Layout {
    pub seed: u64,
    /// Half the side of the town square.
    pub half: f64,
    /// Centre lines of the north–south roads (x values) and east–west roads (y values).
    pub road_x: Vec<f64>,
    pub road_y: Vec<f64>,
    /// Half width of the carriageway and width of each sidewalk.
    pub road_half_w: f64,
    pub walk_w: f64,
    pub blocks: Vec<Block>,
    /// Amplitude of the terrain relief and its slope (m per m).
    relief_m: f64,
    slope: [f64; 2],
}

/// Ground classes painted on the terrain.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ground {
    Road,
    Sidewalk,
    Plaza,
    Park,
    Yard,
}

impl Layout {
    /// A road grid with `blocks_per_side` blocks per side in a square of side `size_m`.
    pub fn new(seed: u64, size_m: f64, blocks_per_side: usize, park_prob: f64) -> Layout {
        let mut rng = Rng::fork(seed, 1);
        let half = size_m * 0.5;
        let road_half_w = 3.5;
        let walk_w = 3.0;
        let corridor = road_half_w + walk_w;
        let n = blocks_per_side.max(1);
        let lines = |rng: &mut Rng| -> Vec<f64> {
            let span = size_m - 2.0 * corridor;
            let step = span / n as f64;
            (0..=n)
                .map(|k| {
                    let base = -half + corridor + step * k as f64;
                    // Inner roads wander a little so blocks differ in size.
                    if k == 0 || k == n {
                        base
                    } else {
                        base + rng.range(-0.12, 0.12) * step
                    }
                })
                .collect()
        };
        let road_x = lines(&mut rng);
        let road_y = lines(&mut rng);
        let mut blocks = Vec::new();
        // The plaza is the block nearest the centre.
        let (ci, cj) = ((n - 1) / 2, (n - 1) / 2);
        for j in 0..n {
            for i in 0..n {
                let kind = if i == ci && j == cj {
                    BlockKind::Plaza
                } else if rng.chance(park_prob) {
                    BlockKind::Park
                } else {
                    BlockKind::Buildings
                };
                blocks.push(Block {
                    x0: road_x[i] + corridor,
                    x1: road_x[i + 1] - corridor,
                    y0: road_y[j] + corridor,
                    y1: road_y[j + 1] - corridor,
                    kind,
                });
            }
        }
        let relief_m = rng.range(1.5, 3.0);
        let slope = [rng.range(-0.015, 0.015), rng.range(-0.015, 0.015)];
        Layout {
            seed,
            half,
            road_x,
            road_y,
            road_half_w,
            walk_w,
            blocks,
            relief_m,
            slope,
        }
    }

    /// Terrain height at (x, y): gentle relief of a few metres plus a slight slope.
    pub fn height(&self, x: f64, y: f64) -> f64 {
        let n = noise::fbm(self.seed ^ 0x7e44, x / 90.0 + 10.0, y / 90.0 + 10.0, 3);
        self.relief_m * 2.0 * n + self.slope[0] * x + self.slope[1] * y
    }

    /// Distance to the nearest road centre line along x and along y.
    fn road_dist(&self, x: f64, y: f64) -> (f64, f64) {
        let dx = self
            .road_x
            .iter()
            .map(|r| (x - r).abs())
            .fold(f64::INFINITY, f64::min);
        let dy = self
            .road_y
            .iter()
            .map(|r| (y - r).abs())
            .fold(f64::INFINITY, f64::min);
        (dx, dy)
    }

    /// The block containing (x, y), if any.
    pub fn block_at(&self, x: f64, y: f64) -> Option<&Block> {
        self.blocks
            .iter()
            .find(|b| x >= b.x0 && x <= b.x1 && y >= b.y0 && y <= b.y1)
    }

    /// Ground class at (x, y).
    pub fn ground(&self, x: f64, y: f64) -> Ground {
        if x.abs() > self.half || y.abs() > self.half {
            return Ground::Park; // fields around the town
        }
        let (dx, dy) = self.road_dist(x, y);
        let d = dx.min(dy);
        if d < self.road_half_w {
            return Ground::Road;
        }
        if d < self.road_half_w + self.walk_w {
            return Ground::Sidewalk;
        }
        match self.block_at(x, y).map(|b| b.kind) {
            Some(BlockKind::Plaza) => Ground::Plaza,
            Some(BlockKind::Park) => Ground::Park,
            Some(BlockKind::Buildings) => Ground::Yard,
            None => Ground::Sidewalk,
        }
    }

    /// Whether (x, y) is on a road carriageway within `margin` of its edge.
    pub fn is_road(&self, x: f64, y: f64) -> bool {
        self.ground(x, y) == Ground::Road
    }
}

/// Paints the day and night ground colour at world (x, y); `px_m` is the texel size.
/// `lamps` are street-lamp positions whose light pools appear in the night texture.
pub fn ground_color(l: &Layout, x: f64, y: f64, lamps: &[[f64; 2]]) -> (Rgb, Rgb) {
    let s = l.seed;
    let g = l.ground(x, y);
    let grain = noise::fbm(s ^ 0x11, x * 3.0, y * 3.0, 3) as f32;
    let blotch = noise::fbm(s ^ 0x12, x / 6.0, y / 6.0, 3) as f32;
    let (dx, dy) = l.road_dist(x, y);
    let mut c: Rgb = match g {
        Ground::Road => {
            let mut c = scale([0.27, 0.27, 0.29], 1.0 + 0.5 * grain + 0.4 * blotch);
            // Lane markings: dashed centre lines, edge lines, zebra crossings near junctions.
            let along_x = dy < dx; // on an east-west road
            let (d_centre, along) = if along_x { (dy, x) } else { (dx, y) };
            let (d_cross, _) = if along_x { (dx, y) } else { (dy, x) };
            let in_junction = dx < l.road_half_w + l.walk_w && dy < l.road_half_w + l.walk_w;
            if !in_junction && d_centre < 0.08 && (along * 0.25).rem_euclid(1.0) < 0.5 {
                c = [0.85, 0.82, 0.6];
            }
            if !in_junction && (d_centre - (l.road_half_w - 0.3)).abs() < 0.07 {
                c = [0.8, 0.8, 0.78];
            }
            // Zebra stripes across the road just outside each junction.
            let zd = d_cross - (l.road_half_w + l.walk_w);
            if !in_junction && (0.5..3.0).contains(&zd) {
                let stripe = (along / 0.5).floor() as i64;
                if stripe.rem_euclid(2) == 0 {
                    c = mix([0.86, 0.86, 0.84], c, 0.2 * (0.5 + blotch));
                }
            }
            // Manholes and patches make the road locally distinctive.
            let cell = ((x / 9.0).floor() as i64, (y / 9.0).floor() as i64);
            if hash01(s ^ 0x13, cell.0, cell.1) < 0.35 {
                let cx = (cell.0 as f64 + 0.2 + 0.6 * hash01(s ^ 0x14, cell.0, cell.1)) * 9.0;
                let cy = (cell.1 as f64 + 0.2 + 0.6 * hash01(s ^ 0x15, cell.0, cell.1)) * 9.0;
                let r = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
                if r < 0.35 {
                    c = if r > 0.3 {
                        [0.15, 0.15, 0.15]
                    } else {
                        scale([0.35, 0.33, 0.3], 1.0 + grain)
                    };
                } else if (x - cx).abs() < 1.2
                    && (y - cy).abs() < 0.7
                    && hash01(s ^ 0x16, cell.0, cell.1) < 0.4
                {
                    c = scale([0.2, 0.2, 0.22], 1.0 + grain);
                }
            }
            c
        }
        Ground::Sidewalk => {
            // 40 cm pavers with per-stone tint and dark joints; a kerb line at the road.
            let (ix, iy) = ((x / 0.4).floor() as i64, (y / 0.4).floor() as i64);
            let fx = (x / 0.4).rem_euclid(1.0);
            let fy = (y / 0.4).rem_euclid(1.0);
            let t = hash01(s ^ 0x21, ix, iy) as f32;
            let mut c = scale(
                [0.6, 0.58, 0.55],
                0.85 + 0.3 * t + 0.3 * grain + 0.25 * blotch,
            );
            if !(0.06..0.94).contains(&fx) || !(0.06..0.94).contains(&fy) {
                c = scale(c, 0.6);
            }
            if dx.min(dy) < l.road_half_w + 0.25 {
                c = [0.72, 0.72, 0.7];
            }
            c
        }
        Ground::Plaza => {
            // Large slabs in two tones, in concentric rings around the plaza centre.
            let b = l.block_at(x, y).copied();
            let (cx, cy) = b
                .map(|b| ((b.x0 + b.x1) * 0.5, (b.y0 + b.y1) * 0.5))
                .unwrap_or((0.0, 0.0));
            let r = ((x - cx).powi(2) + (y - cy).powi(2)).sqrt();
            let ring = (r / 2.5).floor() as i64;
            let (ix, iy) = ((x / 1.2).floor() as i64, (y / 1.2).floor() as i64);
            let t = hash01(s ^ 0x31, ix, iy) as f32;
            let base = if ring % 2 == 0 {
                [0.72, 0.66, 0.58]
            } else {
                [0.55, 0.5, 0.48]
            };
            let mut c = scale(base, 0.85 + 0.3 * t + 0.3 * grain);
            let fx = (x / 1.2).rem_euclid(1.0);
            let fy = (y / 1.2).rem_euclid(1.0);
            if !(0.03..0.97).contains(&fx) || !(0.03..0.97).contains(&fy) {
                c = scale(c, 0.7);
            }
            let a = (y - cy).atan2(x - cx);
            if ring % 3 == 1 && (a * 8.0 / std::f64::consts::PI).rem_euclid(2.0) < 1.0 {
                c = mix(c, [0.6, 0.25, 0.2], 0.7);
            }
            c
        }
        Ground::Park | Ground::Yard => {
            let mut c = mix(
                [0.22, 0.38, 0.14],
                [0.4, 0.45, 0.2],
                (0.5 + blotch * 1.6).clamp(0.0, 1.0),
            );
            c = scale(c, 1.0 + 0.6 * grain);
            // Gravel paths: a cross through parks, random patches in yards.
            let b = l.block_at(x, y).copied();
            if let Some(b) = b {
                let (cx, cy) = ((b.x0 + b.x1) * 0.5, (b.y0 + b.y1) * 0.5);
                let path = (x - cx).abs() < 1.2
                    || (y - cy).abs() < 1.2
                    || ((x - cx) - (y - cy)).abs() < 1.0;
                if g == Ground::Park && path {
                    c = scale([0.62, 0.56, 0.45], 1.0 + 0.8 * grain);
                }
                if g == Ground::Yard && noise::value(s ^ 0x41, x / 7.0, y / 7.0) > 0.7 {
                    c = scale([0.45, 0.44, 0.42], 1.0 + 0.8 * grain);
                }
            }
            c
        }
    };
    c = [
        c[0].clamp(0.0, 1.0),
        c[1].clamp(0.0, 1.0),
        c[2].clamp(0.0, 1.0),
    ];
    // Night: mostly dark, with warm pools of light under the street lamps.
    let mut glow = 0.0f32;
    for lp in lamps {
        let d2 = (x - lp[0]).powi(2) + (y - lp[1]).powi(2);
        if d2 < 150.0 {
            glow += (1.6 / (1.0 + d2 / 6.0)) as f32;
        }
    }
    let n = [
        c[0] * (0.05 + glow * 1.0),
        c[1] * (0.05 + glow * 0.8),
        c[2] * (0.05 + glow * 0.5),
    ];
    (c, n)
}

/// Paints the day and night textures of the ground tile [x0, x0+tile] × [y0, y0+tile] with
/// `px` texels per side (row 0 = north edge).
pub fn paint_tile(
    l: &Layout,
    x0: f64,
    y0: f64,
    tile_m: f64,
    px: usize,
    lamps: &[[f64; 2]],
) -> (Canvas, Canvas) {
    let mut day = Canvas::new(px, px, [0.0; 3]);
    let mut night = Canvas::new(px, px, [0.0; 3]);
    let near: Vec<[f64; 2]> = lamps
        .iter()
        .copied()
        .filter(|p| {
            p[0] > x0 - 13.0
                && p[0] < x0 + tile_m + 13.0
                && p[1] > y0 - 13.0
                && p[1] < y0 + tile_m + 13.0
        })
        .collect();
    let step = tile_m / px as f64;
    for r in 0..px {
        let y = y0 + tile_m - (r as f64 + 0.5) * step;
        for c in 0..px {
            let x = x0 + (c as f64 + 0.5) * step;
            let (d, n) = ground_color(l, x, y, &near);
            day.px[r * px + c] = d;
            night.px[r * px + c] = n;
        }
    }
    (day, night)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_has_plaza_roads_and_gentle_terrain() {
        let l = Layout::new(5, 150.0, 3, 0.0);
        assert_eq!(l.blocks.len(), 9);
        assert_eq!(
            l.blocks
                .iter()
                .filter(|b| b.kind == BlockKind::Plaza)
                .count(),
            1
        );
        assert_eq!(l.ground(l.road_x[1], 0.3), Ground::Road);
        let mut hmin = f64::INFINITY;
        let mut hmax = f64::NEG_INFINITY;
        for i in 0..50 {
            for j in 0..50 {
                let h = l.height(-75.0 + i as f64 * 3.0, -75.0 + j as f64 * 3.0);
                hmin = hmin.min(h);
                hmax = hmax.max(h);
                // Gentle: no step over 3 m larger than 0.4 m.
                let h2 = l.height(-72.0 + i as f64 * 3.0, -75.0 + j as f64 * 3.0);
                assert!((h2 - h).abs() < 0.4);
            }
        }
        assert!(hmax - hmin > 0.3 && hmax - hmin < 10.0, "{hmin} {hmax}");
    }
}
