//! The bad-input matrix: for each input of a localization (map, query image, intrinsics, prior,
//! config, model) its broken forms — missing, empty, truncated, wrong type, wrong size, NaN/inf,
//! absurd values — with the expected error and message, through the Rust API and the C API.
//! Nothing panics, nothing aborts, and failed C calls leave their outputs untouched.

mod common;

use renderloc::ffi::*;
use renderloc::render::{Map, MapOptions};
use renderloc::{Camera, Error};
use std::ffi::{c_char, CStr, CString};
use std::path::{Path, PathBuf};

/// Asserts an error of the expected kind whose message contains `needle`.
fn expect_err<T: std::fmt::Debug>(what: &str, r: renderloc::Result<T>, kind: fn(&Error) -> bool, needle: &str) {
    match r {
        Ok(v) => panic!("{what}: accepted ({v:?})"),
        Err(e) => {
            let msg = e.to_string();
            assert!(kind(&e), "{what}: wrong kind: {e:?}");
            assert!(msg.contains(needle), "{what}: message {msg:?} lacks {needle:?}");
            eprintln!("{what:<40} {msg}");
        }
    }
}

fn last_error() -> String {
    let mut buf = [0 as c_char; 1024];
    // SAFETY: buf holds 1024 bytes.
    unsafe { rl_last_error_message(buf.as_mut_ptr(), buf.len()) };
    // SAFETY: NUL-terminated within the buffer.
    unsafe { CStr::from_ptr(buf.as_ptr()) }.to_string_lossy().into_owned()
}

/// Asserts a C status and a message containing `needle`.
fn expect_status(what: &str, got: rl_status, want: rl_status, needle: &str) {
    let msg = last_error();
    assert_eq!(got, want, "{what}: status {got} ({msg}), want {want}");
    assert!(msg.contains(needle), "{what}: message {msg:?} lacks {needle:?}");
    eprintln!("C {what:<38} {msg}");
}

fn c(p: &Path) -> CString {
    CString::new(p.display().to_string()).expect("path")
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).expect("write");
    p
}

const QUAD_OBJ: &str = "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3\nf 1 3 4\n";

/// Loads through the C API; asserts `out` stays NULL on failure.
fn c_map_load(p: &Path, opts: Option<&rl_map_options>) -> rl_status {
    let mut m: *mut rl_map = std::ptr::null_mut();
    let cp = c(p);
    // SAFETY: valid C string, options and out pointer.
    let st = unsafe {
        match opts {
            Some(o) => rl_map_load_ex(cp.as_ptr(), o, &mut m),
            None => rl_map_load(cp.as_ptr(), &mut m),
        }
    };
    if st != RL_OK {
        assert!(m.is_null(), "map written on failure");
    }
    // SAFETY: m is NULL or a map from the call above.
    unsafe { rl_map_free(m) };
    st
}

#[test]
fn map_inputs() {
    let d = common::scratch("badmap");
    let load = |p: &Path| Map::load(p, &MapOptions::default()).map(|_| ());
    let missing = d.join("missing.obj");
    expect_err("map: missing", load(&missing), |e| matches!(e, Error::Io { .. }), "missing.obj");
    expect_status("map: missing", c_map_load(&missing, None), RL_ERR_IO, "missing.obj");
    let empty = write(&d, "empty.obj", b"");
    expect_err("map: empty", load(&empty), |e| matches!(e, Error::Parse { .. } | Error::InvalidArgument(_)), "empty.obj");
    expect_status("map: empty", c_map_load(&empty, None), RL_ERR_PARSE, "empty.obj");
    let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n";
    let mut trunc = ply.to_vec();
    trunc.extend_from_slice(&[0u8; 20]);
    let trunc = write(&d, "truncated.ply", &trunc);
    expect_err("map: truncated PLY", load(&trunc), |e| matches!(e, Error::Parse { .. }), "truncated.ply");
    expect_status("map: truncated PLY", c_map_load(&trunc, None), RL_ERR_PARSE, "truncated.ply");
    let jpeg_as_obj = write(&d, "photo.obj", &[0xff, 0xd8, 0xff, 0xe0, 0, 16, b'J', b'F', b'I', b'F', 0, 1, 2, 3]);
    expect_err("map: wrong type (JPEG bytes as .obj)", load(&jpeg_as_obj), |e| matches!(e, Error::Parse { .. }), "photo.obj");
    let txt = write(&d, "mesh.txt", QUAD_OBJ.as_bytes());
    expect_err("map: wrong type (.txt)", load(&txt), |e| matches!(e, Error::Unsupported(_) | Error::InvalidArgument(_)), "mesh.txt");
    let nan = write(&d, "nan.obj", b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n");
    expect_err("map: NaN vertex", load(&nan), |e| matches!(e, Error::Parse { .. }), "nan.obj:2");
    expect_status("map: NaN vertex", c_map_load(&nan, None), RL_ERR_PARSE, "nan.obj:2");
    let inf = write(&d, "inf.obj", b"v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n");
    expect_err("map: inf vertex", load(&inf), |e| matches!(e, Error::Parse { .. }), "inf.obj:2");
    let badidx = write(&d, "badindex.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n");
    expect_err("map: index out of range", load(&badidx), |e| matches!(e, Error::Parse { .. }), "badindex.obj:4");
    // 10⁹ triangles claimed: refused from the header, before any allocation.
    let mut huge = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1000000000\nproperty list uchar int vertex_indices\nend_header\n".to_vec();
    huge.extend_from_slice(&[0u8; 36 + 13]);
    let huge = write(&d, "huge.ply", &huge);
    let t = std::time::Instant::now();
    expect_err("map: 10^9 triangles claimed", load(&huge), |e| matches!(e, Error::ResourceLimit(_)), "1000000000");
    assert!(t.elapsed().as_secs_f64() < 5.0, "a huge claim must fail fast");
    expect_status("map: 10^9 triangles claimed", c_map_load(&huge, None), RL_ERR_RESOURCE_LIMIT, "1000000000");
    // glTF: a GLB cut short, an accessor claiming 10⁹ vertices of a 36-byte buffer (refused
    // from the JSON, before allocating), a required compression extension not read, a
    // malformed Draco stream, a tileset cycle.
    let glb = |json: &str, bin: &[u8]| renderloc::fuzzing::glb_container(json.as_bytes(), bin);
    let doc = |count: u64, extra: &str| {
        format!(r#"{{"asset":{{"version":"2.0"}},{extra}"meshes":[{{"primitives":[{{"attributes":{{"POSITION":0}}}}]}}],"nodes":[{{"mesh":0}}],"buffers":[{{"byteLength":36}}],"bufferViews":[{{"buffer":0,"byteLength":36}}],"accessors":[{{"bufferView":0,"componentType":5126,"count":{count},"type":"VEC3"}}]}}"#)
    };
    let tri: Vec<u8> = [0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    let good = glb(&doc(3, ""), &tri);
    let tri_glb = write(&d, "tri.glb", &good);
    assert_eq!(Map::load(&tri_glb, &MapOptions::default()).map(|m| m.mesh().num_triangles()).ok(), Some(1), "the well-formed GLB loads");
    let cut = write(&d, "cut.glb", &good[..good.len() - 12]);
    expect_err("map: truncated GLB", load(&cut), |e| matches!(e, Error::Parse { .. }), "cut.glb");
    expect_status("map: truncated GLB", c_map_load(&cut, None), RL_ERR_PARSE, "cut.glb");
    let claim = write(&d, "claim.glb", &glb(&doc(1_000_000_000, ""), &tri));
    expect_err("map: GLB accessor past its buffer", load(&claim), |e| matches!(e, Error::Parse { .. }), "accessors[0]");
    expect_status("map: GLB accessor past its buffer", c_map_load(&claim, None), RL_ERR_PARSE, "accessors[0]");
    let basisu = write(&d, "basisu.glb", &glb(&doc(3, r#""extensionsRequired":["KHR_texture_basisu"],"#), &tri));
    expect_err("map: KTX2 GLB", load(&basisu), |e| matches!(e, Error::Unsupported(_)), "KHR_texture_basisu");
    expect_status("map: KTX2 GLB", c_map_load(&basisu, None), RL_ERR_UNSUPPORTED, "KHR_texture_basisu");
    // A meshopt view claiming 10⁹ vertices of 12 bytes from 36 compressed bytes: refused before allocating.
    let meshopt_json = doc(3, r#""extensionsRequired":["EXT_meshopt_compression"],"#).replace(
        r#""bufferViews":[{"buffer":0,"byteLength":36}]"#,
        r#""bufferViews":[{"buffer":0,"byteLength":36,"extensions":{"EXT_meshopt_compression":{"buffer":0,"byteLength":36,"byteStride":12,"count":1000000000,"mode":"ATTRIBUTES"}}}]"#,
    );
    assert!(meshopt_json.contains("EXT_meshopt_compression\":{"));
    let meshopt = write(&d, "meshopt.glb", &glb(&meshopt_json, &tri));
    expect_err("map: meshopt claim", load(&meshopt), |e| matches!(e, Error::Parse { .. }), "cannot come from");
    expect_status("map: meshopt claim", c_map_load(&meshopt, None), RL_ERR_PARSE, "cannot come from");
    // A Draco primitive whose stream is not Draco (the buffer view holds plain floats).
    let draco_json = doc(3, "").replace(
        r#""attributes":{"POSITION":0}}"#,
        r#""attributes":{"POSITION":0},"extensions":{"KHR_draco_mesh_compression":{"bufferView":0,"attributes":{"POSITION":0}}}}"#,
    );
    assert!(draco_json.contains("KHR_draco"));
    let draco = write(&d, "draco.glb", &glb(&draco_json, &tri));
    expect_err("map: malformed Draco stream", load(&draco), |e| matches!(e, Error::Parse { .. }), "KHR_draco_mesh_compression");
    expect_status("map: malformed Draco stream", c_map_load(&draco, None), RL_ERR_PARSE, "KHR_draco_mesh_compression");
    let tsdir = d.join("tileset");
    std::fs::create_dir_all(&tsdir).unwrap();
    write(&tsdir, "tileset.json", br#"{"asset":{"version":"1.0"},"root":{"geometricError":0,"refine":"ADD","content":{"uri":"tileset.json"}}}"#);
    expect_err("map: tileset referring to itself", load(&tsdir), |e| matches!(e, Error::Parse { .. }), "nested");
    expect_status("map: tileset referring to itself", c_map_load(&tsdir, None), RL_ERR_PARSE, "nested");
    // An i3dm claiming 4·10⁹ instances from a 12-byte table (refused before allocating), and a
    // tileset whose only content is a point cloud.
    let i3dm = |ft: &str, bin: &[u8], body: &[u8]| {
        let mut j = ft.as_bytes().to_vec();
        while (32 + j.len()) % 8 != 0 {
            j.push(b' ');
        }
        let total = 32 + j.len() + bin.len() + body.len();
        let mut out = b"i3dm".to_vec();
        for v in [1u32, total as u32, j.len() as u32, bin.len() as u32, 0, 0, 1] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend(j);
        out.extend_from_slice(bin);
        out.extend_from_slice(body);
        out
    };
    let idir = d.join("i3dm");
    std::fs::create_dir_all(&idir).unwrap();
    let tile = |uri: &str| format!(r#"{{"asset":{{"version":"1.0"}},"root":{{"geometricError":0,"content":{{"uri":"{uri}"}}}}}}"#);
    write(&idir, "tileset.json", tile("t.i3dm").as_bytes());
    let pos = [0u8; 16];
    write(&idir, "t.i3dm", &i3dm(r#"{"INSTANCES_LENGTH":1,"POSITION":{"byteOffset":0}}"#, &pos, &good));
    assert_eq!(Map::load(&idir, &MapOptions::default()).map(|m| m.mesh().num_triangles()).ok(), Some(1), "the well-formed i3dm loads");
    write(&idir, "t.i3dm", &i3dm(r#"{"INSTANCES_LENGTH":4000000000,"POSITION":{"byteOffset":0}}"#, &pos, &good));
    let t = std::time::Instant::now();
    expect_err("map: i3dm instance claim", load(&idir), |e| matches!(e, Error::Parse { .. }), "run past");
    assert!(t.elapsed().as_secs_f64() < 5.0, "a huge claim must fail fast");
    expect_status("map: i3dm instance claim", c_map_load(&idir, None), RL_ERR_PARSE, "run past");
    write(&idir, "tileset.json", tile("p.pnts").as_bytes());
    write(&idir, "p.pnts", b"pnts\x01\0\0\0\x1c\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0\0");
    expect_err("map: point-cloud tileset", load(&idir), |e| matches!(e, Error::Unsupported(_)), "point clouds");
    expect_status("map: point-cloud tileset", c_map_load(&idir, None), RL_ERR_UNSUPPORTED, "point clouds");
    // Caps: triangles and the memory budget, through both APIs.
    let quad = write(&d, "quad.obj", QUAD_OBJ.as_bytes());
    let mut mo = MapOptions::default();
    mo.load.max_triangles = 1;
    expect_err("map: over max_triangles", Map::load(&quad, &mo).map(|_| ()), |e| matches!(e, Error::ResourceLimit(_)), "max_triangles");
    let mut mo = MapOptions::default();
    mo.load.max_memory_bytes = 100;
    expect_err("map: over the memory budget", Map::load(&quad, &mo).map(|_| ()), |e| matches!(e, Error::ResourceLimit(_)), "memory budget");
    let mut o: rl_map_options = unsafe { std::mem::zeroed() };
    // SAFETY: o is a full rl_map_options.
    assert_eq!(unsafe { rl_map_options_default(&mut o, std::mem::size_of::<rl_map_options>()) }, RL_OK);
    assert_eq!(c_map_load(&quad, Some(&o)), RL_OK, "defaults load the quad");
    let mut small = o;
    small.max_triangles = 1;
    expect_status("map: over max_triangles", c_map_load(&quad, Some(&small)), RL_ERR_RESOURCE_LIMIT, "max_triangles");
    let mut small = o;
    small.max_memory_bytes = 100;
    expect_status("map: over the memory budget", c_map_load(&quad, Some(&small)), RL_ERR_RESOURCE_LIMIT, "memory budget");
    let mut bad_lod = o;
    bad_lod.lod_level = -5;
    expect_status("map: lod_level below -1", c_map_load(&quad, Some(&bad_lod)), RL_ERR_INVALID_ARGUMENT, "lod_level");
    // A caller of 0.3.14 (the struct without `lod_level`) gets the default level.
    let mut older = o;
    older.lod_level = -5;
    older.struct_size = std::mem::offset_of!(rl_map_options, lod_level) as u32;
    assert_eq!(c_map_load(&quad, Some(&older)), RL_OK, "an older struct size takes the default lod_level");
    let mut newer = o;
    newer.struct_size += 8;
    expect_status("map: options from a newer header", c_map_load(&quad, Some(&newer)), RL_ERR_VERSION_MISMATCH, "struct_size");
    let mut m: *mut rl_map = std::ptr::null_mut();
    // SAFETY: NULL path is the case under test; out valid.
    expect_status("map: NULL path", unsafe { rl_map_load(std::ptr::null(), &mut m) }, RL_ERR_NULL_POINTER, "path");
    let qc = c(&quad);
    // SAFETY: NULL out is the case under test.
    expect_status("map: NULL out", unsafe { rl_map_load(qc.as_ptr(), std::ptr::null_mut()) }, RL_ERR_NULL_POINTER, "out");
}

#[test]
fn query_image_inputs() {
    use renderloc::features::{ImageView, PixelFormat};
    let d = common::scratch("badimage");
    let load = |p: &Path| renderloc::features::image::load_rgb(p).map(|_| ());
    expect_err("image: missing", load(&d.join("nope.jpg")), |e| matches!(e, Error::Io { .. } | Error::Image(_)), "nope.jpg");
    let empty = write(&d, "empty.jpg", b"");
    expect_err("image: empty", load(&empty), |e| matches!(e, Error::Image(_) | Error::Io { .. }), "empty.jpg");
    let mut jpg = Vec::new();
    let img = image::RgbImage::from_fn(64, 48, |x, y| image::Rgb([x as u8 * 4, y as u8 * 5, 128]));
    img.write_to(&mut std::io::Cursor::new(&mut jpg), image::ImageFormat::Jpeg).expect("encode");
    let trunc = write(&d, "truncated.jpg", &jpg[..jpg.len() / 3]);
    expect_err("image: truncated JPEG", load(&trunc), |e| matches!(e, Error::Image(_)), "truncated.jpg");
    let text = write(&d, "notes.jpg", b"this is not an image");
    expect_err("image: wrong type", load(&text), |e| matches!(e, Error::Image(_)), "notes.jpg");
    let px = vec![0u8; 64 * 48 * 3];
    expect_err("image: width 0", ImageView::new(&px, 0, 48, 0, PixelFormat::Rgb8), |e| matches!(e, Error::InvalidArgument(_) | Error::Image(_)), "0");
    expect_err("image: stride too small", ImageView::new(&px, 64, 48, 10, PixelFormat::Rgb8), |e| matches!(e, Error::InvalidArgument(_) | Error::Image(_)), "stride");
    expect_err("image: buffer too small", ImageView::new(&px[..100], 64, 48, 192, PixelFormat::Rgb8), |e| matches!(e, Error::InvalidArgument(_) | Error::Image(_)), "");
    // C: rl_image_load on the same files; the output stays NULL.
    for (what, p, st) in [("missing", d.join("nope.jpg"), RL_ERR_IO), ("truncated", trunc.clone(), RL_ERR_IMAGE), ("wrong type", text.clone(), RL_ERR_IMAGE)] {
        let mut out: *mut rl_owned_image = std::ptr::null_mut();
        let cp = c(&p);
        // SAFETY: valid C string and out pointer.
        let got = unsafe { rl_image_load(cp.as_ptr(), &mut out) };
        assert!(out.is_null(), "image written on failure");
        assert!(got == st || (what == "missing" && got == RL_ERR_IMAGE), "image {what}: {got}");
        assert!(last_error().contains(&p.file_name().unwrap().to_string_lossy().to_string()), "image {what}: {}", last_error());
    }
}

#[test]
fn intrinsics_and_prior_inputs() {
    let d = common::scratch("badintr");
    let read = |p: &Path| renderloc::files::read_intrinsics(p).map(|_| ());
    expect_err("intrinsics: missing", read(&d.join("nope.txt")), |e| matches!(e, Error::Io { .. }), "nope.txt");
    let few = write(&d, "few.txt", b"a.jpg PINHOLE 640 480 500 500 320\n");
    expect_err("intrinsics: too few params", read(&few), |e| matches!(e, Error::Parse { .. }), "few.txt:1");
    let trunc = write(&d, "trunc.txt", b"a.jpg PINHOLE 640 480 500 500 320 240\nb.jpg OPENCV 640");
    expect_err("intrinsics: truncated", read(&trunc), |e| matches!(e, Error::Parse { .. }), "trunc.txt:2");
    for (what, line, needle) in [
        ("f = 0", "PINHOLE 640 480 0 500 320 240", "focal"),
        ("width = 0", "PINHOLE 0 480 500 500 320 240", "positive"),
        ("width = 10^9", "PINHOLE 1000000000 480 500 500 320 240", "exceeds"),
        ("NaN", "PINHOLE 640 480 nan 500 320 240", "finite"),
        ("inf", "PINHOLE 640 480 500 inf 320 240", "finite"),
        ("negative width", "PINHOLE -640 480 500 500 320 240", ""),
    ] {
        expect_err(&format!("intrinsics: {what}"), Camera::parse(line), |e| matches!(e, Error::InvalidArgument(_) | Error::Parse { .. }), needle);
        let cl = CString::new(line).expect("line");
        let mut cam: rl_camera = unsafe { std::mem::zeroed() };
        cam.width = 77;
        // SAFETY: valid C string, out pointer.
        let st = unsafe { rl_camera_parse(cl.as_ptr(), &mut cam) };
        expect_status(&format!("camera: {what}"), st, RL_ERR_INVALID_ARGUMENT, needle);
        assert_eq!(cam.width, 77, "camera written on failure");
    }
    expect_err("intrinsics: unknown model", Camera::parse("FISHEYE_9000 640 480 1 2 3"), |e| matches!(e, Error::Unsupported(_)), "FISHEYE_9000");

    // Priors: pose files and values.
    let zero = write(&d, "zero.txt", b"q.jpg 0 0 0 0 1 2 3\n");
    expect_err("prior: zero quaternion", renderloc::files::read_poses(&zero).map(|_| ()), |e| matches!(e, Error::Parse { .. }), "zero.txt:1");
    let nanp = write(&d, "nan.txt", b"q.jpg 1 0 0 0 nan 2 3\n");
    expect_err("prior: NaN in the file", renderloc::files::read_poses(&nanp).map(|_| ()), |e| matches!(e, Error::Parse { .. }), "nan.txt:1");
    let short = write(&d, "short.txt", b"q.jpg 1 0 0 0 1 2\n");
    expect_err("prior: truncated line", renderloc::files::read_poses(&short).map(|_| ()), |e| matches!(e, Error::Parse { .. }), "short.txt:1");
    // Sensor priors (0.4.0) and the CRS text they are read in.
    for (what, text, needle) in [
        ("latitude 91°", "a.jpg 91 10 - 0 0 0\n", "outside [-90, 90]"),
        ("NaN heading", "a.jpg 45 10 - nan 0 0\n", "finite"),
        ("pitch 120°", "a.jpg 45 10 - 0 120 0\n", "pitch"),
        ("six fields", "a.jpg 45 10 0 0 0\n", "expected 7 fields"),
        ("a word for the altitude", "a.jpg 45 10 high 0 0 0\n", "\"high\""),
        ("duplicate name", "a.jpg 45 10 - 0 0 0\na.jpg 45 10 - 0 0 0\n", "duplicate"),
    ] {
        let f = write(&d, "sensors.txt", text.as_bytes());
        expect_err(&format!("sensor prior: {what}"), renderloc::files::read_sensor_priors(&f), |e| matches!(e, Error::Parse { .. }), needle);
    }
    for (what, text, unsupported, needle) in [
        ("an unclosed WKT", "PROJCS[\"x\",GEOGCS[", false, "ends before"),
        ("a geographic CRS", "GEOGCS[\"WGS 84\",DATUM[\"D\",SPHEROID[\"S\",6378137,298.257223563]]]", true, "geographic"),
        ("feet", "PROJCS[\"x\",GEOGCS[\"g\",DATUM[\"D\",SPHEROID[\"S\",6378137,298.257223563]],UNIT[\"degree\",0.0174532925199433]],PROJECTION[\"Transverse_Mercator\"],UNIT[\"US survey foot\",0.304800609601219]]", true, "metres"),
        ("an oblique projection", "PROJCS[\"x\",GEOGCS[\"g\",DATUM[\"D\",SPHEROID[\"S\",6378137,298.257223563]]],PROJECTION[\"Hotine_Oblique_Mercator_Azimuth_Center\"],UNIT[\"metre\",1]]", true, "Hotine"),
        ("a code not in the table", "EPSG:2056", true, "WKT"),
    ] {
        let want: fn(&Error) -> bool = if unsupported { |e| matches!(e, Error::Unsupported(_)) } else { |e| matches!(e, Error::InvalidArgument(_)) };
        expect_err(&format!("CRS: {what}"), renderloc::geo::Crs::parse(text), want, needle);
    }
    // Pose values through the C API (rl_map_render converts them like rl_localize does).
    let quad = write(&d, "quad.obj", QUAD_OBJ.as_bytes());
    let mut map: *mut rl_map = std::ptr::null_mut();
    let qc = c(&quad);
    // SAFETY: valid C string and out pointer.
    assert_eq!(unsafe { rl_map_load(qc.as_ptr(), &mut map) }, RL_OK);
    let mut cam: rl_camera = unsafe { std::mem::zeroed() };
    // SAFETY: valid C string and out pointer.
    assert_eq!(unsafe { rl_camera_parse(c"PINHOLE 8 6 5 5 4 3".as_ptr(), &mut cam) }, RL_OK);
    let mut rgb = [1u8; 8 * 6 * 3];
    for (what, pose, st, needle) in [
        ("NaN translation", rl_pose { q: [1.0, 0.0, 0.0, 0.0], t: [f64::NAN, 0.0, 3.0] }, RL_ERR_INVALID_ARGUMENT, "finite"),
        ("inf quaternion", rl_pose { q: [f64::INFINITY, 0.0, 0.0, 0.0], t: [0.0, 0.0, 3.0] }, RL_ERR_INVALID_ARGUMENT, "finite"),
        ("zero quaternion", rl_pose { q: [0.0; 4], t: [0.0, 0.0, 3.0] }, RL_ERR_INVALID_ARGUMENT, "quaternion"),
    ] {
        // SAFETY: valid pointers, buffer of 8·6·3 bytes.
        let got = unsafe { rl_map_render(map, &cam, &pose, rgb.as_mut_ptr(), 24, std::ptr::null_mut()) };
        expect_status(&format!("prior: {what}"), got, st, needle);
        assert!(rgb.iter().all(|&v| v == 1), "render written on failure");
    }
    let mut z = 5.0;
    // SAFETY: valid pointers.
    let st = unsafe { rl_map_surface_height(map, 1e9, 1e9, &mut z) };
    expect_status("prior: outside the map (height)", st, RL_ERR_OUTSIDE_MAP, "");
    assert_eq!(z, 5.0);
    // SAFETY: from rl_map_load.
    unsafe { rl_map_free(map) };
}

#[test]
fn config_inputs() {
    use renderloc::localize::LocalizerConfig;
    for (what, text, needle) in [
        ("unknown key", "seeds.colour = 3", "f.cfg:1"),
        ("not a number", "pnp_threshold_px = fast", "f.cfg:1"),
        ("NaN", "pnp_threshold_px = nan", "pnp_threshold_px"),
        ("zero seeds", "seeds.count = 0", "seed count"),
        ("absurd keypoints", "max_keypoints = 1000000000", "max_keypoints"),
        ("zero image cap", "max_image_pixels = 0", "max_image_pixels"),
        ("no `=`", "iterations 3", "f.cfg:1"),
        ("negative radius", "seeds.radius_m = -5", "radius"),
    ] {
        let mut c = LocalizerConfig::phone();
        expect_err(&format!("config: {what}"), c.apply_text(text, "f.cfg"), |e| matches!(e, Error::Parse { .. } | Error::InvalidArgument(_)), needle);
    }
    // C: sizes from other versions, unknown profiles, bad values; outputs untouched.
    let full = std::mem::size_of::<rl_localizer_config>();
    let mut buf = vec![0x5au8; full + 16];
    for (what, size, profile, st) in [
        ("newer struct", full + 8, RL_PROFILE_PHONE, RL_ERR_VERSION_MISMATCH),
        ("size cutting the models_dir pointer", 12, RL_PROFILE_PHONE, RL_ERR_VERSION_MISMATCH),
        ("size 0", 0, RL_PROFILE_PHONE, RL_ERR_VERSION_MISMATCH),
        ("unknown profile", full, 9, RL_ERR_INVALID_ARGUMENT),
    ] {
        // SAFETY: buf holds full + 16 bytes.
        let got = unsafe { rl_localizer_config_default(buf.as_mut_ptr() as *mut rl_localizer_config, size, profile) };
        expect_status(&format!("config: {what}"), got, st, "");
        assert!(buf.iter().all(|&v| v == 0x5a), "config written on failure");
    }
    let mut cfg: rl_localizer_config = unsafe { std::mem::zeroed() };
    // SAFETY: full-size struct.
    assert_eq!(unsafe { rl_localizer_config_default(&mut cfg, full, RL_PROFILE_UAV) }, RL_OK);
    assert_eq!(cfg.max_image_pixels, 100_000_000);
    for (what, edit, needle) in [
        ("NaN threshold", (|c: &mut rl_localizer_config| c.pnp_threshold_px = f64::NAN) as fn(&mut rl_localizer_config), "pnp_threshold_px"),
        ("zero seeds", |c| c.num_seeds = 0, "seed count"),
        ("absurd keypoints", |c| c.max_keypoints = u32::MAX, "max_keypoints"),
        ("unknown matcher", |c| c.fine_matcher = 7, "matcher"),
        ("inf scale", |c| c.fine_scale = f64::INFINITY, "scale"),
        ("unknown refine matcher", |c| c.refine_matcher = 5, "refine_matcher"),
        ("unknown seed scoring", |c| c.seed_scoring = -1, "seed_scoring"),
        ("NaN guided radius", |c| c.guided_radius_frac = f64::NAN, "guided_radius_frac"),
        ("brighten target out of range", |c| c.brighten_to_mean = 1.5, "brighten"),
        ("zero RANSAC iterations", |c| c.ransac_max_iterations = 0, "ransac_max_iterations"),
        ("zero learned keypoints", |c| c.learned_max_keypoints = 0, "learned_max_keypoints"),
        ("confidence 1", |c| c.ransac_confidence = 1.0, "ransac_confidence"),
        ("absurd seed count", |c| c.num_seeds = u32::MAX, "seed counts"),
        ("absurd fallback seeds", |c| c.fallback_seeds = 1 << 30, "seed counts"),
        ("fallback shrinking", |c| c.fallback_expand = 0.5, "fallback_expand"),
        ("seed stop below min_inliers", |c| c.seed_stop_inliers = 5, "seed_stop_inliers"),
        ("negative denoise sigma", |c| c.denoise_dark_sigma_px = -1.0, "denoise_dark_sigma_px"),
        ("NaN denoise sigma", |c| c.denoise_dark_sigma_px = f64::NAN, "denoise_dark_sigma_px"),
        ("NaN ground radius", |c| c.ground_radius_m = f64::NAN, "ground_radius_m"),
        ("huge ground radius", |c| c.ground_radius_m = 1e6, "ground_radius_m"),
        ("zero object height", |c| c.object_min_height_m = 0.0, "object_min_height_m"),
        ("absurd max iterations", |c| c.max_iterations = 1 << 20, "max_iterations"),
        ("negative unconverged step", |c| c.unconverged_translation_m = -1.0, "unconverged_translation_m"),
        ("NaN unconverged angle", |c| c.unconverged_rotation_deg = f64::NAN, "unconverged_rotation_deg"),
        ("absurd fine fallback seeds", |c| c.fine_fallback_seeds = u32::MAX, "fine_fallback_seeds"),
        ("tiny working size", |c| c.max_query_side_px = 10, "max_query_side_px"),
        ("retry scale above the fine one", |c| c.weak_retry_scale = 1.5, "weak_retry_scale"),
        ("NaN retry scale", |c| c.weak_retry_scale = f64::NAN, "weak_retry_scale"),
    ] {
        let mut bad = cfg;
        edit(&mut bad);
        let mut loc: *mut rl_localizer = std::ptr::null_mut();
        // SAFETY: valid config and out pointer.
        let got = unsafe { rl_localizer_new(&bad, &mut loc) };
        expect_status(&format!("localizer: {what}"), got, RL_ERR_INVALID_ARGUMENT, needle);
        assert!(loc.is_null(), "localizer written on failure");
    }
}

#[cfg(feature = "learned")]
#[test]
fn model_inputs() {
    use renderloc::localize::{Localizer, LocalizerConfig};
    let d = common::scratch("badmodel");
    let new = |dir: &Path| Localizer::from_models_dir(LocalizerConfig::phone(), dir).map(|_| ());
    expect_err("model: absent", new(&d.join("none")), |e| matches!(e, Error::Model(_)), "xfeat_backbone.onnx");
    for (what, bytes) in [("empty", Vec::new()), ("corrupt", (0..4096u32).map(|i| (i * 2654435761u32 >> 13) as u8).collect::<Vec<u8>>())] {
        let dir = d.join(what);
        std::fs::create_dir_all(&dir).expect("mkdir");
        std::fs::write(dir.join("xfeat_backbone.onnx"), &bytes).expect("write");
        std::fs::write(dir.join("xfeat_lighterglue.onnx"), &bytes).expect("write");
        expect_err(&format!("model: {what} file"), new(&dir), |e| matches!(e, Error::Model(_)), "xfeat_backbone.onnx");
        // C API, same folder.
        let mut cfg: rl_localizer_config = unsafe { std::mem::zeroed() };
        // SAFETY: full-size struct.
        assert_eq!(unsafe { rl_localizer_config_default(&mut cfg, std::mem::size_of::<rl_localizer_config>(), RL_PROFILE_PHONE) }, RL_OK);
        let dc = c(&dir);
        cfg.models_dir = dc.as_ptr();
        let mut loc: *mut rl_localizer = std::ptr::null_mut();
        // SAFETY: valid config and out pointer.
        let got = unsafe { rl_localizer_new(&cfg, &mut loc) };
        expect_status(&format!("model: {what} file"), got, RL_ERR_MODEL, "xfeat_backbone.onnx");
        assert!(loc.is_null());
    }
    // A real model with the wrong contract: the LighterGlue file where the backbone should be.
    let models = std::env::var_os("RENDERLOC_MODELS").map(PathBuf::from).unwrap_or_else(|| common::root().join("build/models"));
    let lg = models.join("xfeat_lighterglue.onnx");
    assert!(lg.is_file(), "models not found in {} (run `make models`)", models.display());
    let dir = d.join("swapped");
    std::fs::create_dir_all(&dir).expect("mkdir");
    std::fs::copy(&lg, dir.join("xfeat_backbone.onnx")).expect("copy");
    std::fs::copy(&lg, dir.join("xfeat_lighterglue.onnx")).expect("copy");
    expect_err("model: wrong contract", new(&dir), |e| matches!(e, Error::Unsupported(_)), "Expected input `image`");
}

#[cfg(feature = "learned")]
#[test]
fn localize_call_inputs() {
    use renderloc::features::{ImageView, PixelFormat};
    use renderloc::localize::{Localizer, LocalizerConfig};
    let d = common::scratch("badlocalize");
    let quad = write(&d, "quad.obj", "v -50 -50 0\nv 50 -50 0\nv 50 50 0\nv -50 50 0\nf 1 2 3\nf 1 3 4\n".as_bytes());
    let map = Map::load(&quad, &MapOptions::default()).expect("map");
    let models = std::env::var_os("RENDERLOC_MODELS").map(PathBuf::from).unwrap_or_else(|| common::root().join("build/models"));
    let mut cfg = LocalizerConfig::phone();
    cfg.max_image_pixels = 64 * 48 - 1;
    let mut loc = Localizer::from_models_dir(cfg, &models).expect("localizer");
    let cam = Camera::parse("PINHOLE 64 48 50 50 32 24").expect("camera");
    let px = vec![90u8; 64 * 48 * 3];
    let view = ImageView::new(&px, 64, 48, 192, PixelFormat::Rgb8).expect("view");
    let prior = renderloc::Pose::from_wxyz([0.5, -0.5, 0.5, -0.5], [0.0, 0.0, 0.0]).expect("pose");
    expect_err("localize: over max_image_pixels", loc.localize(&map, &view, &cam, &prior), |e| matches!(e, Error::ResourceLimit(_)), "max_image_pixels");
    loc.set_config(LocalizerConfig::phone()).expect("config");
    // A blank query is not an error: an outcome saying why.
    let r = loc.localize(&map, &view, &cam, &prior).expect("blank query localizes to an outcome");
    assert!(r.outcome.is_err() && r.pose().is_none(), "a blank image must not be localized");
    let far = renderloc::Pose::from_center(&prior.q, &nalgebra::Vector3::new(1e6, 0.0, 1.5));
    expect_err("localize: prior outside the map", loc.localize(&map, &view, &cam, &far), |e| matches!(e, Error::PriorOutsideMap(_)), "");
    let small = Camera::parse("PINHOLE 32 24 25 25 16 12").expect("camera");
    expect_err("localize: image size differs from intrinsics", loc.localize(&map, &view, &small, &prior), |e| matches!(e, Error::InvalidArgument(_)), "differs from its intrinsics");
    // The prior's accuracy: checked before any work; a prior outside even the widened search is
    // still outside the map.
    use renderloc::localize::PriorAccuracy;
    for (h, d, needle) in [(f64::NAN, 10.0, "horizontal_m"), (5.0, -1.0, "heading_deg"), (1e9, 10.0, "horizontal_m"), (5.0, f64::INFINITY, "heading_deg")] {
        let acc = PriorAccuracy { horizontal_m: h, heading_deg: d };
        expect_err(&format!("localize: accuracy ({h}, {d})"), loc.localize_with_accuracy(&map, &view, &cam, &prior, &acc), |e| matches!(e, Error::InvalidArgument(_)), needle);
    }
    let acc = PriorAccuracy { horizontal_m: 20.0, heading_deg: 40.0 };
    expect_err("localize: prior outside the widened search", loc.localize_with_accuracy(&map, &view, &cam, &far, &acc), |e| matches!(e, Error::PriorOutsideMap(_)), "");
    let r = loc.localize_with_accuracy(&map, &view, &cam, &prior, &acc).expect("blank query with an accuracy localizes to an outcome");
    assert!(r.outcome.is_err() && r.pose().is_none(), "a blank image must not be localized");
}
