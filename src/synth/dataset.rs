//! Writes a generated town and its queries in the layout the localizer reads (Render2Loc / hloc
//! style):
//!
//! ```text
//! <out>/README.md
//! <out>/map/town.obj, town.mtl, town_<i>.jpg     MAP (photogrammetry-like), local frame
//! <out>/map/town.ply                             (--ply) vertex-coloured MAP, binary
//! <out>/map_geo/town.obj … + metadata.xml        (--georef) MAP relative to a UTM SRSOrigin
//! <out>/map_geo/gt_poses.txt, priors*.txt        (--georef) the poses in the UTM frame
//! <out>/detail/town_detail.obj …                 (--detail) the DETAIL mesh, for debugging
//! <out>/queries/<name>.jpg                       phone_day_0000.jpg, uav_night_0003.jpg, …
//! <out>/queries_intrinsics.txt                   name PINHOLE W H fx fy cx cy
//! <out>/gt_poses.txt, priors.txt, priors_hard.txt   name qw qx qy qz tx ty tz (world→camera)
//! <out>/queries_meta.txt                         kind, time, yaw/pitch/roll, height above ground
//! ```

use super::queries::{self, PriorNoise, QuerySpec, Sun};
use super::rng::Rng;
use super::town::{self, Town, TownSize};
use crate::error::{Error, Result};
use crate::mesh::write::{write_obj, write_ply, ObjWriteOptions, TextureFormat};
use crate::mesh::{Georef, Mesh};
use crate::pose::Pose;
use crate::render::{Map, MapOptions};
use nalgebra::Vector3;
use std::path::Path;
use std::time::Instant;

/// Options of [`generate_dataset`].
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    pub seed: u64,
    pub size: TownSize,
    /// Number of queries; `None`: 4 (tiny), 20 (small), 80 (full).
    pub queries: Option<usize>,
    /// Also write a vertex-coloured binary PLY of the MAP.
    pub ply: bool,
    /// Also write the georeferenced MAP (`map_geo/`, UTM-like coordinates, `metadata.xml`).
    pub georef: bool,
    /// Also write the DETAIL mesh (`detail/`).
    pub detail: bool,
    /// JPEG quality of the query images.
    pub jpeg_quality: u8,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            seed: 1,
            size: TownSize::Small,
            queries: None,
            ply: false,
            georef: false,
            detail: false,
            jpeg_quality: 90,
        }
    }
}

impl SynthOptions {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        if let Some(n) = self.queries {
            if n == 0 || n > 10_000 {
                return Err(Error::invalid(format!("queries {n} must be in 1..=10000")));
            }
        }
        if !(30..=100).contains(&self.jpeg_quality) {
            return Err(Error::invalid(format!(
                "jpeg_quality {} must be in 30..=100",
                self.jpeg_quality
            )));
        }
        Ok(())
    }
    /// The number of queries to make.
    pub fn num_queries(&self) -> usize {
        self.queries.unwrap_or(match self.size {
            TownSize::Tiny => 4,
            TownSize::Small => 20,
            TownSize::Full => 80,
        })
    }
}

/// Figures of one generation.
#[derive(Clone, Debug, Default)]
pub struct SynthStats {
    pub buildings: usize,
    pub trees: usize,
    pub detail_triangles: usize,
    pub map_triangles: usize,
    pub textures: usize,
    pub queries: usize,
    pub town_ms: f64,
    pub plan_ms: f64,
    pub render_ms: f64,
    pub write_ms: f64,
}

/// The UTM-like frame of the georeferenced variant: the town's local origin is at
/// `local_origin` (E, N, H) of EPSG:32650, files are relative to `srs_origin`.
#[derive(Clone, Debug)]
pub struct GeoFrame {
    pub local_origin: Vector3<f64>,
    pub srs_origin: Vector3<f64>,
}

impl GeoFrame {
    /// A seeded frame around E 5xx xxx, N 34xx xxx.
    pub fn new(seed: u64) -> GeoFrame {
        let mut r = Rng::fork(seed, 8);
        let local_origin = Vector3::new(
            500_000.0 + r.range(1000.0, 90_000.0),
            3_400_000.0 + r.range(1000.0, 90_000.0),
            r.range(20.0, 120.0),
        );
        // ContextCapture exports use a rounded SRSOrigin; the remainder stays in the file.
        let srs_origin = Vector3::new(
            (local_origin.x / 100.0).floor() * 100.0,
            (local_origin.y / 100.0).floor() * 100.0,
            0.0,
        );
        GeoFrame {
            local_origin,
            srs_origin,
        }
    }
    /// A local-frame pose in the UTM frame (translation only: the grid is taken as ENU).
    pub fn pose(&self, p: &Pose) -> Pose {
        Pose::from_center(&p.q, &(p.center() + self.local_origin))
    }
}

/// Generates the dataset into `out` (created if needed).
pub fn generate_dataset(out: &Path, opts: &SynthOptions) -> Result<SynthStats> {
    opts.validate()?;
    let mut stats = SynthStats::default();
    let t0 = Instant::now();
    let town = town::generate(opts.seed, opts.size)?;
    stats.town_ms = t0.elapsed().as_secs_f64() * 1e3;
    stats.buildings = town.buildings.len();
    stats.trees = town.props.trees.len();
    stats.detail_triangles = town.detail.num_triangles();
    stats.map_triangles = town.map.num_triangles();
    stats.textures = town.map.textures.len();

    let t1 = Instant::now();
    let mopts = MapOptions::default();
    let day = Map::from_mesh(town.detail.clone(), &mopts)?;
    let specs = queries::plan(&town, &day, opts.num_queries(), opts.seed)?;
    stats.plan_ms = t1.elapsed().as_secs_f64() * 1e3;

    let t2 = Instant::now();
    let night = Map::from_mesh(town.detail_night.clone(), &mopts)?;
    let sun = Sun::random(opts.seed);
    let qdir = out.join("queries");
    std::fs::create_dir_all(&qdir).map_err(|e| Error::io(&qdir, e))?;
    for q in &specs {
        let rgb = queries::render_query(q, &day, &night, &sun)?;
        let quality = if q.night {
            opts.jpeg_quality.saturating_sub(8).max(30)
        } else {
            opts.jpeg_quality
        };
        let jpg = queries::encode_jpeg(&rgb, q.camera.width, q.camera.height, quality)?;
        let p = qdir.join(format!("{}.jpg", q.name));
        std::fs::write(&p, jpg).map_err(|e| Error::io(&p, e))?;
    }
    drop(night);
    drop(day);
    stats.render_ms = t2.elapsed().as_secs_f64() * 1e3;
    stats.queries = specs.len();

    let t3 = Instant::now();
    write_all(out, opts, &town, &specs)?;
    stats.write_ms = t3.elapsed().as_secs_f64() * 1e3;
    write_readme(out, opts, &stats, &town)?;
    Ok(stats)
}

fn write_poses_to(
    dir: &Path,
    specs: &[QuerySpec],
    seed: u64,
    f: &dyn Fn(&Pose) -> Pose,
) -> Result<()> {
    let gt: Vec<(String, Pose)> = specs.iter().map(|q| (format!("{}.jpg", q.name), f(&q.pose))).collect();
    crate::files::write_poses(dir.join("gt_poses.txt"), &gt)?;
    for (file, noise, label) in [
        ("priors.txt", PriorNoise::normal(), 9u64),
        ("priors_hard.txt", PriorNoise::hard(), 10),
    ] {
        let mut rng = Rng::fork(seed, label);
        let mut v = Vec::with_capacity(specs.len());
        for q in specs {
            v.push((format!("{}.jpg", q.name), f(&queries::prior(q, &noise, &mut rng)?)));
        }
        crate::files::write_poses(dir.join(file), &v)?;
    }
    Ok(())
}

fn write_all(out: &Path, opts: &SynthOptions, town: &Town, specs: &[QuerySpec]) -> Result<()> {
    let jpg = ObjWriteOptions {
        world_coords: false,
        texture_format: TextureFormat::Jpeg,
        jpeg_quality: 92,
    };
    write_obj(&town.map, &out.join("map"), "town", &jpg)?;
    if opts.ply {
        write_ply(
            &vertex_coloured(&town.map),
            &out.join("map").join("town.ply"),
            true,
        )?;
    }
    if opts.detail {
        let png = ObjWriteOptions {
            texture_format: TextureFormat::Png,
            ..Default::default()
        };
        write_obj(&town.detail, &out.join("detail"), "town_detail", &png)?;
    }
    let cams: Vec<(String, crate::Camera)> = specs
        .iter()
        .map(|q| (format!("{}.jpg", q.name), q.camera.clone()))
        .collect();
    crate::files::write_intrinsics(out.join("queries_intrinsics.txt"), &cams)?;
    write_poses_to(out, specs, opts.seed, &|p: &Pose| *p)?;
    let mut meta =
        String::from("# name kind time yaw_deg pitch_deg roll_deg height_above_ground_m\n");
    for q in specs {
        meta.push_str(&format!(
            "{} {} {} {:.4} {:.4} {:.4} {:.3}\n",
            q.name,
            q.kind.name(),
            if q.night { "night" } else { "day" },
            q.yaw_deg,
            q.pitch_deg,
            q.roll_deg,
            q.agl_m
        ));
    }
    let mp = out.join("queries_meta.txt");
    std::fs::write(&mp, meta).map_err(|e| Error::io(&mp, e))?;
    if opts.georef {
        let g = GeoFrame::new(opts.seed);
        let mut geo = town.map.clone();
        // Same vertices, now relative to the SRS origin: origin + position = UTM coordinates.
        let shift = g.local_origin - g.srs_origin;
        for p in geo.positions.iter_mut() {
            *p = [
                (p[0] as f64 + shift.x) as f32,
                (p[1] as f64 + shift.y) as f32,
                (p[2] as f64 + shift.z) as f32,
            ];
        }
        geo.origin = g.srs_origin;
        geo.georef = Some(Georef {
            srs: "EPSG:32650".into(),
            srs_origin: [g.srs_origin.x, g.srs_origin.y, g.srs_origin.z],
        });
        let dir = out.join("map_geo");
        write_obj(&geo, &dir, "town", &jpg)?;
        write_poses_to(&dir, specs, opts.seed, &|p: &Pose| g.pose(p))?;
    }
    Ok(())
}

/// The MAP with per-vertex colours sampled from its textures (texture-free, like a coloured
/// photogrammetry point mesh).
pub fn vertex_coloured(m: &Mesh) -> Mesh {
    let mut sum = vec![[0u32; 4]; m.positions.len()];
    for (t, tri) in m.triangles.iter().enumerate() {
        let mat = m.tri_material.get(t).copied().unwrap_or(0) as usize;
        let Some(tex) = m
            .materials
            .get(mat)
            .and_then(|mm| mm.texture)
            .and_then(|k| m.textures.get(k))
        else {
            continue;
        };
        let Some(tuv) = m.tri_texcoords.get(t) else {
            continue;
        };
        for k in 0..3 {
            let uv = m.texcoords[tuv[k] as usize];
            let x =
                ((uv[0] as f64 * tex.width as f64) as i64).clamp(0, tex.width as i64 - 1) as usize;
            let y = (((1.0 - uv[1] as f64) * tex.height as f64) as i64)
                .clamp(0, tex.height as i64 - 1) as usize;
            let o = (y * tex.width as usize + x) * 3;
            let s = &mut sum[tri[k] as usize];
            s[0] += tex.rgb[o] as u32;
            s[1] += tex.rgb[o + 1] as u32;
            s[2] += tex.rgb[o + 2] as u32;
            s[3] += 1;
        }
    }
    let colors = sum
        .iter()
        .map(|s| {
            if s[3] == 0 {
                [128, 128, 128]
            } else {
                [
                    (s[0] / s[3]) as u8,
                    (s[1] / s[3]) as u8,
                    (s[2] / s[3]) as u8,
                ]
            }
        })
        .collect();
    Mesh {
        origin: m.origin,
        positions: m.positions.clone(),
        triangles: m.triangles.clone(),
        colors,
        georef: m.georef.clone(),
        ..Default::default()
    }
}

fn write_readme(out: &Path, opts: &SynthOptions, s: &SynthStats, town: &Town) -> Result<()> {
    let n = PriorNoise::normal();
    let h = PriorNoise::hard();
    let text = format!(
        "# Synthetic cross-view town (renderloc synth)\n\n\
Generated by `renderloc synth --seed {seed} --size {size} --queries {nq}`{ply}{geo}. Deterministic: the same\n\
seed gives the same files.\n\n\
- Town: {side:.0} m square, {b} buildings, {t} trees; DETAIL {dt} triangles, MAP {mt} triangles.\n\
- Frame: local East-North-Up, metres, +Z up, origin at the town centre.\n\
- Poses: world-to-camera `x_cam = R·X + t`, lines `name qw qx qy qz tx ty tz` (Hamilton quaternion),\n\
  camera axes as OpenCV (+x right, +y down, +z forward).\n\
- Intrinsics: hloc format `name PINHOLE W H fx fy cx cy`, pixel centres at (0.5, 0.5) (COLMAP).\n\n\
## Files\n\n\
- `map/town.obj` (+ `town.mtl`, `town_<i>.jpg`): the MAP, imitating an aerial photogrammetry\n\
  export: street furniture dropped, trees as blobs, cars and rooftop units as boxes, ±{noise:.0} cm\n\
  vertex noise on subdivided surfaces, half-resolution, blurred textures with another white balance.\n\
- `map/town.ply` (with `--ply`): the MAP with vertex colours (binary PLY).\n\
- `map_geo/` (with `--georef`): the same MAP relative to a UTM-like SRSOrigin (EPSG:32650,\n\
  `metadata.xml`), with `gt_poses.txt`, `priors.txt`, `priors_hard.txt` in that frame.\n\
- `detail/` (with `--detail`): the DETAIL mesh the queries were rendered from.\n\
- `queries/<name>.jpg`: `phone_day_*`, `phone_night_*`, `uav_day_*`, `uav_night_*`. Phone: 640×480,\n\
  1.5 m above the ground, facing buildings 5–40 m away, horizontal FOV 55–68°. UAV: 768×512,\n\
  20–60 m above the ground, pitch −30…−60°, FOV 68–78°. Day: sun + ambient lighting. Night:\n\
  dark, warm cast, lit windows/shops/lamps, high noise. All: vignetting, slight blur, JPEG.\n\
- `queries_intrinsics.txt`, `gt_poses.txt`: the cameras and ground-truth poses.\n\
- `priors.txt`: GT disturbed like phone/drone sensors: x-y uniform in a {nr:.0} m disc, yaw uniform\n\
  ±{nyp:.0}° (phone) / ±{nyu:.0}° (UAV), pitch and roll Gaussian σ = {npr:.0}°, height Gaussian σ = {nhp:.0} m\n\
  (phone; recompute it from the map) / {nhu:.0} m (UAV altitude).\n\
- `priors_hard.txt`: the same with {hr:.0} m, ±{hyp:.0}° / ±{hyu:.0}°, σ {hpr:.0}°, σ {hhp:.0} m / {hhu:.0} m.\n\
- `queries_meta.txt`: kind, time of day, GT yaw/pitch/roll (compass yaw clockwise from north,\n\
  pitch up positive, roll right positive) and height above ground per query.\n",
        seed = opts.seed,
        size = opts.size.name(),
        nq = s.queries,
        ply = if opts.ply { " --ply" } else { "" },
        geo = if opts.georef { " --georef" } else { "" },
        side = town.params.size_m,
        b = s.buildings,
        t = s.trees,
        dt = s.detail_triangles,
        mt = s.map_triangles,
        noise = town.params.map_noise_m * 100.0,
        nr = n.xy_radius_m,
        nyp = n.yaw_half_range_phone_deg,
        nyu = n.yaw_half_range_uav_deg,
        npr = n.pitch_roll_sigma_deg,
        nhp = n.height_sigma_phone_m,
        nhu = n.height_sigma_uav_m,
        hr = h.xy_radius_m,
        hyp = h.yaw_half_range_phone_deg,
        hyu = h.yaw_half_range_uav_deg,
        hpr = h.pitch_roll_sigma_deg,
        hhp = h.height_sigma_phone_m,
        hhu = h.height_sigma_uav_m,
    );
    let p = out.join("README.md");
    std::fs::write(&p, text).map_err(|e| Error::io(&p, e))
}
