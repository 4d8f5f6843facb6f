// renderloc.hpp — header-only C++17 RAII wrapper over the renderloc C ABI.
// Errors become rl::Error exceptions carrying the status and the message.
// Thread safety as in renderloc.h: a Map is shared freely; a Localizer is used by one thread at a time.
#pragma once
#include <renderloc.h>

#include <array>
#include <memory>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace rl {

class Error : public std::runtime_error {
  public:
    Error(rl_status status, const std::string &msg)
        : std::runtime_error(std::string(rl_status_name(status)) + ": " + msg), status_(status) {}
    rl_status status() const noexcept { return status_; }

  private:
    rl_status status_;
};

inline std::string last_error() {
    size_t n = rl_last_error_message(nullptr, 0);
    std::string s(n, '\0');
    if (n) rl_last_error_message(&s[0], n + 1);
    return s;
}

inline void check(rl_status s) {
    if (s != RL_OK) throw Error(s, last_error());
}

inline std::string version() { return rl_version(); }

struct Camera {
    rl_camera c{};
    static Camera parse(const std::string &text) {
        Camera cam;
        check(rl_camera_parse(text.c_str(), &cam.c));
        return cam;
    }
    // K row-major 3x3 in OpenCV's pixel convention, dist with 0/4/5/8 coefficients.
    static Camera from_opencv(const std::array<double, 9> &K, const std::vector<double> &dist, uint32_t width, uint32_t height) {
        Camera cam;
        check(rl_camera_from_opencv(K.data(), dist.empty() ? nullptr : dist.data(), dist.size(), width, height, &cam.c));
        return cam;
    }
    static Camera from_mrcal(const std::string &path) {
        Camera cam;
        check(rl_camera_from_mrcal(path.c_str(), &cam.c));
        return cam;
    }
    uint32_t width() const { return c.width; }
    uint32_t height() const { return c.height; }
};

using Pose = rl_pose;

// Map limits and options (`rl_map_options`), initialised to the defaults.
struct MapOptions {
    rl_map_options o{};
    MapOptions() { check(rl_map_options_default(&o, sizeof o)); }
};

class Map {
  public:
    explicit Map(const std::string &path) {
        rl_map *m = nullptr;
        check(rl_map_load(path.c_str(), &m));
        m_.reset(m);
    }
    Map(const std::string &path, const MapOptions &opts) {
        rl_map *m = nullptr;
        check(rl_map_load_ex(path.c_str(), &opts.o, &m));
        m_.reset(m);
    }
    const rl_map *get() const { return m_.get(); }
    double surface_height(double x, double y) const {
        double z = 0;
        check(rl_map_surface_height(m_.get(), x, y, &z));
        return z;
    }
    // Colour (RGB8, tightly packed) and depth (metres, NaN = no hit).
    void render(const Camera &cam, const Pose &pose, std::vector<uint8_t> *rgb, std::vector<float> *depth) const {
        size_t n = size_t(cam.width()) * cam.height();
        std::vector<uint8_t> c(rgb ? n * 3 : 0);
        std::vector<float> d(depth ? n : 0);
        check(rl_map_render(m_.get(), &cam.c, &pose, rgb ? c.data() : nullptr, size_t(cam.width()) * 3, depth ? d.data() : nullptr));
        if (rgb) *rgb = std::move(c);
        if (depth) *depth = std::move(d);
    }

  private:
    struct Free {
        void operator()(rl_map *m) const { rl_map_free(m); }
    };
    std::unique_ptr<rl_map, Free> m_;
};

struct LocalizerConfig {
    rl_localizer_config c{};
    explicit LocalizerConfig(int profile = RL_PROFILE_PHONE) { check(rl_localizer_config_default(&c, sizeof c, profile)); }
};

class Localizer {
  public:
    explicit Localizer(const LocalizerConfig &cfg) {
        rl_localizer *l = nullptr;
        check(rl_localizer_new(&cfg.c, &l));
        l_.reset(l);
    }
    // image: e.g. a cv::Mat's data with format RL_PIXEL_BGR8 and its step as stride.
    rl_result localize(const Map &map, const rl_image &image, const Camera &cam, const Pose &prior) {
        rl_result r{};
        r.struct_size = sizeof r;
        check(rl_localize(l_.get(), map.get(), &image, &cam.c, &prior, &r));
        return r;
    }
    // The same with the seed search widened to the prior's accuracy: the 68 % horizontal radius
    // (metres) and the heading's standard deviation (degrees), as location APIs report them.
    rl_result localize(const Map &map, const rl_image &image, const Camera &cam, const Pose &prior, double horizontal_accuracy_m,
                       double heading_accuracy_deg) {
        rl_prior_accuracy a{};
        a.struct_size = sizeof a;
        a.horizontal_m = horizontal_accuracy_m;
        a.heading_deg = heading_accuracy_deg;
        rl_result r{};
        r.struct_size = sizeof r;
        check(rl_localize_with_accuracy(l_.get(), map.get(), &image, &cam.c, &prior, &a, &r));
        return r;
    }

  private:
    struct Free {
        void operator()(rl_localizer *l) const { rl_localizer_free(l); }
    };
    std::unique_ptr<rl_localizer, Free> l_;
};

struct AbsolutePose {
    Pose pose;
    std::vector<uint8_t> inliers;
    rl_ransac_stats stats;
};

namespace detail {
// The correspondence count of the PnP wrappers; an out sized for it.
inline size_t pnp_count(const std::vector<double> &points2d, const std::vector<double> &points3d, AbsolutePose &out) {
    if (points2d.size() % 2 || points3d.size() != points2d.size() / 2 * 3)
        throw Error(RL_ERR_INVALID_ARGUMENT, "points2d must be n x 2 and points3d n x 3");
    out.inliers.resize(points2d.size() / 2);
    return points2d.size() / 2;
}
}  // namespace detail

// points2d: n x 2 pixels (COLMAP convention), points3d: n x 3 world.
inline AbsolutePose estimate_absolute_pose(const std::vector<double> &points2d, const std::vector<double> &points3d, const Camera &cam,
                                           const rl_ransac_config *cfg = nullptr) {
    AbsolutePose out{};
    size_t n = detail::pnp_count(points2d, points3d, out);
    check(rl_estimate_absolute_pose(points2d.data(), points3d.data(), n, &cam.c, cfg, &out.pose, out.inliers.data(), &out.stats));
    return out;
}

// Gravity known: world_up_in_camera is the world +Z axis in camera coordinates (R * e_z, any
// positive length). Only the yaw and the position are estimated; the rotation keeps that up.
inline AbsolutePose estimate_upright_pose(const std::vector<double> &points2d, const std::vector<double> &points3d,
                                          const std::array<double, 3> &world_up_in_camera, const Camera &cam,
                                          const rl_ransac_config *cfg = nullptr) {
    AbsolutePose out{};
    size_t n = detail::pnp_count(points2d, points3d, out);
    check(rl_estimate_upright_pose(points2d.data(), points3d.data(), n, world_up_in_camera.data(), &cam.c, cfg, &out.pose,
                                   out.inliers.data(), &out.stats));
    return out;
}

}  // namespace rl
