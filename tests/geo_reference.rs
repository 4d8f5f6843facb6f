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

/// Definitions as PROJ writes them (WKT1 GDAL / ESRI, WKT2 2015 / 2019 of EPSG codes; a
/// `+towgs84` CRS as WKT1 `TOWGS84` and WKT2 `BOUNDCRS`) and codes of our table, with PROJ's
/// answers on the same text: `list` prints `west south east north shifted text` per definition;
/// `ref FILE` answers `F i lat lon` (forward), `I i e n` (inverse), `G i lat lon` (convergence).
/// A shifted definition's geodetic side is WGS 84 (EPSG:4326), the others' their own datum.
const WKT_SCRIPT: &str = r#"
import sys, pyproj
codes = [4547, 32650, 32760, 2154, 3946, 3034, 3006, 2193, 27700]
versions = ['WKT1_GDAL', 'WKT1_ESRI', 'WKT2_2015', 'WKT2_2019']
towgs = ('+proj=tmerc +lat_0=49 +lon_0=-2 +k=0.9996012717 +x_0=400000 +y_0=-100000 +ellps=airy '
         '+towgs84=446.448,-125.157,542.06,0.15,0.247,0.842,-20.489 +units=m +no_defs')
defs = []
for c in codes:
    crs = pyproj.CRS.from_epsg(c)
    a = crs.area_of_use
    for v in versions:
        defs.append((crs.to_wkt(v), crs, (a.west, a.south, a.east, a.north), False))
b = pyproj.CRS.from_proj4(towgs)
for v in ['WKT1_GDAL', 'WKT2_2019']:
    defs.append((b.to_wkt(v), b, (-7.5, 50.0, 1.7, 58.0), True))
for c in [2154, 3946, 3006, 2193, 27700]:
    crs = pyproj.CRS.from_epsg(c)
    a = crs.area_of_use
    defs.append(('EPSG:%d' % c, crs, (a.west, a.south, a.east, a.north), c == 27700))
if sys.argv[1] == 'list':
    for w, _, box, shifted in defs:
        print('%r %r %r %r %d %s' % (box + (int(shifted), w)))
    sys.exit(0)
out, cache = [], {}
for line in open(sys.argv[2]):
    t = line.split()
    i = int(t[1])
    w, crs, _, shifted = defs[i]
    if i not in cache:
        src = pyproj.CRS.from_epsg(4326) if shifted else crs.geodetic_crs
        cache[i] = (pyproj.Transformer.from_crs(src, crs, always_xy=True), pyproj.Proj(crs))
    tf, pj = cache[i]
    x, y = float(t[2]), float(t[3])
    if t[0] == 'F':
        out.append('%r %r' % tf.transform(y, x))
    elif t[0] == 'I':
        lon, lat = tf.transform(x, y, direction='INVERSE')
        out.append('%r %r' % (lat, lon))
    else:
        if shifted:
            # The convergence where the point is on the CRS's own datum.
            base = crs.source_crs if crs.is_bound else crs
            e, n = tf.transform(y, x)
            x, y = pyproj.Transformer.from_crs(base.geodetic_crs, base, always_xy=True).transform(e, n, direction='INVERSE')[::-1]
            pj = pyproj.Proj(base)
        out.append('%r' % pj.get_factors(y, x).meridian_convergence)
print('\n'.join(out))
"#;

#[test]
fn wkt_definitions_and_new_table_codes_match_proj() {
    let defs_text = common::run_python(WKT_SCRIPT, &["list"]);
    let mut defs = Vec::new();
    for line in defs_text.lines() {
        let mut it = line.splitn(6, ' ');
        let b: Vec<f64> = (0..4).map(|_| it.next().unwrap().parse().unwrap()).collect();
        let shifted = it.next().unwrap() == "1";
        let text = it.next().unwrap().to_string();
        let crs = Crs::parse(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        defs.push((b, shifted, text, crs));
    }
    assert_eq!(defs.len(), 9 * 4 + 2 + 5);
    // The shifted definitions carry their shift, the others none (WKT1/2 of EPSG:27700 state no
    // TOWGS84, so they are projection-only).
    for (_, shifted, text, crs) in &defs {
        let has = matches!(crs, Crs::Defined { to_wgs84: Some(_), .. });
        assert_eq!(has, *shifted, "{text}");
    }
    let mut rng = Rng(20261225);
    let mut req = String::new();
    let mut cases = Vec::new();
    for (i, (b, _, _, crs)) in defs.iter().enumerate() {
        // The area of use, 2 % in from its edges.
        let (w, s, e, n) = (b[0], b[1], b[2], b[3]);
        let (dw, dn) = ((e - w) * 0.02, (n - s) * 0.02);
        for _ in 0..25 {
            let lat = rng.range(s + dn, n - dn);
            let lon = rng.range(w + dw, e - dw);
            let ours = crs.from_geodetic(&Geodetic::new(lat, lon, 0.0).unwrap()).unwrap();
            writeln!(req, "F {i} {lat:?} {lon:?}").unwrap();
            writeln!(req, "I {i} {:?} {:?}", ours.x, ours.y).unwrap();
            writeln!(req, "G {i} {lat:?} {lon:?}").unwrap();
            cases.push((i, lat, lon, ours));
        }
    }
    let dir = common::scratch("wkt-ref");
    let path = dir.join("requests.txt");
    std::fs::write(&path, &req).unwrap();
    let out = common::run_python(WKT_SCRIPT, &["ref", path.to_str().unwrap()]);
    let _ = std::fs::remove_dir_all(&dir);
    let refs: Vec<Vec<f64>> = out.lines().map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(refs.len(), 3 * cases.len());
    let (mut max_fwd, mut max_inv, mut max_gamma) = (0.0f64, 0.0f64, 0.0f64);
    for (k, (i, lat, lon, ours)) in cases.iter().enumerate() {
        let (f, inv, g) = (&refs[3 * k], &refs[3 * k + 1], &refs[3 * k + 2]);
        let d = (ours.x - f[0]).hypot(ours.y - f[1]);
        assert!(d < 1e-3, "forward {d} m at {lat}, {lon}: {}", defs[*i].2);
        max_fwd = max_fwd.max(d);
        // Inverse of our own projection of the point: ours as PROJ's, and back on the point. A
        // datum shift in 2D (heights dropped on each side, as PROJ does) does not invert exactly:
        // the height the shift gives on the far side is set to 0 on the way back (~1 cm).
        let back = defs[*i].3.to_geodetic(ours).unwrap();
        let di = (back.lat_deg - inv[0]).abs().max((back.lon_deg - inv[1]).abs());
        assert!(di < 1e-8, "inverse {di}° from PROJ's at {lat}, {lon}: {}", defs[*i].2);
        max_inv = max_inv.max(di);
        let round = (back.lat_deg - lat).abs().max((back.lon_deg - lon).abs());
        assert!(round < if defs[*i].1 { 2e-7 } else { 1e-10 }, "round trip {round}°: {}", defs[*i].2);
        // Convergence through the rotation the priors use (grid bearing = true bearing − γ).
        let r = defs[*i].3.rotation_from_enu_at(&Geodetic::new(*lat, *lon, 0.0).unwrap()).unwrap();
        let gamma = r.matrix()[(1, 0)].atan2(r.matrix()[(0, 0)]).to_degrees();
        let dg = (gamma - g[0]).abs();
        assert!(dg < 1e-6, "convergence {gamma}° vs PROJ {}° at {lat}, {lon}: {}", g[0], defs[*i].2);
        max_gamma = max_gamma.max(dg);
    }
    println!("WKT / table definitions vs PROJ: forward ≤ {max_fwd:.2e} m, inverse ≤ {max_inv:.2e}°, convergence ≤ {max_gamma:.2e}°");
}
