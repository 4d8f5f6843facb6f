//! glTF maps against an independent writer: the synthetic town written as OBJ by us is converted
//! to `.glb` and to a `.gltf` with `data:` URIs by trimesh (PyPI), with the +Z-up → +Y-up turn a
//! glTF exporter makes and a georeferenced offset in the node transform; loaded by renderloc, it
//! must render as the OBJ does at the town's query poses. The same GLB re-encoded by Google's
//! Draco (DracoPy, PyPI; `tools/draco_glb.py`) as `KHR_draco_mesh_compression` must too, within
//! its quantisation, and malformed Draco streams must be refused by name; with its images
//! re-encoded as WebP by libwebp (Pillow; `tools/webp_glb.py`, `EXT_texture_webp`), within the
//! lossy codec's error, exactly when lossless; with its geometry compressed by meshoptimizer
//! (PyPI; `tools/meshopt_glb.py`, `EXT_meshopt_compression`), to the very same mesh.

mod common;

use nalgebra::{Matrix4, UnitQuaternion, Vector3};
use renderloc::mesh::{load, LoadOptions, Mesh, ObjWriteOptions, TextureFormat};
use renderloc::pose::Pose;
use renderloc::render::{Map, MapOptions, RenderRequest};
use renderloc::synth::queries;
use renderloc::synth::{generate_town, TownSize};

/// trimesh: OBJ → (Z-up to Y-up, then + offset in glTF axes) → GLB and embedded-buffer glTF.
const CONVERT: &str = r#"
import sys, numpy as np, trimesh
from trimesh.exchange.gltf import export_gltf
src, glb, gltf, ox, oy, oz = sys.argv[1], sys.argv[2], sys.argv[3], *map(float, sys.argv[4:7])
scene = trimesh.load(src, force='scene')
T = np.array([[1, 0, 0, ox], [0, 0, 1, oz], [0, -1, 0, -oy], [0, 0, 0, 1]], float)
scene.apply_transform(T)
scene.export(glb)
files = export_gltf(scene, embed_buffers=True)
name = [k for k in files if k.endswith('.gltf')][0]
open(gltf, 'wb').write(files[name])
print(sum(len(g.faces) for g in scene.geometry.values()))
"#;

/// The tiny town as a PNG-textured OBJ and as trimesh's GLB / glTF of it, offset by `offset`.
fn town_files(dir: &std::path::Path, offset: Vector3<f64>) -> (renderloc::synth::Town, usize) {
    let town = generate_town(3, TownSize::Tiny).unwrap();
    // PNG textures: the converter keeps them lossless, so colours are comparable pixel for pixel.
    let opts = ObjWriteOptions { texture_format: TextureFormat::Png, ..ObjWriteOptions::default() };
    renderloc::mesh::write_obj(&town.detail, &dir, "town", &opts).unwrap();
    let obj = dir.join("town.obj");
    let (glb, gltf) = (dir.join("town.glb"), dir.join("town.gltf"));
    let off: Vec<String> = offset.iter().map(|v| v.to_string()).collect();
    let faces: usize = common::run_python(
        CONVERT,
        &[obj.to_str().unwrap(), glb.to_str().unwrap(), gltf.to_str().unwrap(), &off[0], &off[1], &off[2]],
    )
    .trim()
    .parse()
    .unwrap();
    (town, faces)
}

/// Differences between renders of the OBJ and of a converted map at the town's query poses.
struct Diff {
    /// Largest and 99th-percentile |depth difference| where both hit, m.
    depth_max: f64,
    depth_p99: f64,
    /// Pixels hit in one render only, as a share of all pixels.
    hit_mismatch: f64,
    /// Mean absolute colour difference (grey levels).
    colour: f64,
}

fn compare(map_obj: &Map, m: Mesh, specs: &[queries::QuerySpec], offset: Vector3<f64>) -> Diff {
    let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
    compare_placed(map_obj, &map, specs, &Matrix4::new_translation(&offset))
}

/// The pose that sees `placement` · X as `pose` sees X, and the placement's scale (a similarity
/// `s·R·X + t`: the depth it sees is `s` times).
fn moved(pose: &Pose, placement: &Matrix4<f64>) -> (Pose, f64) {
    let a = placement.fixed_view::<3, 3>(0, 0).into_owned();
    let s = a.determinant().cbrt();
    let r = a / s;
    let t = placement.fixed_view::<3, 1>(0, 3).into_owned();
    // x_cam = Rq·X + tq with X = Rᵀ(X′ − t)/s, so s·x_cam = Rq·Rᵀ·X′ − Rq·Rᵀ·t + s·tq.
    let rn = pose.rotation() * r.transpose();
    let q = UnitQuaternion::from_matrix(&rn);
    (Pose::new(q, s * pose.t - q.to_rotation_matrix() * t), s)
}

/// [`compare`] of `map`, which holds the OBJ's town placed by `placement` (see [`moved`]).
fn compare_placed(map_obj: &Map, map: &Map, specs: &[queries::QuerySpec], placement: &Matrix4<f64>) -> Diff {
    let req = RenderRequest { color: true, depth: true, ..RenderRequest::default() };
    let (mut colour_diff, mut px, mut depths, mut hit_mismatch) = (0u64, 0u64, Vec::new(), 0usize);
    for q in specs {
        let ra = map_obj.render(&q.camera, &q.pose, &req).unwrap();
        // The same camera, moved with the town.
        let (pose, s) = moved(&q.pose, placement);
        let rb = map.render(&q.camera, &pose, &req).unwrap();
        for (da, db) in ra.depth.iter().zip(&rb.depth) {
            match (da.is_finite(), db.is_finite()) {
                (true, true) => depths.push((*da as f64 - *db as f64 / s).abs()),
                (false, false) => {}
                _ => hit_mismatch += 1,
            }
        }
        colour_diff += ra.color.iter().zip(&rb.color).map(|(a, b)| a.abs_diff(*b) as u64).sum::<u64>();
        px += ra.color.len() as u64;
    }
    depths.sort_by(f64::total_cmp);
    let depth_max = depths.last().copied().unwrap_or(0.0);
    let depth_p99 = depths.get(depths.len() * 99 / 100).copied().unwrap_or(0.0);
    Diff { depth_max, depth_p99, hit_mismatch: hit_mismatch as f64 / (px / 3) as f64, colour: colour_diff as f64 / px as f64 }
}

/// What every test starts from: the tiny town's files in a scratch folder, the OBJ loaded and
/// its map, the query poses to render at.
struct Fixture {
    dir: std::path::PathBuf,
    offset: Vector3<f64>,
    /// Triangles trimesh wrote.
    faces: usize,
    lo: LoadOptions,
    m_obj: Mesh,
    map_obj: Map,
    specs: Vec<queries::QuerySpec>,
}

fn fixture(name: &str) -> Fixture {
    // A UTM-sized offset: the node transform carries it in f64, the vertices stay small.
    fixture_at(name, Vector3::new(500_000.0, 4_000_000.0, 30.0))
}

fn fixture_at(name: &str, offset: Vector3<f64>) -> Fixture {
    let dir = common::scratch(name);
    let (town, faces) = town_files(&dir, offset);
    let lo = LoadOptions { strict_textures: true, ..LoadOptions::default() };
    let m_obj = load(&dir.join("town.obj"), &lo).unwrap();
    let map_obj = Map::from_mesh(m_obj.clone(), &MapOptions::default()).unwrap();
    let specs = queries::plan(&town, &map_obj, 6, 3).unwrap();
    Fixture { dir, offset, faces, lo, m_obj, map_obj, specs }
}

/// Runs `tools/<tool> SRC DST ARGS…` with the reference Python; what it prints.
fn run_tool(tool: &str, src: &std::path::Path, dst: &std::path::Path, args: &[&str]) -> String {
    let py = std::process::Command::new(common::python())
        .arg(common::root().join("tools").join(tool))
        .args([src.as_os_str(), dst.as_os_str()])
        .args(args)
        .output()
        .unwrap();
    assert!(py.status.success(), "{tool}: {}", String::from_utf8_lossy(&py.stderr));
    String::from_utf8_lossy(&py.stdout).trim().to_string()
}

#[test]
fn a_gltf_written_by_trimesh_renders_as_the_obj_it_came_from() {
    let Fixture { dir, offset, faces, lo, m_obj, map_obj, specs } = fixture("gltf_ref");
    assert!(specs.len() >= 4, "{} query poses", specs.len());
    for path in [dir.join("town.glb"), dir.join("town.gltf")] {
        let m = load(&path, &lo).unwrap();
        assert_eq!(m.num_triangles(), m_obj.num_triangles(), "{}", path.display());
        assert_eq!(faces, m_obj.num_triangles());
        assert_eq!(m.textures.len(), m_obj.textures.len(), "{}", path.display());
        assert!(m.origin.amax() > 1e5, "a far map keeps an f64 origin: {}", m.origin);
        let (a, b) = (m_obj.bounds().unwrap(), m.bounds().unwrap());
        assert!((a.0 + offset - b.0).amax() < 1e-3 && (a.1 + offset - b.1).amax() < 1e-3, "bounds {a:?} + offset vs {b:?}");
        let d = compare(&map_obj, m, &specs, offset);
        println!("{}: depth max diff {:.2e} m, hit mismatches {:.5}, mean colour diff {:.3}", path.display(), d.depth_max, d.hit_mismatch, d.colour);
        // f32 vertices about two different origins: sub-millimetre, a few edge pixels flip.
        assert!(d.depth_max < 2e-3, "{}: depth differs by {} m", path.display(), d.depth_max);
        assert!(d.hit_mismatch < 1e-3, "{}: {} of the pixels hit in one only", path.display(), d.hit_mismatch);
        // A flipped v or a texture mixed up would be tens of grey levels off.
        assert!(d.colour < 1.0, "{}: mean colour difference {}", path.display(), d.colour);
    }
}

#[test]
fn a_draco_compressed_glb_from_google_draco_renders_as_the_obj_it_came_from() {
    let Fixture { dir, offset, faces, lo, m_obj, map_obj, specs } = fixture("gltf_draco");
    let extent = {
        let (lo, hi) = m_obj.bounds().unwrap();
        (hi - lo).amax()
    };
    // 16-bit positions with float texture coordinates (the geometry's error alone), then a
    // Cesium-like 14 / 12 bits.
    for (bits, uv_bits) in [(16, 0), (14, 12)] {
        let out = dir.join(format!("town_draco{bits}.glb"));
        let variants = dir.join(format!("bad{bits}"));
        std::fs::create_dir_all(&variants).unwrap();
        let (b, ub) = (bits.to_string(), uv_bits.to_string());
        let args = ["--position-bits", &b, "--uv-bits", &ub, "--bad-variants", variants.to_str().unwrap()];
        let printed = run_tool("draco_glb.py", &dir.join("town.glb"), &out, &args);
        let draco_faces: usize = printed.split_whitespace().next().unwrap().parse().unwrap();
        assert_eq!(draco_faces, faces, "{printed}");

        let m = load(&out, &lo).unwrap();
        assert_eq!(m.num_triangles(), m_obj.num_triangles());
        assert_eq!(m.textures.len(), m_obj.textures.len());
        // Quantisation: half a step of the largest primitive's range per coordinate.
        let step = extent / ((1u64 << bits) - 1) as f64;
        let (a, b) = (m_obj.bounds().unwrap(), m.bounds().unwrap());
        assert!((a.0 + offset - b.0).amax() < step && (a.1 + offset - b.1).amax() < step, "bounds {a:?} + offset vs {b:?}, step {step}");
        let d = compare(&map_obj, m, &specs, offset);
        println!(
            "{bits}/{uv_bits} bits ({printed}): step {step:.2e} m, depth max diff {:.2e} m, p99 {:.2e} m, hit mismatches {:.5}, mean colour diff {:.3}",
            d.depth_max,
            d.depth_p99,
            d.hit_mismatch,
            d.colour
        );
        assert!(d.depth_p99 < 2.0 * step, "depth p99 {} m against step {step} m", d.depth_p99);
        assert!(d.hit_mismatch < 2e-3, "{} of the pixels hit in one only", d.hit_mismatch);
        assert!(d.colour < if uv_bits == 0 { 1.0 } else { 3.0 }, "mean colour difference {}", d.colour);

        // Malformed streams: refused by name, not a panic, not a half-loaded map.
        for (name, what) in [("cut.glb", "KHR_draco_mesh_compression"), ("badid.glb", "unique id 99")] {
            match load(&variants.join(name), &lo) {
                Err(renderloc::Error::Parse { msg, .. }) => assert!(msg.contains(what), "{name}: {msg}"),
                other => panic!("{name}: expected a parse error naming {what:?}, got {:?}", other.map(|m| m.num_triangles())),
            }
        }
        // Noise over the stream's second half: Draco has no checksum, so the entropy-coded
        // values may decode to other (finite, in-range) values; what must hold is no panic and
        // either a named error or a whole mesh.
        match load(&variants.join("noise.glb"), &lo) {
            Err(renderloc::Error::Parse { msg, .. }) => assert!(msg.contains("KHR_draco_mesh_compression"), "noise.glb: {msg}"),
            Ok(m) => assert!(m.num_triangles() > 0 && m.positions.iter().all(|p| p.iter().all(|v| v.is_finite()))),
            Err(e) => panic!("noise.glb: {e}"),
        }
        // The map's triangle cap holds inside the decoder.
        let small = LoadOptions { max_triangles: 100, ..lo.clone() };
        assert!(matches!(load(&out, &small), Err(renderloc::Error::ResourceLimit(_))));
    }
}

#[test]
fn a_glb_with_webp_textures_from_libwebp_renders_as_the_obj_it_came_from() {
    let Fixture { dir, offset, lo, m_obj, map_obj, specs, .. } = fixture("gltf_webp");
    // Lossless: the texels must come back exactly. Lossy at quality 90: within a few grey levels.
    // With the PNG fallback kept, the WebP is still the source used.
    for (name, args, max_colour) in [
        ("lossless", &["--lossless"][..], 0.05),
        ("q90", &["--quality", "90"][..], 4.0),
        ("q90_fallback", &["--quality", "90", "--keep-fallback"][..], 4.0),
    ] {
        let out = dir.join(format!("town_webp_{name}.glb"));
        let printed = run_tool("webp_glb.py", &dir.join("town.glb"), &out, args);
        let m = load(&out, &lo).unwrap();
        assert_eq!(m.num_triangles(), m_obj.num_triangles());
        assert_eq!(m.textures.len(), m_obj.textures.len(), "{name}");
        assert_eq!(m.stats.missing_textures.len(), 0, "{name}: {:?}", m.stats.missing_textures);
        let d = compare(&map_obj, m, &specs, offset);
        println!("webp {name} (images, bytes before, after: {printed}): depth max diff {:.2e} m, hit mismatches {:.5}, mean colour diff {:.3}", d.depth_max, d.hit_mismatch, d.colour);
        assert!(d.depth_max < 2e-3 && d.hit_mismatch < 1e-3, "{name}: the geometry is the GLB's");
        assert!(d.colour < max_colour, "{name}: mean colour difference {}", d.colour);
        if name == "q90_fallback" {
            // The fallback PNG would give 0.000: a lossy difference shows the WebP was read.
            assert!(d.colour > 0.01, "{name}: the WebP source, not the fallback, is used ({})", d.colour);
        }
    }
}

#[test]
fn a_glb_compressed_by_meshoptimizer_decodes_to_the_same_mesh() {
    // (First differences only: the arrays are thousands long.)
    fn same<T: PartialEq + std::fmt::Debug>(what: &str, a: &[T], b: &[T]) {
        let first = a.iter().zip(b).position(|(x, y)| x != y);
        assert!(a.len() == b.len() && first.is_none(), "{what}: {} vs {} long, first difference at {first:?}: {:?} vs {:?}", a.len(), b.len(), first.map(|i| &a[i]), first.map(|i| &b[i]));
    }
    // The index codec may rotate a triangle's corners (the winding stays): each triangle's
    // (vertex, texture coordinate) corners from its smallest vertex index.
    fn canon(m: &Mesh) -> Vec<[(u32, u32); 3]> {
        (0..m.triangles.len())
            .map(|i| {
                let (t, u) = (m.triangles[i], m.tri_texcoords.get(i).copied().unwrap_or([0; 3]));
                let k = (0..3).min_by_key(|&k| t[k]).unwrap_or(0);
                [0, 1, 2].map(|j| (t[(k + j) % 3], u[(k + j) % 3]))
            })
            .collect()
    }
    let Fixture { dir, offset, lo, m_obj, map_obj, specs, .. } = fixture("gltf_meshopt");
    let m_glb = load(&dir.join("town.glb"), &lo).unwrap();
    let variants = dir.join("bad_meshopt");
    std::fs::create_dir_all(&variants).unwrap();
    // Index codec version 1 (the encoder's default) and 0 (older files).
    for version in ["1", "0"] {
        let out = dir.join(format!("town_meshopt{version}.glb"));
        let args = ["--index-version", version, "--bad-variants", variants.to_str().unwrap()];
        let printed = run_tool("meshopt_glb.py", &dir.join("town.glb"), &out, &args);
        println!("meshopt, index codec {version} (primitives, geometry bytes before, after: {printed})");
        // The codecs are lossless: the same vertices, triangles and texture coordinates as the GLB.
        let m = load(&out, &lo).unwrap();
        same("positions", &m.positions, &m_glb.positions);
        same("triangles", &canon(&m), &canon(&m_glb));
        same("texcoords", &m.texcoords, &m_glb.texcoords);
        same("tri_material", &m.tri_material, &m_glb.tri_material);
        assert_eq!(m.tri_texcoords.len(), m_glb.tri_texcoords.len());
        assert_eq!(m.origin, m_glb.origin);
        assert_eq!(m.textures.len(), m_obj.textures.len());
        let d = compare(&map_obj, m, &specs, offset);
        assert!(d.depth_max < 2e-3 && d.hit_mismatch < 1e-3 && d.colour < 1.0, "depth {} hits {} colour {}", d.depth_max, d.hit_mismatch, d.colour);
    }
    // Malformed: refused by name, the claim before allocating; what is not read here, by name.
    for (name, what) in [("cut.glb", "EXT_meshopt_compression"), ("claim.glb", "cannot come from")] {
        match load(&variants.join(name), &lo) {
            Err(renderloc::Error::Parse { msg, .. }) => assert!(msg.contains(what), "{name}: {msg}"),
            other => panic!("{name}: expected a parse error naming {what:?}, got {:?}", other.map(|m| m.num_triangles())),
        }
    }
    for (name, what) in [("filter.glb", "OCTAHEDRAL"), ("indices.glb", "INDICES")] {
        match load(&variants.join(name), &lo) {
            Err(renderloc::Error::Unsupported(msg)) => assert!(msg.contains(what), "{name}: {msg}"),
            other => panic!("{name}: expected unsupported naming {what:?}, got {:?}", other.map(|m| m.num_triangles())),
        }
    }
}

#[test]
fn instanced_tiles_and_gpu_instances_render_as_the_town_they_copy() {
    // No offset: the copies turn about the town, whose coordinates f32 instance data must hold.
    let Fixture { dir, faces, lo, map_obj, specs, .. } = fixture_at("gltf_instances", Vector3::zeros());
    let out = dir.join("inst");
    let printed = run_tool("instanced_glb.py", &dir.join("town.glb"), &out, &[]);
    let placements: serde_json::Value = serde_json::from_str(&printed).unwrap();
    let req = RenderRequest { color: true, depth: true, ..RenderRequest::default() };
    let cases = [("tiles", out.join("tiles"), out.join("flat_tiles.glb")), ("gpu", out.join("gpu.glb"), out.join("flat_gpu.glb"))];
    for (case, path, flat_path) in cases {
        let ps: Vec<Matrix4<f64>> = placements[case]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| {
                let rows: Vec<f64> = m.as_array().unwrap().iter().flat_map(|r| r.as_array().unwrap().iter().map(|v| v.as_f64().unwrap())).collect();
                Matrix4::from_row_slice(&rows)
            })
            .collect();
        let m = load(&path, &lo).unwrap();
        let flat = load(&flat_path, &lo).unwrap();
        assert_eq!(m.num_triangles(), faces * ps.len(), "{case}");
        assert_eq!(flat.num_triangles(), m.num_triangles(), "{case}");
        let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
        let flat = Map::from_mesh(flat, &MapOptions::default()).unwrap();
        for (k, p) in ps.iter().enumerate() {
            // Against the OBJ, with the camera moved with the copy.
            let d = compare_placed(&map_obj, &map, &specs, p);
            println!("{case} instance {k}: depth p99 {:.2e} max {:.2e} m, hit mismatches {:.5}, mean colour diff {:.3}", d.depth_p99, d.depth_max, d.hit_mismatch, d.colour);
            // f32 positions kilometres from the map's origin and an oct-encoded frame: millimetres.
            assert!(d.depth_p99 < 3e-3, "{case} {k}: depth p99 {}", d.depth_p99);
            assert!(d.hit_mismatch < 1e-3, "{case} {k}: hit mismatches {}", d.hit_mismatch);
            assert!(d.colour < 0.5, "{case} {k}: mean colour difference {}", d.colour);
            // Against the flattened reference, at the same camera: the same triangles.
            for q in &specs {
                let (pose, _) = moved(&q.pose, p);
                let (a, b) = (map.render(&q.camera, &pose, &req).unwrap(), flat.render(&q.camera, &pose, &req).unwrap());
                let both: Vec<f64> = a.depth.iter().zip(&b.depth).filter(|(x, y)| x.is_finite() && y.is_finite()).map(|(x, y)| (x - y).abs() as f64).collect();
                let one = a.depth.iter().zip(&b.depth).filter(|(x, y)| x.is_finite() != y.is_finite()).count();
                assert!(both.iter().all(|&e| e < 1e-3), "{case} {k}: depth differs from the flattened copy by {:?}", both.iter().copied().fold(0.0, f64::max));
                assert!(one * 1000 < a.depth.len(), "{case} {k}: {one} pixels hit in one only");
            }
        }
    }
}
