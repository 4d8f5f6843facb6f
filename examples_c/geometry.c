/* Two C API entry points checked against known answers:
 *  - rl_estimate_fundamental on two synthetic views with 40 % outliers (true inliers recovered,
 *    epipolar residuals small, outliers rejected);
 *  - rl_prior_from_sensors on a flat 200 m square written here (phone height rule, UAV altitude,
 *    heading and gravity), plus its error paths.
 * usage: geometry SCRATCH_DIR */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <renderloc.h>

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

static int failures = 0;
#define CHECK(cond, ...) do { if (!(cond)) { printf("FAIL: " __VA_ARGS__); printf("\n"); failures++; } } while (0)

static unsigned long long rng = 0x9E3779B97F4A7C15ULL;
static double urand(void) { rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17; return (rng >> 11) * (1.0 / 9007199254740992.0); }

/* Rotation matrix (row-major) of a pose's quaternion and its camera centre C = −Rᵀt. */
static void pose_r_c(const rl_pose *p, double R[9], double C[3]) {
    double w = p->q[0], x = p->q[1], y = p->q[2], z = p->q[3];
    double r[9] = {1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), 2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                   2 * (y * z - x * w), 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)};
    memcpy(R, r, sizeof r);
    for (int k = 0; k < 3; k++) C[k] = -(R[k] * p->t[0] + R[3 + k] * p->t[1] + R[6 + k] * p->t[2]);
}

static void two_view(void) {
    /* Camera 0 at the origin, camera 1 rotated 10° about y and moved 1 m right; K = 500, (320, 240). */
    const size_t n = 400;
    double *x0 = malloc(n * 2 * sizeof(double)), *x1 = malloc(n * 2 * sizeof(double));
    unsigned char *mask = malloc(n), *truth = malloc(n);
    double a = 10.0 * M_PI / 180, c = cos(a), s = sin(a);
    double R[9] = {c, 0, s, 0, 1, 0, -s, 0, c}, t[3] = {-1.0, 0.1, 0.05};
    for (size_t i = 0; i < n; i++) {
        double X[3] = {urand() * 8 - 4, urand() * 6 - 3, 4 + urand() * 10};
        double Y[3];
        for (int k = 0; k < 3; k++) Y[k] = R[3 * k] * X[0] + R[3 * k + 1] * X[1] + R[3 * k + 2] * X[2] + t[k];
        x0[2 * i] = 500 * X[0] / X[2] + 320 + (urand() - 0.5);
        x0[2 * i + 1] = 500 * X[1] / X[2] + 240 + (urand() - 0.5);
        x1[2 * i] = 500 * Y[0] / Y[2] + 320 + (urand() - 0.5);
        x1[2 * i + 1] = 500 * Y[1] / Y[2] + 240 + (urand() - 0.5);
        truth[i] = (i % 5) >= 2; /* 40 % outliers */
        if (!truth[i]) { x1[2 * i] = urand() * 640; x1[2 * i + 1] = urand() * 480; }
    }
    rl_ransac_config cfg;
    rl_status st = rl_ransac_config_default(&cfg);
    CHECK(st == RL_OK, "ransac config default: %s", rl_status_name(st));
    cfg.threshold_px = 1.5;
    double F[9];
    rl_ransac_stats stats;
    memset(mask, 7, n);
    st = rl_estimate_fundamental(x0, x1, n, &cfg, F, mask, &stats);
    CHECK(st == RL_OK, "fundamental: %s", rl_status_name(st));
    size_t tp = 0, fp = 0, ntrue = 0;
    double worst = 0;
    for (size_t i = 0; i < n; i++) {
        CHECK(mask[i] <= 1, "mask value %u", mask[i]);
        ntrue += truth[i];
        if (mask[i] && truth[i]) tp++;
        if (mask[i] && !truth[i]) fp++;
        if (truth[i]) {
            /* Distance of x1 to the epipolar line F·x0. */
            double p[3] = {x0[2 * i], x0[2 * i + 1], 1}, l[3];
            for (int k = 0; k < 3; k++) l[k] = F[3 * k] * p[0] + F[3 * k + 1] * p[1] + F[3 * k + 2] * p[2];
            double d = fabs(l[0] * x1[2 * i] + l[1] * x1[2 * i + 1] + l[2]) / hypot(l[0], l[1]);
            if (d > worst) worst = d;
        }
    }
    printf("fundamental: %zu/%zu true inliers recovered, %zu false, worst epipolar distance %.2f px, %u iterations\n", tp, ntrue, fp,
           worst, stats.iterations);
    CHECK(tp >= 0.95 * ntrue, "recovered %zu of %zu", tp, ntrue);
    CHECK(fp <= 0.05 * (n - ntrue), "false inliers %zu", fp);
    CHECK(worst < 3.0, "epipolar distance %.2f", worst);
    CHECK(stats.num_inliers == tp + fp, "stats inliers %u", stats.num_inliers);
    /* Error paths leave outputs untouched. */
    double F2[9] = {42};
    st = rl_estimate_fundamental(x0, x1, 5, &cfg, F2, NULL, NULL);
    CHECK(st == RL_ERR_DEGENERATE || st == RL_ERR_INVALID_ARGUMENT, "5 points: %s", rl_status_name(st));
    CHECK(F2[0] == 42, "F written on failure");
    x0[0] = NAN;
    st = rl_estimate_fundamental(x0, x1, n, &cfg, F2, NULL, NULL);
    CHECK(st == RL_ERR_INVALID_ARGUMENT, "NaN point: %s", rl_status_name(st));
    st = rl_estimate_fundamental(NULL, x1, n, &cfg, F2, NULL, NULL);
    CHECK(st == RL_ERR_NULL_POINTER, "NULL points: %s", rl_status_name(st));
    free(x0); free(x1); free(mask); free(truth);
}

static void prior(const char *dir) {
    char path[4096];
    snprintf(path, sizeof path, "%s/plane.obj", dir);
    FILE *f = fopen(path, "w");
    if (!f) { printf("FAIL: cannot write %s\n", path); failures++; return; }
    /* A flat square at z = 10 m, 200 m wide, around the ENU origin. */
    fprintf(f, "v -100 -100 10\nv 100 -100 10\nv 100 100 10\nv -100 100 10\nf 1 2 3\nf 1 3 4\n");
    fclose(f);
    rl_map *map = NULL;
    rl_status st = rl_map_load(path, &map);
    CHECK(st == RL_OK, "plane map: %s", rl_status_name(st));
    if (st != RL_OK) return;
    rl_sensor_prior s;
    memset(&s, 0, sizeof s);
    s.struct_size = sizeof s;
    s.latitude_deg = 47.0 + 10.0 / 111194.9; /* ~10 m north of the origin */
    s.longitude_deg = 8.0;
    s.heading_deg = 90; /* looking east */
    s.has_gravity = 1;
    s.gravity[0] = 0; s.gravity[1] = -9.81; s.gravity[2] = 0; /* camera upright: up is −y */
    s.kind = 0;
    s.height_above_ground_m = 1.5;
    s.crs = "ENU:47.0,8.0,400";
    rl_pose p;
    st = rl_prior_from_sensors(map, &s, &p);
    CHECK(st == RL_OK, "phone prior: %s", rl_status_name(st));
    if (st == RL_OK) {
        double R[9], C[3];
        pose_r_c(&p, R, C);
        printf("phone prior: centre (%.3f, %.3f, %.3f), optical axis (%.3f, %.3f, %.3f)\n", C[0], C[1], C[2], R[6], R[7], R[8]);
        CHECK(fabs(C[0]) < 0.05 && fabs(C[1] - 10.0) < 0.05, "centre x-y (%.3f, %.3f)", C[0], C[1]);
        CHECK(fabs(C[2] - 11.5) < 1e-6, "centre z %.6f != surface 10 + 1.5", C[2]);
        CHECK(R[6] > 0.9999, "optical axis not east");
        CHECK(R[5] < -0.9999, "camera y axis not down (%.4f)", R[5]);
    }
    /* UAV: altitude kept (500 m ellipsoidal = 100 m above the ENU origin). */
    s.kind = 1;
    s.has_altitude = 1;
    s.altitude_m = 500;
    s.has_gravity = 0; /* pitch/roll instead: level */
    st = rl_prior_from_sensors(map, &s, &p);
    CHECK(st == RL_OK, "uav prior: %s", rl_status_name(st));
    if (st == RL_OK) {
        double R[9], C[3];
        pose_r_c(&p, R, C);
        printf("uav prior: centre z %.3f\n", C[2]);
        CHECK(fabs(C[2] - 100.0) < 0.05, "uav height %.3f", C[2]);
    }
    /* Error paths: output untouched. */
    rl_pose untouched = {{9, 9, 9, 9}, {9, 9, 9}}, q = untouched;
    rl_sensor_prior bad = s;
    bad.struct_size = 12;
    CHECK(rl_prior_from_sensors(map, &bad, &q) == RL_ERR_VERSION_MISMATCH, "struct size");
    bad = s;
    bad.latitude_deg = NAN;
    CHECK(rl_prior_from_sensors(map, &bad, &q) == RL_ERR_INVALID_ARGUMENT, "NaN latitude");
    bad = s;
    bad.kind = 0;
    bad.latitude_deg = 48.0; /* 111 km away: no surface under it */
    CHECK(rl_prior_from_sensors(map, &bad, &q) == RL_ERR_OUTSIDE_MAP, "outside the map");
    bad = s;
    bad.crs = "EPSG:99999999";
    CHECK(rl_prior_from_sensors(map, &bad, &q) != RL_OK, "unknown CRS accepted");
    bad = s;
    bad.crs = NULL; /* the plane has no metadata.xml */
    CHECK(rl_prior_from_sensors(map, &bad, &q) == RL_ERR_INVALID_ARGUMENT, "no CRS");
    CHECK(rl_prior_from_sensors(NULL, &s, &q) == RL_ERR_NULL_POINTER, "NULL map");
    CHECK(memcmp(&q, &untouched, sizeof q) == 0, "pose written on failure");
    rl_map_free(map);
}

int main(int argc, char **argv) {
    if (argc != 2) { fprintf(stderr, "usage: %s SCRATCH_DIR\n", argv[0]); return 2; }
    two_view();
    prior(argv[1]);
    printf("%s: %d failures\n", failures ? "FAILED" : "geometry OK", failures);
    return failures != 0;
}
