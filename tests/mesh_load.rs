//! End-to-end tests of map loading and writing: writer → loader round trips (OBJ + MTL +
//! textures, ASCII / binary PLY), tiled folders, georeferenced offsets, the real fountain mesh and
//! every bad-input case.

mod common;

use std::path::Path;

use nalgebra::Vector3;
use renderloc::mesh::{
    self, Georef, LoadOptions, Material, Mesh, ObjWriteOptions, TextureFormat, TextureImage,
};
use renderloc::Error;

/// Deterministic pseudo-random numbers (SplitMix64).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    fn f(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn texture(name: &str, w: u32, h: u32, seed: u64) -> TextureImage {
    // Smooth, distinct per seed: JPEG keeps it within a few levels, so slots can be told apart.
    let mut rgb = Vec::with_capacity((w * h * 3) as usize);
    for y in 0..h {
        for x in 0..w {
            rgb.extend_from_slice(&[
                (x * 255 / w) as u8,
                (y * 255 / h) as u8,
                (seed * 37 % 256) as u8,
            ]);
        }
    }
    TextureImage {
        name: name.into(),
        width: w,
        height: h,
        rgb,
    }
}

/// An `n`×`n` height-field grid (2 n² triangles) of `size_m` metres with per-vertex UVs; the left
/// half uses material 0, the right half material 1, each with its own texture.
fn grid(n: usize, size_m: f64, seed: u64) -> Mesh {
    let mut r = Rng(seed);
    let mut m = Mesh::default();
    for j in 0..=n {
        for i in 0..=n {
            let x = i as f64 / n as f64 * size_m + 0.1 * r.f();
            let y = j as f64 / n as f64 * size_m + 0.1 * r.f();
            let z = 3.0 * (x * 0.05).sin() + 0.5 * r.f();
            m.positions.push([x as f32, y as f32, z as f32]);
            m.texcoords.push([i as f32 / n as f32, j as f32 / n as f32]);
            m.colors.push([
                (r.next() & 0xff) as u8,
                (r.next() & 0xff) as u8,
                (r.next() & 0xff) as u8,
            ]);
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    for j in 0..n {
        for i in 0..n {
            let mat = u16::from(i >= n / 2);
            for t in [
                [id(i, j), id(i + 1, j), id(i + 1, j + 1)],
                [id(i, j), id(i + 1, j + 1), id(i, j + 1)],
            ] {
                m.triangles.push(t);
                m.tri_texcoords.push(t);
                m.tri_material.push(mat);
            }
        }
    }
    m.textures = vec![texture("a", 16, 8, seed + 1), texture("b", 8, 12, seed + 2)];
    m.materials = vec![
        Material {
            name: "left".into(),
            diffuse: [200, 10, 10],
            texture: Some(0),
        },
        Material {
            name: "right".into(),
            diffuse: [10, 200, 10],
            texture: Some(1),
        },
    ];
    m
}

fn world(m: &Mesh, i: usize) -> Vector3<f64> {
    m.world_vertex(i)
}

fn max_world_diff(a: &Mesh, b: &Mesh, shift: Vector3<f64>) -> f64 {
    assert_eq!(a.positions.len(), b.positions.len());
    (0..a.positions.len())
        .map(|i| (world(a, i) - world(b, i) - shift).amax())
        .fold(0.0, f64::max)
}

#[test]
fn obj_round_trip_two_materials_png_and_jpeg() {
    let src = grid(10, 20.0, 1);
    for (fmt, tol) in [(TextureFormat::Png, 0i32), (TextureFormat::Jpeg, 8)] {
        let d = common::scratch(&format!("obj-rt-{fmt:?}"));
        let opts = ObjWriteOptions {
            texture_format: fmt,
            jpeg_quality: 95,
            ..Default::default()
        };
        mesh::write_obj(&src, &d, "scene", &opts).unwrap();
        let m = mesh::load(&d.join("scene.obj"), &LoadOptions::default()).unwrap();
        assert_eq!(m.positions, src.positions, "positions round-trip exactly");
        assert_eq!(m.triangles, src.triangles);
        assert_eq!(m.texcoords, src.texcoords);
        assert_eq!(m.tri_texcoords, src.tri_texcoords);
        assert_eq!(m.tri_material, src.tri_material);
        assert_eq!(m.colors.len(), src.colors.len());
        for (a, b) in m.colors.iter().zip(&src.colors) {
            assert_eq!(a, b, "vertex colours through 0..1 floats");
        }
        assert_eq!(m.materials.len(), 2);
        assert_eq!(m.materials[0].name, "left");
        assert_eq!(m.materials[1].diffuse, [10, 200, 10]);
        assert_eq!(m.textures.len(), 2);
        for k in 0..2 {
            let t = &m.textures[m.materials[k].texture.unwrap()];
            let s = &src.textures[k];
            assert_eq!((t.width, t.height), (s.width, s.height));
            if tol == 0 {
                assert_eq!(t.rgb, s.rgb, "PNG is lossless");
            } else {
                let mean: f64 = t
                    .rgb
                    .iter()
                    .zip(&s.rgb)
                    .map(|(&a, &b)| (a as f64 - b as f64).abs())
                    .sum::<f64>()
                    / t.rgb.len() as f64;
                assert!(mean < tol as f64, "JPEG mean abs diff {mean}");
            }
        }
        assert!(m.stats.missing_textures.is_empty());
        assert_eq!(m.stats.files, 1);
        assert_eq!(m.origin, Vector3::zeros());
        assert!(
            m.georef.is_none(),
            "no metadata.xml for an un-georeferenced mesh at the origin"
        );
    }
}

#[test]
fn ply_round_trip_ascii_and_binary_with_colours_and_uv() {
    let src = grid(7, 5.0, 2);
    // One material so the per-vertex UV + TextureFile path applies.
    let mut one = src.clone();
    one.tri_material.clear();
    one.materials.truncate(1);
    one.textures.truncate(1);
    for binary in [false, true] {
        let d = common::scratch(&format!("ply-rt-{binary}"));
        let p = d.join("m.ply");
        mesh::write_ply(&one, &p, binary).unwrap();
        let m = mesh::load(&p, &LoadOptions::default()).unwrap();
        assert_eq!(m.positions, one.positions);
        assert_eq!(m.triangles, one.triangles);
        assert_eq!(m.colors, one.colors);
        assert_eq!(m.texcoords, one.texcoords);
        assert_eq!(m.tri_texcoords, one.triangles);
        assert_eq!(m.textures.len(), 1);
        assert_eq!(m.textures[0].rgb, one.textures[0].rgb);
        assert_eq!(m.materials[0].texture, Some(0));
    }
    // Colours only, no UVs.
    let mut plain = src.clone();
    plain.texcoords.clear();
    plain.tri_texcoords.clear();
    plain.tri_material.clear();
    plain.materials.clear();
    plain.textures.clear();
    let d = common::scratch("ply-rt-plain");
    mesh::write_ply(&plain, &d.join("p.ply"), true).unwrap();
    let m = mesh::load(&d.join("p.ply"), &LoadOptions::default()).unwrap();
    assert_eq!(m.colors, plain.colors);
    assert!(m.tri_texcoords.is_empty() && m.textures.is_empty());
}

/// PLY variants the writer does not produce: big-endian, float colours, uint indices named
/// `vertex_index`, u/v names, quads, an extra element, MeshLab wedge texcoords.
#[test]
fn ply_variants() {
    let d = common::scratch("ply-variants");
    // Big-endian, float colours, uint vertex_index, a quad, an extra "edge" element.
    let mut b = Vec::new();
    b.extend_from_slice(
        b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\n\
property float red\nproperty float green\nproperty float blue\nproperty float u\nproperty float v\n\
element face 1\nproperty list uchar uint vertex_index\nelement edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n",
    );
    let vs = [
        [0.0, 0.0, 1.0],
        [1.0, 0.0, 1.0],
        [1.0, 1.0, 1.0],
        [0.0, 1.0, 1.0],
    ];
    for (i, v) in vs.iter().enumerate() {
        for c in v {
            b.extend_from_slice(&(*c as f64).to_be_bytes());
        }
        for c in [1.0f32, 0.5, 0.0] {
            b.extend_from_slice(&c.to_be_bytes());
        }
        b.extend_from_slice(&(i as f32 * 0.25).to_be_bytes());
        b.extend_from_slice(&0.5f32.to_be_bytes());
    }
    b.push(4);
    for i in 0..4u32 {
        b.extend_from_slice(&i.to_be_bytes());
    }
    b.extend_from_slice(&0i32.to_be_bytes());
    b.extend_from_slice(&1i32.to_be_bytes());
    std::fs::write(d.join("be.ply"), &b).unwrap();
    let m = mesh::load(&d.join("be.ply"), &LoadOptions::default()).unwrap();
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(m.colors[2], [255, 128, 0]);
    assert_eq!(m.texcoords[3], [0.75, 0.5]);
    assert_eq!(m.positions[2], [1.0, 1.0, 1.0]);

    // ASCII with MeshLab wedge texcoords + texnumber and two TextureFiles.
    for (i, n) in ["t0.png", "t1.png"].iter().enumerate() {
        image::RgbImage::from_pixel(2, 2, image::Rgb([i as u8 * 100, 0, 0]))
            .save(d.join(n))
            .unwrap();
    }
    let a = "ply\nformat ascii 1.0\ncomment TextureFile t0.png\ncomment TextureFile t1.png\nelement vertex 4\n\
property float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\n\
property list uchar float texcoord\nproperty int texnumber\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n\
3 0 1 2 6 0 0 1 0 1 1 0\n3 0 2 3 6 0 0 1 1 0 1 1\n";
    std::fs::write(d.join("wedge.ply"), a).unwrap();
    let m = mesh::load(&d.join("wedge.ply"), &LoadOptions::default()).unwrap();
    assert_eq!(m.triangles.len(), 2);
    assert_eq!(m.texcoords.len(), 6);
    assert_eq!(m.tri_texcoords, vec![[0, 1, 2], [3, 4, 5]]);
    assert_eq!(m.tri_material, vec![0, 1]);
    assert_eq!(m.textures.len(), 2);
    assert_eq!(m.textures[m.materials[1].texture.unwrap()].rgb[0], 100);
}

/// OBJ features: polygons, negative indices, `v//vn`, vertex colours, usemtl switching with a
/// material undefined in the MTL, texture in a subfolder relative to the MTL.
#[test]
fn obj_features() {
    let d = common::scratch("obj-features");
    std::fs::create_dir_all(d.join("mat/tex")).unwrap();
    image::RgbImage::from_fn(4, 2, |x, y| image::Rgb([x as u8 * 50, y as u8 * 100, 7]))
        .save(d.join("mat/tex/a.jpg"))
        .unwrap();
    std::fs::write(
        d.join("mat/m.mtl"),
        "newmtl A\nKd 1 1 1\nmap_Kd -s 1 1 1 tex/a.jpg\nnewmtl B\nKd 0 0 1\n",
    )
    .unwrap();
    let obj = "mtllib mat/m.mtl\no thing\nv 0 0 0 1 0 0\nv 1 0 0 0 1 0\nv 1 1 0 0 0 1\nv 0 1 0 1 1 1\nvn 0 0 1\n\
vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nusemtl A\nf 1/1 2/2 3/3 4/4\nusemtl B\nf -4//1 -2//1 -1//1\nusemtl C\nf 1 2 4\n";
    std::fs::write(d.join("a.obj"), obj).unwrap();
    let m = mesh::load(&d.join("a.obj"), &LoadOptions::default()).unwrap();
    assert_eq!(
        m.triangles,
        vec![[0, 1, 2], [0, 2, 3], [0, 2, 3], [0, 1, 3]]
    );
    assert_eq!(
        m.colors,
        vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]]
    );
    assert_eq!(m.tri_texcoords.len(), 4);
    assert_eq!(&m.tri_texcoords[..2], &[[0, 1, 2], [0, 2, 3]]);
    let dummy = m.tri_texcoords[2][0] as usize;
    assert_eq!(
        m.texcoords[dummy],
        [0.0, 0.0],
        "untextured faces share a (0,0) texcoord"
    );
    let names: Vec<&str> = m
        .tri_material
        .iter()
        .map(|&k| m.materials[k as usize].name.as_str())
        .collect();
    assert_eq!(names, ["A", "A", "B", "C"]);
    assert_eq!(m.materials[m.tri_material[2] as usize].diffuse, [0, 0, 255]);
    let t = &m.textures[m.materials[m.tri_material[0] as usize].texture.unwrap()];
    assert_eq!((t.width, t.height), (4, 2));
}

/// Writes `tiles` tiles of a 2×2-tiled scene ContextCapture style, with metadata.xml at the root.
fn write_tiles(root: &Path, srs_origin: [f64; 3]) -> Vec<Mesh> {
    let mut tiles = Vec::new();
    for k in 0..4 {
        let mut t = grid(6, 10.0, 10 + k as u64);
        let (dx, dy) = ((k % 2) as f32 * 10.0, (k / 2) as f32 * 10.0);
        for p in &mut t.positions {
            p[0] += dx;
            p[1] += dy;
        }
        let name = format!("Tile_+{:03}_+{:03}", k / 2, k % 2);
        let dir = root.join("Data").join(&name);
        mesh::write_obj(
            &t,
            &dir,
            &name,
            &ObjWriteOptions {
                texture_format: TextureFormat::Jpeg,
                ..Default::default()
            },
        )
        .unwrap();
        tiles.push(t);
    }
    mesh::write_metadata_xml(
        &root.join("metadata.xml"),
        &Georef {
            srs: "EPSG:32650".into(),
            srs_origin,
        },
    )
    .unwrap();
    tiles
}

#[test]
fn tiled_folder_loads_as_one_map() {
    let root = common::scratch("tiles");
    let s = [500000.0, 3400000.0, 50.0];
    let tiles = write_tiles(&root, s);
    for path in [root.clone(), root.join("Data")] {
        let m = mesh::load(&path, &LoadOptions::default()).unwrap();
        assert_eq!(m.stats.files, 4);
        assert_eq!(
            m.positions.len(),
            tiles.iter().map(|t| t.positions.len()).sum::<usize>()
        );
        assert_eq!(
            m.triangles.len(),
            tiles.iter().map(|t| t.triangles.len()).sum::<usize>()
        );
        assert_eq!(m.materials.len(), 8);
        assert_eq!(m.textures.len(), 8);
        assert_eq!(m.georef.as_ref().unwrap().srs, "EPSG:32650");
        assert_eq!(m.georef.as_ref().unwrap().srs_origin, s);
        // World = file + SRSOrigin, tile by tile in sorted order.
        let mut off = 0;
        let mut worst: f64 = 0.0;
        for t in &tiles {
            for (i, p) in t.positions.iter().enumerate() {
                let w = m.world_vertex(off + i);
                let e = Vector3::new(p[0] as f64 + s[0], p[1] as f64 + s[1], p[2] as f64 + s[2]);
                worst = worst.max((w - e).amax());
            }
            off += t.positions.len();
        }
        assert!(worst <= 1e-3, "tiled world vertices off by {worst} m");
        assert!(
            m.origin.x > 499_999.0 && m.origin.y > 3_399_999.0,
            "origin near the map: {:?}",
            m.origin
        );
        let (lo, hi) = m.bounds().unwrap();
        assert!((hi - lo).amax() < 30.0);
        // Material/texture of a tile-2 triangle is tile 2's own.
        let t2 = tiles[0].triangles.len() + tiles[1].triangles.len();
        assert_eq!(m.tri_material[t2] as usize, 4);
    }
    // A folder with a single PLY (no OBJ) loads that PLY.
    let single = root.join("single");
    std::fs::create_dir_all(single.join("sub")).unwrap();
    mesh::write_ply(&tiles[0], &single.join("sub/only.ply"), true).unwrap();
    let m = mesh::load(&single, &LoadOptions::default()).unwrap();
    assert_eq!(
        (m.stats.files, m.triangles.len()),
        (1, tiles[0].triangles.len())
    );
    assert!(m.georef.is_none());
    // Mixed tiles: an untextured PLY, then one with per-vertex UVs; the first gets the shared
    // (0, 0) texcoord, the second keeps its own.
    let mixed = root.join("mixed");
    std::fs::create_dir_all(&mixed).unwrap();
    let mut plain = tiles[1].clone();
    plain.texcoords.clear();
    plain.tri_texcoords.clear();
    mesh::write_ply(&plain, &mixed.join("a.ply"), false).unwrap();
    mesh::write_ply(&tiles[0], &mixed.join("b.ply"), true).unwrap();
    let m = mesh::load(&mixed, &LoadOptions::default()).unwrap();
    let na = plain.triangles.len();
    assert_eq!(m.tri_texcoords.len(), m.triangles.len());
    assert!(m.tri_texcoords[..na]
        .iter()
        .all(|t| m.texcoords[t[0] as usize] == [0.0, 0.0]));
    for (k, t) in m.tri_texcoords[na..].iter().enumerate() {
        let src = tiles[0].tri_texcoords[k];
        for c in 0..3 {
            assert_eq!(
                m.texcoords[t[c] as usize],
                tiles[0].texcoords[src[c] as usize]
            );
        }
    }
    // A single tile file finds the metadata.xml at the export root.
    let one = mesh::load(
        &root.join("Data/Tile_+001_+001/Tile_+001_+001.obj"),
        &LoadOptions::default(),
    )
    .unwrap();
    assert_eq!(one.georef.as_ref().unwrap().srs_origin, s);
}

/// The same scene, at the origin and offset by (500 000, 3 400 000, 50) in three encodings
/// (relative + metadata.xml, full f64 OBJ coordinates, PLY doubles): world vertices agree to 1 mm.
#[test]
fn georeferenced_offset_matches_unoffset_scene() {
    let s = Vector3::new(500000.0, 3400000.0, 50.0);
    let base = grid(20, 300.0, 3);
    let d = common::scratch("georef");
    mesh::write_obj(
        &base,
        &d.join("plain"),
        "scene",
        &ObjWriteOptions::default(),
    )
    .unwrap();
    let plain = mesh::load(&d.join("plain/scene.obj"), &LoadOptions::default()).unwrap();
    assert_eq!(plain.origin, Vector3::zeros());

    let mut off = base.clone();
    off.origin = s;
    off.georef = Some(Georef {
        srs: "EPSG:32650".into(),
        srs_origin: [s.x, s.y, s.z],
    });
    mesh::write_obj(&off, &d.join("rel"), "scene", &ObjWriteOptions::default()).unwrap();
    assert!(d.join("rel/metadata.xml").is_file());
    mesh::write_obj(
        &off,
        &d.join("abs"),
        "scene",
        &ObjWriteOptions {
            world_coords: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(!d.join("abs/metadata.xml").exists());
    mesh::write_ply(&off, &d.join("abs.ply"), true).unwrap();
    for p in ["rel/scene.obj", "abs/scene.obj", "abs.ply"] {
        let m = mesh::load(&d.join(p), &LoadOptions::default()).unwrap();
        let diff = max_world_diff(&m, &plain, s);
        assert!(diff <= 1e-3, "{p}: world vertices differ by {diff} m");
        assert!(
            m.origin.amax() > 1e5,
            "{p}: origin {:?} must absorb the offset",
            m.origin
        );
        let (lo, hi) = m.bounds().unwrap();
        let c = (lo + hi) / 2.0 - m.origin;
        assert!(
            c.amax() <= 1.0,
            "{p}: origin is the rounded bbox centre (centre offset {c:?})"
        );
        // Surface heights in the CRS agree.
        assert!((hi.z - s.z - plain.bounds().unwrap().1.z).abs() <= 1e-3);
    }
    let rel = mesh::load(&d.join("rel/scene.obj"), &LoadOptions::default()).unwrap();
    assert_eq!(rel.georef.unwrap().srs, "EPSG:32650");
}

#[test]
fn fountain_mesh_loads() {
    let p = common::shared().join("data/fountain/mesh.ply");
    let t0 = std::time::Instant::now();
    let m = mesh::load(&p, &LoadOptions::default()).unwrap();
    let dt = t0.elapsed();
    assert_eq!(m.positions.len(), 278880);
    assert_eq!(
        m.triangles.len() + m.stats.degenerate_triangles_skipped,
        557035
    );
    assert_eq!(m.colors.len(), 278880);
    assert!(m.colors.iter().any(|c| c != &m.colors[0]), "colours vary");
    assert_eq!(m.origin, Vector3::zeros());
    let bpt = m.geometry_heap_bytes() as f64 / m.triangles.len() as f64;
    println!(
        "fountain: {} vertices, {} triangles ({} degenerate skipped), load {:.1} ms, {:.1} bytes/triangle",
        m.positions.len(),
        m.triangles.len(),
        m.stats.degenerate_triangles_skipped,
        dt.as_secs_f64() * 1e3,
        bpt
    );
    assert!(bpt <= 100.0);
}

/// A ~2 M-triangle textured OBJ: bytes per triangle of the loaded mesh (release only: it writes
/// ~100 MB).
#[test]
#[cfg_attr(debug_assertions, ignore)]
fn large_mesh_bytes_per_triangle() {
    let m0 = grid(1000, 1000.0, 4);
    let d = common::scratch("large");
    mesh::write_obj(&m0, &d, "big", &ObjWriteOptions::default()).unwrap();
    let t0 = std::time::Instant::now();
    let m = mesh::load(&d.join("big.obj"), &LoadOptions::default()).unwrap();
    let dt = t0.elapsed();
    let bpt = m.geometry_heap_bytes() as f64 / m.triangles.len() as f64;
    println!(
        "large OBJ: {} vertices, {} triangles, load {:.0} ms, {:.1} bytes/triangle (textures {} bytes)",
        m.positions.len(),
        m.triangles.len(),
        dt.as_secs_f64() * 1e3,
        bpt,
        m.texture_bytes()
    );
    assert_eq!(m.triangles.len(), 2_000_000);
    assert!(bpt <= 100.0, "{bpt} bytes/triangle");
    let _ = std::fs::remove_dir_all(&d);
}

// ---------------------------------------------------------------- bad input

fn err_of(path: &Path, opts: &LoadOptions) -> Error {
    match mesh::load(path, opts) {
        Ok(m) => panic!(
            "{} loaded ({} triangles) but should fail",
            path.display(),
            m.triangles.len()
        ),
        Err(e) => e,
    }
}

fn write(d: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = d.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

const QUAD: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n";

#[test]
fn missing_texture_falls_back_or_fails_when_strict() {
    let d = common::scratch("missing-tex");
    write(&d, "m.mtl", "newmtl A\nKd 0.5 0.25 1\nmap_Kd gone.jpg\n");
    let p = write(
        &d,
        "a.obj",
        &format!("mtllib m.mtl\n{QUAD}vt 0 0\nusemtl A\nf 1/1 2/1 3/1\n"),
    );
    let m = mesh::load(&p, &LoadOptions::default()).unwrap();
    assert_eq!(m.materials[0].texture, None);
    assert_eq!(
        m.materials[0].diffuse,
        [128, 64, 255],
        "fallback = diffuse colour"
    );
    assert_eq!(m.stats.missing_textures.len(), 1);
    assert!(m.stats.missing_textures[0].ends_with("gone.jpg"));
    let e = err_of(
        &p,
        &LoadOptions {
            strict_textures: true,
            ..Default::default()
        },
    );
    assert!(e.to_string().contains("gone.jpg"), "{e}");
    // A corrupt texture is treated like a missing one.
    write(&d, "gone.jpg", "not a jpeg");
    let m = mesh::load(&p, &LoadOptions::default()).unwrap();
    assert!(m.textures.is_empty() && m.stats.missing_textures.len() == 1);
    assert!(err_of(
        &p,
        &LoadOptions {
            strict_textures: true,
            ..Default::default()
        }
    )
    .to_string()
    .contains("gone.jpg"));
    // A missing MTL too.
    let p = write(
        &d,
        "b.obj",
        &format!("mtllib nope.mtl\n{QUAD}usemtl A\nf 1 2 3\n"),
    );
    let m = mesh::load(&p, &LoadOptions::default()).unwrap();
    assert!(m.stats.missing_textures[0].ends_with("nope.mtl"));
    assert!(err_of(
        &p,
        &LoadOptions {
            strict_textures: true,
            ..Default::default()
        }
    )
    .to_string()
    .contains("nope.mtl"));
}

fn assert_parse(e: Error, file: &str, line: usize, msg: &str) {
    match &e {
        Error::Parse {
            path,
            line: l,
            msg: m,
        } => {
            assert!(path.ends_with(file), "{e}");
            assert_eq!(*l, line, "{e}");
            assert!(m.contains(msg), "{e}");
        }
        other => panic!("expected Parse error, got {other:?}"),
    }
}

#[test]
fn malformed_obj_and_ply_name_file_and_line() {
    let d = common::scratch("malformed");
    let o = LoadOptions::default();
    let p = write(&d, "a.obj", &format!("{QUAD}f 1 2 x\n"));
    assert_parse(err_of(&p, &o), "a.obj", 5, "bad face vertex");
    let p = write(&d, "b.obj", "v 0 0 0\nv 1 0\n");
    assert_parse(err_of(&p, &o), "b.obj", 2, "coordinates");
    let p = write(&d, "c.obj", "v 0 0 0\nv 1 0 zz\n");
    assert_parse(err_of(&p, &o), "c.obj", 2, "bad vertex coordinate");
    let p = write(&d, "d.obj", &format!("{QUAD}vt 0 0\nf 1/1 2 3\n"));
    assert_parse(err_of(&p, &o), "d.obj", 6, "mixes");
    // ASCII PLY: line of the bad value.
    let hdr = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n";
    let p = write(
        &d,
        "a.ply",
        &format!("{hdr}0 0 0\n1 0 oops\n0 1 0\n3 0 1 2\n"),
    );
    assert_parse(err_of(&p, &o), "a.ply", 11, "element vertex #1");
    let p = write(
        &d,
        "b.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty floot x\nend_header\n",
    );
    assert_parse(err_of(&p, &o), "b.ply", 4, "bad property type");
    let p = write(&d, "c.ply", "plx\n");
    assert_parse(err_of(&p, &o), "c.ply", 1, "not a PLY");
    let p = write(&d, "d.ply", "ply\nformat ascii 1.0\nelement vertex 3\n");
    assert_parse(err_of(&p, &o), "d.ply", 4, "end_header");
    // Binary PLY truncated inside the faces: byte offset and element index.
    let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 2\nproperty list uchar int vertex_indices\nend_header\n"
        .to_vec();
    let hlen = b.len();
    for v in [0f32, 0., 0., 1., 0., 0., 0., 1., 0.] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.push(3);
    for i in [0i32, 1, 2] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    b.push(3);
    b.extend_from_slice(&0i32.to_le_bytes());
    b.extend_from_slice(&[1, 0]);
    std::fs::write(d.join("t.ply"), &b).unwrap();
    let e = err_of(&d.join("t.ply"), &o);
    let off = hlen + 36 + 13 + 1 + 4;
    assert_parse(
        e,
        "t.ply",
        0,
        &format!("element face #1, byte offset {off}"),
    );
}

#[test]
fn nan_vertices_empty_meshes_and_bad_indices_fail() {
    let d = common::scratch("nan");
    let o = LoadOptions::default();
    let p = write(&d, "a.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n");
    assert_parse(err_of(&p, &o), "a.obj", 2, "not finite");
    let p = write(&d, "b.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n");
    assert_parse(err_of(&p, &o), "b.obj", 2, "not finite");
    let hdr = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1\nproperty list uchar int vertex_indices\nend_header\n";
    let p = write(
        &d,
        "a.ply",
        &format!("{hdr}0 0 0\n1 0 0\n0 nan 0\n3 0 1 2\n"),
    );
    assert_parse(err_of(&p, &o), "a.ply", 12, "not finite");
    // Empty: no faces at all, only vertices, an empty file, an empty directory.
    let p = write(&d, "e.obj", QUAD);
    assert_parse(err_of(&p, &o), "e.obj", 0, "no triangles");
    let p = write(&d, "f.obj", "");
    assert_parse(err_of(&p, &o), "f.obj", 0, "no triangles");
    std::fs::create_dir_all(d.join("empty")).unwrap();
    assert!(matches!(err_of(&d.join("empty"), &o), Error::Parse { .. }));
    assert!(matches!(
        err_of(&d.join("nothere.obj"), &o),
        Error::Io { .. }
    ));
    // Only degenerate faces → empty.
    let p = write(&d, "g.obj", &format!("{QUAD}f 1 1 2\n"));
    assert_parse(err_of(&p, &o), "g.obj", 0, "1 degenerate");
    // Out-of-range indices.
    let p = write(&d, "h.obj", &format!("{QUAD}f 1 2 5\n"));
    assert_parse(err_of(&p, &o), "h.obj", 5, "out of range");
    let p = write(&d, "i.obj", &format!("{QUAD}f 1 2 -5\n"));
    assert_parse(err_of(&p, &o), "i.obj", 5, "out of range");
    let p = write(&d, "j.obj", &format!("{QUAD}f 0 1 2\n"));
    assert_parse(err_of(&p, &o), "j.obj", 5, "out of range");
    let p = write(&d, "k.obj", &format!("{QUAD}vt 0 0\nf 1/2 2/1 3/1\n"));
    assert_parse(err_of(&p, &o), "k.obj", 6, "texcoord index 2 out of range");
    let p = write(&d, "b.ply", &format!("{hdr}0 0 0\n1 0 0\n0 1 0\n3 0 1 3\n"));
    assert_parse(err_of(&p, &o), "b.ply", 13, "out of range");
}

#[test]
fn degenerate_triangles_are_skipped_and_counted() {
    let d = common::scratch("degenerate");
    // Repeated index, collinear (zero area), coincident vertices, a 2-vertex face; two good ones.
    let obj = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 2 0 0\nv 1 0 0\nf 1 2 3\nf 1 1 3\nf 1 2 4\nf 2 5 3\nf 1 2\nf 1 3 4\n";
    let p = write(&d, "a.obj", obj);
    let m = mesh::load(&p, &LoadOptions::default()).unwrap();
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    assert_eq!(m.stats.degenerate_triangles_skipped, 4);
}

#[test]
fn resource_limits_fail_fast_from_the_header() {
    let d = common::scratch("limits");
    // A PLY claiming 10⁹ faces: rejected before reading (or allocating) anything.
    let hdr = "ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
element face 1000000000\nproperty list uchar int vertex_indices\nend_header\n";
    let p = write(&d, "huge.ply", hdr);
    let t0 = std::time::Instant::now();
    assert!(matches!(
        err_of(
            &p,
            &LoadOptions {
                max_triangles: 100_000_000,
                ..Default::default()
            }
        ),
        Error::ResourceLimit(_)
    ));
    assert!(matches!(
        err_of(&p, &LoadOptions::default()),
        Error::ResourceLimit(_)
    ));
    // Within the caps but larger than the file: a parse error, still without allocating.
    let p = write(
        &d,
        "big.ply",
        &hdr.replace("face 1000000000", "face 100000000"),
    );
    assert_parse(
        err_of(&p, &LoadOptions::default()),
        "big.ply",
        9,
        "bytes of data",
    );
    assert!(t0.elapsed().as_secs_f64() < 1.0);
    let p = write(
        &d,
        "v.ply",
        &hdr.replace("vertex 3", "vertex 4000000000")
            .replace("face 1000000000", "face 1"),
    );
    assert!(matches!(
        err_of(&p, &LoadOptions::default()),
        Error::ResourceLimit(_)
    ));
    // OBJ: counted while streaming.
    let p = write(&d, "a.obj", &format!("{QUAD}f 1 2 3 4\nf 1 2 3\n"));
    assert!(matches!(
        err_of(
            &p,
            &LoadOptions {
                max_triangles: 2,
                ..Default::default()
            }
        ),
        Error::ResourceLimit(_)
    ));
    assert!(mesh::load(
        &p,
        &LoadOptions {
            max_triangles: 3,
            ..Default::default()
        }
    )
    .is_ok());
    assert!(matches!(
        err_of(
            &p,
            &LoadOptions {
                max_vertices: 3,
                ..Default::default()
            }
        ),
        Error::ResourceLimit(_)
    ));
    // Texture bytes, from the image header.
    image::RgbImage::new(64, 64).save(d.join("t.png")).unwrap();
    write(&d, "m.mtl", "newmtl A\nmap_Kd t.png\n");
    let p = write(
        &d,
        "b.obj",
        &format!("mtllib m.mtl\n{QUAD}vt 0 0\nusemtl A\nf 1/1 2/1 3/1\n"),
    );
    assert!(matches!(
        err_of(
            &p,
            &LoadOptions {
                max_texture_bytes: 64 * 64 * 3 - 1,
                ..Default::default()
            }
        ),
        Error::ResourceLimit(_)
    ));
    assert_eq!(
        mesh::load(
            &p,
            &LoadOptions {
                max_texture_bytes: 64 * 64 * 3,
                ..Default::default()
            }
        )
        .unwrap()
        .texture_bytes(),
        64 * 64 * 3
    );
    assert!(LoadOptions {
        max_triangles: 0,
        ..Default::default()
    }
    .validate()
    .is_err());
}

#[test]
fn writers_reject_inconsistent_meshes() {
    let d = common::scratch("write-bad");
    let mut m = grid(2, 1.0, 5);
    m.triangles[0][1] = 999;
    assert!(matches!(
        mesh::write_obj(&m, &d, "x", &ObjWriteOptions::default()),
        Err(Error::InvalidArgument(_))
    ));
    assert!(matches!(
        mesh::write_ply(&m, &d.join("x.ply"), true),
        Err(Error::InvalidArgument(_))
    ));
    let mut m = grid(2, 1.0, 5);
    m.positions[0][0] = f32::NAN;
    assert!(matches!(
        mesh::write_obj(&m, &d, "x", &ObjWriteOptions::default()),
        Err(Error::InvalidArgument(_))
    ));
    let m = grid(2, 1.0, 5);
    assert!(mesh::write_obj(
        &m,
        &d,
        "x",
        &ObjWriteOptions {
            jpeg_quality: 0,
            ..Default::default()
        }
    )
    .is_err());
    assert!(mesh::write_obj(&m, &d, "a/b", &ObjWriteOptions::default()).is_err());
}

/// A square `[x0, x0 + s] × [y0, y0 + s]` at height `z`, two triangles, as OBJ text.
fn square_obj(x0: f64, y0: f64, s: f64, z: f64) -> String {
    let mut t = String::new();
    for (x, y) in [(x0, y0), (x0 + s, y0), (x0 + s, y0 + s), (x0, y0 + s)] {
        t += &format!("v {x} {y} {z}\n");
    }
    t + "f 1 2 3\nf 1 3 4\n"
}

#[test]
fn a_level_of_detail_export_loads_its_finest_surface_once() {
    // ContextCapture LOD naming: tile A is a 20 m square as a root (0.4 m up), one L15 node
    // (0.3 m), four L16 quadrants (0.2 m; key digit 0 SW, 1 SE, 2 NW, 3 NE) and the SW quadrant
    // refined at L17 (0 m). Tile B, beside it, has no levels. Each coarser level stands above the
    // finer one, so a vertical ray tells which level a map holds.
    let root = common::scratch("lod_tiles");
    let a = root.join("Data/Tile_A");
    let b = root.join("Data/Tile_B");
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let write = |p: std::path::PathBuf, t: String| std::fs::write(p, t).unwrap();
    write(a.join("Tile_A.obj"), square_obj(0.0, 0.0, 20.0, 0.4));
    write(a.join("Tile_A_L15_0.obj"), square_obj(0.0, 0.0, 20.0, 0.3));
    for k in 0..4 {
        let (x, y) = (f64::from(k % 2) * 10.0, f64::from(k / 2) * 10.0);
        write(a.join(format!("Tile_A_L16_0{k}.obj")), square_obj(x, y, 10.0, 0.2));
        let (x, y) = (f64::from(k % 2) * 5.0, f64::from(k / 2) * 5.0);
        write(a.join(format!("Tile_A_L17_00{k}.obj")), square_obj(x, y, 5.0, 0.0));
    }
    write(b.join("Tile_B.obj"), square_obj(0.0, 20.0, 20.0, 1.0));
    use renderloc::mesh::LodSelection;
    use renderloc::render::{Map, MapOptions};
    // (selection, triangles, files skipped, height in the SW L17 area, in the NE quadrant)
    let cases = [
        (LodSelection::Finest, 6 + 8 + 2, 3, 0.0, 0.2),
        (LodSelection::UpToLevel(16), 8 + 2, 6, 0.2, 0.2),
        (LodSelection::UpToLevel(15), 2 + 2, 9, 0.3, 0.3),
        (LodSelection::AllFiles, 22, 0, 0.4, 0.4),
    ];
    for (lod, tris, skipped, z_sw, z_ne) in cases {
        let mut o = MapOptions::default();
        o.load.lod = lod;
        let map = Map::load(&root, &o).unwrap();
        assert_eq!(map.mesh().num_triangles(), tris, "{lod:?}");
        assert_eq!(map.mesh().stats.lod_files_skipped, skipped, "{lod:?}");
        assert_eq!(map.mesh().stats.files + skipped, 11, "{lod:?}");
        let h = |x, y| map.surface_height(x, y).unwrap().unwrap();
        assert!((h(2.5, 2.5) - z_sw).abs() < 1e-6, "{lod:?}: SW {}", h(2.5, 2.5));
        assert!((h(15.0, 15.0) - z_ne).abs() < 1e-6, "{lod:?}: NE {}", h(15.0, 15.0));
        assert!((h(10.0, 30.0) - 1.0).abs() < 1e-6, "{lod:?}: tile B");
    }
    // A single file loads whole, whatever its name.
    let one = Map::load(&a.join("Tile_A_L15_0.obj"), &MapOptions::default()).unwrap();
    assert_eq!(one.mesh().num_triangles(), 2);
}

#[test]
fn a_texture_side_cap_halves_large_textures_at_load() {
    let d = common::scratch("tex_cap");
    // 64×40 with a pattern whose 4×4 block means are known: value = 8·(x / 4) + (y / 4) per block,
    // plus a ±1 checker inside each block that the means cancel.
    let img = image::RgbImage::from_fn(64, 40, |x, y| {
        let v = (8 * (x / 4) + (y / 4)) as u8 + 1 - ((x + y) % 2) as u8 * 2 + 1;
        image::Rgb([v, 200, 0])
    });
    img.save(d.join("big.png")).unwrap();
    write(&d, "m.mtl", "newmtl A\nmap_Kd big.png\n");
    let p = write(&d, "m.obj", &format!("mtllib m.mtl\n{QUAD}vt 0 0\nusemtl A\nf 1/1 2/1 3/1\n"));
    let load = |cap: u32, bytes: usize| mesh::load(&p, &LoadOptions { max_texture_side_px: cap, max_texture_bytes: bytes, ..Default::default() });
    let full = load(0, usize::MAX).unwrap();
    assert_eq!((full.textures[0].width, full.textures[0].height), (64, 40));
    // 64 → 32 → 16 (40 → 20 → 10): each texel the mean of a 4×4 source block.
    let m = load(16, usize::MAX).unwrap();
    let t = &m.textures[0];
    assert_eq!((t.width, t.height), (16, 10));
    for (x, y) in [(0, 0), (5, 3), (15, 9)] {
        let want = (8 * x + y) as u8 + 1;
        assert_eq!(t.rgb[(y * 16 + x) * 3..][..3], [want, 200, 0], "texel ({x}, {y})");
    }
    assert_eq!(m.texture_bytes(), 16 * 10 * 3);
    // The byte cap counts the reduced size: 480 bytes pass with the side cap, not without it.
    assert!(load(16, 16 * 10 * 3).is_ok());
    assert!(matches!(load(0, 16 * 10 * 3), Err(Error::ResourceLimit(_))));
    // Within the cap: untouched.
    assert_eq!(load(64, usize::MAX).unwrap().textures[0].rgb, full.textures[0].rgb);
}

/// The world corners and texcoords of a triangle, rounded to 0.1 mm, as a comparable key.
fn triangle_key(m: &Mesh, t: usize) -> Vec<i64> {
    let mut k = Vec::new();
    for c in 0..3 {
        let w = m.world_vertex(m.triangles[t][c] as usize);
        k.extend(w.iter().map(|v| (v * 1e4).round() as i64));
        let uv = m.texcoords[m.tri_texcoords[t][c] as usize];
        k.extend(uv.iter().map(|v| (*v as f64 * 1e6).round() as i64));
    }
    k
}

#[test]
fn a_region_loads_the_triangles_around_a_point_and_only_their_textures() {
    use renderloc::mesh::{Region, RegionCentre};
    let root = common::scratch("region");
    let s = [500000.0, 3400000.0, 50.0];
    write_tiles(&root, s);
    let full = mesh::load(&root, &LoadOptions::default()).unwrap();
    assert_eq!(full.textures.len(), 8, "four tiles of two textures each");
    // A disc of 2 m inside tile (0, 0)'s left half (x 0..5 m, y 0..10 m of the scene).
    let (cx, cy, r) = (s[0] + 2.0, s[1] + 5.0, 2.0);
    let meets = |m: &Mesh, t: usize| {
        let ws: Vec<Vector3<f64>> = (0..3).map(|c| m.world_vertex(m.triangles[t][c] as usize)).collect();
        let (lx, hx) = (ws.iter().map(|w| w.x).fold(f64::MAX, f64::min), ws.iter().map(|w| w.x).fold(f64::MIN, f64::max));
        let (ly, hy) = (ws.iter().map(|w| w.y).fold(f64::MAX, f64::min), ws.iter().map(|w| w.y).fold(f64::MIN, f64::max));
        let (dx, dy) = ((lx - cx).max(cx - hx).max(0.0), (ly - cy).max(cy - hy).max(0.0));
        dx * dx + dy * dy <= r * r
    };
    let mut want: Vec<Vec<i64>> = (0..full.num_triangles()).filter(|&t| meets(&full, t)).map(|t| triangle_key(&full, t)).collect();
    want.sort();
    assert!(want.len() >= 8 && want.len() < full.num_triangles() / 8, "{} of {}", want.len(), full.num_triangles());
    // The same disc by map x-y and by latitude / longitude through the EPSG:32650 georeference.
    let crs = renderloc::geo::crs::Crs::parse("EPSG:32650").unwrap();
    let g = crs.to_geodetic(&Vector3::new(cx, cy, 0.0)).unwrap();
    for centre in [RegionCentre::Map { x: cx, y: cy }, RegionCentre::Geodetic { lat_deg: g.lat_deg, lon_deg: g.lon_deg }] {
        let opts = LoadOptions { region: Some(Region { centre, radius_m: r }), ..LoadOptions::default() };
        let m = mesh::load(&root, &opts).unwrap();
        let mut got: Vec<Vec<i64>> = (0..m.num_triangles()).map(|t| triangle_key(&m, t)).collect();
        got.sort();
        assert_eq!(got, want, "{centre:?}");
        assert_eq!(m.stats.region_triangles_dropped, full.num_triangles() - want.len());
        // Only the texture of the left half of tile (0, 0) is decoded, and it is that tile's.
        assert_eq!(m.textures.len(), 1, "{centre:?}");
        let t = &m.textures[m.materials[m.tri_material.first().copied().unwrap_or(0) as usize].texture.unwrap()];
        assert!(full.textures.iter().any(|f| f.rgb == t.rgb && f.name == t.name));
        // Every vertex and texcoord left is used (the arrays were compacted).
        let mut vused = vec![false; m.positions.len()];
        m.triangles.iter().flatten().for_each(|&v| vused[v as usize] = true);
        assert!(vused.iter().all(|&u| u), "unused vertices left");
        assert!(m.texcoords.len() <= 3 * m.num_triangles());
    }
    // Outside the map, a bad radius, latitude/longitude on a map without georeference.
    let far = LoadOptions { region: Some(Region { centre: RegionCentre::Map { x: 0.0, y: 0.0 }, radius_m: 5.0 }), ..LoadOptions::default() };
    assert!(matches!(mesh::load(&root, &far), Err(Error::InvalidArgument(m)) if m.contains("region")));
    let bad = LoadOptions { region: Some(Region { centre: RegionCentre::Map { x: cx, y: cy }, radius_m: -1.0 }), ..LoadOptions::default() };
    assert!(matches!(mesh::load(&root, &bad), Err(Error::InvalidArgument(m)) if m.contains("radius")));
    std::fs::remove_file(root.join("metadata.xml")).unwrap();
    let geo = LoadOptions { region: Some(Region { centre: RegionCentre::Geodetic { lat_deg: g.lat_deg, lon_deg: g.lon_deg }, radius_m: r }), ..LoadOptions::default() };
    assert!(matches!(mesh::load(&root, &geo), Err(Error::InvalidArgument(m)) if m.contains("georeferenced")));
}
