// C++ with real OpenCV: cv::imread a query, pass the cv::Mat (BGR) to rl_localize, convert the pose
// to rvec/tvec and check it with cv::projectPoints against renderloc's own projection.
// usage: localize_opencv MAP IMAGE "MODEL W H params..." "qw qx qy qz tx ty tz" [object]
#include <renderloc.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <cmath>
#include <cstdio>
#include <cstring>

int main(int argc, char **argv) {
    if (argc < 5) { std::fprintf(stderr, "usage: %s MAP IMAGE CAMERA PRIOR [object]\n", argv[0]); return 2; }
    try {
        cv::Mat img = cv::imread(argv[2], cv::IMREAD_COLOR);
        if (img.empty()) { std::fprintf(stderr, "cannot read %s\n", argv[2]); return 2; }
        rl::Camera cam = rl::Camera::parse(argv[3]);
        rl::Pose prior{};
        if (std::sscanf(argv[4], "%lf %lf %lf %lf %lf %lf %lf", &prior.q[0], &prior.q[1], &prior.q[2], &prior.q[3], &prior.t[0], &prior.t[1], &prior.t[2]) != 7) return 2;
        rl::LocalizerConfig cfg(RL_PROFILE_PHONE);
        if (argc > 5 && std::strcmp(argv[5], "object") == 0) {
            cfg.c.height_from_map = 0;
            cfg.c.seed_radius_m = 0.3;
            cfg.c.seed_yaw_range_deg = 20;
            cfg.c.max_center_jump_m = 1.0;
        }
        rl::MapOptions mo;  // the defaults, as rl::Map(path) loads with
        rl::Map map(argv[1], mo);
        rl::Localizer loc(cfg);
        rl_image view{img.data, uint32_t(img.cols), uint32_t(img.rows), size_t(img.step), RL_PIXEL_BGR8};
        rl_result r = loc.localize(map, view, cam, prior);
        std::printf("outcome %d, inliers %u, %.0f ms\n", r.outcome, r.inliers, r.time_total_ms);
        // With the prior's accuracy as a phone reports it (68 % radius, heading σ): inside the
        // configured search, so the same result.
        rl_result ra = loc.localize(map, view, cam, prior, 0.2, 10.0);
        if (ra.outcome != r.outcome || std::memcmp(&ra.pose, &r.pose, sizeof r.pose) != 0) {
            std::fprintf(stderr, "the accuracy overload changed the result\n");
            return 1;
        }

        // Pose → OpenCV rvec/tvec.
        double w = r.pose.q[0], x = r.pose.q[1], y = r.pose.q[2], z = r.pose.q[3];
        cv::Matx33d R(1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), 2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                      2 * (y * z - x * w), 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y));
        cv::Vec3d rvec, tvec(r.pose.t[0], r.pose.t[1], r.pose.t[2]);
        cv::Rodrigues(R, rvec);
        // Points 1..5 m in front of the camera, in world coordinates.
        std::vector<cv::Point3d> pts;
        std::vector<double> flat;
        for (int i = 0; i < 5; i++) {
            cv::Vec3d xc(0.1 * i - 0.2, 0.05 * i - 0.1, 1.0 + i);
            cv::Vec3d X = R.t() * (xc - tvec);
            pts.emplace_back(X[0], X[1], X[2]);
            flat.insert(flat.end(), {X[0], X[1], X[2]});
        }
        const double *p = cam.c.params;  // PINHOLE fx fy cx cy (COLMAP) → OpenCV cx - 0.5
        cv::Matx33d K(p[0], 0, p[2] - 0.5, 0, p[1], p[3] - 0.5, 0, 0, 1);
        std::vector<cv::Point2d> uv;
        cv::projectPoints(pts, rvec, tvec, K, cv::noArray(), uv);
        std::vector<double> ours(10);
        rl::check(rl_camera_project(&cam.c, &r.pose, flat.data(), 5, ours.data()));
        double maxerr = 0;
        for (int i = 0; i < 5; i++)
            maxerr = std::fmax(maxerr, std::hypot(ours[2 * i] - 0.5 - uv[i].x, ours[2 * i + 1] - 0.5 - uv[i].y));
        std::printf("cv::projectPoints vs renderloc: max %.3g px\n", maxerr);
        if (maxerr > 1e-6) return 1;
        return r.outcome == RL_LOCALIZED ? 0 : 3;
    } catch (const rl::Error &e) {
        std::fprintf(stderr, "error: %s\n", e.what());
        return 1;
    }
}
