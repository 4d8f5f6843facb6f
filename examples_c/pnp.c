/* Pose from 2D-3D correspondences with rl_estimate_absolute_pose and, gravity known,
   rl_estimate_upright_pose, plus the error paths. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <renderloc.h>

static unsigned long long rng = 88172645463325252ULL;
static double urand(void) { rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17; return (rng >> 11) * (1.0 / 9007199254740992.0); }

static void quat_to_r(const double q[4], double R[9]) {
    double w = q[0], x = q[1], y = q[2], z = q[3];
    R[0] = 1 - 2 * (y * y + z * z); R[1] = 2 * (x * y - z * w); R[2] = 2 * (x * z + y * w);
    R[3] = 2 * (x * y + z * w); R[4] = 1 - 2 * (x * x + z * z); R[5] = 2 * (y * z - x * w);
    R[6] = 2 * (x * z - y * w); R[7] = 2 * (y * z + x * w); R[8] = 1 - 2 * (x * x + y * y);
}

int main(void) {
    printf("renderloc %s (header %s)\n", rl_version(), RL_VERSION_STRING);
    rl_camera cam;
    rl_status s = rl_camera_parse("PINHOLE 640 480 500 500 320 240", &cam);
    if (s != RL_OK) { fprintf(stderr, "camera: %s\n", rl_status_name(s)); return 1; }

    const size_t n = 200;
    double *x2 = malloc(n * 2 * sizeof(double)), *x3 = malloc(n * 3 * sizeof(double));
    unsigned char *mask = malloc(n);
    rl_pose gt = {{0.9, 0.1, -0.2, 0.3}, {0.5, -0.2, 4.0}};
    double nq = sqrt(0.81 + 0.01 + 0.04 + 0.09);
    for (int i = 0; i < 4; i++) gt.q[i] /= nq;
    double R[9];
    quat_to_r(gt.q, R);
    for (size_t i = 0; i < n; i++) {
        double u = urand() * 640, v = urand() * 480, d = 2 + urand() * 10;
        double xc[3] = {(u - 320) / 500 * d, (v - 240) / 500 * d, d};
        double dx[3] = {xc[0] - gt.t[0], xc[1] - gt.t[1], xc[2] - gt.t[2]};
        for (int k = 0; k < 3; k++) x3[3 * i + k] = R[0 + k] * dx[0] + R[3 + k] * dx[1] + R[6 + k] * dx[2]; /* Rᵀ(xc - t) */
        x2[2 * i] = u; x2[2 * i + 1] = v;
        if (i % 4 == 0) { x2[2 * i] = urand() * 640; x2[2 * i + 1] = urand() * 480; } /* 25 % outliers */
    }
    rl_pose pose;
    rl_ransac_stats st;
    s = rl_estimate_absolute_pose(x2, x3, n, &cam, NULL, &pose, mask, &st);
    if (s != RL_OK) {
        char msg[256];
        rl_last_error_message(msg, sizeof msg);
        fprintf(stderr, "pnp failed: %s: %s\n", rl_status_name(s), msg);
        return 1;
    }
    double dt = 0;
    for (int k = 0; k < 3; k++) dt += (pose.t[k] - gt.t[k]) * (pose.t[k] - gt.t[k]);
    double dot = fabs(pose.q[0] * gt.q[0] + pose.q[1] * gt.q[1] + pose.q[2] * gt.q[2] + pose.q[3] * gt.q[3]);
    printf("pose q = (%.6f %.6f %.6f %.6f) t = (%.6f %.6f %.6f); inliers %u/%zu, %u iterations\n", pose.q[0], pose.q[1], pose.q[2],
           pose.q[3], pose.t[0], pose.t[1], pose.t[2], st.num_inliers, n, st.iterations);
    if (sqrt(dt) > 1e-6 || dot < 1 - 1e-12 || st.num_inliers < 150) { fprintf(stderr, "pose is wrong\n"); return 1; }

    /* Gravity known (an IMU's): world up in the camera is R e_z, the third column of R. */
    double up[3] = {2 * R[2], 2 * R[5], 2 * R[8]}; /* any positive length */
    rl_pose upose;
    rl_ransac_stats ust;
    s = rl_estimate_upright_pose(x2, x3, n, up, &cam, NULL, &upose, mask, &ust);
    if (s != RL_OK) {
        char msg[256];
        rl_last_error_message(msg, sizeof msg);
        fprintf(stderr, "upright pnp failed: %s: %s\n", rl_status_name(s), msg);
        return 1;
    }
    double UR[9], dup = 0;
    quat_to_r(upose.q, UR);
    for (int k = 0; k < 3; k++) dup = fmax(dup, fabs(UR[3 * k + 2] - R[3 * k + 2]));
    double udt = 0;
    for (int k = 0; k < 3; k++) udt += (upose.t[k] - gt.t[k]) * (upose.t[k] - gt.t[k]);
    printf("upright pose t = (%.6f %.6f %.6f); inliers %u/%zu, %u iterations (P3P: %u); up kept to %.1e\n", upose.t[0], upose.t[1],
           upose.t[2], ust.num_inliers, n, ust.iterations, st.iterations, dup);
    if (sqrt(udt) > 1e-6 || dup > 1e-10 || ust.num_inliers < 150) { fprintf(stderr, "upright pose is wrong\n"); return 1; }

    /* Error paths: a status and a message, outputs untouched. */
    rl_pose untouched = {{7, 7, 7, 7}, {7, 7, 7}};
    s = rl_estimate_absolute_pose(NULL, x3, n, &cam, NULL, &untouched, NULL, NULL);
    char msg[256];
    size_t len = rl_last_error_message(msg, sizeof msg);
    printf("NULL points: %s (%s, %zu bytes)\n", rl_status_name(s), msg, len);
    if (s != RL_ERR_NULL_POINTER || untouched.q[0] != 7) return 1;
    s = rl_estimate_absolute_pose(x2, x3, 2, &cam, NULL, &untouched, NULL, NULL);
    rl_last_error_message(msg, sizeof msg);
    printf("2 points: %s (%s)\n", rl_status_name(s), msg);
    if (s == RL_OK || untouched.q[0] != 7) return 1;
    s = rl_estimate_upright_pose(x2, x3, n, NULL, &cam, NULL, &untouched, NULL, NULL);
    rl_last_error_message(msg, sizeof msg);
    printf("NULL up: %s (%s)\n", rl_status_name(s), msg);
    if (s != RL_ERR_NULL_POINTER || untouched.q[0] != 7) return 1;
    double zero_up[3] = {0, 0, 0}, nan_up[3] = {NAN, 0, 1};
    s = rl_estimate_upright_pose(x2, x3, n, zero_up, &cam, NULL, &untouched, NULL, NULL);
    rl_last_error_message(msg, sizeof msg);
    printf("zero up: %s (%s)\n", rl_status_name(s), msg);
    if (s != RL_ERR_INVALID_ARGUMENT || untouched.q[0] != 7) return 1;
    s = rl_estimate_upright_pose(x2, x3, n, nan_up, &cam, NULL, &untouched, NULL, NULL);
    if (s != RL_ERR_INVALID_ARGUMENT || untouched.q[0] != 7) return 1;
    s = rl_camera_parse("PINHOLE 640 480 0 500 320 240", &cam);
    rl_last_error_message(msg, sizeof msg);
    printf("f = 0: %s (%s)\n", rl_status_name(s), msg);
    if (s != RL_ERR_INVALID_ARGUMENT) return 1;
    rl_map_free(NULL);
    rl_localizer_free(NULL);
    free(x2); free(x3); free(mask);
    printf("pnp example OK\n");
    return 0;
}
