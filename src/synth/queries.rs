//! Query views: phone (1.5 m above ground, facing buildings) and UAV (20–60 m, oblique), day
//! and night, rendered from DETAIL with a directional sun and ambient light (from the
//! renderer's normals), a sky gradient, and sensor effects (vignetting, slight blur, noise,
//! JPEG). Also the GT poses and the noisy priors.

use super::geom::Owner;
use super::rng::Rng;
use super::terrain::Ground;
use super::town::Town;
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::geo::orientation::pose_from_center_ypr;
use crate::pose::Pose;
use crate::render::{Map, RenderRequest};
use nalgebra::{Vector2, Vector3};

/// Query platform.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    Phone,
    Uav,
}

impl Kind {
    /// `"phone"` or `"uav"`.
    pub fn name(&self) -> &'static str {
        match self {
            Kind::Phone => "phone",
            Kind::Uav => "uav",
        }
    }
}

/// A planned query: name, camera, GT pose and the attitude it was made from.
#[derive(Clone, Debug)]
pub struct QuerySpec {
    pub name: String,
    pub kind: Kind,
    pub night: bool,
    pub camera: Camera,
    pub pose: Pose,
    pub center: Vector3<f64>,
    pub yaw_deg: f64,
    pub pitch_deg: f64,
    pub roll_deg: f64,
    /// Camera height above the terrain.
    pub agl_m: f64,
    /// Per-query seed for lighting and sensor noise.
    pub seed: u64,
}

/// Noise of the priors: position uniform in a disc, yaw uniform in ±half-range, pitch/roll
/// Gaussian, height Gaussian.
#[derive(Clone, Debug, PartialEq)]
pub struct PriorNoise {
    pub xy_radius_m: f64,
    pub yaw_half_range_phone_deg: f64,
    pub yaw_half_range_uav_deg: f64,
    pub pitch_roll_sigma_deg: f64,
    pub height_sigma_phone_m: f64,
    pub height_sigma_uav_m: f64,
}

impl PriorNoise {
    /// The paper's kind of sensor noise: 5 m x-y, ±60° (phone) / ±30° (UAV) yaw, 1° pitch/roll.
    pub fn normal() -> Self {
        PriorNoise {
            xy_radius_m: 5.0,
            yaw_half_range_phone_deg: 60.0,
            yaw_half_range_uav_deg: 30.0,
            pitch_roll_sigma_deg: 1.0,
            height_sigma_phone_m: 2.0,
            height_sigma_uav_m: 1.0,
        }
    }
    /// Larger noise: 10 m, ±90° / ±45° yaw, 3° pitch/roll, 3 m height.
    pub fn hard() -> Self {
        PriorNoise {
            xy_radius_m: 10.0,
            yaw_half_range_phone_deg: 90.0,
            yaw_half_range_uav_deg: 45.0,
            pitch_roll_sigma_deg: 3.0,
            height_sigma_phone_m: 3.0,
            height_sigma_uav_m: 3.0,
        }
    }
}

/// A noisy prior for `q`.
pub fn prior(q: &QuerySpec, noise: &PriorNoise, rng: &mut Rng) -> Result<Pose> {
    let (dx, dy) = rng.disc(noise.xy_radius_m);
    let (yaw_h, h_sigma) = match q.kind {
        Kind::Phone => (noise.yaw_half_range_phone_deg, noise.height_sigma_phone_m),
        Kind::Uav => (noise.yaw_half_range_uav_deg, noise.height_sigma_uav_m),
    };
    let c = q.center + Vector3::new(dx, dy, h_sigma * rng.normal());
    let yaw = q.yaw_deg + rng.range(-yaw_h, yaw_h);
    let pitch = (q.pitch_deg + noise.pitch_roll_sigma_deg * rng.normal()).clamp(-90.0, 90.0);
    let roll = q.roll_deg + noise.pitch_roll_sigma_deg * rng.normal();
    pose_from_center_ypr(c, yaw, pitch, roll)
}

fn pinhole(w: u32, h: u32, hfov_deg: f64) -> Result<Camera> {
    let f = (w as f64 * 0.5) / (hfov_deg.to_radians() * 0.5).tan();
    // Round the focal length so the intrinsics file is short and exact.
    let f = (f * 100.0).round() / 100.0;
    Camera::pinhole(w, h, f, f, w as f64 * 0.5, h as f64 * 0.5)
}

/// Fractions of a low-resolution depth render used to accept a view.
struct ViewCheck {
    coverage: f64,
    building: f64,
    near: f64,
    mid: f64,
}

fn check_view(map: &Map, town: &Town, cam: &Camera, pose: &Pose) -> Result<ViewCheck> {
    let req = RenderRequest {
        color: false,
        depth: true,
        scale: 0.125,
        threads: 1,
        tri_ids: true,
        ..Default::default()
    };
    let r = map.render(cam, pose, &req)?;
    let n = r.tri_ids.len().max(1) as f64;
    let mut cov = 0usize;
    let mut bld = 0usize;
    let mut near = 0usize;
    let mut mid = 0usize;
    for (i, &t) in r.tri_ids.iter().enumerate() {
        if t == u32::MAX {
            continue;
        }
        cov += 1;
        if matches!(town.detail_owner.get(t as usize), Some(Owner::Building(_))) {
            bld += 1;
        }
        let d = r.depth[i] as f64;
        if d < 2.5 {
            near += 1;
        }
        if (4.0..=45.0).contains(&d) {
            mid += 1;
        }
    }
    Ok(ViewCheck {
        coverage: cov as f64 / n,
        building: bld as f64 / n,
        near: near as f64 / n,
        mid: mid as f64 / n,
    })
}

fn standable(town: &Town, x: f64, y: f64) -> bool {
    let l = &town.layout;
    if x.abs() > l.half - 2.0 || y.abs() > l.half - 2.0 {
        return false;
    }
    if !matches!(
        l.ground(x, y),
        Ground::Sidewalk | Ground::Plaza | Ground::Park | Ground::Road
    ) {
        return false;
    }
    if town.buildings.iter().any(|b| b.contains(x, y, 1.0)) {
        return false;
    }
    !town
        .props
        .obstacles
        .iter()
        .any(|o| (x - o[0]).powi(2) + (y - o[1]).powi(2) < (o[2] + 0.5).powi(2))
}

/// Plans a phone view: on a sidewalk, plaza or street, 1.5 m above the ground, looking at a
/// building facade 5–40 m away.
fn plan_phone(
    town: &Town,
    map: &Map,
    rng: &mut Rng,
) -> Result<(Camera, Vector3<f64>, f64, f64, f64)> {
    let l = &town.layout;
    for _ in 0..400 {
        let b = rng.pick(&town.buildings);
        let n = b.outline.len();
        let i = rng.int(0, n as i64 - 1) as usize;
        let (a, c) = (b.outline[i], b.outline[(i + 1) % n]);
        let (ex, ey) = (c[0] - a[0], c[1] - a[1]);
        let len = (ex * ex + ey * ey).sqrt();
        if len < 5.0 {
            continue;
        }
        let (tx, ty) = (ex / len, ey / len);
        let (nx, ny) = (ty, -tx);
        let s = rng.range(0.2, 0.8);
        let (mx, my) = (a[0] + ex * s, a[1] + ey * s);
        let d = rng.range(6.0, 30.0);
        let lat = rng.range(-0.6, 0.6) * d;
        let (x, y) = (mx + nx * d + tx * lat, my + ny * d + ty * lat);
        if !standable(town, x, y) {
            continue;
        }
        let z = l.height(x, y) + 1.5 + 0.05 * rng.normal();
        let tz = (b.base_z + rng.range(2.0, 10.0)).min(b.eave_z - 0.5);
        let (dx, dy) = (mx - x, my - y);
        let yaw = dx.atan2(dy).to_degrees() + rng.range(-15.0, 15.0);
        let pitch = ((tz - z).atan2((dx * dx + dy * dy).sqrt()).to_degrees() + 3.0 * rng.normal())
            .clamp(-5.0, 25.0);
        let roll = 1.5 * rng.normal();
        let cam = pinhole(640, 480, rng.range(55.0, 68.0))?;
        let center = Vector3::new(x, y, z);
        let pose = pose_from_center_ypr(center, yaw, pitch, roll)?;
        let v = check_view(map, town, &cam, &pose)?;
        if v.coverage > 0.55 && v.building > 0.3 && v.near < 0.05 && v.mid > 0.35 {
            return Ok((cam, center, yaw, pitch, roll));
        }
    }
    Err(Error::Numerical(
        "synth: no acceptable phone view found in 400 tries".into(),
    ))
}

/// Plans a UAV view: 20–60 m above the ground, pitch −30…−60°, looking at the town.
fn plan_uav(
    town: &Town,
    map: &Map,
    rng: &mut Rng,
) -> Result<(Camera, Vector3<f64>, f64, f64, f64)> {
    let l = &town.layout;
    for _ in 0..400 {
        let (tx, ty) = if rng.chance(0.6) && !town.buildings.is_empty() {
            let bb = rng.pick(&town.buildings).bbox();
            ((bb[0] + bb[2]) * 0.5, (bb[1] + bb[3]) * 0.5)
        } else {
            (rng.range(-0.7, 0.7) * l.half, rng.range(-0.7, 0.7) * l.half)
        };
        let agl = rng.range(20.0, 60.0);
        let pitch = rng.range(-60.0, -30.0);
        let yaw = rng.range(-180.0, 180.0);
        let tz = l.height(tx, ty);
        let dist = agl / (-pitch as f64).to_radians().tan();
        let (sy, cy) = yaw.to_radians().sin_cos();
        let (x, y) = (tx - sy * dist, ty - cy * dist);
        if x.abs() > l.half + 10.0 || y.abs() > l.half + 10.0 {
            continue;
        }
        let ground = l.height(x, y);
        let z = tz + agl;
        if z - ground < 20.0 || z - ground > 62.0 {
            continue;
        }
        // Keep clear of rooftops.
        if town
            .buildings
            .iter()
            .any(|b| b.contains(x, y, 8.0) && b.top_z() > z - 8.0)
        {
            continue;
        }
        let roll = rng.normal();
        let cam = pinhole(768, 512, rng.range(68.0, 78.0))?;
        let center = Vector3::new(x, y, z);
        let pose = pose_from_center_ypr(center, yaw, pitch, roll)?;
        let v = check_view(map, town, &cam, &pose)?;
        if v.coverage > 0.7 && v.building > 0.15 && v.near == 0.0 {
            return Ok((cam, center, yaw, pitch, roll));
        }
    }
    Err(Error::Numerical(
        "synth: no acceptable UAV view found in 400 tries".into(),
    ))
}

/// Plans `n` queries: alternating phone and UAV, about a third at night.
pub fn plan(town: &Town, map: &Map, n: usize, seed: u64) -> Result<Vec<QuerySpec>> {
    if town.buildings.is_empty() {
        return Err(Error::Degenerate(
            "synth: the town has no buildings to look at".into(),
        ));
    }
    let mut rng = Rng::fork(seed, 6);
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let kind = if i % 2 == 0 { Kind::Phone } else { Kind::Uav };
        let night = (i / 2) % 3 == 2;
        let (camera, center, yaw, pitch, roll) = match kind {
            Kind::Phone => plan_phone(town, map, &mut rng)?,
            Kind::Uav => plan_uav(town, map, &mut rng)?,
        };
        let pose = pose_from_center_ypr(center, yaw, pitch, roll)?;
        let name = format!(
            "{}_{}_{:04}",
            kind.name(),
            if night { "night" } else { "day" },
            i
        );
        let agl_m = center.z - town.layout.height(center.x, center.y);
        out.push(QuerySpec {
            name,
            kind,
            night,
            camera,
            pose,
            center,
            yaw_deg: yaw,
            pitch_deg: pitch,
            roll_deg: roll,
            agl_m,
            seed: rng.next_u64(),
        });
    }
    Ok(out)
}

/// Lighting of the day session.
#[derive(Clone, Debug)]
pub struct Sun {
    /// Unit vector towards the sun (world ENU).
    pub dir: Vector3<f64>,
    pub ambient: f64,
    pub intensity: f64,
}

impl Sun {
    /// A random afternoon sun.
    pub fn random(seed: u64) -> Sun {
        let mut r = Rng::fork(seed, 7);
        let az = r.range(120.0f64, 240.0).to_radians();
        let el = r.range(28.0f64, 55.0).to_radians();
        Sun {
            dir: Vector3::new(az.sin() * el.cos(), az.cos() * el.cos(), el.sin()),
            ambient: 0.42,
            intensity: 0.75,
        }
    }
}

/// Renders a query image (RGB8, camera size): lit DETAIL at 2× supersampling, sky, sensor
/// effects. `day` and `night` are the DETAIL maps with day and night textures.
pub fn render_query(q: &QuerySpec, day: &Map, night: &Map, sun: &Sun) -> Result<Vec<u8>> {
    let ss = 2.0;
    let map = if q.night { night } else { day };
    let req = RenderRequest {
        color: true,
        depth: false,
        normals: !q.night,
        scale: ss,
        threads: 0,
        ..Default::default()
    };
    let r = map.render(&q.camera, &q.pose, &req)?;
    let (w2, h2) = (r.width as usize, r.height as usize);
    let mut rng = Rng::new(q.seed);
    let exposure = rng.range(0.9, 1.1);
    let wb = [rng.range(0.96, 1.04), 1.0, rng.range(0.94, 1.04)];
    let r_wc = q.pose.q.inverse();
    let mut lin = vec![[0f32; 3]; w2 * h2];
    for y in 0..h2 {
        for x in 0..w2 {
            let i = y * w2 + x;
            let c = [
                r.color[3 * i] as f64 / 255.0,
                r.color[3 * i + 1] as f64 / 255.0,
                r.color[3 * i + 2] as f64 / 255.0,
            ];
            let out = if r.tri_ids[i] == u32::MAX {
                // Sky by elevation of the pixel ray.
                let b = r
                    .camera
                    .unproject(&Vector2::new(x as f64 + 0.5, y as f64 + 0.5))
                    .unwrap_or(Vector3::z());
                let d = r_wc * b;
                let el = d.z.clamp(-1.0, 1.0).max(0.0);
                if q.night {
                    let t = el.powf(0.5);
                    [
                        0.09 * (1.0 - t) + 0.01 * t,
                        0.06 * (1.0 - t) + 0.015 * t,
                        0.05 * (1.0 - t) + 0.04 * t,
                    ]
                } else {
                    let t = el.powf(0.6);
                    [
                        0.78 * (1.0 - t) + 0.32 * t,
                        0.84 * (1.0 - t) + 0.52 * t,
                        0.9 * (1.0 - t) + 0.86 * t,
                    ]
                }
            } else if q.night {
                c
            } else {
                let n = r
                    .normals
                    .get(i)
                    .map(|n| Vector3::new(n[0] as f64, n[1] as f64, n[2] as f64))
                    .unwrap_or(Vector3::z());
                let ndl = n.dot(&sun.dir).max(0.0);
                // Sky light from above: surfaces facing up get more ambient.
                let amb = sun.ambient * (0.8 + 0.2 * n.z.max(0.0));
                let k = amb + sun.intensity * ndl;
                [c[0] * k, c[1] * k, c[2] * k]
            };
            lin[i] = [out[0] as f32, out[1] as f32, out[2] as f32];
        }
    }
    // 2× box downsample (anti-aliasing).
    let (w, h) = (q.camera.width as usize, q.camera.height as usize);
    let f = (w2 / w).max(1);
    let mut img = vec![[0f32; 3]; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = [0f32; 3];
            for dy in 0..f {
                for dx in 0..f {
                    let p = lin[((y * f + dy).min(h2 - 1)) * w2 + (x * f + dx).min(w2 - 1)];
                    s[0] += p[0];
                    s[1] += p[1];
                    s[2] += p[2];
                }
            }
            let k = 1.0 / (f * f) as f32;
            img[y * w + x] = [s[0] * k, s[1] * k, s[2] * k];
        }
    }
    // Slight optical blur.
    let sigma = if q.night {
        rng.range(0.6, 0.9)
    } else {
        rng.range(0.4, 0.7)
    };
    let mut canvas = super::textures::Canvas { w, h, px: img };
    canvas = canvas.blur(sigma);
    // Vignetting, white balance, night cast, noise.
    let vig = rng.range(0.2, 0.35);
    let (cx, cy) = (w as f64 * 0.5, h as f64 * 0.5);
    let rmax2 = cx * cx + cy * cy;
    let mut out = Vec::with_capacity(w * h * 3);
    let night_gain = rng.range(1.6, 2.2);
    for y in 0..h {
        for x in 0..w {
            let p = canvas.px[y * w + x];
            let r2 = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)) / rmax2;
            let v = 1.0 - vig * r2;
            for k in 0..3 {
                let mut c = p[k] as f64 * v * exposure * wb[k];
                if q.night {
                    // Warm sodium/LED cast, high gain and its noise.
                    c *= night_gain * [1.12, 0.95, 0.72][k];
                    c += (0.012 + 0.02 * c.max(0.0).sqrt()) * rng.normal();
                } else {
                    c += 0.006 * rng.normal();
                }
                out.push((c.clamp(0.0, 1.0) * 255.0 + 0.5) as u8);
            }
        }
    }
    Ok(out)
}

/// Encodes RGB8 as JPEG.
pub fn encode_jpeg(rgb: &[u8], w: u32, h: u32, quality: u8) -> Result<Vec<u8>> {
    let mut buf = Vec::new();
    let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, quality);
    image::ImageEncoder::write_image(enc, rgb, w, h, image::ExtendedColorType::Rgb8)
        .map_err(|e| Error::Image(format!("jpeg encode: {e}")))?;
    Ok(buf)
}
