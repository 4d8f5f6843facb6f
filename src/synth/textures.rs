//! Float RGB canvases to paint procedural textures on, a shelf packer for texture atlases, and
//! the image operations that turn DETAIL textures into MAP-like ones (downsample, blur, white
//! balance).

use super::noise;
use crate::mesh::TextureImage;

/// RGB colour, components in [0, 1] (sRGB-encoded values; we paint, not light, here).
pub type Rgb = [f32; 3];

/// Mixes two colours, `t = 0` gives `a`.
pub fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// Scales a colour.
pub fn scale(a: Rgb, s: f32) -> Rgb {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// A float RGB image, row 0 at the top.
#[derive(Clone, Debug)]
pub struct Canvas {
    pub w: usize,
    pub h: usize,
    pub px: Vec<Rgb>,
}

impl Canvas {
    /// A `w × h` canvas filled with `c`.
    pub fn new(w: usize, h: usize, c: Rgb) -> Self {
        Canvas {
            w,
            h,
            px: vec![c; w * h],
        }
    }

    /// Pixel at (x, y), clamped to the border.
    #[inline]
    pub fn get(&self, x: i64, y: i64) -> Rgb {
        let xx = x.clamp(0, self.w as i64 - 1) as usize;
        let yy = y.clamp(0, self.h as i64 - 1) as usize;
        self.px[yy * self.w + xx]
    }

    /// Sets (x, y) when inside.
    #[inline]
    pub fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            self.px[y as usize * self.w + x as usize] = c;
        }
    }

    /// Pixel bounds of a rectangle given in pixels (x0, y0)–(x1, y1), clipped.
    fn clip(&self, x0: f64, y0: f64, x1: f64, y1: f64) -> (usize, usize, usize, usize) {
        let cx = |v: f64| (v.round().max(0.0) as usize).min(self.w);
        let cy = |v: f64| (v.round().max(0.0) as usize).min(self.h);
        let (a, b) = (cx(x0.min(x1)), cx(x0.max(x1)));
        let (c, d) = (cy(y0.min(y1)), cy(y0.max(y1)));
        (a, c, b, d)
    }

    /// Fills a rectangle (pixel coordinates, half-open after rounding).
    pub fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        let (a, b, cc, d) = self.clip(x0, y0, x1, y1);
        for y in b..d {
            for x in a..cc {
                self.px[y * self.w + x] = c;
            }
        }
    }

    /// Blends `c` over a rectangle with opacity `alpha`.
    pub fn blend_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb, alpha: f32) {
        let (a, b, cc, d) = self.clip(x0, y0, x1, y1);
        for y in b..d {
            for x in a..cc {
                let p = &mut self.px[y * self.w + x];
                *p = mix(*p, c, alpha);
            }
        }
    }

    /// Fills a rectangle with a vertical gradient from `top` to `bottom`.
    pub fn vgradient(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, top: Rgb, bottom: Rgb) {
        let (a, b, cc, d) = self.clip(x0, y0, x1, y1);
        let n = (d - b).max(1) as f32;
        for y in b..d {
            let c = mix(top, bottom, (y - b) as f32 / n);
            for x in a..cc {
                self.px[y * self.w + x] = c;
            }
        }
    }

    /// Draws a line segment of width `w_px` (pixel coordinates).
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, w_px: f64, c: Rgb) {
        let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt();
        let steps = (len * 1.5).ceil().max(1.0) as usize;
        let r = (w_px * 0.5).max(0.5);
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            let x = x0 + (x1 - x0) * t;
            let y = y0 + (y1 - y0) * t;
            self.rect(x - r, y - r, x + r, y + r, c);
        }
    }

    /// Fills a disc.
    pub fn disc(&mut self, cx: f64, cy: f64, r: f64, c: Rgb) {
        let (a, b, cc, d) = self.clip(cx - r, cy - r, cx + r + 1.0, cy + r + 1.0);
        for y in b..d {
            for x in a..cc {
                let dx = x as f64 + 0.5 - cx;
                let dy = y as f64 + 0.5 - cy;
                if dx * dx + dy * dy <= r * r {
                    self.px[y * self.w + x] = c;
                }
            }
        }
    }

    /// Multiplies every pixel of a rectangle by `1 + amp·fbm` (grain, stains). `cell_px` is
    /// the noise feature size in pixels; `(ox, oy)` offsets the noise so regions differ.
    #[allow(clippy::too_many_arguments)]
    pub fn grain(
        &mut self,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
        seed: u64,
        cell_px: f64,
        amp: f32,
        octaves: u32,
    ) {
        let (a, b, cc, d) = self.clip(x0, y0, x1, y1);
        let inv = 1.0 / cell_px.max(0.5);
        for y in b..d {
            for x in a..cc {
                let n = noise::fbm(seed, x as f64 * inv, y as f64 * inv, octaves) as f32;
                let s = 1.0 + amp * n * 2.0;
                let p = &mut self.px[y * self.w + x];
                *p = scale(*p, s);
            }
        }
    }

    /// Box-downsamples by an integer factor.
    pub fn downsample(&self, f: usize) -> Canvas {
        let f = f.max(1);
        let (w, h) = ((self.w / f).max(1), (self.h / f).max(1));
        let mut out = Canvas::new(w, h, [0.0; 3]);
        let norm = 1.0 / (f * f) as f32;
        for y in 0..h {
            for x in 0..w {
                let mut s = [0.0f32; 3];
                for dy in 0..f {
                    for dx in 0..f {
                        let p = self.get((x * f + dx) as i64, (y * f + dy) as i64);
                        s[0] += p[0];
                        s[1] += p[1];
                        s[2] += p[2];
                    }
                }
                out.px[y * w + x] = scale(s, norm);
            }
        }
        out
    }

    /// Separable Gaussian blur with standard deviation `sigma` pixels (border clamped).
    pub fn blur(&self, sigma: f64) -> Canvas {
        if sigma <= 0.05 {
            return self.clone();
        }
        let r = (sigma * 2.5).ceil() as i64;
        let k: Vec<f32> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
            .collect();
        let ks: f32 = k.iter().sum();
        let k: Vec<f32> = k.iter().map(|v| v / ks).collect();
        let mut tmp = Canvas::new(self.w, self.h, [0.0; 3]);
        for y in 0..self.h {
            for x in 0..self.w {
                let mut s = [0.0f32; 3];
                for (j, kv) in k.iter().enumerate() {
                    let p = self.get(x as i64 + j as i64 - r, y as i64);
                    s[0] += kv * p[0];
                    s[1] += kv * p[1];
                    s[2] += kv * p[2];
                }
                tmp.px[y * self.w + x] = s;
            }
        }
        let mut out = Canvas::new(self.w, self.h, [0.0; 3]);
        for y in 0..self.h {
            for x in 0..self.w {
                let mut s = [0.0f32; 3];
                for (j, kv) in k.iter().enumerate() {
                    let p = tmp.get(x as i64, y as i64 + j as i64 - r);
                    s[0] += kv * p[0];
                    s[1] += kv * p[1];
                    s[2] += kv * p[2];
                }
                out.px[y * self.w + x] = s;
            }
        }
        out
    }

    /// Copies `src` to (x, y) and replicates its border `pad` pixels outwards (so bilinear and
    /// mip sampling near a region's edge does not bleed in a neighbour).
    pub fn blit_padded(&mut self, src: &Canvas, x: usize, y: usize, pad: usize) {
        let p = pad as i64;
        for yy in -p..(src.h as i64 + p) {
            for xx in -p..(src.w as i64 + p) {
                self.set(x as i64 + xx, y as i64 + yy, src.get(xx, yy));
            }
        }
    }

    /// Applies `f` to every pixel.
    pub fn map(&mut self, f: impl Fn(Rgb) -> Rgb) {
        for p in &mut self.px {
            *p = f(*p);
        }
    }

    /// Converts to an RGB8 texture (values clamped to [0, 1]).
    pub fn to_texture(&self, name: &str) -> TextureImage {
        let mut rgb = Vec::with_capacity(self.w * self.h * 3);
        for p in &self.px {
            for c in p {
                rgb.push((c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
            }
        }
        TextureImage {
            name: name.to_string(),
            width: self.w as u32,
            height: self.h as u32,
            rgb,
        }
    }
}

/// A region of an atlas: atlas index and pixel rectangle (without padding).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Region {
    pub atlas: usize,
    pub x: usize,
    pub y: usize,
    pub w: usize,
    pub h: usize,
}

/// Shelf packer: regions are laid left to right in rows ("shelves"); a new atlas is opened
/// when one is full. Deterministic (depends only on the order of requests).
#[derive(Clone, Debug)]
pub struct AtlasSet {
    pub size: usize,
    pub pad: usize,
    /// Pages as RGB8 (f32 pages of a whole town would not fit the memory budget).
    pub atlases: Vec<TextureImage>,
    cursor_x: usize,
    cursor_y: usize,
    shelf_h: usize,
}

impl AtlasSet {
    /// Atlases of `size × size` with `pad` pixels of border replication around each region.
    /// `pad` should be even so a 2× downsample keeps regions on whole pixels.
    pub fn new(size: usize, pad: usize) -> Self {
        AtlasSet {
            size,
            pad,
            atlases: Vec::new(),
            cursor_x: 0,
            cursor_y: 0,
            shelf_h: 0,
        }
    }

    /// Places `src` (clamped to fit) and returns its region.
    pub fn add(&mut self, src: &Canvas) -> Region {
        let p = self.pad;
        // Round sizes up to even so a 2x downsampled atlas maps regions exactly.
        let w = (src.w.min(self.size - 2 * p) + 1) & !1;
        let h = (src.h.min(self.size - 2 * p) + 1) & !1;
        let (ow, oh) = (w + 2 * p, h + 2 * p);
        if self.atlases.is_empty() {
            self.open();
        }
        if self.cursor_x + ow > self.size {
            self.cursor_x = 0;
            self.cursor_y += self.shelf_h;
            self.shelf_h = 0;
        }
        if self.cursor_y + oh > self.size {
            self.open();
        }
        let (x, y) = (self.cursor_x + p, self.cursor_y + p);
        let atlas = self.atlases.len() - 1;
        let fitted = if src.w != w || src.h != h {
            resample(src, w, h)
        } else {
            src.clone()
        };
        blit_u8(&mut self.atlases[atlas], &fitted, x, y, p);
        self.cursor_x += ow;
        self.shelf_h = self.shelf_h.max(oh);
        Region { atlas, x, y, w, h }
    }

    fn open(&mut self) {
        let n = self.atlases.len();
        self.atlases.push(
            Canvas::new(self.size, self.size, [0.5, 0.5, 0.5]).to_texture(&format!("atlas{n}")),
        );
        self.cursor_x = 0;
        self.cursor_y = 0;
        self.shelf_h = 0;
    }

    /// OBJ texture coordinates (u right, v up) of local point (s, t) of a region, where s runs
    /// left → right and t bottom → top over the region, both in [0, 1].
    pub fn uv(&self, r: &Region, s: f64, t: f64) -> [f32; 2] {
        let n = self.size as f64;
        let u = (r.x as f64 + s * r.w as f64) / n;
        let v = 1.0 - (r.y as f64 + (1.0 - t) * r.h as f64) / n;
        [u as f32, v as f32]
    }
}

/// Copies `src` into an RGB8 page at (x, y) with `pad` pixels of border replication.
fn blit_u8(page: &mut TextureImage, src: &Canvas, x: usize, y: usize, pad: usize) {
    let p = pad as i64;
    let (pw, ph) = (page.width as i64, page.height as i64);
    for yy in -p..(src.h as i64 + p) {
        let ty = y as i64 + yy;
        if ty < 0 || ty >= ph {
            continue;
        }
        for xx in -p..(src.w as i64 + p) {
            let tx = x as i64 + xx;
            if tx < 0 || tx >= pw {
                continue;
            }
            let c = src.get(xx, yy);
            let o = ((ty * pw + tx) * 3) as usize;
            for k in 0..3 {
                page.rgb[o + k] = (c[k].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            }
        }
    }
}

/// A float canvas from an RGB8 texture.
pub fn canvas_of(t: &TextureImage) -> Canvas {
    let px = t
        .rgb
        .chunks_exact(3)
        .map(|c| {
            [
                c[0] as f32 / 255.0,
                c[1] as f32 / 255.0,
                c[2] as f32 / 255.0,
            ]
        })
        .collect();
    Canvas {
        w: t.width as usize,
        h: t.height as usize,
        px,
    }
}

/// Nearest-neighbour resample (only used when a region had to be clamped or evened).
pub fn resample(src: &Canvas, w: usize, h: usize) -> Canvas {
    let mut out = Canvas::new(w, h, [0.0; 3]);
    for y in 0..h {
        for x in 0..w {
            let sx = ((x as f64 + 0.5) * src.w as f64 / w as f64) as i64;
            let sy = ((y as f64 + 0.5) * src.h as f64 / h as f64) as i64;
            out.px[y * w + x] = src.get(sx, sy);
        }
    }
    out
}

/// The MAP look of a DETAIL texture: half resolution, slightly blurred, another white balance
/// and tone curve (what an aerial photogrammetry texture looks like next to a ground photo).
pub fn photogrammetry_look(src: &Canvas, blur_sigma_px: f64) -> Canvas {
    let mut c = src.downsample(2).blur(blur_sigma_px);
    c.map(|p| {
        let wb = [p[0] * 1.07 + 0.015, p[1] * 1.0 + 0.01, p[2] * 0.88 + 0.02];
        // Mild contrast loss and lift of the shadows (haze, auto exposure of the aerial survey).
        [
            wb[0].powf(0.92) * 0.95,
            wb[1].powf(0.92) * 0.95,
            wb[2].powf(0.92) * 0.95,
        ]
    });
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atlas_regions_do_not_overlap_and_uvs_map_inside() {
        let mut a = AtlasSet::new(256, 2);
        let mut regions = Vec::new();
        for i in 0..30 {
            let c = Canvas::new(20 + i * 3, 10 + (i * 7) % 40, [i as f32 / 30.0, 0.0, 0.0]);
            regions.push(a.add(&c));
        }
        for (i, r) in regions.iter().enumerate() {
            assert!(r.x + r.w + 2 <= 256 && r.y + r.h + 2 <= 256);
            for q in &regions[i + 1..] {
                if q.atlas == r.atlas {
                    let sep = q.x >= r.x + r.w + 4
                        || r.x >= q.x + q.w + 4
                        || q.y >= r.y + r.h + 4
                        || r.y >= q.y + q.h + 4;
                    assert!(sep, "{r:?} {q:?}");
                }
            }
            let uv = a.uv(r, 0.0, 1.0);
            assert!((uv[0] as f64 - r.x as f64 / 256.0).abs() < 1e-6);
            assert!((uv[1] as f64 - (1.0 - r.y as f64 / 256.0)).abs() < 1e-6);
        }
    }

    #[test]
    fn downsample_blur_preserve_mean() {
        let mut c = Canvas::new(16, 16, [0.2, 0.4, 0.6]);
        c.rect(0.0, 0.0, 8.0, 16.0, [1.0, 1.0, 1.0]);
        let m = |c: &Canvas| c.px.iter().map(|p| p[0]).sum::<f32>() / c.px.len() as f32;
        let d = c.downsample(2);
        assert_eq!((d.w, d.h), (8, 8));
        assert!((m(&d) - m(&c)).abs() < 1e-5);
        assert!((m(&c.blur(1.0)) - m(&c)).abs() < 1e-3);
    }
}
