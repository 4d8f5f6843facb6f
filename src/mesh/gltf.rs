//! glTF 2.0 maps: `.glb` (binary) and `.gltf` (JSON with external or `data:` URI buffers and
//! images), the format of Cesium / 3D Tiles content and of many photogrammetry exports.
//!
//! What is read: the default scene's node tree (matrix or TRS transforms, composed in f64, so a
//! georeferenced translation keeps its millimetres), triangle primitives (`TRIANGLES`, strips and
//! fans; points and lines carry no surface and are skipped), `POSITION`, the base-colour texture's
//! `TEXCOORD_n` (with `KHR_texture_transform`), `COLOR_0`, the base colour of
//! `pbrMetallicRoughness` (or `KHR_materials_pbrSpecularGlossiness`'s diffuse), integer and
//! normalised accessors (`KHR_mesh_quantization`), Draco-compressed primitives
//! (`KHR_draco_mesh_compression`, see [`super::draco`]), meshoptimizer-compressed buffer views
//! (`EXT_meshopt_compression`, see [`super::meshopt`]), instanced meshes (`EXT_mesh_gpu_instancing`:
//! each instance's translation · rotation · scale after the node's transform, the mesh copied per
//! instance), a `CESIUM_RTC` centre. Images are PNG, JPEG or
//! WebP (`EXT_texture_webp`, whose source is taken over the fallback) from a buffer view, a `data:`
//! URI or a file beside the model; they decode with the map's other textures.
//!
//! Axes: glTF is +Y up; the map is +Z up, so a glTF point `(x, y, z)` is the map point
//! `(x, −z, y)` (a quarter turn about +X), after the node transforms. A mirroring transform
//! (negative determinant) has its triangles' winding reversed, so outward faces stay outward.
//! Colours: glTF factors and vertex colours are linear; they are stored as sRGB bytes, as the
//! textures are.
//!
//! Bad input: anything malformed (truncated chunks, an accessor past its buffer, an index past
//! the vertices, a node cycle, NaN) is `Error::Parse` naming the file and the object; a required
//! extension that is not read here (Basis / KTX2 textures, …) is `Error::Unsupported`
//! naming it. An image that does not decode falls back to the material colour as a missing
//! texture does (see [`super::load`]).

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Quaternion, UnitQuaternion, Vector3, Vector4};
use serde_json::Value;

use super::load::Builder;
use crate::{Error, Result};

/// Required extensions this reader honours (the others are refused by name).
const SUPPORTED_REQUIRED: &[&str] = &[
    "KHR_mesh_quantization",
    "KHR_texture_transform",
    "KHR_materials_unlit",
    "KHR_materials_pbrSpecularGlossiness",
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_specular",
    "CESIUM_RTC",
    "KHR_draco_mesh_compression",
    "EXT_texture_webp",
    "EXT_meshopt_compression",
    "EXT_mesh_gpu_instancing",
];

/// Most placements of one mesh drawn (node instances × the content's placements): a bound on
/// the matrices held before the triangle cap is consulted.
pub(crate) const MAX_PLACEMENTS: usize = 1 << 20;

/// Deepest node tree followed (a deeper one is taken for a cycle or a hostile file).
const MAX_NODE_DEPTH: usize = 256;

/// The glTF-to-map axis change: +Y up becomes +Z up.
fn y_up_to_z_up() -> Matrix4<f64> {
    Matrix4::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
}

/// Loads a `.glb` or `.gltf` file into `b`.
pub(crate) fn load_gltf(path: &Path, b: &mut Builder) -> Result<()> {
    let bytes = read_regular_file(path)?;
    load_gltf_bytes(path, &bytes, &[Matrix4::identity()], b)
}

/// Loads glTF content (GLB or JSON bytes) once per placement in `afters`, whose map coordinates
/// are `after` · (Y-up → Z-up) · node transforms · the file's positions: `after` places 3D Tiles
/// content in the tileset (one per instance of an i3dm). Each attribute is read once.
pub(crate) fn load_gltf_bytes(path: &Path, bytes: &[u8], afters: &[Matrix4<f64>], b: &mut Builder) -> Result<()> {
    let doc = Doc::parse(path, bytes)?;
    doc.check()?;
    let mut ld = Loader { doc: &doc, materials: HashMap::new(), images: HashMap::new() };
    let roots = doc.scene_roots()?;
    // `CESIUM_RTC`: positions relative to a centre in the (Z-up) tileset frame, as b3dm's RTC_CENTER.
    let rtc = match doc.json.pointer("/extensions/CESIUM_RTC/center") {
        None => Vector3::zeros(),
        Some(c) => {
            let v: Vec<f64> = c.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect()).unwrap_or_default();
            if v.len() != 3 || !v.iter().all(|x| x.is_finite()) {
                return Err(doc.err("CESIUM_RTC center is not three finite numbers".into()));
            }
            Vector3::new(v[0], v[1], v[2])
        }
    };
    if afters.len() > MAX_PLACEMENTS {
        return Err(Error::ResourceLimit(format!("{}: {} placements of one glTF exceed {MAX_PLACEMENTS}", path.display(), afters.len())));
    }
    let inner = Matrix4::new_translation(&rtc) * y_up_to_z_up();
    let base: Vec<Matrix4<f64>> = afters.iter().map(|a| a * inner).collect();
    let mut seen = vec![false; doc.arr("nodes").len()];
    if roots.is_empty() && doc.arr("nodes").is_empty() {
        // Meshes without a node tree: each once, untransformed.
        for m in 0..doc.arr("meshes").len() {
            ld.mesh(m, &base, b)?;
        }
    }
    for r in roots {
        ld.node(r, &base, &Matrix4::identity(), 0, &mut seen, b)?;
    }
    Ok(())
}

/// A parsed glTF document: its JSON and its buffers' bytes.
struct Doc<'a> {
    path: &'a Path,
    json: Value,
    buffers: Vec<Cow<'a, [u8]>>,
    /// Per buffer: an `EXT_meshopt_compression` fallback (no data; only compressed views use it).
    fallback: Vec<bool>,
    /// Per buffer view: its `EXT_meshopt_compression` data, decoded when first read.
    decoded: Vec<std::cell::OnceCell<Vec<u8>>>,
}

impl<'a> Doc<'a> {
    fn parse(path: &'a Path, bytes: &'a [u8]) -> Result<Doc<'a>> {
        let err = |m: String| Error::parse(path, 0, m);
        let (json_bytes, bin): (&[u8], Option<&[u8]>) = if bytes.starts_with(b"glTF") {
            let (json, bin) = glb_chunks(bytes).map_err(err)?;
            (json, bin)
        } else {
            (bytes, None)
        };
        let json: Value = serde_json::from_slice(json_bytes).map_err(|e| err(format!("glTF JSON: {e}")))?;
        if !json.is_object() {
            return Err(err("glTF JSON is not an object".into()));
        }
        let version = json.pointer("/asset/version").and_then(Value::as_str).unwrap_or("");
        if !version.starts_with("2.") {
            return Err(Error::Unsupported(format!(
                "{}: glTF asset version {version:?}; only glTF 2.x is read",
                path.display()
            )));
        }
        let dir = path.parent().unwrap_or(Path::new(""));
        let (mut buffers, mut fallback) = (Vec::new(), Vec::new());
        for (i, buf) in json.get("buffers").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]).iter().enumerate() {
            let len = buf.get("byteLength").and_then(Value::as_u64).ok_or_else(|| err(format!("buffer {i}: no byteLength")))? as usize;
            let is_fallback = buf.pointer("/extensions/EXT_meshopt_compression/fallback").and_then(Value::as_bool) == Some(true);
            fallback.push(is_fallback);
            if is_fallback && buf.get("uri").is_none() {
                buffers.push(Cow::Owned(Vec::new()));
                continue;
            }
            let data: Cow<[u8]> = match buf.get("uri").and_then(Value::as_str) {
                None => match bin {
                    Some(bin) if i == 0 => Cow::Borrowed(bin),
                    _ => return Err(err(format!("buffer {i}: no uri and no GLB binary chunk"))),
                },
                Some(uri) => Cow::Owned(read_uri(dir, uri).map_err(|m| err(format!("buffer {i}: {m}")))?),
            };
            if data.len() < len {
                return Err(err(format!("buffer {i}: {} bytes, byteLength says {len}", data.len())));
            }
            buffers.push(data);
        }
        let views = json.get("bufferViews").and_then(Value::as_array).map_or(0, Vec::len);
        let decoded = (0..views).map(|_| std::cell::OnceCell::new()).collect();
        Ok(Doc { path, json, buffers, fallback, decoded })
    }

    fn err(&self, m: String) -> Error {
        Error::parse(self.path, 0, m)
    }

    fn arr(&self, key: &str) -> &[Value] {
        self.json.get(key).and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[])
    }

    /// Element `i` of top-level array `key`, or a parse error naming it.
    fn item(&self, key: &str, i: usize) -> Result<&Value> {
        self.arr(key).get(i).ok_or_else(|| self.err(format!("{key}[{i}] does not exist")))
    }

    /// Refuses unread required extensions and buffer views outside their buffers (also those no
    /// primitive reads: the file is malformed).
    fn check(&self) -> Result<()> {
        for i in 0..self.arr("bufferViews").len() {
            // A compressed view is decoded only when read; its source is checked here.
            match self.meshopt(i)? {
                Some(m) => drop(m),
                None => drop(self.view(i)?),
            }
        }
        for e in self.arr("extensionsRequired") {
            let name = e.as_str().unwrap_or("?");
            if !SUPPORTED_REQUIRED.contains(&name) {
                return Err(Error::Unsupported(format!(
                    "{}: requires glTF extension {name}, which renderloc does not read (export without it, e.g. uncompressed)",
                    self.path.display()
                )));
            }
        }
        Ok(())
    }

    /// The root nodes of the scene to load: `scene`, else scene 0, else every node no node has
    /// as a child.
    fn scene_roots(&self) -> Result<Vec<usize>> {
        let scenes = self.arr("scenes");
        if !scenes.is_empty() {
            let s = self.json.get("scene").and_then(Value::as_u64).unwrap_or(0) as usize;
            let scene = self.item("scenes", s)?;
            return index_list(scene.get("nodes")).map_err(|m| self.err(format!("scenes[{s}].nodes: {m}")));
        }
        let n = self.arr("nodes").len();
        let mut child = vec![false; n];
        for node in self.arr("nodes") {
            for c in index_list(node.get("children")).map_err(|m| self.err(format!("node children: {m}")))? {
                if c < n {
                    child[c] = true;
                }
            }
        }
        Ok((0..n).filter(|&i| !child[i]).collect())
    }

    /// The bytes of buffer view `i` and its stride (0 when tightly packed); an
    /// `EXT_meshopt_compression` view's decoded bytes.
    fn view(&self, i: usize) -> Result<(&[u8], usize)> {
        if let Some(m) = self.meshopt(i)? {
            let e = |m: String| self.err(format!("bufferViews[{i}]: EXT_meshopt_compression: {m}"));
            let cell = self.decoded.get(i).ok_or_else(|| e("no such view".into()))?;
            if cell.get().is_none() {
                let mut out = match m.mode {
                    "ATTRIBUTES" => super::meshopt::decode_vertex_buffer(m.source, m.count, m.stride).map_err(e)?,
                    "TRIANGLES" => {
                        let idx = super::meshopt::decode_index_buffer(m.source, m.count).map_err(e)?;
                        match m.stride {
                            2 => idx.iter().flat_map(|&v| (v as u16).to_le_bytes()).collect(),
                            4 => idx.iter().flat_map(|&v| v.to_le_bytes()).collect(),
                            s => return Err(e(format!("index byteStride {s} (2 or 4)"))),
                        }
                    }
                    other => {
                        return Err(Error::Unsupported(format!(
                            "{}: bufferViews[{i}]: EXT_meshopt_compression mode {other}, which renderloc does not read",
                            self.path.display()
                        )))
                    }
                };
                match m.filter {
                    "NONE" => {}
                    "EXPONENTIAL" if m.stride % 4 == 0 => super::meshopt::exponential_filter(&mut out),
                    other => {
                        return Err(Error::Unsupported(format!(
                            "{}: bufferViews[{i}]: EXT_meshopt_compression filter {other} on an attribute renderloc reads",
                            self.path.display()
                        )))
                    }
                }
                let _ = cell.set(out);
            }
            let data = cell.get().ok_or_else(|| e("not decoded".into()))?;
            return Ok((data, if m.mode == "ATTRIBUTES" { m.stride } else { 0 }));
        }
        let v = self.item("bufferViews", i)?;
        let e = |m: &str| self.err(format!("bufferViews[{i}]: {m}"));
        let buf = v.get("buffer").and_then(Value::as_u64).ok_or_else(|| e("no buffer"))? as usize;
        let off = v.get("byteOffset").and_then(Value::as_u64).unwrap_or(0) as usize;
        let len = v.get("byteLength").and_then(Value::as_u64).ok_or_else(|| e("no byteLength"))? as usize;
        let stride = v.get("byteStride").and_then(Value::as_u64).unwrap_or(0) as usize;
        let data = self.buffers.get(buf).ok_or_else(|| e("its buffer does not exist"))?;
        if self.fallback.get(buf) == Some(&true) && data.is_empty() {
            return Err(e("reads a meshopt fallback buffer, which holds no data"));
        }
        let end = off.checked_add(len).filter(|&end| end <= data.len()).ok_or_else(|| e("runs past its buffer"))?;
        Ok((&data[off..end], stride))
    }

    /// Buffer view `i`'s `EXT_meshopt_compression` source and parameters, if it has them
    /// (bounds and sizes checked; nothing decoded).
    fn meshopt(&self, i: usize) -> Result<Option<Meshopt<'_>>> {
        let v = self.item("bufferViews", i)?;
        let Some(x) = v.pointer("/extensions/EXT_meshopt_compression") else {
            return Ok(None);
        };
        let e = |m: &str| self.err(format!("bufferViews[{i}]: EXT_meshopt_compression: {m}"));
        let num = |k: &str| x.get(k).and_then(Value::as_u64).map(|n| n as usize);
        let buf = num("buffer").ok_or_else(|| e("no buffer"))?;
        let off = num("byteOffset").unwrap_or(0);
        let len = num("byteLength").ok_or_else(|| e("no byteLength"))?;
        let stride = num("byteStride").ok_or_else(|| e("no byteStride"))?;
        let count = num("count").ok_or_else(|| e("no count"))?;
        let data = self.buffers.get(buf).ok_or_else(|| e("its buffer does not exist"))?;
        let end = off.checked_add(len).filter(|&end| end <= data.len()).ok_or_else(|| e("runs past its buffer"))?;
        // Neither codec expands more than 64× (a group of 16 zero bytes costs 2 header bits), so
        // a larger claim is refused before anything is allocated.
        let size = count.checked_mul(stride).filter(|&n| n <= len.saturating_mul(64).saturating_add(4096));
        size.ok_or_else(|| e(&format!("{count} × {stride} bytes cannot come from {len} compressed bytes")))?;
        let mode = x.get("mode").and_then(Value::as_str).unwrap_or("");
        let filter = x.get("filter").and_then(Value::as_str).unwrap_or("NONE");
        Ok(Some(Meshopt { source: &data[off..end], stride, count, mode, filter }))
    }

    /// Decodes primitive `p`'s `KHR_draco_mesh_compression` stream, if it has one, reading the
    /// attributes its map names (each with the component count of the accessor of that name).
    fn draco(&self, p: &Value, b: &Builder) -> Result<Option<DracoPrimitive>> {
        let Some(ext) = p.get("extensions").and_then(|e| e.get("KHR_draco_mesh_compression")) else {
            return Ok(None);
        };
        let e = |m: String| self.err(format!("KHR_draco_mesh_compression: {m}"));
        let view = ext.get("bufferView").and_then(Value::as_u64).ok_or_else(|| e("no bufferView".into()))?;
        let (stream, _) = self.view(view as usize)?;
        let map = ext.get("attributes").and_then(Value::as_object).ok_or_else(|| e("no attributes".into()))?;
        let (mut names, mut requests) = (Vec::new(), Vec::new());
        for (name, id) in map {
            // Only what is read below: other attributes (normals, joints, …) are not decoded.
            let kinds: &[&str] = match name.as_str() {
                "POSITION" => &["VEC3"],
                "COLOR_0" => &["VEC3", "VEC4"],
                n if n.starts_with("TEXCOORD_") => &["VEC2"],
                _ => continue,
            };
            let id = id.as_u64().filter(|&v| v <= u32::MAX as u64).ok_or_else(|| e(format!("attribute {name}: id {id}")))?;
            let acc_i = p.get("attributes").and_then(|a| a.get(name.as_str())).and_then(Value::as_u64);
            let acc_i = acc_i.ok_or_else(|| e(format!("attribute {name} is not among the primitive's attributes")))?;
            let acc = self.item("accessors", acc_i as usize)?;
            let components = accessor_components(acc, kinds).map_err(|m| self.err(format!("accessors[{acc_i}]: {m}")))?;
            let normalized = acc.get("normalized").and_then(Value::as_bool).unwrap_or(false);
            names.push((name.clone(), components));
            requests.push(super::draco::Request { unique_id: id as u32, components, normalized });
        }
        let left = |used: usize, cap: usize| cap.saturating_sub(used);
        let decoded = super::draco::decode(
            stream,
            &requests,
            left(b.mesh.positions.len(), b.opts.max_vertices),
            left(b.mesh.triangles.len(), b.opts.max_triangles),
        )
        .map_err(|f| match f {
            super::draco::Failure::Malformed(m) => e(format!("bufferViews[{view}]: {m}")),
            super::draco::Failure::Limit(m) => Error::ResourceLimit(format!("{}: {m}", self.path.display())),
        })?;
        Ok(Some(DracoPrimitive { decoded, names }))
    }

    /// A bounds-checked view of accessor `i`; `kinds` lists the accepted `type`s.
    fn accessor(&self, i: usize, kinds: &[&str]) -> Result<Accessor<'_>> {
        let a = self.item("accessors", i)?;
        let e = |m: String| self.err(format!("accessors[{i}]: {m}"));
        if a.get("sparse").is_some() {
            return Err(Error::Unsupported(format!("{}: accessors[{i}] is sparse, which renderloc does not read", self.path.display())));
        }
        let ncomp = accessor_components(a, kinds).map_err(e)?;
        let comp = a.get("componentType").and_then(Value::as_u64).unwrap_or(0);
        let size = match comp {
            5120 | 5121 => 1,
            5122 | 5123 => 2,
            5125 | 5126 => 4,
            c => return Err(e(format!("componentType {c}"))),
        };
        let count = a.get("count").and_then(Value::as_u64).ok_or_else(|| e("no count".into()))? as usize;
        let normalized = a.get("normalized").and_then(Value::as_bool).unwrap_or(false);
        let Some(view) = a.get("bufferView").and_then(Value::as_u64) else {
            return Err(Error::Unsupported(format!("{}: accessors[{i}] has no bufferView", self.path.display())));
        };
        let (data, stride) = self.view(view as usize)?;
        let off = a.get("byteOffset").and_then(Value::as_u64).unwrap_or(0) as usize;
        let elem = ncomp * size;
        let stride = if stride == 0 { elem } else { stride };
        if count > 0 {
            let need = (count - 1).checked_mul(stride).and_then(|n| n.checked_add(off.checked_add(elem)?));
            if need.is_none_or(|n| n > data.len()) {
                return Err(e(format!("{count} elements run past bufferViews[{view}] ({} bytes)", data.len())));
            }
        }
        Ok(Accessor { data: &data[off.min(data.len())..], stride, count, comp, normalized })
    }
}

impl Doc<'_> {
    /// The instance transforms of node `i`'s `EXT_mesh_gpu_instancing` (`ext`): translation ·
    /// rotation · scale per instance, in the node's frame.
    fn gpu_instances(&self, i: usize, ext: &Value) -> Result<Vec<Matrix4<f64>>> {
        let e = |m: String| self.err(format!("nodes[{i}]: EXT_mesh_gpu_instancing: {m}"));
        let attrs = ext.get("attributes").and_then(Value::as_object).ok_or_else(|| e("no attributes".into()))?;
        let get = |name: &str, kinds: &[&str]| -> Result<Option<Accessor<'_>>> {
            match attrs.get(name) {
                None => Ok(None),
                Some(v) => {
                    let a = v.as_u64().ok_or_else(|| e(format!("{name} is not an accessor index")))?;
                    self.accessor(a as usize, kinds).map(Some)
                }
            }
        };
        let t = get("TRANSLATION", &["VEC3"])?;
        let r = get("ROTATION", &["VEC4"])?;
        let s = get("SCALE", &["VEC3"])?;
        let counts: Vec<usize> = [&t, &r, &s].iter().filter_map(|a| a.as_ref().map(|a| a.count)).collect();
        let Some(&n) = counts.first() else {
            return Err(e("none of TRANSLATION, ROTATION, SCALE".into()));
        };
        if counts.iter().any(|&c| c != n) {
            return Err(e(format!("attribute counts differ: {counts:?}")));
        }
        let mut out = Vec::with_capacity(n);
        for k in 0..n {
            let mut m = Matrix4::identity();
            if let Some(a) = &t {
                m = m.append_translation(&Vector3::new(a.get(k, 0), a.get(k, 1), a.get(k, 2)));
            }
            if let Some(a) = &r {
                // glTF quaternions are (x, y, z, w).
                let q = Quaternion::new(a.get(k, 3), a.get(k, 0), a.get(k, 1), a.get(k, 2));
                if !(q.norm() > 1e-6) {
                    return Err(e(format!("instance {k}: ROTATION is not a rotation")));
                }
                m *= UnitQuaternion::from_quaternion(q).to_homogeneous();
            }
            if let Some(a) = &s {
                m *= Matrix4::new_nonuniform_scaling(&Vector3::new(a.get(k, 0), a.get(k, 1), a.get(k, 2)));
            }
            if !m.iter().all(|x| x.is_finite()) {
                return Err(e(format!("instance {k}: the transform is not finite")));
            }
            out.push(m);
        }
        Ok(out)
    }
}

/// An `EXT_meshopt_compression` buffer view: compressed bytes and how they decode.
struct Meshopt<'a> {
    source: &'a [u8],
    stride: usize,
    count: usize,
    mode: &'a str,
    filter: &'a str,
}

/// The accessor `type`'s component count, `kinds` listing the accepted types.
fn accessor_components(a: &Value, kinds: &[&str]) -> std::result::Result<usize, String> {
    let kind = a.get("type").and_then(Value::as_str).unwrap_or("");
    if !kinds.contains(&kind) {
        return Err(format!("type {kind:?}, expected one of {kinds:?}"));
    }
    Ok(match kind {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        _ => return Err(format!("type {kind:?}")),
    })
}

/// A Draco-compressed primitive, decoded: its triangles and, by glTF attribute name (with the
/// component count of that name's accessor), the f32 data of the attributes the extension maps.
struct DracoPrimitive {
    decoded: super::draco::Decoded,
    names: Vec<(String, usize)>,
}

impl DracoPrimitive {
    /// The decoded attribute `name` as an accessor (f32, tightly packed), if the stream holds it.
    fn accessor(&self, name: &str) -> Option<Accessor<'_>> {
        let k = self.names.iter().position(|(n, _)| n == name)?;
        let (data, components) = (&self.decoded.attributes[k], self.names[k].1);
        Some(Accessor { data, stride: 4 * components, count: self.decoded.num_points, comp: 5126, normalized: false })
    }
}

/// A typed, bounds-checked window on accessor data.
struct Accessor<'a> {
    data: &'a [u8],
    stride: usize,
    count: usize,
    comp: u64,
    normalized: bool,
}

impl Accessor<'_> {
    /// Component `k` of element `i` (checked against `count` when the accessor was made), as
    /// the glTF value: normalised integers scaled to [0, 1] or [−1, 1].
    #[inline]
    fn get(&self, i: usize, k: usize) -> f64 {
        let o = i * self.stride;
        let d = self.data;
        let b = |n: usize| &d[o + k * n..o + k * n + n];
        let (v, max) = match self.comp {
            5120 => (b(1)[0] as i8 as f64, 127.0),
            5121 => (b(1)[0] as f64, 255.0),
            5122 => (i16::from_le_bytes([b(2)[0], b(2)[1]]) as f64, 32767.0),
            5123 => (u16::from_le_bytes([b(2)[0], b(2)[1]]) as f64, 65535.0),
            5125 => (u32::from_le_bytes([b(4)[0], b(4)[1], b(4)[2], b(4)[3]]) as f64, 0.0),
            _ => return f32::from_le_bytes([b(4)[0], b(4)[1], b(4)[2], b(4)[3]]) as f64,
        };
        if self.normalized && max > 0.0 {
            (v / max).max(-1.0)
        } else {
            v
        }
    }
}

/// The per-file state: glTF material → map material, glTF image → texture index.
struct Loader<'d, 'a> {
    doc: &'d Doc<'a>,
    materials: HashMap<Option<usize>, MaterialUse>,
    images: HashMap<usize, Option<usize>>,
}

/// A glTF material as the map uses it.
#[derive(Clone, Copy)]
struct MaterialUse {
    id: u16,
    /// Which TEXCOORD set the texture reads and its `KHR_texture_transform` (2×3), when textured.
    uv: Option<(usize, [[f64; 3]; 2])>,
    /// Linear base-colour factor (multiplies vertex colours).
    factor: [f64; 3],
}

impl Loader<'_, '_> {
    /// Node `i` under `parent` (the document's transforms above it), drawn once per placement
    /// of the content in `base`. A node is visited once: glTF gives each node one parent, and a
    /// node listed twice (or a cycle) would multiply the walk.
    #[allow(clippy::too_many_arguments)]
    fn node(&mut self, i: usize, base: &[Matrix4<f64>], parent: &Matrix4<f64>, depth: usize, seen: &mut [bool], b: &mut Builder) -> Result<()> {
        let doc = self.doc;
        if depth > MAX_NODE_DEPTH || seen.get(i).copied().unwrap_or(false) {
            return Err(doc.err(format!(
                "nodes[{i}]: a node reached twice (a cycle, or more than one parent) or a tree deeper than {MAX_NODE_DEPTH}"
            )));
        }
        let node = doc.item("nodes", i)?;
        seen[i] = true;
        let chain = parent * node_matrix(node).map_err(|m| doc.err(format!("nodes[{i}]: {m}")))?;
        if let Some(mesh) = node.get("mesh").and_then(Value::as_u64) {
            // The placements are multiplied out only here, where a mesh is drawn.
            let m: Vec<Matrix4<f64>> = base.iter().map(|p| p * chain).collect();
            // Instances apply to this node's mesh only, not to its children (the extension's rule).
            match node.pointer("/extensions/EXT_mesh_gpu_instancing") {
                Some(ext) => {
                    let inst = self.doc.gpu_instances(i, ext)?;
                    if inst.len().saturating_mul(m.len()) > MAX_PLACEMENTS {
                        return Err(Error::ResourceLimit(format!(
                            "{}: nodes[{i}]: {} instances × {} placements of the content exceed {MAX_PLACEMENTS}",
                            doc.path.display(),
                            inst.len(),
                            m.len()
                        )));
                    }
                    let placed: Vec<Matrix4<f64>> = m.iter().flat_map(|p| inst.iter().map(move |k| p * k)).collect();
                    self.mesh(mesh as usize, &placed, b)?;
                }
                None => self.mesh(mesh as usize, &m, b)?,
            }
        }
        for c in index_list(node.get("children")).map_err(|m| doc.err(format!("nodes[{i}].children: {m}")))? {
            self.node(c, base, &chain, depth + 1, seen, b)?;
        }
        Ok(())
    }

    fn mesh(&mut self, i: usize, m: &[Matrix4<f64>], b: &mut Builder) -> Result<()> {
        let doc = self.doc;
        let mesh = doc.item("meshes", i)?;
        let prims = mesh.get("primitives").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]);
        for p in prims {
            self.primitive(p, m, b)?;
        }
        Ok(())
    }

    /// Adds primitive `p` once per transform in `ms`, its accessors read once.
    fn primitive(&mut self, p: &Value, ms: &[Matrix4<f64>], b: &mut Builder) -> Result<()> {
        let doc = self.doc;
        let mode = p.get("mode").and_then(Value::as_u64).unwrap_or(4);
        if mode < 4 {
            return Ok(()); // points and lines: no surface to render
        }
        if mode > 6 {
            return Err(doc.err(format!("primitive mode {mode}")));
        }
        let attr = |name: &str| p.get("attributes").and_then(|a| a.get(name)).and_then(Value::as_u64).map(|v| v as usize);
        let pos_i = attr("POSITION").ok_or_else(|| doc.err("a primitive has no POSITION".into()))?;
        let draco = doc.draco(p, b)?;
        // An attribute from the Draco stream when the extension maps it, else from its accessor.
        let read = |name: &str, i: usize, kinds: &[&str]| -> Result<Accessor<'_>> {
            match draco.as_ref().and_then(|d| d.accessor(name)) {
                Some(a) => Ok(a),
                None => doc.accessor(i, kinds),
            }
        };
        let pos = read("POSITION", pos_i, &["VEC3"])?;
        let mat = self.material(p.get("material").and_then(Value::as_u64).map(|v| v as usize), b)?;
        let uvs = match mat.uv {
            Some((set, tf)) => {
                let name = format!("TEXCOORD_{set}");
                match attr(&name) {
                    Some(a) => Some((read(&name, a, &["VEC2"])?, tf)),
                    None => None,
                }
            }
            None => None,
        };
        let colors = match attr("COLOR_0") {
            Some(a) => Some(read("COLOR_0", a, &["VEC3", "VEC4"])?),
            None => None,
        };
        if uvs.as_ref().is_some_and(|(a, _)| a.count < pos.count) || colors.as_ref().is_some_and(|a| a.count < pos.count) {
            return Err(doc.err(format!("accessors of one primitive have fewer elements than its {} positions", pos.count)));
        }
        let nv = pos.count;
        let indices: Vec<u32> = match (&draco, p.get("indices").and_then(Value::as_u64)) {
            // Draco's faces are triangles whatever the mode says (they are checked against its points).
            (Some(d), _) if d.names.iter().any(|(n, _)| n == "POSITION") => d.decoded.indices.clone(),
            (Some(_), _) => return Err(doc.err("KHR_draco_mesh_compression: the stream does not hold the POSITION".into())),
            (None, Some(a)) => {
                let acc = doc.accessor(a as usize, &["SCALAR"])?;
                if !matches!(acc.comp, 5121 | 5123 | 5125) || acc.normalized {
                    return Err(doc.err(format!("accessors[{a}]: indices must be unsigned integers")));
                }
                let mut v = Vec::with_capacity(acc.count);
                for j in 0..acc.count {
                    let x = acc.get(j, 0) as usize;
                    if x >= nv {
                        return Err(doc.err(format!("accessors[{a}]: index {x} at {j} ≥ {nv} vertices")));
                    }
                    v.push(x as u32);
                }
                v
            }
            (None, None) => (0..nv as u32).collect(),
        };
        let tris = triangles(if draco.is_some() { 4 } else { mode }, &indices);
        b.check_triangles(tris.len().saturating_mul(ms.len()))?;
        for m in ms {
            self.emit(m, &pos, pos_i, colors.as_ref(), uvs.as_ref(), &mat, &tris, b)?;
        }
        Ok(())
    }

    /// One copy of a read primitive, placed by `m`.
    #[allow(clippy::too_many_arguments)]
    fn emit(
        &self,
        m: &Matrix4<f64>,
        pos: &Accessor<'_>,
        pos_i: usize,
        colors: Option<&Accessor<'_>>,
        uvs: Option<&(Accessor<'_>, [[f64; 3]; 2])>,
        mat: &MaterialUse,
        tris: &[[u32; 3]],
        b: &mut Builder,
    ) -> Result<()> {
        let doc = self.doc;
        let nv = pos.count;
        // Vertices: node transform and axis change in f64, then the builder's origin shift.
        let v_base = b.mesh.positions.len() as u32;
        let uv_base = b.mesh.texcoords.len() as u32;
        let path = doc.path;
        for j in 0..nv {
            let q = m * Vector4::new(pos.get(j, 0), pos.get(j, 1), pos.get(j, 2), 1.0);
            let w = if q.w != 0.0 { q.w } else { f64::NAN };
            b.push_vertex(q.x / w, q.y / w, q.z / w, || {
                Error::parse(path, 0, format!("accessors[{pos_i}]: vertex {j} is not finite"))
            })?;
            if let Some(c) = colors {
                let lin = |k: usize| c.get(j, k) * mat.factor[k];
                b.set_last_color([srgb8(lin(0)), srgb8(lin(1)), srgb8(lin(2))]);
            }
        }
        if let Some((a, tf)) = uvs {
            for j in 0..nv {
                let (u, v) = (a.get(j, 0), a.get(j, 1));
                let tu = tf[0][0] * u + tf[0][1] * v + tf[0][2];
                let tv = tf[1][0] * u + tf[1][1] * v + tf[1][2];
                if !(tu.is_finite() && tv.is_finite()) {
                    return Err(doc.err(format!("texture coordinate {j} is not finite")));
                }
                // glTF's v runs down the image, the map's (OBJ's) up.
                b.push_texcoord(tu as f32, (1.0 - tv) as f32);
            }
        }
        let mirrored = Matrix3::from_fn(|r, c| m[(r, c)]).determinant() < 0.0;
        for &t in tris {
            let t = if mirrored { [t[0], t[2], t[1]] } else { t };
            let v = t.map(|x| x + v_base);
            let uv = uvs.map(|_| t.map(|x| x + uv_base));
            b.push_triangle(v, uv, mat.id)?;
        }
        Ok(())
    }

    /// The map material of glTF material `i` (`None`: the default, white).
    fn material(&mut self, i: Option<usize>, b: &mut Builder) -> Result<MaterialUse> {
        if let Some(m) = self.materials.get(&i) {
            return Ok(*m);
        }
        let doc = self.doc;
        let (name, factor, tex) = match i {
            None => ("gltf-default".to_string(), [1.0; 3], None),
            Some(i) => {
                let m = doc.item("materials", i)?;
                let name = m.get("name").and_then(Value::as_str).map(str::to_string).unwrap_or_else(|| format!("material{i}"));
                let (pbr, color_key, tex_key) = match m.get("pbrMetallicRoughness") {
                    Some(p) => (Some(p), "baseColorFactor", "baseColorTexture"),
                    None => (m.pointer("/extensions/KHR_materials_pbrSpecularGlossiness"), "diffuseFactor", "diffuseTexture"),
                };
                let f = pbr.and_then(|p| p.get(color_key)).and_then(Value::as_array);
                let c = |k: usize| f.and_then(|f| f.get(k)).and_then(Value::as_f64).unwrap_or(1.0);
                (name, [c(0), c(1), c(2)], pbr.and_then(|p| p.get(tex_key)))
            }
        };
        let mut uv = None;
        let mut tex_index = None;
        if let Some(t) = tex {
            let ti = t.get("index").and_then(Value::as_u64).ok_or_else(|| doc.err(format!("material {name:?}: texture without index")))? as usize;
            let tr = t.pointer("/extensions/KHR_texture_transform");
            let set = tr.and_then(|x| x.get("texCoord")).or_else(|| t.get("texCoord")).and_then(Value::as_u64).unwrap_or(0) as usize;
            tex_index = self.texture(ti, b)?;
            if tex_index.is_some() {
                uv = Some((set, texture_transform(tr)));
            }
        }
        let diffuse = [srgb8(factor[0]), srgb8(factor[1]), srgb8(factor[2])];
        let id = b.shared_material(name, diffuse, tex_index)?;
        let u = MaterialUse { id, uv, factor };
        self.materials.insert(i, u);
        Ok(u)
    }

    /// The builder's texture index for glTF texture `t` (`None`: skipped, missing or unsupported
    /// image, which falls back to the material colour).
    fn texture(&mut self, t: usize, b: &mut Builder) -> Result<Option<usize>> {
        let doc = self.doc;
        let tex = doc.item("textures", t)?;
        // A WebP source is what a reader of the extension uses (the plain `source`, if any, is
        // the fallback for readers without it, often a lower-quality copy).
        let webp = tex.get("extensions").and_then(|e| e.get("EXT_texture_webp")).and_then(|e| e.get("source"));
        let Some(src) = webp.or_else(|| tex.get("source")).and_then(Value::as_u64).map(|s| s as usize) else {
            // Only another extension's source (Basis / KTX2): not readable here.
            b.missing(Path::new(&format!("{}#textures[{t}]", doc.path.display())), "no PNG/JPEG/WebP source")?;
            return Ok(None);
        };
        if let Some(&r) = self.images.get(&src) {
            return Ok(r);
        }
        let img = doc.item("images", src)?;
        let name = format!("{}#images[{src}]", doc.path.display());
        let r = if let Some(v) = img.get("bufferView").and_then(Value::as_u64) {
            let (bytes, _) = doc.view(v as usize)?;
            b.texture_bytes(name, bytes.to_vec())
        } else if let Some(uri) = img.get("uri").and_then(Value::as_str) {
            if uri.starts_with("data:") {
                match decode_data_uri(uri) {
                    Ok(bytes) => b.texture_bytes(name, bytes),
                    Err(m) => {
                        b.missing(Path::new(&name), &m)?;
                        None
                    }
                }
            } else {
                let dir = doc.path.parent().unwrap_or(Path::new(""));
                b.texture_file(dir.join(percent_decode(uri)))?
            }
        } else {
            return Err(doc.err(format!("images[{src}]: neither uri nor bufferView")));
        };
        self.images.insert(src, r);
        Ok(r)
    }
}

/// The triangles of a primitive of `mode` (4 list, 5 strip, 6 fan) over `idx`, in glTF winding.
fn triangles(mode: u64, idx: &[u32]) -> Vec<[u32; 3]> {
    match mode {
        5 => (0..idx.len().saturating_sub(2))
            .map(|i| if i % 2 == 0 { [idx[i], idx[i + 1], idx[i + 2]] } else { [idx[i + 1], idx[i], idx[i + 2]] })
            .collect(),
        6 => (1..idx.len().saturating_sub(1)).map(|i| [idx[0], idx[i], idx[i + 1]]).collect(),
        _ => idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    }
}

/// A node's local transform: `matrix` (column-major) or translation · rotation · scale.
fn node_matrix(node: &Value) -> std::result::Result<Matrix4<f64>, String> {
    let nums = |key: &str, n: usize| -> std::result::Result<Option<Vec<f64>>, String> {
        let Some(v) = node.get(key) else { return Ok(None) };
        let a: Option<Vec<f64>> = v.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect());
        match a {
            Some(a) if a.len() == n && a.iter().all(|x| x.is_finite()) => Ok(Some(a)),
            _ => Err(format!("{key} is not {n} finite numbers")),
        }
    };
    if let Some(m) = nums("matrix", 16)? {
        return Ok(Matrix4::from_column_slice(&m));
    }
    let mut out = Matrix4::identity();
    if let Some(t) = nums("translation", 3)? {
        out = out.append_translation(&Vector3::new(t[0], t[1], t[2]));
    }
    if let Some(r) = nums("rotation", 4)? {
        // glTF quaternions are (x, y, z, w).
        let q = Quaternion::new(r[3], r[0], r[1], r[2]);
        if q.norm() < 1e-9 {
            return Err("rotation is a zero quaternion".into());
        }
        out *= UnitQuaternion::from_quaternion(q).to_homogeneous();
    }
    if let Some(s) = nums("scale", 3)? {
        out *= Matrix4::new_nonuniform_scaling(&Vector3::new(s[0], s[1], s[2]));
    }
    Ok(out)
}

/// `KHR_texture_transform` as a 2×3 matrix on (u, v, 1) (identity without the extension).
fn texture_transform(t: Option<&Value>) -> [[f64; 3]; 2] {
    let get = |key: &str, k: usize, d: f64| t.and_then(|t| t.get(key)).and_then(Value::as_array).and_then(|a| a.get(k)).and_then(Value::as_f64).unwrap_or(d);
    let (ox, oy, sx, sy) = (get("offset", 0, 0.0), get("offset", 1, 0.0), get("scale", 0, 1.0), get("scale", 1, 1.0));
    let r = t.and_then(|t| t.get("rotation")).and_then(Value::as_f64).unwrap_or(0.0);
    let (s, c) = r.sin_cos();
    // T · R · S with the extension's R = [[c, s], [−s, c]].
    [[c * sx, s * sy, ox], [-s * sx, c * sy, oy]]
}

/// A linear colour component in [0, 1] as an sRGB byte.
fn srgb8(lin: f64) -> u8 {
    let l = if lin.is_finite() { lin.clamp(0.0, 1.0) } else { 1.0 };
    let s = if l <= 0.003_130_8 { 12.92 * l } else { 1.055 * l.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0).round() as u8
}

/// A JSON array of non-negative integers (absent: empty).
fn index_list(v: Option<&Value>) -> std::result::Result<Vec<usize>, String> {
    let Some(v) = v else { return Ok(Vec::new()) };
    let a = v.as_array().ok_or("not an array")?;
    a.iter().map(|x| x.as_u64().map(|x| x as usize).ok_or_else(|| format!("{x} is not an index"))).collect()
}

/// The JSON and BIN chunks of a GLB container.
fn glb_chunks(bytes: &[u8]) -> std::result::Result<(&[u8], Option<&[u8]>), String> {
    let u32_at = |o: usize| bytes.get(o..o + 4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize);
    let version = u32_at(4).ok_or("GLB header truncated")?;
    if version != 2 {
        return Err(format!("GLB version {version}; only 2 is read"));
    }
    let total = u32_at(8).ok_or("GLB header truncated")?;
    if total > bytes.len() {
        return Err(format!("GLB says {total} bytes, the file has {}", bytes.len()));
    }
    let (mut json, mut bin) = (None, None);
    let mut o = 12;
    while o + 8 <= total {
        let (len, kind) = (u32_at(o).ok_or("GLB chunk truncated")?, u32_at(o + 4).ok_or("GLB chunk truncated")?);
        let end = (o + 8).checked_add(len).filter(|&e| e <= total).ok_or("GLB chunk runs past the file")?;
        let data = bytes.get(o + 8..end).ok_or("GLB chunk runs past the file")?;
        match kind {
            0x4E4F_534A if json.is_none() => json = Some(data),
            0x004E_4942 if bin.is_none() => bin = Some(data),
            _ => {}
        }
        o = end;
    }
    Ok((json.ok_or("GLB without a JSON chunk")?, bin))
}

/// The bytes a buffer `uri` names: a `data:` URI or a file relative to `dir`.
fn read_uri(dir: &Path, uri: &str) -> std::result::Result<Vec<u8>, String> {
    if uri.starts_with("data:") {
        return decode_data_uri(uri);
    }
    let p: PathBuf = dir.join(percent_decode(uri));
    read_regular_file(&p).map_err(|e| e.to_string())
}

/// A whole file, which must be a regular one: a file's URI naming `/dev/zero` or a FIFO would
/// otherwise read forever.
pub(crate) fn read_regular_file(p: &Path) -> Result<Vec<u8>> {
    let meta = std::fs::metadata(p).map_err(|e| Error::io(p, e))?;
    if !meta.is_file() {
        return Err(Error::parse(p, 0, "not a regular file"));
    }
    std::fs::read(p).map_err(|e| Error::io(p, e))
}

/// The payload of a base64 `data:` URI.
fn decode_data_uri(uri: &str) -> std::result::Result<Vec<u8>, String> {
    let (head, data) = uri.split_once(',').ok_or("data URI without a comma")?;
    if !head.ends_with(";base64") {
        return Err("data URI is not base64".into());
    }
    base64_decode(data).ok_or_else(|| "data URI: bad base64".into())
}

fn base64_decode(s: &str) -> Option<Vec<u8>> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => Some(c - b'A'),
        b'a'..=b'z' => Some(c - b'a' + 26),
        b'0'..=b'9' => Some(c - b'0' + 52),
        b'+' | b'-' => Some(62),
        b'/' | b'_' => Some(63),
        _ => None,
    };
    let s = s.trim_end_matches('=').as_bytes();
    let mut out = Vec::with_capacity(s.len() / 4 * 3 + 3);
    for chunk in s.chunks(4) {
        if chunk.len() == 1 {
            return None;
        }
        let mut acc = 0u32;
        for (k, &c) in chunk.iter().enumerate() {
            acc |= u32::from(val(c)?) << (18 - 6 * k);
        }
        out.extend_from_slice(&acc.to_be_bytes()[1..chunk.len()]);
    }
    Some(out)
}

/// `%XX` escapes of a relative URI decoded (a file name with spaces is written `%20`).
pub(crate) fn percent_decode(s: &str) -> String {
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        let hex = b.get(i + 1..i + 3).and_then(|h| std::str::from_utf8(h).ok()).and_then(|h| u8::from_str_radix(h, 16).ok());
        match (b[i], hex) {
            (b'%', Some(v)) => {
                out.push(v);
                i += 3;
            }
            (c, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::{load, LoadOptions, Mesh};
    use serde_json::json;

    /// A GLB of `json` and `bin`.
    pub(crate) fn glb(json: &Value, bin: &[u8]) -> Vec<u8> {
        crate::fuzzing::glb_container(&serde_json::to_vec(json).unwrap(), bin)
    }

    /// Two triangles of a unit square in glTF's x-z ground plane (y up), u16 indices, texcoords.
    pub(crate) fn square(positions: [[f32; 3]; 4]) -> (Value, Vec<u8>) {
        let mut bin = Vec::new();
        for p in positions {
            for c in p {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        for uv in [[0f32, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]] {
            for c in uv {
                bin.extend_from_slice(&c.to_le_bytes());
            }
        }
        for i in [0u16, 1, 2, 0, 2, 3] {
            bin.extend_from_slice(&i.to_le_bytes());
        }
        let doc = json!({
            "asset": {"version": "2.0"},
            "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"mesh": 0}],
            "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2}]}],
            "buffers": [{"byteLength": bin.len()}],
            "bufferViews": [
                {"buffer": 0, "byteOffset": 0, "byteLength": 48},
                {"buffer": 0, "byteOffset": 48, "byteLength": 32},
                {"buffer": 0, "byteOffset": 80, "byteLength": 12}
            ],
            "accessors": [
                {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3"},
                {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
                {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}
            ]
        });
        (doc, bin)
    }

    const GROUND: [[f32; 3]; 4] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, -1.0], [0.0, 0.0, -1.0]];

    fn load_bytes(name: &str, bytes: &[u8], opts: &LoadOptions) -> Result<Mesh> {
        let d = std::env::temp_dir().join(format!("renderloc-gltf-unit-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join(name);
        std::fs::write(&p, bytes).unwrap();
        load(&p, opts)
    }

    fn load_doc(name: &str, doc: &Value, bin: &[u8]) -> Result<Mesh> {
        load_bytes(name, &glb(doc, bin), &LoadOptions::default())
    }

    #[test]
    fn gpu_instances_place_the_nodes_mesh_and_not_its_childrens() {
        let (mut doc, mut bin) = square(GROUND);
        bin.resize(96, 0);
        let f32s = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        bin.extend(f32s(&[10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
        // Rotations as normalised i16 (x, y, z, w): identity, 90° about glTF +Y, identity.
        let h = (std::f64::consts::FRAC_1_SQRT_2 * 32767.0).round() as i16;
        bin.extend([0i16, 0, 0, 32767, 0, h, 0, h, 0, 0, 0, 32767].iter().flat_map(|x| x.to_le_bytes()));
        bin.extend(f32s(&[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 3.0]));
        doc["buffers"][0]["byteLength"] = json!(bin.len());
        for (off, len) in [(96, 36), (132, 24), (156, 36)] {
            doc["bufferViews"].as_array_mut().unwrap().push(json!({"buffer": 0, "byteOffset": off, "byteLength": len}));
        }
        for (view, comp, norm) in [(3, 5126, false), (4, 5122, true), (5, 5126, false)] {
            let kind = if view == 4 { "VEC4" } else { "VEC3" };
            doc["accessors"].as_array_mut().unwrap().push(json!({"bufferView": view, "componentType": comp, "normalized": norm, "count": 3, "type": kind}));
        }
        let inst = json!({"attributes": {"TRANSLATION": 3, "ROTATION": 4, "SCALE": 5}});
        doc["nodes"] = json!([
            {"mesh": 0, "translation": [0, 5, 0], "children": [1], "extensions": {"EXT_mesh_gpu_instancing": inst}},
            {"mesh": 0, "translation": [0, 1, 0]}
        ]);
        doc["extensionsUsed"] = json!(["EXT_mesh_gpu_instancing"]);
        doc["extensionsRequired"] = json!(["EXT_mesh_gpu_instancing"]);
        let m = load_doc("inst.glb", &doc, &bin).unwrap();
        let mut got: Vec<[i64; 3]> = (0..m.positions.len()).map(|i| m.world_vertex(i)).map(|p| [p.x, p.y, p.z].map(|c| (c * 1e4).round() as i64)).collect();
        got.sort();
        // Map corners (glTF (x, y, z) is map (x, −z, y)), worked by hand: moved 10 m east; turned
        // +90° about up; scaled 2 along x and 3 along the glTF z (map y); all 5 m up. The child
        // (1 m above its parent) is drawn once.
        let mut want: Vec<[i64; 3]> = [
            [[10, 0, 5], [11, 0, 5], [11, 1, 5], [10, 1, 5]],
            [[0, 0, 5], [0, 1, 5], [-1, 1, 5], [-1, 0, 5]],
            [[0, 0, 5], [2, 0, 5], [2, 3, 5], [0, 3, 5]],
            [[0, 0, 6], [1, 0, 6], [1, 1, 6], [0, 1, 6]],
        ]
        .iter()
        .flatten()
        .map(|p| p.map(|c| c * 10_000))
        .collect();
        want.sort();
        // The normalised-i16 quaternion is a rotation to ~2e-5: compare at 1e-3 m.
        let coarse = |v: &[[i64; 3]]| v.iter().map(|p| p.map(|c| (c as f64 / 10.0).round() as i64)).collect::<Vec<_>>();
        assert_eq!(coarse(&got), coarse(&want));
        assert_eq!(m.num_triangles(), 8);

        // Bad input: counts that differ, a zero rotation, no attributes, one that is not an index.
        let mut bad = doc.clone();
        bad["accessors"][5]["count"] = json!(2);
        assert!(matches!(load_doc("inst.glb", &bad, &bin), Err(Error::Parse { msg, .. }) if msg.contains("counts differ")));
        let mut zero = bin.clone();
        zero[132 + 8..132 + 16].fill(0);
        assert!(matches!(load_doc("inst.glb", &doc, &zero), Err(Error::Parse { msg, .. }) if msg.contains("instance 1") && msg.contains("ROTATION")));
        for attrs in [json!({}), json!({"TRANSLATION": "x"})] {
            let mut bad = doc.clone();
            bad["nodes"][0]["extensions"]["EXT_mesh_gpu_instancing"]["attributes"] = attrs;
            assert!(matches!(load_doc("inst.glb", &bad, &bin), Err(Error::Parse { msg, .. }) if msg.contains("EXT_mesh_gpu_instancing")));
        }
        let mut past = doc.clone();
        past["accessors"][3]["count"] = json!(1_000_000);
        past["accessors"][4]["count"] = json!(1_000_000);
        past["accessors"][5]["count"] = json!(1_000_000);
        assert!(matches!(load_doc("inst.glb", &past, &bin), Err(Error::Parse { msg, .. }) if msg.contains("run past")));
    }

    fn png_data_uri(rgb: [u8; 3]) -> String {
        image_data_uri(rgb, image::ImageFormat::Png)
    }

    /// A 2×2 image of one colour (WebP: lossless) as a base64 `data:` URI.
    fn image_data_uri(rgb: [u8; 3], format: image::ImageFormat) -> String {
        let mut png = Vec::new();
        let img = image::RgbImage::from_pixel(2, 2, image::Rgb(rgb));
        img.write_to(&mut std::io::Cursor::new(&mut png), format).unwrap();
        const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
        let mut s = format!("data:{};base64,", format.to_mime_type());
        for c in png.chunks(3) {
            let n = (c[0] as u32) << 16 | (*c.get(1).unwrap_or(&0) as u32) << 8 | *c.get(2).unwrap_or(&0) as u32;
            for k in 0..4 {
                s.push(if k <= c.len() { A[(n >> (18 - 6 * k) & 63) as usize] as char } else { '=' });
            }
        }
        s
    }

    #[test]
    fn a_webp_texture_is_taken_over_its_fallback() {
        let (mut doc, bin) = square(GROUND);
        doc["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
        doc["meshes"][0]["primitives"][0]["material"] = json!(0);
        doc["images"] = json!([{"uri": png_data_uri([1, 2, 3])}, {"uri": image_data_uri([40, 90, 250], image::ImageFormat::WebP)}]);
        doc["extensionsUsed"] = json!(["EXT_texture_webp"]);
        // The WebP source with a PNG fallback, then the WebP alone (the extension required).
        for tex in [json!({"source": 0, "extensions": {"EXT_texture_webp": {"source": 1}}}), json!({"extensions": {"EXT_texture_webp": {"source": 1}}})] {
            doc["extensionsRequired"] = if tex.get("source").is_some() { json!([]) } else { json!(["EXT_texture_webp"]) };
            doc["textures"] = json!([tex.clone()]);
            let m = load_bytes("webp.glb", &glb(&doc, &bin), &LoadOptions { strict_textures: true, ..LoadOptions::default() }).unwrap();
            assert_eq!(m.textures.len(), 1);
            assert_eq!(&m.textures[0].rgb[..3], &[40, 90, 250], "{tex}");
        }
        // A source index past the images is a parse error, as for `source`.
        doc["textures"] = json!([{"extensions": {"EXT_texture_webp": {"source": 5}}}]);
        assert!(matches!(load_doc("webp5.glb", &doc, &bin), Err(Error::Parse { .. })));
    }

    #[test]
    fn a_glb_square_lands_z_up_with_its_texture_and_winding() {
        let (mut doc, bin) = square(GROUND);
        doc["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "baseColorFactor": [0.5, 0.5, 0.5, 1]}}]);
        doc["textures"] = json!([{"source": 0}]);
        doc["images"] = json!([{"uri": png_data_uri([10, 200, 30])}]);
        doc["meshes"][0]["primitives"][0]["material"] = json!(0);
        let m = load_doc("square.glb", &doc, &bin).unwrap();
        assert_eq!(m.num_triangles(), 2);
        // glTF (x, y, z) → map (x, −z, y): the ground square lies in z = 0, y from 0 to 1.
        let ps: Vec<[f32; 3]> = m.positions.clone();
        assert_eq!(ps, vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]]);
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        // Seen from above (+Z) the triangles wind counter-clockwise, as in glTF seen from +Y.
        let n = |t: [u32; 3]| {
            let p = |i: u32| Vector3::new(ps[i as usize][0] as f64, ps[i as usize][1] as f64, ps[i as usize][2] as f64);
            (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0]))).z
        };
        assert!(n(m.triangles[0]) > 0.0);
        assert_eq!(m.textures.len(), 1);
        assert_eq!(&m.textures[0].rgb[..3], &[10, 200, 30]);
        assert_eq!(m.materials[0].texture, Some(0));
        // The factor 0.5 (linear) is sRGB 188; v runs up as in OBJ.
        assert_eq!(m.materials[0].diffuse, [188; 3]);
        let uv: Vec<[f32; 2]> = m.tri_texcoords[0].iter().map(|&i| m.texcoords[i as usize]).collect();
        assert_eq!(uv, vec![[0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]);

        // A mirroring node (scale x by −1) keeps the faces pointing up: the winding is reversed.
        doc["nodes"][0]["scale"] = json!([-1.0, 1.0, 1.0]);
        let m = load_doc("mirrored.glb", &doc, &bin).unwrap();
        let ps = m.positions.clone();
        let n = |t: [u32; 3]| {
            let p = |i: u32| Vector3::new(ps[i as usize][0] as f64, ps[i as usize][1] as f64, ps[i as usize][2] as f64);
            (p(t[1]) - p(t[0])).cross(&(p(t[2]) - p(t[0]))).z
        };
        assert!(m.triangles.iter().all(|&t| n(t) > 0.0), "{:?}", m.triangles);

        // Nested nodes compose: a parent translation reaches the child's mesh (f64 far from zero).
        doc["nodes"] = json!([{"translation": [500000.5, 10.0, -4000000.25], "children": [1]}, {"mesh": 0}]);
        let m = load_doc("nested.glb", &doc, &bin).unwrap();
        let w = m.world_vertex(2);
        assert!((w - Vector3::new(500001.5, 4000001.25, 10.0)).norm() < 1e-6, "{w}");
        // A CESIUM_RTC centre is a translation in the map's (Z-up) axes.
        doc["extensions"] = json!({"CESIUM_RTC": {"center": [1.0, 2.0, 3.0]}});
        doc["extensionsRequired"] = json!(["CESIUM_RTC"]);
        let m = load_doc("rtc.glb", &doc, &bin).unwrap();
        let w2 = m.world_vertex(2);
        assert!((w2 - w - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-6, "{w2}");
    }

    #[test]
    fn bad_gltf_input_is_a_clear_error() {
        let (doc, bin) = square(GROUND);
        let parse = |r: Result<Mesh>, what: &str| match r {
            Err(Error::Parse { msg, .. }) => assert!(msg.contains(what), "{msg:?} should name {what:?}"),
            other => panic!("expected a parse error naming {what:?}, got {other:?}"),
        };
        let unsupported = |r: Result<Mesh>, what: &str| match r {
            Err(Error::Unsupported(msg)) => assert!(msg.contains(what), "{msg:?} should name {what:?}"),
            other => panic!("expected Unsupported naming {what:?}, got {other:?}"),
        };
        let good = glb(&doc, &bin);
        parse(load_bytes("cut.glb", &good[..good.len() - 20], &LoadOptions::default()), "GLB says");
        parse(load_bytes("json.gltf", b"{\"asset\": ", &LoadOptions::default()), "glTF JSON");
        let with = |f: &dyn Fn(&mut Value)| {
            let mut d = doc.clone();
            f(&mut d);
            d
        };
        parse(load_doc("count.glb", &with(&|d| d["accessors"][0]["count"] = json!(5)), &bin), "accessors[0]");
        parse(load_doc("offset.glb", &with(&|d| d["accessors"][0]["byteOffset"] = json!(u64::MAX - 3)), &bin), "accessors[0]");
        parse(load_doc("view.glb", &with(&|d| d["bufferViews"][1]["byteLength"] = json!(4000)), &bin), "bufferViews[1]");
        parse(load_doc("cycle.glb", &with(&|d| d["nodes"][0]["children"] = json!([0])), &bin), "cycle");
        // A node with two parents, and a chain of 40 nodes each listing the next twice (2⁴⁰
        // visits if walked): refused at the first node reached again.
        parse(load_doc("twice.glb", &with(&|d| d["nodes"] = json!([{"children": [1, 1]}, {"mesh": 0}])), &bin), "reached twice");
        let chain: Vec<Value> = (0..40).map(|k| if k < 39 { json!({"children": [k + 1, k + 1]}) } else { json!({"mesh": 0}) }).collect();
        let t = std::time::Instant::now();
        parse(load_doc("dag.glb", &with(&|d| d["nodes"] = json!(chain)), &bin), "reached twice");
        assert!(t.elapsed().as_secs_f64() < 1.0);
        parse(load_doc("nopos.glb", &with(&|d| d["meshes"][0]["primitives"][0]["attributes"] = json!({})), &bin), "POSITION");
        parse(load_doc("kind.glb", &with(&|d| d["accessors"][0]["type"] = json!("VEC2")), &bin), "accessors[0]");
        parse(load_doc("node.glb", &with(&|d| d["scenes"][0]["nodes"] = json!([7])), &bin), "nodes[7]");
        parse(load_doc("quat.glb", &with(&|d| d["nodes"][0]["rotation"] = json!([0, 0, 0, 0])), &bin), "zero quaternion");
        unsupported(load_doc("basisu.glb", &with(&|d| d["extensionsRequired"] = json!(["KHR_texture_basisu"])), &bin), "KHR_texture_basisu");
        // meshopt: a view whose stream is not meshoptimizer's, one reading the fallback buffer.
        let mo = |d: &mut Value| {
            d["bufferViews"][0]["extensions"] = json!({"EXT_meshopt_compression": {"buffer": 0, "byteLength": 48, "byteStride": 12, "count": 4, "mode": "ATTRIBUTES"}});
        };
        parse(load_doc("meshopt.glb", &with(&mo), &bin), "not meshoptimizer's");
        let fb = |d: &mut Value| {
            d["buffers"] = json!([d["buffers"][0].clone(), {"byteLength": 48, "extensions": {"EXT_meshopt_compression": {"fallback": true}}}]);
            d["bufferViews"][0]["buffer"] = json!(1);
        };
        parse(load_doc("fallback.glb", &with(&fb), &bin), "fallback");
        // Draco: a stream that is not one, an extension without its buffer view.
        let draco = |ext: Value| with(&|d| d["meshes"][0]["primitives"][0]["extensions"] = json!({"KHR_draco_mesh_compression": ext.clone()}));
        parse(load_doc("draco.glb", &draco(json!({"bufferView": 0, "attributes": {"POSITION": 0}})), &bin), "KHR_draco_mesh_compression: bufferViews[0]");
        parse(load_doc("draco2.glb", &draco(json!({"attributes": {"POSITION": 0}})), &bin), "no bufferView");
        unsupported(load_doc("v1.glb", &with(&|d| d["asset"]["version"] = json!("1.0")), &bin), "1.0");
        unsupported(load_doc("sparse.glb", &with(&|d| d["accessors"][0]["sparse"] = json!({"count": 1})), &bin), "sparse");
        // An index past the vertices, and a NaN vertex.
        let mut b2 = bin.clone();
        b2[80..82].copy_from_slice(&9u16.to_le_bytes());
        parse(load_doc("index.glb", &doc, &b2), "index 9");
        let mut b3 = bin.clone();
        b3[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        parse(load_doc("nan.glb", &doc, &b3), "not finite");
        // An external buffer that is not there.
        parse(load_doc("extbuf.glb", &with(&|d| d["buffers"][0]["uri"] = json!("missing.bin")), &bin), "missing.bin");
        // A buffer naming a device would read forever.
        parse(load_doc("devzero.glb", &with(&|d| d["buffers"][0]["uri"] = json!("/dev/zero")), &bin), "not a regular file");
        // An image that does not decode: the material colour, or an error when strict.
        let tex = with(&|d| {
            d["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
            d["textures"] = json!([{"source": 0}]);
            d["images"] = json!([{"uri": "data:image/png;base64,AAAA"}]);
            d["meshes"][0]["primitives"][0]["material"] = json!(0);
        });
        let m = load_doc("badimg.glb", &tex, &bin).unwrap();
        assert!(m.textures.is_empty() && m.materials[0].texture.is_none());
        assert_eq!(m.stats.missing_textures.len(), 1, "{:?}", m.stats.missing_textures);
        let strict = LoadOptions { strict_textures: true, ..LoadOptions::default() };
        assert!(matches!(load_bytes("badimg2.glb", &glb(&tex, &bin), &strict), Err(Error::Image(_))));
        // Points and lines carry no surface: a file of only those has no triangles.
        parse(load_doc("lines.glb", &with(&|d| d["meshes"][0]["primitives"][0]["mode"] = json!(1)), &bin), "no triangles");
    }

    #[test]
    fn base64_and_percent_decoding() {
        assert_eq!(base64_decode("aGVsbG8="), Some(b"hello".to_vec()));
        assert_eq!(base64_decode("aGVsbG8h"), Some(b"hello!".to_vec()));
        assert_eq!(base64_decode("aGk"), Some(b"hi".to_vec()));
        assert_eq!(base64_decode("a"), None);
        assert_eq!(base64_decode("a$=="), None);
        assert_eq!(percent_decode("my%20tex.png"), "my tex.png");
        assert_eq!(percent_decode("100%"), "100%");
    }

    #[test]
    fn strips_fans_and_lists_keep_the_winding() {
        assert_eq!(triangles(4, &[0, 1, 2, 3, 4, 5, 6]), vec![[0, 1, 2], [3, 4, 5]]);
        assert_eq!(triangles(5, &[0, 1, 2, 3]), vec![[0, 1, 2], [2, 1, 3]]);
        assert_eq!(triangles(6, &[0, 1, 2, 3]), vec![[0, 1, 2], [0, 2, 3]]);
        assert!(triangles(5, &[0, 1]).is_empty());
    }

    #[test]
    fn node_transforms_compose_translation_rotation_scale() {
        let n: Value = serde_json::json!({"translation": [1.0, 2.0, 3.0], "rotation": [0.0, 0.0, 0.7071067811865476, 0.7071067811865476], "scale": [2.0, 2.0, 2.0]});
        let m = node_matrix(&n).unwrap();
        // Scale 2, then a quarter turn about z ((1,0,0) → (0,1,0)), then the translation.
        let p = m * Vector4::new(1.0, 0.0, 0.0, 1.0);
        assert!((p - Vector4::new(1.0, 4.0, 3.0, 1.0)).norm() < 1e-12, "{p}");
        let m2 = node_matrix(&serde_json::json!({"matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 5,6,7,1]})).unwrap();
        assert_eq!(m2 * Vector4::new(0.0, 0.0, 0.0, 1.0), Vector4::new(5.0, 6.0, 7.0, 1.0));
        assert!(node_matrix(&serde_json::json!({"rotation": [0, 0, 0, 0]})).is_err());
        assert!(node_matrix(&serde_json::json!({"translation": [1, 2]})).is_err());
        // The texture transform: offset, a quarter turn and a scale, per the extension's sample.
        let t = texture_transform(Some(&serde_json::json!({"offset": [0.5, 0.25], "rotation": std::f64::consts::FRAC_PI_2, "scale": [2.0, 3.0]})));
        let (u, v) = (1.0, 1.0);
        let (tu, tv) = (t[0][0] * u + t[0][1] * v + t[0][2], t[1][0] * u + t[1][1] * v + t[1][2]);
        assert!((tu - 3.5).abs() < 1e-12 && (tv - -1.75).abs() < 1e-12, "{tu} {tv}");
        assert_eq!(srgb8(1.0), 255);
        assert_eq!(srgb8(0.0), 0);
        assert_eq!(srgb8(0.215_860_5), 128);
    }
}
