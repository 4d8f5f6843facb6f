// C++ example: the RAII wrapper, exceptions with status and message.
#include <renderloc.hpp>
#include <cmath>
#include <cstdio>

int main() {
    rl::Camera cam = rl::Camera::parse("SIMPLE_PINHOLE 800 600 700 400 300");
    std::vector<double> x2, x3;
    for (int i = 0; i < 60; i++) {
        double u = 20 + (i * 37) % 760, v = 20 + (i * 53) % 560, d = 3 + (i % 7);
        x2.push_back(u); x2.push_back(v);
        // Identity rotation, t = (0, 0, 1): X = x_cam - t.
        x3.push_back((u - 400) / 700 * d); x3.push_back((v - 300) / 700 * d); x3.push_back(d - 1);
    }
    auto r = rl::estimate_absolute_pose(x2, x3, cam);
    std::printf("t = (%.6f %.6f %.6f), %u inliers\n", r.pose.t[0], r.pose.t[1], r.pose.t[2], r.stats.num_inliers);
    if (std::fabs(r.pose.t[2] - 1) > 1e-6) return 1;
    // Gravity known: identity rotation, so world up in the camera is e_z.
    auto u = rl::estimate_upright_pose(x2, x3, {0.0, 0.0, 1.0}, cam);
    std::printf("upright: t = (%.6f %.6f %.6f), %u inliers, %u iterations\n", u.pose.t[0], u.pose.t[1], u.pose.t[2],
                u.stats.num_inliers, u.stats.iterations);
    if (std::fabs(u.pose.t[2] - 1) > 1e-6 || std::fabs(u.pose.q[0]) < 1 - 1e-12) return 1;
    try {
        rl::estimate_upright_pose(x2, x3, {0.0, 0.0, 0.0}, cam);
        return 1;
    } catch (const rl::Error &e) {
        std::printf("expected error: %s\n", e.what());
        if (e.status() != RL_ERR_INVALID_ARGUMENT) return 1;
    }
    try {
        rl::Camera::parse("NOT_A_MODEL 1 1 1");
        return 1;
    } catch (const rl::Error &e) {
        std::printf("expected error: %s (status %d)\n", e.what(), e.status());
        if (e.status() != RL_ERR_UNSUPPORTED) return 1;
    }
    try {
        rl::Map m("/nonexistent/map.obj");
        return 1;
    } catch (const rl::Error &e) {
        std::printf("expected error: %s\n", e.what());
    }
    try {
        rl::MapOptions mo;
        if (mo.o.lod_level != 0 || mo.o.exit_solids != 1) return 1;
        mo.o.lod_level = -2;
        rl::Map m("/nonexistent/map.obj", mo);
        return 1;
    } catch (const rl::Error &e) {
        std::printf("expected error: %s (status %d)\n", e.what(), e.status());
        if (e.status() != RL_ERR_INVALID_ARGUMENT) return 1;
    }
    std::printf("C++ example OK (renderloc %s)\n", rl::version().c_str());
    return 0;
}
