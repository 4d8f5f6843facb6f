//! Trees and street objects: lamps, benches, bins, bollards, signs, parked cars, a fountain and
//! rooftop units. DETAIL gets all of them; the MAP keeps only what an aerial survey captures
//! (cars and rooftop units as plain boxes, trees as blobs).

use super::buildings::Building;
use super::geom::{Builder, Owner, Tex};
use super::noise;
use super::rng::Rng;
use super::terrain::{BlockKind, Ground, Layout};
use super::textures::{mix, scale, AtlasSet, Canvas, Region, Rgb};

/// A tree: trunk foot, trunk height, crown radius, leaf swatch.
#[derive(Clone, Debug)]
pub struct Tree {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub trunk_h: f64,
    pub crown_r: f64,
    pub leaves: usize,
    pub seed: u64,
}

/// An oriented box resting on the ground, textured with one swatch.
#[derive(Clone, Debug)]
pub struct BoxObj {
    pub c: [f64; 3],
    pub size: [f64; 3],
    pub yaw: f64,
    pub swatch: Swatch,
    pub owner: Owner,
}

/// Swatches of the props atlas.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Swatch {
    MetalDark,
    MetalLight,
    Bark,
    Leaves(usize),
    Car(usize),
    CarGlass,
    Wood,
    Grille,
    BinGreen,
    Sign(usize),
    Stone,
    Water,
    LampHead,
}

const N_LEAVES: usize = 6;
const N_CARS: usize = 8;
const N_SIGNS: usize = 4;

/// Everything placed on the ground besides buildings.
#[derive(Clone, Debug, Default)]
pub struct Props {
    pub trees: Vec<Tree>,
    pub boxes: Vec<BoxObj>,
    /// Lamp positions (x, y) for the night ground texture.
    pub lamps: Vec<[f64; 2]>,
    /// Discs (x, y, r) a camera must not stand in.
    pub obstacles: Vec<[f64; 3]>,
}

fn free(buildings: &[Building], x: f64, y: f64, margin: f64) -> bool {
    !buildings.iter().any(|b| b.contains(x, y, margin))
}

impl Props {
    fn add_box(
        &mut self,
        l: &Layout,
        x: f64,
        y: f64,
        z_off: f64,
        size: [f64; 3],
        yaw: f64,
        swatch: Swatch,
        owner: Owner,
    ) {
        let z = l.height(x, y) + z_off;
        self.boxes.push(BoxObj {
            c: [x, y, z],
            size,
            yaw,
            swatch,
            owner,
        });
    }

    fn lamp(&mut self, l: &Layout, x: f64, y: f64, arm_dir: [f64; 2]) {
        let yaw = arm_dir[1].atan2(arm_dir[0]);
        self.add_box(
            l,
            x,
            y,
            -0.2,
            [0.14, 0.14, 5.4],
            0.0,
            Swatch::MetalDark,
            Owner::Small,
        );
        let (hx, hy) = (x + arm_dir[0] * 0.6, y + arm_dir[1] * 0.6);
        self.add_box(
            l,
            hx,
            hy,
            5.0,
            [1.3, 0.1, 0.1],
            yaw,
            Swatch::MetalDark,
            Owner::Small,
        );
        let (lx, ly) = (x + arm_dir[0] * 1.1, y + arm_dir[1] * 1.1);
        self.add_box(
            l,
            lx,
            ly,
            4.75,
            [0.6, 0.3, 0.25],
            yaw,
            Swatch::LampHead,
            Owner::Small,
        );
        self.lamps.push([lx, ly]);
        self.obstacles.push([x, y, 0.6]);
    }

    fn tree(&mut self, rng: &mut Rng, l: &Layout, x: f64, y: f64, big: bool) {
        let crown_r = if big {
            rng.range(2.5, 4.0)
        } else {
            rng.range(1.6, 2.6)
        };
        let trunk_h = rng.range(2.2, 3.5) + if big { 1.0 } else { 0.0 };
        self.trees.push(Tree {
            x,
            y,
            z: l.height(x, y),
            trunk_h,
            crown_r,
            leaves: rng.int(0, N_LEAVES as i64 - 1) as usize,
            seed: rng.next_u64(),
        });
        self.obstacles.push([x, y, 1.2]);
    }
}

/// Places all props.
pub fn plan(l: &Layout, buildings: &[Building], seed: u64) -> Props {
    let mut rng = Rng::fork(seed, 3);
    let mut p = Props::default();
    let corridor = l.road_half_w + l.walk_w;
    let near_junction = |along: f64, crossing: &[f64], m: f64| {
        crossing.iter().any(|c| (along - c).abs() < corridor + m)
    };
    // Along every road: lamps on the kerb, trees at the back of the sidewalk, parked cars.
    for dir in 0..2 {
        let (lines, crossing) = if dir == 0 {
            (&l.road_x, &l.road_y)
        } else {
            (&l.road_y, &l.road_x)
        };
        for &c in lines {
            for side in [-1.0, 1.0] {
                let mut s = -l.half + rng.range(2.0, 10.0);
                let mut k = 0;
                while s < l.half - 2.0 {
                    if !near_junction(s, crossing, 1.0) {
                        let off = c + side * (l.road_half_w + 0.45);
                        let toff = c + side * (corridor - 1.0);
                        let (lx, ly) = if dir == 0 { (off, s) } else { (s, off) };
                        let (tx, ty) = if dir == 0 {
                            (toff, s + 6.0)
                        } else {
                            (s + 6.0, toff)
                        };
                        let arm = if dir == 0 { [-side, 0.0] } else { [0.0, -side] };
                        if k % 2 == 0 && l.half - lx.abs() > 1.0 && l.half - ly.abs() > 1.0 {
                            p.lamp(l, lx, ly, arm);
                        }
                        if rng.chance(0.55)
                            && free(buildings, tx, ty, 2.0)
                            && !near_junction(s + 6.0, crossing, 1.0)
                            && l.half - tx.abs() > 3.0
                            && l.half - ty.abs() > 3.0
                        {
                            p.tree(&mut rng, l, tx, ty, false);
                        }
                        if rng.chance(0.35) {
                            let (bx, by) = if dir == 0 {
                                (c + side * (corridor - 0.5), s + 3.0)
                            } else {
                                (s + 3.0, c + side * (corridor - 0.5))
                            };
                            if free(buildings, bx, by, 0.5) {
                                p.add_box(
                                    l,
                                    bx,
                                    by,
                                    0.0,
                                    [0.5, 0.5, 0.9],
                                    0.0,
                                    Swatch::BinGreen,
                                    Owner::Small,
                                );
                                p.obstacles.push([bx, by, 0.5]);
                            }
                        }
                    }
                    // Parked cars by the kerb, away from junctions and crossings.
                    let coff = c + side * (l.road_half_w - 1.1);
                    if !near_junction(s, crossing, 4.0) && rng.chance(0.5) {
                        let (x, y) = if dir == 0 { (coff, s) } else { (s, coff) };
                        let yaw = if dir == 0 {
                            std::f64::consts::FRAC_PI_2
                        } else {
                            0.0
                        };
                        let col = rng.int(0, N_CARS as i64 - 1) as usize;
                        car(&mut p, l, x, y, yaw, col, &mut rng);
                    }
                    s += rng.range(8.0, 11.0);
                    k += 1;
                }
            }
        }
        // Signs at junction corners.
        for &c in lines {
            for &x in crossing {
                if rng.chance(0.5) {
                    let sx = c + (corridor - 0.6);
                    let sy = x + corridor + 1.5;
                    let (sx, sy) = if dir == 0 { (sx, sy) } else { (sy, sx) };
                    if free(buildings, sx, sy, 0.5)
                        && l.half - sx.abs() > 1.0
                        && l.half - sy.abs() > 1.0
                    {
                        p.add_box(
                            l,
                            sx,
                            sy,
                            -0.2,
                            [0.08, 0.08, 2.8],
                            0.0,
                            Swatch::MetalLight,
                            Owner::Small,
                        );
                        let k = rng.int(0, N_SIGNS as i64 - 1) as usize;
                        p.add_box(
                            l,
                            sx,
                            sy,
                            2.3,
                            [0.7, 0.05, 0.7],
                            if dir == 0 {
                                0.0
                            } else {
                                std::f64::consts::FRAC_PI_2
                            },
                            Swatch::Sign(k),
                            Owner::Small,
                        );
                        p.obstacles.push([sx, sy, 0.5]);
                    }
                }
            }
        }
    }
    // Blocks: plaza furniture, park trees, courtyard trees.
    for b in &l.blocks {
        let (cx, cy) = ((b.x0 + b.x1) * 0.5, (b.y0 + b.y1) * 0.5);
        match b.kind {
            BlockKind::Plaza => {
                // Fountain: basin, water, column; a ring of benches and trees; bollards.
                let z = l.height(cx, cy);
                for k in 0..8 {
                    let a = k as f64 * std::f64::consts::TAU / 8.0;
                    let (x, y) = (cx + 4.0 * a.cos(), cy + 4.0 * a.sin());
                    p.boxes.push(BoxObj {
                        c: [x, y, z - 0.2],
                        size: [0.5, 3.4, 0.9],
                        yaw: a,
                        swatch: Swatch::Stone,
                        owner: Owner::Large,
                    });
                }
                p.boxes.push(BoxObj {
                    c: [cx, cy, z - 0.2],
                    size: [7.0, 7.0, 0.7],
                    yaw: 0.3927,
                    swatch: Swatch::Water,
                    owner: Owner::Large,
                });
                p.boxes.push(BoxObj {
                    c: [cx, cy, z],
                    size: [0.9, 0.9, 3.5],
                    yaw: 0.2,
                    swatch: Swatch::Stone,
                    owner: Owner::Large,
                });
                p.boxes.push(BoxObj {
                    c: [cx, cy, z + 3.5],
                    size: [1.6, 1.6, 0.4],
                    yaw: 0.6,
                    swatch: Swatch::Stone,
                    owner: Owner::Large,
                });
                p.obstacles.push([cx, cy, 5.5]);
                let rr = 0.5 * (b.x1 - b.x0).min(b.y1 - b.y0);
                for k in 0..12 {
                    let a = k as f64 * std::f64::consts::TAU / 12.0 + 0.13;
                    let (x, y) = (cx + rr * 0.55 * a.cos(), cy + rr * 0.55 * a.sin());
                    if k % 3 == 0 {
                        p.tree(&mut rng, l, x, y, true);
                    } else {
                        p.add_box(
                            l,
                            x,
                            y,
                            0.0,
                            [1.8, 0.6, 0.45],
                            a + std::f64::consts::FRAC_PI_2,
                            Swatch::Wood,
                            Owner::Small,
                        );
                        p.obstacles.push([x, y, 1.0]);
                    }
                }
                let mut t = b.x0 + 1.0;
                while t < b.x1 - 1.0 {
                    for &y in &[b.y0 + 0.5, b.y1 - 0.5] {
                        p.add_box(
                            l,
                            t,
                            y,
                            0.0,
                            [0.2, 0.2, 0.9],
                            0.0,
                            Swatch::MetalLight,
                            Owner::Small,
                        );
                    }
                    t += 2.5;
                }
                // Kiosk: a large box with signage-like swatch.
                let (kx, ky) = (b.x0 + 4.0, b.y1 - 4.0);
                p.add_box(
                    l,
                    kx,
                    ky,
                    -0.1,
                    [3.0, 2.2, 2.8],
                    0.1,
                    Swatch::Car(3),
                    Owner::Large,
                );
                p.obstacles.push([kx, ky, 2.5]);
            }
            BlockKind::Park => {
                let n = ((b.x1 - b.x0) * (b.y1 - b.y0) / 60.0) as usize;
                for _ in 0..n {
                    let (x, y) = (
                        rng.range(b.x0 + 2.0, b.x1 - 2.0),
                        rng.range(b.y0 + 2.0, b.y1 - 2.0),
                    );
                    if (x - cx).abs() > 3.0
                        && (y - cy).abs() > 3.0
                        && l.ground(x, y) == Ground::Park
                    {
                        let big = rng.chance(0.5);
                        p.tree(&mut rng, l, x, y, big);
                    }
                }
                for k in 0..4 {
                    let (x, y) = if k % 2 == 0 {
                        (cx + 2.2, cy + (k as f64 - 1.5) * 5.0)
                    } else {
                        (cx + (k as f64 - 1.5) * 5.0, cy - 2.2)
                    };
                    p.add_box(
                        l,
                        x,
                        y,
                        0.0,
                        [1.8, 0.6, 0.45],
                        if k % 2 == 0 {
                            std::f64::consts::FRAC_PI_2
                        } else {
                            0.0
                        },
                        Swatch::Wood,
                        Owner::Small,
                    );
                }
            }
            BlockKind::Buildings => {
                for _ in 0..6 {
                    let (x, y) = (
                        rng.range(b.x0 + 3.0, b.x1 - 3.0),
                        rng.range(b.y0 + 3.0, b.y1 - 3.0),
                    );
                    if free(buildings, x, y, 3.0) {
                        let big = rng.chance(0.3);
                        p.tree(&mut rng, l, x, y, big);
                    }
                }
            }
        }
    }
    // Rooftop units on flat roofs (kept in the MAP: they are big and seen from the air).
    for b in buildings {
        if b.roof != super::buildings::Roof::Flat {
            continue;
        }
        let r = b.parts[0];
        for _ in 0..rng.int(0, 3) {
            let (sx, sy, sz) = (
                rng.range(1.0, 3.0),
                rng.range(1.0, 2.5),
                rng.range(0.8, 2.2),
            );
            if r[2] - r[0] < sx + 2.0 || r[3] - r[1] < sy + 2.0 {
                continue;
            }
            let x = rng.range(r[0] + 1.0 + sx * 0.5, r[2] - 1.0 - sx * 0.5);
            let y = rng.range(r[1] + 1.0 + sy * 0.5, r[3] - 1.0 - sy * 0.5);
            p.boxes.push(BoxObj {
                c: [x, y, b.eave_z],
                size: [sx, sy, sz],
                yaw: 0.0,
                swatch: Swatch::Grille,
                owner: Owner::Large,
            });
        }
    }
    p
}

fn car(p: &mut Props, l: &Layout, x: f64, y: f64, yaw: f64, col: usize, rng: &mut Rng) {
    let len = rng.range(3.9, 4.7);
    p.add_box(
        l,
        x,
        y,
        0.15,
        [len, 1.8, 0.85],
        yaw,
        Swatch::Car(col),
        Owner::Large,
    );
    let (dx, dy) = (yaw.cos() * -0.2, yaw.sin() * -0.2);
    p.add_box(
        l,
        x + dx,
        y + dy,
        1.0,
        [len * 0.55, 1.6, 0.55],
        yaw,
        Swatch::CarGlass,
        Owner::Large,
    );
    p.obstacles.push([x, y, 2.4]);
}

/// Paints the props atlas (day, night) and returns the swatch regions.
pub fn paint_atlas(seed: u64) -> (AtlasSet, AtlasSet, Vec<(Swatch, Region)>) {
    let mut rng = Rng::fork(seed, 4);
    let mut day = AtlasSet::new(1024, 2);
    let mut night = AtlasSet::new(1024, 2);
    let mut regions = Vec::new();
    let mut swatches = vec![
        Swatch::MetalDark,
        Swatch::MetalLight,
        Swatch::Bark,
        Swatch::CarGlass,
        Swatch::Wood,
        Swatch::Grille,
        Swatch::BinGreen,
        Swatch::Stone,
        Swatch::Water,
        Swatch::LampHead,
    ];
    swatches.extend((0..N_LEAVES).map(Swatch::Leaves));
    swatches.extend((0..N_CARS).map(Swatch::Car));
    swatches.extend((0..N_SIGNS).map(Swatch::Sign));
    for sw in swatches {
        let n = if matches!(sw, Swatch::Leaves(_)) {
            160
        } else {
            96
        };
        let mut c = Canvas::new(n, n, [0.5; 3]);
        let s = rng.next_u64();
        let fill = |c: &mut Canvas, col: Rgb| c.rect(0.0, 0.0, n as f64, n as f64, col);
        let mut glow: Option<Rgb> = None;
        match sw {
            Swatch::MetalDark => fill(&mut c, [0.18, 0.19, 0.2]),
            Swatch::MetalLight => fill(&mut c, [0.62, 0.63, 0.64]),
            Swatch::Bark => {
                fill(&mut c, [0.3, 0.22, 0.15]);
                for i in 0..12 {
                    let x = (i * n / 12) as f64 + rng.range(0.0, 4.0);
                    c.rect(x, 0.0, x + 2.0, n as f64, [0.18, 0.13, 0.09]);
                }
            }
            Swatch::Leaves(_) => {
                let base: Rgb = [
                    rng.range(0.12, 0.3) as f32,
                    rng.range(0.3, 0.5) as f32,
                    rng.range(0.08, 0.2) as f32,
                ];
                fill(&mut c, base);
                for _ in 0..400 {
                    let (x, y) = (rng.range(0.0, n as f64), rng.range(0.0, n as f64));
                    let col = scale(
                        mix(base, [0.55, 0.65, 0.25], rng.range(0.0, 0.6) as f32),
                        rng.range(0.5, 1.3) as f32,
                    );
                    c.disc(x, y, rng.range(1.5, 5.0), col);
                }
            }
            Swatch::Car(k) => {
                let cols: [Rgb; N_CARS] = [
                    [0.7, 0.1, 0.1],
                    [0.1, 0.2, 0.6],
                    [0.9, 0.9, 0.9],
                    [0.1, 0.1, 0.1],
                    [0.6, 0.6, 0.62],
                    [0.8, 0.7, 0.1],
                    [0.2, 0.45, 0.25],
                    [0.45, 0.3, 0.2],
                ];
                fill(&mut c, cols[k]);
                // Door lines, wheels-ish dark band, plate.
                c.rect(0.0, n as f64 * 0.75, n as f64, n as f64, [0.05, 0.05, 0.05]);
                c.rect(
                    n as f64 * 0.48,
                    0.0,
                    n as f64 * 0.5,
                    n as f64 * 0.75,
                    scale(cols[k], 0.6),
                );
                c.rect(
                    n as f64 * 0.4,
                    n as f64 * 0.5,
                    n as f64 * 0.6,
                    n as f64 * 0.6,
                    [0.95, 0.95, 0.9],
                );
            }
            Swatch::CarGlass => {
                c.vgradient(
                    0.0,
                    0.0,
                    n as f64,
                    n as f64,
                    [0.5, 0.6, 0.7],
                    [0.08, 0.1, 0.12],
                );
            }
            Swatch::Wood => {
                fill(&mut c, [0.5, 0.32, 0.18]);
                for i in 0..6 {
                    let y = (i * n / 6) as f64;
                    c.rect(0.0, y, n as f64, y + 2.0, [0.25, 0.16, 0.1]);
                }
            }
            Swatch::Grille => {
                fill(&mut c, [0.7, 0.7, 0.68]);
                for i in 0..16 {
                    let y = (i * n / 16) as f64;
                    c.rect(4.0, y, n as f64 - 4.0, y + 2.0, [0.35, 0.36, 0.37]);
                }
            }
            Swatch::BinGreen => fill(&mut c, [0.1, 0.35, 0.15]),
            Swatch::Sign(k) => {
                fill(&mut c, [0.95, 0.95, 0.95]);
                let h = n as f64;
                match k {
                    0 => {
                        c.disc(h / 2.0, h / 2.0, h * 0.45, [0.8, 0.05, 0.05]);
                        c.disc(h / 2.0, h / 2.0, h * 0.33, [0.95, 0.95, 0.95]);
                    }
                    1 => {
                        c.rect(0.0, 0.0, h, h, [0.05, 0.25, 0.7]);
                        c.rect(h * 0.4, h * 0.15, h * 0.6, h * 0.85, [0.95, 0.95, 0.95]);
                    }
                    2 => {
                        c.disc(h / 2.0, h / 2.0, h * 0.45, [0.05, 0.25, 0.7]);
                        c.line(
                            h * 0.3,
                            h * 0.7,
                            h * 0.7,
                            h * 0.3,
                            h * 0.12,
                            [0.95, 0.95, 0.95],
                        );
                    }
                    _ => {
                        c.rect(0.0, 0.0, h, h, [0.95, 0.75, 0.1]);
                        c.rect(h * 0.1, h * 0.1, h * 0.9, h * 0.9, [0.1, 0.1, 0.1]);
                        c.rect(h * 0.15, h * 0.15, h * 0.85, h * 0.85, [0.95, 0.75, 0.1]);
                    }
                }
            }
            Swatch::Stone => fill(&mut c, [0.75, 0.72, 0.66]),
            Swatch::Water => c.vgradient(
                0.0,
                0.0,
                n as f64,
                n as f64,
                [0.3, 0.45, 0.55],
                [0.2, 0.35, 0.45],
            ),
            Swatch::LampHead => {
                fill(&mut c, [0.85, 0.85, 0.8]);
                glow = Some([1.0, 0.85, 0.55]);
            }
        }
        c.grain(0.0, 0.0, n as f64, n as f64, s, 6.0, 0.12, 3);
        let mut nc = c.clone();
        nc.map(|p| scale(p, 0.05));
        if let Some(g) = glow {
            nc = Canvas::new(n, n, g);
        }
        let r = day.add(&c);
        night.add(&nc);
        regions.push((sw, r));
    }
    (day, night, regions)
}

fn region_of(regions: &[(Swatch, Region)], s: Swatch) -> Region {
    regions
        .iter()
        .find(|(k, _)| *k == s)
        .map(|(_, r)| *r)
        .unwrap_or(regions[0].1)
}

/// Adds an oriented box (sides and top; the bottom is never seen).
pub fn add_box(out: &mut Builder, bx: &BoxObj, atlas: &AtlasSet, r: &Region) {
    let (c, s) = (bx.yaw.cos(), bx.yaw.sin());
    let (hx, hy) = (bx.size[0] * 0.5, bx.size[1] * 0.5);
    let corner =
        |dx: f64, dy: f64, z: f64| [bx.c[0] + c * dx - s * dy, bx.c[1] + s * dx + c * dy, z];
    let (z0, z1) = (bx.c[2], bx.c[2] + bx.size[2]);
    let pts = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)];
    let uv = [
        atlas.uv(r, 0.0, 0.0),
        atlas.uv(r, 1.0, 0.0),
        atlas.uv(r, 1.0, 1.0),
        atlas.uv(r, 0.0, 1.0),
    ];
    for i in 0..4 {
        let (a, b) = (pts[i], pts[(i + 1) % 4]);
        out.quad(
            [
                corner(a.0, a.1, z0),
                corner(b.0, b.1, z0),
                corner(b.0, b.1, z1),
                corner(a.0, a.1, z1),
            ],
            uv,
            Tex::Props,
            bx.owner,
        );
    }
    out.quad(
        [
            corner(pts[0].0, pts[0].1, z1),
            corner(pts[1].0, pts[1].1, z1),
            corner(pts[2].0, pts[2].1, z1),
            corner(pts[3].0, pts[3].1, z1),
        ],
        uv,
        Tex::Props,
        bx.owner,
    );
}

/// Unit icosphere with `sub` subdivisions: vertices and CCW (outward) triangles.
pub fn icosphere(sub: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1.0, t, 0.0],
        [1.0, t, 0.0],
        [-1.0, -t, 0.0],
        [1.0, -t, 0.0],
        [0.0, -1.0, t],
        [0.0, 1.0, t],
        [0.0, -1.0, -t],
        [0.0, 1.0, -t],
        [t, 0.0, -1.0],
        [t, 0.0, 1.0],
        [-t, 0.0, -1.0],
        [-t, 0.0, 1.0],
    ];
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    let norm = |p: [f64; 3]| {
        let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        [p[0] / n, p[1] / n, p[2] / n]
    };
    for p in v.iter_mut() {
        *p = norm(*p);
    }
    for _ in 0..sub {
        let mut cache = std::collections::BTreeMap::new();
        let mut nf = Vec::with_capacity(f.len() * 4);
        let mut mid = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| -> u32 {
            let key = (a.min(b), a.max(b));
            *cache.entry(key).or_insert_with(|| {
                let (pa, pb) = (v[a as usize], v[b as usize]);
                v.push(norm([
                    (pa[0] + pb[0]) * 0.5,
                    (pa[1] + pb[1]) * 0.5,
                    (pa[2] + pb[2]) * 0.5,
                ]));
                (v.len() - 1) as u32
            })
        };
        for tri in &f {
            let a = mid(tri[0], tri[1], &mut v);
            let b = mid(tri[1], tri[2], &mut v);
            let c = mid(tri[2], tri[0], &mut v);
            nf.extend_from_slice(&[[tri[0], a, c], [tri[1], b, a], [tri[2], c, b], [a, b, c]]);
        }
        f = nf;
    }
    (v, f)
}

/// Adds a textured ellipsoid blob (radii `r`, centre `c`), its surface bumped by noise.
fn blob(
    out: &mut Builder,
    c: [f64; 3],
    r: [f64; 3],
    sub: usize,
    seed: u64,
    bump: f64,
    atlas: &AtlasSet,
    reg: &Region,
    owner: Owner,
) {
    let (v, f) = icosphere(sub);
    let v0 = out.pos.len() as u32;
    let t0 = out.uv.len() as u32;
    for p in &v {
        let k = 1.0 + bump * noise::fbm(seed, p[0] * 1.7 + 5.0, p[1] * 1.7 + p[2] * 1.3 + 5.0, 2);
        out.pos.push([
            c[0] + p[0] * r[0] * k,
            c[1] + p[1] * r[1] * k,
            c[2] + p[2] * r[2] * k,
        ]);
        // Planar mapping (no seam): the swatch is noise, so stretching does not show.
        out.uv.push(atlas.uv(
            reg,
            (0.5 + 0.35 * (p[0] + p[1]) * 0.7071).clamp(0.0, 1.0),
            (0.5 + 0.45 * p[2]).clamp(0.0, 1.0),
        ));
    }
    for t in &f {
        out.tri_idx(
            [v0 + t[0], v0 + t[1], v0 + t[2]],
            [t0 + t[0], t0 + t[1], t0 + t[2]],
            Tex::Props,
            owner,
        );
    }
}

/// Adds the props' geometry. `map`: drop small objects, blob the trees, keep cars and rooftop
/// units as single boxes.
pub fn build(
    p: &Props,
    atlas: &AtlasSet,
    regions: &[(Swatch, Region)],
    out: &mut Builder,
    map: bool,
) {
    for t in &p.trees {
        let leaves = region_of(regions, Swatch::Leaves(t.leaves));
        let crown_z = t.z + t.trunk_h + t.crown_r * 0.7;
        if map {
            // Photogrammetry sees a tree as one blob down to the ground.
            let top = crown_z + t.crown_r * 0.8;
            let h = (top - t.z) * 0.5;
            blob(
                out,
                [t.x, t.y, t.z + h - 0.2],
                [t.crown_r * 1.05, t.crown_r * 1.05, h],
                2,
                t.seed,
                0.12,
                atlas,
                &leaves,
                Owner::Tree,
            );
            continue;
        }
        let bark = region_of(regions, Swatch::Bark);
        let n = 6;
        let rt = 0.12 + t.crown_r * 0.03;
        for i in 0..n {
            let (a0, a1) = (
                i as f64 * std::f64::consts::TAU / n as f64,
                (i + 1) as f64 * std::f64::consts::TAU / n as f64,
            );
            let (x0, y0) = (t.x + rt * a0.cos(), t.y + rt * a0.sin());
            let (x1, y1) = (t.x + rt * a1.cos(), t.y + rt * a1.sin());
            let zt = t.z + t.trunk_h + 0.5;
            let uv = [
                atlas.uv(&bark, 0.0, 0.0),
                atlas.uv(&bark, 1.0, 0.0),
                atlas.uv(&bark, 1.0, 1.0),
                atlas.uv(&bark, 0.0, 1.0),
            ];
            out.quad(
                [
                    [x0, y0, t.z - 0.2],
                    [x1, y1, t.z - 0.2],
                    [x1, y1, zt],
                    [x0, y0, zt],
                ],
                uv,
                Tex::Props,
                Owner::Tree,
            );
        }
        let mut rng = Rng::new(t.seed);
        let k = rng.int(3, 5);
        for j in 0..k {
            let (dx, dy) = rng.disc(t.crown_r * 0.45);
            let dz = rng.range(-0.3, 0.5) * t.crown_r;
            let rr = t.crown_r * rng.range(0.55, 0.75);
            blob(
                out,
                [t.x + dx, t.y + dy, crown_z + dz],
                [rr, rr, rr * 0.9],
                1,
                t.seed.wrapping_add(j as u64),
                0.35,
                atlas,
                &leaves,
                Owner::Tree,
            );
        }
    }
    for b in &p.boxes {
        if map && b.owner == Owner::Small {
            continue;
        }
        if map && b.swatch == Swatch::CarGlass {
            continue; // the MAP keeps one box per car
        }
        let r = region_of(regions, b.swatch);
        add_box(out, b, atlas, &r);
    }
}
