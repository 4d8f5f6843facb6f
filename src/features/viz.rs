//! The match picture: both images side by side (the second to the right, tops aligned), every
//! match a line coloured from red (low score) to green (high), keypoints as small dots.

use super::{ImageView, Match, PixelFormat};
use crate::{Error, Result};
use std::path::Path;

/// An RGB8 canvas.
pub struct Canvas {
    /// Packed RGB bytes.
    pub data: Vec<u8>,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    fn blit(&mut self, img: &ImageView, ox: u32) {
        for y in 0..img.height as usize {
            let row = &img.data[y * img.stride_bytes..];
            for x in 0..img.width as usize {
                let c = match img.format {
                    PixelFormat::Rgb8 => [row[3 * x], row[3 * x + 1], row[3 * x + 2]],
                    PixelFormat::Bgr8 => [row[3 * x + 2], row[3 * x + 1], row[3 * x]],
                    PixelFormat::Gray8 => [row[x]; 3],
                };
                self.put(ox as i64 + x as i64, y as i64, c);
            }
        }
    }

    /// A line from (x0, y0) to (x1, y1) in canvas pixels (Bresenham).
    pub fn line(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, c: [u8; 3]) {
        if ![x0, y0, x1, y1].iter().all(|v| v.is_finite() && v.abs() < 1e7) {
            return;
        }
        let (mut x, mut y) = (x0.floor() as i64, y0.floor() as i64);
        let (xe, ye) = (x1.floor() as i64, y1.floor() as i64);
        let (dx, dy) = ((xe - x).abs(), -(ye - y).abs());
        let (sx, sy) = (if x < xe { 1 } else { -1 }, if y < ye { 1 } else { -1 });
        let mut err = dx + dy;
        loop {
            self.put(x, y, c);
            if x == xe && y == ye {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// A filled 3×3 dot centred on (x, y).
    pub fn dot(&mut self, x: f32, y: f32, c: [u8; 3]) {
        if !(x.is_finite() && y.is_finite() && x.abs() < 1e7 && y.abs() < 1e7) {
            return;
        }
        let (cx, cy) = (x.floor() as i64, y.floor() as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                self.put(cx + dx, cy + dy, c);
            }
        }
    }

    /// Writes a PNG.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        ::image::save_buffer(path, &self.data, self.width, self.height, ::image::ExtendedColorType::Rgb8)
            .map_err(|e| Error::Image(format!("{}: {e}", path.display())))
    }
}

/// Red → yellow → green for a score in [0, 1].
fn colour(score: f32) -> [u8; 3] {
    let s = score.clamp(0.0, 1.0);
    if s < 0.5 {
        [255, (510.0 * s) as u8, 0]
    } else {
        [(510.0 * (1.0 - s)) as u8, 255, 0]
    }
}

/// Draws both images and the matches. Keypoints are COLMAP pixels of each image; a match whose
/// index is out of range is an error.
pub fn draw_matches(
    img0: &ImageView,
    kp0: &[[f32; 2]],
    img1: &ImageView,
    kp1: &[[f32; 2]],
    matches: &[Match],
) -> Result<Canvas> {
    img0.validate()?;
    img1.validate()?;
    let width = img0.width.checked_add(img1.width).ok_or_else(|| Error::Image("picture too wide".into()))?;
    let height = img0.height.max(img1.height);
    let bytes = (width as u64) * (height as u64) * 3;
    if bytes > 1 << 31 {
        return Err(Error::ResourceLimit(format!("match picture {width}×{height} too large")));
    }
    let mut c = Canvas { data: vec![0; bytes as usize], width, height };
    c.blit(img0, 0);
    c.blit(img1, img0.width);
    let off = img0.width as f32;
    for k in kp0 {
        c.dot(k[0] - 0.5, k[1] - 0.5, [80, 160, 255]);
    }
    for k in kp1 {
        c.dot(k[0] - 0.5 + off, k[1] - 0.5, [80, 160, 255]);
    }
    for m in matches {
        let (a, b) = match (kp0.get(m.i0 as usize), kp1.get(m.i1 as usize)) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err(Error::invalid(format!("match ({}, {}) out of range", m.i0, m.i1))),
        };
        // COLMAP pixel → canvas pixel index: subtract the half-pixel
        c.line(a[0] - 0.5, a[1] - 0.5, b[0] - 0.5 + off, b[1] - 0.5, colour(m.score));
    }
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_viz_draws_line_between_images() {
        let a = vec![0u8; 8 * 4];
        let b = vec![255u8; 6 * 4 * 3];
        let ia = ImageView::packed(&a, 8, 4, PixelFormat::Gray8).unwrap();
        let ib = ImageView::packed(&b, 6, 4, PixelFormat::Rgb8).unwrap();
        let m = [Match { i0: 0, i1: 0, score: 1.0 }];
        let c = draw_matches(&ia, &[[0.5, 2.5]], &ib, &[[5.5, 2.5]], &m).unwrap();
        assert_eq!((c.width, c.height), (14, 4));
        // a pixel in the middle of the horizontal line is green
        let i = (2 * 14 + 6) * 3;
        assert_eq!(&c.data[i..i + 3], &[0, 255, 0]);
        assert!(draw_matches(&ia, &[], &ib, &[], &m).is_err());
    }
}
