//! Draco-compressed glTF primitives (`KHR_draco_mesh_compression`), decoded by the pure-Rust
//! `draco-core` crate: the form most Cesium / 3D Tiles photogrammetry is served in. This is the
//! only module that names that crate, so a change of decoder is one file.
//!
//! A compressed primitive keeps its glTF accessors (type, component type, `normalized`) but
//! not their data: the extension names a buffer view holding one Draco mesh and maps attribute
//! names to the Draco attributes' unique ids. The decoded values come back dequantised (floats
//! for positions and texture coordinates, integers for colours); an integer attribute is scaled
//! to [0, 1] (or [−1, 1]) here when it is normalised, as the accessor would have been.
//!
//! Bad input is a message for the caller to wrap with the file: a stream that does not decode,
//! an attribute id the stream lacks, a face past the points, a decode beyond the map's vertex
//! or triangle caps. The decoder forbids `unsafe`; a panic in it on hostile input is caught and
//! reported as a decode failure rather than unwinding through the loader.

use draco_core::{DataType, DecodeLimits, DecoderBuffer, ErrorKind, Mesh, MeshDecoder, PointIndex};

/// Why a stream was not decoded.
pub(super) enum Failure {
    /// Malformed, or not what the glTF says it holds.
    Malformed(String),
    /// Larger than the map's `max_vertices` / `max_triangles` still allow.
    Limit(String),
}

/// One decoded primitive: triangles over `num_points` points, and the attributes asked for.
pub(super) struct Decoded {
    pub num_points: usize,
    /// Point indices, three per triangle, each `< num_points`.
    pub indices: Vec<u32>,
    /// Per requested attribute (in request order): `num_points × components` values, as f32
    /// little-endian bytes so that the glTF reader's accessor view reads them unchanged.
    pub attributes: Vec<Vec<u8>>,
}

/// A Draco attribute to read: its unique id (the extension's `attributes` map) and how many
/// components the glTF accessor declares.
pub(super) struct Request {
    pub unique_id: u32,
    pub components: usize,
    /// The accessor's `normalized` flag.
    pub normalized: bool,
}

/// Decodes `stream` and reads `requests` from it. `max_points` / `max_faces` cap the decode
/// (what the map may still take), so a hostile header cannot allocate past the loader's limits.
pub(super) fn decode(stream: &[u8], requests: &[Request], max_points: usize, max_faces: usize) -> Result<Decoded, Failure> {
    use Failure::Malformed;
    // The decoder checks faces and decoded bytes for a mesh (its point cap is for point clouds):
    // bytes are bounded at a generous 64 per allowed point (position, normal, two UV sets,
    // colour as f32 come to 60), and the point count is checked again once decoded.
    let max_bytes = (max_points as u64).saturating_mul(64).max(1 << 16);
    let limits = DecodeLimits::default()
        .with_max_points(max_points as u64)
        .with_max_faces(max_faces as u64)
        .with_max_decoded_bytes(max_bytes);
    let mesh = std::panic::catch_unwind(|| -> Result<Mesh, Failure> {
        let mut buffer = DecoderBuffer::new(stream).with_limits(limits);
        let mut mesh = Mesh::new();
        MeshDecoder::new().decode(&mut buffer, &mut mesh).map_err(|e| match e.kind() {
            ErrorKind::LimitExceeded => Failure::Limit(format!("the Draco stream decodes to more than the map's limits allow ({e})")),
            _ => Malformed(format!("the Draco stream does not decode: {e}")),
        })?;
        Ok(mesh)
    })
    .map_err(|_| Malformed("the Draco decoder failed on this stream (malformed data)".into()))??;

    let num_points = mesh.num_points();
    if num_points > max_points {
        return Err(Failure::Limit(format!("the Draco stream decodes to {num_points} points, more than the map's limits allow ({max_points})")));
    }
    let mut indices = Vec::with_capacity(mesh.num_faces() * 3);
    for f in mesh.faces() {
        for PointIndex(p) in f {
            if *p as usize >= num_points {
                return Err(Malformed(format!("a Draco face names point {p} of {num_points}")));
            }
            indices.push(*p);
        }
    }
    let mut attributes = Vec::with_capacity(requests.len());
    for r in requests {
        let att = mesh
            .attribute_by_unique_id(r.unique_id)
            .ok_or_else(|| Malformed(format!("the Draco stream has no attribute with unique id {}", r.unique_id)))?;
        if (att.num_components() as usize) < r.components {
            return Err(Malformed(format!(
                "Draco attribute {} has {} components, the accessor {}",
                r.unique_id,
                att.num_components(),
                r.components
            )));
        }
        // Integer data a normalised accessor describes: scaled as glTF scales it.
        let scale = match att.data_type() {
            DataType::Uint8 => 255.0,
            DataType::Int8 => 127.0,
            DataType::Uint16 => 65535.0,
            DataType::Int16 => 32767.0,
            _ => 1.0,
        };
        let scale = if att.normalized() || r.normalized { scale } else { 1.0 };
        let values = att.read_f32s(num_points, r.components);
        let mut bytes = Vec::with_capacity(values.len() * 4);
        for v in values {
            let v = if scale > 1.0 { (v / scale).max(-1.0) } else { v };
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        attributes.push(bytes);
    }
    Ok(Decoded { num_points, indices, attributes })
}
