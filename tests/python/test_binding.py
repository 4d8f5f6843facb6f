"""The Python binding against real OpenCV and Debian's mrcal."""
import os
import tempfile

import cv2
import numpy as np
import pytest

import renderloc as rl
from conftest import ROOT, SHARED


def test_version_matches_cargo():
    toml = (ROOT / "Cargo.toml").read_text()
    assert f'version = "{rl.version()}"' in toml


def test_camera_from_opencv_projects_like_cv2():
    rng = np.random.default_rng(1)
    K = np.array([[600.0, 0, 319.3], [0, 610.0, 241.1], [0, 0, 1]])
    for dist in ([], [0.1, -0.05, 0.001, -0.002], [0.1, -0.05, 0.001, -0.002, 0.01], [0.1, -0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005]):
        cam = rl.Camera.from_opencv(K, dist, 640, 480)
        rvec = rng.normal(size=3) * 0.3
        tvec = rng.normal(size=3)
        pose = rl.Pose.from_opencv(rvec, tvec)
        # Points in front of the camera, within the image.
        xc = np.stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), np.ones(50)], 1) * rng.uniform(1, 10, (50, 1))
        X = (pose.R.T @ (xc - tvec).T).T
        ours = cam.project(pose, X)
        ref, _ = cv2.projectPoints(X, rvec, tvec, K, np.array(dist, dtype=np.float64) if dist else None)
        # COLMAP pixels = OpenCV pixels + 0.5.
        assert np.abs(ours - 0.5 - ref.reshape(-1, 2)).max() < 1e-6, dist


def test_pose_conversions_round_trip():
    rvec, tvec = np.array([0.2, -0.4, 1.1]), np.array([1.0, 2.0, 3.0])
    p = rl.Pose.from_opencv(rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    assert np.abs(p.R - R).max() < 1e-12
    r2, t2 = p.to_opencv()
    assert np.abs(r2 - rvec).max() < 1e-12 and np.abs(t2 - tvec).max() < 1e-12
    q = rl.Pose.from_matrix(p.matrix())
    assert np.abs(q.R - R).max() < 1e-12


def test_mrcal_cameramodel_is_read():
    import mrcal
    m = mrcal.cameramodel(intrinsics=("LENSMODEL_OPENCV5", np.array([500.0, 510.0, 320.0, 240.0, 0.1, -0.02, 0.001, 0.002, 0.003])),
                          imagersize=np.array([640, 480]))
    with tempfile.TemporaryDirectory() as d:
        path = os.path.join(d, "cam.cameramodel")
        m.write(path)
        cam = rl.Camera.from_mrcal(path)
    assert (cam.width, cam.height) == (640, 480)
    pose = rl.Pose([1, 0, 0, 0], [0, 0, 0])
    rng = np.random.default_rng(2)
    v = np.stack([rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.3, 0.3, 20), np.ones(20)], 1)
    ours = cam.project(pose, v)
    ref = mrcal.project(v, *m.intrinsics())
    assert np.abs(ours - 0.5 - ref).max() < 1e-6


def _pnp_problem(rng, K, w, h, R, t, n, depth, noise_px, n_bad):
    """n pixels uniform over the image (OpenCV centres), their world points at uniform depths, Gaussian
    noise, then n_bad of them replaced by uniform pixels."""
    uv = np.stack([rng.uniform(0, w, n), rng.uniform(0, h, n)], 1)
    d = rng.uniform(depth[0], depth[1], n)
    xc = np.concatenate([(uv - K[:2, 2]) / K[0, 0], np.ones((n, 1))], 1) * d[:, None]
    X = (R.T @ (xc - t).T).T
    uv = uv + rng.normal(scale=noise_px, size=uv.shape)
    bad = rng.choice(n, n_bad, replace=False)
    uv[bad] = np.stack([rng.uniform(0, w, len(bad)), rng.uniform(0, h, len(bad))], 1)
    return uv, X


def test_absolute_pose_matches_ground_truth_like_opencv():
    rng = np.random.default_rng(3)
    K = np.array([[700.0, 0, 400], [0, 700, 300], [0, 0, 1]])
    cam = rl.Camera.from_opencv(K, [], 800, 600)
    rvec, tvec = np.array([0.1, 0.2, -0.1]), np.array([0.3, -0.2, 5.0])
    R, _ = cv2.Rodrigues(rvec)
    n = 300
    uv, X = _pnp_problem(rng, K, 800, 600, R, tvec, n, (2, 20), 0.5, n // 2)
    pose, mask, stats = rl.estimate_absolute_pose(uv + 0.5, X, cam, threshold_px=4.0, seed=1)
    ok, rv, tv, inl = cv2.solvePnPRansac(X, uv, K, None, reprojectionError=4.0, iterationsCount=1000)
    assert ok
    assert np.linalg.norm(pose.center - (-R.T @ tvec)) < 0.05
    cv_center = -cv2.Rodrigues(rv)[0].T @ tv.ravel()
    assert np.linalg.norm(pose.center - (-R.T @ tvec)) <= np.linalg.norm(cv_center - (-R.T @ tvec)) + 0.02
    assert abs(int(mask.sum()) - len(inl)) <= 0.1 * n
    assert stats["num_inliers"] == int(mask.sum())


def test_upright_pose_keeps_gravity_and_beats_poselib_6dof():
    """Gravity known (the true R·e_z): the upright estimator keeps it exactly, needs far fewer
    iterations than PoseLib's P3P LO-RANSAC at 85 % outliers, and its median centre error over ten
    problems is no worse than PoseLib's 6-DoF estimate on the same data."""
    poselib = pytest.importorskip("poselib")
    rng = np.random.default_rng(11)
    K = np.array([[800.0, 0, 512], [0, 800, 384], [0, 0, 1]])
    cam = rl.Camera.from_opencv(K, [], 1024, 768)
    ours_err, ref_err, ours_it, ref_it = [], [], [], []
    for _ in range(10):
        rvec = rng.normal(size=3)
        R, _ = cv2.Rodrigues(rvec)
        t = rng.normal(size=3) * 5
        uv, X = _pnp_problem(rng, K, 1024, 768, R, t, 300, (5, 80), 1.0, int(0.85 * 300))
        up = R @ np.array([0.0, 0.0, 1.0])
        # OpenCV pixel centres (0, 0) -> COLMAP (0.5, 0.5).
        pose, mask, stats = rl.estimate_upright_pose(uv + 0.5, X, 3.0 * up, cam, threshold_px=4.0, seed=2)
        Rq = pose.R
        assert np.abs(Rq @ [0.0, 0.0, 1.0] - up).max() < 1e-9
        assert stats["num_inliers"] == int(mask.sum())
        c_true = -R.T @ t
        ours_err.append(np.linalg.norm(pose.center - c_true))
        ours_it.append(stats["iterations"])
        camd = {"model": "PINHOLE", "width": 1024, "height": 768, "params": [800.0, 800.0, 512.0, 384.0]}
        ref, info = poselib.estimate_absolute_pose(uv + 0.5, X, camd, {"max_reproj_error": 4.0}, {})
        ref_err.append(np.linalg.norm(-ref.R.T @ ref.t - c_true))
        ref_it.append(info["iterations"])
    assert max(ours_err) < 0.1, ours_err
    assert np.median(ours_err) <= np.median(ref_err), (np.median(ours_err), np.median(ref_err))
    assert np.median(ours_it) < 0.5 * np.median(ref_it), (ours_it, ref_it)


def test_bad_input_raises_with_status():
    with pytest.raises(rl.Error) as e:
        rl.Camera.from_colmap("PINHOLE 640 480 0 500 320 240")
    assert e.value.status_name == "RL_ERR_INVALID_ARGUMENT"
    with pytest.raises(rl.Error) as e:
        rl.Camera.from_colmap("BOGUS 640 480 1")
    assert e.value.status_name == "RL_ERR_UNSUPPORTED"
    with pytest.raises(rl.Error) as e:
        rl.Map("/nonexistent/map.ply")
    assert e.value.status_name in ("RL_ERR_IO", "RL_ERR_INVALID_ARGUMENT")
    cam = rl.Camera.from_colmap("PINHOLE 640 480 500 500 320 240")
    with pytest.raises(rl.Error):
        rl.estimate_absolute_pose(np.zeros((2, 2)), np.zeros((2, 3)), cam)
    with pytest.raises(rl.Error):
        rl.estimate_absolute_pose(np.full((10, 2), np.nan), np.zeros((10, 3)), cam)
    rng = np.random.default_rng(5)
    x2, x3 = rng.uniform(0, 400, (10, 2)), rng.uniform(1, 5, (10, 3))
    for up in ([0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [np.inf, 0.0, 0.0]):
        with pytest.raises(rl.Error) as e:
            rl.estimate_upright_pose(x2, x3, up, cam)
        assert e.value.status_name == "RL_ERR_INVALID_ARGUMENT"
    with pytest.raises(ValueError):
        rl.estimate_upright_pose(x2, x3, [0.0, 1.0], cam)
    with pytest.raises(rl.Error):
        rl.estimate_upright_pose(x2[:2], x3[:2], [0.0, -1.0, 0.0], cam)


def test_map_options_pick_the_level_of_detail(tmp_path):
    # One tile in ContextCapture LOD naming: an L1 node 0.3 m up refined by an L2 node at 0 m.
    quad = "v 0 0 {z}\nv 1 0 {z}\nv 1 1 {z}\nv 0 1 {z}\nf 1 2 3\nf 1 3 4\n"
    (tmp_path / "T_L1_0.obj").write_text(quad.format(z=0.3))
    (tmp_path / "T_L2_00.obj").write_text(quad.format(z=0.0))
    assert rl.Map(tmp_path).surface_height(0.5, 0.5) == pytest.approx(0.0, abs=1e-6)
    assert rl.Map(tmp_path, lod_level=-1).surface_height(0.5, 0.5) == pytest.approx(0.3, abs=1e-6)
    assert rl.Map(tmp_path, lod_level=1).surface_height(0.5, 0.5) == pytest.approx(0.3, abs=1e-6)
    with pytest.raises(rl.Error) as e:
        rl.Map(tmp_path, lod_level=-2)
    assert e.value.status_name == "RL_ERR_INVALID_ARGUMENT"
    with pytest.raises(rl.Error) as e:
        rl.Map(tmp_path, max_triangles=1)
    assert e.value.status_name == "RL_ERR_RESOURCE_LIMIT"
    with pytest.raises(AttributeError):
        rl.Map(tmp_path, lod=1)


def test_map_region_loads_the_part_around_a_point(tmp_path):
    # Two unit squares 10 m apart, 0 m and 0.3 m up: a 2 m disc about the second keeps it alone.
    quad = "v {x} 0 {z}\nv {x1} 0 {z}\nv {x1} 1 {z}\nv {x} 1 {z}\nf 1 2 3\nf 1 3 4\n"
    (tmp_path / "a.obj").write_text(quad.format(x=0, x1=1, z=0.0))
    (tmp_path / "b.obj").write_text(quad.format(x=10, x1=11, z=0.3))
    whole = rl.Map(tmp_path)
    assert whole.surface_height(0.5, 0.5) == pytest.approx(0.0, abs=1e-6)
    part = rl.Map(tmp_path, region_x=10.5, region_y=0.5, region_radius_m=2.0)
    assert part.surface_height(10.5, 0.5) == pytest.approx(0.3, abs=1e-6)
    with pytest.raises(rl.Error) as e:
        part.surface_height(0.5, 0.5)
    assert e.value.status_name == "RL_ERR_OUTSIDE_MAP"
    for bad in (dict(region_radius_m=float("nan")), dict(region_x=100.0, region_radius_m=1.0),
                dict(region_latlon=1, region_x=47.0, region_radius_m=1.0), dict(region_latlon=3, region_radius_m=1.0)):
        with pytest.raises(rl.Error) as e:
            rl.Map(tmp_path, **bad)
        assert e.value.status_name == "RL_ERR_INVALID_ARGUMENT", bad


def test_prior_from_sensors_on_a_lambert_93_map_given_as_esri_wkt(tmp_path):
    # A flat 400 m square at z = 35 in RGF93 / Lambert-93 about Paris, georeferenced by a
    # metadata.xml whose <SRS> is the ESRI .prj text of EPSG:2154; PROJ is the reference.
    import math
    import pyproj
    crs = pyproj.CRS.from_epsg(2154)
    fwd = pyproj.Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    e0, n0 = (round(v) for v in fwd.transform(2.35, 48.85))
    (tmp_path / "t.obj").write_text("v -200 -200 35\nv 200 -200 35\nv 200 200 35\nv -200 200 35\nf 1 2 3\nf 1 3 4\n")
    (tmp_path / "metadata.xml").write_text(
        "<ModelMetadata version=\"1\"><SRS>%s</SRS><SRSOrigin>%d,%d,0</SRSOrigin></ModelMetadata>" % (crs.to_wkt("WKT1_ESRI"), e0, n0))
    m = rl.Map(tmp_path / "t.obj")
    lat, lon = 48.8505, 2.3504
    p = m.prior_from_sensors(lat, lon, heading_deg=30.0, pitch_deg=10.0, roll_deg=-2.0)
    e, n = fwd.transform(lon, lat)
    c = p.center
    assert abs(c[0] - e) < 1e-3 and abs(c[1] - n) < 1e-3 and abs(c[2] - 36.5) < 1e-6
    # The optical axis' grid bearing is the true heading minus the meridian convergence.
    gamma = pyproj.Proj(crs).get_factors(lon, lat).meridian_convergence
    f = p.R[2]
    assert abs(math.degrees(math.atan2(f[0], f[1])) - (30.0 - gamma)) < 1e-7
    assert abs(math.degrees(math.asin(f[2])) - 10.0) < 1e-7
    # The same map without its metadata and the CRS passed in; then a UAV at its altitude.
    (tmp_path / "metadata.xml").unlink()
    (tmp_path / "t.obj").write_text("v %d %d 35\nv %d %d 35\nv %d %d 35\nv %d %d 35\nf 1 2 3\nf 1 3 4\n"
                                    % (e0 - 200, n0 - 200, e0 + 200, n0 - 200, e0 + 200, n0 + 200, e0 - 200, n0 + 200))
    plain = rl.Map(tmp_path / "t.obj")
    q = plain.prior_from_sensors(lat, lon, heading_deg=30.0, pitch_deg=10.0, roll_deg=-2.0, crs="EPSG:2154")
    assert np.abs(q.center - c).max() < 1e-6 and np.abs(q.R - p.R).max() < 1e-12
    u = plain.prior_from_sensors(lat, lon, heading_deg=30.0, pitch_deg=-45.0, altitude_m=120.0, uav=True, crs=crs.to_wkt("WKT2_2019"))
    assert abs(u.center[2] - 120.0) < 1e-6 and abs(u.center[0] - e) < 1e-3
    for kw, status in ((dict(), "RL_ERR_INVALID_ARGUMENT"), (dict(crs="EPSG:4326"), "RL_ERR_UNSUPPORTED"),
                       (dict(crs='PROJCS["x"'), "RL_ERR_INVALID_ARGUMENT"), (dict(crs="EPSG:2154", uav=True), "RL_ERR_INVALID_ARGUMENT")):
        with pytest.raises(rl.Error) as err:
            plain.prior_from_sensors(lat, lon, heading_deg=30.0, **kw)
        assert err.value.status_name == status, (kw, err.value)
    with pytest.raises(rl.Error) as err:
        plain.prior_from_sensors(lat + 0.01, lon, heading_deg=30.0, crs="EPSG:2154")
    assert err.value.status_name == "RL_ERR_OUTSIDE_MAP"


def test_map_render_and_height_on_fountain():
    m = rl.Map(SHARED / "data" / "fountain" / "mesh.ply")
    cam = rl.Camera.from_colmap("PINHOLE 320 240 262.5 262.5 160 120")
    line = (SHARED / "data" / "fountain" / "gt_poses.txt").read_text().split("\n")[0].split()
    pose = rl.Pose([float(v) for v in line[1:5]], [float(v) for v in line[5:8]])
    rgb, depth = m.render(cam, pose)
    assert rgb.shape == (240, 320, 3) and depth.shape == (240, 320)
    assert np.isfinite(depth).mean() > 0.3
    c = pose.center
    with pytest.raises(rl.Error) as e:
        m.surface_height(c[0] + 1e6, c[1])
    assert e.value.status_name == "RL_ERR_OUTSIDE_MAP"


def test_localizer_localizes_a_cv2_bgr_image_of_the_fountain():
    models = os.environ.get("RENDERLOC_MODELS", str(ROOT / "build" / "models"))
    fountain = SHARED / "data" / "fountain"
    m = rl.Map(fountain / "mesh.ply")
    cam = rl.Camera.from_colmap("PINHOLE 640 480 525 525 320 240")

    def pose_of(path, name):
        for line in path.read_text().splitlines():
            v = line.split()
            if v and v[0] == name:
                return rl.Pose([float(x) for x in v[1:5]], [float(x) for x in v[5:8]])
        raise KeyError(name)

    name = "q0000.jpg" if "q0000.jpg" in (fountain / "priors.txt").read_text() else "q0000"
    prior, gt = pose_of(fountain / "priors.txt", name), pose_of(fountain / "gt_poses.txt", name)
    # The fountain's settings (configs/fountain.cfg): the prior's height is good, noise 0.3 m / 20°.
    cfg = rl.LocalizerConfig(rl.LocalizerConfig.PHONE, models_dir=models, height_from_map=0, num_seeds=15, seed_radius_m=0.3,
                             seed_yaw_range_deg=20.0, max_center_jump_m=1.0, max_yaw_jump_deg=60.0,
                             stop_translation_m=0.001, stop_rotation_deg=0.05)
    # The fields added in 0.2.0 and 0.3.0 carry the profile's defaults.
    assert (cfg.refine_matcher, cfg.learned_max_keypoints, cfg.guided_radius_frac) == (0, 512, 0.02)
    assert cfg.seed_stop_inliers == 60
    assert cfg.denoise_dark_sigma_px == 1.3  # 0.3.1
    assert (cfg.ground_radius_m, cfg.object_min_height_m, cfg.max_iterations) == (5.0, 1.0, 6)  # 0.3.2
    assert (cfg.fine_fallback_seeds, cfg.max_query_side_px) == (3, 800)  # 0.3.3; 3 since 0.3.5
    assert cfg.weak_retry_scale == 0.5  # 0.3.4
    loc = rl.Localizer(m, cfg)
    bgr = cv2.imread(str(fountain / "queries" / "q0000.jpg"))
    assert bgr is not None and bgr.shape == (480, 640, 3)
    r = loc.localize(bgr, cam, prior)
    assert r["localized"], r["outcome"]
    err_m = np.linalg.norm(r["pose"].center - gt.center)
    R = r["pose"].R @ gt.R.T
    err_deg = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))
    assert err_m < 0.05 and err_deg < 2.0, (err_m, err_deg)
    assert r["inliers"] >= 30 and 0 < r["confidence"] <= 1
    # The prior's accuracy (0.3.13): within the configured search (0.3 m, ±20°) it changes nothing;
    # a poorer fix widens the search, which still finds the pose; a negative one is an error.
    same = loc.localize(bgr, cam, prior, horizontal_accuracy_m=0.2, heading_accuracy_deg=10.0)
    assert same["localized"] and np.array_equal(same["pose"].center, r["pose"].center)
    wide = loc.localize(bgr, cam, prior, horizontal_accuracy_m=0.5, heading_accuracy_deg=15.0)
    assert wide["localized"] and np.linalg.norm(wide["pose"].center - gt.center) < 0.05
    with pytest.raises(rl.Error) as e:
        loc.localize(bgr, cam, prior, horizontal_accuracy_m=-1.0)
    assert e.value.status_name == "RL_ERR_INVALID_ARGUMENT"
    # A grey image of the same size is a valid call that does not localize.
    r = loc.localize(np.full((480, 640), 128, np.uint8), cam, prior)
    assert not r["localized"] and r["pose"] is None
    # A wrong-size image is an error with its status.
    with pytest.raises(rl.Error) as e:
        loc.localize(bgr[:100], cam, prior)
    assert e.value.status_name == "RL_ERR_INVALID_ARGUMENT"
