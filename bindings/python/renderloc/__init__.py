"""renderloc for Python: a ctypes binding of the renderloc C ABI.

The shared library is found through, in order: the environment variable RENDERLOC_LIB (a path to
librenderloc.so), this package's folder, then the system (ctypes.util.find_library / the dynamic
loader's path).

Conventions as in the C header: poses are world-to-camera (x_cam = R·X + t, q = (w, x, y, z));
pixels in the COLMAP convention (centre of the top-left pixel at (0.5, 0.5)). OpenCV helpers
convert to OpenCV's rvec/tvec and its pixel convention.
"""
import ctypes as C
import ctypes.util
import os
from pathlib import Path

import numpy as np

__all__ = ["Error", "Camera", "Pose", "Map", "Localizer", "LocalizerConfig", "estimate_absolute_pose", "estimate_upright_pose", "version"]


def _load():
    cands = []
    if os.environ.get("RENDERLOC_LIB"):
        cands.append(os.environ["RENDERLOC_LIB"])
    here = Path(__file__).resolve().parent
    cands += [str(here / "librenderloc.so"), str(here / "librenderloc.so.0")]
    found = ctypes.util.find_library("renderloc")
    if found:
        cands.append(found)
    cands.append("librenderloc.so.0")
    errs = []
    for c in cands:
        try:
            return C.CDLL(c)
        except OSError as e:
            errs.append(f"{c}: {e}")
    raise ImportError("librenderloc not found (set RENDERLOC_LIB):\n  " + "\n  ".join(errs))


_lib = _load()

MAX_PARAMS = 16


class _Camera(C.Structure):
    _fields_ = [("model", C.c_int32), ("width", C.c_uint32), ("height", C.c_uint32), ("num_params", C.c_uint32),
                ("params", C.c_double * MAX_PARAMS)]


class _Pose(C.Structure):
    _fields_ = [("q", C.c_double * 4), ("t", C.c_double * 3)]


class _Image(C.Structure):
    _fields_ = [("data", C.POINTER(C.c_uint8)), ("width", C.c_uint32), ("height", C.c_uint32), ("stride_bytes", C.c_size_t),
                ("format", C.c_int32)]


class _LocalizerConfig(C.Structure):
    _fields_ = [("struct_size", C.c_uint32), ("profile", C.c_int32), ("models_dir", C.c_char_p), ("height_from_map", C.c_int32),
                ("height_above_ground_m", C.c_double), ("num_seeds", C.c_uint32), ("seed_radius_m", C.c_double),
                ("seed_yaw_range_deg", C.c_double), ("seed_pitch_range_deg", C.c_double), ("iterations", C.c_uint32),
                ("coarse_scale", C.c_double), ("fine_scale", C.c_double), ("coarse_matcher", C.c_int32),
                ("fine_matcher", C.c_int32), ("max_keypoints", C.c_uint32), ("pnp_threshold_px", C.c_double),
                ("min_inliers", C.c_uint32), ("min_inlier_ratio", C.c_double), ("max_center_jump_m", C.c_double),
                ("threads", C.c_uint32), ("rng_seed", C.c_uint64), ("max_image_pixels", C.c_uint64),
                # added in 0.2
                ("refine_matcher", C.c_int32), ("seed_scoring", C.c_int32), ("fine_seeds", C.c_uint32),
                ("learned_max_keypoints", C.c_uint32), ("guided_radius_frac", C.c_double), ("guided_min_cosine", C.c_double),
                ("brighten_below_mean", C.c_double), ("brighten_to_mean", C.c_double), ("two_view_threshold_px", C.c_double),
                ("ransac_max_iterations", C.c_uint32), ("ransac_confidence", C.c_double), ("max_depth_jump_ratio", C.c_double),
                ("min_view_cos", C.c_double), ("stop_translation_m", C.c_double), ("stop_rotation_deg", C.c_double),
                ("max_yaw_jump_deg", C.c_double), ("seed_height_range_m", C.c_double), ("fallback_seeds", C.c_uint32),
                ("fallback_expand", C.c_double), ("seed_stop_inliers", C.c_uint32),
                ("denoise_dark_sigma_px", C.c_double),
                # added in 0.3.2
                ("ground_radius_m", C.c_double), ("object_min_height_m", C.c_double), ("max_iterations", C.c_uint32),
                ("unconverged_translation_m", C.c_double), ("unconverged_rotation_deg", C.c_double),
                # added in 0.3.3
                ("fine_fallback_seeds", C.c_uint32), ("max_query_side_px", C.c_uint32),
                # added in 0.3.4
                ("weak_retry_scale", C.c_double),
                # added in 0.3.7
                ("covariance_scale", C.c_double),
                # added in 0.3.8
                ("max_final_step_m", C.c_double), ("max_final_step_deg", C.c_double),
                # added in 0.3.9
                ("pool_within_m", C.c_double), ("pool_within_deg", C.c_double),
                # added in 0.3.10
                ("gravity_sigma_deg", C.c_double), ("confirm_below_inliers", C.c_uint32)]


class _Result(C.Structure):
    _fields_ = [("struct_size", C.c_uint32), ("outcome", C.c_int32), ("pose", _Pose), ("prior", _Pose), ("inliers", C.c_uint32),
                ("inlier_ratio", C.c_double), ("confidence", C.c_double), ("has_covariance", C.c_int32),
                ("covariance", C.c_double * 36), ("time_total_ms", C.c_double), ("time_render_ms", C.c_double),
                ("time_extract_ms", C.c_double), ("time_match_ms", C.c_double), ("time_estimate_ms", C.c_double)]


class _MapOptions(C.Structure):
    _fields_ = [("struct_size", C.c_uint32), ("strict_textures", C.c_int32), ("max_triangles", C.c_uint64),
                ("max_vertices", C.c_uint64), ("max_texture_bytes", C.c_uint64), ("max_memory_bytes", C.c_uint64),
                ("skip_textures", C.c_int32), ("exit_solids", C.c_int32), ("lod_level", C.c_int32),
                ("max_texture_side_px", C.c_uint32),
                # added in 0.3.16
                ("region_x", C.c_double), ("region_y", C.c_double), ("region_radius_m", C.c_double),
                ("region_latlon", C.c_int32)]


class _PriorAccuracy(C.Structure):
    _fields_ = [("struct_size", C.c_uint32), ("horizontal_m", C.c_double), ("heading_deg", C.c_double)]


class _SensorPrior(C.Structure):
    _fields_ = [("struct_size", C.c_uint32), ("latitude_deg", C.c_double), ("longitude_deg", C.c_double),
                ("has_altitude", C.c_int32), ("altitude_m", C.c_double), ("heading_deg", C.c_double),
                ("has_gravity", C.c_int32), ("gravity", C.c_double * 3), ("pitch_deg", C.c_double), ("roll_deg", C.c_double),
                ("device_to_camera", C.c_double * 4), ("kind", C.c_int32), ("height_above_ground_m", C.c_double),
                ("crs", C.c_char_p)]


class _RansacStats(C.Structure):
    _fields_ = [("iterations", C.c_uint32), ("num_inliers", C.c_uint32), ("inlier_ratio", C.c_double), ("refinements", C.c_uint32),
                ("model_score", C.c_double), ("time_ms", C.c_double)]


class _RansacConfig(C.Structure):
    _fields_ = [("struct_size", C.c_uint32), ("threshold_px", C.c_double), ("max_iterations", C.c_uint32),
                ("min_iterations", C.c_uint32), ("confidence", C.c_double), ("seed", C.c_uint64), ("local_optimization", C.c_int32)]


_P = C.POINTER
_sig = {
    "rl_version": ([], C.c_char_p),
    "rl_status_name": ([C.c_int32], C.c_char_p),
    "rl_last_error_message": ([C.c_char_p, C.c_size_t], C.c_size_t),
    "rl_camera_parse": ([C.c_char_p, _P(_Camera)], C.c_int32),
    "rl_camera_from_opencv": ([_P(C.c_double), _P(C.c_double), C.c_size_t, C.c_uint32, C.c_uint32, _P(_Camera)], C.c_int32),
    "rl_camera_from_mrcal": ([C.c_char_p, _P(_Camera)], C.c_int32),
    "rl_camera_project": ([_P(_Camera), _P(_Pose), _P(C.c_double), C.c_size_t, _P(C.c_double)], C.c_int32),
    "rl_map_load": ([C.c_char_p, _P(C.c_void_p)], C.c_int32),
    "rl_map_options_default": ([_P(_MapOptions), C.c_size_t], C.c_int32),
    "rl_map_load_ex": ([C.c_char_p, _P(_MapOptions), _P(C.c_void_p)], C.c_int32),
    "rl_map_free": ([C.c_void_p], None),
    "rl_map_render": ([C.c_void_p, _P(_Camera), _P(_Pose), _P(C.c_uint8), C.c_size_t, _P(C.c_float)], C.c_int32),
    "rl_map_surface_height": ([C.c_void_p, C.c_double, C.c_double, _P(C.c_double)], C.c_int32),
    "rl_prior_from_sensors": ([C.c_void_p, _P(_SensorPrior), _P(_Pose)], C.c_int32),
    "rl_localizer_config_default": ([_P(_LocalizerConfig), C.c_size_t, C.c_int32], C.c_int32),
    "rl_localizer_new": ([_P(_LocalizerConfig), _P(C.c_void_p)], C.c_int32),
    "rl_localizer_free": ([C.c_void_p], None),
    "rl_localize": ([C.c_void_p, C.c_void_p, _P(_Image), _P(_Camera), _P(_Pose), _P(_Result)], C.c_int32),
    "rl_localize_with_accuracy": ([C.c_void_p, C.c_void_p, _P(_Image), _P(_Camera), _P(_Pose), _P(_PriorAccuracy), _P(_Result)],
                                  C.c_int32),
    "rl_ransac_config_default": ([_P(_RansacConfig)], C.c_int32),
    "rl_estimate_absolute_pose": ([_P(C.c_double), _P(C.c_double), C.c_size_t, _P(_Camera), _P(_RansacConfig), _P(_Pose),
                                   _P(C.c_uint8), _P(_RansacStats)], C.c_int32),
    "rl_estimate_upright_pose": ([_P(C.c_double), _P(C.c_double), C.c_size_t, _P(C.c_double), _P(_Camera), _P(_RansacConfig),
                                  _P(_Pose), _P(C.c_uint8), _P(_RansacStats)], C.c_int32),
}
for _name, (_args, _res) in _sig.items():
    _f = getattr(_lib, _name)
    _f.argtypes = _args
    _f.restype = _res


class Error(RuntimeError):
    """A renderloc error: `status` (negative code), `status_name` and the message."""

    def __init__(self, status, message):
        self.status = status
        self.status_name = _lib.rl_status_name(status).decode()
        super().__init__(f"{self.status_name}: {message}")


def _check(status):
    if status != 0:
        n = _lib.rl_last_error_message(None, 0)
        buf = C.create_string_buffer(n + 1)
        _lib.rl_last_error_message(buf, n + 1)
        raise Error(status, buf.value.decode(errors="replace"))


def version():
    return _lib.rl_version().decode()


def _dptr(a):
    return a.ctypes.data_as(_P(C.c_double))


class Camera:
    """A camera (COLMAP model, size, parameters in COLMAP order and pixel convention)."""

    def __init__(self, raw):
        self._c = raw

    @classmethod
    def from_colmap(cls, text):
        c = _Camera()
        _check(_lib.rl_camera_parse(text.encode(), C.byref(c)))
        return cls(c)

    @classmethod
    def from_opencv(cls, K, dist, width, height):
        """From OpenCV's K (OpenCV pixel convention) and distCoeffs (0, 4, 5, 8… values)."""
        K = np.ascontiguousarray(K, dtype=np.float64).reshape(9)
        d = np.ascontiguousarray(np.asarray(dist if dist is not None else [], dtype=np.float64).ravel())
        c = _Camera()
        _check(_lib.rl_camera_from_opencv(_dptr(K), _dptr(d) if d.size else None, d.size, int(width), int(height), C.byref(c)))
        return cls(c)

    @classmethod
    def from_mrcal(cls, path):
        c = _Camera()
        _check(_lib.rl_camera_from_mrcal(str(path).encode(), C.byref(c)))
        return cls(c)

    @property
    def width(self):
        return self._c.width

    @property
    def height(self):
        return self._c.height

    @property
    def model_id(self):
        return self._c.model

    @property
    def params(self):
        return np.array(self._c.params[: self._c.num_params])

    def project(self, pose, X):
        """World points (n×3) → pixels (n×2, COLMAP convention; NaN where not visible)."""
        X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
        out = np.empty((X.shape[0], 2))
        p = pose._raw()
        _check(_lib.rl_camera_project(C.byref(self._c), C.byref(p), _dptr(X), X.shape[0], _dptr(out)))
        return out


class Pose:
    """World-to-camera pose: q = (w, x, y, z), t."""

    def __init__(self, q, t):
        q = np.asarray(q, dtype=np.float64).reshape(4)
        n = np.linalg.norm(q)
        if not np.isfinite(n) or n < 1e-12:
            raise ValueError("zero or non-finite quaternion")
        self.q = q / n
        self.t = np.asarray(t, dtype=np.float64).reshape(3)

    def _raw(self):
        p = _Pose()
        p.q[:] = self.q.tolist()
        p.t[:] = self.t.tolist()
        return p

    @classmethod
    def _from_raw(cls, p):
        return cls(list(p.q), list(p.t))

    @property
    def R(self):
        w, x, y, z = self.q
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                         [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                         [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])

    @property
    def center(self):
        return -self.R.T @ self.t

    def matrix(self):
        """4×4 world-to-camera matrix."""
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    @classmethod
    def from_matrix(cls, m):
        m = np.asarray(m, dtype=np.float64)
        return cls(_rot_to_quat(m[:3, :3]), m[:3, 3])

    def to_opencv(self):
        """(rvec, tvec) as cv2.solvePnP / cv2.projectPoints use them."""
        R = self.R
        angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        if angle < 1e-12:
            return np.zeros(3), self.t.copy()
        w, x, y, z = self.q
        axis = np.array([x, y, z]) / np.linalg.norm([x, y, z])
        return axis * 2 * np.arctan2(np.linalg.norm([x, y, z]), w), self.t.copy()

    @classmethod
    def from_opencv(cls, rvec, tvec):
        r = np.asarray(rvec, dtype=np.float64).reshape(3)
        a = np.linalg.norm(r)
        q = [1, 0, 0, 0] if a < 1e-15 else [np.cos(a / 2), *(np.sin(a / 2) * r / a)]
        return cls(q, np.asarray(tvec, dtype=np.float64).reshape(3))


def _rot_to_quat(R):
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = np.sqrt(1 + R[i, i] - R[j, j] - R[k, k]) * 2
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    return q


class Map:
    """A loaded map (.obj, .ply, .glb, .gltf, a 3D Tiles tileset.json or a tile folder); immutable,
    shareable between threads.

    Keyword options are `rl_map_options` fields over its defaults, e.g. `lod_level=-1` (every file of a
    level-of-detail tile folder), `lod_level=18`, `exit_solids=0`, `skip_textures=1`, `max_triangles=...`,
    `region_x=..., region_y=..., region_radius_m=...` (only the map within that radius; `region_latlon=1` for
    latitude, longitude)."""

    def __init__(self, path, **options):
        o = _MapOptions()
        _check(_lib.rl_map_options_default(C.byref(o), C.sizeof(_MapOptions)))
        for k, v in options.items():
            if k == "struct_size" or k not in dict(_MapOptions._fields_):
                raise AttributeError("rl_map_options has no field %r" % k)
            setattr(o, k, v)
        h = C.c_void_p()
        _check(_lib.rl_map_load_ex(str(path).encode(), C.byref(o), C.byref(h)))
        self._h = h

    def __del__(self):
        h = getattr(self, "_h", None)
        if h:
            _lib.rl_map_free(h)
            self._h = None

    def surface_height(self, x, y):
        z = C.c_double()
        _check(_lib.rl_map_surface_height(self._h, float(x), float(y), C.byref(z)))
        return z.value

    def prior_from_sensors(self, latitude_deg, longitude_deg, heading_deg, pitch_deg=0.0, roll_deg=0.0, altitude_m=None,
                           gravity=None, device_to_camera=None, uav=False, height_above_ground_m=1.5, crs=None):
        """The prior pose (world-to-camera, map coordinates) from GNSS, compass and tilt (`rl_prior_from_sensors`).

        Latitude / longitude WGS 84; heading clockwise from true north; pitch up positive, roll clockwise seen
        from behind — or `gravity` (3 numbers, the device's specific force at rest, pointing up) turned into
        the camera by `device_to_camera` (w, x, y, z). A phone (`uav=False`) stands `height_above_ground_m`
        above the map surface; a UAV keeps `altitude_m`. `crs`: the map's CRS (`"EPSG:4547"`,
        `"ENU:lat,lon,h"` or WKT text, e.g. a `.prj` file's); default the map's own georeference."""
        s = _SensorPrior()
        s.struct_size = C.sizeof(_SensorPrior)
        s.latitude_deg, s.longitude_deg, s.heading_deg = float(latitude_deg), float(longitude_deg), float(heading_deg)
        s.has_altitude = 0 if altitude_m is None else 1
        s.altitude_m = 0.0 if altitude_m is None else float(altitude_m)
        if gravity is not None:
            g = [float(v) for v in gravity]
            if len(g) != 3:
                raise ValueError("gravity takes 3 numbers")
            s.has_gravity = 1
            s.gravity[:] = g
        s.pitch_deg, s.roll_deg = float(pitch_deg), float(roll_deg)
        if device_to_camera is not None:
            d = [float(v) for v in device_to_camera]
            if len(d) != 4:
                raise ValueError("device_to_camera takes a quaternion (w, x, y, z)")
            s.device_to_camera[:] = d
        s.kind = 1 if uav else 0
        s.height_above_ground_m = float(height_above_ground_m)
        crs_bytes = None if crs is None else str(crs).encode()
        s.crs = crs_bytes
        out = _Pose()
        _check(_lib.rl_prior_from_sensors(self._h, C.byref(s), C.byref(out)))
        return Pose._from_raw(out)

    def render(self, camera, pose):
        """(rgb uint8 H×W×3, depth float32 H×W with NaN where nothing is hit)."""
        h, w = camera.height, camera.width
        rgb = np.empty((h, w, 3), np.uint8)
        depth = np.empty((h, w), np.float32)
        p = pose._raw()
        _check(_lib.rl_map_render(self._h, C.byref(camera._c), C.byref(p), rgb.ctypes.data_as(_P(C.c_uint8)), w * 3,
                                  depth.ctypes.data_as(_P(C.c_float))))
        return rgb, depth


class LocalizerConfig:
    PHONE, UAV = 0, 1

    def __init__(self, profile=0, **fields):
        self._c = _LocalizerConfig()
        _check(_lib.rl_localizer_config_default(C.byref(self._c), C.sizeof(_LocalizerConfig), profile))
        self._dir = None
        for k, v in fields.items():
            setattr(self, k, v)

    def __setattr__(self, k, v):
        if k.startswith("_"):
            return object.__setattr__(self, k, v)
        if k == "models_dir":
            self._dir = str(v).encode()
            self._c.models_dir = self._dir
            return
        if k not in dict(_LocalizerConfig._fields_):
            raise AttributeError(k)
        setattr(self._c, k, v)

    def __getattr__(self, k):
        return getattr(self._c, k)


OUTCOMES = {0: "localized", 1: "not localized: no matches", 2: "not localized: too few inliers", 3: "not localized: seeds disagree",
            4: "not localized: pose jumped", 5: "not localized: not converged", 6: "not localized: not confirmed"}


class Localizer:
    """One per thread. `localize(image, camera, prior)` takes a numpy image: H×W×3 BGR (as cv2.imread
    returns; `rgb=True` for RGB) or H×W grey."""

    def __init__(self, map, config=None):
        self.map = map
        cfg = config or LocalizerConfig()
        h = C.c_void_p()
        _check(_lib.rl_localizer_new(C.byref(cfg._c), C.byref(h)))
        self._h = h

    def __del__(self):
        h = getattr(self, "_h", None)
        if h:
            _lib.rl_localizer_free(h)
            self._h = None

    def localize(self, image, camera, prior, rgb=False, horizontal_accuracy_m=None, heading_accuracy_deg=None):
        """The pose of `image`. The accuracies (68 % horizontal radius in metres, heading standard
        deviation in degrees, as location APIs report them) widen the seed search to cover the
        prior's error; None keeps the configured search."""
        img = np.ascontiguousarray(image, dtype=np.uint8) if image.dtype != np.uint8 or image.strides[-1] != 1 else image
        if img.ndim == 2:
            fmt = 2
        elif img.ndim == 3 and img.shape[2] == 3:
            fmt = 0 if rgb else 1
        else:
            raise ValueError("image must be H×W×3 (BGR/RGB) or H×W uint8")
        view = _Image(img.ctypes.data_as(_P(C.c_uint8)), img.shape[1], img.shape[0], img.strides[0], fmt)
        res = _Result()
        res.struct_size = C.sizeof(_Result)
        p = prior._raw()
        if horizontal_accuracy_m is None and heading_accuracy_deg is None:
            _check(_lib.rl_localize(self._h, self.map._h, C.byref(view), C.byref(camera._c), C.byref(p), C.byref(res)))
        else:
            acc = _PriorAccuracy(C.sizeof(_PriorAccuracy), float(horizontal_accuracy_m or 0.0), float(heading_accuracy_deg or 0.0))
            _check(_lib.rl_localize_with_accuracy(self._h, self.map._h, C.byref(view), C.byref(camera._c), C.byref(p), C.byref(acc),
                                                  C.byref(res)))
        out = {
            "localized": res.outcome == 0,
            "outcome": OUTCOMES.get(res.outcome, str(res.outcome)),
            "pose": Pose._from_raw(res.pose) if res.outcome == 0 else None,
            "prior": Pose._from_raw(res.prior),
            "inliers": res.inliers,
            "inlier_ratio": res.inlier_ratio,
            "confidence": res.confidence,
            "covariance": np.array(res.covariance[:]).reshape(6, 6) if res.has_covariance else None,
            "time_ms": res.time_total_ms,
        }
        return out


def _pnp_inputs(x2d, X3d, threshold_px, seed, max_iterations):
    x2 = np.ascontiguousarray(x2d, dtype=np.float64).reshape(-1, 2)
    x3 = np.ascontiguousarray(X3d, dtype=np.float64).reshape(-1, 3)
    if x2.shape[0] != x3.shape[0]:
        raise ValueError("x2d and X3d must have the same length")
    cfg = _RansacConfig()
    _check(_lib.rl_ransac_config_default(C.byref(cfg)))
    if threshold_px is not None:
        cfg.threshold_px = threshold_px
    if max_iterations is not None:
        cfg.max_iterations = max_iterations
    cfg.seed = seed
    return x2, x3, cfg


def estimate_absolute_pose(x2d, X3d, camera, threshold_px=None, seed=0, max_iterations=None):
    """LO-RANSAC absolute pose. x2d: n×2 pixels (COLMAP convention), X3d: n×3. Returns (Pose, inlier mask, stats dict)."""
    x2, x3, cfg = _pnp_inputs(x2d, X3d, threshold_px, seed, max_iterations)
    pose = _Pose()
    mask = np.zeros(x2.shape[0], np.uint8)
    st = _RansacStats()
    _check(_lib.rl_estimate_absolute_pose(_dptr(x2), _dptr(x3), x2.shape[0], C.byref(camera._c), C.byref(cfg), C.byref(pose),
                                          mask.ctypes.data_as(_P(C.c_uint8)), C.byref(st)))
    stats = {k: getattr(st, k) for k, _ in _RansacStats._fields_}
    return Pose._from_raw(pose), mask.astype(bool), stats


def estimate_upright_pose(x2d, X3d, world_up_in_camera, camera, threshold_px=None, seed=0, max_iterations=None):
    """Absolute pose with known gravity (world +Z up): world_up_in_camera is R·e_z (3 values, any positive length),
    e.g. an accelerometer reading at rest (it points up; iOS's gravity points down: negate it) in the OpenCV camera axes. Only the yaw and the position are
    estimated; the rotation keeps that up. Otherwise as estimate_absolute_pose."""
    x2, x3, cfg = _pnp_inputs(x2d, X3d, threshold_px, seed, max_iterations)
    up = np.ascontiguousarray(world_up_in_camera, dtype=np.float64).reshape(-1)
    if up.shape[0] != 3:
        raise ValueError("world_up_in_camera must have 3 values")
    pose = _Pose()
    mask = np.zeros(x2.shape[0], np.uint8)
    st = _RansacStats()
    _check(_lib.rl_estimate_upright_pose(_dptr(x2), _dptr(x3), x2.shape[0], _dptr(up), C.byref(camera._c), C.byref(cfg),
                                         C.byref(pose), mask.ctypes.data_as(_P(C.c_uint8)), C.byref(st)))
    stats = {k: getattr(st, k) for k, _ in _RansacStats._fields_}
    return Pose._from_raw(pose), mask.astype(bool), stats
