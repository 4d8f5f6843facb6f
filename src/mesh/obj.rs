//! Streaming Wavefront OBJ reader: `v` (optionally `v x y z r g b`), `vt`, `f` (any polygon,
//! fan-triangulated; `v`, `v/vt`, `v//vn`, `v/vt/vn`; negative indices), `usemtl`, `mtllib`.
//! Coordinates are parsed as f64 and shifted to the map origin before becoming f32 (see
//! [`super::load`]). One reusable line buffer; no per-face allocation.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use super::load::Builder;
use super::mtl::parse_mtl;
use crate::{Error, Result};

pub(crate) fn load_obj(path: &Path, b: &mut Builder) -> Result<()> {
    let io = |e| Error::io(path, e);
    let mut r = BufReader::with_capacity(1 << 17, File::open(path).map_err(io)?);
    let dir = path.parent().unwrap_or(Path::new(""));
    let v_base = b.mesh.positions.len();
    let vt_base = b.mesh.texcoords.len();
    let (mut nv, mut nvt) = (0usize, 0usize);
    let mut mats: HashMap<String, u16> = HashMap::new();
    let mut cur_mat: Option<u16> = None;
    let mut face: Vec<(u32, Option<u32>)> = Vec::with_capacity(16);
    let mut line: Vec<u8> = Vec::with_capacity(256);
    let mut line_no = 0usize;
    loop {
        line.clear();
        if r.read_until(b'\n', &mut line).map_err(io)? == 0 {
            break;
        }
        line_no += 1;
        let s = match line.iter().position(|&c| c == b'#') {
            Some(i) => &line[..i],
            None => &line[..],
        };
        let mut toks = s
            .split(|c| c.is_ascii_whitespace())
            .filter(|t| !t.is_empty());
        let Some(key) = toks.next() else { continue };
        let perr = |msg: String| Error::parse(path, line_no, msg);
        match key {
            b"v" => {
                let mut vals = [0f64; 6];
                let mut n = 0;
                for t in toks {
                    if n == 6 {
                        break;
                    }
                    vals[n] = parse_f64(t)
                        .ok_or_else(|| perr(format!("bad vertex coordinate {:?}", lossy(t))))?;
                    n += 1;
                }
                if n < 3 {
                    return Err(perr(format!("vertex has {n} coordinates, expected 3")));
                }
                b.push_vertex(vals[0], vals[1], vals[2], || {
                    perr("vertex coordinate is not finite".into())
                })?;
                if n == 6 {
                    if !vals[3..6].iter().all(|c| c.is_finite()) {
                        return Err(perr("vertex colour is not finite".into()));
                    }
                    // Colours are 0..1 by convention (MeshLab, CloudCompare); > 1 means 0..255.
                    let scale = if vals[3..6].iter().any(|&c| c > 1.0) {
                        1.0
                    } else {
                        255.0
                    };
                    let c = |x: f64| (x * scale).round().clamp(0.0, 255.0) as u8;
                    b.set_last_color([c(vals[3]), c(vals[4]), c(vals[5])]);
                }
                nv += 1;
            }
            b"vt" => {
                let u = toks.next().and_then(parse_f64);
                let v = toks.next().map(parse_f64).unwrap_or(Some(0.0));
                let (Some(u), Some(v)) = (u, v) else {
                    return Err(perr("bad texture coordinate".into()));
                };
                if !(u.is_finite() && v.is_finite()) {
                    return Err(perr("texture coordinate is not finite".into()));
                }
                b.push_texcoord(u as f32, v as f32);
                nvt += 1;
            }
            b"f" => {
                face.clear();
                let mut with_uv = 0usize;
                for t in toks {
                    let mut parts = t.split(|&c| c == b'/');
                    let vi = parts
                        .next()
                        .and_then(parse_i64)
                        .ok_or_else(|| perr(format!("bad face vertex {:?}", lossy(t))))?;
                    let v = resolve(vi, nv, v_base).ok_or_else(|| {
                        perr(format!("vertex index {vi} out of range ({nv} vertices defined so far in this file)"))
                    })?;
                    let uv = match parts.next() {
                        Some(p) if !p.is_empty() => {
                            let ti = parse_i64(p)
                                .ok_or_else(|| perr(format!("bad face texcoord {:?}", lossy(t))))?;
                            with_uv += 1;
                            Some(resolve(ti, nvt, vt_base).ok_or_else(|| {
                                perr(format!("texcoord index {ti} out of range ({nvt} defined so far in this file)"))
                            })?)
                        }
                        _ => None,
                    };
                    face.push((v, uv));
                }
                if face.is_empty() {
                    return Err(perr("face without vertices".into()));
                }
                if with_uv != 0 && with_uv != face.len() {
                    return Err(perr(
                        "face mixes vertices with and without texture coordinates".into(),
                    ));
                }
                if face.len() < 3 {
                    b.mesh.stats.degenerate_triangles_skipped += 1;
                    continue;
                }
                b.check_triangles(face.len() - 2)?;
                let m = match cur_mat {
                    Some(m) => m,
                    None => {
                        let m = b.default_material()?;
                        cur_mat = Some(m);
                        m
                    }
                };
                let (v0, t0) = face[0];
                for k in 1..face.len() - 1 {
                    let (v1, t1) = face[k];
                    let (v2, t2) = face[k + 1];
                    let uv = match (t0, t1, t2) {
                        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
                        _ => None,
                    };
                    b.push_triangle([v0, v1, v2], uv, m)?;
                }
            }
            b"usemtl" => {
                let name = rest_of_line(s, key);
                let m = match mats.get(&name) {
                    Some(&m) => m,
                    None => {
                        // Not defined in any MTL: a grey material of that name.
                        let m =
                            b.add_material(name.clone(), super::Material::default().diffuse, None)?;
                        mats.insert(name, m);
                        m
                    }
                };
                cur_mat = Some(m);
            }
            b"mtllib" => {
                let rest = rest_of_line(s, key).replace('\\', "/");
                if rest.is_empty() {
                    return Err(perr("mtllib without a file name".into()));
                }
                // One name with spaces, or several names.
                let whole = dir.join(&rest);
                let files: Vec<std::path::PathBuf> = if whole.is_file() {
                    vec![whole]
                } else {
                    rest.split_whitespace().map(|f| dir.join(f)).collect()
                };
                for f in files {
                    if !f.is_file() {
                        b.missing(&f, "MTL file not found")?;
                        continue;
                    }
                    for e in parse_mtl(&f)? {
                        let m = b.add_material(e.name.clone(), e.diffuse, e.map_kd)?;
                        mats.insert(e.name, m);
                    }
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// OBJ index (1-based, or negative = relative to the end) → global index, `None` if out of range.
#[inline]
fn resolve(idx: i64, count: usize, base: usize) -> Option<u32> {
    let i = if idx > 0 {
        (idx - 1) as usize
    } else if idx < 0 {
        count.checked_sub(idx.unsigned_abs() as usize)?
    } else {
        return None;
    };
    if i >= count {
        return None;
    }
    u32::try_from(base + i).ok()
}

#[inline]
fn parse_f64(t: &[u8]) -> Option<f64> {
    std::str::from_utf8(t).ok()?.parse().ok()
}

#[inline]
fn parse_i64(t: &[u8]) -> Option<i64> {
    let (neg, digits) = match t.first()? {
        b'-' => (true, &t[1..]),
        b'+' => (false, &t[1..]),
        _ => (false, t),
    };
    if digits.is_empty() || digits.len() > 18 {
        return None;
    }
    let mut v: i64 = 0;
    for &c in digits {
        if !c.is_ascii_digit() {
            return None;
        }
        v = v * 10 + (c - b'0') as i64;
    }
    Some(if neg { -v } else { v })
}

fn lossy(t: &[u8]) -> String {
    String::from_utf8_lossy(t).into_owned()
}

/// The text after the keyword, trimmed (names may contain spaces).
fn rest_of_line(s: &[u8], key: &[u8]) -> String {
    let start = s
        .windows(key.len())
        .position(|w| w == key)
        .map(|i| i + key.len())
        .unwrap_or(0);
    String::from_utf8_lossy(&s[start..]).trim().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_resolution() {
        assert_eq!(resolve(1, 3, 10), Some(10));
        assert_eq!(resolve(3, 3, 10), Some(12));
        assert_eq!(resolve(4, 3, 10), None);
        assert_eq!(resolve(-1, 3, 10), Some(12));
        assert_eq!(resolve(-3, 3, 10), Some(10));
        assert_eq!(resolve(-4, 3, 10), None);
        assert_eq!(resolve(0, 3, 10), None);
        assert_eq!(parse_i64(b"-12"), Some(-12));
        assert_eq!(parse_i64(b"1x"), None);
        assert_eq!(parse_i64(b""), None);
    }
}
