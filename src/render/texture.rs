//! Mip-mapped textures: every level (0 = the mesh's image) stored as one packed `u32` per texel
//! (`R | G << 8 | B << 16`), levels 1.. being 2×2 box-filtered halvings. Sampling is bilinear
//! within a level in 8.8 fixed point (two channels per integer multiply), on the level nearest
//! the requested level of detail or blended between the two around it (trilinear), with repeat
//! addressing as OBJ expects.
//!
//! Packed texels make a bilinear sample four aligned loads instead of twelve byte loads, and the
//! integer blend avoids int↔float conversions; the price is a copy of level 0 (4 bytes a texel).

use crate::mesh::TextureImage;

/// Most levels a chain can have (a 2³¹-texel side halves 31 times).
pub(crate) const MAX_LEVELS: usize = 32;

/// One level's size and where its texels start in [`MipChain::texels`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Level {
    pub width: u32,
    pub height: u32,
    pub offset: u32,
}

/// All levels (0, 1, …, down to 1×1) of one texture, stored one after the other in one buffer
/// (row 0 of each at the top, v = 1), with the per-level figures sampling needs in small
/// fixed-size tables so a lane's level is an index rather than a branch.
#[derive(Clone, Debug)]
pub struct MipChain {
    pub levels: Vec<Level>,
    pub texels: Vec<u32>,
    pub(crate) w: [i32; MAX_LEVELS],
    pub(crate) h: [i32; MAX_LEVELS],
    pub(crate) off: [u32; MAX_LEVELS],
    /// `width · 256` and `height · 256`: texture coordinates to 8.8 fixed-point texels.
    pub(crate) wf: [f32; MAX_LEVELS],
    pub(crate) hf: [f32; MAX_LEVELS],
}

impl Default for MipChain {
    fn default() -> Self {
        MipChain {
            levels: Vec::new(),
            texels: Vec::new(),
            w: [1; MAX_LEVELS],
            h: [1; MAX_LEVELS],
            off: [0; MAX_LEVELS],
            wf: [256.0; MAX_LEVELS],
            hf: [256.0; MAX_LEVELS],
        }
    }
}

/// Packs an RGB triple.
#[inline(always)]
pub fn pack(rgb: [u8; 3]) -> u32 {
    rgb[0] as u32 | (rgb[1] as u32) << 8 | (rgb[2] as u32) << 16
}

/// Unpacks to RGB.
#[inline(always)]
pub fn unpack(p: u32) -> [u8; 3] {
    [p as u8, (p >> 8) as u8, (p >> 16) as u8]
}

impl MipChain {
    /// Builds the chain for `tex` (which must hold `width*height*3` bytes and fewer than 2³⁰
    /// texels, so every texel index of the chain fits an i32; otherwise the chain is empty and
    /// samples are black).
    pub fn build(tex: &TextureImage) -> MipChain {
        let (mut w, mut h) = (tex.width as usize, tex.height as usize);
        if w == 0 || h == 0 || tex.rgb.len() != w * h * 3 || w * h >= 1 << 30 {
            return MipChain::default();
        }
        let mut texels: Vec<u32> = Vec::with_capacity(w * h + w * h / 2 + 64);
        texels.extend(tex.rgb.chunks_exact(3).map(|p| pack([p[0], p[1], p[2]])));
        let mut levels = vec![Level { width: w as u32, height: h as u32, offset: 0 }];
        while w > 1 || h > 1 {
            let src = texels.len() - w * h;
            let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
            let dst = texels.len();
            for y in 0..nh {
                let r0 = src + (2 * y).min(h - 1) * w;
                let r1 = src + (2 * y + 1).min(h - 1) * w;
                for x in 0..nw {
                    let x0 = (2 * x).min(w - 1);
                    let x1 = (2 * x + 1).min(w - 1);
                    let (a, b, c, d) = (texels[r0 + x0], texels[r0 + x1], texels[r1 + x0], texels[r1 + x1]);
                    let mut p = 0u32;
                    for s in [0, 8, 16] {
                        let sum = (a >> s & 255) + (b >> s & 255) + (c >> s & 255) + (d >> s & 255);
                        p |= ((sum + 2) / 4) << s;
                    }
                    texels.push(p);
                }
            }
            levels.push(Level { width: nw as u32, height: nh as u32, offset: dst as u32 });
            w = nw;
            h = nh;
        }
        texels.shrink_to_fit();
        let mut m = MipChain { levels, texels, ..MipChain::default() };
        for k in 0..MAX_LEVELS {
            // Levels past the last repeat it, so a clamped index is always a valid level.
            let l = m.levels[k.min(m.levels.len() - 1)];
            m.w[k] = l.width as i32;
            m.h[k] = l.height as i32;
            m.off[k] = l.offset;
            m.wf[k] = l.width as f32 * 256.0;
            m.hf[k] = l.height as f32 * 256.0;
        }
        m
    }

    /// Bytes held by the levels (level 0 included).
    pub fn bytes(&self) -> usize {
        self.texels.capacity() * 4
    }

    /// Texels of level 0 (`width · height`), 0 for an empty chain.
    pub fn base_texels(&self) -> f32 {
        self.levels.first().map_or(0.0, |l| l.width as f32 * l.height as f32)
    }

    /// Samples at texture coordinates (u right, v up) with level of detail `lod` (log2 of the
    /// texels per pixel at level 0; ≤ 0 means full resolution). `trilinear` blends the two
    /// levels around `lod`; otherwise the nearest level is sampled bilinearly. Returns a packed
    /// texel (see [`pack`]).
    #[inline(always)]
    pub fn sample_packed(&self, u: f32, v: f32, lod: f32, trilinear: bool) -> u32 {
        let t = &self.texels[..];
        if t.is_empty() {
            return 0;
        }
        let (lo, f) = self.level(lod, trilinear);
        let a = self.bilinear(t, lo, u, v);
        if trilinear {
            lerp(a, self.bilinear(t, lo + 1, u, v), f)
        } else {
            a
        }
    }

    /// The level to sample for `lod` (the lower one and the blend weight in 1/256 when
    /// trilinear; the nearest one otherwise).
    #[inline(always)]
    fn level(&self, lod: f32, trilinear: bool) -> (usize, u32) {
        let top = self.levels.len().saturating_sub(1) as f32;
        // NaN fails the comparison and ends at 0.
        let l = if lod > 0.0 { lod.min(top) } else { 0.0 };
        if trilinear {
            let lo = l as usize; // l ≥ 0: truncation is floor
            (lo, ((l - lo as f32) * 256.0) as u32)
        } else {
            ((l + 0.5) as usize, 0)
        }
    }

    /// [`Self::sample_packed`] as RGB.
    pub fn sample(&self, u: f32, v: f32, lod: f32, trilinear: bool) -> [u8; 3] {
        unpack(self.sample_packed(u, v, lod, trilinear))
    }

    /// [`Self::sample_packed`] for 16 lanes at once, branch-free so it vectorises (the caller
    /// decides the instruction set by inlining it into a `target_feature` function).
    #[inline(always)]
    pub fn sample_lanes(&self, u: &[f32; 16], v: &[f32; 16], lod: &[f32; 16], trilinear: bool, out: &mut [u32; 16]) {
        let t = &self.texels[..];
        if t.is_empty() {
            *out = [0; 16];
            return;
        }
        let mut lo = [0usize; 16];
        let mut f = [0u32; 16];
        for k in 0..16 {
            (lo[k], f[k]) = self.level(lod[k], trilinear);
        }
        for k in 0..16 {
            out[k] = self.bilinear(t, lo[k], u[k], v[k]);
        }
        if trilinear {
            for k in 0..16 {
                // A level past the last is the last again (see the tables), a blend with itself.
                let b = self.bilinear(t, lo[k] + 1, u[k], v[k]);
                out[k] = lerp(out[k], b, f[k]);
            }
        }
    }

    /// Bilinear sample of level `level` (clamped to the table) of `t` (`self.texels`, non-empty).
    #[inline(always)]
    fn bilinear(&self, t: &[u32], level: usize, u: f32, v: f32) -> u32 {
        let k = level.min(MAX_LEVELS - 1);
        let (w, h) = (self.w[k], self.h[k]);
        // Repeat addressing: bring (u, v) into [0, 1] first so the texel maths stays in small
        // integers (beyond ±1e6 f32 has no fraction left anyway). Texel centres at
        // half-integers, hence −½ texel (128 in 8.8).
        let u = u - floor_i(u.clamp(-1e6, 1e6)) as f32;
        let v = v - floor_i(v.clamp(-1e6, 1e6)) as f32;
        let x = (u * self.wf[k]) as i32 - 128;
        let y = ((1.0 - v) * self.hf[k]) as i32 - 128;
        // The clamp only bites for non-finite input.
        let xi = (x >> 8).clamp(-1, w - 1);
        let yi = (y >> 8).clamp(-1, h - 1);
        let (fx, fy) = ((x & 255) as u32, (y & 255) as u32);
        let x0 = if xi < 0 { xi + w } else { xi } as u32;
        let x1 = if xi + 1 >= w { xi + 1 - w } else { xi + 1 } as u32;
        let y0 = if yi < 0 { yi + h } else { yi } as u32;
        let y1 = if yi + 1 >= h { yi + 1 - h } else { yi + 1 } as u32;
        let (r0, r1) = (self.off[k] + y0 * w as u32, self.off[k] + y1 * w as u32);
        let last = t.len() - 1;
        let px = |i: u32| t[(i as usize).min(last)];
        let top = lerp(px(r0 + x0), px(r0 + x1), fx);
        let bot = lerp(px(r1 + x0), px(r1 + x1), fx);
        lerp(top, bot, fy)
    }
}

/// Floor of a finite f32 as i32 (saturating; NaN gives 0), without a libm call.
#[inline(always)]
fn floor_i(x: f32) -> i32 {
    let t = x as i32;
    t - ((t as f32) > x) as i32
}

/// `a + (b − a)·f/256` per channel, rounded; two channels per multiply (each 16-bit lane holds
/// at most 255·256 + 128, so nothing carries across lanes).
#[inline(always)]
pub(crate) fn lerp(a: u32, b: u32, f: u32) -> u32 {
    const M: u32 = 0x00ff_00ff;
    const HALF: u32 = 0x0080_0080;
    let g = 256 - f;
    let rb = (((a & M) * g + (b & M) * f + HALF) >> 8) & M;
    let ga = ((((a >> 8) & M) * g + ((b >> 8) & M) * f + HALF) >> 8) & M;
    rb | (ga << 8)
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
        assert_eq!(m.levels.len(), 4);
        assert_eq!((m.levels[0].width, m.levels[1].width, m.levels[3].width), (8, 4, 1));
        assert_eq!(m.texels.len(), 64 + 16 + 4 + 1);
        assert_eq!(m.texels[0], pack([255, 0, 0]));
        // A 1-texel checker averages to mid grey-ish at every reduced level.
        assert!(m.texels[64..].iter().all(|&p| unpack(p) == [128, 0, 128]), "{:?}", unpack(m.texels[64]));
        // Odd sizes do not panic and end at 1×1.
        let odd = TextureImage { name: String::new(), width: 5, height: 3, rgb: vec![7; 45] };
        let m = MipChain::build(&odd);
        assert_eq!(m.levels.last().map(|l| (l.width, l.height)), Some((1, 1)));
        assert!(m.texels.iter().all(|&p| p == pack([7; 3])));
        // A wrong-sized image gives an empty chain that samples black.
        let bad = TextureImage { name: String::new(), width: 5, height: 3, rgb: vec![7; 44] };
        assert_eq!(MipChain::build(&bad).sample(0.5, 0.5, 0.0, true), [0; 3]);
    }

    #[test]
    fn lerp_is_exact_at_the_ends_and_rounds_between() {
        let (a, b) = (pack([0, 100, 255]), pack([255, 101, 0]));
        assert_eq!(lerp(a, b, 0), a);
        assert_eq!(lerp(a, a, 77), a);
        assert_eq!(unpack(lerp(a, b, 128)), [128, 101, 128]);
        assert_eq!(unpack(lerp(a, b, 255)), [254, 101, 1]);
    }

    #[test]
    fn sampling_hits_texel_centres_and_blends_levels() {
        let t = checker(8);
        let m = MipChain::build(&t);
        // Texel (0, 0) is the top-left texel: u = 0.5/8, v = 1 − 0.5/8.
        assert_eq!(m.sample(0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.0, false), [255, 0, 0]);
        assert_eq!(m.sample(1.5 / 8.0, 1.0 - 0.5 / 8.0, 0.0, false), [0, 0, 255]);
        // Between two texels: the mean.
        let c = m.sample(1.0 / 8.0, 1.0 - 0.5 / 8.0, 0.0, false);
        assert!((c[0] as f32 - 127.5).abs() <= 1.0, "{c:?}");
        // Far away (lod 1 and beyond): grey, no aliasing.
        assert_eq!(m.sample(0.5 / 8.0, 1.0 - 0.5 / 8.0, 2.0, false)[0], 128);
        // Half-way to level 1 is half-way in value.
        let c = m.sample(0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.5, true);
        assert!((c[0] as f32 - (255.0 + 128.0) / 2.0).abs() <= 1.0, "{c:?}");
        // Nearest-level sampling: lod 0.4 stays on level 0, lod 0.6 reads level 1.
        assert_eq!(m.sample(0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.4, false), [255, 0, 0]);
        assert_eq!(m.sample(0.5 / 8.0, 1.0 - 0.5 / 8.0, 0.6, false)[0], 128);
        // Repeat addressing (both directions), including the seam between the last and first texel.
        assert_eq!(m.sample(1.0 + 0.5 / 8.0, 2.0 - 0.5 / 8.0, 0.0, false), [255, 0, 0]);
        assert_eq!(m.sample(-1.0 + 0.5 / 8.0, -0.5 / 8.0, 0.0, false), [255, 0, 0]);
        let seam = m.sample(0.0, 1.0 - 0.5 / 8.0, 0.0, false); // between texel 7 (blue) and 0 (red)
        assert!((seam[0] as i32 - 128).abs() <= 1 && (seam[2] as i32 - 128).abs() <= 1, "{seam:?}");
        // Non-finite and huge input stays in range.
        for (u, v, lod) in [(f32::NAN, 0.0, f32::NAN), (f32::INFINITY, -f32::INFINITY, f32::INFINITY), (3e9, -7e12, -1e30)] {
            let _ = m.sample(u, v, lod, false);
            let _ = m.sample(u, v, lod, true);
        }
    }
}
