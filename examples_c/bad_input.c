/* Bad input through the C API: every case returns its status and a message, never crashes, and
 * leaves outputs untouched. usage: bad_input MAP (models from $RENDERLOC_MODELS) */
#include <math.h>
#include <stdio.h>
#include <string.h>
#include <renderloc.h>

static int failures = 0;

static void expect(const char *what, rl_status got, rl_status want) {
    char msg[512];
    size_t n = rl_last_error_message(msg, sizeof msg);
    int ok = got == want && (want == RL_OK || n > 0);
    printf("%-44s %-26s %s%s\n", what, rl_status_name(got), ok ? "" : "UNEXPECTED ", msg);
    if (!ok) failures++;
}

int main(int argc, char **argv) {
    if (argc != 2) { fprintf(stderr, "usage: %s MAP\n", argv[0]); return 2; }
    rl_camera cam, untouched_cam;
    memset(&untouched_cam, 0x5a, sizeof untouched_cam);
    cam = untouched_cam;
    expect("camera: NULL text", rl_camera_parse(NULL, &cam), RL_ERR_NULL_POINTER);
    expect("camera: NULL out", rl_camera_parse("PINHOLE 4 4 1 1 2 2", NULL), RL_ERR_NULL_POINTER);
    expect("camera: unknown model", rl_camera_parse("FISHEYE_9000 640 480 1 2 3", &cam), RL_ERR_UNSUPPORTED);
    expect("camera: width 0", rl_camera_parse("PINHOLE 0 480 500 500 320 240", &cam), RL_ERR_INVALID_ARGUMENT);
    expect("camera: NaN focal", rl_camera_parse("PINHOLE 640 480 nan 500 320 240", &cam), RL_ERR_INVALID_ARGUMENT);
    expect("camera: too few params", rl_camera_parse("OPENCV 640 480 500 500 320", &cam), RL_ERR_INVALID_ARGUMENT);
    if (memcmp(&cam, &untouched_cam, sizeof cam) != 0) { printf("camera output written on failure\n"); failures++; }
    double K[9] = {500, 0, 319.5, 0, 500, 239.5, 0, 0, 1}, dist[3] = {0.1, 0.01, 0};
    expect("opencv: 3 distortion coefficients", rl_camera_from_opencv(K, dist, 3, 640, 480, &cam), RL_ERR_INVALID_ARGUMENT);
    expect("mrcal: missing file", rl_camera_from_mrcal("/nonexistent.cameramodel", &cam), RL_ERR_IO);
    rl_map *map = NULL;
    expect("map: missing file", rl_map_load("/nonexistent/map.ply", &map), RL_ERR_IO);
    if (map != NULL) { printf("map written on failure\n"); failures++; }
    expect("map: NULL path", rl_map_load(NULL, &map), RL_ERR_NULL_POINTER);
    rl_map_options mo;
    expect("map options: defaults", rl_map_options_default(&mo, sizeof mo), RL_OK);
    mo.lod_level = -2;
    expect("map: lod_level -2", rl_map_load_ex(argv[1], &mo, &map), RL_ERR_INVALID_ARGUMENT);
    if (map != NULL) { printf("map written on failure\n"); failures++; }
    expect("map options: defaults again", rl_map_options_default(&mo, sizeof mo), RL_OK);
    mo.region_radius_m = NAN;
    expect("map: NaN region radius", rl_map_load_ex(argv[1], &mo, &map), RL_ERR_INVALID_ARGUMENT);
    mo.region_radius_m = 1.0;
    mo.region_latlon = 2;
    expect("map: region_latlon 2", rl_map_load_ex(argv[1], &mo, &map), RL_ERR_INVALID_ARGUMENT);
    if (map != NULL) { printf("map written on failure\n"); failures++; }
    expect("map: real", rl_map_load(argv[1], &map), RL_OK);
    expect("camera: good", rl_camera_parse("PINHOLE 64 48 52.5 52.5 32 24", &cam), RL_OK);
    rl_pose pose = {{1, 0, 0, 0}, {0, 0, 2}}, nanpose = {{NAN, 0, 0, 0}, {0, 0, 0}}, zero = {{0, 0, 0, 0}, {0, 0, 0}};
    unsigned char rgb[64 * 48 * 3];
    float depth[64 * 48];
    expect("render: NULL map", rl_map_render(NULL, &cam, &pose, rgb, 64 * 3, depth), RL_ERR_NULL_POINTER);
    expect("render: stride too small", rl_map_render(map, &cam, &pose, rgb, 10, depth), RL_ERR_INVALID_ARGUMENT);
    expect("render: nothing requested", rl_map_render(map, &cam, &pose, NULL, 0, NULL), RL_ERR_NULL_POINTER);
    expect("render: NaN pose", rl_map_render(map, &cam, &nanpose, rgb, 64 * 3, depth), RL_ERR_INVALID_ARGUMENT);
    expect("render: zero quaternion", rl_map_render(map, &cam, &zero, rgb, 64 * 3, depth), RL_ERR_INVALID_ARGUMENT);
    rl_camera badcam = cam;
    badcam.model = 42;
    expect("render: unknown camera model id", rl_map_render(map, &badcam, &pose, rgb, 64 * 3, depth), RL_ERR_UNSUPPORTED);
    badcam = cam;
    badcam.num_params = 3;
    expect("render: wrong num_params", rl_map_render(map, &badcam, &pose, rgb, 64 * 3, depth), RL_ERR_INVALID_ARGUMENT);
    double z = 12345;
    expect("height: NaN x", rl_map_surface_height(map, NAN, 0, &z), RL_ERR_INVALID_ARGUMENT);
    expect("height: far outside", rl_map_surface_height(map, 1e7, 1e7, &z), RL_ERR_OUTSIDE_MAP);
    if (z != 12345) { printf("height written on failure\n"); failures++; }

    /* Config structs of other sizes: an older (smaller) one takes defaults, a newer one is refused. */
    rl_localizer_config cfg;
    expect("config: default", rl_localizer_config_default(&cfg, sizeof cfg, RL_PROFILE_PHONE), RL_OK);
    expect("config: unknown profile", rl_localizer_config_default(&cfg, sizeof cfg, 7), RL_ERR_INVALID_ARGUMENT);
    expect("config: newer size", rl_localizer_config_default(&cfg, sizeof cfg + 8, RL_PROFILE_PHONE), RL_ERR_VERSION_MISMATCH);
    rl_localizer *loc = NULL;
    rl_localizer_config bad = cfg;
    bad.struct_size = sizeof bad + 16;
    expect("localizer: newer config", rl_localizer_new(&bad, &loc), RL_ERR_VERSION_MISMATCH);
    bad = cfg;
    bad.pnp_threshold_px = NAN;
    expect("localizer: NaN threshold", rl_localizer_new(&bad, &loc), RL_ERR_INVALID_ARGUMENT);
    bad = cfg;
    bad.models_dir = "/nonexistent/models";
    expect("localizer: absent model", rl_localizer_new(&bad, &loc), RL_ERR_MODEL);
    if (loc != NULL) { printf("localizer written on failure\n"); failures++; }
    rl_localizer_config older;
    expect("config: older size", rl_localizer_config_default(&older, 40, RL_PROFILE_UAV), RL_OK);
    expect("localizer: older config", rl_localizer_new(&older, &loc), RL_OK);
    unsigned char img[64 * 48 * 3];
    memset(img, 128, sizeof img);
    rl_image view = {img, 64, 48, 64 * 3, RL_PIXEL_RGB8};
    rl_result res;
    memset(&res, 0, sizeof res);
    res.struct_size = sizeof res;
    rl_image v2 = view;
    v2.format = 9;
    expect("localize: unknown pixel format", rl_localize(loc, map, &v2, &cam, &pose, &res), RL_ERR_IMAGE);
    v2 = view;
    v2.stride_bytes = 7;
    expect("localize: stride too small", rl_localize(loc, map, &v2, &cam, &pose, &res), RL_ERR_IMAGE);
    v2 = view;
    v2.data = NULL;
    expect("localize: NULL pixels", rl_localize(loc, map, &v2, &cam, &pose, &res), RL_ERR_NULL_POINTER);
    v2 = view;
    v2.width = 32;
    expect("localize: size differs from camera", rl_localize(loc, map, &v2, &cam, &pose, &res), RL_ERR_INVALID_ARGUMENT);
    expect("localize: NaN prior", rl_localize(loc, map, &view, &cam, &nanpose, &res), RL_ERR_INVALID_ARGUMENT);
    expect("localize: NULL localizer", rl_localize(NULL, map, &view, &cam, &pose, &res), RL_ERR_NULL_POINTER);
    rl_result small = res;
    small.struct_size = 12;
    expect("localize: result of another size", rl_localize(loc, map, &view, &cam, &pose, &small), RL_ERR_VERSION_MISMATCH);
    rl_pose far = {{1, 0, 0, 0}, {-1e6, 0, 0}};
    expect("localize: prior outside the map", rl_localize(loc, map, &view, &cam, &far, &res), RL_ERR_OUTSIDE_MAP);
    rl_prior_accuracy acc = {sizeof(rl_prior_accuracy), NAN, 30.0};
    expect("localize: NaN accuracy", rl_localize_with_accuracy(loc, map, &view, &cam, &pose, &acc, &res), RL_ERR_INVALID_ARGUMENT);
    acc.horizontal_m = 8.0;
    acc.heading_deg = -1.0;
    expect("localize: negative accuracy", rl_localize_with_accuracy(loc, map, &view, &cam, &pose, &acc, &res), RL_ERR_INVALID_ARGUMENT);
    acc.heading_deg = 30.0;
    acc.struct_size = 8;
    expect("localize: accuracy of another size", rl_localize_with_accuracy(loc, map, &view, &cam, &pose, &acc, &res),
           RL_ERR_VERSION_MISMATCH);
    acc.struct_size = sizeof acc;
    expect("localize: NULL result (accuracy)", rl_localize_with_accuracy(loc, map, &view, &cam, &pose, &acc, NULL), RL_ERR_NULL_POINTER);
    expect("localize: prior outside the map (accuracy)", rl_localize_with_accuracy(loc, map, &view, &cam, &far, &acc, &res),
           RL_ERR_OUTSIDE_MAP);
    expect("localize: prior outside the map (NULL accuracy)", rl_localize_with_accuracy(loc, map, &view, &cam, &far, NULL, &res),
           RL_ERR_OUTSIDE_MAP);
    if (res.outcome != 0 || res.inliers != 0) { printf("result written on failure\n"); failures++; }
    rl_localizer_free(loc);
    rl_map_free(map);
    rl_map_free(NULL);
    rl_localizer_free(NULL);
    rl_owned_image_free(NULL);
    printf("%s: %d unexpected\n", failures ? "FAILED" : "bad-input matrix OK", failures);
    return failures != 0;
}
