//! Pose files and intrinsics lists, one record per line.
//!
//! - Pose files: `name qw qx qy qz tx ty tz`, a world-to-camera pose (`x_cam = R·X + t`, Hamilton
//!   quaternion). Quaternions are normalised on read; a zero or non-finite quaternion is an error.
//!   Written with the canonical sign `qw ≥ 0` and full f64 precision (shortest round-trip form).
//! - Intrinsics lists (hloc query lists): `name MODEL W H params…` with COLMAP model names and
//!   parameter order (see [`crate::camera::Camera::parse`]).
//!
//! In both formats the name is the first whitespace-separated token and may contain `/` (hloc
//! uses relative image paths); it cannot contain whitespace. Blank lines and lines whose first
//! non-blank character is `#` are ignored. A trailing `\r` (CRLF files) is accepted. Duplicate
//! names are an error. Every malformed line gives [`Error::Parse`] with the file and 1-based line.

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::geo::SensorPrior;
use crate::localize::PriorAccuracy;
use crate::pose::Pose;
use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::Path;

/// Reads a pose file (`name qw qx qy qz tx ty tz` per line), in file order.
pub fn read_poses(path: impl AsRef<Path>) -> Result<Vec<(String, Pose)>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    parse_poses_str(&text, &path.display().to_string())
}

/// Parses the text of a pose file; `source` names it in errors (a path, or e.g. `"<string>"`).
pub fn parse_poses_str(text: &str, source: &str) -> Result<Vec<(String, Pose)>> {
    parse_named_numbers::<7, _>(text, source, "name qw qx qy qz tx ty tz", |name, v| {
        pose_from_fields(v).map_err(|e| format!("pose of {name:?}: {}", inner_msg(&e)))
    })
}

/// The records of a `name number…` list (pose files, prior-accuracy lists): exactly `N` numbers
/// after the name (`fields` spells the line out in the error), each record converted by
/// `convert` (its error message gets the file and line), names unique.
fn parse_named_numbers<const N: usize, T>(
    text: &str,
    source: &str,
    fields: &str,
    convert: impl Fn(&str, &[f64; N]) -> std::result::Result<T, String>,
) -> Result<Vec<(String, T)>> {
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    for (lineno, line) in records(text) {
        let tok: Vec<&str> = line.split_whitespace().collect();
        if tok.len() != N + 1 {
            return Err(Error::parse(source, lineno, format!("expected {} fields \"{fields}\", got {}", N + 1, tok.len())));
        }
        let mut v = [0.0f64; N];
        for (i, s) in tok[1..].iter().enumerate() {
            v[i] = s
                .parse::<f64>()
                .map_err(|_| Error::parse(source, lineno, format!("field {} is not a number: {s:?}", i + 2)))?;
        }
        let value = convert(tok[0], &v).map_err(|m| Error::parse(source, lineno, m))?;
        let name = tok[0].to_string();
        if !seen.insert(name.clone()) {
            return Err(Error::parse(source, lineno, format!("duplicate name {name:?}")));
        }
        out.push((name, value));
    }
    Ok(out)
}

/// Reads a prior-accuracy list (`name horizontal_m heading_deg` per line: the 68 % horizontal
/// radius and the heading's standard deviation, see [`crate::localize::PriorAccuracy`]).
pub fn read_prior_accuracies(path: impl AsRef<Path>) -> Result<Vec<(String, PriorAccuracy)>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    parse_prior_accuracies_str(&text, &path.display().to_string())
}

/// Parses the text of a prior-accuracy list; `source` names it in errors.
pub fn parse_prior_accuracies_str(text: &str, source: &str) -> Result<Vec<(String, PriorAccuracy)>> {
    parse_named_numbers::<2, _>(text, source, "name horizontal_m heading_deg", |name, v| {
        let acc = PriorAccuracy { horizontal_m: v[0], heading_deg: v[1] };
        acc.validate().map(|()| acc).map_err(|e| format!("{name:?}: {}", inner_msg(&e)))
    })
}

/// Reads a sensor-prior list: `name lat_deg lon_deg alt_m heading_deg pitch_deg roll_deg` per
/// line — WGS 84 position, altitude or `-` (a phone's height comes from the map), the camera's
/// compass heading (clockwise from true north), pitch (up positive) and roll (clockwise seen from
/// behind), as [`crate::geo::SensorPrior`] defines them; a DJI photo's `GimbalYawDegree`,
/// `GimbalPitchDegree` and `GimbalRollDegree` are these three.
pub fn read_sensor_priors(path: impl AsRef<Path>) -> Result<Vec<(String, SensorPrior)>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    parse_sensor_priors_str(&text, &path.display().to_string())
}

/// Parses the text of a sensor-prior list; `source` names it in errors.
pub fn parse_sensor_priors_str(text: &str, source: &str) -> Result<Vec<(String, SensorPrior)>> {
    const FIELDS: &str = "name lat_deg lon_deg alt_m|- heading_deg pitch_deg roll_deg";
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    for (lineno, line) in records(text) {
        let tok: Vec<&str> = line.split_whitespace().collect();
        if tok.len() != 7 {
            return Err(Error::parse(source, lineno, format!("expected 7 fields \"{FIELDS}\", got {}", tok.len())));
        }
        let num = |i: usize| {
            tok[i].parse::<f64>().map_err(|_| Error::parse(source, lineno, format!("field {} is not a number: {:?}", i + 1, tok[i])))
        };
        let altitude_m = if tok[3] == "-" { None } else { Some(num(3)?) };
        let sp = SensorPrior {
            latitude_deg: num(1)?,
            longitude_deg: num(2)?,
            altitude_m,
            heading_deg: num(4)?,
            pitch_deg: Some(num(5)?),
            roll_deg: Some(num(6)?),
            ..SensorPrior::default()
        };
        sp.validate().map_err(|e| Error::parse(source, lineno, format!("{:?}: {}", tok[0], inner_msg(&e))))?;
        check_name(tok[0], &mut seen).map_err(|e| Error::parse(source, lineno, inner_msg(&e)))?;
        out.push((tok[0].to_string(), sp));
    }
    Ok(out)
}

/// Writes a pose file, one `name qw qx qy qz tx ty tz` line per pose (qw ≥ 0, full precision).
/// Names must be non-empty, free of whitespace, not start with `#`, and unique; poses finite.
pub fn write_poses(path: impl AsRef<Path>, poses: &[(String, Pose)]) -> Result<()> {
    let path = path.as_ref();
    let text = poses_to_string(poses)?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// The text [`write_poses`] writes (for the C ABI and tests).
pub fn poses_to_string(poses: &[(String, Pose)]) -> Result<String> {
    let mut seen = HashSet::new();
    let mut s = String::new();
    for (name, pose) in poses {
        check_name(name, &mut seen)?;
        if !pose.is_finite() {
            return Err(Error::invalid(format!("pose of {name:?} is not finite")));
        }
        let q = pose.wxyz();
        let t = pose.t;
        // `{:?}` prints the shortest string that parses back to the same f64.
        let _ = writeln!(
            s,
            "{name} {:?} {:?} {:?} {:?} {:?} {:?} {:?}",
            q[0], q[1], q[2], q[3], t.x, t.y, t.z
        );
    }
    Ok(s)
}

/// Reads an intrinsics list (`name MODEL W H params…` per line), in file order.
pub fn read_intrinsics(path: impl AsRef<Path>) -> Result<Vec<(String, Camera)>> {
    let path = path.as_ref();
    let text = read_text(path)?;
    parse_intrinsics_str(&text, &path.display().to_string())
}

/// Parses the text of an intrinsics list; `source` names it in errors.
pub fn parse_intrinsics_str(text: &str, source: &str) -> Result<Vec<(String, Camera)>> {
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    for (lineno, line) in records(text) {
        let line = line.trim_start();
        let (name, rest) = match line.find(char::is_whitespace) {
            Some(i) => (&line[..i], &line[i..]),
            None => {
                return Err(Error::parse(
                    source,
                    lineno,
                    "expected \"name MODEL W H params…\", got only a name",
                ))
            }
        };
        let cam = Camera::parse(rest)
            .map_err(|e| Error::parse(source, lineno, format!("camera of {name:?}: {}", inner_msg(&e))))?;
        if !seen.insert(name.to_string()) {
            return Err(Error::parse(source, lineno, format!("duplicate name {name:?}")));
        }
        out.push((name.to_string(), cam));
    }
    Ok(out)
}

/// Writes an intrinsics list, one `name MODEL W H params…` line per camera (exact round trip).
pub fn write_intrinsics(path: impl AsRef<Path>, cameras: &[(String, Camera)]) -> Result<()> {
    let path = path.as_ref();
    let text = intrinsics_to_string(cameras)?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// The text [`write_intrinsics`] writes.
pub fn intrinsics_to_string(cameras: &[(String, Camera)]) -> Result<String> {
    let mut seen = HashSet::new();
    let mut s = String::new();
    for (name, cam) in cameras {
        check_name(name, &mut seen)?;
        let _ = writeln!(s, "{name} {}", cam.to_colmap_string());
    }
    Ok(s)
}

fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    String::from_utf8(bytes).map_err(|e| {
        // Report the line of the first invalid byte so the user can find it.
        let upto = &e.as_bytes()[..e.utf8_error().valid_up_to()];
        let line = 1 + upto.iter().filter(|&&b| b == b'\n').count();
        Error::parse(path, line, "not valid UTF-8")
    })
}

/// A pose from `qw qx qy qz tx ty tz`. A quaternion already unit to within a few ulps is kept
/// bit for bit, so that write → read → write is the identity; others are normalised.
fn pose_from_fields(v: &[f64; 7]) -> Result<Pose> {
    let pose = Pose::from_wxyz([v[0], v[1], v[2], v[3]], [v[4], v[5], v[6]])?;
    let n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + v[3] * v[3];
    if (n2 - 1.0).abs() <= 4.0 * f64::EPSILON {
        let q = nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]);
        return Ok(Pose::new(nalgebra::UnitQuaternion::new_unchecked(q), pose.t));
    }
    Ok(pose)
}

/// Non-blank, non-comment lines with their 1-based numbers.
fn records(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().filter_map(|(i, l)| {
        let l = l.strip_suffix('\r').unwrap_or(l);
        let t = l.trim();
        if t.is_empty() || t.starts_with('#') {
            None
        } else {
            Some((i + 1, t))
        }
    })
}

fn check_name(name: &str, seen: &mut HashSet<String>) -> Result<()> {
    if name.is_empty() || name.chars().any(char::is_whitespace) || name.starts_with('#') {
        return Err(Error::invalid(format!(
            "name {name:?} must be non-empty, without whitespace, and not start with '#'"
        )));
    }
    if !seen.insert(name.to_string()) {
        return Err(Error::invalid(format!("duplicate name {name:?}")));
    }
    Ok(())
}

/// The message of an error without its variant prefix (to nest it in a Parse error).
fn inner_msg(e: &Error) -> String {
    match e {
        Error::InvalidArgument(m) | Error::Unsupported(m) => m.clone(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    fn parse_err_line(r: Result<impl std::fmt::Debug>) -> (usize, String) {
        match r {
            Err(Error::Parse { line, msg, path }) => {
                assert_eq!(path, "t.txt");
                (line, msg)
            }
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn poses_parse_with_comments_crlf_and_normalise() {
        let text = "# header\r\n\r\nquery/day/a.jpg 2 0 0 0 1 2 3\r\n  b.png -0.5 0.5 0.5 0.5 0.1 -0.2 0.3  \n";
        let p = parse_poses_str(text, "t.txt").unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p[0].0, "query/day/a.jpg");
        assert_eq!(p[0].1.wxyz(), [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(p[0].1.t, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(p[1].0, "b.png");
        let q = p[1].1.q.quaternion();
        assert!((q.norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn poses_round_trip_bit_exact() {
        let mut poses = Vec::new();
        for i in 0..20 {
            let f = i as f64;
            let q = UnitQuaternion::from_euler_angles(0.1 * f + 1e-7, -0.37 * f, 0.91 * f / 3.0);
            let t = Vector3::new(1.0 / (f + 3.0), -1e-300 * f, 123456.789 + f / 7.0);
            poses.push((format!("seq/{i}.jpg"), Pose::new(q, t)));
        }
        let s = poses_to_string(&poses).unwrap();
        let back = parse_poses_str(&s, "t.txt").unwrap();
        for ((n0, p0), (n1, p1)) in poses.iter().zip(&back) {
            assert_eq!(n0, n1);
            assert_eq!(p0.t, p1.t);
            // Unit quaternions are read back bit for bit.
            assert_eq!(p0.wxyz(), p1.wxyz());
        }
        // Reading what was written and writing again gives the same text.
        let s2 = poses_to_string(&back).unwrap();
        assert_eq!(poses_to_string(&parse_poses_str(&s2, "t.txt").unwrap()).unwrap(), s2);
    }

    #[test]
    fn poses_file_round_trip() {
        let dir = std::env::temp_dir().join(format!("renderloc-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("poses.txt");
        let poses = vec![(
            "a/b c".replace(' ', "_"),
            Pose::from_wxyz([0.3, 0.1, 0.2, -0.9], [1.5, 2.5, -3.5]).unwrap(),
        )];
        write_poses(&path, &poses).unwrap();
        let back = read_poses(&path).unwrap();
        assert_eq!(back[0].0, "a/b_c");
        assert!(back[0].1.angle_deg_to(&poses[0].1) < 1e-12);
        assert_eq!(back[0].1.t, poses[0].1.t);
        let _ = std::fs::remove_dir_all(&dir);
        match read_poses(dir.join("missing.txt")) {
            Err(Error::Io { path, .. }) => assert!(path.ends_with("missing.txt")),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn malformed_pose_lines_name_file_and_line() {
        let (l, m) = parse_err_line(parse_poses_str("a 1 0 0 0 0 0 0\n\nb 1 0 0 0 0 0\n", "t.txt"));
        assert_eq!(l, 3);
        assert!(m.contains("8 fields"), "{m}");
        let (l, m) = parse_err_line(parse_poses_str("# c\nb 1 0 0 x 0 0 0\n", "t.txt"));
        assert_eq!(l, 2);
        assert!(m.contains("\"x\""), "{m}");
        let (l, m) = parse_err_line(parse_poses_str("b 0 0 0 0 0 0 0", "t.txt"));
        assert_eq!(l, 1);
        assert!(m.contains("zero quaternion"), "{m}");
        let (l, _) = parse_err_line(parse_poses_str("b 1 0 0 0 nan 0 0", "t.txt"));
        assert_eq!(l, 1);
        let (l, _) = parse_err_line(parse_poses_str("b inf 0 0 0 0 0 0", "t.txt"));
        assert_eq!(l, 1);
        let (l, m) = parse_err_line(parse_poses_str("b 1 0 0 0 0 0 0\nb 1 0 0 0 0 0 0\n", "t.txt"));
        assert_eq!(l, 2);
        assert!(m.contains("duplicate"), "{m}");
        let (l, _) = parse_err_line(parse_poses_str("b 1 0 0 0 0 0 0 9", "t.txt"));
        assert_eq!(l, 1);
        assert!(parse_poses_str("", "t.txt").unwrap().is_empty());
    }

    #[test]
    fn write_rejects_bad_names_and_poses() {
        let p = Pose::identity();
        assert!(poses_to_string(&[("a b".into(), p)]).is_err());
        assert!(poses_to_string(&[("".into(), p)]).is_err());
        assert!(poses_to_string(&[("#a".into(), p)]).is_err());
        assert!(poses_to_string(&[("a".into(), p), ("a".into(), p)]).is_err());
        let bad = Pose::new(UnitQuaternion::identity(), Vector3::new(f64::NAN, 0.0, 0.0));
        assert!(matches!(
            poses_to_string(&[("a".into(), bad)]),
            Err(Error::InvalidArgument(_))
        ));
    }

    #[test]
    fn intrinsics_parse_and_round_trip() {
        let text = "# hloc query list\nquery/night/nexus5x/IMG_1.jpg SIMPLE_RADIAL 1600 1200 1469.2 800 600 -0.0353\n\
                    q2.jpg PINHOLE 640 480 500.5 501.25 320 240\n";
        let c = parse_intrinsics_str(text, "t.txt").unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].0, "query/night/nexus5x/IMG_1.jpg");
        assert_eq!(c[0].1.model, crate::camera::CameraModel::SimpleRadial);
        assert_eq!(c[0].1.params, vec![1469.2, 800.0, 600.0, -0.0353]);
        assert_eq!((c[1].1.width, c[1].1.height), (640, 480));
        let s = intrinsics_to_string(&c).unwrap();
        assert_eq!(parse_intrinsics_str(&s, "t.txt").unwrap(), c);
    }

    #[test]
    fn malformed_intrinsics_lines_name_file_and_line() {
        let (l, _) = parse_err_line(parse_intrinsics_str("a PINHOLE 640 480 1 1 1 1\nb\n", "t.txt"));
        assert_eq!(l, 2);
        let (l, m) = parse_err_line(parse_intrinsics_str("\n\na FOO 640 480 1\n", "t.txt"));
        assert_eq!(l, 3);
        assert!(m.contains("FOO"), "{m}");
        let (l, _) = parse_err_line(parse_intrinsics_str("a PINHOLE 640 480 1 1 1\n", "t.txt"));
        assert_eq!(l, 1);
        let (l, _) = parse_err_line(parse_intrinsics_str("a PINHOLE -640 480 1 1 1 1\n", "t.txt"));
        assert_eq!(l, 1);
        let (l, _) = parse_err_line(parse_intrinsics_str("a PINHOLE 640 480 1 1 nan 1\n", "t.txt"));
        assert_eq!(l, 1);
        let (l, m) = parse_err_line(parse_intrinsics_str(
            "a PINHOLE 640 480 1 1 1 1\na PINHOLE 640 480 1 1 1 1\n",
            "t.txt",
        ));
        assert_eq!(l, 2);
        assert!(m.contains("duplicate"));
    }

    #[test]
    fn prior_accuracies_parse_and_reject_bad_lines() {
        let v = parse_prior_accuracies_str("# name h yaw\r\na.jpg 8 52\r\nsub/b.jpg 0.5 3.25\n", "acc.txt").unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[1], ("sub/b.jpg".to_string(), PriorAccuracy { horizontal_m: 0.5, heading_deg: 3.25 }));
        for (text, line, what) in [
            ("a 1 2\nb 1\n", 2, "expected 3 fields"),
            ("a 1 x\n", 1, "field 3 is not a number"),
            ("a nan 2\n", 1, "must be finite"),
            ("a 1 -2\n", 1, "must be finite, ≥ 0"),
            ("a 1 2\n\na 3 4\n", 3, "duplicate name"),
        ] {
            let (l, msg) = parse_err_line(parse_prior_accuracies_str(text, "t.txt"));
            assert_eq!(l, line, "{text:?}: {msg}");
            assert!(msg.contains(what), "{text:?}: {msg}");
        }
    }

    #[test]
    fn random_garbage_never_panics() {
        let toks = [
            "a", "q/b.jpg", "1", "0", "-0.5", "nan", "inf", "1e309", "x", "#", "PINHOLE", "OPENCV", "640", "-1",
            "4294967296", "\u{feff}", "é", "\t", "\r",
        ];
        let mut s: u64 = 99;
        for _ in 0..3000 {
            let mut text = String::new();
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            let n = (s >> 59) as usize;
            for _ in 0..n {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let t = toks[(s >> 33) as usize % toks.len()];
                text.push_str(t);
                text.push(if (s >> 20) % 7 == 0 { '\n' } else { ' ' });
            }
            // Errors are fine; a panic is not.
            let _ = parse_poses_str(&text, "fuzz");
            let _ = parse_intrinsics_str(&text, "fuzz");
        }
    }
}
