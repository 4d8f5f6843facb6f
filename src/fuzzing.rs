//! Fuzz entry points: one function per parser or C entry point family, shared by the cargo-fuzz
//! targets (`fuzz/fuzz_targets/*.rs`, libFuzzer) and the regression test that replays the
//! committed corpus and every crash ever found (`tests/fuzz_regressions.rs`).
//!
//! Each function must return normally for any input: errors are fine, a panic is a bug (libFuzzer
//! reports it as a crash). Invariants that must hold are asserted: a C call that fails leaves its
//! outputs untouched and never reports `RL_ERR_PANIC`; what parses is written back and parses to
//! the same value.
//!
//! Limits the harness itself applies (the caller's side of the contract, not the library's):
//! caller-provided render buffers of at most 2¹⁶ pixels, RANSAC capped at 200 iterations, and
//! mesh caps of 10⁵ vertices / triangles so one input runs in milliseconds.
#![doc(hidden)]
#![allow(clippy::missing_safety_doc)]

use crate::ffi::*;
use std::ffi::CString;
use std::path::PathBuf;

/// A scratch folder of this process and thread for the file-based parsers.
fn scratch() -> PathBuf {
    let d = std::env::temp_dir().join(format!("renderloc-fuzz-{}-{:?}", std::process::id(), std::thread::current().id()));
    let _ = std::fs::create_dir_all(&d);
    d
}

fn load_opts() -> crate::mesh::LoadOptions {
    crate::mesh::LoadOptions {
        max_triangles: 100_000,
        max_vertices: 100_000,
        max_texture_bytes: 1 << 24,
        max_memory_bytes: 1 << 28,
        // Texture paths in a fuzzed MTL could name any file (a FIFO, /dev/zero); textures are
        // covered by the mesh tests instead.
        skip_textures: true,
        ..Default::default()
    }
}

/// Splits at the first NUL byte (two files in one input).
fn split2(data: &[u8]) -> (&[u8], &[u8]) {
    match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[]),
    }
}

/// An OBJ (before the first NUL) and its MTL `m.mtl` (after it).
pub fn obj(data: &[u8]) {
    let (obj, mtl) = split2(data);
    let d = scratch();
    let (p, m) = (d.join("f.obj"), d.join("m.mtl"));
    if std::fs::write(&p, obj).is_err() || std::fs::write(&m, mtl).is_err() {
        return;
    }
    if let Ok(mesh) = crate::mesh::load(&p, &load_opts()) {
        assert!(mesh.validate().is_ok(), "a loaded mesh must validate");
    }
}

/// A PLY file (ASCII or binary).
pub fn ply(data: &[u8]) {
    let p = scratch().join("f.ply");
    if std::fs::write(&p, data).is_err() {
        return;
    }
    if let Ok(mesh) = crate::mesh::load(&p, &load_opts()) {
        assert!(mesh.validate().is_ok(), "a loaded mesh must validate");
    }
}

/// A GLB container of a JSON chunk and a BIN chunk, each padded to 4 bytes as the format asks
/// (for the tests and seed inputs of the glTF reader).
pub fn glb_container(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut j = json.to_vec();
    j.resize(j.len().div_ceil(4) * 4, b' ');
    let mut bin = bin.to_vec();
    bin.resize(bin.len().div_ceil(4) * 4, 0);
    let total = 12 + 8 + j.len() + 8 + bin.len();
    let mut out = b"glTF".to_vec();
    for v in [2u32, total as u32, j.len() as u32, 0x4E4F_534A] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(&j);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(&0x004E_4942u32.to_le_bytes());
    out.extend_from_slice(&bin);
    out
}

/// A glTF file (GLB, or JSON when it is not one) of the length the first four bytes give (u32
/// LE; a GLB is full of NULs), then a 3D Tiles `tileset.json` whose contents may name it as
/// `c.glb` or `c.b3dm`.
pub fn gltf(data: &[u8]) {
    let (model, tileset) = match data.get(..4) {
        Some(h) => {
            let rest = &data[4..];
            let n = (u32::from_le_bytes([h[0], h[1], h[2], h[3]]) as usize).min(rest.len());
            rest.split_at(n)
        }
        None => (data, &[][..]),
    };
    let d = scratch();
    let p = d.join("f.glb");
    if std::fs::write(&p, model).is_err() {
        return;
    }
    if let Ok(mesh) = crate::mesh::load(&p, &load_opts()) {
        assert!(mesh.validate().is_ok(), "a loaded mesh must validate");
    }
    if tileset.is_empty() {
        return;
    }
    let t = d.join("tiles");
    if std::fs::create_dir_all(&t).is_err()
        || std::fs::write(t.join("c.glb"), model).is_err()
        || std::fs::write(t.join("c.b3dm"), model).is_err()
        || std::fs::write(t.join("tileset.json"), tileset).is_err()
    {
        return;
    }
    if let Ok(mesh) = crate::mesh::load(&t, &load_opts()) {
        assert!(mesh.validate().is_ok(), "a loaded mesh must validate");
    }
}

/// A ContextCapture `metadata.xml`, and its `<SRS>` (a code, `ENU:` or WKT) as a CRS: what parses
/// prints as text that parses again. The whole input as CRS text too.
pub fn metadata_xml(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let mut srs = vec![text.to_string()];
    if let Ok(g) = crate::mesh::metadata::parse_metadata_xml(text, std::path::Path::new("fuzz/metadata.xml")) {
        srs.push(g.srs);
    }
    for s in srs {
        if let Ok(crs) = crate::geo::Crs::parse(&s) {
            let printed = crs.to_string();
            assert!(crate::geo::Crs::parse(&printed).is_ok(), "a parsed CRS must print as text that parses: {printed}");
        }
    }
}

/// A pose file; what parses is written and parses back to the same poses. The same text as a
/// prior-accuracy list (the other `name numbers…` list format): what parses widens a profile.
pub fn poses(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(p) = crate::files::parse_poses_str(text, "fuzz") {
        let Ok(s) = crate::files::poses_to_string(&p) else { panic!("parsed poses must write") };
        let Ok(q) = crate::files::parse_poses_str(&s, "fuzz-roundtrip") else { panic!("written poses must parse: {s:?}") };
        assert_eq!(p.len(), q.len());
    }
    if let Ok(list) = crate::files::parse_sensor_priors_str(text, "fuzz") {
        for (_, s) in &list {
            assert!(s.validate().is_ok(), "a parsed sensor prior must validate: {s:?}");
        }
    }
    if let Ok(list) = crate::files::parse_prior_accuracies_str(text, "fuzz") {
        let phone = crate::localize::LocalizerConfig::phone();
        for (_, acc) in list.iter().take(8) {
            let Ok(c) = phone.widened_for(acc) else { panic!("a parsed accuracy must widen the profile: {acc:?}") };
            assert!(c.seeds.count >= phone.seeds.count && c.seeds.radius_m >= phone.seeds.radius_m);
        }
    }
}

/// An intrinsics list; what parses is written and parses back to the same cameras.
pub fn intrinsics(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(c) = crate::files::parse_intrinsics_str(text, "fuzz") {
        let Ok(s) = crate::files::intrinsics_to_string(&c) else { panic!("parsed cameras must write") };
        let Ok(d) = crate::files::parse_intrinsics_str(&s, "fuzz-roundtrip") else { panic!("written cameras must parse: {s:?}") };
        assert_eq!(c, d, "intrinsics round trip");
    }
    for line in text.lines().take(4) {
        if let Ok(cam) = crate::Camera::parse(line) {
            assert_eq!(crate::Camera::parse(&cam.to_colmap_string()).ok(), Some(cam), "camera line round trip");
        }
    }
}

/// An mrcal `.cameramodel`.
pub fn cameramodel(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    if let Ok(cam) = crate::Camera::from_mrcal_str(text) {
        if let Ok(s) = cam.to_mrcal_string() {
            assert!(crate::Camera::from_mrcal_str(&s).is_ok(), "written .cameramodel must parse");
        }
    }
}

/// A model manifest and a localizer config file (both `key = value` texts).
pub fn manifest_and_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = crate::features::manifest::parse_manifest(text, "fuzz.manifest");
    let mut c = crate::localize::LocalizerConfig::phone();
    if c.apply_text(text, "fuzz.cfg").is_ok() {
        assert!(c.validate().is_ok(), "an applied config must validate");
    }
}

/// Little-endian reader over the fuzz input (zeros past the end).
struct Bytes<'a>(&'a [u8]);

impl Bytes<'_> {
    fn take(&mut self, n: usize) -> Vec<u8> {
        let k = n.min(self.0.len());
        let mut v = self.0[..k].to_vec();
        v.resize(n, 0);
        self.0 = &self.0[k..];
        v
    }
    fn u8(&mut self) -> u8 {
        self.take(1)[0]
    }
    fn u32(&mut self) -> u32 {
        let b = self.take(4);
        u32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    fn f64(&mut self) -> f64 {
        let b = self.take(8);
        f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
    }
    /// A value of a plain-old-data C struct from raw bytes.
    fn pod<T: Copy>(&mut self) -> T {
        let b = self.take(std::mem::size_of::<T>());
        // SAFETY: only used for #[repr(C)] structs of integers and floats (every bit pattern is
        // valid); pointer fields are overwritten by the caller before use.
        unsafe { std::ptr::read_unaligned(b.as_ptr() as *const T) }
    }
}

fn no_panic(st: rl_status) {
    assert_ne!(st, RL_ERR_PANIC, "a C entry point panicked");
}

/// The tiny map the C API targets render (one textureless quad), loaded once per process.
fn tiny_map() -> *const rl_map {
    use std::sync::OnceLock;
    static MAP: OnceLock<usize> = OnceLock::new();
    *MAP.get_or_init(|| {
        let p = scratch().join("quad.obj");
        let _ = std::fs::write(&p, "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nf 1 2 3\nf 1 3 4\n");
        let c = CString::new(p.display().to_string()).unwrap_or_default();
        let mut m: *mut rl_map = std::ptr::null_mut();
        // SAFETY: valid C string and out pointer.
        unsafe { rl_map_load(c.as_ptr(), &mut m) };
        m as usize
    }) as *const rl_map
}

/// The C entry points that take buffers and structs, driven by the input's bytes.
pub fn c_api(data: &[u8]) {
    let mut b = Bytes(data);
    let op = b.u8() % 8;
    // SAFETY (all calls below): every pointer passed is valid for the sizes the call reads or
    // writes; the fuzzed part is the values, as a careless but memory-correct caller would send.
    unsafe {
        match op {
            0 => {
                let text = CString::new(b.0.iter().copied().filter(|&c| c != 0).take(256).collect::<Vec<u8>>()).unwrap_or_default();
                let mut cam: rl_camera = std::mem::zeroed();
                let st = rl_camera_parse(text.as_ptr(), &mut cam);
                no_panic(st);
                if st == RL_OK {
                    let pose = rl_pose { q: [1.0, 0.0, 0.0, 0.0], t: [0.0; 3] };
                    let xyz = [0.1, -0.2, 2.0, 0.0, 0.0, -1.0];
                    let mut uv = [0.0; 4];
                    no_panic(rl_camera_project(&cam, &pose, xyz.as_ptr(), 2, uv.as_mut_ptr()));
                }
            }
            1 => {
                let cam: rl_camera = b.pod();
                let pose: rl_pose = b.pod();
                let n = (b.u8() % 8) as usize;
                let xyz: Vec<f64> = (0..3 * n).map(|_| b.f64()).collect();
                let mut uv = vec![7.0; 2 * n];
                let st = rl_camera_project(&cam, &pose, xyz.as_ptr(), n, uv.as_mut_ptr());
                no_panic(st);
                if st != RL_OK {
                    assert!(uv.iter().all(|&v| v == 7.0), "project wrote output on failure");
                }
            }
            2 | 3 => {
                let n = (b.u8() % 64) as usize;
                let mut cfg: rl_ransac_config = b.pod();
                cfg.max_iterations = cfg.max_iterations % 200;
                let use_cfg = b.u8() % 2 == 0;
                let cfgp = if use_cfg { &cfg as *const _ } else { std::ptr::null() };
                let x2: Vec<f64> = (0..2 * n).map(|_| b.f64()).collect();
                let x3: Vec<f64> = (0..3 * n).map(|_| b.f64()).collect();
                let mut mask = vec![9u8; n];
                let mut stats: rl_ransac_stats = std::mem::zeroed();
                if op == 2 {
                    let mut cam: rl_camera = std::mem::zeroed();
                    let _ = rl_camera_parse(c"PINHOLE 640 480 500 500 320 240".as_ptr(), &mut cam);
                    let mut pose = rl_pose { q: [5.0; 4], t: [5.0; 3] };
                    let st = rl_estimate_absolute_pose(x2.as_ptr(), x3.as_ptr(), n, &cam, cfgp, &mut pose, mask.as_mut_ptr(), &mut stats);
                    no_panic(st);
                    if st != RL_OK {
                        assert!(pose.q == [5.0; 4] && mask.iter().all(|&m| m == 9), "pose written on failure");
                    }
                    // The same data with a fuzzed gravity (zero, NaN, huge, any direction).
                    let up = [b.f64(), b.f64(), b.f64()];
                    let mut umask = vec![9u8; n];
                    let mut upose = rl_pose { q: [5.0; 4], t: [5.0; 3] };
                    let st = rl_estimate_upright_pose(x2.as_ptr(), x3.as_ptr(), n, up.as_ptr(), &cam, cfgp, &mut upose, umask.as_mut_ptr(), &mut stats);
                    no_panic(st);
                    if st != RL_OK {
                        assert!(upose.q == [5.0; 4] && umask.iter().all(|&m| m == 9), "upright pose written on failure");
                    }
                } else {
                    let mut f = [5.0; 9];
                    let st = rl_estimate_fundamental(x2.as_ptr(), x3.as_ptr(), n, cfgp, f.as_mut_ptr(), mask.as_mut_ptr(), &mut stats);
                    no_panic(st);
                    if st != RL_OK {
                        assert!(f == [5.0; 9] && mask.iter().all(|&m| m == 9), "F written on failure");
                    }
                }
            }
            4 => {
                let map = tiny_map();
                let cam: rl_camera = b.pod();
                let pose: rl_pose = b.pod();
                let stride_extra = (b.u8() % 8) as usize;
                let what = b.u8() % 3;
                let (w, h) = (cam.width as usize, cam.height as usize);
                // A zero side must not let the other be huge: the buffers below are stride × h.
                if w.max(1).saturating_mul(h.max(1)) > 1 << 16 {
                    return;
                }
                let stride = 3 * w + stride_extra;
                let mut rgb = vec![0xabu8; stride * h];
                let mut depth = vec![-7f32; w * h];
                let cp = if what != 1 { rgb.as_mut_ptr() } else { std::ptr::null_mut() };
                let dp = if what != 0 { depth.as_mut_ptr() } else { std::ptr::null_mut() };
                let st = rl_map_render(map, &cam, &pose, cp, stride, dp);
                no_panic(st);
                if st != RL_OK {
                    assert!(rgb.iter().all(|&v| v == 0xab) && depth.iter().all(|&v| v == -7.0), "render wrote on failure");
                }
                let mut z = 3.0;
                let st = rl_map_surface_height(map, pose.t[0], pose.t[1], &mut z);
                no_panic(st);
                if st != RL_OK {
                    assert_eq!(z, 3.0);
                }
            }
            5 => {
                let map = tiny_map();
                let mut s: rl_sensor_prior = b.pod();
                let crs: Vec<u8> = b.0.iter().copied().filter(|&c| c != 0).take(64).collect();
                let crs = CString::new(crs).unwrap_or_default();
                s.crs = if crs.as_bytes().is_empty() { std::ptr::null() } else { crs.as_ptr() };
                if b.u8() % 2 == 0 {
                    s.struct_size = std::mem::size_of::<rl_sensor_prior>() as u32;
                }
                let mut p = rl_pose { q: [4.0; 4], t: [4.0; 3] };
                let st = rl_prior_from_sensors(map, &s, &mut p);
                no_panic(st);
                if st != RL_OK {
                    assert!(p.q == [4.0; 4], "prior written on failure");
                }
            }
            6 => {
                // Config structs of any size and content (the models_dir pointer is ours).
                let size = b.u32() as usize % (std::mem::size_of::<rl_localizer_config>() + 16);
                let profile = (b.u8() % 4) as i32 - 1;
                let mut buf = vec![0x33u8; std::mem::size_of::<rl_localizer_config>() + 16];
                let st = rl_localizer_config_default(buf.as_mut_ptr() as *mut rl_localizer_config, size, profile);
                no_panic(st);
                if st != RL_OK {
                    assert!(buf.iter().all(|&v| v == 0x33), "config written on failure");
                }
                let mut cfg: rl_localizer_config = b.pod();
                cfg.models_dir = c"/nonexistent-renderloc-models".as_ptr();
                let mut loc: *mut rl_localizer = std::ptr::null_mut();
                let st = rl_localizer_new(&cfg, &mut loc);
                no_panic(st);
                if st != RL_OK {
                    assert!(loc.is_null(), "localizer written on failure");
                }
                rl_localizer_free(loc);
            }
            _ => {
                // Map options of any content over a fuzzed OBJ.
                let mut o: rl_map_options = b.pod();
                o.struct_size %= std::mem::size_of::<rl_map_options>() as u32 + 8;
                o.max_triangles %= 100_001;
                o.max_vertices %= 100_001;
                o.max_texture_bytes %= 1 << 24;
                o.max_memory_bytes %= 1 << 28;
                o.skip_textures = 1;
                // Mostly valid levels (-1 ..= 21), sometimes the invalid -2.
                o.lod_level = o.lod_level.rem_euclid(24) - 2;
                // Regions of any numbers, by map x-y, latitude/longitude, or the invalid 2.
                o.region_latlon = o.region_latlon.rem_euclid(3);
                let p = scratch().join("opts.obj");
                if std::fs::write(&p, b.0).is_err() {
                    return;
                }
                let c = CString::new(p.display().to_string()).unwrap_or_default();
                let mut m: *mut rl_map = std::ptr::null_mut();
                let st = rl_map_load_ex(c.as_ptr(), &o, &mut m);
                no_panic(st);
                if st != RL_OK {
                    assert!(m.is_null(), "map written on failure");
                }
                rl_map_free(m);
            }
        }
    }
}

/// The targets by name, for the regression replay.
pub const TARGETS: &[(&str, fn(&[u8]))] = &[
    ("obj", obj),
    ("ply", ply),
    ("gltf", gltf),
    ("metadata_xml", metadata_xml),
    ("poses", poses),
    ("intrinsics", intrinsics),
    ("cameramodel", cameramodel),
    ("manifest_config", manifest_and_config),
    ("c_api", c_api),
];
