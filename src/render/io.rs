//! Render outputs as files: colour PNG/JPEG, depth as single-channel 32-bit float OpenEXR
//! (channel "Y", as OpenCV writes and reads one-channel float images, and as Render2Loc stores
//! depth) or as a NumPy `.npy` float32 array.

use crate::error::{Error, Result};
use std::path::Path;

/// Writes RGB8 (row-major, `w*h*3` bytes) to a PNG or JPEG chosen by the extension.
pub fn write_color(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    if rgb.len() != width as usize * height as usize * 3 || width == 0 || height == 0 {
        return Err(Error::invalid(format!("colour buffer of {} bytes for {width}x{height}", rgb.len())));
    }
    image::save_buffer(path, rgb, width, height, image::ExtendedColorType::Rgb8)
        .map_err(|e| crate::error::Error::Image(format!("{}: {e}", path.display())))
}

/// Writes a depth map (`w*h` f32, NaN = no hit) to `.exr` (float32, channel "Y") or `.npy`.
pub fn write_depth(path: &Path, width: u32, height: u32, depth: &[f32]) -> Result<()> {
    if depth.len() != width as usize * height as usize || width == 0 || height == 0 {
        return Err(Error::invalid(format!("depth buffer of {} values for {width}x{height}", depth.len())));
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).unwrap_or_default();
    match ext.as_str() {
        "exr" => write_exr(path, width as usize, height as usize, depth),
        "npy" => write_npy(path, width as usize, height as usize, depth),
        _ => Err(Error::Unsupported(format!("{}: depth must be .exr or .npy", path.display()))),
    }
}

fn write_exr(path: &Path, w: usize, h: usize, depth: &[f32]) -> Result<()> {
    use exr::prelude::*;
    let channels = SpecificChannels::build().with_channel("Y").with_pixel_fn(|p: Vec2<usize>| (depth[p.y() * w + p.x()],));
    let mut layer = Layer::new((w, h), LayerAttributes::default(), Encoding::SMALL_LOSSLESS, channels);
    layer.attributes.layer_name = None;
    let image = Image::from_layer(layer);
    image.write().to_file(path).map_err(|e| crate::error::Error::Image(format!("{}: {e}", path.display())))
}

fn write_npy(path: &Path, w: usize, h: usize, depth: &[f32]) -> Result<()> {
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': ({h}, {w}), }}");
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to 64 bytes, '\n'.
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut bytes = Vec::with_capacity(10 + header.len() + depth.len() * 4);
    bytes.extend_from_slice(b"\x93NUMPY\x01\x00");
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    for d in depth {
        bytes.extend_from_slice(&d.to_le_bytes());
    }
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// Reads a depth map written by [`write_depth`] (`.exr` with a "Y" channel, or `.npy` `<f4`):
/// `(width, height, values)`.
pub fn read_depth(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let ext = path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).unwrap_or_default();
    match ext.as_str() {
        "exr" => read_exr(path),
        "npy" => read_npy(path),
        _ => Err(Error::Unsupported(format!("{}: depth must be .exr or .npy", path.display()))),
    }
}

fn read_exr(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    use exr::prelude::*;
    let img = read()
        .no_deep_data()
        .largest_resolution_level()
        .specific_channels()
        .required("Y")
        .collect_pixels(
            |res: Vec2<usize>, _| (res.width(), vec![0f32; res.area()]),
            |acc: &mut (usize, Vec<f32>), p: Vec2<usize>, (y,): (f32,)| acc.1[p.y() * acc.0 + p.x()] = y,
        )
        .first_valid_layer()
        .all_attributes()
        .from_file(path)
        .map_err(|e| crate::error::Error::Image(format!("{}: {e}", path.display())))?;
    let size = img.layer_data.size;
    let (_, values) = img.layer_data.channel_data.pixels;
    Ok((size.width() as u32, size.height() as u32, values))
}

fn read_npy(path: &Path) -> Result<(u32, u32, Vec<f32>)> {
    let b = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |m: &str| Error::parse(path, 0, m.to_string());
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file"));
    }
    let (hlen, start) = if b[6] == 1 {
        (u16::from_le_bytes([b[8], b[9]]) as usize, 10)
    } else if b.len() >= 12 {
        (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12)
    } else {
        return Err(bad("truncated header"));
    };
    let header = b.get(start..start + hlen).ok_or_else(|| bad("truncated header"))?;
    let header = String::from_utf8_lossy(header);
    if !header.contains("'<f4'") || header.contains("'fortran_order': True") {
        return Err(bad("expected little-endian float32, C order"));
    }
    let shape = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .map(|s| s.trim().trim_start_matches('(').to_string())
        .ok_or_else(|| bad("no shape"))?;
    let dims: Vec<usize> =
        shape.split(',').filter(|s| !s.trim().is_empty()).map(|s| s.trim().parse::<usize>()).collect::<std::result::Result<_, _>>().map_err(|_| bad("bad shape"))?;
    if dims.len() != 2 {
        return Err(bad("expected a 2-D array"));
    }
    let data = &b[start + hlen..];
    if data.len() != dims[0] * dims[1] * 4 {
        return Err(bad("data size does not match the shape"));
    }
    let values = data.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    Ok((dims[1] as u32, dims[0] as u32, values))
}
