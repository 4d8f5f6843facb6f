//! Projected map CRSs from OGC Well-Known Text: WKT1 (OGC 01-009 as GDAL writes it, with
//! `TOWGS84`), ESRI's `.prj` dialect and WKT2 (ISO 19162:2015 and :2019, with `BOUNDCRS`).
//!
//! Read: the projection (Transverse Mercator / Gauss–Krüger; Lambert Conic Conformal 1SP, 2SP
//! and ESRI's general form) with its parameters in their stated units, the ellipsoid, the prime
//! meridian, the linear unit (metres only: renderloc's maps, heights and thresholds are metric),
//! a datum shift to WGS84 and the EPSG codes of the projected and vertical parts. A compound CRS
//! keeps its projected part (heights pass through, as for `EPSG:h+v`). Anything else — another
//! projection, a geographic or engineering CRS, an unknown parameter, a grid-based datum shift —
//! is an error that names it, never a silently different projection. Axis order and direction
//! are not read: map coordinates are always (easting, northing, height).
//!
//! The text is bounded (64 KiB, 4096 nodes, 32 levels) before anything is built from it.

use super::crs::Projection;
use super::ellipsoid::Ellipsoid;
use super::helmert::Helmert;
use super::lcc::LambertConic;
use super::tmerc::TransverseMercator;
use crate::error::{Error, Result};

const MAX_LEN: usize = 1 << 16;
const MAX_NODES: usize = 4096;
const MAX_DEPTH: usize = 32;

/// One `KEYWORD[...]` node.
#[derive(Clone, Debug, PartialEq)]
struct Node {
    keyword: String,
    args: Vec<Arg>,
}

#[derive(Clone, Debug, PartialEq)]
enum Arg {
    Num(f64),
    Text(String),
    /// A bare word (`NORTH`, `Cartesian`).
    Word(String),
    Node(Node),
}

/// What a WKT definition says about a projected CRS.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Definition {
    pub projection: Projection,
    pub to_wgs84: Option<Helmert>,
    pub epsg: Option<u32>,
    pub vertical_epsg: Option<u32>,
}

/// Whether `s` looks like WKT (a keyword and an opening bracket) rather than `EPSG:` / `ENU:`.
pub(crate) fn looks_like_wkt(s: &str) -> bool {
    let t = s.trim_start();
    let word: String = t.chars().take_while(|c| c.is_ascii_alphanumeric() || *c == '_').collect();
    !word.is_empty() && matches!(t[word.len()..].trim_start().chars().next(), Some('[') | Some('('))
}

fn perr(msg: impl std::fmt::Display) -> Error {
    Error::invalid(format!("CRS WKT: {msg}"))
}

struct Parser<'a> {
    s: &'a [u8],
    pos: usize,
    nodes: usize,
}

impl Parser<'_> {
    fn skip_ws(&mut self) {
        while self.pos < self.s.len() && self.s[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
    }

    fn node(&mut self, depth: usize) -> Result<Node> {
        if depth >= MAX_DEPTH {
            return Err(perr(format!("nested deeper than {MAX_DEPTH} levels")));
        }
        self.nodes += 1;
        if self.nodes > MAX_NODES {
            return Err(perr(format!("more than {MAX_NODES} nodes")));
        }
        self.skip_ws();
        let start = self.pos;
        while self.pos < self.s.len() && (self.s[self.pos].is_ascii_alphanumeric() || self.s[self.pos] == b'_') {
            self.pos += 1;
        }
        let keyword = String::from_utf8_lossy(&self.s[start..self.pos]).to_ascii_uppercase();
        if keyword.is_empty() {
            return Err(perr(format!("expected a keyword at byte {start}")));
        }
        self.skip_ws();
        let close = match self.s.get(self.pos) {
            Some(b'[') => b']',
            Some(b'(') => b')',
            _ => return Err(perr(format!("{keyword}: expected '[' at byte {}", self.pos))),
        };
        self.pos += 1;
        let mut args = Vec::new();
        loop {
            self.skip_ws();
            match self.s.get(self.pos) {
                None => return Err(perr(format!("{keyword}[: the text ends before its closing bracket"))),
                Some(&c) if c == close && args.is_empty() => {
                    self.pos += 1;
                    return Ok(Node { keyword, args });
                }
                _ => {}
            }
            args.push(self.arg(depth)?);
            self.skip_ws();
            match self.s.get(self.pos) {
                Some(b',') => self.pos += 1,
                Some(&c) if c == close => {
                    self.pos += 1;
                    return Ok(Node { keyword, args });
                }
                Some(&c) => return Err(perr(format!("{keyword}: unexpected {:?} at byte {}", c as char, self.pos))),
                None => return Err(perr(format!("{keyword}[: the text ends before its closing bracket"))),
            }
        }
    }

    fn arg(&mut self, depth: usize) -> Result<Arg> {
        let c = self.s[self.pos];
        if c == b'"' {
            // WKT escapes a quote inside text by doubling it.
            let mut out = Vec::new();
            self.pos += 1;
            loop {
                match self.s.get(self.pos) {
                    None => return Err(perr("a quoted text is not closed")),
                    Some(b'"') if self.s.get(self.pos + 1) == Some(&b'"') => {
                        out.push(b'"');
                        self.pos += 2;
                    }
                    Some(b'"') => {
                        self.pos += 1;
                        return Ok(Arg::Text(String::from_utf8_lossy(&out).into_owned()));
                    }
                    Some(&b) => {
                        out.push(b);
                        self.pos += 1;
                    }
                }
            }
        }
        if c.is_ascii_digit() || c == b'-' || c == b'+' || c == b'.' {
            let start = self.pos;
            while self.pos < self.s.len() && matches!(self.s[self.pos], b'0'..=b'9' | b'-' | b'+' | b'.' | b'e' | b'E') {
                self.pos += 1;
            }
            let t = String::from_utf8_lossy(&self.s[start..self.pos]);
            let v: f64 = t.parse().map_err(|_| perr(format!("{t:?} is not a number")))?;
            if !v.is_finite() {
                return Err(perr(format!("{t:?} is not finite")));
            }
            return Ok(Arg::Num(v));
        }
        // A word, or a nested node when a bracket follows it.
        let save = self.pos;
        while self.pos < self.s.len() && (self.s[self.pos].is_ascii_alphanumeric() || self.s[self.pos] == b'_') {
            self.pos += 1;
        }
        if self.pos == save {
            return Err(perr(format!("unexpected {:?} at byte {}", c as char, save)));
        }
        let word = String::from_utf8_lossy(&self.s[save..self.pos]).into_owned();
        self.skip_ws();
        if matches!(self.s.get(self.pos), Some(b'[') | Some(b'(')) {
            self.pos = save;
            return Ok(Arg::Node(self.node(depth + 1)?));
        }
        Ok(Arg::Word(word))
    }
}

fn parse_tree(s: &str) -> Result<Node> {
    if s.len() > MAX_LEN {
        return Err(perr(format!("{} bytes; a CRS definition is at most {MAX_LEN}", s.len())));
    }
    let mut p = Parser { s: s.as_bytes(), pos: 0, nodes: 0 };
    let root = p.node(0)?;
    p.skip_ws();
    if p.pos != p.s.len() {
        return Err(perr(format!("text after the definition at byte {}", p.pos)));
    }
    Ok(root)
}

impl Node {
    fn children(&self) -> impl Iterator<Item = &Node> {
        self.args.iter().filter_map(|a| match a {
            Arg::Node(n) => Some(n),
            _ => None,
        })
    }
    fn child(&self, kws: &[&str]) -> Option<&Node> {
        self.children().find(|n| kws.contains(&n.keyword.as_str()))
    }
    /// The first node with one of `kws` anywhere below (depth first).
    fn find(&self, kws: &[&str]) -> Option<&Node> {
        for c in self.children() {
            if kws.contains(&c.keyword.as_str()) {
                return Some(c);
            }
            if let Some(n) = c.find(kws) {
                return Some(n);
            }
        }
        None
    }
    fn name(&self) -> &str {
        match self.args.first() {
            Some(Arg::Text(t)) | Some(Arg::Word(t)) => t,
            _ => "",
        }
    }
    fn num(&self, i: usize) -> Result<f64> {
        match self.args.get(i) {
            Some(Arg::Num(v)) => Ok(*v),
            Some(Arg::Text(t)) => t
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| perr(format!("{}[{:?}]: {t:?} is not a finite number", self.keyword, self.name()))),
            _ => Err(perr(format!("{}[{:?}]: value {} missing", self.keyword, self.name(), i))),
        }
    }
    /// The factor of this node's unit child (one of `kws`), else `default`.
    fn unit(&self, kws: &[&str], default: f64) -> Result<f64> {
        Ok(self.child(kws).map(unit_factor).transpose()?.unwrap_or(default))
    }

    /// The EPSG code of an `AUTHORITY["EPSG","c"]` / `ID["EPSG",c]` child.
    fn epsg(&self) -> Option<u32> {
        let id = self.children().find(|n| (n.keyword == "AUTHORITY" || n.keyword == "ID") && n.name().eq_ignore_ascii_case("EPSG"))?;
        match id.args.get(1)? {
            Arg::Num(v) if *v >= 0.0 && *v <= u32::MAX as f64 && v.fract() == 0.0 => Some(*v as u32),
            Arg::Text(t) => t.trim().parse().ok(),
            _ => None,
        }
    }
}

/// Lower-case letters and digits only: `Latitude_Of_Origin` = `latitude of origin`.
fn norm(s: &str) -> String {
    s.chars().filter(|c| c.is_ascii_alphanumeric()).map(|c| c.to_ascii_lowercase()).collect()
}

/// A unit node's factor (radians or metres per unit).
fn unit_factor(n: &Node) -> Result<f64> {
    let f = n.num(1)?;
    if !(f > 0.0) {
        return Err(perr(format!("{}[{:?}]: conversion factor {f}", n.keyword, n.name())));
    }
    Ok(f)
}

const DEG: f64 = std::f64::consts::PI / 180.0;

/// `v` in an angular unit of `f` radians, in degrees. Definitions print the factors of degrees
/// and grads to 16 digits; those are taken as exact, so 114° stays 114, not 114.00000000000001.
fn to_deg(v: f64, f: f64) -> f64 {
    if (f / DEG - 1.0).abs() < 1e-12 {
        v
    } else if (f / (std::f64::consts::PI / 200.0) - 1.0).abs() < 1e-12 {
        v * 0.9
    } else {
        v * f / DEG
    }
}

/// Parses a WKT definition of a projected CRS.
pub(crate) fn parse(s: &str) -> Result<Definition> {
    let root = parse_tree(s)?;
    crs_node(&root)
}

fn crs_node(n: &Node) -> Result<Definition> {
    match n.keyword.as_str() {
        "PROJCS" | "PROJCRS" | "PROJECTEDCRS" => projected(n),
        "COMPD_CS" | "COMPOUNDCRS" => {
            let h = n
                .child(&["PROJCS", "PROJCRS", "PROJECTEDCRS", "BOUNDCRS"])
                .ok_or_else(|| Error::Unsupported(format!("compound CRS {:?} without a projected part", n.name())))?;
            let mut d = crs_node(h)?;
            // The vertical part: a VERT_CS / VERTCRS child, or a BOUNDCRS around one (not the
            // horizontal part, which may be a BOUNDCRS too).
            let vertical = n.children().filter(|c| !std::ptr::eq(*c, h)).find_map(|c| match c.keyword.as_str() {
                "VERT_CS" | "VERTCRS" | "VERTICALCRS" => Some(c),
                "BOUNDCRS" => c.child(&["SOURCECRS"]).and_then(|s| s.child(&["VERT_CS", "VERTCRS", "VERTICALCRS"])),
                _ => None,
            });
            d.vertical_epsg = vertical.and_then(Node::epsg);
            Ok(d)
        }
        "BOUNDCRS" => bound(n),
        "GEOGCS" | "GEOGCRS" | "GEOGRAPHICCRS" | "GEODCRS" | "GEODETICCRS" | "GEOCCS" => Err(Error::Unsupported(format!(
            "CRS {:?} is geographic or geocentric: renderloc's maps are in a projected (metric) CRS or a local ENU frame",
            n.name()
        ))),
        other => Err(Error::Unsupported(format!("CRS of kind {other} ({:?}): renderloc reads projected CRSs", n.name()))),
    }
}

/// WKT2 `BOUNDCRS[SOURCECRS[…], TARGETCRS[…], ABRIDGEDTRANSFORMATION[…]]` to WGS84.
fn bound(n: &Node) -> Result<Definition> {
    let src = n.child(&["SOURCECRS"]).and_then(|s| s.children().next()).ok_or_else(|| perr("BOUNDCRS without SOURCECRS"))?;
    let target = n.child(&["TARGETCRS"]).and_then(|s| s.children().next()).ok_or_else(|| perr("BOUNDCRS without TARGETCRS"))?;
    let wgs84 = target.epsg().is_some_and(|c| c == 4326 || c == 4979 || c == 4978)
        || target.find(&["ELLIPSOID", "SPHEROID"]).and_then(|e| ellipsoid(e).ok()).is_some_and(|e| (e.a_m - 6_378_137.0).abs() < 1e-6 && (1.0 / e.f - 298.257_223_563).abs() < 1e-6);
    if !wgs84 {
        return Err(Error::Unsupported(format!("BOUNDCRS to {:?}: renderloc reads datum shifts to WGS 84", target.name())));
    }
    let t = n.child(&["ABRIDGEDTRANSFORMATION"]).ok_or_else(|| perr("BOUNDCRS without ABRIDGEDTRANSFORMATION"))?;
    let method = t.child(&["METHOD"]).map(|m| norm(m.name())).unwrap_or_default();
    let frame_sign = if method.contains("positionvector") {
        1.0
    } else if method.contains("coordinateframe") {
        -1.0
    } else if method.contains("geocentrictranslation") {
        // Translations only: rotations given with it are a misread method, refused below.
        0.0
    } else {
        return Err(Error::Unsupported(format!(
            "datum shift method {:?}: renderloc reads Helmert shifts (geocentric translations, position vector, coordinate frame)",
            t.child(&["METHOD"]).map(Node::name).unwrap_or("")
        )));
    };
    let mut tr = [0.0; 3];
    let mut rot = [0.0; 3];
    let mut scale = 0.0;
    for p in t.children().filter(|c| c.keyword == "PARAMETER") {
        let v = p.num(1)?;
        let code = p.epsg();
        let key = norm(p.name());
        let unit = p.child(&["LENGTHUNIT", "ANGLEUNIT", "SCALEUNIT", "UNIT"]).map(unit_factor).transpose()?;
        let slot = match (code, key.as_str()) {
            (Some(8605), _) | (_, "xaxistranslation") => Some((0, 0)),
            (Some(8606), _) | (_, "yaxistranslation") => Some((0, 1)),
            (Some(8607), _) | (_, "zaxistranslation") => Some((0, 2)),
            (Some(8608), _) | (_, "xaxisrotation") => Some((1, 0)),
            (Some(8609), _) | (_, "yaxisrotation") => Some((1, 1)),
            (Some(8610), _) | (_, "zaxisrotation") => Some((1, 2)),
            (Some(8611), _) | (_, "scaledifference") => Some((2, 0)),
            _ => None,
        };
        match slot {
            Some((0, i)) => tr[i] = v * unit.unwrap_or(1.0),
            Some((1, i)) => rot[i] = v * unit.map_or(1.0, |f| f / (DEG / 3600.0)),
            Some(_) => {
                // PROJ writes the scale as the multiplier 1 + ds without a unit; others a
                // difference in ppm (no unit) or in the unit given.
                let x = v * unit.unwrap_or(1.0);
                scale = if (x - 1.0).abs() < 0.01 {
                    (x - 1.0) * 1e6
                } else if unit.is_some() {
                    x * 1e6
                } else {
                    v
                };
            }
            None => return Err(perr(format!("datum shift parameter {:?} is not one of a Helmert shift", p.name()))),
        }
    }
    if frame_sign == 0.0 && (rot.iter().any(|r| *r != 0.0) || scale != 0.0) {
        return Err(perr("a geocentric-translations datum shift with rotations or a scale"));
    }
    let mut d = crs_node(src)?;
    if d.to_wgs84.is_some() {
        return Err(perr("a BOUNDCRS around a CRS that already has TOWGS84"));
    }
    let h = Helmert {
        translation_m: tr,
        rotation_arcsec: rot.map(|r| r * frame_sign),
        scale_ppm: scale,
        ellipsoid: d.projection.ellipsoid(),
    };
    h.validate()?;
    d.to_wgs84 = (!h.is_identity()).then_some(h);
    Ok(d)
}

fn ellipsoid(n: &Node) -> Result<Ellipsoid> {
    let a = n.num(1)?;
    let inv_f = n.num(2)?;
    // The semi-major axis in its LENGTHUNIT (WKT2); WKT1 gives metres.
    let a = a * n.unit(&["LENGTHUNIT", "UNIT"], 1.0)?;
    let f = if inv_f == 0.0 { 0.0 } else { 1.0 / inv_f };
    Ellipsoid::new(a, f).map_err(|e| perr(format!("{}[{:?}]: {e}", n.keyword, n.name())))
}

/// The roles a projection parameter can have.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Role {
    Lat0,
    Lon0,
    K0,
    Fe,
    Fn,
    Sp1,
    Sp2,
}

fn role(code: Option<u32>, name: &str) -> Option<Role> {
    let by_code = match code {
        Some(8801) | Some(8821) => Some(Role::Lat0),
        Some(8802) | Some(8822) => Some(Role::Lon0),
        Some(8805) => Some(Role::K0),
        Some(8806) | Some(8826) => Some(Role::Fe),
        Some(8807) | Some(8827) => Some(Role::Fn),
        Some(8823) => Some(Role::Sp1),
        Some(8824) => Some(Role::Sp2),
        _ => None,
    };
    by_code.or(match norm(name).as_str() {
        "latitudeoforigin" | "latitudeofnaturalorigin" | "latitudeoffalseorigin" => Some(Role::Lat0),
        "centralmeridian" | "longitudeofnaturalorigin" | "longitudeoffalseorigin" | "longitudeoforigin" => Some(Role::Lon0),
        "scalefactor" | "scalefactoratnaturalorigin" => Some(Role::K0),
        "falseeasting" | "eastingatfalseorigin" => Some(Role::Fe),
        "falsenorthing" | "northingatfalseorigin" => Some(Role::Fn),
        "standardparallel1" | "latitudeof1ststandardparallel" => Some(Role::Sp1),
        "standardparallel2" | "latitudeof2ndstandardparallel" => Some(Role::Sp2),
        _ => None,
    })
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Method {
    Tm,
    Lcc1,
    Lcc2,
    /// ESRI's `Lambert_Conformal_Conic`: one or two parallels, origin, scale factor.
    LccGeneral,
}

fn method(name: &str, code: Option<u32>) -> Result<Method> {
    match (code, norm(name).as_str()) {
        (Some(9807), _) | (_, "transversemercator") | (_, "gausskruger") | (_, "gausskrueger") | (_, "gaussschreibertransversemercator") => Ok(Method::Tm),
        (Some(9801), _) | (_, "lambertconformalconic1sp") | (_, "lambertconicconformal1sp") => Ok(Method::Lcc1),
        (Some(9802), _) | (_, "lambertconformalconic2sp") | (_, "lambertconicconformal2sp") => Ok(Method::Lcc2),
        (_, "lambertconformalconic") => Ok(Method::LccGeneral),
        _ => Err(Error::Unsupported(format!(
            "projection {name:?}: renderloc reads Transverse Mercator / Gauss-Kruger and Lambert Conic Conformal (1SP, 2SP)"
        ))),
    }
}

fn projected(n: &Node) -> Result<Definition> {
    let base = n
        .child(&["GEOGCS", "BASEGEOGCRS", "BASEGEODCRS", "GEOGCRS", "GEODCRS"])
        .ok_or_else(|| perr(format!("projected CRS {:?} without its geographic base", n.name())))?;
    let ell = ellipsoid(base.find(&["SPHEROID", "ELLIPSOID"]).ok_or_else(|| perr(format!("{:?}: no ellipsoid", base.name())))?)?;
    let wkt2 = n.keyword != "PROJCS";
    // Angles of WKT1 parameters are in the base CRS's angular unit; WKT2 states each one's.
    let base_angle = base.unit(&["UNIT", "ANGLEUNIT"], DEG)?;
    // WKT1's prime meridian is in degrees whatever the unit, as GDAL and ESRI write it (the OGC
    // text says the base unit; GDAL's `PRIMEM["Paris",2.33722917]` under grads is degrees).
    let prime_deg = match base.find(&["PRIMEM", "PRIMEMERIDIAN"]) {
        Some(p) => {
            let f = if wkt2 { p.unit(&["ANGLEUNIT", "UNIT"], base_angle)? } else { DEG };
            to_deg(p.num(1)?, f)
        }
        None => 0.0,
    };
    let towgs84 = match base.find(&["TOWGS84"]) {
        Some(t) => {
            let v: Vec<f64> = (0..t.args.len()).map(|i| t.num(i)).collect::<Result<_>>()?;
            let v = match v.len() {
                3 => [v[0], v[1], v[2], 0.0, 0.0, 0.0, 0.0],
                7 => [v[0], v[1], v[2], v[3], v[4], v[5], v[6]],
                k => return Err(perr(format!("TOWGS84 with {k} values (3 or 7)"))),
            };
            let h = Helmert { translation_m: [v[0], v[1], v[2]], rotation_arcsec: [v[3], v[4], v[5]], scale_ppm: v[6], ellipsoid: ell };
            h.validate()?;
            (!h.is_identity()).then_some(h)
        }
        None => None,
    };
    // The linear unit: WKT1 `UNIT` of the PROJCS; WKT2 `LENGTHUNIT` of the CRS or its axes.
    let lin = n
        .child(&["UNIT", "LENGTHUNIT"])
        .or_else(|| n.children().filter(|c| c.keyword == "AXIS").find_map(|a| a.child(&["LENGTHUNIT", "UNIT"])));
    if let Some(u) = lin {
        let f = unit_factor(u)?;
        if (f - 1.0).abs() > 1e-12 {
            return Err(Error::Unsupported(format!(
                "map unit {:?} ({f} m): renderloc's maps are in metres (reproject or scale the mesh)",
                u.name()
            )));
        }
    }
    let (mname, mcode, params): (String, Option<u32>, Vec<&Node>) = if wkt2 {
        let conv = n.child(&["CONVERSION", "DERIVINGCONVERSION"]).ok_or_else(|| perr(format!("{:?}: no CONVERSION", n.name())))?;
        let m = conv.child(&["METHOD", "PROJECTION"]).ok_or_else(|| perr("CONVERSION without METHOD"))?;
        (m.name().to_string(), m.epsg(), conv.children().filter(|c| c.keyword == "PARAMETER").collect())
    } else {
        let m = n.child(&["PROJECTION"]).ok_or_else(|| perr(format!("{:?}: no PROJECTION", n.name())))?;
        (m.name().to_string(), m.epsg(), n.children().filter(|c| c.keyword == "PARAMETER").collect())
    };
    let method = method(&mname, mcode)?;
    // Parameters a method does not have are refused, not dropped: a different projection is
    // never built silently. (ESRI's general Lambert form has them all.)
    let allowed: &[Role] = match method {
        Method::Tm => &[Role::Lat0, Role::Lon0, Role::K0, Role::Fe, Role::Fn],
        Method::Lcc1 => &[Role::Lat0, Role::Lon0, Role::K0, Role::Fe, Role::Fn, Role::Sp1],
        Method::Lcc2 => &[Role::Lat0, Role::Lon0, Role::Sp1, Role::Sp2, Role::Fe, Role::Fn, Role::K0],
        Method::LccGeneral => &[Role::Lat0, Role::Lon0, Role::K0, Role::Fe, Role::Fn, Role::Sp1, Role::Sp2],
    };
    let mut vals: [Option<f64>; 7] = [None; 7];
    for p in params {
        let r = role(p.epsg(), p.name()).ok_or_else(|| {
            Error::Unsupported(format!("projection {mname:?} parameter {:?}, which renderloc does not read", p.name()))
        })?;
        let v = p.num(1)?;
        let v = match r {
            Role::Lat0 | Role::Lon0 | Role::Sp1 | Role::Sp2 => {
                let f = if wkt2 { p.unit(&["ANGLEUNIT", "UNIT"], base_angle)? } else { base_angle };
                to_deg(v, f)
            }
            Role::Fe | Role::Fn => {
                let f = if wkt2 { p.unit(&["LENGTHUNIT", "UNIT"], 1.0)? } else { 1.0 };
                v * f
            }
            Role::K0 => v * if wkt2 { p.unit(&["SCALEUNIT", "UNIT"], 1.0)? } else { 1.0 },
        };
        if !allowed.contains(&r) {
            return Err(Error::Unsupported(format!("projection {mname:?} with a {:?} parameter, which it does not have", p.name())));
        }
        vals[r as usize] = Some(v);
    }
    // A 1SP standard parallel must be its origin, a 2SP scale factor 1.
    let same = |a: Option<f64>, b: Option<f64>| a.zip(b).is_none_or(|(a, b)| (a - b).abs() < 1e-12);
    if (method == Method::Lcc1 && !same(vals[Role::Sp1 as usize], vals[Role::Lat0 as usize]))
        || (method == Method::Lcc2 && !same(vals[Role::K0 as usize], Some(1.0)))
    {
        return Err(Error::Unsupported(format!("projection {mname:?} with parameters its method does not allow")));
    }
    let get = |r: Role, default: Option<f64>| {
        vals[r as usize].or(default).ok_or_else(|| perr(format!("projection {mname:?} without its {r:?} parameter")))
    };
    let lon0 = get(Role::Lon0, Some(0.0))? + prime_deg;
    let (fe, fnn) = (get(Role::Fe, Some(0.0))?, get(Role::Fn, Some(0.0))?);
    let projection = match method {
        Method::Tm => {
            Projection::TransverseMercator(TransverseMercator::new(ell, lon0, get(Role::Lat0, Some(0.0))?, get(Role::K0, Some(1.0))?, fe, fnn)?)
        }
        Method::Lcc1 => Projection::LambertConic(LambertConic::one_sp(ell, get(Role::Lat0, None)?, lon0, get(Role::K0, Some(1.0))?, fe, fnn)?),
        Method::Lcc2 => Projection::LambertConic(LambertConic::two_sp(
            ell,
            get(Role::Lat0, Some(0.0))?,
            lon0,
            get(Role::Sp1, None)?,
            get(Role::Sp2, None)?,
            fe,
            fnn,
        )?),
        Method::LccGeneral => {
            let sp1 = get(Role::Sp1, vals[Role::Lat0 as usize])?;
            let sp2 = get(Role::Sp2, Some(sp1))?;
            let lat0 = get(Role::Lat0, Some(sp1))?;
            Projection::LambertConic(LambertConic::new(ell, sp1, sp2, lat0, lon0, get(Role::K0, Some(1.0))?, fe, fnn)?)
        }
    };
    Ok(Definition { projection, to_wgs84: towgs84, epsg: n.epsg(), vertical_epsg: None })
}

/// The WKT1 text [`parse`] reads back to the same definition (numbers printed exactly).
pub(crate) fn write(d: &Definition) -> String {
    let ell = d.projection.ellipsoid();
    let inv_f = if ell.f == 0.0 { 0.0 } else { 1.0 / ell.f };
    let towgs = d.to_wgs84.map_or(String::new(), |h| {
        let v = [h.translation_m[0], h.translation_m[1], h.translation_m[2], h.rotation_arcsec[0], h.rotation_arcsec[1], h.rotation_arcsec[2], h.scale_ppm];
        format!(",TOWGS84[{}]", v.iter().map(|x| format!("{x:?}")).collect::<Vec<_>>().join(","))
    });
    let (proj, params) = match d.projection {
        Projection::TransverseMercator(t) => (
            "Transverse_Mercator",
            vec![("latitude_of_origin", t.lat0_deg), ("central_meridian", t.lon0_deg), ("scale_factor", t.k0), ("false_easting", t.false_easting_m), ("false_northing", t.false_northing_m)],
        ),
        Projection::LambertConic(l) => (
            "Lambert_Conformal_Conic",
            vec![
                ("standard_parallel_1", l.lat1_deg),
                ("standard_parallel_2", l.lat2_deg),
                ("latitude_of_origin", l.lat0_deg),
                ("central_meridian", l.lon0_deg),
                ("scale_factor", l.k0),
                ("false_easting", l.false_easting_m),
                ("false_northing", l.false_northing_m),
            ],
        ),
    };
    let params: String = params.iter().map(|(k, v)| format!(",PARAMETER[\"{k}\",{v:?}]")).collect();
    let auth = d.epsg.map_or(String::new(), |c| format!(",AUTHORITY[\"EPSG\",\"{c}\"]"));
    let projcs = format!(
        "PROJCS[\"\",GEOGCS[\"\",DATUM[\"\",SPHEROID[\"\",{:?},{inv_f:?}]{towgs}],PRIMEM[\"Greenwich\",0],UNIT[\"degree\",0.0174532925199433]],PROJECTION[\"{proj}\"]{params},UNIT[\"metre\",1]{auth}]",
        ell.a_m
    );
    match d.vertical_epsg {
        Some(v) => format!("COMPD_CS[\"\",{projcs},VERT_CS[\"\",VERT_DATUM[\"\",2005],UNIT[\"metre\",1],AUTHORITY[\"EPSG\",\"{v}\"]]]"),
        None => projcs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// CGCS2000 3° Gauss–Krüger CM 114°E in ESRI's dialect (a `.prj`), as EPSG:4547 defines it.
    const ESRI_GK_114: &str = r#"PROJCS["CGCS2000_3_Degree_GK_CM_114E",GEOGCS["GCS_China_Geodetic_Coordinate_System_2000",DATUM["D_China_2000",SPHEROID["CGCS2000",6378137.0,298.257222101]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Gauss_Kruger"],PARAMETER["False_Easting",500000.0],PARAMETER["False_Northing",0.0],PARAMETER["Central_Meridian",114.0],PARAMETER["Scale_Factor",1.0],PARAMETER["Latitude_Of_Origin",0.0],UNIT["Meter",1.0]]"#;

    #[test]
    fn esri_gauss_kruger_is_epsg_4547() {
        let d = parse(ESRI_GK_114).unwrap();
        let Projection::TransverseMercator(t) = d.projection else { panic!("{d:?}") };
        let reference = TransverseMercator::gauss_kruger(Ellipsoid::CGCS2000, 114.0, 500_000.0).unwrap();
        assert_eq!(t, reference);
        assert_eq!((d.epsg, d.to_wgs84, d.vertical_epsg), (None, None, None));
    }

    #[test]
    fn wkt1_with_towgs84_authority_and_compound() {
        let s = r#"COMPD_CS["OSGB36 / British National Grid + ODN height",PROJCS["OSGB36 / British National Grid",GEOGCS["OSGB36",DATUM["Ordnance_Survey_of_Great_Britain_1936",SPHEROID["Airy 1830",6377563.396,299.3249646,AUTHORITY["EPSG","7001"]],TOWGS84[446.448,-125.157,542.06,0.15,0.247,0.842,-20.489],AUTHORITY["EPSG","6277"]],PRIMEM["Greenwich",0,AUTHORITY["EPSG","8901"]],UNIT["degree",0.0174532925199433,AUTHORITY["EPSG","9122"]],AUTHORITY["EPSG","4277"]],PROJECTION["Transverse_Mercator"],PARAMETER["latitude_of_origin",49],PARAMETER["central_meridian",-2],PARAMETER["scale_factor",0.9996012717],PARAMETER["false_easting",400000],PARAMETER["false_northing",-100000],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["Easting",EAST],AXIS["Northing",NORTH],AUTHORITY["EPSG","27700"]],VERT_CS["ODN height",VERT_DATUM["Ordnance Datum Newlyn",2005,AUTHORITY["EPSG","5101"]],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["Gravity-related height",UP],AUTHORITY["EPSG","5701"]],AUTHORITY["EPSG","7405"]]"#;
        let d = parse(s).unwrap();
        assert_eq!((d.epsg, d.vertical_epsg), (Some(27700), Some(5701)));
        let h = d.to_wgs84.unwrap();
        assert_eq!(h.scale_ppm, -20.489);
        let Projection::TransverseMercator(t) = d.projection else { panic!() };
        assert_eq!((t.lat0_deg, t.lon0_deg, t.k0, t.false_northing_m), (49.0, -2.0, 0.9996012717, -100000.0));
        // Written back and read again: the same definition.
        assert_eq!(parse(&write(&d)).unwrap(), d);
    }

    #[test]
    fn wkt2_lambert_1sp_with_units_and_prime_meridian() {
        // NTF (Paris) / Lambert zone II: angles in grads, the Paris meridian.
        let s = r#"PROJCRS["NTF (Paris) / Lambert zone II",BASEGEOGCRS["NTF (Paris)",DATUM["Nouvelle Triangulation Francaise (Paris)",ELLIPSOID["Clarke 1880 (IGN)",6378249.2,293.466021293627,LENGTHUNIT["metre",1]]],PRIMEM["Paris",2.5969213,ANGLEUNIT["grad",0.0157079632679489]],ID["EPSG",4807]],CONVERSION["Lambert zone II",METHOD["Lambert Conic Conformal (1SP)",ID["EPSG",9801]],PARAMETER["Latitude of natural origin",52,ANGLEUNIT["grad",0.0157079632679489],ID["EPSG",8801]],PARAMETER["Longitude of natural origin",0,ANGLEUNIT["grad",0.0157079632679489],ID["EPSG",8802]],PARAMETER["Scale factor at natural origin",0.99987742,SCALEUNIT["unity",1],ID["EPSG",8805]],PARAMETER["False easting",600000,LENGTHUNIT["metre",1],ID["EPSG",8806]],PARAMETER["False northing",2200000,LENGTHUNIT["metre",1],ID["EPSG",8807]]],CS[Cartesian,2],AXIS["easting (X)",east,ORDER[1],LENGTHUNIT["metre",1]],AXIS["northing (Y)",north,ORDER[2],LENGTHUNIT["metre",1]],ID["EPSG",27572]]"#;
        let d = parse(s).unwrap();
        let Projection::LambertConic(l) = d.projection else { panic!() };
        assert!((l.lat0_deg - 46.8).abs() < 1e-9, "{}", l.lat0_deg);
        assert!((l.lon0_deg - 2.337_229_17).abs() < 1e-6, "{}", l.lon0_deg);
        assert_eq!(d.epsg, Some(27572));
        let back = parse(&write(&d)).unwrap();
        assert_eq!(back, d);
    }

    /// GDAL's WKT1 of the same CRS: parameters in grads, the prime meridian in degrees.
    #[test]
    fn gdal_wkt1_paris_meridian_is_in_degrees() {
        let s = r#"PROJCS["NTF (Paris) / Lambert zone II",GEOGCS["NTF (Paris)",DATUM["Nouvelle_Triangulation_Francaise_Paris",SPHEROID["Clarke 1880 (IGN)",6378249.2,293.466021293627,AUTHORITY["EPSG","7011"]],AUTHORITY["EPSG","6807"]],PRIMEM["Paris",2.33722917,AUTHORITY["EPSG","8903"]],UNIT["grad",0.0157079632679489,AUTHORITY["EPSG","9105"]],AUTHORITY["EPSG","4807"]],PROJECTION["Lambert_Conformal_Conic_1SP"],PARAMETER["latitude_of_origin",52],PARAMETER["central_meridian",0],PARAMETER["scale_factor",0.99987742],PARAMETER["false_easting",600000],PARAMETER["false_northing",2200000],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["Easting",EAST],AXIS["Northing",NORTH],AUTHORITY["EPSG","27572"]]"#;
        let Projection::LambertConic(l) = parse(s).unwrap().projection else { panic!() };
        assert!((l.lat0_deg - 46.8).abs() < 1e-12 && (l.lon0_deg - 2.337_229_17).abs() < 1e-12, "{l:?}");
    }

    #[test]
    fn a_compound_keeps_its_vertical_code_behind_a_bound_horizontal_part() {
        let h = ESRI_GK_114.replace("PROJCS[\"CGCS2000_3_Degree_GK_CM_114E\"", "PROJCS[\"h\"");
        let s = format!(
            "COMPOUNDCRS[\"c\",BOUNDCRS[SOURCECRS[{h}],TARGETCRS[GEOGCRS[\"WGS 84\",ID[\"EPSG\",4326]]],ABRIDGEDTRANSFORMATION[\"t\",METHOD[\"Geocentric translations (geog2D domain)\"],PARAMETER[\"X-axis translation\",1],PARAMETER[\"Y-axis translation\",2],PARAMETER[\"Z-axis translation\",3]]],VERTCRS[\"v\",VDATUM[\"d\"],ID[\"EPSG\",5773]]]"
        );
        let d = parse(&s).unwrap();
        assert_eq!(d.vertical_epsg, Some(5773));
        assert_eq!(d.to_wgs84.map(|t| t.translation_m), Some([1.0, 2.0, 3.0]));
        let rot = s.replace("PARAMETER[\"Z-axis translation\",3]", "PARAMETER[\"Z-axis translation\",3],PARAMETER[\"X-axis rotation\",1]");
        assert!(parse(&rot).unwrap_err().to_string().contains("rotations"));
    }

    #[test]
    fn looks_like_wkt_tells_it_from_codes() {
        assert!(looks_like_wkt(ESRI_GK_114) && looks_like_wkt("  PROJCRS [\"x\"]") && looks_like_wkt("PROJCS(\"x\")"));
        assert!(!looks_like_wkt("EPSG:4547") && !looks_like_wkt("ENU:1,2") && !looks_like_wkt(""));
    }

    #[test]
    fn malformed_and_unsupported_definitions_name_the_problem() {
        let cases: Vec<(String, &str)> = vec![
            ("PROJCS[\"x\"".into(), "ends before"),
            ("PROJCS[\"x\",GEOGCS[\"g\"]".into(), "ends before"),
            ("PROJCS[\"x]".into(), "not closed"),
            ("PROJCS[\"x\"] trailing".into(), "text after"),
            ("PROJCS[\"x\",1e999]".into(), "not finite"),
            ("PROJCS[\"x\",#]".into(), "unexpected"),
            (format!("{}1{}", "A[".repeat(40), "]".repeat(40)), "deeper"),
            (format!("A[{}]", vec!["B[1]"; 5000].join(",")), "more than"),
            ("x".repeat(70_000), "at most"),
            (ESRI_GK_114.replace("Gauss_Kruger", "Mercator_1SP"), "projection \"Mercator_1SP\""),
            (ESRI_GK_114.replace("UNIT[\"Meter\",1.0]", "UNIT[\"Foot_US\",0.3048006096012192]"), "metres"),
            (ESRI_GK_114.replace("Scale_Factor", "Azimuth"), "parameter \"Azimuth\""),
            (ESRI_GK_114.replace("PARAMETER[\"Scale_Factor\",1.0]", "PARAMETER[\"Scale_Factor\",1.0],PARAMETER[\"Standard_Parallel_1\",30]"), "does not have"),
            ("PROJCS[\"x\",GEOGCS[\"g\",DATUM[\"D\",SPHEROID[\"S\",6378137,298.257223563]],UNIT[\"degree\",0.0174532925199433]],PROJECTION[\"Lambert_Conformal_Conic_2SP\"],PARAMETER[\"standard_parallel_1\",44],PARAMETER[\"standard_parallel_2\",49],PARAMETER[\"scale_factor\",0.999],UNIT[\"metre\",1]]".into(), "does not allow"),
            ("PROJCS[\"x\",GEOGCS[\"g\",DATUM[\"D\",SPHEROID[\"S\",\"nan\",298.257223563]]],PROJECTION[\"Transverse_Mercator\"],UNIT[\"metre\",1]]".into(), "finite"),
            (ESRI_GK_114.replace("298.257222101", "-3"), "ellipsoid"),
            (ESRI_GK_114.replace("1.0],PARAMETER[\"Latitude", "0.0],PARAMETER[\"Latitude"), "k0"),
            (ESRI_GK_114.replace("SPHEROID[\"CGCS2000\",6378137.0,298.257222101]", "SPHEROID[\"CGCS2000\",6378137.0,298.257222101],TOWGS84[1e9,0,0]"), "not a datum shift"),
            (ESRI_GK_114.replace("SPHEROID[\"CGCS2000\",6378137.0,298.257222101]", "SPHEROID[\"CGCS2000\",6378137.0,298.257222101],TOWGS84[1,2]"), "3 or 7"),
            ("GEOGCS[\"WGS 84\",DATUM[\"WGS_1984\",SPHEROID[\"WGS 84\",6378137,298.257223563]],PRIMEM[\"Greenwich\",0],UNIT[\"degree\",0.0174532925199433]]".into(), "geographic"),
            ("LOCAL_CS[\"site\"]".into(), "LOCAL_CS"),
            ("PROJCS[\"x\",PROJECTION[\"Transverse_Mercator\"]]".into(), "geographic base"),
        ];
        for (s, want) in cases {
            let e = parse(&s).expect_err(&s[..s.len().min(80)]).to_string();
            assert!(e.contains(want), "{want:?} not in {e:?}");
        }
    }
}
