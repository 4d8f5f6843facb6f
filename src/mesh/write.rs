//! Mesh writers: OBJ + MTL + textures (PNG or JPEG), PLY (ASCII or binary little-endian).
//!
//! Both keep the georeference exact: OBJ either writes full f64 world coordinates or
//! coordinates relative to `Mesh::origin` plus a ContextCapture-style `metadata.xml`; PLY writes
//! world coordinates as `double` whenever the origin is not zero.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;

use super::{metadata::write_metadata_xml, Georef, Mesh, TextureImage};
use crate::{Error, Result};

/// Image format of written textures.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextureFormat {
    Png,
    Jpeg,
}

/// Options of [`write_obj`].
#[derive(Clone, Debug)]
pub struct ObjWriteOptions {
    /// `true`: `v` lines carry full world (map CRS) coordinates `origin + position` in f64 and
    /// no `metadata.xml` is written. `false` (default): `v` lines are relative to `Mesh::origin`
    /// and a `metadata.xml` (SRS + SRSOrigin = origin) is written beside the OBJ whenever the
    /// origin is non-zero or the mesh has a georeference (ContextCapture style).
    pub world_coords: bool,
    pub texture_format: TextureFormat,
    /// JPEG quality 1..=100 (used for `TextureFormat::Jpeg`).
    pub jpeg_quality: u8,
}

impl Default for ObjWriteOptions {
    fn default() -> Self {
        ObjWriteOptions {
            world_coords: false,
            texture_format: TextureFormat::Png,
            jpeg_quality: 90,
        }
    }
}

impl ObjWriteOptions {
    /// Checks the JPEG quality range.
    pub fn validate(&self) -> Result<()> {
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(Error::invalid(format!(
                "jpeg_quality {} not in 1..=100",
                self.jpeg_quality
            )));
        }
        Ok(())
    }
}

/// Writes `dir/stem.obj`, `dir/stem.mtl`, one texture file per texture (`stem_<i>.png|jpg`) and,
/// in relative mode, `dir/metadata.xml`. Faces keep their order; `usemtl` is written whenever the
/// material changes; vertex colours go into `v x y z r g b` (0..1).
pub fn write_obj(mesh: &Mesh, dir: &Path, stem: &str, opts: &ObjWriteOptions) -> Result<()> {
    opts.validate()?;
    mesh.validate()?;
    if stem.is_empty() || stem.contains(['/', '\\']) {
        return Err(Error::invalid(format!(
            "OBJ stem {stem:?} must be a plain file name"
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let ext = match opts.texture_format {
        TextureFormat::Png => "png",
        TextureFormat::Jpeg => "jpg",
    };
    let tex_names: Vec<String> = (0..mesh.textures.len())
        .map(|i| format!("{stem}_{i}.{ext}"))
        .collect();
    for (t, name) in mesh.textures.iter().zip(&tex_names) {
        write_texture(t, &dir.join(name), opts)?;
    }

    // MTL: always at least one material so every face has a `usemtl`.
    let mtl_path = dir.join(format!("{stem}.mtl"));
    {
        let mut w = BufWriter::new(File::create(&mtl_path).map_err(|e| Error::io(&mtl_path, e))?);
        let mut out = String::from("# renderloc\n");
        let names = material_names(mesh);
        if mesh.materials.is_empty() {
            out.push_str(&format!("newmtl {}\nKd 0.627 0.627 0.627\n", names[0]));
        }
        for (m, name) in mesh.materials.iter().zip(&names) {
            let kd = m.diffuse.map(|c| c as f64 / 255.0);
            out.push_str(&format!(
                "\nnewmtl {name}\nKa 0 0 0\nKd {} {} {}\nKs 0 0 0\nillum 1\n",
                kd[0], kd[1], kd[2]
            ));
            if let Some(t) = m.texture {
                out.push_str(&format!("map_Kd {}\n", tex_names[t]));
            }
        }
        w.write_all(out.as_bytes())
            .map_err(|e| Error::io(&mtl_path, e))?;
        w.flush().map_err(|e| Error::io(&mtl_path, e))?;
    }

    let obj_path = dir.join(format!("{stem}.obj"));
    let io = |e| Error::io(&obj_path, e);
    let mut w = BufWriter::with_capacity(1 << 20, File::create(&obj_path).map_err(io)?);
    writeln!(w, "# renderloc\nmtllib {stem}.mtl").map_err(io)?;
    let o = mesh.origin;
    let has_colors = !mesh.colors.is_empty();
    for (i, p) in mesh.positions.iter().enumerate() {
        if opts.world_coords {
            // f64 Display prints the shortest string that round-trips exactly.
            write!(
                w,
                "v {} {} {}",
                o.x + p[0] as f64,
                o.y + p[1] as f64,
                o.z + p[2] as f64
            )
            .map_err(io)?;
        } else {
            write!(w, "v {} {} {}", p[0], p[1], p[2]).map_err(io)?;
        }
        if has_colors {
            let c = mesh.colors[i];
            write!(
                w,
                " {} {} {}",
                c[0] as f32 / 255.0,
                c[1] as f32 / 255.0,
                c[2] as f32 / 255.0
            )
            .map_err(io)?;
        }
        w.write_all(b"\n").map_err(io)?;
    }
    for t in &mesh.texcoords {
        writeln!(w, "vt {} {}", t[0], t[1]).map_err(io)?;
    }
    let names = material_names(mesh);
    let mut cur = usize::MAX;
    let has_uv = !mesh.tri_texcoords.is_empty();
    for (i, t) in mesh.triangles.iter().enumerate() {
        let m = mesh.tri_material.get(i).copied().unwrap_or(0) as usize;
        if m != cur {
            writeln!(w, "usemtl {}", names[m]).map_err(io)?;
            cur = m;
        }
        if has_uv {
            let u = mesh.tri_texcoords[i];
            writeln!(
                w,
                "f {}/{} {}/{} {}/{}",
                t[0] + 1,
                u[0] + 1,
                t[1] + 1,
                u[1] + 1,
                t[2] + 1,
                u[2] + 1
            )
            .map_err(io)?;
        } else {
            writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).map_err(io)?;
        }
    }
    w.flush().map_err(io)?;

    if !opts.world_coords && (mesh.georef.is_some() || mesh.origin != nalgebra::Vector3::zeros()) {
        let srs = mesh
            .georef
            .as_ref()
            .map(|g| g.srs.clone())
            .unwrap_or_default();
        write_metadata_xml(
            &dir.join("metadata.xml"),
            &Georef {
                srs,
                srs_origin: [o.x, o.y, o.z],
            },
        )?;
    }
    Ok(())
}

/// Unique, whitespace-free material names (OBJ `usemtl` takes one token).
fn material_names(mesh: &Mesh) -> Vec<String> {
    if mesh.materials.is_empty() {
        return vec!["default".to_string()];
    }
    let mut seen = std::collections::HashSet::new();
    mesh.materials
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let base: String = m
                .name
                .chars()
                .map(|c| if c.is_whitespace() { '_' } else { c })
                .collect();
            let base = if base.is_empty() {
                format!("material{i}")
            } else {
                base
            };
            let mut name = base.clone();
            let mut k = 1;
            while !seen.insert(name.clone()) {
                name = format!("{base}_{k}");
                k += 1;
            }
            name
        })
        .collect()
}

fn write_texture(t: &TextureImage, path: &Path, opts: &ObjWriteOptions) -> Result<()> {
    let img = image::RgbImage::from_raw(t.width, t.height, t.rgb.clone()).ok_or_else(|| {
        Error::Image(format!(
            "texture {:?}: buffer does not match {}x{}",
            t.name, t.width, t.height
        ))
    })?;
    let file = File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = BufWriter::new(file);
    let res = match opts.texture_format {
        TextureFormat::Png => img.write_to(&mut w, image::ImageFormat::Png),
        TextureFormat::Jpeg => {
            let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut w, opts.jpeg_quality);
            img.write_with_encoder(enc)
        }
    };
    res.map_err(|e| Error::Image(format!("{}: {e}", path.display())))?;
    w.flush().map_err(|e| Error::io(path, e))
}

/// Writes a PLY file: ASCII or binary little-endian; vertices `x y z` (float when the origin is
/// zero, else double world coordinates so georeferenced maps stay exact), `red green blue`
/// (uchar) when the mesh has vertex colours, `s t` (float) plus `comment TextureFile
/// <stem>_0.png` (written beside it) when texture coordinates are per vertex (`tri_texcoords`
/// equal to `triangles`, one texture); faces `list uchar int vertex_indices`.
pub fn write_ply(mesh: &Mesh, path: &Path, binary: bool) -> Result<()> {
    mesh.validate()?;
    let io = |e| Error::io(path, e);
    let world = mesh.origin != nalgebra::Vector3::zeros();
    let has_colors = !mesh.colors.is_empty();
    let per_vertex_uv = !mesh.tri_texcoords.is_empty()
        && mesh.texcoords.len() == mesh.positions.len()
        && mesh.tri_texcoords == mesh.triangles;
    let mut tex_file = None;
    if per_vertex_uv {
        if let Some(t) = mesh.materials.iter().find_map(|m| m.texture) {
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("mesh");
            let name = format!("{stem}_0.png");
            let dir = path.parent().unwrap_or(Path::new("."));
            write_texture(
                &mesh.textures[t],
                &dir.join(&name),
                &ObjWriteOptions::default(),
            )?;
            tex_file = Some(name);
        }
    }
    let mut w = BufWriter::with_capacity(1 << 20, File::create(path).map_err(io)?);
    let mut h = String::from("ply\n");
    h.push_str(if binary {
        "format binary_little_endian 1.0\n"
    } else {
        "format ascii 1.0\n"
    });
    h.push_str("comment renderloc\n");
    if let Some(n) = &tex_file {
        h.push_str(&format!("comment TextureFile {n}\n"));
    }
    h.push_str(&format!("element vertex {}\n", mesh.positions.len()));
    let ft = if world { "double" } else { "float" };
    for c in ["x", "y", "z"] {
        h.push_str(&format!("property {ft} {c}\n"));
    }
    if has_colors {
        h.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if per_vertex_uv {
        h.push_str("property float s\nproperty float t\n");
    }
    h.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.triangles.len()
    ));
    w.write_all(h.as_bytes()).map_err(io)?;
    let o = mesh.origin;
    for (i, p) in mesh.positions.iter().enumerate() {
        if binary {
            if world {
                for k in 0..3 {
                    w.write_all(&(o[k] + p[k] as f64).to_le_bytes())
                        .map_err(io)?;
                }
            } else {
                for c in p {
                    w.write_all(&c.to_le_bytes()).map_err(io)?;
                }
            }
            if has_colors {
                w.write_all(&mesh.colors[i]).map_err(io)?;
            }
            if per_vertex_uv {
                for c in mesh.texcoords[i] {
                    w.write_all(&c.to_le_bytes()).map_err(io)?;
                }
            }
        } else {
            if world {
                write!(
                    w,
                    "{} {} {}",
                    o.x + p[0] as f64,
                    o.y + p[1] as f64,
                    o.z + p[2] as f64
                )
                .map_err(io)?;
            } else {
                write!(w, "{} {} {}", p[0], p[1], p[2]).map_err(io)?;
            }
            if has_colors {
                let c = mesh.colors[i];
                write!(w, " {} {} {}", c[0], c[1], c[2]).map_err(io)?;
            }
            if per_vertex_uv {
                let t = mesh.texcoords[i];
                write!(w, " {} {}", t[0], t[1]).map_err(io)?;
            }
            w.write_all(b"\n").map_err(io)?;
        }
    }
    for t in &mesh.triangles {
        if binary {
            w.write_all(&[3u8]).map_err(io)?;
            for v in t {
                w.write_all(&(*v as i32).to_le_bytes()).map_err(io)?;
            }
        } else {
            writeln!(w, "3 {} {} {}", t[0], t[1], t[2]).map_err(io)?;
        }
    }
    w.flush().map_err(io)
}
