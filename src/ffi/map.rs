//! Maps through the C ABI: load, render, surface height, priors from sensors.

use super::*;
use crate::geo::prior::{prior_pose, PriorKind, SensorPrior};
use crate::mesh::{LodSelection, Region, RegionCentre};
use crate::render::{Map, MapOptions, RenderRequest};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

/// A loaded map (mesh + BVH + textures). Immutable after load: share one `rl_map` between any
/// number of threads and localizers.
pub struct rl_map {
    pub(crate) inner: Map,
}

/// Limits and options of [`rl_map_load_ex`]. Initialise with [`rl_map_options_default`].
/// `struct_size` lets the struct grow: fields beyond an older caller's size take defaults.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_map_options {
    /// `sizeof(rl_map_options)` as the caller compiled it (set by the default initialiser).
    pub struct_size: u32,
    /// 1: a missing or undecodable texture is an error (default 0: diffuse-colour fallback).
    pub strict_textures: i32,
    /// Most triangles the map may have (`RL_ERR_RESOURCE_LIMIT` beyond).
    pub max_triangles: u64,
    /// Most vertices the map may have.
    pub max_vertices: u64,
    /// Most decoded texture bytes (RGB8).
    pub max_texture_bytes: u64,
    /// Memory budget in bytes for the whole map, BVH included; 0: three quarters of the
    /// machine's available memory. Checked before allocating, so a huge map fails fast.
    pub max_memory_bytes: u64,
    /// 1: do not decode textures (renders use diffuse colours).
    pub skip_textures: i32,
    /// 1 (default): rays from a camera inside a closed, consistently wound part of the mesh (a
    /// tree crown modelled as a blob) pass out through its walls; 0: they stop on the inside.
    /// Appended in 0.3.5 (it sits in what was the struct's tail padding: a caller of 0.3.4 that
    /// zero-filled the struct instead of calling `rl_map_options_default` gets 0).
    pub exit_solids: i32,
    /// Level of detail of a tile folder whose files are ContextCapture LOD nodes
    /// (`Tile_*_L<level>_<key>.obj`) or of a 3D Tiles tileset (level = depth in the tile tree,
    /// the root 1): 0 (default) the finest (each branch's last node), L > 0 the finest nodes at
    /// or coarser than level L, -1 every file. Appended in 0.3.15.
    pub lod_level: i32,
    /// Textures with a longer side above this are halved (2×2 means) at load until it fits,
    /// each halving a quarter of their memory; 0 (default): full resolution. Appended in 0.3.15.
    pub max_texture_side_px: u32,
    /// Load only the map within `region_radius_m` metres (horizontally) of (`region_x`,
    /// `region_y`): map x-y, or latitude, longitude (degrees, through the map's georeference)
    /// when `region_latlon` is 1. Tileset tiles outside are not read, other triangles are dropped,
    /// textures only they use are not decoded. `region_radius_m` 0 (default): the whole map.
    /// Appended in 0.3.16.
    pub region_x: f64,
    pub region_y: f64,
    pub region_radius_m: f64,
    pub region_latlon: i32,
}

fn map_options_from(o: &MapOptions) -> rl_map_options {
    rl_map_options {
        struct_size: std::mem::size_of::<rl_map_options>() as u32,
        strict_textures: o.load.strict_textures as i32,
        max_triangles: o.load.max_triangles as u64,
        max_vertices: o.load.max_vertices as u64,
        max_texture_bytes: o.load.max_texture_bytes as u64,
        max_memory_bytes: o.load.max_memory_bytes as u64,
        skip_textures: o.load.skip_textures as i32,
        exit_solids: o.exit_solids as i32,
        lod_level: match o.load.lod {
            LodSelection::Finest => 0,
            LodSelection::UpToLevel(l) => i32::try_from(l).unwrap_or(i32::MAX),
            LodSelection::AllFiles => -1,
        },
        max_texture_side_px: o.load.max_texture_side_px,
        region_x: match o.load.region.map(|r| r.centre) {
            Some(RegionCentre::Map { x, .. }) => x,
            Some(RegionCentre::Geodetic { lat_deg, .. }) => lat_deg,
            None => 0.0,
        },
        region_y: match o.load.region.map(|r| r.centre) {
            Some(RegionCentre::Map { y, .. }) => y,
            Some(RegionCentre::Geodetic { lon_deg, .. }) => lon_deg,
            None => 0.0,
        },
        region_radius_m: o.load.region.map_or(0.0, |r| r.radius_m),
        region_latlon: i32::from(matches!(o.load.region.map(|r| r.centre), Some(RegionCentre::Geodetic { .. }))),
    }
}

/// Fills `*options` with the defaults; `size` is `sizeof(rl_map_options)` as the caller knows it
/// (only that many bytes are written).
#[no_mangle]
pub unsafe extern "C" fn rl_map_options_default(options: *mut rl_map_options, size: usize) -> rl_status {
    guard(|| {
        if options.is_null() {
            return err(RL_ERR_NULL_POINTER, "options is NULL");
        }
        let ours = std::mem::size_of::<rl_map_options>();
        if size < 4 || size > ours {
            return err(RL_ERR_VERSION_MISMATCH, format!("options size {size}: this renderloc knows sizes 4..={ours}"));
        }
        let mut v = map_options_from(&MapOptions::default());
        v.struct_size = size as u32;
        std::ptr::copy_nonoverlapping(&v as *const _ as *const u8, options as *mut u8, size);
        Ok(())
    })
}

/// Loads a map like [`rl_map_load`] with explicit limits (`options` NULL: defaults).
#[no_mangle]
pub unsafe extern "C" fn rl_map_load_ex(path: *const c_char, options: *const rl_map_options, out: *mut *mut rl_map) -> rl_status {
    guard(|| {
        let p = arg_str(path, "path")?;
        let out = arg_mut(out, "out")?;
        let mut mo = MapOptions::default();
        if !options.is_null() {
            let size = *(options as *const u32) as usize;
            let ours = std::mem::size_of::<rl_map_options>();
            if !(4..=ours).contains(&size) {
                return err(RL_ERR_VERSION_MISMATCH, format!("rl_map_options.struct_size {size}: this renderloc knows sizes 4..={ours}"));
            }
            let mut o = map_options_from(&mo);
            std::ptr::copy_nonoverlapping(options as *const u8, &mut o as *mut _ as *mut u8, size);
            let cap = |v: u64| usize::try_from(v).unwrap_or(usize::MAX);
            mo.load.strict_textures = o.strict_textures != 0;
            mo.load.max_triangles = cap(o.max_triangles);
            mo.load.max_vertices = cap(o.max_vertices);
            mo.load.max_texture_bytes = cap(o.max_texture_bytes);
            mo.load.max_memory_bytes = cap(o.max_memory_bytes);
            mo.load.skip_textures = o.skip_textures != 0;
            mo.exit_solids = o.exit_solids != 0;
            mo.load.max_texture_side_px = o.max_texture_side_px;
            mo.load.region = match (o.region_radius_m, o.region_latlon) {
                (r, _) if r == 0.0 => None,
                (r, 0) => Some(Region { centre: RegionCentre::Map { x: o.region_x, y: o.region_y }, radius_m: r }),
                (r, 1) => Some(Region { centre: RegionCentre::Geodetic { lat_deg: o.region_x, lon_deg: o.region_y }, radius_m: r }),
                (_, v) => return err(RL_ERR_INVALID_ARGUMENT, format!("rl_map_options.region_latlon {v}: 0 (map x-y) or 1 (latitude, longitude)")),
            };
            mo.load.lod = match o.lod_level {
                0 => LodSelection::Finest,
                -1 => LodSelection::AllFiles,
                l if l > 0 => LodSelection::UpToLevel(l as u32),
                l => return err(RL_ERR_INVALID_ARGUMENT, format!("rl_map_options.lod_level {l}: 0 (finest), a level > 0 or -1 (every file)")),
            };
        }
        let map = Map::load(std::path::Path::new(p), &mo)?;
        *out = Box::into_raw(Box::new(rl_map { inner: map }));
        Ok(())
    })
}

/// Loads a map: a mesh file (`.obj` + MTL + textures, `.ply`, `.glb`, `.gltf`), a 3D Tiles
/// `tileset.json` (or a folder holding one; an Earth-centred tileset is placed in a local ENU
/// frame) or a tile folder, with an optional ContextCapture `metadata.xml` beside it. `*out` is
/// set only on success.
#[no_mangle]
pub unsafe extern "C" fn rl_map_load(path: *const c_char, out: *mut *mut rl_map) -> rl_status {
    guard(|| {
        let p = arg_str(path, "path")?;
        let out = arg_mut(out, "out")?;
        let map = Map::load(std::path::Path::new(p), &MapOptions::default())?;
        *out = Box::into_raw(Box::new(rl_map { inner: map }));
        Ok(())
    })
}

/// Frees a map (NULL is a no-op). No localizer may use it afterwards.
#[no_mangle]
pub unsafe extern "C" fn rl_map_free(map: *mut rl_map) {
    if !map.is_null() {
        let _ = catch_unwind(AssertUnwindSafe(|| drop(Box::from_raw(map))));
    }
}

/// Number of triangles and world-coordinate bounds (`lo[3]`, `hi[3]`, map CRS) of a map. Any
/// output pointer may be NULL.
#[no_mangle]
pub unsafe extern "C" fn rl_map_info(map: *const rl_map, num_triangles: *mut u64, lo: *mut f64, hi: *mut f64) -> rl_status {
    guard(|| {
        let m = &arg(map, "map")?.inner;
        let (l, h) = m.bounds();
        if !num_triangles.is_null() {
            *num_triangles = m.mesh().num_triangles() as u64;
        }
        if !lo.is_null() {
            std::ptr::copy_nonoverlapping(l.as_ptr(), lo, 3);
        }
        if !hi.is_null() {
            std::ptr::copy_nonoverlapping(h.as_ptr(), hi, 3);
        }
        Ok(())
    })
}

/// Renders the map at `camera` and `pose` (world-to-camera). `color` (RGB8, rows of
/// `color_stride_bytes` ≥ 3·width) and `depth` (float32 z-depth in metres, NaN where nothing is
/// hit, `width·height` values) are optional (NULL to skip) but not both; buffers are written only
/// on success.
#[no_mangle]
pub unsafe extern "C" fn rl_map_render(
    map: *const rl_map,
    camera: *const rl_camera,
    pose: *const rl_pose,
    color: *mut u8,
    color_stride_bytes: usize,
    depth: *mut f32,
) -> rl_status {
    guard(|| {
        let m = &arg(map, "map")?.inner;
        let cam = arg(camera, "camera")?.to_camera()?;
        let pose = arg(pose, "pose")?.to_pose()?;
        if color.is_null() && depth.is_null() {
            return err(RL_ERR_NULL_POINTER, "color and depth are both NULL: nothing to render");
        }
        let (w, h) = (cam.width as usize, cam.height as usize);
        if !color.is_null() && color_stride_bytes < 3 * w {
            return err(RL_ERR_INVALID_ARGUMENT, format!("color_stride_bytes {color_stride_bytes} < 3·width = {}", 3 * w));
        }
        let req = RenderRequest { color: !color.is_null(), depth: !depth.is_null(), ..RenderRequest::default() };
        let r = m.render(&cam, &pose, &req)?;
        if !color.is_null() {
            for y in 0..h {
                std::ptr::copy_nonoverlapping(r.color[y * 3 * w..].as_ptr(), color.add(y * color_stride_bytes), 3 * w);
            }
        }
        if !depth.is_null() {
            std::ptr::copy_nonoverlapping(r.depth.as_ptr(), depth, w * h);
        }
        Ok(())
    })
}

/// Height of the map surface under (x, y) (map CRS), by a vertical ray. `RL_ERR_OUTSIDE_MAP` when
/// there is no surface there.
#[no_mangle]
pub unsafe extern "C" fn rl_map_surface_height(map: *const rl_map, x: f64, y: f64, z_out: *mut f64) -> rl_status {
    guard(|| {
        let m = &arg(map, "map")?.inner;
        let out = arg_mut(z_out, "z_out")?;
        if !(x.is_finite() && y.is_finite()) {
            return err(RL_ERR_INVALID_ARGUMENT, format!("x, y must be finite, got {x}, {y}"));
        }
        match m.surface_height(x, y)? {
            Some(z) => {
                *out = z;
                Ok(())
            }
            None => err(RL_ERR_OUTSIDE_MAP, format!("no map surface under ({x}, {y})")),
        }
    })
}

/// Sensor readings for a prior. Fields with a `has_` flag are optional.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct rl_sensor_prior {
    /// Must be `sizeof(rl_sensor_prior)`.
    pub struct_size: u32,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub has_altitude: i32,
    /// Ellipsoidal height (WGS84 / CGCS2000), metres.
    pub altitude_m: f64,
    /// Compass heading, degrees clockwise from true north.
    pub heading_deg: f64,
    /// 1: use `gravity` (device frame, specific force pointing up at rest); 0: use pitch/roll.
    pub has_gravity: i32,
    pub gravity: [f64; 3],
    pub pitch_deg: f64,
    pub roll_deg: f64,
    /// Device-to-camera mounting rotation (w, x, y, z); all zeros means identity.
    pub device_to_camera: [f64; 4],
    /// 0: phone (height = map surface + `height_above_ground_m`); 1: UAV (altitude kept).
    pub kind: i32,
    pub height_above_ground_m: f64,
    /// The map's CRS as text ("EPSG:32650", "ENU:lat,lon,h", or WKT1 / ESRI / WKT2 text of a
    /// Transverse Mercator or Lambert Conic Conformal CRS, since 0.4.0); NULL: the map's own
    /// georeference (metadata.xml SRS, an Earth-centred tileset's frame).
    pub crs: *const c_char,
}

/// A prior pose (world-to-camera, map CRS) from GPS, compass and gravity (or pitch and roll).
#[no_mangle]
pub unsafe extern "C" fn rl_prior_from_sensors(map: *const rl_map, sensors: *const rl_sensor_prior, out: *mut rl_pose) -> rl_status {
    guard(|| {
        let m = &arg(map, "map")?.inner;
        let s = arg(sensors, "sensors")?;
        let out = arg_mut(out, "out")?;
        if s.struct_size as usize != std::mem::size_of::<rl_sensor_prior>() {
            return err(RL_ERR_VERSION_MISMATCH, format!("rl_sensor_prior.struct_size {} != {}", s.struct_size, std::mem::size_of::<rl_sensor_prior>()));
        }
        let crs_text = if s.crs.is_null() { None } else { Some(arg_str(s.crs, "crs")?.to_string()) };
        // The map's own georeference unless one is given (an empty `<SRS>` is none).
        let crs = crate::localize::map_crs(m, crs_text.as_deref())?;
        let d = s.device_to_camera;
        let mount = if d.iter().all(|v| *v == 0.0) {
            UnitQuaternion::identity()
        } else {
            crate::error::ensure_finite("device_to_camera", &d)?;
            UnitQuaternion::from_quaternion(Quaternion::new(d[0], d[1], d[2], d[3]))
        };
        let sp = SensorPrior {
            latitude_deg: s.latitude_deg,
            longitude_deg: s.longitude_deg,
            altitude_m: (s.has_altitude != 0).then_some(s.altitude_m),
            heading_deg: s.heading_deg,
            gravity: (s.has_gravity != 0).then_some(s.gravity),
            pitch_deg: (s.has_gravity == 0).then_some(s.pitch_deg),
            roll_deg: (s.has_gravity == 0).then_some(s.roll_deg),
            device_to_camera: mount,
        };
        let kind = match s.kind {
            0 => PriorKind::Phone { height_above_ground_m: s.height_above_ground_m },
            1 => PriorKind::Uav,
            k => return err(RL_ERR_INVALID_ARGUMENT, format!("unknown prior kind {k}")),
        };
        // Map world coordinates are the map CRS coordinates, so no extra origin.
        let p = prior_pose(&sp, &crs, Vector3::zeros(), kind, &|x, y| m.surface_height(x, y))?;
        *out = rl_pose::from_pose(&p);
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Loads `path` by `rl_map_load_ex` with the default options as `set` changes them; the
    /// status and the map's triangles / solid triangles (`None`: no map, checked NULL).
    fn load_ex(path: &std::path::Path, set: impl FnOnce(&mut rl_map_options)) -> (rl_status, Option<(usize, usize)>) {
        let path = std::ffi::CString::new(path.to_str().unwrap()).unwrap();
        let mut o: rl_map_options = unsafe { std::mem::zeroed() };
        // SAFETY: `o` is a whole rl_map_options; `path` is a C string; `m` receives the map.
        unsafe {
            assert_eq!(rl_map_options_default(&mut o, std::mem::size_of::<rl_map_options>()), RL_OK);
            assert_eq!((o.exit_solids, o.lod_level, o.region_radius_m), (1, 0, 0.0), "the defaults");
            set(&mut o);
            let mut m: *mut rl_map = std::ptr::null_mut();
            let st = rl_map_load_ex(path.as_ptr(), &o, &mut m);
            if st != RL_OK {
                assert!(m.is_null(), "no map on failure");
                return (st, None);
            }
            let got = ((*m).inner.mesh().num_triangles(), (*m).inner.stats().solid_triangles);
            rl_map_free(m);
            (st, Some(got))
        }
    }

    #[test]
    fn exit_solids_reaches_the_map() {
        // A closed unit cube, wound outward.
        let dir = std::env::temp_dir().join(format!("rl_ffi_solids_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let obj = dir.join("cube.obj");
        let mut text = String::new();
        for i in 0..8 {
            text += &format!("v {} {} {}\n", i & 1, (i >> 1) & 1, (i >> 2) & 1);
        }
        for q in [[1, 3, 4, 2], [5, 6, 8, 7], [1, 2, 6, 5], [3, 7, 8, 4], [1, 5, 7, 3], [2, 4, 8, 6]] {
            text += &format!("f {} {} {}\nf {} {} {}\n", q[0], q[1], q[2], q[0], q[2], q[3]);
        }
        std::fs::write(&obj, text).unwrap();
        for (flag, solid) in [(1, 12), (0, 0)] {
            let got = load_ex(&obj, |o| o.exit_solids = flag);
            assert_eq!(got, (RL_OK, Some((12, solid))), "exit_solids = {flag}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn lod_level_reaches_the_map_and_is_checked() {
        // Two levels of one tile: the L2 node (2 triangles) refines the L1 node (2 triangles).
        let dir = std::env::temp_dir().join(format!("rl_ffi_lod_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let quad = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3\nf 1 3 4\n";
        std::fs::write(dir.join("T_L1_0.obj"), quad).unwrap();
        std::fs::write(dir.join("T_L2_00.obj"), quad).unwrap();
        for (level, want) in [
            (0, (RL_OK, Some((2, 0)))),
            (-1, (RL_OK, Some((4, 0)))),
            (1, (RL_OK, Some((2, 0)))),
            (7, (RL_OK, Some((2, 0)))),
            (-2, (RL_ERR_INVALID_ARGUMENT, None)),
        ] {
            assert_eq!(load_ex(&dir, |o| o.lod_level = level), want, "lod_level {level}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_region_reaches_the_map_and_is_checked() {
        // Ten unit squares along x; a disc of 1.2 m about x = 4.5 meets those at x = 3, 4 and 5.
        let dir = std::env::temp_dir().join(format!("rl_ffi_region_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut text = String::new();
        for i in 0..10 {
            text += &format!("v {i} 0 0\nv {} 0 0\nv {} 1 0\nv {i} 1 0\nf {} {} {}\nf {} {} {}\n", i + 1, i + 1, 4 * i + 1, 4 * i + 2, 4 * i + 3, 4 * i + 1, 4 * i + 3, 4 * i + 4);
        }
        let obj = dir.join("strip.obj");
        std::fs::write(&obj, text).unwrap();
        let region = |x: f64, r: f64, latlon: i32| move |o: &mut rl_map_options| {
            (o.region_x, o.region_y, o.region_radius_m, o.region_latlon) = (x, 0.5, r, latlon);
        };
        assert_eq!(load_ex(&obj, region(4.5, 0.0, 0)), (RL_OK, Some((20, 0))), "radius 0: the whole map");
        assert_eq!(load_ex(&obj, region(4.5, 1.2, 0)), (RL_OK, Some((6, 0))));
        assert_eq!(load_ex(&obj, region(40.0, 1.0, 0)).0, RL_ERR_INVALID_ARGUMENT, "nothing within");
        assert_eq!(load_ex(&obj, region(4.5, f64::NAN, 0)).0, RL_ERR_INVALID_ARGUMENT);
        assert_eq!(load_ex(&obj, region(4.5, 1.0, 2)).0, RL_ERR_INVALID_ARGUMENT, "region_latlon 2");
        assert_eq!(load_ex(&obj, region(47.0, 1.0, 1)).0, RL_ERR_INVALID_ARGUMENT, "latitude/longitude without a georeference");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
