//! glTF maps against an independent writer: the synthetic town written as OBJ by us is converted
//! to `.glb` and to a `.gltf` with `data:` URIs by trimesh (PyPI), with the +Z-up → +Y-up turn a
//! glTF exporter makes and a georeferenced offset in the node transform; loaded by renderloc, it
//! must render as the OBJ does at the town's query poses.

mod common;

use nalgebra::Vector3;
use renderloc::mesh::{load, LoadOptions, ObjWriteOptions, TextureFormat};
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

#[test]
fn a_gltf_written_by_trimesh_renders_as_the_obj_it_came_from() {
    let dir = common::scratch("gltf_ref");
    let town = generate_town(3, TownSize::Tiny).unwrap();
    // PNG textures: the converter keeps them lossless, so colours are comparable pixel for pixel.
    let opts = ObjWriteOptions { texture_format: TextureFormat::Png, ..ObjWriteOptions::default() };
    renderloc::mesh::write_obj(&town.detail, &dir, "town", &opts).unwrap();
    let obj = dir.join("town.obj");
    let (glb, gltf) = (dir.join("town.glb"), dir.join("town.gltf"));
    // A UTM-sized offset: the node transform carries it in f64, the vertices stay small.
    let offset = Vector3::new(500_000.0, 4_000_000.0, 30.0);
    let off: Vec<String> = offset.iter().map(|v| v.to_string()).collect();
    let faces: usize = common::run_python(
        CONVERT,
        &[obj.to_str().unwrap(), glb.to_str().unwrap(), gltf.to_str().unwrap(), &off[0], &off[1], &off[2]],
    )
    .trim()
    .parse()
    .unwrap();

    let lo = LoadOptions { strict_textures: true, ..LoadOptions::default() };
    let m_obj = load(&obj, &lo).unwrap();
    let map_obj = Map::from_mesh(m_obj.clone(), &MapOptions::default()).unwrap();
    let specs = queries::plan(&town, &map_obj, 6, 3).unwrap();
    assert!(specs.len() >= 4, "{} query poses", specs.len());
    for path in [&glb, &gltf] {
        let m = load(path, &lo).unwrap();
        assert_eq!(m.num_triangles(), m_obj.num_triangles(), "{}", path.display());
        assert_eq!(faces, m_obj.num_triangles());
        assert_eq!(m.textures.len(), m_obj.textures.len(), "{}", path.display());
        assert!(m.origin.amax() > 1e5, "a far map keeps an f64 origin: {}", m.origin);
        let (a, b) = (m_obj.bounds().unwrap(), m.bounds().unwrap());
        assert!((a.0 + offset - b.0).amax() < 1e-3 && (a.1 + offset - b.1).amax() < 1e-3, "bounds {a:?} + offset vs {b:?}");
        let map = Map::from_mesh(m, &MapOptions::default()).unwrap();
        let req = RenderRequest { color: true, depth: true, ..RenderRequest::default() };
        let (mut colour_diff, mut px, mut depth_max, mut hit_mismatch) = (0u64, 0u64, 0f64, 0usize);
        for q in &specs {
            let ra = map_obj.render(&q.camera, &q.pose, &req).unwrap();
            // The same camera, its centre moved by the offset.
            let pose = Pose::new(q.pose.q, q.pose.t - q.pose.rotation() * offset);
            let rb = map.render(&q.camera, &pose, &req).unwrap();
            for (da, db) in ra.depth.iter().zip(&rb.depth) {
                match (da.is_finite(), db.is_finite()) {
                    (true, true) => depth_max = depth_max.max((da - db).abs() as f64),
                    (false, false) => {}
                    _ => hit_mismatch += 1,
                }
            }
            colour_diff += ra.color.iter().zip(&rb.color).map(|(a, b)| a.abs_diff(*b) as u64).sum::<u64>();
            px += ra.color.len() as u64;
        }
        let mean = colour_diff as f64 / px as f64;
        let pixels = px / 3;
        println!("{}: depth max diff {depth_max:.2e} m, hit mismatches {hit_mismatch} of {pixels}, mean colour diff {mean:.3}", path.display());
        // f32 vertices about two different origins: sub-millimetre, a few edge pixels flip.
        assert!(depth_max < 2e-3, "{}: depth differs by {depth_max} m", path.display());
        assert!((hit_mismatch as u64) * 1000 < pixels, "{}: {hit_mismatch} pixels hit in one only", path.display());
        // A flipped v or a texture mixed up would be tens of grey levels off.
        assert!(mean < 1.0, "{}: mean colour difference {mean}", path.display());
    }
}
