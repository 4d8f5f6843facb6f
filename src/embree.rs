//! The only module that talks to Embree 3 (Debian's `libembree3`, 3.13).
//!
//! A small safe wrapper: [`Device`] (RAII, with Embree's error callback mapped to
//! [`Error::Embree`]), [`Scene`] (a committed triangle scene, `Send + Sync`, built once), and packet
//! queries over 8- or 16-wide ray packets ([`Packet8`], [`Packet16`]) plus single rays.
//!
//! The vertex and index buffers are shared with the owner's memory (`rtcSetSharedGeometryBuffer`),
//! so the mesh is not copied; the scene keeps the owner alive through an `Arc`.

use crate::error::{Error, Result};
use std::ffi::{c_char, c_void, CStr};
use std::sync::{Arc, Mutex};

/// Embree's `RTC_INVALID_GEOMETRY_ID`: no hit.
pub const INVALID_ID: u32 = u32::MAX;

mod ffi {
    #![allow(non_camel_case_types, dead_code)]
    use std::ffi::{c_char, c_uint, c_void};

    pub type RTCDevice = *mut c_void;
    pub type RTCScene = *mut c_void;
    pub type RTCGeometry = *mut c_void;
    pub type RTCErrorFunction = unsafe extern "C" fn(user: *mut c_void, code: i32, msg: *const c_char);
    pub type RTCMemoryMonitorFunction = unsafe extern "C" fn(user: *mut c_void, bytes: isize, post: bool) -> bool;

    pub const RTC_DEVICE_PROPERTY_VERSION: i32 = 0;
    pub const RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED: i32 = 32;
    pub const RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED: i32 = 33;
    pub const RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED: i32 = 34;
    pub const RTC_DEVICE_PROPERTY_RAY_STREAM_SUPPORTED: i32 = 35;
    pub const RTC_DEVICE_PROPERTY_TASKING_SYSTEM: i32 = 128;

    pub const RTC_GEOMETRY_TYPE_TRIANGLE: i32 = 0;
    pub const RTC_BUFFER_TYPE_INDEX: i32 = 0;
    pub const RTC_BUFFER_TYPE_VERTEX: i32 = 1;
    pub const RTC_FORMAT_UINT3: i32 = 0x5003;
    pub const RTC_FORMAT_FLOAT3: i32 = 0x9003;

    pub const RTC_SCENE_FLAG_COMPACT: i32 = 1 << 1;
    pub const RTC_SCENE_FLAG_ROBUST: i32 = 1 << 2;
    pub const RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT: i32 = 0;
    pub const RTC_INTERSECT_CONTEXT_FLAG_COHERENT: i32 = 1;

    /// `struct RTCIntersectContext` for RTC_MAX_INSTANCE_LEVEL_COUNT = 1 and RTC_MIN_WIDTH = 0
    /// (as in Debian's rtcore_config.h).
    #[repr(C)]
    pub struct RTCIntersectContext {
        pub flags: i32,
        pub filter: *const c_void,
        pub inst_id: [c_uint; 1],
    }

    #[repr(C, align(16))]
    #[derive(Clone, Copy, Default)]
    pub struct RTCRay {
        pub org_x: f32,
        pub org_y: f32,
        pub org_z: f32,
        pub tnear: f32,
        pub dir_x: f32,
        pub dir_y: f32,
        pub dir_z: f32,
        pub time: f32,
        pub tfar: f32,
        pub mask: u32,
        pub id: u32,
        pub flags: u32,
    }

    #[repr(C, align(16))]
    #[derive(Clone, Copy, Default)]
    pub struct RTCHit {
        pub ng_x: f32,
        pub ng_y: f32,
        pub ng_z: f32,
        pub u: f32,
        pub v: f32,
        pub prim_id: u32,
        pub geom_id: u32,
        pub inst_id: [u32; 1],
    }

    #[repr(C)]
    #[derive(Clone, Copy, Default)]
    pub struct RTCRayHit {
        pub ray: RTCRay,
        pub hit: RTCHit,
    }

    #[link(name = "embree3")]
    extern "C" {
        pub fn rtcNewDevice(config: *const c_char) -> RTCDevice;
        pub fn rtcReleaseDevice(device: RTCDevice);
        pub fn rtcGetDeviceProperty(device: RTCDevice, prop: i32) -> isize;
        pub fn rtcGetDeviceError(device: RTCDevice) -> i32;
        pub fn rtcSetDeviceErrorFunction(device: RTCDevice, f: Option<RTCErrorFunction>, user: *mut c_void);
        pub fn rtcSetDeviceMemoryMonitorFunction(
            device: RTCDevice,
            f: Option<RTCMemoryMonitorFunction>,
            user: *mut c_void,
        );

        pub fn rtcNewScene(device: RTCDevice) -> RTCScene;
        pub fn rtcReleaseScene(scene: RTCScene);
        pub fn rtcAttachGeometry(scene: RTCScene, geometry: RTCGeometry) -> c_uint;
        pub fn rtcCommitScene(scene: RTCScene);
        pub fn rtcSetSceneBuildQuality(scene: RTCScene, quality: i32);
        pub fn rtcSetSceneFlags(scene: RTCScene, flags: i32);

        pub fn rtcNewGeometry(device: RTCDevice, kind: i32) -> RTCGeometry;
        pub fn rtcReleaseGeometry(geometry: RTCGeometry);
        pub fn rtcCommitGeometry(geometry: RTCGeometry);
        pub fn rtcSetGeometryBuildQuality(geometry: RTCGeometry, quality: i32);
        pub fn rtcSetSharedGeometryBuffer(
            geometry: RTCGeometry,
            kind: i32,
            slot: c_uint,
            format: i32,
            ptr: *const c_void,
            byte_offset: usize,
            byte_stride: usize,
            item_count: usize,
        );

        pub fn rtcIntersect1(scene: RTCScene, ctx: *mut RTCIntersectContext, rayhit: *mut RTCRayHit);
        pub fn rtcIntersect8(valid: *const i32, scene: RTCScene, ctx: *mut RTCIntersectContext, rayhit: *mut c_void);
        pub fn rtcIntersect16(valid: *const i32, scene: RTCScene, ctx: *mut RTCIntersectContext, rayhit: *mut c_void);
    }
}

/// BVH build quality (`RTC_BUILD_QUALITY_*`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum BuildQuality {
    /// Fastest build, slower traversal.
    Low,
    /// Embree's default.
    #[default]
    Medium,
    /// SAH with spatial splits: slowest build, fastest traversal.
    High,
}

impl BuildQuality {
    fn raw(self) -> i32 {
        match self {
            BuildQuality::Low => 0,
            BuildQuality::Medium => 1,
            BuildQuality::High => 2,
        }
    }
}

/// Scene build options.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SceneOptions {
    pub quality: BuildQuality,
    /// `RTC_SCENE_FLAG_COMPACT`: smaller BVH (leaves reference the shared vertex buffer).
    pub compact: bool,
    /// `RTC_SCENE_FLAG_ROBUST`: watertight traversal (no rays slipping between shared edges).
    pub robust: bool,
}

impl Default for SceneOptions {
    fn default() -> Self {
        SceneOptions { quality: BuildQuality::Medium, compact: false, robust: true }
    }
}

/// What the error callback and the memory monitor write into; owned by the device.
#[derive(Default)]
struct DeviceState {
    last_error: Mutex<Option<String>>,
    bytes: std::sync::atomic::AtomicIsize,
}

unsafe extern "C" fn error_callback(user: *mut c_void, code: i32, msg: *const c_char) {
    if user.is_null() {
        return;
    }
    // SAFETY: `user` is the `DeviceState` boxed by `Device::new`, alive while the device is.
    let state = unsafe { &*(user as *const DeviceState) };
    let text = if msg.is_null() {
        String::new()
    } else {
        // SAFETY: Embree passes a NUL-terminated message.
        unsafe { CStr::from_ptr(msg) }.to_string_lossy().into_owned()
    };
    let name = match code {
        1 => "unknown",
        2 => "invalid argument",
        3 => "invalid operation",
        4 => "out of memory",
        5 => "unsupported CPU",
        6 => "cancelled",
        _ => "error",
    };
    if let Ok(mut e) = state.last_error.lock() {
        // Keep the first error: later ones are usually consequences.
        if e.is_none() {
            *e = Some(format!("{name}: {text}"));
        }
    }
}

unsafe extern "C" fn memory_callback(user: *mut c_void, bytes: isize, _post: bool) -> bool {
    if !user.is_null() {
        // SAFETY: as in `error_callback`.
        let state = unsafe { &*(user as *const DeviceState) };
        state.bytes.fetch_add(bytes, std::sync::atomic::Ordering::Relaxed);
    }
    true
}

struct DeviceInner {
    raw: ffi::RTCDevice,
    state: Box<DeviceState>,
}

// SAFETY: Embree devices are thread-safe objects; `state` is only touched through a Mutex/atomic.
unsafe impl Send for DeviceInner {}
unsafe impl Sync for DeviceInner {}

impl Drop for DeviceInner {
    fn drop(&mut self) {
        // SAFETY: `raw` came from rtcNewDevice and every scene holding it holds this Arc too.
        unsafe {
            ffi::rtcSetDeviceErrorFunction(self.raw, None, std::ptr::null_mut());
            ffi::rtcSetDeviceMemoryMonitorFunction(self.raw, None, std::ptr::null_mut());
            ffi::rtcReleaseDevice(self.raw);
        }
    }
}

/// Packet widths Embree can trace natively on this CPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeviceInfo {
    pub version: i64,
    pub native_ray4: bool,
    pub native_ray8: bool,
    pub native_ray16: bool,
    pub ray_stream: bool,
    /// 0 internal, 1 TBB, 2 PPL.
    pub tasking_system: i64,
}

/// An Embree device (RAII; cheap to clone).
#[derive(Clone)]
pub struct Device {
    inner: Arc<DeviceInner>,
}

impl Device {
    /// A device with Embree's default configuration (all ISAs the library was built for).
    pub fn new() -> Result<Device> {
        Device::with_config("")
    }

    /// A device with an Embree configuration string (e.g. `"threads=2"`).
    pub fn with_config(config: &str) -> Result<Device> {
        let c = std::ffi::CString::new(config).map_err(|_| Error::invalid("embree config contains NUL"))?;
        // SAFETY: plain FFI call with a valid C string.
        let raw = unsafe { ffi::rtcNewDevice(c.as_ptr()) };
        if raw.is_null() {
            return Err(Error::Embree(format!("rtcNewDevice({config:?}) failed")));
        }
        let state = Box::new(DeviceState::default());
        let user = &*state as *const DeviceState as *mut c_void;
        // SAFETY: `state` lives as long as the device (dropped after rtcReleaseDevice).
        unsafe {
            ffi::rtcSetDeviceErrorFunction(raw, Some(error_callback), user);
            ffi::rtcSetDeviceMemoryMonitorFunction(raw, Some(memory_callback), user);
        }
        let dev = Device { inner: Arc::new(DeviceInner { raw, state }) };
        dev.check("rtcNewDevice")?;
        Ok(dev)
    }

    /// Takes the pending Embree error, if any, as `Error::Embree` naming `what`.
    fn check(&self, what: &str) -> Result<()> {
        let msg = self.inner.state.last_error.lock().ok().and_then(|mut e| e.take());
        // SAFETY: valid device; also clears Embree's own sticky error code.
        let code = unsafe { ffi::rtcGetDeviceError(self.inner.raw) };
        match (msg, code) {
            (Some(m), _) => Err(Error::Embree(format!("{what}: {m}"))),
            (None, 0) => Ok(()),
            (None, c) => Err(Error::Embree(format!("{what}: error code {c}"))),
        }
    }

    /// Packet support and version of the loaded library.
    pub fn info(&self) -> DeviceInfo {
        let p = |prop| unsafe { ffi::rtcGetDeviceProperty(self.inner.raw, prop) } as i64;
        DeviceInfo {
            version: p(ffi::RTC_DEVICE_PROPERTY_VERSION),
            native_ray4: p(ffi::RTC_DEVICE_PROPERTY_NATIVE_RAY4_SUPPORTED) != 0,
            native_ray8: p(ffi::RTC_DEVICE_PROPERTY_NATIVE_RAY8_SUPPORTED) != 0,
            native_ray16: p(ffi::RTC_DEVICE_PROPERTY_NATIVE_RAY16_SUPPORTED) != 0,
            ray_stream: p(ffi::RTC_DEVICE_PROPERTY_RAY_STREAM_SUPPORTED) != 0,
            tasking_system: p(ffi::RTC_DEVICE_PROPERTY_TASKING_SYSTEM),
        }
    }

    /// Bytes Embree currently holds (reported by its memory monitor): BVH and internal buffers.
    pub fn allocated_bytes(&self) -> i64 {
        self.inner.state.bytes.load(std::sync::atomic::Ordering::Relaxed) as i64
    }
}

/// Vertex and index data a scene can share with Embree without copying.
///
/// Implementors promise that the slices returned stay at the same address and unchanged for as
/// long as the value lives (true for data owned by an `Arc` that nobody can mutate), and that at
/// least 4 readable bytes follow the last vertex (Embree loads vertices with 16-byte reads).
pub unsafe trait SharedTriangles: Send + Sync + 'static {
    /// Vertex positions (f32 xyz), with ≥ 4 readable bytes after the last one.
    fn vertices(&self) -> &[[f32; 3]];
    /// Triangles as vertex indices, all `< vertices().len()`.
    fn indices(&self) -> &[[u32; 3]];
}

/// A committed triangle scene. Immutable, so `Send + Sync`: Embree allows concurrent queries
/// on a committed scene.
pub struct Scene {
    raw: ffi::RTCScene,
    device: Device,
    // Keeps the shared buffers alive (declared after `raw`, dropped after the scene is released).
    _owner: Arc<dyn SharedTriangles>,
    num_triangles: usize,
    bvh_bytes: i64,
}

// SAFETY: a committed Embree scene is read-only and thread-safe for rtcIntersect*; the owner is
// Send + Sync by the trait bound.
unsafe impl Send for Scene {}
unsafe impl Sync for Scene {}

impl Drop for Scene {
    fn drop(&mut self) {
        // SAFETY: `raw` came from rtcNewScene; the geometry was released after attaching.
        unsafe { ffi::rtcReleaseScene(self.raw) };
    }
}

struct GeometryGuard(ffi::RTCGeometry);
impl Drop for GeometryGuard {
    fn drop(&mut self) {
        // SAFETY: the geometry came from rtcNewGeometry; the scene (if attached) holds its own ref.
        unsafe { ffi::rtcReleaseGeometry(self.0) };
    }
}

impl Scene {
    /// Builds the BVH over one triangle geometry that shares `owner`'s buffers.
    pub fn new(device: &Device, owner: Arc<dyn SharedTriangles>, opts: &SceneOptions) -> Result<Scene> {
        let verts = owner.vertices();
        let tris = owner.indices();
        if tris.is_empty() || verts.is_empty() {
            return Err(Error::invalid("embree scene: no triangles"));
        }
        if tris.len() >= u32::MAX as usize || verts.len() >= u32::MAX as usize {
            return Err(Error::ResourceLimit(format!("{} triangles / {} vertices", tris.len(), verts.len())));
        }
        let nv = verts.len() as u32;
        if let Some(i) = tris.iter().position(|t| t.iter().any(|&v| v >= nv)) {
            return Err(Error::invalid(format!("triangle {i} indexes a vertex ≥ {nv}")));
        }
        device.check("before scene build")?;
        let before = device.allocated_bytes();
        // SAFETY: valid device handle; every handle is checked and released by a guard.
        unsafe {
            let raw = ffi::rtcNewScene(device.inner.raw);
            if raw.is_null() {
                device.check("rtcNewScene")?;
                return Err(Error::Embree("rtcNewScene returned null".into()));
            }
            let mut scene = Scene {
                raw,
                device: device.clone(),
                _owner: owner.clone(),
                num_triangles: tris.len(),
                bvh_bytes: 0,
            };
            let mut flags = 0;
            if opts.compact {
                flags |= ffi::RTC_SCENE_FLAG_COMPACT;
            }
            if opts.robust {
                flags |= ffi::RTC_SCENE_FLAG_ROBUST;
            }
            ffi::rtcSetSceneFlags(raw, flags);
            ffi::rtcSetSceneBuildQuality(raw, opts.quality.raw());
            let g = ffi::rtcNewGeometry(device.inner.raw, ffi::RTC_GEOMETRY_TYPE_TRIANGLE);
            if g.is_null() {
                device.check("rtcNewGeometry")?;
                return Err(Error::Embree("rtcNewGeometry returned null".into()));
            }
            let geom = GeometryGuard(g);
            ffi::rtcSetGeometryBuildQuality(geom.0, opts.quality.raw());
            ffi::rtcSetSharedGeometryBuffer(
                geom.0,
                ffi::RTC_BUFFER_TYPE_VERTEX,
                0,
                ffi::RTC_FORMAT_FLOAT3,
                verts.as_ptr() as *const c_void,
                0,
                12,
                verts.len(),
            );
            ffi::rtcSetSharedGeometryBuffer(
                geom.0,
                ffi::RTC_BUFFER_TYPE_INDEX,
                0,
                ffi::RTC_FORMAT_UINT3,
                tris.as_ptr() as *const c_void,
                0,
                12,
                tris.len(),
            );
            device.check("shared buffers")?;
            ffi::rtcCommitGeometry(geom.0);
            device.check("rtcCommitGeometry")?;
            ffi::rtcAttachGeometry(raw, geom.0);
            device.check("rtcAttachGeometry")?;
            drop(geom);
            ffi::rtcCommitScene(raw);
            device.check("rtcCommitScene")?;
            scene.bvh_bytes = device.allocated_bytes() - before;
            Ok(scene)
        }
    }

    /// Number of triangles in the scene.
    pub fn num_triangles(&self) -> usize {
        self.num_triangles
    }

    /// Bytes Embree allocated for this scene's BVH (memory-monitor delta during the build).
    pub fn bvh_bytes(&self) -> i64 {
        self.bvh_bytes
    }

    /// The device the scene was built on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Closest hit of one ray (origin and direction relative to the mesh origin, f32).
    pub fn intersect1(&self, org: [f32; 3], dir: [f32; 3], tnear: f32, tfar: f32) -> Option<RayHit> {
        if !ray_ok(&org, &dir, tnear, tfar) {
            return None;
        }
        let mut rh = ffi::RTCRayHit::default();
        rh.ray = ffi::RTCRay {
            org_x: org[0],
            org_y: org[1],
            org_z: org[2],
            tnear,
            dir_x: dir[0],
            dir_y: dir[1],
            dir_z: dir[2],
            time: 0.0,
            tfar,
            mask: u32::MAX,
            id: 0,
            flags: 0,
        };
        rh.hit.geom_id = INVALID_ID;
        rh.hit.prim_id = INVALID_ID;
        rh.hit.inst_id = [INVALID_ID];
        let mut ctx = context(false);
        // SAFETY: committed scene, valid aligned structures.
        unsafe { ffi::rtcIntersect1(self.raw, &mut ctx, &mut rh) };
        if rh.hit.geom_id == INVALID_ID {
            return None;
        }
        Some(RayHit {
            t: rh.ray.tfar,
            u: rh.hit.u,
            v: rh.hit.v,
            prim_id: rh.hit.prim_id,
            ng: [rh.hit.ng_x, rh.hit.ng_y, rh.hit.ng_z],
        })
    }

    /// Traces an 8-ray packet in place (lanes with `valid[i] == 0` are left untouched).
    pub fn intersect8(&self, p: &mut Packet8, coherent: bool) {
        p.prepare_hits();
        let mut ctx = context(coherent);
        // SAFETY: Packet8 is `RTCRayHit8` with its 32-byte alignment; the scene is committed.
        unsafe {
            ffi::rtcIntersect8(p.valid.0.as_ptr(), self.raw, &mut ctx, &mut p.rh as *mut _ as *mut c_void)
        };
    }

    /// Traces a 16-ray packet in place (lanes with `valid[i] == 0` are left untouched).
    pub fn intersect16(&self, p: &mut Packet16, coherent: bool) {
        p.prepare_hits();
        let mut ctx = context(coherent);
        // SAFETY: Packet16 is `RTCRayHit16` with its 64-byte alignment; the scene is committed.
        unsafe {
            ffi::rtcIntersect16(p.valid.0.as_ptr(), self.raw, &mut ctx, &mut p.rh as *mut _ as *mut c_void)
        };
    }
}

/// Embree's own ray validity (`RayK::valid`): origin and direction components within ±FLT_LARGE
/// (1.844e18), `tnear` and `tfar` not NaN. Debian's Embree is built with assertions and aborts
/// the process on any other ray (found by fuzzing `rl_map_render` with a far-away pose), so such
/// rays are never handed to it: they are misses.
#[inline(always)]
fn ray_ok(org: &[f32; 3], dir: &[f32; 3], tnear: f32, tfar: f32) -> bool {
    const FLT_LARGE: f32 = 1.844e18;
    org.iter().chain(dir.iter()).all(|v| v.abs() <= FLT_LARGE) && !tnear.is_nan() && !tfar.is_nan()
}

fn context(coherent: bool) -> ffi::RTCIntersectContext {
    ffi::RTCIntersectContext {
        flags: if coherent {
            ffi::RTC_INTERSECT_CONTEXT_FLAG_COHERENT
        } else {
            ffi::RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT
        },
        filter: std::ptr::null(),
        inst_id: [INVALID_ID],
    }
}

/// One ray's closest hit: distance `t` in units of the direction's length, barycentrics
/// (`P = (1−u−v)·v0 + u·v1 + v·v2`), triangle id and the unnormalised geometric normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayHit {
    pub t: f32,
    pub u: f32,
    pub v: f32,
    pub prim_id: u32,
    pub ng: [f32; 3],
}

macro_rules! packet {
    ($name:ident, $rh:ident, $valid:ident, $n:literal, $align:literal) => {
        #[repr(C, align($align))]
        #[derive(Clone, Copy)]
        struct $valid([i32; $n]);

        /// `RTCRayHitN` layout (structure of arrays).
        #[repr(C, align($align))]
        #[derive(Clone, Copy)]
        pub struct $rh {
            pub org_x: [f32; $n],
            pub org_y: [f32; $n],
            pub org_z: [f32; $n],
            pub tnear: [f32; $n],
            pub dir_x: [f32; $n],
            pub dir_y: [f32; $n],
            pub dir_z: [f32; $n],
            pub time: [f32; $n],
            pub tfar: [f32; $n],
            pub mask: [u32; $n],
            pub id: [u32; $n],
            pub flags: [u32; $n],
            pub ng_x: [f32; $n],
            pub ng_y: [f32; $n],
            pub ng_z: [f32; $n],
            pub u: [f32; $n],
            pub v: [f32; $n],
            pub prim_id: [u32; $n],
            pub geom_id: [u32; $n],
            pub inst_id: [u32; $n],
        }

        /// A ray packet with Embree's required alignment. Fill rays with [`Self::set_ray`], mark
        /// unused lanes with [`Self::set_invalid`], trace, then read `rh.tfar`, `rh.geom_id`….
        #[repr(C)]
        #[derive(Clone, Copy)]
        pub struct $name {
            valid: $valid,
            pub rh: $rh,
        }

        impl Default for $name {
            fn default() -> Self {
                let z = [0f32; $n];
                $name {
                    valid: $valid([0; $n]),
                    rh: $rh {
                        org_x: z,
                        org_y: z,
                        org_z: z,
                        tnear: z,
                        dir_x: z,
                        dir_y: z,
                        dir_z: z,
                        time: z,
                        tfar: z,
                        mask: [u32::MAX; $n],
                        id: [0; $n],
                        flags: [0; $n],
                        ng_x: z,
                        ng_y: z,
                        ng_z: z,
                        u: z,
                        v: z,
                        prim_id: [INVALID_ID; $n],
                        geom_id: [INVALID_ID; $n],
                        inst_id: [INVALID_ID; $n],
                    },
                }
            }
        }

        impl $name {
            /// Number of lanes.
            pub const LANES: usize = $n;

            /// Sets lane `i` to a valid ray.
            #[inline(always)]
            pub fn set_ray(&mut self, i: usize, org: [f32; 3], dir: [f32; 3], tnear: f32, tfar: f32) {
                if !ray_ok(&org, &dir, tnear, tfar) {
                    self.set_invalid(i);
                    return;
                }
                self.valid.0[i] = -1;
                self.rh.org_x[i] = org[0];
                self.rh.org_y[i] = org[1];
                self.rh.org_z[i] = org[2];
                self.rh.dir_x[i] = dir[0];
                self.rh.dir_y[i] = dir[1];
                self.rh.dir_z[i] = dir[2];
                self.rh.tnear[i] = tnear;
                self.rh.tfar[i] = tfar;
            }

            /// Marks lane `i` as unused.
            #[inline(always)]
            pub fn set_invalid(&mut self, i: usize) {
                self.valid.0[i] = 0;
                self.rh.geom_id[i] = INVALID_ID;
            }

            /// Whether lane `i` holds a ray.
            #[inline(always)]
            pub fn is_valid(&self, i: usize) -> bool {
                self.valid.0[i] != 0
            }

            /// Whether lane `i` hit something (after tracing).
            #[inline(always)]
            pub fn hit(&self, i: usize) -> bool {
                self.valid.0[i] != 0 && self.rh.geom_id[i] != INVALID_ID
            }

            #[inline(always)]
            fn prepare_hits(&mut self) {
                self.rh.geom_id = [INVALID_ID; $n];
                self.rh.inst_id = [INVALID_ID; $n];
            }
        }
    };
}

packet!(Packet8, RayHit8, Valid8, 8, 32);
packet!(Packet16, RayHit16, Valid16, 16, 64);

/// The 8- and 16-wide packets behind one interface, so callers can be generic over the width.
pub trait Packet: Default + Send {
    /// Number of lanes.
    const WIDTH: usize;
    /// Sets lane `i` to a valid ray.
    fn set(&mut self, i: usize, org: [f32; 3], dir: [f32; 3], tnear: f32, tfar: f32);
    /// Marks lane `i` as unused.
    fn clear(&mut self, i: usize);
    /// Traces the valid lanes in place.
    fn trace(&mut self, scene: &Scene, coherent: bool);
    /// Whether lane `i` hit (after tracing).
    fn lane_hit(&self, i: usize) -> bool;
    /// Lane `i`'s hit: distance, barycentrics, triangle and unnormalised geometric normal.
    fn lane(&self, i: usize) -> RayHit;
    /// The rays and hits as arrays (lanes beyond `WIDTH` zero, `hits` bit `i` = lane `i` hit).
    fn soa(&self) -> PacketHits;
    /// [`Packet::soa`] into `s` (lanes beyond `WIDTH` left as they are).
    fn soa_into(&self, s: &mut PacketHits);
    /// The lanes into `s`'s lanes `at..at + WIDTH` (`at + WIDTH ≤ 16`), their hit bits into
    /// `s.hits` from bit `at`; the other lanes and their bits are left as they are (bits from 16
    /// up, which no lane has, are cleared). Provided through [`Packet::soa`]; the packets here
    /// copy directly.
    fn soa_into_at(&self, s: &mut PacketHits, at: usize) {
        let w = Self::WIDTH.min(16);
        let at = at.min(16 - w);
        let p = self.soa();
        let lanes = (((1u64 << w) - 1) as u32) << at;
        s.hits = (s.hits & !lanes & 0xffff) | (p.hits << at & lanes);
        s.t[at..at + w].copy_from_slice(&p.t[..w]);
        s.u[at..at + w].copy_from_slice(&p.u[..w]);
        s.v[at..at + w].copy_from_slice(&p.v[..w]);
        s.prim_id[at..at + w].copy_from_slice(&p.prim_id[..w]);
        s.ng_x[at..at + w].copy_from_slice(&p.ng_x[..w]);
        s.ng_y[at..at + w].copy_from_slice(&p.ng_y[..w]);
        s.ng_z[at..at + w].copy_from_slice(&p.ng_z[..w]);
        s.dir_x[at..at + w].copy_from_slice(&p.dir_x[..w]);
        s.dir_y[at..at + w].copy_from_slice(&p.dir_y[..w]);
        s.dir_z[at..at + w].copy_from_slice(&p.dir_z[..w]);
    }
    /// The lanes (bit `i` = lane `i`) whose hit is on a triangle `prim` with `pass[prim] != 0`,
    /// met from the side `pass[prim] · (ng · dir) > 0`. `pass` has one entry per triangle.
    fn lanes_passing(&self, pass: &[i8]) -> u32;
    /// Traces the hit lanes in `lanes` on from just beyond their hit (to infinity); the other
    /// lanes keep their hits. A lane that then misses becomes a miss.
    fn continue_past(&mut self, scene: &Scene, lanes: u32, coherent: bool);
}

/// The `tnear` that continues a ray just past its hit at distance `t`: a margin above f32
/// rounding at that distance.
#[inline(always)]
pub(crate) fn past_hit(t: f32) -> f32 {
    t + 1e-4 + t * 1e-5
}

/// Whether a hit on a triangle whose pass side is `side` (`crate::mesh::solids`: 0 none, ±1 the
/// sign of `ng · dir` when leaving its solid) leaves the solid.
#[inline(always)]
pub(crate) fn leaves_solid(side: i8, ng: [f32; 3], dir: [f32; 3]) -> bool {
    side != 0 && side as f32 * (ng[0] * dir[0] + ng[1] * dir[1] + ng[2] * dir[2]) > 0.0
}

/// A traced packet's rays and hits, structure of arrays, padded to 16 lanes so code over it can
/// be written once for both widths and vectorise.
#[derive(Clone, Copy, Default)]
pub struct PacketHits {
    pub hits: u32,
    pub t: [f32; 16],
    pub u: [f32; 16],
    pub v: [f32; 16],
    pub prim_id: [u32; 16],
    pub ng_x: [f32; 16],
    pub ng_y: [f32; 16],
    pub ng_z: [f32; 16],
    pub dir_x: [f32; 16],
    pub dir_y: [f32; 16],
    pub dir_z: [f32; 16],
}

macro_rules! packet_trait {
    ($name:ident, $n:literal, $f:ident) => {
        impl Packet for $name {
            const WIDTH: usize = $n;
            #[inline(always)]
            fn set(&mut self, i: usize, org: [f32; 3], dir: [f32; 3], tnear: f32, tfar: f32) {
                self.set_ray(i, org, dir, tnear, tfar)
            }
            #[inline(always)]
            fn clear(&mut self, i: usize) {
                self.set_invalid(i)
            }
            #[inline(always)]
            fn trace(&mut self, scene: &Scene, coherent: bool) {
                scene.$f(self, coherent)
            }
            #[inline(always)]
            fn lane_hit(&self, i: usize) -> bool {
                self.hit(i)
            }
            #[inline(always)]
            fn lane(&self, i: usize) -> RayHit {
                RayHit {
                    t: self.rh.tfar[i],
                    u: self.rh.u[i],
                    v: self.rh.v[i],
                    prim_id: self.rh.prim_id[i],
                    ng: [self.rh.ng_x[i], self.rh.ng_y[i], self.rh.ng_z[i]],
                }
            }
            #[inline(always)]
            fn soa(&self) -> PacketHits {
                let mut s = PacketHits::default();
                self.soa_into(&mut s);
                s
            }
            #[inline(always)]
            fn soa_into(&self, s: &mut PacketHits) {
                s.hits = 0;
                self.soa_into_at(s, 0);
            }
            #[inline(always)]
            fn soa_into_at(&self, s: &mut PacketHits, at: usize) {
                let at = at.min(16 - $n);
                let mut hits = 0u32;
                for i in 0..$n {
                    hits |= (self.hit(i) as u32) << i;
                }
                let keep = !((((1u64 << $n) - 1) as u32) << at) & 0xffff;
                s.hits = (s.hits & keep) | hits << at;
                let r = &self.rh;
                s.t[at..at + $n].copy_from_slice(&r.tfar);
                s.u[at..at + $n].copy_from_slice(&r.u);
                s.v[at..at + $n].copy_from_slice(&r.v);
                s.prim_id[at..at + $n].copy_from_slice(&r.prim_id);
                s.ng_x[at..at + $n].copy_from_slice(&r.ng_x);
                s.ng_y[at..at + $n].copy_from_slice(&r.ng_y);
                s.ng_z[at..at + $n].copy_from_slice(&r.ng_z);
                s.dir_x[at..at + $n].copy_from_slice(&r.dir_x);
                s.dir_y[at..at + $n].copy_from_slice(&r.dir_y);
                s.dir_z[at..at + $n].copy_from_slice(&r.dir_z);
            }
            #[inline(always)]
            fn lanes_passing(&self, pass: &[i8]) -> u32 {
                let r = &self.rh;
                let mut m = 0u32;
                for i in 0..$n {
                    if !self.hit(i) {
                        continue;
                    }
                    let side = pass.get(r.prim_id[i] as usize).copied().unwrap_or(0);
                    let leaving = leaves_solid(side, [r.ng_x[i], r.ng_y[i], r.ng_z[i]], [r.dir_x[i], r.dir_y[i], r.dir_z[i]]);
                    m |= (leaving as u32) << i;
                }
                m
            }
            #[inline(never)]
            fn continue_past(&mut self, scene: &Scene, lanes: u32, coherent: bool) {
                let mut q = *self;
                for i in 0..$n {
                    if lanes >> i & 1 == 1 && self.hit(i) {
                        q.rh.tnear[i] = past_hit(self.rh.tfar[i]);
                        q.rh.tfar[i] = f32::INFINITY;
                    } else {
                        q.valid.0[i] = 0;
                    }
                }
                scene.$f(&mut q, coherent);
                let (r, o) = (&mut self.rh, &q.rh);
                for i in 0..$n {
                    // exactly the lanes traced again
                    if q.valid.0[i] != 0 {
                        r.tfar[i] = o.tfar[i];
                        r.u[i] = o.u[i];
                        r.v[i] = o.v[i];
                        r.ng_x[i] = o.ng_x[i];
                        r.ng_y[i] = o.ng_y[i];
                        r.ng_z[i] = o.ng_z[i];
                        r.prim_id[i] = o.prim_id[i];
                        r.inst_id[i] = o.inst_id[i];
                        r.geom_id[i] = o.geom_id[i];
                    }
                }
            }
        }
    };
}

packet_trait!(Packet8, 8, intersect8);
packet_trait!(Packet16, 16, intersect16);

#[cfg(test)]
mod tests {
    use super::*;

    struct Tris {
        v: Vec<[f32; 3]>,
        t: Vec<[u32; 3]>,
    }
    unsafe impl SharedTriangles for Tris {
        fn vertices(&self) -> &[[f32; 3]] {
            &self.v[..self.v.len() - 1] // last vertex is padding
        }
        fn indices(&self) -> &[[u32; 3]] {
            &self.t
        }
    }

    fn quad() -> Arc<Tris> {
        // The unit square at z = 1 (two triangles), plus one padding vertex.
        Arc::new(Tris {
            v: vec![[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 1.0, 1.0], [0.0, 1.0, 1.0], [0.0; 3]],
            t: vec![[0, 1, 2], [0, 2, 3]],
        })
    }

    #[test]
    fn layouts_match_embree_headers() {
        assert_eq!(std::mem::size_of::<ffi::RTCIntersectContext>(), 24);
        assert_eq!(std::mem::size_of::<ffi::RTCRayHit>(), 80);
        assert_eq!(std::mem::size_of::<RayHit8>(), 20 * 32);
        assert_eq!(std::mem::size_of::<RayHit16>(), 20 * 64);
        assert_eq!(std::mem::offset_of!(Packet16, rh), 64);
        assert_eq!(std::mem::offset_of!(Packet8, rh), 32);
    }

    #[test]
    fn single_ray_and_packets_hit_the_quad() {
        let dev = Device::new().unwrap();
        let info = dev.info();
        assert!(info.version >= 31300, "{info:?}");
        let scene = Scene::new(&dev, quad(), &SceneOptions::default()).unwrap();
        assert!(scene.bvh_bytes() > 0);
        let h = scene.intersect1([0.25, 0.75, 0.0], [0.0, 0.0, 1.0], 0.0, f32::INFINITY).unwrap();
        assert!((h.t - 1.0).abs() < 1e-6);
        assert_eq!(h.prim_id, 1);
        // The renderer's mip level relies on |ng| being twice the triangle's area (here ½ m²).
        let len = |n: [f32; 3]| (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        assert!((len(h.ng) - 1.0).abs() < 1e-6, "{:?}", h.ng);
        assert!(scene.intersect1([2.0, 0.5, 0.0], [0.0, 0.0, 1.0], 0.0, f32::INFINITY).is_none());
        // tfar shorter than the plane: no hit.
        assert!(scene.intersect1([0.5, 0.5, 0.0], [0.0, 0.0, 1.0], 0.0, 0.5).is_none());

        let mut p = Packet16::default();
        for i in 0..16 {
            let x = -0.5 + 0.125 * i as f32; // lanes 0..3 miss (x<0), 4..11 hit, 12.. miss (x≥1)
            if i == 7 {
                p.set_invalid(i);
            } else {
                p.set_ray(i, [x, 0.4, -1.0], [0.0, 0.0, 2.0], 0.0, f32::INFINITY);
            }
        }
        scene.intersect16(&mut p, true);
        for i in 0..16 {
            let x = -0.5 + 0.125 * i as f32;
            let expect = i != 7 && (0.0..1.0).contains(&x) && x > 0.0;
            if expect {
                assert!(p.hit(i), "lane {i}");
                assert!((p.rh.tfar[i] - 1.0).abs() < 1e-6);
                assert!((len(p.lane(i).ng) - 1.0).abs() < 1e-6);
            } else if i != 7 && !(0.0..=1.0).contains(&x) {
                assert!(!p.hit(i), "lane {i}");
            }
        }
        let mut p8 = Packet8::default();
        for i in 0..8 {
            p8.set_ray(i, [0.1 + 0.1 * i as f32, 0.05, 3.0], [0.0, 0.0, -1.0], 0.0, f32::INFINITY);
        }
        scene.intersect8(&mut p8, false);
        for i in 0..8 {
            assert!(p8.hit(i));
            assert!((p8.rh.tfar[i] - 2.0).abs() < 1e-6);
            assert_eq!(p8.rh.prim_id[i], 0);
        }
    }

    #[test]
    fn two_8_wide_packets_fill_one_16_lane_slot() {
        // The renderer shades 8-wide packets two to a PacketHits: each half must hold its
        // packet's lanes and hit bits, whatever the order the halves are written in.
        let dev = Device::new().unwrap();
        let scene = Scene::new(&dev, quad(), &SceneOptions::default()).unwrap();
        let trace = |x0: f32| {
            let mut p = Packet8::default();
            for i in 0..8 {
                // x from x0 in steps of 0.25: lanes with 0 < x < 1 hit the quad at t = 1.
                p.set_ray(i, [x0 + 0.25 * i as f32, 0.5, 0.0], [0.0, 0.0, 1.0], 0.0, f32::INFINITY);
            }
            scene.intersect8(&mut p, true);
            p
        };
        let (a, b) = (trace(-0.9), trace(0.1));
        let (sa, sb) = (a.soa(), b.soa());
        let mut slot = PacketHits { hits: u32::MAX, ..PacketHits::default() };
        b.soa_into_at(&mut slot, 8);
        a.soa_into_at(&mut slot, 0);
        assert_eq!(slot.hits, sa.hits | sb.hits << 8, "{:x}", slot.hits);
        assert_ne!(sa.hits, 0);
        assert_ne!(sa.hits, 0xff);
        for i in 0..8 {
            assert_eq!(slot.t[i].to_bits(), sa.t[i].to_bits());
            assert_eq!(slot.t[8 + i].to_bits(), sb.t[i].to_bits());
            assert_eq!(slot.prim_id[8 + i], sb.prim_id[i]);
            assert_eq!(slot.ng_z[8 + i].to_bits(), sb.ng_z[i].to_bits());
            assert_eq!(slot.dir_x[i].to_bits(), sa.dir_x[i].to_bits());
            assert_eq!(slot.u[8 + i].to_bits(), sb.u[i].to_bits());
            assert_eq!(slot.v[i].to_bits(), sa.v[i].to_bits());
        }
        // The provided method (for packets other than ours) writes the same slot.
        #[derive(Default)]
        struct Plain(Packet8);
        impl Packet for Plain {
            const WIDTH: usize = 8;
            fn set(&mut self, i: usize, org: [f32; 3], dir: [f32; 3], tnear: f32, tfar: f32) {
                self.0.set(i, org, dir, tnear, tfar)
            }
            fn clear(&mut self, i: usize) {
                self.0.clear(i)
            }
            fn trace(&mut self, scene: &Scene, coherent: bool) {
                self.0.trace(scene, coherent)
            }
            fn lane_hit(&self, i: usize) -> bool {
                self.0.lane_hit(i)
            }
            fn lane(&self, i: usize) -> RayHit {
                self.0.lane(i)
            }
            fn soa(&self) -> PacketHits {
                self.0.soa()
            }
            fn soa_into(&self, s: &mut PacketHits) {
                self.0.soa_into(s)
            }
            fn lanes_passing(&self, pass: &[i8]) -> u32 {
                self.0.lanes_passing(pass)
            }
            fn continue_past(&mut self, scene: &Scene, lanes: u32, coherent: bool) {
                self.0.continue_past(scene, lanes, coherent)
            }
        }
        let mut plain = PacketHits { hits: u32::MAX, ..PacketHits::default() };
        Plain(b).soa_into_at(&mut plain, 8);
        Plain(a).soa_into_at(&mut plain, 0);
        assert_eq!(plain.hits, slot.hits);
        for i in 0..16 {
            assert_eq!(plain.t[i].to_bits(), slot.t[i].to_bits());
            assert_eq!(plain.prim_id[i], slot.prim_id[i]);
            assert_eq!(plain.dir_z[i].to_bits(), slot.dir_z[i].to_bits());
            assert_eq!(plain.ng_y[i].to_bits(), slot.ng_y[i].to_bits());
        }
        // A 16-wide packet at lane 0 replaces every bit.
        let mut p16 = Packet16::default();
        for i in 0..16 {
            p16.set_invalid(i);
        }
        scene.intersect16(&mut p16, true);
        p16.soa_into_at(&mut slot, 0);
        assert_eq!(slot.hits, 0);
    }

    #[test]
    fn rays_embree_would_reject_are_misses_not_aborts() {
        let dev = Device::new().unwrap();
        let scene = Scene::new(&dev, quad(), &SceneOptions::default()).unwrap();
        for (org, dir) in [
            ([1e30f32, 0.5, 0.0], [0.0f32, 0.0, 1.0]),
            ([f32::INFINITY, 0.5, 0.0], [0.0, 0.0, 1.0]),
            ([0.5, 0.5, 0.0], [f32::NAN, 0.0, 1.0]),
            ([0.5, 0.5, 0.0], [0.0, 0.0, 1e19]),
        ] {
            assert!(scene.intersect1(org, dir, 0.0, f32::INFINITY).is_none());
            let mut p = Packet16::default();
            for i in 0..16 {
                p.set_ray(i, [0.5, 0.5, -1.0], [0.0, 0.0, 1.0], 0.0, f32::INFINITY);
            }
            p.set_ray(3, org, dir, 0.0, f32::INFINITY);
            scene.intersect16(&mut p, true);
            assert!(!p.hit(3) && p.hit(2), "{org:?} {dir:?}");
        }
        assert!(scene.intersect1([0.5, 0.5, -1.0], [0.0, 0.0, 1.0], f32::NAN, f32::INFINITY).is_none());
    }

    #[test]
    fn scene_is_send_sync_and_queries_run_in_parallel() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<Scene>();
        let dev = Device::new().unwrap();
        let scene = Scene::new(&dev, quad(), &SceneOptions::default()).unwrap();
        std::thread::scope(|s| {
            for k in 0..2 {
                let sc = &scene;
                s.spawn(move || {
                    for i in 0..100 {
                        let x = 0.005 + 0.0099 * i as f32;
                        let h = sc.intersect1([x, 0.5, 0.0 - k as f32], [0.0, 0.0, 1.0], 0.0, 1e9).unwrap();
                        assert!((h.t - (1.0 + k as f32)).abs() < 1e-5);
                    }
                });
            }
        });
    }

    #[test]
    fn bad_input_is_an_error() {
        let dev = Device::new().unwrap();
        let bad = Arc::new(Tris { v: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0; 3]], t: vec![[0, 1, 2]] });
        assert!(Scene::new(&dev, bad, &SceneOptions::default()).is_err());
        let empty = Arc::new(Tris { v: vec![[0.0; 3]], t: vec![] });
        assert!(Scene::new(&dev, empty, &SceneOptions::default()).is_err());
    }

    #[test]
    fn embree_errors_are_mapped() {
        let dev = Device::new().unwrap();
        assert!(dev.check("fresh device").is_ok());
        // An invalid geometry type makes Embree call the error callback.
        let g = unsafe { ffi::rtcNewGeometry(dev.inner.raw, 12345) };
        if !g.is_null() {
            unsafe { ffi::rtcReleaseGeometry(g) };
        }
        match dev.check("rtcNewGeometry") {
            Err(Error::Embree(m)) => assert!(m.contains("rtcNewGeometry") && m.contains("invalid"), "{m}"),
            other => panic!("expected an Embree error, got {other:?}"),
        }
        // The error is taken: the device is usable again.
        assert!(dev.check("after").is_ok());
        assert!(Scene::new(&dev, quad(), &SceneOptions::default()).is_ok());
    }
}
