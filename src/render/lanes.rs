//! Texture colour of a whole traced packet (16 lanes) at once: UVs by barycentrics, the mip level
//! from the footprint, and the bilinear sample. A portable version (plain loops over the lanes)
//! and an AVX2 one with the same arithmetic in the same order, so both give the same texels for
//! finite input (checked by a test); the AVX2 one is used when the CPU has it, because per-lane
//! scalar code spent more time here than Embree did tracing.

use super::texture::{MipChain, MAX_LEVELS};
use crate::embree::PacketHits;

/// One packet's inputs beyond the hits: per lane the pixel's angular size (radians), `|ng|`
/// (twice the triangle's area) and `ng · dir`.
pub(crate) struct LaneGeometry<'a> {
    pub s: &'a PacketHits,
    pub angle: &'a [f32; 16],
    pub len: &'a [f32; 16],
    pub dot: &'a [f32; 16],
}

/// Per lane the UVs of its triangle's corners: `[a.u, a.v, b.u, b.v, c.u, c.v]`.
pub(crate) type Corners = [[f32; 16]; 6];

/// A texture and the mesh's UV tables, for lanes that all sample it.
#[derive(Clone, Copy)]
pub(crate) struct TexLanes<'a> {
    pub chain: &'a MipChain,
    /// Texels of level 0.
    pub texels: f32,
    pub tris: &'a [[u32; 3]],
    pub uvs: &'a [[f32; 2]],
    pub mipmaps: bool,
    pub trilinear: bool,
    /// Lanes that carry rays (the packet width, 8 or 16): the fetch and the AVX2 steps stop
    /// there. An 8-wide packet used to fetch, prefetch and sample 8 idle lanes as well.
    pub width: usize,
}

/// log2 to about ±0.005 (exponent plus a quadratic on the mantissa): enough to pick a mip level.
/// −∞ for x ≤ 0 or NaN.
#[inline(always)]
pub(crate) fn fast_log2(x: f32) -> f32 {
    let b = x.to_bits();
    let e = ((b >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((b & 0x007f_ffff) | 0x3f80_0000);
    let l = e as f32 + (LOG2_C0 * m + LOG2_C1) * m - LOG2_C2;
    // A select rather than an early return, so loops over lanes vectorise.
    if x > 0.0 {
        l
    } else {
        f32::NEG_INFINITY
    }
}
const LOG2_C0: f32 = -0.344_848_43;
const LOG2_C1: f32 = 2.024_665_8;
const LOG2_C2: f32 = 1.674_877_6;

impl TexLanes<'_> {
    /// Whether the AVX2 path may run: the CPU has it, every gather index fits an i32 and a level
    /// side times 256 too.
    pub fn avx2_ok(&self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            std::arch::is_x86_feature_detected!("avx2")
                && self.tris.len() < (i32::MAX / 3) as usize
                && self.uvs.len() < (i32::MAX / 2) as usize
                && self.chain.texels.len() < i32::MAX as usize
                && self.chain.levels.first().is_some_and(|l| l.width < 1 << 22 && l.height < 1 << 22)
        }
        #[cfg(not(target_arch = "x86_64"))]
        false
    }

    /// Halves of 8 lanes that carry rays.
    #[inline(always)]
    fn halves(&self) -> usize {
        if self.width <= 8 {
            1
        } else {
            2
        }
    }

    /// Packed texture colours of the lanes into `out` (lanes without a hit compute garbage
    /// from clamped indices, for the caller to ignore). `avx2` must come from [`Self::avx2_ok`].
    /// The renderer runs the same steps a tile at a time (fetch, taps, samples).
    #[cfg(test)]
    pub fn shade(&self, g: &LaneGeometry<'_>, avx2: bool, out: &mut [u32; 16]) {
        let mut c = [[0f32; 16]; 6];
        self.fetch(g.s, &mut c);
        self.shade_fetched(g, &c, avx2, out)
    }

    /// The UVs of every lane's triangle corners (indices clamped, so idle lanes read valid
    /// memory). Kept apart from the maths so that a caller can fetch a whole tile's packets
    /// first: their independent loads then overlap instead of each packet waiting on its own.
    #[inline(always)]
    pub fn fetch(&self, s: &PacketHits, c: &mut Corners) {
        let (Some(lt), Some(lu)) = (self.tris.len().checked_sub(1), self.uvs.len().checked_sub(1)) else {
            *c = [[0.0; 16]; 6];
            return;
        };
        for k in 0..self.width.min(16) {
            let tc = self.tris[(s.prim_id[k] as usize).min(lt)];
            for j in 0..3 {
                let p = self.uvs[(tc[j] as usize).min(lu)];
                c[2 * j][k] = p[0];
                c[2 * j + 1][k] = p[1];
            }
        }
    }

    /// [`Self::shade`] from corners already fetched by [`Self::fetch`].
    #[inline(always)]
    pub fn shade_fetched(&self, g: &LaneGeometry<'_>, c: &Corners, avx2: bool, out: &mut [u32; 16]) {
        if self.tris.is_empty() || self.uvs.is_empty() || self.chain.texels.is_empty() {
            *out = [0; 16];
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if avx2 {
            // SAFETY: `avx2_ok` checked the CPU and the index ranges; the texels are non-empty.
            unsafe { self.shade_avx2(g, c, out) };
            return;
        }
        let _ = avx2;
        self.shade_portable(g, c, out)
    }

    /// The reference version.
    #[inline(always)]
    fn shade_portable(&self, g: &LaneGeometry<'_>, c: &Corners, out: &mut [u32; 16]) {
        let s = g.s;
        let (mut tu, mut tv, mut lod) = ([0f32; 16], [0f32; 16], [0f32; 16]);
        for k in 0..16 {
            let a = [c[0][k], c[1][k]];
            let e1 = [c[2][k] - a[0], c[3][k] - a[1]];
            let e2 = [c[4][k] - a[0], c[5][k] - a[1]];
            tu[k] = a[0] + s.u[k] * e1[0] + s.v[k] * e2[0];
            tv[k] = a[1] + s.u[k] * e1[1] + s.v[k] * e2[1];
            // log2 of the texels per pixel: ½·log2(texel area / world area of the triangle ×
            // the pixel's footprint area t²·angle²/cos). The UV cross product and |ng| are both
            // twice the areas, and |ng|·cos = |ng · dir| (grazing angles capped at cos = 1e-3).
            let uv_area = (e1[0] * e2[1] - e1[1] * e2[0]).abs() * self.texels;
            let foot = s.t[k] * g.angle[k];
            let proj = g.dot[k].abs().max(1e-3 * g.len[k]);
            lod[k] = if self.mipmaps { 0.5 * fast_log2(uv_area * foot * foot / proj) } else { 0.0 };
        }
        self.chain.sample_lanes(&tu, &tv, &lod, self.trilinear, out);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn shade_avx2(&self, g: &LaneGeometry<'_>, c: &Corners, out: &mut [u32; 16]) {
        use std::arch::x86_64::*;
        let ch = self.chain;
        let last = _mm256_set1_epi32((ch.texels.len() - 1) as i32);
        for h in 0..self.halves() {
            let o = 8 * h;
            let (tu, tv, l) = self.uv_level_avx2(g, c, o);
            let res = if self.trilinear {
                let lo = _mm256_cvttps_epi32(l);
                let f = _mm256_cvttps_epi32(_mm256_mul_ps(_mm256_sub_ps(l, _mm256_cvtepi32_ps(lo)), _mm256_set1_ps(256.0)));
                let a = bilinear_avx2(ch, lo, tu, tv, last);
                let hi = _mm256_min_epi32(_mm256_add_epi32(lo, _mm256_set1_epi32(1)), _mm256_set1_epi32(MAX_LEVELS as i32 - 1));
                let b = bilinear_avx2(ch, hi, tu, tv, last);
                lerp_avx2(a, b, f)
            } else {
                let li = _mm256_cvttps_epi32(_mm256_add_ps(l, _mm256_set1_ps(0.5)));
                bilinear_avx2(ch, li, tu, tv, last)
            };
            _mm256_storeu_si256(out.as_mut_ptr().add(o) as *mut __m256i, res);
        }
    }

    /// Texture coordinates and the (fractional) level, clamped to the chain, of lanes `o..o + 8`.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn uv_level_avx2(&self, g: &LaneGeometry<'_>, c: &Corners, o: usize) -> (std::arch::x86_64::__m256, std::arch::x86_64::__m256, std::arch::x86_64::__m256) {
        use std::arch::x86_64::*;
        let s = g.s;
        let top = _mm256_set1_ps((self.chain.levels.len().max(1) - 1) as f32);
        let zero = _mm256_setzero_ps();
        let (ax, ay) = (ld(&c[0], o), ld(&c[1], o));
        let (bx, by) = (ld(&c[2], o), ld(&c[3], o));
        let (cx, cy) = (ld(&c[4], o), ld(&c[5], o));
        let (e1x, e1y) = (_mm256_sub_ps(bx, ax), _mm256_sub_ps(by, ay));
        let (e2x, e2y) = (_mm256_sub_ps(cx, ax), _mm256_sub_ps(cy, ay));
        let (u, v) = (ld(&s.u, o), ld(&s.v, o));
        let tu = _mm256_add_ps(_mm256_add_ps(ax, _mm256_mul_ps(u, e1x)), _mm256_mul_ps(v, e2x));
        let tv = _mm256_add_ps(_mm256_add_ps(ay, _mm256_mul_ps(u, e1y)), _mm256_mul_ps(v, e2y));
        let lod = if self.mipmaps {
            let cross = _mm256_sub_ps(_mm256_mul_ps(e1x, e2y), _mm256_mul_ps(e1y, e2x));
            let uv_area = _mm256_mul_ps(abs_ps(cross), _mm256_set1_ps(self.texels));
            let foot = _mm256_mul_ps(ld(&s.t, o), ld(g.angle, o));
            let proj = _mm256_max_ps(abs_ps(ld(g.dot, o)), _mm256_mul_ps(_mm256_set1_ps(1e-3), ld(g.len, o)));
            let q = _mm256_div_ps(_mm256_mul_ps(_mm256_mul_ps(uv_area, foot), foot), proj);
            _mm256_mul_ps(_mm256_set1_ps(0.5), log2_ps(q))
        } else {
            zero
        };
        // Level: max(lod, 0) maps NaN to 0 (maxps returns its second operand on NaN).
        (tu, tv, _mm256_min_ps(_mm256_max_ps(lod, zero), top))
    }

    /// Whether [`Self::taps`] applies: AVX2 (`avx2` from [`Self::avx2_ok`]), non-empty tables,
    /// nearest-level sampling.
    fn tappable(&self, avx2: bool) -> bool {
        cfg!(target_arch = "x86_64") && avx2 && !self.trilinear && !self.tris.is_empty() && !self.uvs.is_empty() && !self.chain.texels.is_empty()
    }

    /// The texels [`Self::shade_fetched`] would read, with their weights, and a prefetch of
    /// their rows: computed for a whole tile before any is sampled, so the texel reads of many
    /// packets are in flight at once. `avx2` must come from [`Self::avx2_ok`]. Returns false
    /// (and leaves `taps` alone) where this path does not apply — no AVX2, trilinear
    /// sampling, empty tables: then [`Self::shade_fetched`] is the way.
    #[inline(always)]
    pub fn taps(&self, g: &LaneGeometry<'_>, c: &Corners, avx2: bool, taps: &mut Taps) -> bool {
        if !self.tappable(avx2) {
            return false;
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `tappable` checked AVX2 (through `avx2_ok`) and non-empty tables.
        unsafe {
            self.taps_lanes(g, c, taps)
        };
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (g, c, taps);
        true
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn taps_lanes(&self, g: &LaneGeometry<'_>, c: &Corners, taps: &mut Taps) {
        use std::arch::x86_64::*;
        let ch = self.chain;
        let last = _mm256_set1_epi32((ch.texels.len() - 1) as i32);
        for h in 0..self.halves() {
            let o = 8 * h;
            let (tu, tv, l) = self.uv_level_avx2(g, c, o);
            let li = _mm256_cvttps_epi32(_mm256_add_ps(l, _mm256_set1_ps(0.5)));
            let t = taps_avx2(ch, li, tu, tv, last);
            for (j, v) in t.iter().enumerate() {
                _mm256_storeu_si256(taps.0[j].as_mut_ptr().add(o) as *mut __m256i, *v);
            }
        }
        let base = ch.texels.as_ptr();
        for k in 0..8 * self.halves() {
            // Rows y0 and y1 (x1 is almost always on x0's line).
            _mm_prefetch::<_MM_HINT_T0>(base.add(taps.0[0][k] as usize) as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(base.add(taps.0[2][k] as usize) as *const i8);
        }
    }

    /// The packed colours of `taps`.
    ///
    /// # Safety
    /// `taps` must have been filled by a call of [`Self::taps`] on these lanes that returned
    /// true: that call checked AVX2 and clamped every index to the texels.
    #[inline(always)]
    pub unsafe fn sample_taps(&self, taps: &Taps, out: &mut [u32; 16]) {
        #[cfg(target_arch = "x86_64")]
        self.sample_taps_avx2(taps, out);
        #[cfg(not(target_arch = "x86_64"))]
        let _ = (taps, out);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn sample_taps_avx2(&self, taps: &Taps, out: &mut [u32; 16]) {
        use std::arch::x86_64::*;
        for h in 0..self.halves() {
            let o = 8 * h;
            let mut t = [_mm256_setzero_si256(); 6];
            for (j, v) in t.iter_mut().enumerate() {
                *v = _mm256_loadu_si256(taps.0[j].as_ptr().add(o) as *const __m256i);
            }
            _mm256_storeu_si256(out.as_mut_ptr().add(o) as *mut __m256i, blend_avx2(self.chain, &t));
        }
    }
}

/// One packet's bilinear taps: four texel indices and the x and y fractions per lane.
#[derive(Clone, Copy, Default)]
pub(crate) struct Taps(pub [[i32; 16]; 6]);

/// 8 lanes of `a` from lane `o`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn ld(a: &[f32; 16], o: usize) -> std::arch::x86_64::__m256 {
    std::arch::x86_64::_mm256_loadu_ps(a.as_ptr().add(o))
}

/// `base[idx[k]]` for 8 lanes (`vpgatherdd`: measured ~10 % faster than 8 scalar loads here).
/// The helpers below are `inline(always)` without a target feature of their own: they only run
/// inlined into `shade_avx2`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn gather(base: *const i32, idx: std::arch::x86_64::__m256i) -> std::arch::x86_64::__m256i {
    std::arch::x86_64::_mm256_i32gather_epi32::<4>(base, idx)
}

#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn abs_ps(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    _mm256_and_ps(x, _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff)))
}

/// [`fast_log2`] on 8 lanes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn log2_ps(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let b = _mm256_castps_si256(x);
    let e = _mm256_sub_epi32(_mm256_and_si256(_mm256_srli_epi32::<23>(b), _mm256_set1_epi32(0xff)), _mm256_set1_epi32(127));
    let m = _mm256_castsi256_ps(_mm256_or_si256(_mm256_and_si256(b, _mm256_set1_epi32(0x007f_ffff)), _mm256_set1_epi32(0x3f80_0000)));
    let p = _mm256_mul_ps(_mm256_add_ps(_mm256_mul_ps(_mm256_set1_ps(LOG2_C0), m), _mm256_set1_ps(LOG2_C1)), m);
    let l = _mm256_sub_ps(_mm256_add_ps(_mm256_cvtepi32_ps(e), p), _mm256_set1_ps(LOG2_C2));
    let pos = _mm256_cmp_ps::<_CMP_GT_OQ>(x, _mm256_setzero_ps());
    _mm256_blendv_ps(_mm256_set1_ps(f32::NEG_INFINITY), l, pos)
}

/// The texture module's `lerp` on 8 lanes: the channels as 16-bit lanes, each product at most
/// 255·256 and each sum at most 255·256 + 128, so 16-bit arithmetic is exact.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn lerp_avx2(a: std::arch::x86_64::__m256i, b: std::arch::x86_64::__m256i, f: std::arch::x86_64::__m256i) -> std::arch::x86_64::__m256i {
    use std::arch::x86_64::*;
    let m = _mm256_set1_epi32(0x00ff_00ff);
    let half = _mm256_set1_epi16(0x80);
    let f16 = _mm256_or_si256(f, _mm256_slli_epi32::<16>(f));
    let g16 = _mm256_sub_epi16(_mm256_set1_epi16(256), f16);
    let (ar, br) = (_mm256_and_si256(a, m), _mm256_and_si256(b, m));
    let rb = _mm256_srli_epi16::<8>(_mm256_add_epi16(_mm256_add_epi16(_mm256_mullo_epi16(ar, g16), _mm256_mullo_epi16(br, f16)), half));
    let (ag, bg) = (_mm256_srli_epi16::<8>(a), _mm256_srli_epi16::<8>(b));
    let ga = _mm256_srli_epi16::<8>(_mm256_add_epi16(_mm256_add_epi16(_mm256_mullo_epi16(ag, g16), _mm256_mullo_epi16(bg, f16)), half));
    _mm256_or_si256(rb, _mm256_slli_epi16::<8>(ga))
}

/// The texture module's bilinear sample on 8 lanes, each at its own level (`level` already in
/// `[0, MAX_LEVELS)`); `last` = texel count − 1.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn bilinear_avx2(
    ch: &MipChain,
    level: std::arch::x86_64::__m256i,
    u: std::arch::x86_64::__m256,
    v: std::arch::x86_64::__m256,
    last: std::arch::x86_64::__m256i,
) -> std::arch::x86_64::__m256i {
    blend_avx2(ch, &taps_avx2(ch, level, u, v, last))
}

/// Where [`bilinear_avx2`] reads: the four texel indices (clamped to `last`) and the x and y
/// fractions in 1/256.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn taps_avx2(
    ch: &MipChain,
    level: std::arch::x86_64::__m256i,
    u: std::arch::x86_64::__m256,
    v: std::arch::x86_64::__m256,
    last: std::arch::x86_64::__m256i,
) -> [std::arch::x86_64::__m256i; 6] {
    use std::arch::x86_64::*;
    // Level sizes by shifts (level l of a w × h chain is max(w >> l, 1) × max(h >> l, 1), as the
    // tables hold), offsets from the table.
    let one = _mm256_set1_epi32(1);
    let w = _mm256_max_epi32(_mm256_srlv_epi32(_mm256_set1_epi32(ch.w[0]), level), one);
    let h = _mm256_max_epi32(_mm256_srlv_epi32(_mm256_set1_epi32(ch.h[0]), level), one);
    let mut l = [0i32; 8];
    _mm256_storeu_si256(l.as_mut_ptr() as *mut __m256i, level);
    // Usually every lane is at one level.
    let off = if l.iter().all(|&x| x == l[0]) {
        _mm256_set1_epi32(ch.off[(l[0] as usize).min(MAX_LEVELS - 1)] as i32)
    } else {
        gather(ch.off.as_ptr() as *const i32, level)
    };
    let wf = _mm256_cvtepi32_ps(_mm256_slli_epi32::<8>(w));
    let hf = _mm256_cvtepi32_ps(_mm256_slli_epi32::<8>(h));
    let lim = _mm256_set1_ps(1e6);
    let nlim = _mm256_set1_ps(-1e6);
    let u = _mm256_sub_ps(u, _mm256_floor_ps(_mm256_max_ps(_mm256_min_ps(u, lim), nlim)));
    let v = _mm256_sub_ps(v, _mm256_floor_ps(_mm256_max_ps(_mm256_min_ps(v, lim), nlim)));
    let c128 = _mm256_set1_epi32(128);
    let x = _mm256_sub_epi32(_mm256_cvttps_epi32(_mm256_mul_ps(u, wf)), c128);
    let y = _mm256_sub_epi32(_mm256_cvttps_epi32(_mm256_mul_ps(_mm256_sub_ps(_mm256_set1_ps(1.0), v), hf)), c128);
    let minus1 = _mm256_set1_epi32(-1);
    let zero = _mm256_setzero_si256();
    let xi = _mm256_max_epi32(_mm256_min_epi32(_mm256_srai_epi32::<8>(x), _mm256_sub_epi32(w, one)), minus1);
    let yi = _mm256_max_epi32(_mm256_min_epi32(_mm256_srai_epi32::<8>(y), _mm256_sub_epi32(h, one)), minus1);
    let byte = _mm256_set1_epi32(255);
    let (fx, fy) = (_mm256_and_si256(x, byte), _mm256_and_si256(y, byte));
    // Repeat: −1 → n − 1 and n → 0.
    let x0 = _mm256_add_epi32(xi, _mm256_and_si256(_mm256_cmpgt_epi32(zero, xi), w));
    let x1 = _mm256_add_epi32(xi, one);
    let x1 = _mm256_sub_epi32(x1, _mm256_andnot_si256(_mm256_cmpgt_epi32(w, x1), w));
    let y0 = _mm256_add_epi32(yi, _mm256_and_si256(_mm256_cmpgt_epi32(zero, yi), h));
    let y1 = _mm256_add_epi32(yi, one);
    let y1 = _mm256_sub_epi32(y1, _mm256_andnot_si256(_mm256_cmpgt_epi32(h, y1), h));
    let r0 = _mm256_add_epi32(off, _mm256_mullo_epi32(y0, w));
    let r1 = _mm256_add_epi32(off, _mm256_mullo_epi32(y1, w));
    [
        _mm256_min_epu32(_mm256_add_epi32(r0, x0), last),
        _mm256_min_epu32(_mm256_add_epi32(r0, x1), last),
        _mm256_min_epu32(_mm256_add_epi32(r1, x0), last),
        _mm256_min_epu32(_mm256_add_epi32(r1, x1), last),
        fx,
        fy,
    ]
}

/// The bilinear blend of the four texels at `taps` (from [`taps_avx2`]).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn blend_avx2(ch: &MipChain, taps: &[std::arch::x86_64::__m256i; 6]) -> std::arch::x86_64::__m256i {
    let t = ch.texels.as_ptr() as *const i32;
    let (p00, p01) = (gather(t, taps[0]), gather(t, taps[1]));
    let (p10, p11) = (gather(t, taps[2]), gather(t, taps[3]));
    let top = lerp_avx2(p00, p01, taps[4]);
    let bot = lerp_avx2(p10, p11, taps[4]);
    lerp_avx2(top, bot, taps[5])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::TextureImage;

    #[test]
    fn fast_log2_is_close() {
        for i in 1..2000 {
            let x = i as f32 * 0.0137;
            assert!((fast_log2(x) - x.log2()).abs() < 0.006, "{x}");
        }
        assert_eq!(fast_log2(0.0), f32::NEG_INFINITY);
        assert_eq!(fast_log2(-1.0), f32::NEG_INFINITY);
    }

    /// The AVX2 path gives exactly the portable path's texels on random finite input, at every
    /// level, both filters, with UVs outside [0, 1] and lanes with out-of-range indices.
    #[test]
    fn avx2_matches_portable() {
        let n = 37u32; // odd size: every level has a wrap column
        let mut seed = 0x1234_5678_9abc_def0u64;
        let mut rnd = move || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            seed
        };
        let rgb: Vec<u8> = (0..n * n * 3).map(|_| rnd() as u8).collect();
        let chain = MipChain::build(&TextureImage { name: String::new(), width: n, height: n, rgb });
        let uvs: Vec<[f32; 2]> = (0..50).map(|_| [(rnd() % 3000) as f32 / 1000.0 - 1.0, (rnd() % 3000) as f32 / 1000.0 - 1.0]).collect();
        let tris: Vec<[u32; 3]> = (0..40).map(|_| [(rnd() % 50) as u32, (rnd() % 50) as u32, (rnd() % 55) as u32]).collect();
        let mut checked = 0;
        let mut tapped = 0;
        for mipmaps in [false, true] {
            for trilinear in [false, true] {
                let tl = TexLanes { chain: &chain, texels: (n * n) as f32, tris: &tris, uvs: &uvs, mipmaps, trilinear, width: 16 };
                if !tl.avx2_ok() {
                    continue;
                }
                for _ in 0..300 {
                    let mut s = PacketHits::default();
                    let (mut angle, mut len, mut dot) = ([0f32; 16], [0f32; 16], [0f32; 16]);
                    for k in 0..16 {
                        s.prim_id[k] = if k == 5 { u32::MAX } else { (rnd() % 42) as u32 };
                        let a = (rnd() % 1000) as f32 / 1000.0;
                        let b = (rnd() % 1000) as f32 / 1000.0 * (1.0 - a);
                        (s.u[k], s.v[k]) = (a, b);
                        s.t[k] = 0.1 + (rnd() % 100_000) as f32 / 100.0;
                        angle[k] = 1e-3 * (1 + rnd() % 10) as f32;
                        len[k] = 0.01 + (rnd() % 1000) as f32 / 100.0;
                        dot[k] = len[k] * ((rnd() % 2001) as f32 / 1000.0 - 1.0);
                    }
                    let g = LaneGeometry { s: &s, angle: &angle, len: &len, dot: &dot };
                    let (mut a, mut b) = ([0u32; 16], [0u32; 16]);
                    let mut c = [[0f32; 16]; 6];
                    tl.fetch(&s, &mut c);
                    tl.shade_portable(&g, &c, &mut a);
                    tl.shade(&g, true, &mut b);
                    assert_eq!(a, b, "mipmaps {mipmaps} trilinear {trilinear}");
                    // The renderer's staged path: taps first, samples later.
                    let mut taps = Taps::default();
                    if tl.taps(&g, &c, true, &mut taps) {
                        let mut d = [0u32; 16];
                        // SAFETY: `taps` returned true for these lanes.
                        unsafe { tl.sample_taps(&taps, &mut d) };
                        assert_eq!(a, d, "taps, mipmaps {mipmaps}");
                        tapped += 1;
                    }
                    // An 8-wide packet: its 8 lanes as above, the idle ones left alone.
                    let half = TexLanes { width: 8, ..tl };
                    let mut h = [7u32; 16];
                    half.shade(&g, true, &mut h);
                    assert_eq!(h[..8], a[..8], "8 lanes, mipmaps {mipmaps} trilinear {trilinear}");
                    assert!(h[8..].iter().all(|&x| x == 7));
                    let mut c8 = [[-1f32; 16]; 6];
                    half.fetch(&s, &mut c8);
                    assert!((0..6).all(|j| c8[j][..8] == c[j][..8] && c8[j][8..].iter().all(|&x| x == -1.0)));
                    checked += 1;
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            assert_eq!((checked, tapped), (1200, 600));
        }
    }
}

