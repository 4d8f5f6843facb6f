//! Image preparation for the networks: 8-bit RGB/BGR/grey → float planes in [0, 1], resized
//! (bilinear, align_corners = false, as `torch.nn.functional.interpolate`) to multiples of 32, or
//! padded when a side is shorter than 32, plus the map from network pixels back to the original.
//!
//! Grey is the plain mean of the three channels, as XFeat computes it (not luminance weights).

use super::{ImageView, PixelFormat};
use crate::{Error, Result};
use std::path::Path;

/// Colour layout of the planes a network wants.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Planes {
    /// One plane, the mean of R, G, B.
    Gray,
    /// Three planes R, G, B.
    Rgb,
}

/// An image ready for a network: `planes × height × width` floats in [0, 1] (NCHW without N).
#[derive(Clone, Debug)]
pub struct Prepared {
    /// Plane-major pixel values.
    pub data: Vec<f32>,
    /// Number of planes (1 or 3).
    pub planes: usize,
    /// Network input width (multiple of `multiple`).
    pub width: usize,
    /// Network input height.
    pub height: usize,
    /// Width of the image content; columns `content_width..width` are edge padding.
    pub content_width: usize,
    /// Height of the image content.
    pub content_height: usize,
    /// Original width / content width.
    pub scale_x: f64,
    /// Original height / content height.
    pub scale_y: f64,
    /// Original image width.
    pub original_width: u32,
    /// Original image height.
    pub original_height: u32,
}

impl Prepared {
    /// COLMAP pixel of the original image for the centre of network pixel (x, y) (integers at
    /// pixel centres, the OpenCV convention networks use).
    pub fn to_original(&self, x: f32, y: f32) -> [f32; 2] {
        [((x as f64 + 0.5) * self.scale_x) as f32, ((y as f64 + 0.5) * self.scale_y) as f32]
    }

    /// True when network pixel (x, y) lies on image content, not padding.
    pub fn in_content(&self, x: f32, y: f32) -> bool {
        x >= 0.0 && y >= 0.0 && x < self.content_width as f32 && y < self.content_height as f32
    }
}

/// Content and padded length of one axis: scaled by `s`, floored to a multiple when at least one
/// multiple long, else kept (≥ 1 px) and padded up to one multiple.
fn axis_sizes(len: u32, s: f64, multiple: usize) -> (usize, usize) {
    let scaled = len as f64 * s;
    if scaled >= multiple as f64 {
        let c = (scaled / multiple as f64).floor() as usize * multiple;
        (c, c)
    } else {
        let c = (scaled.round() as usize).clamp(1, multiple);
        (c, multiple)
    }
}

/// Resampling taps of one axis from `n_in` to `n_out` samples: (first index, weights).
/// Up to 2× down it is torch's bilinear with align_corners = false (what XFeat uses); beyond,
/// a triangle filter widened by the factor (torch's antialias = True), so huge images do not alias.
fn axis_taps(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = n_in as f64 / n_out as f64;
    let mut taps = Vec::with_capacity(n_out);
    if scale <= 2.0 {
        for o in 0..n_out {
            let src = (scale * (o as f64 + 0.5) - 0.5).max(0.0);
            let i0 = (src.floor() as usize).min(n_in - 1);
            let l1 = (src - i0 as f64) as f32;
            if i0 + 1 < n_in {
                taps.push((i0, vec![1.0 - l1, l1]));
            } else {
                taps.push((i0, vec![1.0]));
            }
        }
    } else {
        for o in 0..n_out {
            let centre = scale * (o as f64 + 0.5);
            let lo = ((centre - scale).floor().max(0.0)) as usize;
            let hi = ((centre + scale).ceil() as usize).min(n_in);
            let mut w: Vec<f32> =
                (lo..hi).map(|i| (1.0 - ((i as f64 + 0.5 - centre) / scale).abs()).max(0.0) as f32).collect();
            let sum: f32 = w.iter().sum();
            if sum > 0.0 {
                w.iter_mut().for_each(|v| *v /= sum);
            }
            taps.push((lo, w));
        }
    }
    taps
}

/// One row of the view as float planes in [0, 1] (`planes × width`).
fn row_planes(img: &ImageView, y: usize, planes: Planes, out: &mut [f32]) {
    let w = img.width as usize;
    let row = &img.data[y * img.stride_bytes..y * img.stride_bytes + w * img.format.channels()];
    match (img.format, planes) {
        (PixelFormat::Gray8, Planes::Gray) => {
            for (o, &v) in out.iter_mut().zip(row) {
                *o = v as f32 / 255.0;
            }
        }
        (PixelFormat::Gray8, Planes::Rgb) => {
            for c in 0..3 {
                for (o, &v) in out[c * w..(c + 1) * w].iter_mut().zip(row) {
                    *o = v as f32 / 255.0;
                }
            }
        }
        (PixelFormat::Rgb8 | PixelFormat::Bgr8, Planes::Gray) => {
            for (o, p) in out.iter_mut().zip(row.chunks_exact(3)) {
                // XFeat: mean of the three channels of the [0,1] image
                *o = (p[0] as f32 / 255.0 + p[1] as f32 / 255.0 + p[2] as f32 / 255.0) / 3.0;
            }
        }
        (f, Planes::Rgb) => {
            let order = if f == PixelFormat::Bgr8 { [2, 1, 0] } else { [0, 1, 2] };
            for (c, &src) in order.iter().enumerate() {
                for (o, p) in out[c * w..(c + 1) * w].iter_mut().zip(row.chunks_exact(3)) {
                    *o = p[src] as f32 / 255.0;
                }
            }
        }
    }
}

/// Converts, downscales so that the longer side is at most `max_side`, resizes each side to a
/// multiple of `multiple` (floor, as XFeat) or pads a side shorter than `multiple` by repeating the
/// edge. Works row by row so a huge image never exists as floats at full size.
pub fn prepare(img: &ImageView, planes: Planes, max_side: u32, multiple: usize) -> Result<Prepared> {
    img.validate()?;
    if multiple == 0 || (max_side as usize) < multiple {
        return Err(Error::invalid(format!("max image side {max_side} must be ≥ {multiple}")));
    }
    let (w, h) = (img.width as usize, img.height as usize);
    let s = (max_side as f64 / w.max(h) as f64).min(1.0);
    let (cw, pw) = axis_sizes(img.width, s, multiple);
    let (ch, ph) = axis_sizes(img.height, s, multiple);
    resample(img, planes, (cw, pw), (ch, ph))
}

/// Resizes to exactly `width × height` (for models exported at a fixed input size).
pub fn prepare_exact(img: &ImageView, planes: Planes, width: usize, height: usize) -> Result<Prepared> {
    img.validate()?;
    if width == 0 || height == 0 || width > 1 << 15 || height > 1 << 15 {
        return Err(Error::invalid(format!("model input size {width}×{height} unusable")));
    }
    resample(img, planes, (width, width), (height, height))
}

/// Resamples to content `cw × ch`, padded to `pw × ph` by repeating the last column / row.
fn resample(img: &ImageView, planes: Planes, (cw, pw): (usize, usize), (ch, ph): (usize, usize)) -> Result<Prepared> {
    let (w, h) = (img.width as usize, img.height as usize);
    let np = match planes {
        Planes::Gray => 1,
        Planes::Rgb => 3,
    };
    let xt = axis_taps(w, cw);
    let yt = axis_taps(h, ch);
    // horizontal pass: every input row → cw samples per plane
    let mut rowbuf = vec![0f32; np * w];
    let mut hpass = vec![0f32; np * h * cw];
    for y in 0..h {
        row_planes(img, y, planes, &mut rowbuf);
        for p in 0..np {
            let src = &rowbuf[p * w..(p + 1) * w];
            let dst = &mut hpass[(p * h + y) * cw..(p * h + y + 1) * cw];
            for (d, (start, wt)) in dst.iter_mut().zip(&xt) {
                *d = wt.iter().zip(&src[*start..]).map(|(a, b)| a * b).sum();
            }
        }
    }
    // vertical pass into the padded output, then edge padding
    let mut data = vec![0f32; np * ph * pw];
    for p in 0..np {
        for (y, (start, wt)) in yt.iter().enumerate() {
            let dst = &mut data[(p * ph + y) * pw..(p * ph + y) * pw + cw];
            dst.iter_mut().for_each(|v| *v = 0.0);
            for (k, &wk) in wt.iter().enumerate() {
                let src = &hpass[(p * h + start + k) * cw..(p * h + start + k + 1) * cw];
                for (d, s) in dst.iter_mut().zip(src) {
                    *d += wk * s;
                }
            }
            let edge = data[(p * ph + y) * pw + cw - 1];
            data[(p * ph + y) * pw + cw..(p * ph + y + 1) * pw].iter_mut().for_each(|v| *v = edge);
        }
        for y in ch..ph {
            let (a, b) = data.split_at_mut((p * ph + y) * pw);
            b[..pw].copy_from_slice(&a[(p * ph + ch - 1) * pw..(p * ph + ch) * pw]);
        }
    }
    Ok(Prepared {
        data,
        planes: np,
        width: pw,
        height: ph,
        content_width: cw,
        content_height: ch,
        scale_x: w as f64 / cw as f64,
        scale_y: h as f64 / ch as f64,
        original_width: img.width,
        original_height: img.height,
    })
}

/// An owned 8-bit image (for the CLI, benchmarks and tests).
#[derive(Clone, Debug)]
pub struct OwnedImage {
    /// Packed pixel bytes.
    pub data: Vec<u8>,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Layout.
    pub format: PixelFormat,
}

impl OwnedImage {
    /// A view of it.
    pub fn view(&self) -> Result<ImageView<'_>> {
        ImageView::packed(&self.data, self.width, self.height, self.format)
    }
}

/// Decodes a PNG / JPEG file to RGB8 (grey files are expanded).
pub fn load_rgb(path: &Path) -> Result<OwnedImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let img = ::image::load_from_memory(&bytes).map_err(|e| Error::Image(format!("{}: {e}", path.display())))?;
    let rgb = img.to_rgb8();
    let (width, height) = rgb.dimensions();
    Ok(OwnedImage { data: rgb.into_raw(), width, height, format: PixelFormat::Rgb8 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(d: &[u8], w: u32, h: u32, f: PixelFormat) -> ImageView<'_> {
        ImageView::packed(d, w, h, f).unwrap()
    }

    #[test]
    fn features_gray_is_plain_mean_and_bgr_matches_rgb() {
        let rgb = [255u8, 0, 0, 0, 0, 255, 30, 60, 90, 10, 20, 30];
        let bgr = [0u8, 0, 255, 255, 0, 0, 90, 60, 30, 30, 20, 10];
        let a = prepare(&view(&rgb, 2, 2, PixelFormat::Rgb8), Planes::Gray, 4096, 1).unwrap();
        let b = prepare(&view(&bgr, 2, 2, PixelFormat::Bgr8), Planes::Gray, 4096, 1).unwrap();
        assert_eq!(a.data, b.data);
        assert!((a.data[0] - 1.0 / 3.0).abs() < 1e-6);
        assert!((a.data[2] - 60.0 / 255.0).abs() < 1e-6);
        let c = prepare(&view(&bgr, 2, 2, PixelFormat::Bgr8), Planes::Rgb, 4096, 1).unwrap();
        assert_eq!(c.data[0], 1.0); // R plane, first pixel
        assert_eq!(c.data[4 + 1], 0.0); // G plane, second pixel
        assert_eq!(c.data[8 + 1], 1.0); // B plane, second pixel
    }

    #[test]
    fn features_resize_matches_torch_bilinear() {
        // torch: F.interpolate(arange(6.)[None,None,None], size=(1,4), mode='bilinear', align_corners=False)
        // = [0.25, 1.75, 3.25, 4.75]
        let t = axis_taps(6, 4);
        let src: Vec<f32> = (0..6).map(|v| v as f32).collect();
        let got: Vec<f32> = t.iter().map(|(s, w)| w.iter().zip(&src[*s..]).map(|(a, b)| a * b).sum()).collect();
        for (g, e) in got.iter().zip([0.25, 1.75, 3.25, 4.75]) {
            assert!((g - e).abs() < 1e-6, "{got:?}");
        }
        // upscaling 2 → 4: [0, 0.25, 0.75, 1]
        let t = axis_taps(2, 4);
        let got: Vec<f32> = t.iter().map(|(s, w)| w.iter().zip(&src[*s..]).map(|(a, b)| a * b).sum()).collect();
        for (g, e) in got.iter().zip([0.0, 0.25, 0.75, 1.0]) {
            assert!((g - e).abs() < 1e-6, "{got:?}");
        }
        // identity
        let t = axis_taps(5, 5);
        assert!(t.iter().enumerate().all(|(i, (s, w))| *s == i && (w[0] - 1.0).abs() < 1e-12));
    }

    #[test]
    fn features_sizes_floor_to_32_pad_small_and_cap() {
        let d = vec![128u8; 100 * 70];
        let p = prepare(&view(&d, 100, 70, PixelFormat::Gray8), Planes::Gray, 4096, 32).unwrap();
        assert_eq!((p.width, p.height, p.content_width, p.content_height), (96, 64, 96, 64));
        assert!((p.data[5] - 128.0 / 255.0).abs() < 1e-6);
        let k = p.to_original(0.0, 0.0);
        assert!((k[0] - 0.5 * 100.0 / 96.0).abs() < 1e-6 && (k[1] - 0.5 * 70.0 / 64.0).abs() < 1e-6);
        // small: 20 × 10 padded to 32 × 32, content kept at full resolution
        let d = vec![7u8; 20 * 10];
        let p = prepare(&view(&d, 20, 10, PixelFormat::Gray8), Planes::Gray, 4096, 32).unwrap();
        assert_eq!((p.width, p.height, p.content_width, p.content_height), (32, 32, 20, 10));
        assert!(p.data.iter().all(|v| (v - 7.0 / 255.0).abs() < 1e-6));
        assert!(p.in_content(19.0, 9.0) && !p.in_content(20.0, 3.0));
        // huge: capped at 640 on the long side
        let d = vec![0u8; 4000 * 300 * 3];
        let p = prepare(&view(&d, 4000, 300, PixelFormat::Rgb8), Planes::Gray, 640, 32).unwrap();
        assert_eq!((p.width, p.height), (640, 32));
        assert!(prepare(&view(&d, 4000, 300, PixelFormat::Rgb8), Planes::Gray, 16, 32).is_err());
    }

    #[test]
    fn features_antialiased_downscale_keeps_mean() {
        // a 1-px checkerboard downscaled 8× must come out flat grey, not aliased
        let (w, h) = (256usize, 256usize);
        let d: Vec<u8> = (0..w * h).map(|i| if (i % w + i / w) % 2 == 0 { 255 } else { 0 }).collect();
        let p = prepare(&view(&d, w as u32, h as u32, PixelFormat::Gray8), Planes::Gray, 32, 32).unwrap();
        assert_eq!((p.width, p.height), (32, 32));
        assert!(p.data.iter().all(|v| (v - 0.5).abs() < 0.02), "{:?}", &p.data[..8]);
    }
}
