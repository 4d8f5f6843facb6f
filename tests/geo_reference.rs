//! Geodesy against PROJ (pyproj in the reference venv): Transverse Mercator forward/inverse,
//! meridian convergence and scale for UTM north/south and CGCS2000 Gauss–Krüger zones on seeded
//! random points across each zone (including its edges), ECEF and topocentric ENU.

mod common;

use nalgebra::Vector3;
use renderloc::geo::{geodetic_to_ecef, prior_pose, Crs, Ellipsoid, Geodetic, LocalEnu, PriorKind, SensorPrior};
use std::fmt::Write as _;

/// SplitMix64 → uniform [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// Reads request lines from argv[1] and prints one answer line per request.
const SCRIPT: &str = r#"
import sys, pyproj
tf, ti, pj = {}, {}, {}
out = []
for line in open(sys.argv[1]):
    t = line.split()
    if t[0] == 'F':
        code, lat, lon = int(t[1]), float(t[2]), float(t[3])
        if code not in tf:
            c = pyproj.CRS.from_epsg(code)
            tf[code] = pyproj.Transformer.from_crs(c.geodetic_crs, c, always_xy=True)
            pj[code] = pyproj.Proj(c)
        e, n = tf[code].transform(lon, lat)
        f = pj[code].get_factors(lon, lat)
        out.append('%r %r %r %r' % (e, n, f.meridian_convergence, f.meridional_scale))
    elif t[0] == 'I':
        code, e, n = int(t[1]), float(t[2]), float(t[3])
        if code not in ti:
            c = pyproj.CRS.from_epsg(code)
            ti[code] = pyproj.Transformer.from_crs(c, c.geodetic_crs, always_xy=True)
        lon, lat = ti[code].transform(e, n)
        out.append('%r %r' % (lat, lon))
    elif t[0] == 'C':
        if 'C' not in tf:
            tf['C'] = pyproj.Transformer.from_crs(4979, 4978, always_xy=True)
        x, y, z = tf['C'].transform(float(t[2]), float(t[1]), float(t[3]))
        out.append('%r %r %r' % (x, y, z))
    elif t[0] == 'T':
        lat0, lon0, h0, lat, lon, h = map(float, t[1:])
        p = pyproj.Transformer.from_pipeline(
            '+proj=pipeline +step +proj=axisswap +order=2,1 +step +proj=unitconvert +xy_in=deg +xy_out=rad '
            '+step +proj=cart +ellps=WGS84 +step +proj=topocentric +ellps=WGS84 '
            '+lat_0=%r +lon_0=%r +h_0=%r' % (lat0, lon0, h0))
        out.append('%r %r %r' % p.transform(lat, lon, h))
    elif t[0] == 'P':
        code, lat, lon, az, dist = int(t[1]), float(t[2]), float(t[3]), float(t[4]), float(t[5])
        c = pyproj.CRS.from_epsg(code)
        lon2, lat2, _ = c.get_geod().fwd(lon, lat, az, dist)
        tr = pyproj.Transformer.from_crs(c.geodetic_crs, c, always_xy=True)
        e1, n1 = tr.transform(lon, lat)
        e2, n2 = tr.transform(lon2, lat2)
        out.append('%r %r %r %r' % (e1, n1, e2, n2))
print('\n'.join(out))
"#;

fn run_reference(requests: &str, name: &str) -> Vec<Vec<f64>> {
    let dir = common::scratch(name);
    let path = dir.join("requests.txt");
    std::fs::write(&path, requests).unwrap();
    let out = common::run_python(SCRIPT, &[path.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(&dir);
    out.lines()
        .map(|l| l.split_whitespace().map(|v| v.parse::<f64>().unwrap()).collect())
        .collect()
}

/// (EPSG code, central meridian, half-width of the zone in degrees, latitude range).
const ZONES: &[(u32, f64, f64, (f64, f64))] = &[
    (32601, -177.0, 3.0, (0.0, 84.0)), // wraps across the antimeridian at its west edge
    (32631, 3.0, 3.0, (0.0, 84.0)),
    (32650, 117.0, 3.0, (0.0, 84.0)),
    (32660, 177.0, 3.0, (0.0, 84.0)),
    (32719, -69.0, 3.0, (-80.0, 0.0)),
    (32733, 15.0, 3.0, (-80.0, 0.0)),
    (32756, 153.0, 3.0, (-80.0, 0.0)),
    (4534, 75.0, 1.5, (18.0, 54.0)),
    (4547, 114.0, 1.5, (18.0, 54.0)),
    (4554, 135.0, 1.5, (18.0, 54.0)),
    (4527, 117.0, 1.5, (18.0, 54.0)), // 3° zone 39 with the zone number in the false easting
    (4499, 123.0, 3.0, (18.0, 54.0)), // 6° zone 21
    (4508, 111.0, 3.0, (18.0, 54.0)), // 6° CM 111E
    (25832, 9.0, 3.0, (35.0, 72.0)),  // ETRS89 / UTM 32N (GRS80)
];

const N_PER_ZONE: usize = 150;

fn wrap(lon: f64) -> f64 {
    if lon > 180.0 {
        lon - 360.0
    } else if lon <= -180.0 {
        lon + 360.0
    } else {
        lon
    }
}

/// Points across the zone plus 0.5° of overlap beyond each edge, with a share exactly at the edge.
fn zone_points(rng: &mut Rng, cm: f64, half: f64, lat: (f64, f64)) -> Vec<(f64, f64)> {
    (0..N_PER_ZONE)
        .map(|i| {
            let la = rng.range(lat.0, lat.1);
            let d = match i % 5 {
                0 => half * if rng.next() < 0.5 { -1.0 } else { 1.0 },
                _ => rng.range(-half - 0.5, half + 0.5),
            };
            (la, wrap(cm + d))
        })
        .collect()
}

#[test]
fn transverse_mercator_matches_proj_within_a_millimetre() {
    let mut rng = Rng(20260613);
    let mut req = String::new();
    let mut cases = Vec::new();
    for &(code, cm, half, lat) in ZONES {
        for (la, lo) in zone_points(&mut rng, cm, half, lat) {
            writeln!(req, "F {code} {la:?} {lo:?}").unwrap();
            cases.push((code, la, lo));
        }
    }
    let refs = run_reference(&req, "tm-forward");
    assert_eq!(refs.len(), cases.len());
    let (mut max_fwd, mut max_gamma, mut max_k) = (0.0f64, 0.0f64, 0.0f64);
    let mut inv_req = String::new();
    for ((code, la, lo), r) in cases.iter().zip(&refs) {
        let crs = Crs::from_epsg(*code).unwrap();
        let x = crs.from_geodetic(&Geodetic::new(*la, *lo, 0.0).unwrap()).unwrap();
        let err = (x.x - r[0]).hypot(x.y - r[1]);
        assert!(
            err <= 1e-3,
            "EPSG:{code} forward at {la},{lo}: ours {:?}, PROJ {:?}, {err} m",
            (x.x, x.y),
            (r[0], r[1])
        );
        max_fwd = max_fwd.max(err);
        let Crs::Projected { tm, .. } = crs else { panic!() };
        let (g, k) = tm.convergence_and_scale(*la, *lo).unwrap();
        assert!(
            (g - r[2]).abs() < 1e-7,
            "EPSG:{code} convergence at {la},{lo}: {g} vs {}",
            r[2]
        );
        assert!(
            (k - r[3]).abs() < 1e-7,
            "EPSG:{code} scale at {la},{lo}: {k} vs {}",
            r[3]
        );
        max_gamma = max_gamma.max((g - r[2]).abs());
        max_k = max_k.max((k - r[3]).abs());
        // Inverse requests: PROJ's easting/northing jittered by up to ±50 m.
        let (e, n) = (r[0] + rng.range(-50.0, 50.0), r[1] + rng.range(-50.0, 50.0));
        writeln!(inv_req, "I {code} {e:?} {n:?}").unwrap();
    }
    let inv_refs = run_reference(&inv_req, "tm-inverse");
    let mut max_inv = 0.0f64;
    for (line, r) in inv_req.lines().zip(&inv_refs) {
        let t: Vec<&str> = line.split_whitespace().collect();
        let code: u32 = t[1].parse().unwrap();
        let (e, n): (f64, f64) = (t[2].parse().unwrap(), t[3].parse().unwrap());
        let g = Crs::from_epsg(code)
            .unwrap()
            .to_geodetic(&Vector3::new(e, n, 0.0))
            .unwrap();
        // Ground distance between our and PROJ's answers.
        let ell = Ellipsoid::WGS84;
        let dn = (g.lat_deg - r[0]).to_radians() * ell.a_m;
        let de = wrap(g.lon_deg - r[1]).to_radians() * ell.a_m * r[0].to_radians().cos();
        let err = dn.hypot(de);
        assert!(
            err <= 1e-3,
            "EPSG:{code} inverse at {e},{n}: ours {:?}, PROJ {:?}, {err} m",
            (g.lat_deg, g.lon_deg),
            r
        );
        max_inv = max_inv.max(err);
    }
    eprintln!(
        "TM vs PROJ over {} points: max forward {max_fwd:.3e} m, max inverse {max_inv:.3e} m, \
         max convergence {max_gamma:.3e}°, max scale {max_k:.3e}",
        cases.len()
    );
}

#[test]
fn ecef_and_enu_match_proj() {
    let mut rng = Rng(77);
    let mut req = String::new();
    let mut pts = Vec::new();
    for _ in 0..200 {
        let g = Geodetic::new(
            rng.range(-90.0, 90.0),
            rng.range(-180.0, 180.0),
            rng.range(-500.0, 9000.0),
        )
        .unwrap();
        writeln!(req, "C {:?} {:?} {:?}", g.lat_deg, g.lon_deg, g.h_m).unwrap();
        pts.push(g);
    }
    let origin = Geodetic::new(31.2304, 121.4737, 12.5).unwrap();
    let mut enu_pts = Vec::new();
    for _ in 0..50 {
        let g = Geodetic::new(
            origin.lat_deg + rng.range(-0.1, 0.1),
            origin.lon_deg + rng.range(-0.1, 0.1),
            rng.range(-20.0, 600.0),
        )
        .unwrap();
        writeln!(
            req,
            "T {:?} {:?} {:?} {:?} {:?} {:?}",
            origin.lat_deg, origin.lon_deg, origin.h_m, g.lat_deg, g.lon_deg, g.h_m
        )
        .unwrap();
        enu_pts.push(g);
    }
    let refs = run_reference(&req, "ecef-enu");
    let ell = Ellipsoid::WGS84;
    let mut max_ecef = 0.0f64;
    for (g, r) in pts.iter().zip(&refs) {
        let x = geodetic_to_ecef(&ell, g).unwrap();
        let err = (x - Vector3::new(r[0], r[1], r[2])).norm();
        assert!(err < 1e-6, "ECEF of {g:?}: {x:?} vs {r:?}");
        max_ecef = max_ecef.max(err);
        // And back: within a micrometre of the position.
        let b = renderloc::geo::ecef_to_geodetic(&ell, &x).unwrap();
        assert!((geodetic_to_ecef(&ell, &b).unwrap() - x).norm() < 1e-6);
    }
    let frame = LocalEnu::new(ell, origin).unwrap();
    let mut max_enu = 0.0f64;
    for (g, r) in enu_pts.iter().zip(&refs[pts.len()..]) {
        let e = frame.geodetic_to_enu(g).unwrap();
        let err = (e - Vector3::new(r[0], r[1], r[2])).norm();
        assert!(err < 1e-6, "ENU of {g:?}: {e:?} vs {r:?}");
        max_enu = max_enu.max(err);
        let b = frame.enu_to_geodetic(&e).unwrap();
        assert!((frame.geodetic_to_enu(&b).unwrap() - e).norm() < 1e-6);
    }
    eprintln!(
        "ECEF vs PROJ max {max_ecef:.3e} m over {}; ENU vs PROJ max {max_enu:.3e} m over {}",
        pts.len(),
        enu_pts.len()
    );
}

/// A prior's heading is relative to true north: in the grid, the camera must look along the
/// projected geodesic that PROJ traces from the camera along that azimuth (so the meridian
/// convergence, up to several degrees at zone edges, is corrected).
#[test]
fn prior_heading_follows_true_north_in_the_grid() {
    let mut rng = Rng(4242);
    let mut req = String::new();
    let mut cases = Vec::new();
    for &(code, cm, half, lat) in ZONES {
        for _ in 0..10 {
            let (la, lo) = (
                rng.range(lat.0, lat.1.min(70.0)),
                wrap(cm + rng.range(-half - 0.5, half + 0.5)),
            );
            let heading = rng.range(-180.0, 180.0);
            writeln!(req, "P {code} {la:?} {lo:?} {heading:?} 10.0").unwrap();
            cases.push((code, la, lo, heading));
        }
    }
    let refs = run_reference(&req, "prior-heading");
    let (mut max_err, mut max_conv) = (0.0f64, 0.0f64);
    for ((code, la, lo, heading), r) in cases.iter().zip(&refs) {
        let crs = Crs::from_epsg(*code).unwrap();
        let origin = Vector3::new(r[0].round(), r[1].round(), 0.0);
        let sensor = SensorPrior {
            latitude_deg: *la,
            longitude_deg: *lo,
            altitude_m: Some(100.0),
            heading_deg: *heading,
            pitch_deg: Some(0.0),
            ..Default::default()
        };
        let never = |_: f64, _: f64| -> renderloc::Result<Option<f64>> { Ok(None) };
        let pose = prior_pose(&sensor, &crs, origin, PriorKind::Uav, &never).unwrap();
        let c = pose.center() + origin;
        assert!(
            (c.x - r[0]).hypot(c.y - r[1]) < 1e-3,
            "EPSG:{code} centre {c:?} vs {r:?}"
        );
        let f = pose.forward();
        assert!(f.z.abs() < 1e-9);
        let ours = f.x.atan2(f.y).to_degrees();
        let proj = (r[2] - r[0]).atan2(r[3] - r[1]).to_degrees();
        let mut d = ours - proj;
        d -= 360.0 * (d / 360.0).round();
        assert!(
            d.abs() < 1e-4,
            "EPSG:{code} at {la},{lo} heading {heading}: grid bearing {ours} vs PROJ {proj}"
        );
        max_err = max_err.max(d.abs());
        let mut conv = heading - proj;
        conv -= 360.0 * (conv / 360.0).round();
        max_conv = max_conv.max(conv.abs());
    }
    eprintln!("prior grid bearing vs PROJ: max error {max_err:.3e}° (convergence corrected up to {max_conv:.3}°)");
}
