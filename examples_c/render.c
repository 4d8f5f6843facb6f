/* Load a map, render colour + depth at a pose, write out.ppm and out.pfm.
 * usage: render MAP "MODEL W H params..." "qw qx qy qz tx ty tz" OUT_PREFIX */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <renderloc.h>

static int fail(rl_status s, const char *what) {
    char msg[512];
    rl_last_error_message(msg, sizeof msg);
    fprintf(stderr, "%s: %s: %s\n", what, rl_status_name(s), msg);
    return 1;
}

int main(int argc, char **argv) {
    if (argc != 5) { fprintf(stderr, "usage: %s MAP CAMERA POSE OUT_PREFIX\n", argv[0]); return 2; }
    rl_map *map = NULL;
    rl_status s = rl_map_load(argv[1], &map);
    if (s != RL_OK) return fail(s, "rl_map_load");
    rl_camera cam;
    if ((s = rl_camera_parse(argv[2], &cam)) != RL_OK) { rl_map_free(map); return fail(s, "rl_camera_parse"); }
    rl_pose pose;
    if (sscanf(argv[3], "%lf %lf %lf %lf %lf %lf %lf", &pose.q[0], &pose.q[1], &pose.q[2], &pose.q[3], &pose.t[0], &pose.t[1], &pose.t[2]) != 7) {
        fprintf(stderr, "bad pose\n"); rl_map_free(map); return 2;
    }
    size_t w = cam.width, h = cam.height;
    unsigned char *rgb = malloc(w * h * 3);
    float *depth = malloc(w * h * sizeof(float));
    s = rl_map_render(map, &cam, &pose, rgb, w * 3, depth);
    if (s != RL_OK) { free(rgb); free(depth); rl_map_free(map); return fail(s, "rl_map_render"); }
    size_t hits = 0;
    double dsum = 0;
    for (size_t i = 0; i < w * h; i++) if (!isnan(depth[i])) { hits++; dsum += depth[i]; }
    printf("rendered %zux%zu: %.1f%% covered, mean depth %.3f m\n", w, h, 100.0 * hits / (w * h), hits ? dsum / hits : 0.0);
    char path[4096];
    snprintf(path, sizeof path, "%s.ppm", argv[4]);
    FILE *f = fopen(path, "wb");
    if (f) { fprintf(f, "P6\n%zu %zu\n255\n", w, h); fwrite(rgb, 1, w * h * 3, f); fclose(f); }
    snprintf(path, sizeof path, "%s.pfm", argv[4]);
    f = fopen(path, "wb");
    if (f) { /* PFM: bottom row first, negative scale = little endian */
        fprintf(f, "Pf\n%zu %zu\n-1.0\n", w, h);
        for (size_t y = h; y-- > 0;) fwrite(depth + y * w, sizeof(float), w, f);
        fclose(f);
    }
    double z;
    double lo[3], hi[3];
    uint64_t ntri;
    rl_map_info(map, &ntri, lo, hi);
    s = rl_map_surface_height(map, 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), &z);
    printf("%llu triangles; surface height at the centre: %s %.3f\n", (unsigned long long)ntri, rl_status_name(s), s == RL_OK ? z : NAN);
    free(rgb); free(depth);
    rl_map_free(map);
    return hits > 0 ? 0 : 1;
}
