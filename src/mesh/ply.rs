//! Streaming PLY reader (ASCII, binary little- and big-endian).
//!
//! Vertex properties used: `x y z` (any numeric type, parsed as f64 and shifted to the map origin
//! before becoming f32), colours `red green blue` (or `r g b`, `diffuse_red …`; integer types as
//! 0..255, float types as 0..1), texture coordinates `s t`, `u v`, `texture_u texture_v` or
//! `texture_s texture_t` with `comment TextureFile <file>` naming the texture(s). Faces: a list
//! `vertex_indices` (or `vertex_index`), fan-triangulated, optionally per-corner `texcoord` lists
//! and a `texnumber` selecting the TextureFile (MeshLab's layout). Other elements and properties
//! are skipped. Element counts are checked against the caps and the file size before anything
//! is allocated.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::Path;

use super::load::Builder;
use crate::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "char" | "int8" => Ty::I8,
            "uchar" | "uint8" => Ty::U8,
            "short" | "int16" => Ty::I16,
            "ushort" | "uint16" => Ty::U16,
            "int" | "int32" => Ty::I32,
            "uint" | "uint32" => Ty::U32,
            "float" | "float32" => Ty::F32,
            "double" | "float64" => Ty::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Ty::F32 | Ty::F64)
    }
}

struct Prop {
    name: String,
    ty: Ty,
    /// Count type of a list property.
    list: Option<Ty>,
}

struct Elem {
    name: String,
    count: usize,
    props: Vec<Prop>,
}

#[derive(Clone, Copy, PartialEq)]
enum Format {
    Ascii,
    Le,
    Be,
}

struct Header {
    format: Format,
    elems: Vec<Elem>,
    textures: Vec<String>,
    bytes: usize,
    lines: usize,
}

fn read_header(path: &Path, r: &mut impl BufRead) -> Result<Header> {
    let io = |e| Error::io(path, e);
    let mut h = Header {
        format: Format::Ascii,
        elems: Vec::new(),
        textures: Vec::new(),
        bytes: 0,
        lines: 0,
    };
    let mut line = Vec::new();
    let mut format_seen = false;
    loop {
        line.clear();
        // A header line longer than 64 KiB or a header over 1 MiB is not a PLY header.
        let n = r
            .by_ref()
            .take(1 << 16)
            .read_until(b'\n', &mut line)
            .map_err(io)?;
        h.bytes += n;
        h.lines += 1;
        let ln = h.lines;
        if n == 0 {
            return Err(Error::parse(path, ln, "PLY header ends before end_header"));
        }
        if h.bytes > 1 << 20 || line.last() != Some(&b'\n') {
            return Err(Error::parse(
                path,
                ln,
                "PLY header line too long or header too big",
            ));
        }
        let text = String::from_utf8_lossy(&line);
        let text = text.trim();
        if ln == 1 {
            if text != "ply" {
                return Err(Error::parse(
                    path,
                    1,
                    "not a PLY file (first line is not \"ply\")",
                ));
            }
            continue;
        }
        let toks: Vec<&str> = text.split_whitespace().collect();
        let perr = |m: String| Error::parse(path, ln, m);
        match toks.first().copied() {
            None => {}
            Some("format") => {
                h.format = match toks.get(1).copied() {
                    Some("ascii") => Format::Ascii,
                    Some("binary_little_endian") => Format::Le,
                    Some("binary_big_endian") => Format::Be,
                    other => return Err(perr(format!("unknown PLY format {other:?}"))),
                };
                format_seen = true;
            }
            Some("comment") | Some("obj_info") => {
                if toks
                    .get(1)
                    .is_some_and(|t| t.eq_ignore_ascii_case("TextureFile"))
                {
                    let name = text
                        .splitn(3, char::is_whitespace)
                        .nth(2)
                        .unwrap_or("")
                        .trim();
                    if !name.is_empty() {
                        h.textures.push(name.to_string());
                    }
                }
            }
            Some("element") => {
                let (Some(name), Some(count)) = (toks.get(1), toks.get(2)) else {
                    return Err(perr("element needs a name and a count".into()));
                };
                let count: usize = count
                    .parse()
                    .map_err(|_| perr(format!("bad element count {count:?}")))?;
                h.elems.push(Elem {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            Some("property") => {
                let e = h
                    .elems
                    .last_mut()
                    .ok_or_else(|| perr("property before any element".into()))?;
                let prop = if toks.get(1) == Some(&"list") {
                    let (Some(ct), Some(it), Some(name)) = (toks.get(2), toks.get(3), toks.get(4))
                    else {
                        return Err(perr(
                            "list property needs count type, item type and name".into(),
                        ));
                    };
                    let ct = Ty::parse(ct)
                        .filter(|t| !t.is_float())
                        .ok_or_else(|| perr(format!("bad list count type {ct:?}")))?;
                    let it =
                        Ty::parse(it).ok_or_else(|| perr(format!("bad list item type {it:?}")))?;
                    Prop {
                        name: name.to_string(),
                        ty: it,
                        list: Some(ct),
                    }
                } else {
                    let (Some(ty), Some(name)) = (toks.get(1), toks.get(2)) else {
                        return Err(perr("property needs a type and a name".into()));
                    };
                    let ty =
                        Ty::parse(ty).ok_or_else(|| perr(format!("bad property type {ty:?}")))?;
                    Prop {
                        name: name.to_string(),
                        ty,
                        list: None,
                    }
                };
                e.props.push(prop);
            }
            Some("end_header") => break,
            Some(other) => return Err(perr(format!("unknown PLY header keyword {other:?}"))),
        }
    }
    if !format_seen {
        return Err(Error::parse(path, 2, "PLY header has no format line"));
    }
    Ok(h)
}

/// The data section, ASCII or binary, read one scalar at a time.
enum Src<R: BufRead> {
    Bin {
        r: R,
        pos: u64,
        big: bool,
    },
    Ascii {
        r: R,
        line: Vec<u8>,
        at: usize,
        line_no: usize,
    },
}

impl<R: BufRead> Src<R> {
    #[inline]
    fn scalar(&mut self, ty: Ty) -> std::result::Result<f64, String> {
        match self {
            Src::Bin { r, pos, big } => {
                let n = ty.size();
                let mut b = [0u8; 8];
                r.read_exact(&mut b[..n])
                    .map_err(|_| "unexpected end of file".to_string())?;
                *pos += n as u64;
                if *big {
                    b[..n].reverse();
                }
                Ok(match ty {
                    Ty::I8 => b[0] as i8 as f64,
                    Ty::U8 => b[0] as f64,
                    Ty::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
                    Ty::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
                    Ty::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Ty::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Ty::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
                    Ty::F64 => f64::from_le_bytes(b),
                })
            }
            Src::Ascii {
                r,
                line,
                at,
                line_no,
            } => {
                loop {
                    while *at < line.len() && line[*at].is_ascii_whitespace() {
                        *at += 1;
                    }
                    if *at < line.len() {
                        break;
                    }
                    line.clear();
                    *at = 0;
                    let n = r.read_until(b'\n', line).map_err(|e| e.to_string())?;
                    if n == 0 {
                        return Err("unexpected end of file".into());
                    }
                    *line_no += 1;
                }
                let start = *at;
                while *at < line.len() && !line[*at].is_ascii_whitespace() {
                    *at += 1;
                }
                let tok = &line[start..*at];
                let s = std::str::from_utf8(tok).map_err(|_| "non-ASCII value".to_string())?;
                let v: f64 = if ty.is_float() {
                    s.parse().map_err(|_| format!("{s:?} is not a number"))?
                } else {
                    s.parse::<i64>()
                        .map_err(|_| format!("{s:?} is not an integer"))? as f64
                };
                Ok(v)
            }
        }
    }

    /// Line (ASCII) and a description of the position for error messages.
    fn location(&self) -> (usize, String) {
        match self {
            Src::Bin { pos, .. } => (0, format!("byte offset {pos}")),
            Src::Ascii { line_no, .. } => (*line_no, String::new()),
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Role {
    X,
    Y,
    Z,
    R,
    G,
    B,
    U,
    V,
    Indices,
    Wedge,
    TexNumber,
    Skip,
}

fn vertex_role(name: &str) -> Role {
    match name {
        "x" => Role::X,
        "y" => Role::Y,
        "z" => Role::Z,
        "red" | "r" | "diffuse_red" => Role::R,
        "green" | "g" | "diffuse_green" => Role::G,
        "blue" | "b" | "diffuse_blue" => Role::B,
        "s" | "u" | "texture_u" | "texture_s" => Role::U,
        "t" | "v" | "texture_v" | "texture_t" => Role::V,
        _ => Role::Skip,
    }
}

fn face_role(name: &str) -> Role {
    match name {
        "vertex_indices" | "vertex_index" => Role::Indices,
        "texcoord" => Role::Wedge,
        "texnumber" => Role::TexNumber,
        _ => Role::Skip,
    }
}

fn color_u8(v: f64, ty: Ty) -> u8 {
    let x = match ty {
        Ty::F32 | Ty::F64 => v * 255.0,
        Ty::U16 => v / 257.0,
        _ => v,
    };
    if x.is_finite() {
        x.round().clamp(0.0, 255.0) as u8
    } else {
        0
    }
}

pub(crate) fn load_ply(path: &Path, b: &mut Builder) -> Result<()> {
    let io = |e| Error::io(path, e);
    let file = File::open(path).map_err(io)?;
    let file_len = file.metadata().map_err(io)?.len() as usize;
    let mut r = BufReader::with_capacity(1 << 17, file);
    let h = read_header(path, &mut r)?;
    let remaining = file_len.saturating_sub(h.bytes);

    let vertex = h.elems.iter().find(|e| e.name == "vertex");
    let face = h.elems.iter().find(|e| e.name == "face");
    let (Some(vertex), Some(face)) = (vertex, face) else {
        return Err(Error::parse(
            path,
            h.lines,
            "PLY has no vertex or no face element",
        ));
    };
    // Caps and file-size plausibility from the header, before any allocation.
    if b.mesh.positions.len().saturating_add(vertex.count) > b.opts.max_vertices {
        return Err(Error::ResourceLimit(format!(
            "{}: {} vertices exceed max_vertices = {}",
            path.display(),
            vertex.count,
            b.opts.max_vertices
        )));
    }
    b.check_triangles(face.count).map_err(|e| {
        Error::ResourceLimit(format!("{}: {} faces: {e}", path.display(), face.count))
    })?;
    let mut min_bytes: usize = 0;
    for e in &h.elems {
        let per: usize = match h.format {
            Format::Ascii => e.props.len() * 2,
            _ => e.props.iter().map(|p| p.list.unwrap_or(p.ty).size()).sum(),
        };
        min_bytes = min_bytes.saturating_add(per.saturating_mul(e.count));
    }
    if min_bytes > remaining {
        return Err(Error::parse(
            path,
            h.lines,
            format!("header claims at least {min_bytes} bytes of data but the file has {remaining} after the header"),
        ));
    }
    let vroles: Vec<Role> = vertex
        .props
        .iter()
        .map(|p| {
            if p.list.is_some() {
                Role::Skip
            } else {
                vertex_role(&p.name)
            }
        })
        .collect();
    for need in [Role::X, Role::Y, Role::Z] {
        if !vroles.contains(&need) {
            return Err(Error::parse(
                path,
                h.lines,
                "vertex element lacks x, y or z",
            ));
        }
    }
    let has_color = [Role::R, Role::G, Role::B]
        .iter()
        .all(|r| vroles.contains(r));
    let has_uv = vroles.contains(&Role::U) && vroles.contains(&Role::V);
    let froles: Vec<Role> = face.props.iter().map(|p| face_role(&p.name)).collect();
    let idx_prop = froles.iter().position(|&r| r == Role::Indices);
    if idx_prop.is_none_or(|i| face.props[i].list.is_none()) {
        return Err(Error::parse(
            path,
            h.lines,
            "face element lacks a vertex_indices list",
        ));
    }

    // Materials: one per TextureFile, else the default material.
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut mats = Vec::new();
    for t in &h.textures {
        mats.push(b.add_material(
            t.clone(),
            super::Material::default().diffuse,
            Some(dir.join(t.replace('\\', "/"))),
        )?);
    }
    if mats.is_empty() {
        mats.push(b.default_material()?);
    }

    if has_uv && !b.mesh.triangles.is_empty() && b.mesh.tri_texcoords.is_empty() {
        // Created now so it cannot land inside this file's per-vertex texcoords.
        b.dummy_uv();
    }
    let v_base = b.mesh.positions.len();
    let tc_base = b.mesh.texcoords.len();
    let nverts = vertex.count;
    let mut src = match h.format {
        Format::Ascii => Src::Ascii {
            r,
            line: Vec::new(),
            at: 0,
            line_no: h.lines,
        },
        f => Src::Bin {
            r,
            pos: h.bytes as u64,
            big: f == Format::Be,
        },
    };
    let mut idx: Vec<u32> = Vec::with_capacity(16);
    let mut wedge: Vec<f32> = Vec::with_capacity(32);
    for e in &h.elems {
        let is_vertex = std::ptr::eq(e, vertex);
        let is_face = std::ptr::eq(e, face);
        if is_vertex {
            b.mesh.positions.reserve(e.count);
            if has_uv {
                b.mesh.texcoords.reserve(e.count);
            }
            if has_color {
                b.mesh
                    .colors
                    .reserve(v_base + e.count - b.mesh.colors.len().min(v_base + e.count));
            }
        } else if is_face {
            b.mesh.triangles.reserve(e.count);
            b.mesh.tri_material.reserve(e.count);
        }
        for i in 0..e.count {
            let fail = |src: &Src<_>, msg: String| {
                let (line, at) = src.location();
                let at = if at.is_empty() {
                    String::new()
                } else {
                    format!(", {at}")
                };
                Error::parse(path, line, format!("element {} #{i}{at}: {msg}", e.name))
            };
            if is_vertex {
                let mut xyz = [0f64; 3];
                let mut rgb = [0u8; 3];
                let mut uv = [0f32; 2];
                for (p, &role) in e.props.iter().zip(&vroles) {
                    if let Some(ct) = p.list {
                        skip_list(&mut src, ct, p.ty).map_err(|m| fail(&src, m))?;
                        continue;
                    }
                    let v = src.scalar(p.ty).map_err(|m| fail(&src, m))?;
                    match role {
                        Role::X => xyz[0] = v,
                        Role::Y => xyz[1] = v,
                        Role::Z => xyz[2] = v,
                        Role::R => rgb[0] = color_u8(v, p.ty),
                        Role::G => rgb[1] = color_u8(v, p.ty),
                        Role::B => rgb[2] = color_u8(v, p.ty),
                        Role::U => uv[0] = v as f32,
                        Role::V => uv[1] = v as f32,
                        _ => {}
                    }
                }
                b.push_vertex(xyz[0], xyz[1], xyz[2], || {
                    fail(&src, "vertex coordinate is not finite".into())
                })?;
                if has_color {
                    b.set_last_color(rgb);
                }
                if has_uv {
                    if !(uv[0].is_finite() && uv[1].is_finite()) {
                        return Err(fail(&src, "texture coordinate is not finite".into()));
                    }
                    b.push_texcoord(uv[0], uv[1]);
                }
            } else if is_face {
                idx.clear();
                wedge.clear();
                let mut texnum = 0usize;
                for (p, &role) in e.props.iter().zip(&froles) {
                    match (role, p.list) {
                        (Role::Indices, Some(ct)) => {
                            let n = list_count(&mut src, ct).map_err(|m| fail(&src, m))?;
                            for _ in 0..n {
                                let v = src.scalar(p.ty).map_err(|m| fail(&src, m))?;
                                if !(v >= 0.0 && v < nverts as f64 && v.fract() == 0.0) {
                                    return Err(fail(
                                        &src,
                                        format!("vertex index {v} out of range (0..{nverts})"),
                                    ));
                                }
                                idx.push((v_base + v as usize) as u32);
                            }
                        }
                        (Role::Wedge, Some(ct)) => {
                            let n = list_count(&mut src, ct).map_err(|m| fail(&src, m))?;
                            for _ in 0..n {
                                let v = src.scalar(p.ty).map_err(|m| fail(&src, m))?;
                                wedge.push(v as f32);
                            }
                        }
                        (Role::TexNumber, None) => {
                            let v = src.scalar(p.ty).map_err(|m| fail(&src, m))?;
                            if !(v >= 0.0 && (v as usize) < mats.len()) {
                                return Err(fail(
                                    &src,
                                    format!("texnumber {v} out of range (0..{})", mats.len()),
                                ));
                            }
                            texnum = v as usize;
                        }
                        (_, Some(ct)) => {
                            skip_list(&mut src, ct, p.ty).map_err(|m| fail(&src, m))?
                        }
                        (_, None) => {
                            src.scalar(p.ty).map_err(|m| fail(&src, m))?;
                        }
                    }
                }
                if idx.len() < 3 {
                    b.mesh.stats.degenerate_triangles_skipped += 1;
                    continue;
                }
                let n = idx.len();
                let wedge_ok = wedge.len() == 2 * n;
                if wedge_ok && !wedge.iter().all(|w| w.is_finite()) {
                    return Err(fail(&src, "texture coordinate is not finite".into()));
                }
                let w0 = b.mesh.texcoords.len() as u32;
                if wedge_ok {
                    for k in 0..n {
                        b.push_texcoord(wedge[2 * k], wedge[2 * k + 1]);
                    }
                }
                let m = mats[texnum];
                for k in 1..n - 1 {
                    let tri = [idx[0], idx[k], idx[k + 1]];
                    let uv = if wedge_ok {
                        Some([w0, w0 + k as u32, w0 + k as u32 + 1])
                    } else if has_uv {
                        let t = |v: u32| v - v_base as u32 + tc_base as u32;
                        Some([t(tri[0]), t(tri[1]), t(tri[2])])
                    } else {
                        None
                    };
                    b.push_triangle(tri, uv, m)?;
                }
            } else {
                for p in &e.props {
                    match p.list {
                        Some(ct) => skip_list(&mut src, ct, p.ty).map_err(|m| fail(&src, m))?,
                        None => {
                            src.scalar(p.ty).map_err(|m| fail(&src, m))?;
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

fn list_count<R: BufRead>(src: &mut Src<R>, ct: Ty) -> std::result::Result<usize, String> {
    let n = src.scalar(ct)?;
    if !(n >= 0.0 && n.fract() == 0.0) {
        return Err(format!("bad list length {n}"));
    }
    Ok(n as usize)
}

fn skip_list<R: BufRead>(src: &mut Src<R>, ct: Ty, it: Ty) -> std::result::Result<(), String> {
    let n = list_count(src, ct)?;
    for _ in 0..n {
        src.scalar(it)?;
    }
    Ok(())
}
