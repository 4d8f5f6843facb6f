//! The binary tile formats of 3D Tiles 1.0 (still served by 1.1 tilesets): Batched 3D Model
//! (`b3dm`), Instanced 3D Model (`i3dm`), Composite (`cmpt`) and Point Cloud (`pnts`), told
//! apart by their magic, with glTF / GLB content as is.
//!
//! - `b3dm`: the GLB after the feature and batch tables, placed by `RTC_CENTER`.
//! - `i3dm`: one glTF (embedded, or a URI beside the tile) drawn once per instance. An instance
//!   is `POSITION` (or `POSITION_QUANTIZED` · `QUANTIZED_VOLUME_SCALE` / 65535 +
//!   `QUANTIZED_VOLUME_OFFSET`), turned so the model's x is `NORMAL_RIGHT` and its y `NORMAL_UP`
//!   (or their oct-encoded `_OCT32P` forms; without them, `EAST_NORTH_UP` stands it in the WGS84
//!   east-north-up frame at its position, else it is not turned), scaled by `SCALE` ·
//!   `SCALE_NON_UNIFORM`. Order, as the format says: glTF nodes, Y-up → Z-up, the instance,
//!   `RTC_CENTER`, the tile transform. The triangles are copied per instance (the map is one
//!   mesh); the map's triangle cap bounds them.
//! - `cmpt`: its inner tiles, each loaded as a content of the same tile (nested up to
//!   [`MAX_COMPOSITE_DEPTH`]).
//! - `pnts`: points have no surface to render: skipped and counted
//!   (`LoadStats::point_cloud_contents_skipped`).
//!
//! Bad input (truncated headers, tables past the tile, a property past the feature table, too
//! few instances' worth of data, NaN, a zero orientation vector) is `Error::Parse` naming the
//! file and the field; every length is checked before it is used.

use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Vector3};
use serde_json::Value;

use super::load::Builder;
use crate::geo::ecef::{ecef_to_geodetic, enu_from_ecef_rotation};
use crate::geo::ellipsoid::Ellipsoid;
use crate::{Error, Result};

/// Deepest nesting of composite tiles followed.
pub(crate) const MAX_COMPOSITE_DEPTH: usize = 8;

/// What one content file held.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub(crate) struct Loaded {
    /// Mesh contents (b3dm, i3dm, glTF) read.
    pub meshes: usize,
    /// Point clouds skipped.
    pub point_clouds: usize,
}

/// Where a tile's content goes: `tile` (tile frame → map) and `to_map` (the tileset's frame,
/// ECEF for a tileset on the Earth, → map), which `EAST_NORTH_UP` instances need.
#[derive(Clone, Copy)]
pub(crate) struct Place<'a> {
    pub tile: &'a Matrix4<f64>,
    pub to_map: &'a Matrix4<f64>,
}

/// Loads the tile content `bytes` read from `p`, placed by `at`.
pub(crate) fn load_content(p: &Path, bytes: &[u8], at: Place<'_>, b: &mut Builder) -> Result<Loaded> {
    let mut out = Loaded::default();
    content(p, bytes, at, 0, b, &mut out)?;
    b.mesh.stats.point_cloud_contents_skipped += out.point_clouds;
    Ok(out)
}

fn content(p: &Path, bytes: &[u8], at: Place<'_>, depth: usize, b: &mut Builder, out: &mut Loaded) -> Result<()> {
    let m = at.tile;
    let ext = p.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    if bytes.len() < 4 && ext != "gltf" {
        return Err(Error::parse(p, 0, format!("tile content of {} bytes, too short for a header", bytes.len())));
    }
    match (bytes.get(..4), ext.as_str()) {
        (Some(b"b3dm"), _) => {
            let (glb, rtc) = b3dm(p, bytes)?;
            super::gltf::load_gltf_bytes(p, glb, &[m * Matrix4::new_translation(&rtc)], b)?;
            out.meshes += 1;
        }
        (Some(b"i3dm"), _) => {
            i3dm(p, bytes, at, b)?;
            out.meshes += 1;
        }
        (Some(b"cmpt"), _) => cmpt(p, bytes, at, depth, b, out)?,
        (Some(b"pnts"), _) => out.point_clouds += 1,
        (Some(b"glTF"), _) | (_, "gltf") => {
            super::gltf::load_gltf_bytes(p, bytes, std::slice::from_ref(m), b)?;
            out.meshes += 1;
        }
        (magic, _) => {
            let shown = magic.map(|m| String::from_utf8_lossy(m).escape_debug().to_string()).unwrap_or_default();
            return Err(Error::Unsupported(format!(
                "{}: tile content with magic {shown:?} (b3dm, i3dm, cmpt, pnts and glTF are read)",
                p.display()
            )));
        }
    }
    Ok(())
}

/// Little-endian u32 at `o`, if the bytes hold it.
fn u32_at(bytes: &[u8], o: usize) -> Option<usize> {
    bytes.get(o..o.checked_add(4)?).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
}

/// The first `header / 4` words of a tile header (magic, version 1, byteLength, …), with
/// the byteLength checked against the bytes there and the header's own length.
fn header_words(bytes: &[u8], header: usize, err: &dyn Fn(String) -> Error) -> Result<Vec<usize>> {
    let h: Vec<usize> = (0..header / 4).map(|k| u32_at(bytes, 4 * k)).collect::<Option<_>>().ok_or_else(|| err("header truncated".into()))?;
    if h[1] != 1 {
        return Err(err(format!("version {}", h[1])));
    }
    if h[2] > bytes.len() || h[2] < header {
        return Err(err(format!("says {} bytes, the file has {}", h[2], bytes.len())));
    }
    Ok(h)
}

/// The four tables after a `header`-byte header (their lengths are its words 3..7) and the
/// body after them, checked against the tile's `byteLength`.
struct Sections<'a> {
    ft_json: &'a [u8],
    ft_bin: &'a [u8],
    body: &'a [u8],
}

fn sections<'a>(bytes: &'a [u8], header: usize, err: &dyn Fn(String) -> Error) -> Result<Sections<'a>> {
    let h = header_words(bytes, header, err)?;
    let total = h[2];
    let lens = [h[3], h[4], h[5], h[6]];
    let mut at = header;
    let mut ends = [0usize; 4];
    for (k, l) in lens.iter().enumerate() {
        at = at.checked_add(*l).filter(|&e| e <= total).ok_or_else(|| err("tables run past the tile".into()))?;
        ends[k] = at;
    }
    Ok(Sections { ft_json: &bytes[header..ends[0]], ft_bin: &bytes[ends[0]..ends[1]], body: &bytes[ends[3]..total] })
}

/// A feature table: its JSON header and binary body.
struct FeatureTable<'a> {
    json: Value,
    bin: &'a [u8],
    path: &'a Path,
    format: &'static str,
}

impl<'a> FeatureTable<'a> {
    fn parse(path: &'a Path, format: &'static str, s: &Sections<'a>) -> Result<FeatureTable<'a>> {
        let json = if s.ft_json.iter().all(|&c| c == b' ' || c == 0) {
            Value::Object(Default::default())
        } else {
            serde_json::from_slice(s.ft_json).map_err(|e| Error::parse(path, 0, format!("{format}: feature table JSON: {e}")))?
        };
        if !json.is_object() {
            return Err(Error::parse(path, 0, format!("{format}: the feature table JSON is not an object")));
        }
        Ok(FeatureTable { json, bin: s.ft_bin, path, format })
    }

    fn err(&self, m: String) -> Error {
        Error::parse(self.path, 0, format!("{}: {m}", self.format))
    }

    /// `n` elements of `ncomp` components of property `name` from the binary body, as f64;
    /// `default_comp` is the semantic's component type when the reference names none.
    fn binary(&self, name: &str, r: &Value, default_comp: &str, ncomp: usize, n: usize) -> Result<Vec<f64>> {
        let off = r.get("byteOffset").and_then(Value::as_u64).ok_or_else(|| self.err(format!("{name}: no byteOffset")))? as usize;
        let comp = r.get("componentType").and_then(Value::as_str).unwrap_or(default_comp);
        let size = match comp {
            "BYTE" | "UNSIGNED_BYTE" => 1,
            "SHORT" | "UNSIGNED_SHORT" => 2,
            "INT" | "UNSIGNED_INT" | "FLOAT" => 4,
            "DOUBLE" => 8,
            c => return Err(self.err(format!("{name}: componentType {c:?}"))),
        };
        let len = n.checked_mul(ncomp).and_then(|c| c.checked_mul(size));
        let end = len.and_then(|l| l.checked_add(off)).filter(|&e| e <= self.bin.len());
        let Some(end) = end else {
            return Err(self.err(format!("{name}: {n} × {ncomp} {comp} values at byte {off} run past the feature table's {} bytes", self.bin.len())));
        };
        let d = &self.bin[off..end];
        Ok(d.chunks_exact(size)
            .map(|c| match comp {
                "BYTE" => c[0] as i8 as f64,
                "UNSIGNED_BYTE" => c[0] as f64,
                "SHORT" => i16::from_le_bytes([c[0], c[1]]) as f64,
                "UNSIGNED_SHORT" => u16::from_le_bytes([c[0], c[1]]) as f64,
                "INT" => i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
                "UNSIGNED_INT" => u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
                "FLOAT" => f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64,
                _ => f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]),
            })
            .collect())
    }

    /// A global property of `ncomp` numbers: inline (a number or an array) or a binary reference.
    fn global(&self, name: &str, default_comp: &str, ncomp: usize) -> Result<Option<Vec<f64>>> {
        let Some(v) = self.json.get(name) else { return Ok(None) };
        let vals = match v {
            Value::Number(x) => vec![x.as_f64().unwrap_or(f64::NAN)],
            Value::Array(a) => a.iter().map(|x| x.as_f64().unwrap_or(f64::NAN)).collect(),
            Value::Object(_) => self.binary(name, v, default_comp, ncomp, 1)?,
            _ => return Err(self.err(format!("{name} is not a number, an array or a binary reference"))),
        };
        if vals.len() != ncomp || !vals.iter().all(|x| x.is_finite()) {
            return Err(self.err(format!("{name} is not {ncomp} finite number(s)")));
        }
        Ok(Some(vals))
    }

    fn global_vec3(&self, name: &str) -> Result<Option<Vector3<f64>>> {
        Ok(self.global(name, "FLOAT", 3)?.map(|v| Vector3::new(v[0], v[1], v[2])))
    }

    /// A per-instance property (it must be a binary reference), `ncomp` components each.
    fn per_instance(&self, name: &str, default_comp: &str, ncomp: usize, n: usize) -> Result<Option<Vec<f64>>> {
        let Some(v) = self.json.get(name) else { return Ok(None) };
        if !v.is_object() {
            return Err(self.err(format!("{name} must refer to the binary body")));
        }
        let vals = self.binary(name, v, default_comp, ncomp, n)?;
        if let Some(k) = vals.iter().position(|x| !x.is_finite()) {
            return Err(self.err(format!("{name}: instance {} is not finite", k / ncomp)));
        }
        Ok(Some(vals))
    }
}

/// The GLB inside a Batched 3D Model and its `RTC_CENTER` (zero when absent).
///
/// Tiles written before 3D Tiles 1.0 have shorter headers without a feature table: 20 bytes
/// (`batchLength`, `batchTableByteLength`) or 24 (`batchTableJSONByteLength`,
/// `batchTableBinaryByteLength`, `batchLength`). They are told apart as CesiumJS does: read as
/// a current header, the word where the batch table's JSON (or binary) length would be is then
/// the start of the JSON or the GLB, `{"` / `glTF`, a length of at least 0x22000000 bytes that no
/// real table has.
pub(crate) fn b3dm<'a>(p: &Path, bytes: &'a [u8]) -> Result<(&'a [u8], Vector3<f64>)> {
    let err = |m: String| Error::parse(p, 0, format!("b3dm: {m}"));
    const TEXT: usize = 0x2200_0000;
    let legacy = match (u32_at(bytes, 20), u32_at(bytes, 24)) {
        (Some(bt_json), _) if bt_json >= TEXT => Some((20, u32_at(bytes, 16).unwrap_or(0))),
        (_, Some(bt_bin)) if bt_bin >= TEXT => Some((24, u32_at(bytes, 12).unwrap_or(0).saturating_add(u32_at(bytes, 16).unwrap_or(0)))),
        _ => None,
    };
    if let Some((header, tables)) = legacy {
        let total = header_words(bytes, 12, &err)?[2];
        let at = tables.checked_add(header).filter(|&a| a <= total).ok_or_else(|| err("tables run past the tile".into()))?;
        return Ok((&bytes[at..total], Vector3::zeros()));
    }
    let s = sections(bytes, 28, &err)?;
    let ft = FeatureTable::parse(p, "b3dm", &s)?;
    let rtc = ft.global_vec3("RTC_CENTER")?.unwrap_or_else(Vector3::zeros);
    Ok((s.body, rtc))
}

/// CesiumJS's `octDecodeInRange` with range 65535: the unit vector of an oct-encoded pair.
pub(crate) fn oct_decode(x: f64, y: f64) -> Vector3<f64> {
    let (mut x, mut y) = (x / 65535.0 * 2.0 - 1.0, y / 65535.0 * 2.0 - 1.0);
    let z = 1.0 - (x.abs() + y.abs());
    if z < 0.0 {
        let sign = |v: f64| if v < 0.0 { -1.0 } else { 1.0 };
        (x, y) = ((1.0 - y.abs()) * sign(x), (1.0 - x.abs()) * sign(y));
    }
    Vector3::new(x, y, z).normalize()
}

/// Loads an Instanced 3D Model: its glTF once per instance.
fn i3dm(p: &Path, bytes: &[u8], at: Place<'_>, b: &mut Builder) -> Result<()> {
    let m = at.tile;
    let err = |m: String| Error::parse(p, 0, format!("i3dm: {m}"));
    let s = sections(bytes, 32, &err)?;
    let format = u32_at(bytes, 28).unwrap_or(u32::MAX as usize);
    let ft = FeatureTable::parse(p, "i3dm", &s)?;
    let n = ft.global("INSTANCES_LENGTH", "UNSIGNED_INT", 1)?.ok_or_else(|| err("no INSTANCES_LENGTH".into()))?[0];
    if !(n >= 0.0 && n.fract() == 0.0 && n <= u32::MAX as f64) {
        return Err(err(format!("INSTANCES_LENGTH {n}")));
    }
    // Every per-instance read below is checked against the table's bytes before it allocates.
    let n = n as usize;
    let rtc = ft.global_vec3("RTC_CENTER")?.unwrap_or_else(Vector3::zeros);
    let positions = match ft.per_instance("POSITION", "FLOAT", 3, n)? {
        Some(v) => v,
        None => {
            let q = ft.per_instance("POSITION_QUANTIZED", "UNSIGNED_SHORT", 3, n)?.ok_or_else(|| err("neither POSITION nor POSITION_QUANTIZED".into()))?;
            let off = ft.global_vec3("QUANTIZED_VOLUME_OFFSET")?;
            let scale = ft.global_vec3("QUANTIZED_VOLUME_SCALE")?;
            let (Some(off), Some(scale)) = (off, scale) else {
                return Err(err("POSITION_QUANTIZED without QUANTIZED_VOLUME_OFFSET and QUANTIZED_VOLUME_SCALE".into()));
            };
            q.chunks_exact(3).flat_map(|c| (0..3).map(move |k| c[k] * scale[k] / 65535.0 + off[k])).collect()
        }
    };
    let frames = match (ft.per_instance("NORMAL_UP", "FLOAT", 3, n)?, ft.per_instance("NORMAL_RIGHT", "FLOAT", 3, n)?) {
        (Some(u), Some(r)) => Some((u, r)),
        (None, None) => {
            match (ft.per_instance("NORMAL_UP_OCT32P", "UNSIGNED_SHORT", 2, n)?, ft.per_instance("NORMAL_RIGHT_OCT32P", "UNSIGNED_SHORT", 2, n)?) {
                (Some(u), Some(r)) => {
                    let dec = |v: &[f64]| v.chunks_exact(2).flat_map(|c| oct_decode(c[0], c[1]).as_slice().to_vec()).collect::<Vec<f64>>();
                    Some((dec(&u), dec(&r)))
                }
                (None, None) => None,
                _ => return Err(err("NORMAL_UP_OCT32P and NORMAL_RIGHT_OCT32P come together".into())),
            }
        }
        _ => return Err(err("NORMAL_UP and NORMAL_RIGHT come together".into())),
    };
    let enu = match ft.json.get("EAST_NORTH_UP") {
        None => false,
        Some(Value::Bool(v)) => *v,
        Some(_) => return Err(err("EAST_NORTH_UP is not a boolean".into())),
    };
    let scale = ft.per_instance("SCALE", "FLOAT", 1, n)?;
    let scale3 = ft.per_instance("SCALE_NON_UNIFORM", "FLOAT", 3, n)?;

    // The table holds them all (checked above); a placement each is a bound of its own.
    if n > super::gltf::MAX_PLACEMENTS {
        return Err(Error::ResourceLimit(format!("{}: i3dm: {n} instances exceed {}", p.display(), super::gltf::MAX_PLACEMENTS)));
    }
    let tile = m * Matrix4::new_translation(&rtc);
    // For EAST_NORTH_UP: tile frame → the tileset's (ECEF) frame, and the rotation that brings
    // an ECEF direction into the tile frame (the tile transform's rotation, undone).
    let ecef_from_tile = at.to_map.try_inverse().map(|inv| inv * tile);
    let rotation = |t: &Matrix4<f64>| {
        let cols: Vec<Vector3<f64>> = (0..3).map(|k| t.fixed_view::<3, 1>(0, k).normalize()).collect();
        Matrix3::from_columns(&cols)
    };
    let (tile_rot_inv, map_rot) = (rotation(m).transpose(), rotation(at.to_map));
    let mut placements = Vec::with_capacity(n);
    for k in 0..n {
        let pos = Vector3::new(positions[3 * k], positions[3 * k + 1], positions[3 * k + 2]);
        let rot = match &frames {
            Some((u, r)) => {
                let up = Vector3::new(u[3 * k], u[3 * k + 1], u[3 * k + 2]);
                let right = Vector3::new(r[3 * k], r[3 * k + 1], r[3 * k + 2]);
                // The format asks for orthonormal vectors; oct-encoded ones are so only to ~1e-5.
                // Made a rotation (up kept, right made square to it), as a renderer's quaternion is.
                let up = up.try_normalize(1e-9);
                let right = up.and_then(|u| (right - u * right.dot(&u)).try_normalize(1e-6));
                let (Some(up), Some(right)) = (up, right) else {
                    return Err(err(format!("instance {k}: NORMAL_UP and NORMAL_RIGHT do not span a frame")));
                };
                Matrix3::from_columns(&[right, up, right.cross(&up)])
            }
            None if enu => {
                // The frame at the instance's place on the Earth, brought into the tile frame.
                let ecef = ecef_from_tile.map(|e| e.transform_point(&pos.into()).coords).unwrap_or(pos);
                let g = ecef_to_geodetic(&Ellipsoid::WGS84, &ecef).map_err(|e| err(format!("instance {k}: EAST_NORTH_UP: {e}")))?;
                let ecef_from_enu = enu_from_ecef_rotation(g.lat_deg, g.lon_deg).inverse().into_inner();
                tile_rot_inv * map_rot * ecef_from_enu
            }
            None => Matrix3::identity(),
        };
        let mut sc = Vector3::repeat(scale.as_ref().map_or(1.0, |s| s[k]));
        if let Some(s3) = &scale3 {
            sc.component_mul_assign(&Vector3::new(s3[3 * k], s3[3 * k + 1], s3[3 * k + 2]));
        }
        let mut inst = (rot * Matrix3::from_diagonal(&sc)).to_homogeneous();
        inst.fixed_view_mut::<3, 1>(0, 3).copy_from(&pos);
        placements.push(tile * inst);
    }
    match format {
        1 => super::gltf::load_gltf_bytes(p, s.body, &placements, b),
        0 => {
            // A URI padded with spaces (or NULs) to the tile's alignment, relative to the tile.
            let uri = std::str::from_utf8(s.body).map_err(|_| err("the glTF URI is not UTF-8".into()))?;
            let uri = uri.trim_end_matches([' ', '\0']);
            if uri.is_empty() || uri.contains("://") || uri.starts_with("data:") {
                return Err(Error::Unsupported(format!("{}: i3dm glTF URI {uri:?} (a relative file path is read)", p.display())));
            }
            let gp = p.parent().unwrap_or(Path::new("")).join(super::gltf::percent_decode(uri));
            let g = super::gltf::read_regular_file(&gp)?;
            super::gltf::load_gltf_bytes(&gp, &g, &placements, b)
        }
        f => Err(err(format!("gltfFormat {f}"))),
    }
}

/// Loads the inner tiles of a Composite.
fn cmpt(p: &Path, bytes: &[u8], at: Place<'_>, depth: usize, b: &mut Builder, out: &mut Loaded) -> Result<()> {
    let err = |m: String| Error::parse(p, 0, format!("cmpt: {m}"));
    if depth >= MAX_COMPOSITE_DEPTH {
        return Err(err(format!("composites nested deeper than {MAX_COMPOSITE_DEPTH}")));
    }
    let h = header_words(bytes, 16, &err)?;
    let total = h[2];
    let place = at;
    let mut at = 16usize;
    for k in 0..h[3] {
        let len = u32_at(&bytes[..total], at + 8).ok_or_else(|| err(format!("inner tile {k} of {} starts past the end", h[3])))?;
        let end = at.checked_add(len).filter(|&e| len >= 12 && e <= total).ok_or_else(|| err(format!("inner tile {k}: byteLength {len} runs past the composite")))?;
        content(p, &bytes[at..end], place, depth + 1, b, out).map_err(|e| match e {
            Error::Parse { path, line, msg } => Error::Parse { path, line, msg: format!("cmpt inner tile {k}: {msg}") },
            e => e,
        })?;
        at = end;
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::gltf::tests::{glb, square};
    use crate::mesh::{load, LoadOptions, Mesh};
    use serde_json::{json, Value};

    /// The unit square over map x, y ∈ [0, 1] at height 0 (glTF's x-z ground plane), as a GLB.
    pub(crate) fn unit_square_glb() -> Vec<u8> {
        let (doc, bin) = square([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, -1.0], [0.0, 0.0, -1.0]]);
        glb(&doc, &bin)
    }

    /// `json` padded with spaces so that `at + len` is a multiple of 8.
    fn padded(json: &Value, at: usize) -> Vec<u8> {
        let mut v = serde_json::to_vec(json).unwrap();
        while (at + v.len()) % 8 != 0 {
            v.push(b' ');
        }
        v
    }

    /// An i3dm of feature table `ft` + `ft_bin` around `gltf` (`format` 1: a GLB, 0: a URI).
    pub(crate) fn i3dm_of(ft: &Value, ft_bin: &[u8], format: u32, gltf: &[u8]) -> Vec<u8> {
        let j = padded(ft, 32);
        let mut bin = ft_bin.to_vec();
        while bin.len() % 8 != 0 {
            bin.push(0);
        }
        let mut body = gltf.to_vec();
        while body.len() % 8 != 0 {
            body.push(if format == 0 { b' ' } else { 0 });
        }
        let total = 32 + j.len() + bin.len() + body.len();
        let mut out = b"i3dm".to_vec();
        for v in [1u32, total as u32, j.len() as u32, bin.len() as u32, 0, 0, format] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend(j);
        out.extend(bin);
        out.extend(body);
        out
    }

    /// A b3dm around `glb` with an RTC_CENTER.
    fn b3dm_of(glb: &[u8], rtc: [f64; 3]) -> Vec<u8> {
        b3dm_table(glb, &json!({"BATCH_LENGTH": 0, "RTC_CENTER": rtc}), &[])
    }

    /// A b3dm around `glb` with feature table `ft` + `bin` (padded to 8 bytes).
    fn b3dm_table(glb: &[u8], ft: &Value, bin: &[u8]) -> Vec<u8> {
        let j = padded(ft, 28);
        let mut bin = bin.to_vec();
        while bin.len() % 8 != 0 {
            bin.push(0);
        }
        let total = 28 + j.len() + bin.len() + glb.len();
        let mut out = b"b3dm".to_vec();
        for v in [1u32, total as u32, j.len() as u32, bin.len() as u32, 0, 0] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend(j);
        out.extend(bin);
        out.extend_from_slice(glb);
        out
    }

    /// A composite of `tiles`.
    pub(crate) fn cmpt_of(tiles: &[Vec<u8>]) -> Vec<u8> {
        let total = 16 + tiles.iter().map(Vec::len).sum::<usize>();
        let mut out = b"cmpt".to_vec();
        for v in [1u32, total as u32, tiles.len() as u32] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        for t in tiles {
            out.extend_from_slice(t);
        }
        out
    }

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn u16s(v: &[u16]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// A local tileset (no Earth frame) of one tile holding `content` as `name`, in a fresh folder.
    fn tileset_with(tag: &str, name: &str, content: &[u8], transform: Option<[f64; 16]>) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("renderloc-tilecontent-{tag}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), content).unwrap();
        let mut root = json!({"boundingVolume": {"sphere": [0, 0, 0, 1000]}, "geometricError": 0, "content": {"uri": name}});
        if let Some(t) = transform {
            root["transform"] = json!(t);
        }
        let ts = json!({"asset": {"version": "1.0"}, "geometricError": 0, "root": root});
        std::fs::write(dir.join("tileset.json"), serde_json::to_vec(&ts).unwrap()).unwrap();
        dir
    }

    /// The mesh's vertices in map coordinates, rounded to 1e-5 and sorted.
    pub(crate) fn vertex_set(m: &Mesh) -> Vec<[i64; 3]> {
        let mut v: Vec<[i64; 3]> = (0..m.positions.len()).map(|i| m.world_vertex(i)).map(|p| [p.x, p.y, p.z].map(|c| (c * 1e5).round() as i64)).collect();
        v.sort();
        v
    }

    /// The unit square's corners placed by each of `ms` (tile space), as `vertex_set` gives them.
    fn placed_squares(ms: &[Matrix4<f64>]) -> Vec<[i64; 3]> {
        let mut v: Vec<[i64; 3]> = ms
            .iter()
            .flat_map(|m| {
                [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]
                    .map(|[x, y]| m.transform_point(&nalgebra::Point3::new(x, y, 0.0)).coords)
                    .map(|p| [p.x, p.y, p.z].map(|c| (c * 1e5).round() as i64))
            })
            .collect();
        v.sort();
        v
    }

    fn trs(t: [f64; 3], r: Matrix3<f64>, s: [f64; 3]) -> Matrix4<f64> {
        let mut m = (r * Matrix3::from_diagonal(&Vector3::from(s))).to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::from(t));
        m
    }

    #[test]
    fn instances_are_placed_scaled_and_turned_as_the_format_says() {
        // Three instances: moved; turned 90° about +Z (right = +y, up = −x) and scaled 2 × 3 × 1;
        // scaled uniformly by 0.5 and non-uniformly. RTC_CENTER and a tile transform on top.
        let pos = [10.0f32, 0.0, 0.0, 0.0, 20.0, 1.0, -5.0, -5.0, 2.0];
        let up = [0.0f32, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
        let right = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0];
        let scale = [1.0f32, 1.0, 0.5];
        let s3 = [1.0f32, 1.0, 1.0, 2.0, 3.0, 1.0, 1.0, 4.0, 1.0];
        let mut bin = f32s(&pos);
        bin.extend(f32s(&up));
        bin.extend(f32s(&right));
        bin.extend(f32s(&scale));
        bin.extend(f32s(&s3));
        let ft = json!({
            "INSTANCES_LENGTH": 3, "RTC_CENTER": [100.0, 200.0, 0.0],
            "POSITION": {"byteOffset": 0}, "NORMAL_UP": {"byteOffset": 36}, "NORMAL_RIGHT": {"byteOffset": 72},
            "SCALE": {"byteOffset": 108}, "SCALE_NON_UNIFORM": {"byteOffset": 120}
        });
        let tile = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1000.0, 0.0, 50.0, 1.0];
        let dir = tileset_with("place", "t.i3dm", &i3dm_of(&ft, &bin, 1, &unit_square_glb()), Some(tile));
        let m = load(&dir, &LoadOptions::default()).unwrap();
        let rz = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let base = Matrix4::new_translation(&Vector3::new(1100.0, 200.0, 50.0));
        let want = [
            base * trs([10.0, 0.0, 0.0], Matrix3::identity(), [1.0; 3]),
            base * trs([0.0, 20.0, 1.0], rz, [2.0, 3.0, 1.0]),
            base * trs([-5.0, -5.0, 2.0], Matrix3::identity(), [0.5, 2.0, 0.5]),
        ];
        assert_eq!((m.num_triangles(), m.stats.files), (6, 1));
        assert_eq!(vertex_set(&m), placed_squares(&want));
        // Frames are made rotations: an up vector of length 2 (and a right one not square to
        // it) neither scales nor shears the copy.
        let mut bin2 = bin.clone();
        bin2[36..48].copy_from_slice(&f32s(&[0.0, 2.0, 0.0]));
        bin2[72..84].copy_from_slice(&f32s(&[1.0, 0.3, 0.0]));
        let dir2 = tileset_with("ortho", "t.i3dm", &i3dm_of(&ft, &bin2, 1, &unit_square_glb()), Some(tile));
        assert_eq!(vertex_set(&load(&dir2, &LoadOptions::default()).unwrap()), placed_squares(&want));
        std::fs::remove_dir_all(&dir2).ok();
        // Outward faces stay outward: every square's normal is +Z (none is mirrored).
        for t in &m.triangles {
            let p = t.map(|i| m.world_vertex(i as usize));
            assert!((p[1] - p[0]).cross(&(p[2] - p[0])).z > 0.0);
        }

        // The same instances quantized and oct-encoded (the format's example frame: up +y,
        // right +x, i.e. not turned), from a glTF named by URI beside the tile.
        let q = [0u16, 0, 0, 65535, 0, 0, 0, 0, 65535];
        let mut bin = u16s(&q);
        bin.extend(u16s(&[32768, 65535, 32768, 65535, 32768, 65535]));
        bin.extend(u16s(&[65535, 32768, 65535, 32768, 65535, 32768]));
        let ft = json!({
            "INSTANCES_LENGTH": 3, "QUANTIZED_VOLUME_OFFSET": [-250.0, 0.0, -250.0], "QUANTIZED_VOLUME_SCALE": [500.0, 0.0, 500.0],
            "POSITION_QUANTIZED": {"byteOffset": 0}, "NORMAL_UP_OCT32P": {"byteOffset": 18}, "NORMAL_RIGHT_OCT32P": {"byteOffset": 30}
        });
        let dir = tileset_with("quant", "t.i3dm", &i3dm_of(&ft, &bin, 0, b"model%20a.glb"), None);
        std::fs::write(dir.join("model a.glb"), unit_square_glb()).unwrap();
        let m = load(&dir, &LoadOptions::default()).unwrap();
        let r = Matrix3::identity();
        let want = [trs([-250.0, 0.0, -250.0], r, [1.0; 3]), trs([250.0, 0.0, -250.0], r, [1.0; 3]), trs([-250.0, 0.0, 250.0], r, [1.0; 3])];
        // Oct-encoded frames are unit vectors to ~1e-5: compare at 1e-3 m.
        let coarse = |v: Vec<[i64; 3]>| v.into_iter().map(|p| p.map(|c| (c as f64 / 100.0).round() as i64)).collect::<Vec<_>>();
        assert_eq!(coarse(vertex_set(&m)), coarse(placed_squares(&want)));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn east_north_up_instances_stand_upright_on_the_earth() {
        // A 2 m pole (glTF +Y) at two places 300 m apart on the ellipsoid at 47° N, 8° E: in the
        // map's local ENU frame each stands along +Z.
        let mut bin = Vec::new();
        for p in [[0.0f32, 0.0, 0.0], [0.0, 2.0, 0.0], [0.1, 0.0, 0.0]] {
            bin.extend(f32s(&p));
        }
        let doc = json!({
            "asset": {"version": "2.0"}, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}],
            "buffers": [{"byteLength": 36}], "bufferViews": [{"buffer": 0, "byteLength": 36}],
            "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}]
        });
        let ell = Ellipsoid::WGS84;
        let at = |lat: f64, lon: f64| crate::geo::ecef::geodetic_to_ecef(&ell, &crate::geo::ecef::Geodetic::new(lat, lon, 0.0).unwrap()).unwrap();
        let (a, c) = (at(47.0, 8.0), at(47.0, 8.004));
        let rtc = a;
        let rel: Vec<f32> = [a - rtc, c - rtc].iter().flat_map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect();
        let ft = json!({"INSTANCES_LENGTH": 2, "RTC_CENTER": [rtc.x, rtc.y, rtc.z], "EAST_NORTH_UP": true, "POSITION": {"byteOffset": 0}});
        let dir = tileset_with("enu", "t.i3dm", &i3dm_of(&ft, &f32s(&rel), 1, &glb(&doc, &bin)), None);
        // The root volume on the Earth makes the map an ENU frame there.
        let mut ts: Value = serde_json::from_slice(&std::fs::read(dir.join("tileset.json")).unwrap()).unwrap();
        ts["root"]["boundingVolume"] = json!({"sphere": [a.x, a.y, a.z, 500.0]});
        std::fs::write(dir.join("tileset.json"), serde_json::to_vec(&ts).unwrap()).unwrap();
        let upright = |m: &Mesh| {
            assert!(m.georef.as_ref().is_some_and(|g| g.srs.starts_with("ENU:")));
            assert_eq!(m.num_triangles(), 2);
            for t in &m.triangles {
                let p = t.map(|i| m.world_vertex(i as usize));
                let pole = p[1] - p[0];
                // Each ENU frame is the map's to the curvature over 300 m (5e-5 rad).
                assert!((pole - Vector3::new(0.0, 0.0, 2.0)).norm() < 2e-4, "{pole}");
                assert!((p[2] - p[0] - Vector3::new(0.1, 0.0, 0.0)).norm() < 2e-4, "{}", p[2] - p[0]);
            }
        };
        upright(&load(&dir, &LoadOptions::default()).unwrap());
        // The same instances in a tile placed by an ENU → ECEF transform (local positions, as
        // ContextCapture writes): the frame is taken where the instance is on the Earth.
        let enu = crate::geo::ecef::LocalEnu::new(ell, crate::geo::ecef::Geodetic::new(47.0, 8.0, 0.0).unwrap()).unwrap();
        let mut tr = enu.enu_from_ecef().inverse().into_inner().to_homogeneous();
        tr.fixed_view_mut::<3, 1>(0, 3).copy_from(&a);
        let local: Vec<f32> = [Vector3::zeros(), enu.ecef_to_enu(&c)].iter().flat_map(|v| [v.x as f32, v.y as f32, v.z as f32]).collect();
        let ft = json!({"INSTANCES_LENGTH": 2, "EAST_NORTH_UP": true, "POSITION": {"byteOffset": 0}});
        std::fs::write(dir.join("t.i3dm"), i3dm_of(&ft, &f32s(&local), 1, &glb(&doc, &bin))).unwrap();
        ts["root"]["transform"] = json!(tr.as_slice());
        ts["root"]["boundingVolume"] = json!({"sphere": [0, 0, 0, 500.0]});
        std::fs::write(dir.join("tileset.json"), serde_json::to_vec(&ts).unwrap()).unwrap();
        upright(&load(&dir, &LoadOptions::default()).unwrap());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn composites_hold_every_tile_kind_and_point_clouds_are_skipped() {
        let sq = unit_square_glb();
        let i3 = i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &f32s(&[0.0, 5.0, 0.0]), 1, &sq);
        let pnts = {
            let j = padded(&json!({"POINTS_LENGTH": 1, "POSITION": {"byteOffset": 0}}), 28);
            let bin = f32s(&[0.0, 0.0, 0.0, 0.0]);
            let total = 28 + j.len() + bin.len();
            let mut out = b"pnts".to_vec();
            for v in [1u32, total as u32, j.len() as u32, bin.len() as u32, 0, 0] {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend(j);
            out.extend(bin);
            out
        };
        let inner = cmpt_of(&[b3dm_of(&sq, [0.0, 10.0, 0.0]), pnts.clone()]);
        let dir = tileset_with("cmpt", "t.cmpt", &cmpt_of(&[i3, inner, sq.clone()]), None);
        let m = load(&dir, &LoadOptions::default()).unwrap();
        let want = [5.0, 10.0, 0.0].map(|y| Matrix4::new_translation(&Vector3::new(0.0, y, 0.0)));
        assert_eq!(vertex_set(&m), placed_squares(&want));
        assert_eq!((m.stats.files, m.stats.point_cloud_contents_skipped), (1, 1));

        // A tileset of nothing but points is refused, naming them.
        let dir = tileset_with("pnts", "t.pnts", &pnts, None);
        assert!(matches!(load(&dir, &LoadOptions::default()), Err(Error::Unsupported(m)) if m.contains("point clouds")));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn malformed_tiles_are_errors_naming_the_field() {
        let sq = unit_square_glb();
        let pos = f32s(&[0.0, 0.0, 0.0]);
        let one = |ft: Value, bin: &[u8]| i3dm_of(&ft, bin, 1, &sq);
        let parse = |name: &str, bytes: &[u8], needle: &str| {
            let dir = tileset_with("bad", name, bytes, None);
            match load(&dir, &LoadOptions::default()) {
                Err(Error::Parse { msg, path, .. }) => assert!(msg.contains(needle) && path.contains(name), "{path}: {msg} (wanted {needle:?})"),
                other => panic!("{needle}: {:?}", other.err()),
            }
        };
        let good = one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos);
        parse("t.i3dm", &good[..20], "header truncated");
        parse("t.b3dm", b"b3", "too short");
        parse("t.i3dm", &good[..good.len() - 8], "says");
        let mut v2 = good.clone();
        v2[4] = 2;
        parse("t.i3dm", &v2, "version 2");
        parse("t.i3dm", &one(json!({"POSITION": {"byteOffset": 0}}), &pos), "INSTANCES_LENGTH");
        // More instances than the table holds: refused before anything is allocated for them.
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 4_000_000_000u64, "POSITION": {"byteOffset": 0}}), &pos), "run past");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 4_294_967_290u64}}), &pos), "run past");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": [0, 0, 0]}), &pos), "binary body");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1}), &pos), "neither POSITION");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &f32s(&[f32::NAN, 0.0, 0.0])), "not finite");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION_QUANTIZED": {"byteOffset": 0}}), &u16s(&[1, 2, 3])), "QUANTIZED_VOLUME");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}, "NORMAL_UP": {"byteOffset": 0}}), &pos), "come together");
        let mut bin = pos.clone();
        bin.extend(f32s(&[0.0, 1.0, 0.0, 0.0, 2.0, 0.0]));
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}, "NORMAL_UP": {"byteOffset": 12}, "NORMAL_RIGHT": {"byteOffset": 24}}), &bin), "span");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "RTC_CENTER": [1, 2], "POSITION": {"byteOffset": 0}}), &pos), "RTC_CENTER");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0, "componentType": "HALF"}}), &pos), "componentType");
        parse("t.i3dm", &i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos, 7, &sq), "gltfFormat 7");
        parse("t.i3dm", &one(json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}, "EAST_NORTH_UP": 1}), &pos), "EAST_NORTH_UP");
        // The instanced glTF's own errors name it.
        parse("t.i3dm", &i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos, 1, b"glTF\x02\0\0\0"), "GLB");
        // A URI that names no file, or a remote one.
        let dir = tileset_with("uri", "t.i3dm", &i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos, 0, b"none.glb"), None);
        assert!(matches!(load(&dir, &LoadOptions::default()), Err(Error::Io { path, .. }) if path.contains("none.glb")));
        let dir = tileset_with("uri", "t.i3dm", &i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos, 0, b"https://x/m.glb"), None);
        assert!(matches!(load(&dir, &LoadOptions::default()), Err(Error::Unsupported(m)) if m.contains("https")));
        let dir = tileset_with("uri", "t.i3dm", &i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos, 0, b"data:model/gltf-binary;base64,AAAA"), None);
        assert!(matches!(load(&dir, &LoadOptions::default()), Err(Error::Unsupported(m)) if m.contains("data:")));
        // Composites: an inner tile running past the end, nesting past the limit, an unknown magic.
        let mut c = cmpt_of(&[good.clone()]);
        c.truncate(c.len() - 8);
        let n = c.len() as u32;
        c[8..12].copy_from_slice(&n.to_le_bytes());
        parse("t.cmpt", &c, "inner tile 0");
        let mut deep = good.clone();
        for _ in 0..=MAX_COMPOSITE_DEPTH {
            deep = cmpt_of(&[deep]);
        }
        parse("t.cmpt", &deep, "nested deeper");
        let mut wrong = cmpt_of(&[good.clone()]);
        wrong[12] = 2; // two tiles said, one there
        parse("t.cmpt", &wrong, "inner tile 1");
        let dir = tileset_with("magic", "t.cmpt", &cmpt_of(&[b"abcd\x01\0\0\0\x0c\0\0\0".to_vec()]), None);
        assert!(matches!(load(&dir, &LoadOptions::default()), Err(Error::Unsupported(m)) if m.contains("abcd")));
        // A b3dm's RTC_CENTER from the binary body is read; one that is not three numbers is refused.
        let b = b3dm_table(&sq, &json!({"BATCH_LENGTH": 0, "RTC_CENTER": {"byteOffset": 0}}), &f32s(&[0.0, 7.0, 0.0]));
        let dir = tileset_with("rtc", "t.b3dm", &b, None);
        let m = load(&dir, &LoadOptions::default()).unwrap();
        assert_eq!(vertex_set(&m), placed_squares(&[Matrix4::new_translation(&Vector3::new(0.0, 7.0, 0.0))]));
        parse("t.b3dm", &b3dm_table(&sq, &json!({"RTC_CENTER": [0, "x", 0]}), &[]), "RTC_CENTER");
        parse("t.b3dm", &b3dm_table(&sq, &json!({"RTC_CENTER": {"byteOffset": 4}}), &f32s(&[0.0, 7.0])), "run past");
        // The two pre-1.0 headers: a batch table (JSON, then binary) and the GLB, no feature table.
        let bt = br#"{"id":[0]}  "#;
        for legacy in [2usize, 1] {
            let mut out = b"b3dm".to_vec();
            let total = if legacy == 1 { 20 } else { 24 } + bt.len() + 8 + sq.len();
            let words: Vec<u32> = if legacy == 1 { vec![1, total as u32, 1, bt.len() as u32 + 8] } else { vec![1, total as u32, bt.len() as u32, 8, 1] };
            for v in words {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(bt);
            out.extend_from_slice(&[0; 8]);
            out.extend_from_slice(&sq);
            let dir = tileset_with("legacy", "t.b3dm", &out, None);
            let m = load(&dir, &LoadOptions::default()).unwrap_or_else(|e| panic!("legacy header {legacy}: {e}"));
            assert_eq!(vertex_set(&m), placed_squares(&[Matrix4::identity()]), "legacy header {legacy}");
            out[8..12].copy_from_slice(&(total as u32 + 8).to_le_bytes());
            parse("t.b3dm", &out, "says");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn documents_repeating_an_image_share_one_texture_and_material() {
        // The unit square with a material textured by a 2×2 PNG in the GLB's buffer.
        let textured_glb = |rgb: [u8; 3]| {
            let (mut doc, mut bin) = square([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, -1.0], [0.0, 0.0, -1.0]]);
            let mut png = Vec::new();
            image::RgbImage::from_pixel(2, 2, image::Rgb(rgb)).write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
            bin.resize(bin.len().div_ceil(4) * 4, 0);
            doc["bufferViews"].as_array_mut().unwrap().push(json!({"buffer": 0, "byteOffset": bin.len(), "byteLength": png.len()}));
            bin.extend(&png);
            doc["buffers"][0]["byteLength"] = json!(bin.len());
            doc["images"] = json!([{"bufferView": 3, "mimeType": "image/png"}]);
            doc["textures"] = json!([{"source": 0}]);
            doc["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
            doc["meshes"][0]["primitives"][0]["material"] = json!(0);
            glb(&doc, &bin)
        };
        let textured = textured_glb([200, 30, 30]);
        // Three instances by URI in two i3dm tiles and one embedded copy: one document's image.
        let pos = f32s(&[0.0, 0.0, 0.0, 2.0, 0.0, 0.0]);
        let by_uri = |n: u32| i3dm_of(&json!({"INSTANCES_LENGTH": n, "POSITION": {"byteOffset": 0}}), &pos, 0, b"tree.glb");
        let embedded = i3dm_of(&json!({"INSTANCES_LENGTH": 1, "POSITION": {"byteOffset": 0}}), &pos, 1, &textured);
        let dir = tileset_with("shared", "t.cmpt", &cmpt_of(&[by_uri(2), by_uri(1), embedded]), None);
        std::fs::write(dir.join("tree.glb"), &textured).unwrap();
        let m = load(&dir, &LoadOptions::default()).unwrap();
        assert_eq!((m.num_triangles(), m.textures.len(), m.materials.len()), (8, 1, 1));
        assert!(m.tri_material.iter().all(|&t| t == 0));
        // A different image is its own texture and material.
        std::fs::write(dir.join("tree.glb"), textured_glb([30, 200, 30])).unwrap();
        let m = load(&dir, &LoadOptions { strict_textures: true, ..LoadOptions::default() }).unwrap();
        assert_eq!((m.textures.len(), m.materials.len()), (2, 2));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_triangle_cap_bounds_the_instanced_copies() {
        let n = 1000usize;
        let pos: Vec<f32> = (0..n).flat_map(|k| [k as f32 * 2.0, 0.0, 0.0]).collect();
        let t = i3dm_of(&json!({"INSTANCES_LENGTH": n, "POSITION": {"byteOffset": 0}}), &f32s(&pos), 1, &unit_square_glb());
        let dir = tileset_with("cap", "t.i3dm", &t, None);
        let o = LoadOptions { max_triangles: 1999, ..LoadOptions::default() };
        assert!(matches!(load(&dir, &o), Err(Error::ResourceLimit(m)) if m.contains("max_triangles")));
        assert_eq!(load(&dir, &LoadOptions { max_triangles: 2000, ..LoadOptions::default() }).unwrap().num_triangles(), 2000);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn oct_decoding_matches_the_formats_examples() {
        // The i3dm specification's example: up (32768, 65535) ≈ +y, right (65535, 32768) ≈ +x.
        let up = oct_decode(32768.0, 65535.0);
        let right = oct_decode(65535.0, 32768.0);
        assert!((up - Vector3::y()).norm() < 1e-4, "{up}");
        assert!((right - Vector3::x()).norm() < 1e-4, "{right}");
        // The lower hemisphere folds over the diagonals.
        let down = oct_decode(65535.0, 65535.0);
        assert!((down - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9, "{down}");
        assert!((oct_decode(32767.5, 32767.5) - Vector3::z()).norm() < 1e-9);
    }
}
