//! Small image operations the pipeline needs: an owned RGB8 image, conversion from any
//! [`ImageView`] pixel format and a box-filtered rescale (matching the render scale).

use crate::error::{Error, Result};
use crate::features::{ImageView, PixelFormat};

/// An owned, tightly packed RGB8 image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Rgb8 {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Rgb8 {
    /// A view for the feature extractor.
    pub fn view(&self) -> Result<ImageView<'_>> {
        ImageView::new(&self.data, self.width, self.height, self.width as usize * 3, PixelFormat::Rgb8)
    }

    /// Copies any view into RGB8 (BGR swapped, grey replicated).
    pub fn from_view(v: &ImageView) -> Result<Rgb8> {
        let (w, h) = (v.width as usize, v.height as usize);
        let bpp = match v.format {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Gray8 => 1,
        };
        if w == 0 || h == 0 || v.stride_bytes < w * bpp || v.data.len() < v.stride_bytes * (h - 1) + w * bpp {
            return Err(Error::Image(format!("image {}x{} does not fit its buffer", v.width, v.height)));
        }
        let mut data = Vec::with_capacity(w * h * 3);
        for y in 0..h {
            let row = &v.data[y * v.stride_bytes..y * v.stride_bytes + w * bpp];
            match v.format {
                PixelFormat::Rgb8 => data.extend_from_slice(row),
                PixelFormat::Bgr8 => row.chunks_exact(3).for_each(|p| data.extend_from_slice(&[p[2], p[1], p[0]])),
                PixelFormat::Gray8 => row.iter().for_each(|&g| data.extend_from_slice(&[g, g, g])),
            }
        }
        Ok(Rgb8 { width: v.width, height: v.height, data })
    }

    /// Mean of all channel values, in [0, 1].
    pub fn mean_level(&self) -> f64 {
        if self.data.is_empty() {
            return 0.0;
        }
        self.data.iter().map(|&v| v as u64).sum::<u64>() as f64 / (self.data.len() as f64 * 255.0)
    }

    /// A dark image (mean level below `below`) lifted by the gamma that maps its mean level to
    /// `to` (a 256-entry table per channel value); returns the gamma applied, or `None` when the
    /// image is bright enough or blank. Night photos against day textures: the dark walls hold
    /// the structure the matcher needs, compressed into a few grey levels beside lit windows.
    pub fn brighten_dark(&mut self, below: f64, to: f64) -> Option<f64> {
        let m = self.mean_level();
        if !(m > 0.0 && m < below && to > m && to < 1.0) {
            return None;
        }
        let gamma = to.ln() / m.ln();
        let lut: Vec<u8> = (0..256).map(|v| ((v as f64 / 255.0).powf(gamma) * 255.0 + 0.5).min(255.0) as u8).collect();
        self.data.iter_mut().for_each(|v| *v = lut[*v as usize]);
        Some(gamma)
    }

    /// Separable Gaussian blur of standard deviation `sigma_px` (kernel ±3σ, edges clamped);
    /// nothing for σ ≤ 0 or non-finite, or when `data` is not `3 · width · height` bytes.
    pub fn blur(&mut self, sigma_px: f64) {
        if !(sigma_px > 0.0 && sigma_px.is_finite()) || self.width == 0 || self.data.len() != 3 * self.width as usize * self.height as usize {
            return;
        }
        let r = (3.0 * sigma_px).ceil().min(64.0) as usize;
        let mut k: Vec<f32> = (0..=2 * r).map(|i| (-((i as f64 - r as f64).powi(2)) / (2.0 * sigma_px * sigma_px)).exp() as f32).collect();
        let sum: f32 = k.iter().sum();
        k.iter_mut().for_each(|v| *v /= sum);
        let (w, h) = (self.width as usize, self.height as usize);
        let row = 3 * w;
        // Horizontal: each row padded by clamped edge pixels, then a contiguous sum of shifted
        // copies (taps 3 apart), which vectorises.
        let mut tmp = vec![0f32; row * h];
        let mut pad = vec![0f32; row + 6 * r];
        for y in 0..h {
            let src = &self.data[y * row..(y + 1) * row];
            for (x, px) in pad.chunks_exact_mut(3).enumerate() {
                let sx = x.saturating_sub(r).min(w - 1);
                for c in 0..3 {
                    px[c] = src[3 * sx + c] as f32;
                }
            }
            let out = &mut tmp[y * row..(y + 1) * row];
            for (j, &kv) in k.iter().enumerate() {
                for (o, &v) in out.iter_mut().zip(&pad[3 * j..3 * j + row]) {
                    *o += kv * v;
                }
            }
        }
        // Vertical: each output row a weighted sum of whole rows (edges clamped).
        let mut acc = vec![0f32; row];
        for y in 0..h {
            acc.iter_mut().for_each(|v| *v = 0.0);
            for (j, &kv) in k.iter().enumerate() {
                let sy = (y + j).saturating_sub(r).min(h - 1);
                for (a, &v) in acc.iter_mut().zip(&tmp[sy * row..(sy + 1) * row]) {
                    *a += kv * v;
                }
            }
            for (d, &a) in self.data[y * row..(y + 1) * row].iter_mut().zip(&acc) {
                *d = (a + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Rescaled to `width × height`: box filter when shrinking, bilinear when enlarging
    /// (pixel centres aligned in the COLMAP convention).
    pub fn resized(&self, width: u32, height: u32) -> Rgb8 {
        if width == self.width && height == self.height {
            return self.clone();
        }
        let (sw, sh) = (self.width as usize, self.height as usize);
        let (dw, dh) = (width as usize, height as usize);
        let fx = sw as f64 / dw as f64;
        let fy = sh as f64 / dh as f64;
        let mut out = vec![0u8; dw * dh * 3];
        for y in 0..dh {
            for x in 0..dw {
                let mut acc = [0f64; 3];
                let mut wsum = 0.0;
                // Footprint of the destination pixel in source pixels, at least one pixel wide.
                let (x0, x1) = (x as f64 * fx, ((x + 1) as f64 * fx).max(x as f64 * fx + 1.0));
                let (y0, y1) = (y as f64 * fy, ((y + 1) as f64 * fy).max(y as f64 * fy + 1.0));
                let cx = 0.5 * (x0 + x1);
                let cy = 0.5 * (y0 + y1);
                let (hx, hy) = (0.5 * (x1 - x0), 0.5 * (y1 - y0));
                let sx0 = (cx - hx - 0.5).floor().max(0.0) as usize;
                let sy0 = (cy - hy - 0.5).floor().max(0.0) as usize;
                let sx1 = ((cx + hx - 0.5).ceil() as usize).min(sw - 1);
                let sy1 = ((cy + hy - 0.5).ceil() as usize).min(sh - 1);
                for sy in sy0..=sy1 {
                    // Tent weight over the footprint: box when shrinking, bilinear when enlarging.
                    let wy = (1.0 - ((sy as f64 + 0.5 - cy).abs() - hy + 0.5).max(0.0)).max(0.0);
                    if wy <= 0.0 {
                        continue;
                    }
                    for sx in sx0..=sx1 {
                        let wx = (1.0 - ((sx as f64 + 0.5 - cx).abs() - hx + 0.5).max(0.0)).max(0.0);
                        if wx <= 0.0 {
                            continue;
                        }
                        let wgt = wx * wy;
                        let p = &self.data[(sy * sw + sx) * 3..(sy * sw + sx) * 3 + 3];
                        for c in 0..3 {
                            acc[c] += wgt * p[c] as f64;
                        }
                        wsum += wgt;
                    }
                }
                let o = &mut out[(y * dw + x) * 3..(y * dw + x) * 3 + 3];
                for c in 0..3 {
                    o[c] = if wsum > 0.0 { (acc[c] / wsum).round().clamp(0.0, 255.0) as u8 } else { 0 };
                }
            }
        }
        Rgb8 { width, height, data: out }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn localize_brighten_dark_lifts_the_mean_and_leaves_bright_images() {
        let dark: Vec<u8> = (0..300).map(|i| (i % 60) as u8).collect();
        let mut img = Rgb8 { width: 10, height: 10, data: dark.clone() };
        let m0 = img.mean_level();
        let g = img.brighten_dark(0.25, 0.4).unwrap();
        assert!(g < 1.0 && g > 0.0, "{g}");
        assert!(img.mean_level() > m0 + 0.1, "{} vs {m0}", img.mean_level());
        // monotone: the order of grey levels is kept
        for (a, b) in dark.iter().zip(&img.data) {
            for (c, d) in dark.iter().zip(&img.data) {
                if a < c {
                    assert!(b <= d);
                }
            }
        }
        let mut bright = Rgb8 { width: 10, height: 10, data: vec![120; 300] };
        assert_eq!(bright.brighten_dark(0.25, 0.4), None);
        assert_eq!(bright.data, vec![120; 300]);
        let mut black = Rgb8 { width: 10, height: 10, data: vec![0; 300] };
        assert_eq!(black.brighten_dark(0.25, 0.4), None);
    }

    #[test]
    fn blur_keeps_constants_spreads_an_impulse_and_ignores_bad_sigma() {
        let mut flat = Rgb8 { width: 7, height: 5, data: vec![90; 105] };
        flat.blur(1.3);
        assert!(flat.data.iter().all(|&v| v == 90));
        // A bright pixel in the middle: spread symmetrically, its total kept (to rounding).
        let mut img = Rgb8 { width: 15, height: 15, data: vec![0; 15 * 15 * 3] };
        let at = |x: usize, y: usize| (y * 15 + x) * 3;
        img.data[at(7, 7)] = 255;
        img.blur(1.0);
        let d = &img.data;
        assert!(d[at(7, 7)] < 255 && d[at(7, 7)] > d[at(8, 7)] && d[at(8, 7)] > d[at(9, 7)], "{} {} {}", d[at(7, 7)], d[at(8, 7)], d[at(9, 7)]);
        assert_eq!((d[at(6, 7)], d[at(7, 6)], d[at(7, 8)]), (d[at(8, 7)], d[at(8, 7)], d[at(8, 7)]));
        assert_eq!(d[at(7, 7) + 1], 0, "channels stay apart");
        let total: u32 = (0..225).map(|i| d[3 * i] as u32).sum();
        assert!((total as i32 - 255).abs() <= 12, "{total}");
        for s in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let mut im = Rgb8 { width: 3, height: 3, data: (0..27).collect() };
            im.blur(s);
            assert_eq!(im.data, (0..27).collect::<Vec<u8>>(), "{s}");
        }
    }

    #[test]
    fn halving_averages_blocks_and_constant_stays_constant() {
        let img = Rgb8 { width: 4, height: 2, data: (0..24).map(|i| if (i / 3) % 2 == 0 { 0 } else { 200 }).collect() };
        let h = img.resized(2, 1);
        assert_eq!(h.data, vec![100; 6]);
        let c = Rgb8 { width: 5, height: 3, data: vec![77; 45] };
        assert!(c.resized(11, 7).data.iter().all(|&v| v == 77));
        assert!(c.resized(2, 2).data.iter().all(|&v| v == 77));
    }

    #[test]
    fn bgr_and_gray_views_convert() {
        let bgr = [1u8, 2, 3, 9, 4, 5, 6, 9];
        let v = ImageView::new(&bgr, 1, 2, 4, PixelFormat::Bgr8).unwrap();
        assert_eq!(Rgb8::from_view(&v).unwrap().data, vec![3, 2, 1, 6, 5, 4]);
        let g = [7u8, 8];
        let v = ImageView::new(&g, 2, 1, 2, PixelFormat::Gray8).unwrap();
        assert_eq!(Rgb8::from_view(&v).unwrap().data, vec![7, 7, 7, 8, 8, 8]);
    }
}
