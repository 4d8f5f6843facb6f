//! Procedural facade and roof textures. Every window, shop front and sign is drawn with its own
//! random variation so that no two patches of the town look alike (a local-feature matcher
//! needs distinctive, non-repeating texture). Each painter fills a day canvas and a night
//! canvas of the same layout (night: dark walls, some windows and shops emissive).

use super::rng::Rng;
use super::textures::{mix, scale, Canvas, Rgb};

/// Wall material families.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WallKind {
    Plaster,
    Brick,
    Concrete,
    Glass,
}

/// Per-building look, shared by all of its walls.
#[derive(Clone, Debug)]
pub struct Style {
    pub kind: WallKind,
    pub base: Rgb,
    pub trim: Rgb,
    pub frame: Rgb,
    pub win_w_m: f64,
    pub win_h_m: f64,
    pub bay_m: f64,
    pub floor_h_m: f64,
    pub ground_h_m: f64,
    pub shutters: Option<Rgb>,
    pub balconies: bool,
    pub roof: Rgb,
    pub seed: u64,
}

impl Style {
    /// A random style; tall buildings tend to concrete and glass.
    pub fn random(rng: &mut Rng, height_m: f64) -> Style {
        let kind = if height_m > 28.0 && rng.chance(0.6) {
            WallKind::Glass
        } else {
            *rng.pick(&[
                WallKind::Plaster,
                WallKind::Plaster,
                WallKind::Brick,
                WallKind::Concrete,
            ])
        };
        let plaster = [
            [0.88, 0.82, 0.68],
            [0.80, 0.62, 0.42],
            [0.70, 0.78, 0.82],
            [0.92, 0.90, 0.86],
            [0.85, 0.66, 0.64],
            [0.62, 0.66, 0.58],
            [0.78, 0.74, 0.52],
        ];
        let jitter = |rng: &mut Rng, c: Rgb| -> Rgb {
            let s = rng.range(0.85, 1.1) as f32;
            [
                (c[0] * s + rng.range(-0.04, 0.04) as f32),
                (c[1] * s + rng.range(-0.04, 0.04) as f32),
                (c[2] * s + rng.range(-0.04, 0.04) as f32),
            ]
        };
        let c0 = match kind {
            WallKind::Plaster => *rng.pick(&plaster),
            WallKind::Brick => *rng.pick(&[
                [0.55, 0.28, 0.2],
                [0.62, 0.38, 0.28],
                [0.45, 0.25, 0.2],
                [0.7, 0.55, 0.4],
            ]),
            WallKind::Concrete => [0.6, 0.6, 0.58],
            WallKind::Glass => *rng.pick(&[
                [0.25, 0.35, 0.42],
                [0.3, 0.38, 0.35],
                [0.38, 0.36, 0.32],
                [0.2, 0.26, 0.35],
            ]),
        };
        let base = jitter(rng, c0);
        let frame = *rng.pick(&[
            [0.95, 0.95, 0.93],
            [0.2, 0.2, 0.22],
            [0.45, 0.3, 0.2],
            [0.3, 0.35, 0.3],
            [0.6, 0.6, 0.62],
        ]);
        let trim = mix(
            base,
            if rng.chance(0.5) {
                [1.0, 1.0, 1.0]
            } else {
                [0.2, 0.2, 0.2]
            },
            rng.range(0.2, 0.5) as f32,
        );
        let glass = kind == WallKind::Glass;
        Style {
            kind,
            base,
            trim,
            frame,
            win_w_m: if glass {
                rng.range(1.6, 2.6)
            } else {
                rng.range(0.9, 1.6)
            },
            win_h_m: if glass {
                rng.range(2.2, 2.8)
            } else {
                rng.range(1.2, 1.9)
            },
            bay_m: rng.range(2.4, 3.8),
            floor_h_m: rng.range(2.9, 3.5),
            ground_h_m: rng.range(3.6, 4.6),
            shutters: if !glass && rng.chance(0.3) {
                Some(*rng.pick(&[
                    [0.2, 0.4, 0.25],
                    [0.5, 0.2, 0.15],
                    [0.3, 0.3, 0.45],
                    [0.75, 0.7, 0.6],
                ]))
            } else {
                None
            },
            balconies: !glass && rng.chance(0.35),
            roof: *rng.pick(&[
                [0.55, 0.25, 0.18],
                [0.35, 0.3, 0.3],
                [0.5, 0.35, 0.25],
                [0.3, 0.32, 0.36],
            ]),
            seed: rng.next_u64(),
        }
    }
}

/// Painter state: day and night canvases and the texel size.
pub struct Paint {
    pub day: Canvas,
    pub night: Canvas,
    /// Metres per texel.
    pub m: f64,
}

impl Paint {
    fn new(w_m: f64, h_m: f64, texel_m: f64, c: Rgb) -> Paint {
        let w = ((w_m / texel_m).ceil() as usize).clamp(4, 4000);
        let h = ((h_m / texel_m).ceil() as usize).clamp(4, 4000);
        Paint {
            day: Canvas::new(w, h, c),
            night: Canvas::new(w, h, scale(c, 0.04)),
            m: texel_m,
        }
    }
    /// Height of the canvas in metres.
    fn h_m(&self) -> f64 {
        self.day.h as f64 * self.m
    }
    /// Pixel rectangle from metres, with z measured upwards from the bottom of the canvas.
    fn px(&self, x0: f64, z0: f64, x1: f64, z1: f64) -> (f64, f64, f64, f64) {
        let hm = self.h_m();
        (
            x0 / self.m,
            (hm - z1) / self.m,
            x1 / self.m,
            (hm - z0) / self.m,
        )
    }
    /// Fills a rectangle in metres in both canvases.
    fn rect(&mut self, x0: f64, z0: f64, x1: f64, z1: f64, day: Rgb, night: Rgb) {
        let (a, b, c, d) = self.px(x0, z0, x1, z1);
        self.day.rect(a, b, c, d, day);
        self.night.rect(a, b, c, d, night);
    }
    /// Day-only rectangle; the night canvas gets the same pattern very dark.
    fn rect_d(&mut self, x0: f64, z0: f64, x1: f64, z1: f64, day: Rgb) {
        self.rect(x0, z0, x1, z1, day, scale(day, 0.05));
    }
    fn vgrad(
        &mut self,
        x0: f64,
        z0: f64,
        x1: f64,
        z1: f64,
        top: Rgb,
        bottom: Rgb,
        night: Option<(Rgb, Rgb)>,
    ) {
        let (a, b, c, d) = self.px(x0, z0, x1, z1);
        self.day.vgradient(a, b, c, d, top, bottom);
        match night {
            Some((t, bo)) => self.night.vgradient(a, b, c, d, t, bo),
            None => self
                .night
                .vgradient(a, b, c, d, scale(top, 0.05), scale(bottom, 0.05)),
        }
    }
    fn grain(&mut self, seed: u64, cell_m: f64, amp: f32) {
        let (w, h) = (self.day.w as f64, self.day.h as f64);
        self.day
            .grain(0.0, 0.0, w, h, seed, cell_m / self.m, amp, 3);
    }
}

/// Random warm-to-cool colour of a lit room at night.
fn lit_colour(rng: &mut Rng) -> Rgb {
    let k = rng.f64();
    let c = if k < 0.55 {
        [1.0, 0.78, 0.45]
    } else if k < 0.8 {
        [1.0, 0.9, 0.7]
    } else if k < 0.92 {
        [0.85, 0.9, 1.0]
    } else {
        [0.5, 0.6, 1.0]
    };
    scale(c, rng.range(0.55, 1.0) as f32)
}

/// One window: glass with a sky-reflection gradient, curtains, blinds, frame, sill, shutters.
fn window(
    p: &mut Paint,
    rng: &mut Rng,
    st: &Style,
    x0: f64,
    z0: f64,
    w: f64,
    h: f64,
    lit_prob: f64,
) {
    let f = 0.07;
    let lit = rng.chance(lit_prob);
    let lc = lit_colour(rng);
    // Frame and sill.
    p.rect_d(x0 - f, z0 - f, x0 + w + f, z0 + h + f, st.frame);
    p.rect_d(
        x0 - 0.12,
        z0 - 0.14,
        x0 + w + 0.12,
        z0 - f,
        mix(st.trim, [0.9, 0.9, 0.9], 0.3),
    );
    let sky_top: Rgb = [
        rng.range(0.45, 0.75) as f32,
        rng.range(0.55, 0.8) as f32,
        rng.range(0.7, 0.95) as f32,
    ];
    let sky_bot: Rgb = scale([0.12, 0.14, 0.17], rng.range(0.6, 1.6) as f32);
    let (nt, nb) = if lit {
        (lc, scale(lc, 0.7))
    } else {
        ([0.02, 0.02, 0.03], [0.01, 0.01, 0.015])
    };
    p.vgrad(x0, z0, x0 + w, z0 + h, sky_top, sky_bot, Some((nt, nb)));
    // Curtains: left, right, both or none, each in its own colour.
    let cc: Rgb = [
        rng.range(0.2, 0.95) as f32,
        rng.range(0.2, 0.9) as f32,
        rng.range(0.2, 0.85) as f32,
    ];
    let ncc = if lit {
        mix(cc, lc, 0.6)
    } else {
        scale(cc, 0.03)
    };
    match rng.int(0, 4) {
        0 => {
            let cw = w * rng.range(0.2, 0.45);
            p.rect(x0, z0, x0 + cw, z0 + h, cc, ncc);
        }
        1 => {
            let cw = w * rng.range(0.2, 0.45);
            p.rect(x0 + w - cw, z0, x0 + w, z0 + h, cc, ncc);
        }
        2 => {
            let cw = w * rng.range(0.15, 0.3);
            p.rect(x0, z0, x0 + cw, z0 + h, cc, ncc);
            p.rect(x0 + w - cw, z0, x0 + w, z0 + h, cc, ncc);
        }
        3 => {
            // Blinds down to a random height: light slats.
            let bz = z0 + h * rng.range(0.3, 0.95);
            let slat = 0.05;
            let mut z = bz;
            while z < z0 + h {
                p.rect(
                    x0,
                    z,
                    x0 + w,
                    (z + slat * 0.7).min(z0 + h),
                    [0.85, 0.84, 0.8],
                    if lit {
                        scale(lc, 0.8)
                    } else {
                        [0.03, 0.03, 0.03]
                    },
                );
                z += slat;
            }
        }
        _ => {}
    }
    // Mullion (some windows), pot plants on the sill (some).
    if w > 1.0 && rng.chance(0.6) {
        p.rect_d(
            x0 + w * 0.5 - 0.03,
            z0,
            x0 + w * 0.5 + 0.03,
            z0 + h,
            st.frame,
        );
    }
    if rng.chance(0.2) {
        let n = rng.int(1, 3);
        for _ in 0..n {
            let px = x0 + rng.range(0.1, w - 0.2);
            let c: Rgb = [
                rng.range(0.1, 0.9) as f32,
                rng.range(0.3, 0.7) as f32,
                rng.range(0.1, 0.4) as f32,
            ];
            p.rect_d(px, z0 - 0.02, px + 0.18, z0 + 0.2, c);
        }
    }
    if let Some(sc) = st.shutters {
        if rng.chance(0.7) {
            let sw = w * 0.5;
            let sc = scale(sc, rng.range(0.85, 1.1) as f32);
            p.rect_d(x0 - f - sw, z0 - f, x0 - f, z0 + h + f, sc);
            p.rect_d(x0 + w + f, z0 - f, x0 + w + f + sw, z0 + h + f, sc);
            // Louvres.
            let mut z = z0;
            while z < z0 + h {
                p.rect_d(x0 - f - sw, z, x0 - f, z + 0.03, scale(sc, 0.7));
                p.rect_d(x0 + w + f, z, x0 + w + f + sw, z + 0.03, scale(sc, 0.7));
                z += 0.1;
            }
        }
    }
}

/// Pseudo-text: each glyph is 2–4 strokes from a 14-segment-like set, drawn in `c`.
fn glyphs(p: &mut Paint, rng: &mut Rng, x0: f64, z0: f64, w: f64, h: f64, day: Rgb, night: Rgb) {
    let gh = h * 0.7;
    let gw = gh * rng.range(0.55, 0.8);
    let gap = gw * 0.25;
    let n = ((w - gap) / (gw + gap)).floor().max(1.0) as usize;
    let start = x0 + (w - n as f64 * (gw + gap) + gap) * 0.5;
    let zb = z0 + (h - gh) * 0.5;
    let lw = (gh * 0.13 / p.m).max(1.0);
    for i in 0..n {
        if rng.chance(0.1) {
            continue; // a space between words
        }
        let gx = start + i as f64 * (gw + gap);
        let pts = [
            [0.0, 0.0],
            [0.5, 0.0],
            [1.0, 0.0],
            [0.0, 0.5],
            [0.5, 0.5],
            [1.0, 0.5],
            [0.0, 1.0],
            [0.5, 1.0],
            [1.0, 1.0],
        ];
        let k = rng.int(2, 4);
        for _ in 0..k {
            let a = pts[rng.int(0, 8) as usize];
            let b = pts[rng.int(0, 8) as usize];
            let hm = p.h_m();
            let ax = (gx + a[0] * gw) / p.m;
            let ay = (hm - (zb + a[1] * gh)) / p.m;
            let bx = (gx + b[0] * gw) / p.m;
            let by = (hm - (zb + b[1] * gh)) / p.m;
            p.day.line(ax, ay, bx, by, lw, day);
            p.night.line(ax, ay, bx, by, lw, night);
        }
    }
}

/// A shop front: sign band with pseudo-text, awning, display window with goods, door.
fn shop(p: &mut Paint, rng: &mut Rng, st: &Style, x0: f64, w: f64, gh: f64) {
    let sign_bg: Rgb = [
        rng.range(0.05, 0.95) as f32,
        rng.range(0.05, 0.9) as f32,
        rng.range(0.05, 0.9) as f32,
    ];
    let txt: Rgb = if sign_bg.iter().sum::<f32>() > 1.5 {
        [0.05, 0.05, 0.08]
    } else {
        [0.97, 0.95, 0.85]
    };
    let lit = rng.chance(0.8);
    let nbg = if lit {
        scale(sign_bg, 0.7)
    } else {
        scale(sign_bg, 0.05)
    };
    let ntxt = if lit {
        [1.0, 0.95, 0.8]
    } else {
        scale(txt, 0.05)
    };
    let sz0 = gh - 0.95;
    p.rect(x0, sz0, x0 + w, gh - 0.15, sign_bg, nbg);
    glyphs(p, rng, x0 + 0.15, sz0 + 0.05, w - 0.3, 0.7, txt, ntxt);
    // Display window with goods: blobs of colour on shelves behind glass.
    let wz0 = 0.45;
    let wz1 = sz0 - 0.15;
    let glow = lit_colour(rng);
    let nwin = if lit {
        scale(glow, 0.9)
    } else {
        [0.02, 0.02, 0.02]
    };
    p.rect(
        x0,
        0.0,
        x0 + w,
        wz0,
        scale(st.trim, 0.8),
        scale(st.trim, 0.04),
    );
    p.vgrad(
        x0 + 0.1,
        wz0,
        x0 + w - 0.1,
        wz1,
        [0.55, 0.62, 0.7],
        [0.15, 0.15, 0.18],
        Some((nwin, scale(nwin, 0.6))),
    );
    let n_items = (w * 6.0) as usize;
    for _ in 0..n_items {
        let ix = x0 + rng.range(0.2, w - 0.4);
        let iz = wz0 + rng.range(0.05, (wz1 - wz0) * 0.8);
        let (iw, ih) = (rng.range(0.08, 0.35), rng.range(0.08, 0.4));
        let c: Rgb = [rng.f64() as f32, rng.f64() as f32, rng.f64() as f32];
        p.rect(
            ix,
            iz,
            ix + iw,
            iz + ih,
            c,
            if lit {
                mix(c, glow, 0.5)
            } else {
                scale(c, 0.02)
            },
        );
    }
    // Door at a random side.
    let dw = 1.1;
    let dx = if rng.chance(0.5) {
        x0 + 0.2
    } else {
        x0 + w - dw - 0.2
    };
    p.rect(
        dx,
        0.0,
        dx + dw,
        2.3,
        [0.12, 0.13, 0.14],
        if lit {
            scale(glow, 0.7)
        } else {
            [0.01, 0.01, 0.01]
        },
    );
    p.rect_d(
        dx + dw * 0.5 - 0.02,
        0.0,
        dx + dw * 0.5 + 0.02,
        2.3,
        st.frame,
    );
    // Awning (striped) over part of the shops.
    if rng.chance(0.5) {
        let a: Rgb = [
            rng.f64() as f32,
            rng.f64() as f32 * 0.6,
            rng.f64() as f32 * 0.6,
        ];
        let mut x = x0;
        let sw = rng.range(0.25, 0.5);
        let mut k = 0;
        while x < x0 + w {
            let c = if k % 2 == 0 { a } else { [0.95, 0.93, 0.9] };
            p.rect_d(x, sz0 - 0.55, (x + sw).min(x0 + w), sz0 - 0.1, c);
            x += sw;
            k += 1;
        }
    }
}

/// A residential entrance: door with panels, number plate, lamp.
fn entrance(p: &mut Paint, rng: &mut Rng, st: &Style, x0: f64) {
    let dc: Rgb = *rng.pick(&[
        [0.35, 0.2, 0.1],
        [0.1, 0.2, 0.35],
        [0.15, 0.3, 0.15],
        [0.5, 0.1, 0.1],
        [0.2, 0.2, 0.2],
    ]);
    p.rect_d(x0 - 0.15, 0.0, x0 + 1.45, 2.6, st.trim);
    p.rect_d(x0, 0.0, x0 + 1.3, 2.4, dc);
    for k in 0..3 {
        let z = 0.25 + k as f64 * 0.7;
        p.rect_d(x0 + 0.15, z, x0 + 0.55, z + 0.5, scale(dc, 1.3));
        p.rect_d(x0 + 0.75, z, x0 + 1.15, z + 0.5, scale(dc, 1.3));
    }
    p.rect(
        x0 + 1.5,
        1.7,
        x0 + 1.75,
        1.9,
        [0.1, 0.2, 0.6],
        [0.02, 0.04, 0.1],
    );
    // Entrance lamp, lit at night.
    p.rect(
        x0 - 0.45,
        2.2,
        x0 - 0.25,
        2.45,
        [0.9, 0.9, 0.8],
        [1.0, 0.85, 0.55],
    );
}

/// Posters, graffiti or a plaque on an otherwise plain ground-floor stretch.
fn wall_patch(p: &mut Paint, rng: &mut Rng, x0: f64, w: f64) {
    match rng.int(0, 2) {
        0 => {
            let pw = rng.range(0.6, 1.2).min(w);
            let pz = rng.range(0.8, 1.4);
            let bg: Rgb = [rng.f64() as f32, rng.f64() as f32, rng.f64() as f32];
            p.rect_d(x0, pz, x0 + pw, pz + pw * 1.4, bg);
            let n = rng.int(3, 7);
            for _ in 0..n {
                let (a, b) = (rng.range(0.0, pw * 0.8), rng.range(0.0, pw * 1.2));
                let c: Rgb = [rng.f64() as f32, rng.f64() as f32, rng.f64() as f32];
                p.rect_d(
                    x0 + a,
                    pz + b,
                    x0 + a + rng.range(0.05, pw * 0.4),
                    pz + b + rng.range(0.05, 0.3),
                    c,
                );
            }
        }
        1 => {
            let c: Rgb = [rng.f64() as f32, rng.f64() as f32, rng.f64() as f32];
            let hm = p.h_m();
            let mut x = x0;
            let mut z = rng.range(0.5, 1.5);
            let lw = (0.08 / p.m).max(1.0);
            for _ in 0..rng.int(8, 20) {
                let nx = (x + rng.range(0.05, 0.3)).min(x0 + w);
                let nz = (z + rng.range(-0.4, 0.4)).clamp(0.3, 2.2);
                p.day
                    .line(x / p.m, (hm - z) / p.m, nx / p.m, (hm - nz) / p.m, lw, c);
                x = nx;
                z = nz;
            }
        }
        _ => {
            let pz = rng.range(1.4, 1.8);
            p.rect_d(x0, pz, x0 + 0.5, pz + 0.35, [0.7, 0.6, 0.3]);
            p.rect_d(x0 + 0.05, pz + 0.05, x0 + 0.45, pz + 0.3, [0.55, 0.45, 0.2]);
        }
    }
}

/// Paints one wall: `len_m` wide, `eave_m` high up to the eave, plus a gable triangle of
/// `gable_m` above it (0 for none). `street` walls get shops and entrances on the ground floor.
pub fn paint_wall(
    rng: &mut Rng,
    st: &Style,
    len_m: f64,
    eave_m: f64,
    gable_m: f64,
    street: bool,
    texel_m: f64,
) -> Paint {
    let total = eave_m + gable_m;
    let mut p = Paint::new(len_m, total, texel_m, st.base);
    let wseed = rng.next_u64();
    // Base material pattern.
    match st.kind {
        WallKind::Brick => {
            let (bw, bh) = (0.24, 0.075);
            let rows = (total / bh) as i64 + 1;
            for r in 0..rows {
                let off = if r % 2 == 0 { 0.0 } else { bw * 0.5 };
                let mut x = -off;
                while x < len_m {
                    let c = scale(st.base, rng.range(0.8, 1.15) as f32);
                    p.rect_d(
                        x + 0.01,
                        r as f64 * bh + 0.01,
                        x + bw - 0.01,
                        (r + 1) as f64 * bh - 0.005,
                        c,
                    );
                    x += bw;
                }
            }
        }
        WallKind::Concrete => {
            let (pw, ph) = (rng.range(1.2, 3.0), rng.range(1.0, 1.6));
            let mut z = 0.0;
            while z < total {
                let mut x = 0.0;
                while x < len_m {
                    let c = scale(st.base, rng.range(0.88, 1.1) as f32);
                    p.rect_d(x + 0.02, z + 0.02, x + pw - 0.02, z + ph - 0.02, c);
                    x += pw;
                }
                z += ph;
            }
        }
        WallKind::Plaster | WallKind::Glass => {}
    }
    p.grain(
        wseed,
        0.4,
        if st.kind == WallKind::Glass {
            0.04
        } else {
            0.12
        },
    );
    // Grime: darker band at the bottom and vertical streaks under sills are added by grain;
    // here a splash zone.
    let gh = st.ground_h_m.min(eave_m * 0.6);
    let lit_prob = rng.range(0.15, 0.5);
    if st.kind == WallKind::Glass {
        // Curtain wall: panels with individual tint, reflections and lit offices at night.
        let pw = st.win_w_m;
        let ph = st.floor_h_m;
        let nx = (len_m / pw).floor().max(1.0) as usize;
        let x_off = (len_m - nx as f64 * pw) * 0.5;
        let mut z = gh;
        while z + ph <= eave_m + 0.01 {
            for i in 0..nx {
                let x = x_off + i as f64 * pw;
                let t = rng.range(0.7, 1.3) as f32;
                let top = scale(mix(st.base, [0.7, 0.8, 0.9], rng.range(0.0, 0.6) as f32), t);
                let bot = scale(st.base, t * 0.6);
                let lit = rng.chance(lit_prob);
                let lc = lit_colour(rng);
                let n = if lit {
                    (scale(lc, 0.8), scale(lc, 0.6))
                } else {
                    ([0.02, 0.025, 0.03], [0.01, 0.01, 0.015])
                };
                p.vgrad(
                    x + 0.05,
                    z + 0.35,
                    x + pw - 0.05,
                    z + ph - 0.05,
                    top,
                    bot,
                    Some(n),
                );
                if lit && rng.chance(0.5) {
                    // Office furniture silhouettes.
                    let fx = x + rng.range(0.1, pw * 0.6);
                    p.rect(
                        fx,
                        z + 0.35,
                        fx + rng.range(0.3, 0.8),
                        z + 1.1,
                        scale(top, 0.5),
                        scale(lc, 0.3),
                    );
                }
            }
            p.rect_d(0.0, z, len_m, z + 0.35, scale(st.frame, 0.9));
            z += ph;
        }
        // Vertical mullions.
        for i in 0..=nx {
            let x = x_off + i as f64 * pw;
            p.rect_d(x - 0.05, gh, x + 0.05, eave_m, st.frame);
        }
    } else {
        // Floor bands and punched windows with per-window variation.
        let nb = ((len_m - 0.8) / st.bay_m).floor().max(0.0) as usize;
        let x_off = (len_m - nb as f64 * st.bay_m) * 0.5;
        let mut z = gh;
        let mut floor = 0;
        while z + st.floor_h_m <= eave_m + 0.05 {
            p.rect_d(0.0, z - 0.12, len_m, z + 0.05, st.trim);
            let sill = z + (st.floor_h_m - st.win_h_m) * 0.55;
            let balcony_floor = st.balconies && floor % 2 == 1;
            for i in 0..nb {
                if rng.chance(0.04) {
                    continue; // a blind bay
                }
                let ww = st.win_w_m * rng.range(0.95, 1.05);
                let x = x_off + i as f64 * st.bay_m + (st.bay_m - ww) * 0.5;
                if balcony_floor && i % 3 == 1 {
                    // French door with a railing band.
                    window(
                        &mut p,
                        rng,
                        st,
                        x,
                        z + 0.1,
                        ww,
                        st.floor_h_m - 0.5,
                        lit_prob,
                    );
                    let rc = scale(st.frame, 0.6);
                    p.rect_d(x - 0.4, z + 0.05, x + ww + 0.4, z + 0.15, rc);
                    p.rect_d(x - 0.4, z + 1.0, x + ww + 0.4, z + 1.08, rc);
                    let mut bx = x - 0.4;
                    while bx < x + ww + 0.4 {
                        p.rect_d(bx, z + 0.1, bx + 0.025, z + 1.0, rc);
                        bx += 0.12;
                    }
                } else {
                    window(&mut p, rng, st, x, sill, ww, st.win_h_m, lit_prob);
                }
            }
            z += st.floor_h_m;
            floor += 1;
        }
        // Cornice under the eave.
        p.rect_d(0.0, eave_m - 0.3, len_m, eave_m, scale(st.trim, 0.85));
    }
    // Ground floor.
    p.rect_d(0.0, 0.0, len_m, 0.35, scale(st.base, 0.6));
    let mut x = rng.range(0.3, 1.5);
    while x < len_m - 1.5 {
        let room = len_m - x - 0.3;
        let k = rng.f64();
        if street && k < 0.45 && room > 3.0 {
            let w = rng.range(3.0, 7.5).min(room);
            shop(&mut p, rng, st, x, w, gh);
            x += w + rng.range(0.3, 1.2);
        } else if k < 0.65 && room > 2.0 {
            entrance(&mut p, rng, st, x);
            x += 2.0 + rng.range(0.5, 1.5);
        } else if k < 0.85 && room > 1.5 {
            let ww = rng.range(0.9, 1.6).min(room);
            window(
                &mut p,
                rng,
                st,
                x,
                1.0,
                ww,
                (gh - 1.6).max(1.0),
                lit_prob * 0.5,
            );
            x += ww + rng.range(0.6, 1.5);
        } else {
            let w = rng.range(0.8, 2.5).min(room);
            wall_patch(&mut p, rng, x, w);
            x += w + 0.3;
        }
    }
    // Drainpipe at a random position.
    if rng.chance(0.6) {
        let dx = rng.range(0.2, len_m - 0.2);
        p.rect_d(dx, 0.0, dx + 0.1, eave_m, scale(st.trim, 0.5));
    }
    // Gable: plain with a round attic window.
    if gable_m > 0.5 {
        let cx = len_m * 0.5;
        let cz = eave_m + gable_m * 0.35;
        let r = (gable_m * 0.18).min(0.6);
        let hm = p.h_m();
        p.day
            .disc(cx / p.m, (hm - cz) / p.m, (r + 0.08) / p.m, st.frame);
        p.day
            .disc(cx / p.m, (hm - cz) / p.m, r / p.m, [0.15, 0.17, 0.2]);
        if rng.chance(lit_prob) {
            p.night
                .disc(cx / p.m, (hm - cz) / p.m, r / p.m, lit_colour(rng));
        }
    }
    p
}

/// Flat-roof texture: gravel or membrane, parapet border, skylights and solar panels.
pub fn paint_flat_roof(rng: &mut Rng, st: &Style, w_m: f64, h_m: f64, texel_m: f64) -> Paint {
    let base: Rgb = *rng.pick(&[
        [0.5, 0.5, 0.48],
        [0.35, 0.35, 0.36],
        [0.6, 0.58, 0.52],
        [0.42, 0.4, 0.38],
    ]);
    let mut p = Paint::new(w_m, h_m, texel_m, base);
    let s = rng.next_u64();
    p.grain(s, 0.5, 0.18);
    let b = 0.4;
    let tc = scale(st.trim, 0.9);
    p.rect_d(0.0, 0.0, w_m, b, tc);
    p.rect_d(0.0, h_m - b, w_m, h_m, tc);
    p.rect_d(0.0, 0.0, b, h_m, tc);
    p.rect_d(w_m - b, 0.0, w_m, h_m, tc);
    for _ in 0..rng.int(1, 5) {
        let (pw, ph) = (rng.range(1.0, 3.5), rng.range(1.0, 3.0));
        let (x, z) = (
            rng.range(b, (w_m - pw - b).max(b)),
            rng.range(b, (h_m - ph - b).max(b)),
        );
        if rng.chance(0.5) {
            // Solar panel array.
            p.rect_d(x, z, x + pw, z + ph, [0.1, 0.14, 0.3]);
            let mut xx = x;
            while xx < x + pw {
                p.rect_d(xx, z, xx + 0.03, z + ph, [0.7, 0.7, 0.75]);
                xx += 0.5;
            }
        } else {
            p.rect(x, z, x + pw, z + ph, [0.75, 0.85, 0.9], [0.4, 0.35, 0.2]);
            p.rect_d(
                x + 0.1,
                z + 0.1,
                x + pw - 0.1,
                z + ph - 0.1,
                [0.35, 0.45, 0.5],
            );
        }
    }
    p
}

/// Pitched-roof slope texture: rows of tiles with per-tile tint.
pub fn paint_slope(rng: &mut Rng, st: &Style, w_m: f64, h_m: f64, texel_m: f64) -> Paint {
    let mut p = Paint::new(w_m, h_m, texel_m, st.roof);
    let (tw, th) = (rng.range(0.25, 0.35), rng.range(0.3, 0.4));
    let rows = (h_m / th) as i64 + 1;
    for r in 0..rows {
        let off = if r % 2 == 0 { 0.0 } else { tw * 0.5 };
        let mut x = -off;
        while x < w_m {
            let c = scale(st.roof, rng.range(0.75, 1.2) as f32);
            p.rect_d(
                x + 0.015,
                r as f64 * th + 0.02,
                x + tw - 0.015,
                (r + 1) as f64 * th,
                c,
            );
            x += tw;
        }
    }
    let s = rng.next_u64();
    p.grain(s, 1.5, 0.15);
    // Dormer-like patch and a chimney shadow make slopes individual.
    if rng.chance(0.5) {
        let x = rng.range(0.5, (w_m - 2.0).max(0.6));
        p.rect_d(x, h_m * 0.3, x + 1.4, h_m * 0.6, [0.3, 0.33, 0.4]);
    }
    p
}
