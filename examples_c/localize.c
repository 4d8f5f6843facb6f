/* Localize one query photo: load a map, create a localizer, print the pose and outcome.
 * usage: localize MAP QUERY_IMAGE "MODEL W H params..." "qw qx qy qz tx ty tz" [phone|uav|object] [light]
 * ("light": 4 seeds, 256 keypoints, one iteration; for runs under valgrind).
 * Models: $RENDERLOC_MODELS (xfeat_backbone.onnx, xfeat_lighterglue.onnx). */
#include <stdio.h>
#include <string.h>
#include <renderloc.h>

static int fail(rl_status s, const char *what) {
    char msg[512];
    rl_last_error_message(msg, sizeof msg);
    fprintf(stderr, "%s: %s: %s\n", what, rl_status_name(s), msg);
    return 1;
}

int main(int argc, char **argv) {
    if (argc < 5) { fprintf(stderr, "usage: %s MAP IMAGE CAMERA PRIOR [phone|uav|object]\n", argv[0]); return 2; }
    const char *profile = argc > 5 ? argv[5] : "phone";
    rl_camera cam;
    rl_status s = rl_camera_parse(argv[3], &cam);
    if (s != RL_OK) return fail(s, "camera");
    rl_pose prior;
    if (sscanf(argv[4], "%lf %lf %lf %lf %lf %lf %lf", &prior.q[0], &prior.q[1], &prior.q[2], &prior.q[3], &prior.t[0], &prior.t[1], &prior.t[2]) != 7) {
        fprintf(stderr, "bad prior\n"); return 2;
    }
    rl_localizer_config cfg;
    s = rl_localizer_config_default(&cfg, sizeof cfg, strcmp(profile, "uav") == 0 ? RL_PROFILE_UAV : RL_PROFILE_PHONE);
    if (s != RL_OK) return fail(s, "config");
    if (strcmp(profile, "object") == 0) { /* a small object with a good prior height (the fountain data) */
        cfg.height_from_map = 0;
        cfg.seed_radius_m = 0.3;
        cfg.seed_yaw_range_deg = 20;
        cfg.max_center_jump_m = 1.0;
    }
    if (argc > 6 && strcmp(argv[6], "light") == 0) {
        cfg.num_seeds = 4;
        cfg.max_keypoints = 256;
        cfg.iterations = 1;
    }
    rl_map *map = NULL;
    rl_localizer *loc = NULL;
    rl_owned_image *img = NULL;
    int rc = 1;
    if ((s = rl_map_load(argv[1], &map)) != RL_OK) { rc = fail(s, "map"); goto done; }
    if ((s = rl_localizer_new(&cfg, &loc)) != RL_OK) { rc = fail(s, "localizer"); goto done; }
    if ((s = rl_image_load(argv[2], &img)) != RL_OK) { rc = fail(s, "image"); goto done; }
    rl_image view;
    rl_owned_image_view(img, &view);
    rl_result res;
    res.struct_size = sizeof res;
    if ((s = rl_localize(loc, map, &view, &cam, &prior, &res)) != RL_OK) { rc = fail(s, "localize"); goto done; }
    printf("outcome %d (%s), inliers %u, ratio %.2f, confidence %.2f, %.0f ms\n", res.outcome,
           res.outcome == RL_LOCALIZED ? "localized" : "not localized", res.inliers, res.inlier_ratio, res.confidence, res.time_total_ms);
    printf("pose %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", res.pose.q[0], res.pose.q[1], res.pose.q[2], res.pose.q[3], res.pose.t[0], res.pose.t[1], res.pose.t[2]);
    rc = res.outcome == RL_LOCALIZED ? 0 : 3;
done:
    rl_owned_image_free(img);
    rl_localizer_free(loc);
    rl_map_free(map);
    return rc;
}
