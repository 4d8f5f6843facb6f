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
