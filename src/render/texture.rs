//! Mip-mapped RGB8 textures: level 0 is the mesh's own image (not copied), levels 1.. are 2×2
//! box-filtered halvings. Sampling is bilinear within a level and linear between the two levels
//! around the requested level of detail (trilinear), with repeat addressing as OBJ expects.

use crate::mesh::TextureImage;

/// One reduced level.
#[derive(Clone, Debug)]
pub struct Level {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// The reduced levels (1, 2, …, down to 1×1) of one texture.
#[derive(Clone, Debug, Default)]
pub struct MipChain {
    pub levels: Vec<Level>,
}

#[derive(Clone, Copy)]
struct View<'a> {
    w: usize,
    h: usize,
    rgb: &'a [u8],
}

impl MipChain {
    /// Builds the chain for `tex` (which must hold `width*height*3` bytes).
    pub fn build(tex: &TextureImage) -> MipChain {
        let mut levels: Vec<Level> = Vec::new();
        let (mut w, mut h) = (tex.width as usize, tex.height as usize);
        if w == 0 || h == 0 || tex.rgb.len() != w * h * 3 {
            return MipChain::default();
        }
        while w > 1 || h > 1 {
            let src: &[u8] = levels.last().map(|l| &l.rgb[..]).unwrap_or(&tex.rgb);
            let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
            let mut out = vec![0u8; nw * nh * 3];
            for y in 0..nh {
                let y0 = (2 * y).min(h - 1);
                let y1 = (2 * y + 1).min(h - 1);
                for x in 0..nw {
                    let x0 = (2 * x).min(w - 1);
                    let x1 = (2 * x + 1).min(w - 1);
                    for c in 0..3 {
                        let s = src[(y0 * w + x0) * 3 + c] as u32
                            + src[(y0 * w + x1) * 3 + c] as u32
                            + src[(y1 * w + x0) * 3 + c] as u32
                            + src[(y1 * w + x1) * 3 + c] as u32;
                        out[(y * nw + x) * 3 + c] = ((s + 2) / 4) as u8;
                    }
                }
            }
            levels.push(Level { width: nw as u32, height: nh as u32, rgb: out });
            w = nw;
            h = nh;
        }
        MipChain { levels }
    }

    /// Bytes held by the reduced levels.
    pub fn bytes(&self) -> usize {
        self.levels.iter().map(|l| l.rgb.len()).sum()
    }

    fn view<'a>(&'a self, base: &'a TextureImage, level: usize) -> View<'a> {
        if level == 0 || self.levels.is_empty() {
            View { w: base.width as usize, h: base.height as usize, rgb: &base.rgb }
        } else {
            let l = &self.levels[(level - 1).min(self.levels.len() - 1)];
            View { w: l.width as usize, h: l.height as usize, rgb: &l.rgb }
        }
    }

    /// Samples at texture coordinates (u right, v up) with level of detail `lod` (log2 of the
    /// texels per pixel at level 0; ≤ 0 means full resolution). `trilinear` blends the two
    /// levels around `lod`; otherwise the nearest level is sampled bilinearly. Returns RGB in
    /// 0..=255 as f32.
    #[inline(always)]
    pub fn sample(&self, base: &TextureImage, u: f32, v: f32, lod: f32, trilinear: bool) -> [f32; 3] {
        let max_level = self.levels.len() as f32;
        let lod = if lod.is_finite() { lod.clamp(0.0, max_level) } else { 0.0 };
        if !trilinear {
            return bilinear(self.view(base, (lod + 0.5) as usize), u, v);
        }
        let l0 = lod as usize as f32; // lod ≥ 0: truncation is floor
        let f = lod - l0;
        let a = bilinear(self.view(base, l0 as usize), u, v);
        if f < 1.0 / 64.0 || l0 >= max_level {
            return a;
        }
        let b = bilinear(self.view(base, l0 as usize + 1), u, v);
        [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])]
    }
}

/// Floor of a finite f32 as i32 (saturating), without a libm call.
#[inline(always)]
fn floor_i(x: f32) -> i32 {
    let t = x as i32;
    t - ((t as f32) > x) as i32
}

#[inline(always)]
fn bilinear(t: View<'_>, u: f32, v: f32) -> [f32; 3] {
    if t.w == 0 || t.h == 0 {
        return [0.0; 3];
    }
    // Repeat addressing: bring (u, v) into [0, 1) first so the texel maths stays in small
    // integers. Row 0 of the image is the top (v = 1); texel centres at half-integers.
    let (u, v) = if u.is_finite() && v.is_finite() { (u, v) } else { (0.0, 0.0) };
    let u = u - floor_i(u.clamp(-1e6, 1e6)) as f32;
    let v = v - floor_i(v.clamp(-1e6, 1e6)) as f32;
    let x = u * t.w as f32 - 0.5;
    let y = (1.0 - v) * t.h as f32 - 0.5;
    let xi = floor_i(x);
    let yi = floor_i(y);
    let fx = x - xi as f32;
    let fy = y - yi as f32;
    let (w, h) = (t.w as i32, t.h as i32);
    let wrap = |i: i32, n: i32| -> usize {
        (if i < 0 {
            i + n
        } else if i >= n {
            i - n
        } else {
            i
        }) as usize
    };
    let x0 = wrap(xi, w);
    let x1 = wrap(xi + 1, w);
    let y0 = wrap(yi, h);
    let y1 = wrap(yi + 1, h);
    let px = |xx: usize, yy: usize| -> [f32; 3] {
        let i = (yy * t.w + xx) * 3;
        match t.rgb.get(i..i + 3) {
            Some(p) => [p[0] as f32, p[1] as f32, p[2] as f32],
            None => [0.0; 3],
        }
    };
    let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
    let mut out = [0.0; 3];
    for k in 0..3 {
        let top = a[k] + fx * (b[k] - a[k]);
        let bot = c[k] + fx * (d[k] - c[k]);
        out[k] = top + fy * (bot - top);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn checker(n: u32) -> TextureImage {
        let mut rgb = Vec::new();
        for y in 0..n {
            for x in 0..n {
                let c = if (x + y) % 2 == 0 { 255 } else { 0 };
                rgb.extend_from_slice(&[c, 0, 255 - c]);
            }
        }
        TextureImage { name: "checker".into(), width: n, height: n, rgb }
    }

    #[test]
    fn levels_halve_and_average() {
        let t = checker(8);
        let m = MipChain::build(&t);
        assert_eq!(m.levels.len(), 3);
        assert_eq!((m.levels[0].width, m.levels[2].width), (4, 1));
        // A 1-texel checker averages to mid grey-ish at every reduced level.
        for l in &m.levels {
            assert!(l.rgb.chunks(3).all(|p| p[0] == 128 && p[2] == 128), "{:?}", &l.rgb[..3]);
        }
        // Odd sizes do not panic and end at 1×1.
        let odd = TextureImage { name: String::new(), width: 5, height: 3, rgb: vec![7; 45] };
        let m = MipChain::build(&odd);
        assert_eq!(m.levels.last().map(|l| (l.width, l.height)), Some((1, 1)));
    }

    #[test]
    fn sampling_hits_texel_centres_and_blends_levels() {
        let t = checker(8);
        let m = MipChain::build(&t);
        // Texel (0, 0) is the top-left texel: u = 0.5/8, v = 1 − 0.5/8.
        let c = m.sample(&t, 0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.0, false);
        assert_eq!(c, [255.0, 0.0, 0.0]);
        let c = m.sample(&t, 1.5 / 8.0, 1.0 - 0.5 / 8.0, 0.0, false);
        assert_eq!(c, [0.0, 0.0, 255.0]);
        // Between two texels: the mean.
        let c = m.sample(&t, 1.0 / 8.0, 1.0 - 0.5 / 8.0, 0.0, false);
        assert!((c[0] - 127.5).abs() < 1e-3);
        // Far away (lod 1 and beyond): grey, no aliasing.
        let c = m.sample(&t, 0.5 / 8.0, 1.0 - 0.5 / 8.0, 2.0, false);
        assert!((c[0] - 128.0).abs() < 1e-3);
        // Half-way to level 1 is half-way in value.
        let c = m.sample(&t, 0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.5, true);
        assert!((c[0] - (255.0 + 128.0) / 2.0).abs() < 1e-3);
        // Repeat addressing and non-finite input stay in range.
        // Nearest-level sampling: lod 0.4 stays on level 0, lod 0.6 reads level 1.
        assert_eq!(m.sample(&t, 0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.4, false), [255.0, 0.0, 0.0]);
        assert_eq!(m.sample(&t, 0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.6, false)[0], 128.0);
        let c = m.sample(&t, 1.0 + 0.5 / 8.0, 2.0 - 0.5 / 8.0, 0.0, false);
        assert_eq!(c, [255.0, 0.0, 0.0]);
        let c = m.sample(&t, f32::NAN, 0.0, f32::NAN, false);
        assert!(c.iter().all(|v| (0.0..=255.0).contains(v)));
    }
}
