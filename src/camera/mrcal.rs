//! mrcal interop: read and write `.cameramodel` files.
//!
//! A `.cameramodel` is a Python dict literal with `#` comments:
//! `'lensmodel'` (e.g. `'LENSMODEL_OPENCV8'`), `'intrinsics'` (fx, fy, cx, cy, distortion…),
//! `'imagersize'` (W, H), `'extrinsics'` (rt_cam_ref: Rodrigues vector then translation, so
//! `x_cam = R(r)·x_ref + t`, the same direction as our world-to-camera poses) and the optional
//! `'valid_intrinsics_region'` (a polygon of pixels). Other keys (e.g. `optimization_inputs`)
//! are skipped.
//!
//! Supported lens models: LENSMODEL_PINHOLE and LENSMODEL_OPENCV4/5/8, whose distortion
//! coefficients are OpenCV's. mrcal, like OpenCV, puts the centre of the top-left pixel at
//! (0, 0) (its `sample_imager` spans 0…W−1 and its image centre is (W−1)/2), so intrinsics
//! and the valid region are shifted by +0.5 px into the COLMAP convention on read and back on
//! write.

use super::{Camera, CameraModel};
use crate::error::{Error, Result};
use nalgebra::Matrix3;
use std::path::Path;

/// A parsed `.cameramodel`: the camera plus mrcal's extra fields.
#[derive(Clone, Debug, PartialEq)]
pub struct MrcalModel {
    /// The camera (COLMAP pixel convention).
    pub camera: Camera,
    /// mrcal's `extrinsics` rt_cam_ref (r: Rodrigues rotation, t: translation); zeros if absent.
    pub rt_cam_ref: [f64; 6],
    /// mrcal's `valid_intrinsics_region` polygon, converted to COLMAP pixels.
    pub valid_intrinsics_region: Option<Vec<[f64; 2]>>,
}

/// A value of the Python-literal subset used by `.cameramodel` files, with its line.
#[derive(Clone, Debug)]
enum Val {
    Num(f64),
    Str(String),
    List(Vec<(Val, usize)>),
    Dict(Vec<(String, Val, usize)>),
    Const,
}

struct Parser<'a> {
    s: &'a [u8],
    i: usize,
    line: usize,
    path: &'a str,
}

impl<'a> Parser<'a> {
    fn err(&self, msg: impl Into<String>) -> Error {
        Error::parse(self.path, self.line, msg)
    }

    /// Skips whitespace and `#` comments.
    fn skip(&mut self) {
        while self.i < self.s.len() {
            match self.s[self.i] {
                b'\n' => {
                    self.line += 1;
                    self.i += 1;
                }
                b' ' | b'\t' | b'\r' => self.i += 1,
                b'#' => {
                    while self.i < self.s.len() && self.s[self.i] != b'\n' {
                        self.i += 1;
                    }
                }
                _ => break,
            }
        }
    }

    fn peek(&mut self) -> Option<u8> {
        self.skip();
        self.s.get(self.i).copied()
    }

    fn expect(&mut self, c: u8) -> Result<()> {
        match self.peek() {
            Some(x) if x == c => {
                self.i += 1;
                Ok(())
            }
            Some(x) => Err(self.err(format!("expected '{}', found '{}'", c as char, x as char))),
            None => Err(self.err(format!("expected '{}', found end of file", c as char))),
        }
    }

    fn value(&mut self, depth: usize) -> Result<(Val, usize)> {
        if depth > 64 {
            return Err(self.err("nesting too deep"));
        }
        let c = self
            .peek()
            .ok_or_else(|| self.err("unexpected end of file"))?;
        let line = self.line;
        let v = match c {
            b'{' => {
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(b'}') {
                        self.i += 1;
                        break;
                    }
                    let kl = self.line;
                    let key = match self.value(depth + 1)? {
                        (Val::Str(s), _) => s,
                        _ => return Err(Error::parse(self.path, kl, "dict keys must be strings")),
                    };
                    self.expect(b':')?;
                    let (v, vl) = self.value(depth + 1)?;
                    items.push((key, v, vl));
                    match self.peek() {
                        Some(b',') => self.i += 1,
                        Some(b'}') => {}
                        _ => return Err(self.err("expected ',' or '}' in dict")),
                    }
                }
                Val::Dict(items)
            }
            b'[' | b'(' => {
                let close = if c == b'[' { b']' } else { b')' };
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    if self.peek() == Some(close) {
                        self.i += 1;
                        break;
                    }
                    items.push(self.value(depth + 1)?);
                    match self.peek() {
                        Some(b',') => self.i += 1,
                        Some(x) if x == close => {}
                        _ => {
                            return Err(
                                self.err(format!("expected ',' or '{}' in list", close as char))
                            )
                        }
                    }
                }
                Val::List(items)
            }
            b'\'' | b'"' => {
                self.i += 1;
                let mut out = Vec::new();
                loop {
                    let Some(&x) = self.s.get(self.i) else {
                        return Err(Error::parse(self.path, line, "unterminated string"));
                    };
                    self.i += 1;
                    if x == c {
                        break;
                    }
                    match x {
                        b'\\' => {
                            let Some(&e) = self.s.get(self.i) else {
                                return Err(Error::parse(self.path, line, "unterminated string"));
                            };
                            self.i += 1;
                            out.push(match e {
                                b'n' => b'\n',
                                b't' => b'\t',
                                other => other,
                            });
                        }
                        b'\n' => return Err(Error::parse(self.path, line, "newline in string")),
                        _ => out.push(x),
                    }
                }
                Val::Str(
                    String::from_utf8(out)
                        .map_err(|_| Error::parse(self.path, line, "string is not UTF-8"))?,
                )
            }
            _ => {
                let start = self.i;
                while self.i < self.s.len()
                    && (self.s[self.i].is_ascii_alphanumeric()
                        || matches!(self.s[self.i], b'.' | b'+' | b'-' | b'_'))
                {
                    self.i += 1;
                }
                let tok = std::str::from_utf8(&self.s[start..self.i]).unwrap_or("");
                if tok.is_empty() {
                    return Err(self.err(format!("unexpected character '{}'", c as char)));
                }
                match tok {
                    "True" | "False" | "None" => Val::Const,
                    _ => match tok.parse::<f64>() {
                        // Python literals have no inf/nan spelled this way; reject them.
                        Ok(x) if x.is_finite() => Val::Num(x),
                        _ => return Err(self.err(format!("not a finite number: {tok:?}"))),
                    },
                }
            }
        };
        Ok((v, line))
    }
}

fn numbers(v: &Val, line: usize, path: &str, what: &str) -> Result<Vec<f64>> {
    match v {
        Val::List(items) => items
            .iter()
            .map(|(x, l)| match x {
                Val::Num(n) => Ok(*n),
                _ => Err(Error::parse(
                    path,
                    *l,
                    format!("'{what}' must hold numbers"),
                )),
            })
            .collect(),
        _ => Err(Error::parse(
            path,
            line,
            format!("'{what}' must be a list of numbers"),
        )),
    }
}

/// Parses the text of a `.cameramodel`; `path` labels errors.
pub fn parse_mrcal(text: &str, path: &str) -> Result<MrcalModel> {
    let mut p = Parser {
        s: text.as_bytes(),
        i: 0,
        line: 1,
        path,
    };
    let (root, _) = p.value(0)?;
    if p.peek().is_some() {
        return Err(p.err("trailing characters after the model dict"));
    }
    let Val::Dict(items) = root else {
        return Err(Error::parse(path, 1, "a .cameramodel must be a dict"));
    };
    let get = |k: &str| {
        items
            .iter()
            .find(|(key, _, _)| key == k)
            .map(|(_, v, l)| (v, *l))
    };
    let end = p.line;
    let (lm, lm_line) =
        get("lensmodel").ok_or_else(|| Error::parse(path, end, "missing 'lensmodel'"))?;
    let Val::Str(lensmodel) = lm else {
        return Err(Error::parse(path, lm_line, "'lensmodel' must be a string"));
    };
    let (iv, il) =
        get("intrinsics").ok_or_else(|| Error::parse(path, end, "missing 'intrinsics'"))?;
    let intr = numbers(iv, il, path, "intrinsics")?;
    let (sv, sl) =
        get("imagersize").ok_or_else(|| Error::parse(path, end, "missing 'imagersize'"))?;
    let size = numbers(sv, sl, path, "imagersize")?;
    if size.len() != 2
        || size
            .iter()
            .any(|&x| !(x >= 1.0 && x <= u32::MAX as f64 && x.fract() == 0.0))
    {
        return Err(Error::parse(
            path,
            sl,
            format!("'imagersize' must be two positive integers, got {size:?}"),
        ));
    }
    let ndist = match lensmodel.as_str() {
        "LENSMODEL_PINHOLE" => 0,
        "LENSMODEL_OPENCV4" => 4,
        "LENSMODEL_OPENCV5" => 5,
        "LENSMODEL_OPENCV8" => 8,
        other => {
            return Err(Error::Unsupported(format!(
                "{path}:{lm_line}: mrcal lens model {other}"
            )))
        }
    };
    if intr.len() != 4 + ndist {
        return Err(Error::parse(
            path,
            il,
            format!(
                "{lensmodel} takes {} intrinsics, got {}",
                4 + ndist,
                intr.len()
            ),
        ));
    }
    let k = Matrix3::new(intr[0], 0.0, intr[2], 0.0, intr[1], intr[3], 0.0, 0.0, 1.0);
    let camera = Camera::from_opencv(&k, &intr[4..], size[0] as u32, size[1] as u32)
        .map_err(|e| Error::parse(path, il, e.to_string()))?;
    let mut rt_cam_ref = [0.0; 6];
    if let Some((ev, el)) = get("extrinsics") {
        let e = numbers(ev, el, path, "extrinsics")?;
        if e.len() != 6 {
            return Err(Error::parse(
                path,
                el,
                format!("'extrinsics' must have 6 numbers, got {}", e.len()),
            ));
        }
        rt_cam_ref.copy_from_slice(&e);
    }
    let valid_intrinsics_region = match get("valid_intrinsics_region") {
        None | Some((Val::Const, _)) => None,
        Some((Val::List(pts), _)) => {
            let mut out = Vec::with_capacity(pts.len());
            for (pv, pl) in pts {
                let xy = numbers(pv, *pl, path, "valid_intrinsics_region")?;
                if xy.len() != 2 {
                    return Err(Error::parse(
                        path,
                        *pl,
                        "valid_intrinsics_region points must be (x, y)",
                    ));
                }
                out.push([xy[0] + 0.5, xy[1] + 0.5]);
            }
            Some(out)
        }
        Some((_, l)) => {
            return Err(Error::parse(
                path,
                l,
                "'valid_intrinsics_region' must be a list of points",
            ))
        }
    };
    Ok(MrcalModel {
        camera,
        rt_cam_ref,
        valid_intrinsics_region,
    })
}

/// Reads a `.cameramodel` file.
pub fn read_mrcal_file(path: impl AsRef<Path>) -> Result<MrcalModel> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_mrcal(&text, &path.display().to_string())
}

fn list(v: &[f64]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
    format!("[ {} ]", items.join(", "))
}

impl MrcalModel {
    /// A model with identity extrinsics and no valid region.
    pub fn new(camera: Camera) -> Self {
        MrcalModel {
            camera,
            rt_cam_ref: [0.0; 6],
            valid_intrinsics_region: None,
        }
    }

    /// The `.cameramodel` text. The lens model is the smallest that holds the camera exactly:
    /// PINHOLE, OPENCV4 (SIMPLE_RADIAL, RADIAL, OPENCV), OPENCV5 (FULL_OPENCV with k4..k6 = 0)
    /// or OPENCV8. OPENCV_FISHEYE has no mrcal equivalent: `Error::Unsupported`.
    pub fn to_mrcal_string(&self) -> Result<String> {
        let cam = &self.camera;
        crate::error::ensure_finite("rt_cam_ref", &self.rt_cam_ref)?;
        if cam.model == CameraModel::OpenCvFisheye {
            return Err(Error::Unsupported(
                "OPENCV_FISHEYE has no mrcal lens model (mrcal has no Kannala-Brandt model)".into(),
            ));
        }
        if cam.params.len() != cam.model.num_params() {
            return Err(Error::invalid(format!(
                "{} camera with {} parameters",
                cam.model.name(),
                cam.params.len()
            )));
        }
        let (k, mut d) = cam.to_opencv();
        let lensmodel = match d.len() {
            0 => "LENSMODEL_PINHOLE",
            4 => "LENSMODEL_OPENCV4",
            _ if d[5..].iter().all(|&c| c == 0.0) => {
                d.truncate(5);
                "LENSMODEL_OPENCV5"
            }
            _ => "LENSMODEL_OPENCV8",
        };
        let mut intr = vec![k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]];
        intr.extend_from_slice(&d);
        let mut s = String::from("# written by renderloc\n{\n");
        s.push_str(&format!("    'lensmodel':  '{lensmodel}',\n\n"));
        s.push_str("    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n");
        s.push_str(&format!("    'intrinsics': {},\n\n", list(&intr)));
        s.push_str("    # extrinsics are rt_fromref\n");
        s.push_str(&format!(
            "    'extrinsics': {},\n\n",
            list(&self.rt_cam_ref)
        ));
        s.push_str(&format!(
            "    'imagersize': [ {}, {} ],\n",
            cam.width, cam.height
        ));
        if let Some(poly) = &self.valid_intrinsics_region {
            let pts: Vec<String> = poly
                .iter()
                .map(|p| format!("[ {:?}, {:?} ]", p[0] - 0.5, p[1] - 0.5))
                .collect();
            s.push_str(&format!(
                "\n    'valid_intrinsics_region': [ {} ],\n",
                pts.join(", ")
            ));
        }
        s.push_str("}\n");
        Ok(s)
    }

    /// Writes the `.cameramodel` file.
    pub fn write(&self, path: impl AsRef<Path>) -> Result<()> {
        let s = self.to_mrcal_string()?;
        std::fs::write(path.as_ref(), s).map_err(|e| Error::io(path.as_ref(), e))
    }
}

impl Camera {
    /// Reads the camera of a mrcal `.cameramodel` file (see [`read_mrcal_file`] for extrinsics).
    pub fn from_mrcal_file(path: impl AsRef<Path>) -> Result<Camera> {
        Ok(read_mrcal_file(path)?.camera)
    }

    /// Parses the camera of `.cameramodel` text.
    pub fn from_mrcal_str(text: &str) -> Result<Camera> {
        Ok(parse_mrcal(text, "<cameramodel>")?.camera)
    }

    /// The `.cameramodel` text of this camera with identity extrinsics
    /// (see [`MrcalModel::to_mrcal_string`]).
    pub fn to_mrcal_string(&self) -> Result<String> {
        MrcalModel::new(self.clone()).to_mrcal_string()
    }

    /// Writes this camera as a `.cameramodel` file with identity extrinsics.
    pub fn write_mrcal_file(&self, path: impl AsRef<Path>) -> Result<()> {
        MrcalModel::new(self.clone()).write(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MRCAL_WRITTEN: &str = "{
    'lensmodel':  'LENSMODEL_OPENCV8',

    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....
    'intrinsics': [ 1000, 1010, 640, 480, -0.1, 0.01, 0.001, -0.002, 0.003, 0.1, 0.02, 0.001,],

    # extrinsics are rt_fromref
    'extrinsics': [ 0.1, 0.2, 0.3, 1, 2, 3,],

    'imagersize': [ 1280, 960,],
    'valid_intrinsics_region': [[0, 0], [1279, 0], [1279, 959]],
    'optimization_inputs': 'c29tZXRoaW5n', 'flag': True, 'nested': {'a': (1, 2e-3)},
}
";

    #[test]
    fn reads_mrcal_syntax() {
        let m = parse_mrcal(MRCAL_WRITTEN, "x.cameramodel").unwrap();
        assert_eq!(m.camera.model, CameraModel::FullOpenCv);
        assert_eq!(m.camera.params[..4], [1000.0, 1010.0, 640.5, 480.5]);
        assert_eq!(
            m.camera.params[4..],
            [-0.1, 0.01, 0.001, -0.002, 0.003, 0.1, 0.02, 0.001]
        );
        assert_eq!((m.camera.width, m.camera.height), (1280, 960));
        assert_eq!(m.rt_cam_ref, [0.1, 0.2, 0.3, 1.0, 2.0, 3.0]);
        assert_eq!(
            m.valid_intrinsics_region.as_ref().unwrap()[1],
            [1279.5, 0.5]
        );
        let back = parse_mrcal(&m.to_mrcal_string().unwrap(), "y").unwrap();
        assert_eq!(back, m);
    }

    #[test]
    fn writes_smallest_lens_model() {
        for (s, lm) in [
            ("PINHOLE 640 480 500 501 320 240", "LENSMODEL_PINHOLE"),
            (
                "SIMPLE_RADIAL 640 480 500 320 240 -0.1",
                "LENSMODEL_OPENCV4",
            ),
            (
                "FULL_OPENCV 640 480 500 501 320 240 -0.1 0.01 0 0 0.001 0 0 0",
                "LENSMODEL_OPENCV5",
            ),
            (
                "FULL_OPENCV 640 480 500 501 320 240 -0.1 0.01 0 0 0.001 0.1 0 0",
                "LENSMODEL_OPENCV8",
            ),
        ] {
            let c = Camera::parse(s).unwrap();
            let txt = c.to_mrcal_string().unwrap();
            assert!(txt.contains(lm), "{txt}");
            let back = Camera::from_mrcal_str(&txt).unwrap();
            // Same projection (the model may be a simpler exact equivalent).
            let p = nalgebra::Vector3::new(0.2, -0.1, 1.0);
            assert!((back.project(&p).unwrap() - c.project(&p).unwrap()).norm() < 1e-12);
        }
        let f = Camera::parse("OPENCV_FISHEYE 640 480 500 501 320 240 0 0 0 0").unwrap();
        assert!(matches!(f.to_mrcal_string(), Err(Error::Unsupported(_))));
    }

    #[test]
    fn malformed_files_name_the_line() {
        let cases = [
            ("{\n 'lensmodel': 'LENSMODEL_OPENCV4',\n 'intrinsics': [1, 2, 3],\n 'imagersize': [10, 10] }", 3),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [1, 2, 3, 4]\n\n 'imagersize': [10, 10] }", 5),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [1, 2, 3, 4],\n 'imagersize': [0, 10] }", 4),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [1, 2, 'x', 4],\n 'imagersize': [9, 10] }", 3),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n # no intrinsics\n 'imagersize': [9, 10] }", 4),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [1, 2, 3, 4],\n 'imagersize': [9, 10],\n 'extrinsics': [0, 0] }", 5),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [1, 2, 3, nan],\n 'imagersize': [9, 10] }", 3),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [-1, 2, 3, 4],\n 'imagersize': [9, 10] }", 3),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE\n }", 2),
            ("{\n 'lensmodel': 'LENSMODEL_PINHOLE',\n 'intrinsics': [1, 2, 3, 4],\n 'imagersize': [9, 10] } x", 4),
            ("", 1),
            ("[1, 2]", 1),
        ];
        for (txt, line) in cases {
            match parse_mrcal(txt, "bad.cameramodel") {
                Err(Error::Parse { path, line: l, .. }) => {
                    assert_eq!((path.as_str(), l), ("bad.cameramodel", line), "{txt}")
                }
                other => panic!("{txt}: expected a parse error, got {other:?}"),
            }
        }
        let e = parse_mrcal(
            "{'lensmodel': 'LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=30_Ny=20_fov_x_deg=170', 'intrinsics': [], 'imagersize': [9, 9]}",
            "s",
        )
        .unwrap_err();
        assert!(
            matches!(&e, Error::Unsupported(m) if m.contains("LENSMODEL_SPLINED_STEREOGRAPHIC")),
            "{e}"
        );
        let e = parse_mrcal(
            "{'lensmodel': 'LENSMODEL_CAHVOR', 'intrinsics': [], 'imagersize': [9, 9]}",
            "s",
        );
        assert!(matches!(e, Err(Error::Unsupported(m)) if m.contains("LENSMODEL_CAHVOR")));
        assert!(matches!(
            read_mrcal_file("/nonexistent/x.cameramodel"),
            Err(Error::Io { .. })
        ));
    }
}
