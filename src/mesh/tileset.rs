//! 3D Tiles tilesets (`tileset.json`, versions 1.0 and 1.1): the Cesium / ContextCapture /
//! RealityCapture streaming export of a city model, read as one map.
//!
//! The tile tree is walked from the root with each tile's `transform` composed in f64; a
//! tile's content is a binary tile (`b3dm`, `i3dm`, `cmpt`; `pnts` point clouds are skipped: see
//! [`super::tile_content`]), a `.glb` / `.gltf`, or an external `tileset.json` (followed). Which
//! tiles load is the map's [`LodSelection`]: `Finest` (default) loads the leaves of every
//! `REPLACE` branch and every `ADD` tile's content (an `ADD` child refines by adding to its
//! parent); `UpToLevel(L)` cuts the tree at depth `L` (the root is level 1) and loads the tiles
//! there as leaves; `AllFiles` loads every content, all levels stacked.
//!
//! Frame: tilesets of the Earth are in ECEF (metres, +Z through the pole), where "up" is not
//! +Z. When the root lies within 100 km of the WGS84 surface, the map is turned into a local
//! East-North-Up frame about the root's centre on the ellipsoid (`Georef::srs =
//! "ENU:lat,lon,h"`, which GPS priors convert through), so the map is +Z up and metric as every
//! other map. A tileset in a local frame keeps its coordinates.
//!
//! Bad input: malformed JSON or headers, unknown tile content, a tileset of nothing but point
//! clouds, implicit tiling (1.1's subtree files: not read) and recursion deeper than 32 external
//! tilesets are errors naming the file; a content file that is missing is `Error::Io`.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4, Vector3};
use serde_json::Value;

use super::load::Builder;
use super::region::Disc;
use super::tiles::LodSelection;
use super::Georef;
use crate::geo::ecef::{ecef_to_geodetic, Geodetic, LocalEnu};
use crate::geo::ellipsoid::Ellipsoid;
use crate::{Error, Result};

/// Deepest chain of external tilesets followed.
const MAX_TILESET_DEPTH: usize = 32;
/// Deepest tile tree followed within one tileset (serde_json's nesting limit of 128 stops a
/// deeper file first: each tile level is two levels of JSON).
const MAX_TILE_DEPTH: usize = 64;
/// Most tileset files opened, and tiles walked, in one load: tiles that name the same external
/// tileset twice, each level over, would otherwise multiply the walk without bound.
const MAX_TILESET_FILES: usize = 1 << 16;
const MAX_TILES: usize = 1 << 22;
/// Required tileset extensions that change nothing this reader does, or that it reads.
const SUPPORTED_REQUIRED: &[&str] = &["3DTILES_content_gltf", "3DTILES_multiple_contents", "3DTILES_metadata", "3DTILES_batch_table_hierarchy", "3DTILES_draco_point_compression"];

/// The `tileset.json` to load for `path`: the file itself (a `.json`), or `tileset.json` in a
/// directory.
pub(crate) fn tileset_file(path: &Path) -> Option<PathBuf> {
    if path.is_dir() {
        let p = path.join("tileset.json");
        return p.is_file().then_some(p);
    }
    let json = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json"));
    json.then(|| path.to_path_buf())
}

/// What a tileset's frame is, found before loading: the ENU frame an ECEF tileset is turned
/// into (with its georeference), or none for a local tileset.
pub(crate) struct Frame {
    pub to_map: Matrix4<f64>,
    pub georef: Option<Georef>,
}

/// Reads the root of `file` and decides the map frame (see the module comment).
pub(crate) fn frame(file: &Path) -> Result<Frame> {
    let ts = read_json(file)?;
    let root = ts.get("root").ok_or_else(|| Error::parse(file, 0, "tileset has no root tile"))?;
    let m = tile_transform(file, root)?;
    // The bounding volume's centre in the tileset frame (a geodetic `region`: its geodetic
    // middle, in ECEF; the mean of its corners would sink below a wide region's surface), else
    // the root transform's origin.
    let region = region_middle(root);
    let centre = match region {
        Some(c) => c,
        None => bounding_sphere(root, &m, &Matrix4::identity()).map_or_else(|| m.fixed_view::<3, 1>(0, 3).into_owned(), |(c, _)| c),
    };
    // The WGS84 surface is 6 356 752 – 6 378 137 m from the centre. A projected (UTM-like)
    // local tileset can be as far from its origin (northings of 6.3–6.5·10⁶ m), but its z is an
    // elevation: an ECEF tileset says so by a `region`, by a turning root transform (ENU →
    // ECEF, as ContextCapture and Cesium write) or by a z of more than 10 km (latitudes beyond
    // ±0.09°). A tileset of raw ECEF coordinates on the equator without either is taken as local.
    let turns = (m.fixed_view::<3, 3>(0, 0) - Matrix3::identity()).amax() > 1e-9;
    let ecef = region.is_some() || turns || centre.z.abs() > 10_000.0;
    if !(ecef && (6_256_000.0..=6_478_137.0).contains(&centre.norm())) {
        return Ok(Frame { to_map: Matrix4::identity(), georef: None });
    }
    let g = ecef_to_geodetic(&Ellipsoid::WGS84, &centre)?;
    // The origin on the ellipsoid below the centre: heights are then ellipsoidal heights.
    let origin = Geodetic::new(g.lat_deg, g.lon_deg, 0.0)?;
    let enu = LocalEnu::new(Ellipsoid::WGS84, origin)?;
    let r = enu.enu_from_ecef().into_inner();
    let o = enu.ecef_to_enu(&Vector3::zeros());
    let mut to_map = r.to_homogeneous();
    to_map.fixed_view_mut::<3, 1>(0, 3).copy_from(&o);
    let srs = crate::geo::crs::Crs::Enu(enu).to_string();
    Ok(Frame { to_map, georef: Some(Georef { srs, srs_origin: [0.0; 3] }) })
}

/// Loads every selected tile content of `file` into `b`, placed by `to_map`.
/// Tiles whose bounding volume misses `region` are skipped with their subtrees.
pub(crate) fn load_tileset(file: &Path, to_map: &Matrix4<f64>, lod: LodSelection, region: Option<&Disc>, b: &mut Builder) -> Result<()> {
    let mut w = Walker { lod, region: region.copied(), to_map: *to_map, skipped: 0, outside: 0, loaded: 0, points: 0, chain: Vec::new(), files: 0, tiles: 0 };
    w.tileset(file, to_map, 1, None, b)?;
    b.mesh.stats.lod_files_skipped += w.skipped;
    b.mesh.stats.region_files_skipped += w.outside;
    if w.loaded == 0 {
        return Err(match region {
            Some(_) if w.outside > 0 => Error::invalid(format!("{}: no tile of the tileset lies within the region ({} outside it)", file.display(), w.outside)),
            _ if w.points > 0 => Error::Unsupported(format!(
                "{}: the tileset's selected contents are point clouds (pnts, {}), which have no surface to render",
                file.display(),
                w.points
            )),
            _ => Error::parse(file, 0, "the tileset selects no tile content"),
        });
    }
    Ok(())
}

struct Walker {
    lod: LodSelection,
    region: Option<Disc>,
    /// Tileset frame → map (for `region` bounding volumes, which are geodetic).
    to_map: Matrix4<f64>,
    /// Contents left out as outside `region`.
    outside: usize,
    /// Contents left out by the level-of-detail selection.
    skipped: usize,
    /// Content files loaded (b3dm / i3dm / glb / gltf, or a composite of them).
    loaded: usize,
    /// Point clouds skipped.
    points: usize,
    /// Tileset files entered on the way to the current tile (a cycle is refused at once).
    chain: Vec<PathBuf>,
    /// Tileset files opened and tiles walked so far.
    files: usize,
    tiles: usize,
}

impl Walker {
    /// `level` is the depth of this tileset's root in the whole tree (1 for the top tileset).
    fn tileset(&mut self, file: &Path, parent: &Matrix4<f64>, level: u32, refine: Option<bool>, b: &mut Builder) -> Result<()> {
        let key = std::fs::canonicalize(file).unwrap_or_else(|_| file.to_path_buf());
        if self.chain.contains(&key) {
            return Err(Error::parse(file, 0, "external tilesets nested in a cycle (this tileset includes itself)"));
        }
        if self.chain.len() >= MAX_TILESET_DEPTH {
            return Err(Error::parse(file, 0, format!("more than {MAX_TILESET_DEPTH} nested external tilesets")));
        }
        self.files += 1;
        if self.files > MAX_TILESET_FILES {
            return Err(Error::ResourceLimit(format!("{}: more than {MAX_TILESET_FILES} tileset files opened", file.display())));
        }
        let ts = read_json(file)?;
        let version = ts.pointer("/asset/version").and_then(Value::as_str).unwrap_or("");
        if !matches!(version, "0.0" | "1.0" | "1.1") {
            return Err(Error::Unsupported(format!("{}: 3D Tiles version {version:?} (1.0 and 1.1 are read)", file.display())));
        }
        if let Some(e) = ts.get("extensionsRequired").and_then(Value::as_array).into_iter().flatten().find(|e| !SUPPORTED_REQUIRED.contains(&e.as_str().unwrap_or("?"))) {
            return Err(Error::Unsupported(format!("{}: requires 3D Tiles extension {e}, which renderloc does not read", file.display())));
        }
        let root = ts.get("root").ok_or_else(|| Error::parse(file, 0, "tileset has no root tile"))?;
        self.chain.push(key);
        let r = self.tile(file, root, parent, level, 0, refine.unwrap_or(false), b);
        self.chain.pop();
        r
    }

    /// `add`: the inherited refinement is `ADD` (else `REPLACE`).
    #[allow(clippy::too_many_arguments)]
    fn tile(&mut self, file: &Path, tile: &Value, parent: &Matrix4<f64>, level: u32, depth: usize, add: bool, b: &mut Builder) -> Result<()> {
        if depth > MAX_TILE_DEPTH {
            return Err(Error::parse(file, 0, format!("tile tree deeper than {MAX_TILE_DEPTH}")));
        }
        self.tiles += 1;
        if self.tiles > MAX_TILES {
            return Err(Error::ResourceLimit(format!("{}: more than {MAX_TILES} tiles walked", file.display())));
        }
        let m = parent * tile_transform(file, tile)?;
        let children = tile.get("children").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[]);
        if let Some(d) = &self.region {
            // A tile's volume holds its content and its children's (the format's rule).
            if bounding_sphere(tile, &m, &self.to_map).is_some_and(|(c, r)| !d.reaches_sphere(&c, r)) {
                self.outside += content_uris(tile).len() + count_contents(children);
                return Ok(());
            }
        }
        if tile.get("implicitTiling").or_else(|| tile.pointer("/extensions/3DTILES_implicit_tiling")).is_some() {
            // Its contents are URI templates over subtree availability files, not files.
            return Err(Error::Unsupported(format!(
                "{}: a tile with 3D Tiles 1.1 implicit tiling (subtree files, content templates), which renderloc does not read (export an explicit tileset)",
                file.display()
            )));
        }
        let add = match tile.get("refine").and_then(Value::as_str) {
            Some(r) if r.eq_ignore_ascii_case("ADD") => true,
            Some(r) if r.eq_ignore_ascii_case("REPLACE") => false,
            Some(r) => return Err(Error::parse(file, 0, format!("tile refine {r:?}"))),
            None => add,
        };
        let paths = content_uris(tile).iter().map(|u| content_path(file, u)).collect::<Result<Vec<_>>>()?;
        // A level cut at a tile without content of its own (a ContextCapture root, say, whose
        // children are external tilesets) passes to its children: each branch then loads its
        // coarsest content at or below the level.
        let own = paths.iter().any(|p| !is_json(p));
        let cut = matches!(self.lod, LodSelection::UpToLevel(l) if level >= l) && own;
        let leaf = children.is_empty() || cut;
        let take = match self.lod {
            LodSelection::AllFiles => true,
            _ => leaf || add,
        };
        for p in paths {
            if is_json(&p) {
                // An external tileset continues this tile's tree.
                self.tileset(&p, &m, level, Some(add), b)?;
            } else if take {
                self.content(&p, &m, b)?;
            } else {
                self.skipped += 1;
            }
        }
        if cut {
            self.skipped += count_contents(children);
            return Ok(());
        }
        for c in children {
            self.tile(file, c, &m, level + 1, depth + 1, add, b)?;
        }
        Ok(())
    }

    fn content(&mut self, p: &Path, m: &Matrix4<f64>, b: &mut Builder) -> Result<()> {
        let bytes = super::gltf::read_regular_file(p)?;
        let got = super::tile_content::load_content(p, &bytes, super::tile_content::Place { tile: m, to_map: &self.to_map }, b)?;
        self.points += got.point_clouds;
        if got.meshes > 0 {
            self.loaded += 1;
            b.mesh.stats.files += 1;
        }
        Ok(())
    }
}

fn read_json(file: &Path) -> Result<Value> {
    let bytes = super::gltf::read_regular_file(file)?;
    let v: Value = serde_json::from_slice(&bytes).map_err(|e| Error::parse(file, 0, format!("tileset JSON: {e}")))?;
    if !v.is_object() {
        return Err(Error::parse(file, 0, "tileset JSON is not an object"));
    }
    Ok(v)
}

/// A tile's `transform` (column-major 4×4; identity when absent).
fn tile_transform(file: &Path, tile: &Value) -> Result<Matrix4<f64>> {
    let Some(t) = tile.get("transform") else { return Ok(Matrix4::identity()) };
    let v: Vec<f64> = t.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect()).unwrap_or_default();
    if v.len() != 16 || !v.iter().all(|x| x.is_finite()) {
        return Err(Error::parse(file, 0, "tile transform is not 16 finite numbers"));
    }
    Ok(Matrix4::from_column_slice(&v))
}

/// A sphere holding a tile's bounding volume in the map frame: `m` places the tile's `box` /
/// `sphere`, `to_map` the geodetic `region`'s ECEF corners. `None` without a volume.
fn bounding_sphere(tile: &Value, m: &Matrix4<f64>, to_map: &Matrix4<f64>) -> Option<(Vector3<f64>, f64)> {
    let bv = tile.get("boundingVolume")?;
    let nums = |k: &str| -> Option<Vec<f64>> { bv.get(k)?.as_array().map(|a| a.iter().filter_map(Value::as_f64).collect()) };
    let finite = |v: &Vec<f64>| v.iter().all(|x| x.is_finite());
    if let Some(b) = nums("box").filter(|b| b.len() == 12 && finite(b)) {
        let c = m.transform_point(&nalgebra::Point3::new(b[0], b[1], b[2])).coords;
        let r: f64 = (0..3).map(|k| m.transform_vector(&Vector3::new(b[3 + 3 * k], b[4 + 3 * k], b[5 + 3 * k])).norm()).sum();
        return Some((c, r));
    }
    if let Some(s) = nums("sphere").filter(|s| s.len() == 4 && finite(s)) {
        let c = m.transform_point(&nalgebra::Point3::new(s[0], s[1], s[2])).coords;
        let scale = (0..3).map(|k| m.fixed_view::<3, 1>(0, k).norm()).fold(0.0, f64::max);
        return Some((c, s[3].abs() * scale));
    }
    let r = nums("region").filter(|r| r.len() == 6 && finite(r))?;
    let mut corners = Vec::with_capacity(8);
    for lon in [r[0], r[2]] {
        for lat in [r[1], r[3]] {
            for h in [r[4], r[5]] {
                let g = Geodetic::new(lat.to_degrees(), lon.to_degrees(), h).ok()?;
                let x = crate::geo::ecef::geodetic_to_ecef(&Ellipsoid::WGS84, &g).ok()?;
                corners.push(to_map.transform_point(&x.into()).coords);
            }
        }
    }
    let c = corners.iter().sum::<Vector3<f64>>() / 8.0;
    // The region's edges bow out between the corners: a margin above the sagitta (span²/8R) of
    // its widest arc.
    let span = (r[2] - r[0]).abs().max((r[3] - r[1]).abs()) * 6_378_137.0;
    let rad = corners.iter().map(|p| (p - c).norm()).fold(0.0, f64::max) + 0.5 * span * span / 6_378_137.0;
    Some((c, rad))
}

/// The geodetic middle of a tile's `region` volume (radians and metres; east may be west of
/// west across the antimeridian) as an ECEF point, if it has a valid one.
fn region_middle(tile: &Value) -> Option<Vector3<f64>> {
    let r: Vec<f64> = tile.pointer("/boundingVolume/region")?.as_array()?.iter().filter_map(Value::as_f64).collect();
    if r.len() != 6 || !r.iter().all(|x| x.is_finite()) {
        return None;
    }
    let (w, e) = (r[0], if r[2] < r[0] { r[2] + std::f64::consts::TAU } else { r[2] });
    let g = Geodetic::new(((r[1] + r[3]) / 2.0).to_degrees(), crate::geo::orientation::wrap_deg(((w + e) / 2.0).to_degrees()), (r[4] + r[5]) / 2.0).ok()?;
    crate::geo::ecef::geodetic_to_ecef(&Ellipsoid::WGS84, &g).ok()
}

/// The content URIs of a tile: `content.uri` (1.0; `url` before it), `contents[].uri` (1.1)
/// and the 1.0 extension `3DTILES_multiple_contents` it came from.
fn content_uris(tile: &Value) -> Vec<String> {
    let uri = |c: &Value| c.get("uri").or_else(|| c.get("url")).and_then(Value::as_str).map(str::to_string);
    let mut out: Vec<String> = tile.get("content").and_then(uri).into_iter().collect();
    for cs in [tile.get("contents"), tile.pointer("/extensions/3DTILES_multiple_contents/contents")] {
        if let Some(cs) = cs.and_then(Value::as_array) {
            out.extend(cs.iter().filter_map(uri));
        }
    }
    out
}

/// A content URI as a file path beside `file`: the query and fragment dropped, percent escapes
/// decoded; remote and `data:` URIs are refused.
fn content_path(file: &Path, uri: &str) -> Result<PathBuf> {
    if uri.contains("://") || uri.starts_with("data:") {
        return Err(Error::Unsupported(format!("{}: content URI {uri:?} (renderloc reads files beside the tileset)", file.display())));
    }
    let bare = uri.split(['?', '#']).next().unwrap_or("");
    Ok(file.parent().unwrap_or(Path::new("")).join(percent_decoded(bare)))
}

fn count_contents(tiles: &[Value]) -> usize {
    tiles
        .iter()
        .map(|t| content_uris(t).len() + count_contents(t.get("children").and_then(Value::as_array).map(Vec::as_slice).unwrap_or(&[])))
        .sum()
}

fn is_json(p: &Path) -> bool {
    p.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("json"))
}

fn percent_decoded(uri: &str) -> String {
    super::gltf::percent_decode(uri)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::gltf::tests::{glb, square};
    use crate::mesh::{load, LoadOptions, Mesh};
    use serde_json::json;

    /// A square at glTF height `y` (map z) over x ∈ [x0, x0 + 1], map y ∈ [0, 1], as a GLB.
    fn square_glb(x0: f32, y: f32) -> Vec<u8> {
        let (doc, bin) = square([[x0, y, 0.0], [x0 + 1.0, y, 0.0], [x0 + 1.0, y, -1.0], [x0, y, -1.0]]);
        glb(&doc, &bin)
    }

    /// A b3dm around `glb`: an RTC_CENTER feature table, an empty batch table.
    fn b3dm_of(glb: &[u8], rtc: [f64; 3]) -> Vec<u8> {
        let mut ft = serde_json::to_vec(&json!({"BATCH_LENGTH": 0, "RTC_CENTER": rtc})).unwrap();
        while (28 + ft.len()) % 8 != 0 {
            ft.push(b' ');
        }
        let total = 28 + ft.len() + glb.len();
        let mut out = b"b3dm".to_vec();
        for v in [1u32, total as u32, ft.len() as u32, 0, 0, 0] {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&ft);
        out.extend_from_slice(glb);
        out
    }

    /// ENU → ECEF at (lat, lon, 0) as a column-major 3D Tiles transform.
    fn enu_to_ecef(lat: f64, lon: f64) -> Vec<f64> {
        let enu = LocalEnu::new(Ellipsoid::WGS84, Geodetic::new(lat, lon, 0.0).unwrap()).unwrap();
        let r = enu.enu_from_ecef().inverse().into_inner();
        let o = enu.enu_to_ecef(&Vector3::zeros());
        let mut m = r.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&o);
        m.as_slice().to_vec()
    }

    /// A two-level tileset on the Earth: a coarse root square 0.5 m up (REPLACE) refined by
    /// two ground squares — one a b3dm with an RTC_CENTER, one behind an external tileset.
    fn write_tileset(dir: &Path) {
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        std::fs::write(dir.join("root.glb"), square_glb(0.0, 0.5)).unwrap();
        // The b3dm's square is at x ∈ [−10, −9] before its RTC_CENTER of +10 m east.
        std::fs::write(dir.join("a.b3dm"), b3dm_of(&square_glb(-10.0, 0.0), [10.0, 0.0, 0.0])).unwrap();
        std::fs::write(dir.join("sub/b.glb"), square_glb(5.0, 0.0)).unwrap();
        let bv = json!({"box": [0, 0, 0, 10, 0, 0, 0, 10, 0, 0, 0, 10]});
        // The children's own boxes (tile frame, +Z up): a over x ∈ [0, 1], b over x ∈ [5, 6].
        let bva = json!({"box": [0.5, 0.5, 0, 0.5, 0, 0, 0, 0.5, 0, 0, 0, 0.01]});
        let bvb = json!({"sphere": [5.5, 0.5, 0, 0.75]});
        let sub = json!({"asset": {"version": "1.0"}, "geometricError": 0, "root": {"boundingVolume": bv, "geometricError": 0, "refine": "REPLACE", "content": {"uri": "b.glb"}}});
        std::fs::write(dir.join("sub/tileset.json"), serde_json::to_vec(&sub).unwrap()).unwrap();
        let ts = json!({
            "asset": {"version": "1.1"}, "geometricError": 100,
            "root": {
                "transform": enu_to_ecef(47.0, 8.0), "boundingVolume": bv, "geometricError": 10, "refine": "REPLACE",
                "content": {"uri": "root.glb"},
                "children": [
                    {"boundingVolume": bva, "geometricError": 0, "content": {"uri": "a.b3dm"}},
                    {"boundingVolume": bvb, "geometricError": 0, "content": {"uri": "sub/tileset.json"}}
                ]
            }
        });
        std::fs::write(dir.join("tileset.json"), serde_json::to_vec(&ts).unwrap()).unwrap();
    }

    fn heights(m: &Mesh) -> Vec<f64> {
        let mut z: Vec<f64> = (0..m.positions.len()).map(|i| (m.world_vertex(i).z * 1e3).round() / 1e3).collect();
        z.sort_by(f64::total_cmp);
        z.dedup();
        z
    }

    #[test]
    fn an_earth_tileset_loads_its_finest_tiles_in_a_local_enu_frame() {
        let dir = std::env::temp_dir().join(format!("renderloc-tileset-unit-{}", std::process::id()));
        write_tileset(&dir);
        let m = load(&dir, &LoadOptions::default()).unwrap();
        let g = m.georef.clone().unwrap();
        let crs = crate::geo::crs::Crs::parse(&g.srs).unwrap();
        assert!(g.srs.starts_with("ENU:47.0") || g.srs.starts_with("ENU:46.9999"), "{}", g.srs);
        assert_eq!((m.num_triangles(), m.stats.files, m.stats.lod_files_skipped), (4, 2, 1));
        // The tile's ENU is the map's: the two ground squares at x ∈ [0, 1] and [5, 6].
        assert_eq!(heights(&m), vec![0.0]);
        let (lo, hi) = m.bounds().unwrap();
        assert!((lo - Vector3::new(0.0, 0.0, 0.0)).amax() < 1e-6 && (hi - Vector3::new(6.0, 1.0, 0.0)).amax() < 1e-6, "{lo} {hi}");
        // And a map point is where the geodesy says: (1, 1, 0) ENU → ECEF → the tile frame.
        let geo = crs.to_geodetic(&Vector3::new(1.0, 1.0, 0.0)).unwrap();
        assert!((geo.lat_deg - 47.0).abs() < 1e-4 && (geo.lon_deg - 8.0).abs() < 1e-4, "{geo:?}");

        let one = load(&dir.join("tileset.json"), &LoadOptions { lod: LodSelection::UpToLevel(1), ..LoadOptions::default() }).unwrap();
        // Skipped: the b3dm and the external tileset (its contents are not opened).
        assert_eq!((one.num_triangles(), one.stats.lod_files_skipped, heights(&one)), (2, 2, vec![0.5]));
        let all = load(&dir, &LoadOptions { lod: LodSelection::AllFiles, ..LoadOptions::default() }).unwrap();
        assert_eq!((all.num_triangles(), heights(&all)), (6, vec![0.0, 0.5]));

        // A region about square a: tile b's sphere misses it, so its tileset is never opened
        // (made unreadable to prove it); by map x-y and by latitude / longitude alike.
        std::fs::write(dir.join("sub/tileset.json"), b"not json").unwrap();
        use crate::mesh::{Region, RegionCentre};
        let g = crs.to_geodetic(&Vector3::new(0.5, 0.5, 0.0)).unwrap();
        for centre in [RegionCentre::Map { x: 0.5, y: 0.5 }, RegionCentre::Geodetic { lat_deg: g.lat_deg, lon_deg: g.lon_deg }] {
            let o = LoadOptions { region: Some(Region { centre, radius_m: 2.0 }), ..LoadOptions::default() };
            let r = load(&dir, &o).unwrap();
            assert_eq!((r.num_triangles(), r.stats.region_files_skipped, r.stats.lod_files_skipped), (2, 1, 1), "{centre:?}");
            let (lo, hi) = r.bounds().unwrap();
            assert!(lo.amin() > -1e-6 && hi.x < 1.0 + 1e-6, "{lo} {hi}");
        }
        // Nothing of the tileset within the region.
        let far = LoadOptions { region: Some(Region { centre: RegionCentre::Map { x: 50.0, y: 50.0 }, radius_m: 2.0 }), ..LoadOptions::default() };
        assert!(matches!(load(&dir, &far), Err(Error::InvalidArgument(m)) if m.contains("region")));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn contentless_roots_extension_contents_and_projected_tilesets() {
        let dir = std::env::temp_dir().join(format!("renderloc-tileset-cc-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("t")).unwrap();
        // ContextCapture's layout: a root without content over external tilesets whose roots are
        // the coarse level (0.5 m up) refined by a finer one (at 0); 1.0's multiple contents; a
        // URI with a query string.
        std::fs::write(dir.join("t/coarse.glb"), square_glb(0.0, 0.5)).unwrap();
        std::fs::write(dir.join("t/fine.glb"), square_glb(0.0, 0.0)).unwrap();
        std::fs::write(dir.join("t/extra.glb"), square_glb(3.0, 0.0)).unwrap();
        let sub = json!({"asset": {"version": "1.0"}, "geometricError": 1, "root": {"geometricError": 1, "refine": "REPLACE",
            "content": {"uri": "coarse.glb?v=3"},
            "children": [{"geometricError": 0, "extensions": {"3DTILES_multiple_contents": {"contents": [{"uri": "fine.glb"}, {"uri": "extra.glb#x"}]}}}]}});
        std::fs::write(dir.join("t/t.json"), serde_json::to_vec(&sub).unwrap()).unwrap();
        // A projected (UTM-like) frame: northing 6 358 500 m puts the root ~6 378 km from the
        // origin, as far as the Earth's surface; no turn, no region, z an elevation: local.
        let mut tr = Matrix4::<f64>::identity();
        tr.fixed_view_mut::<3, 1>(0, 3).copy_from(&Vector3::new(500_000.0, 6_358_500.0, 0.0));
        let root = json!({"asset": {"version": "1.0"}, "extensionsRequired": ["3DTILES_multiple_contents"], "geometricError": 10, "root": {
            "transform": tr.as_slice(), "boundingVolume": {"sphere": [0, 0, 0, 100]}, "geometricError": 10, "refine": "REPLACE",
            "children": [{"geometricError": 1, "content": {"uri": "t/t.json"}}]}});
        std::fs::write(dir.join("tileset.json"), serde_json::to_vec(&root).unwrap()).unwrap();
        let fine = load(&dir, &LoadOptions::default()).unwrap();
        assert!(fine.georef.is_none(), "a projected tileset stays in its frame: {:?}", fine.georef);
        assert_eq!((fine.num_triangles(), heights(&fine)), (4, vec![0.0]));
        let (lo, _) = fine.bounds().unwrap();
        assert!((lo - Vector3::new(500_000.0, 6_358_500.0, 0.0)).amax() < 1e-6, "{lo}");
        // Level 1 is the root, which has no content: the cut passes to the coarse level below.
        let coarse = load(&dir, &LoadOptions { lod: LodSelection::UpToLevel(1), ..LoadOptions::default() }).unwrap();
        assert_eq!((coarse.num_triangles(), heights(&coarse)), (2, vec![0.5]));
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bad_tilesets_are_clear_errors() {
        let dir = std::env::temp_dir().join(format!("renderloc-tileset-bad-{}", std::process::id()));
        write_tileset(&dir);
        let ts = dir.join("tileset.json");
        let good = std::fs::read(&ts).unwrap();
        let o = LoadOptions::default();
        let mut v: Value = serde_json::from_slice(&good).unwrap();
        v["asset"]["version"] = json!("2.0");
        std::fs::write(&ts, serde_json::to_vec(&v).unwrap()).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Unsupported(m)) if m.contains("2.0")));
        std::fs::write(&ts, b"{\"root\": ").unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Parse { msg, .. }) if msg.contains("tileset JSON")));
        let mut v: Value = serde_json::from_slice(&good).unwrap();
        v["root"]["children"][0]["implicitTiling"] = json!({"subdivisionScheme": "QUADTREE", "subtreeLevels": 2, "availableLevels": 4, "subtrees": {"uri": "{level}/{x}/{y}.subtree"}});
        std::fs::write(&ts, serde_json::to_vec(&v).unwrap()).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Unsupported(m)) if m.contains("implicit tiling")));
        std::fs::write(&ts, &good).unwrap();
        // A truncated b3dm, point-cloud content, a missing content file, an external-tileset cycle.
        let b = std::fs::read(dir.join("a.b3dm")).unwrap();
        std::fs::write(dir.join("a.b3dm"), &b[..b.len() / 2]).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Parse { msg, .. }) if msg.contains("b3dm")), "{:?}", load(&dir, &o).err());
        // A point cloud is skipped (the other square loads); an unknown magic is refused by name.
        std::fs::write(dir.join("a.b3dm"), b"pnts\x01\0\0\0").unwrap();
        let m = load(&dir, &o).unwrap();
        assert_eq!((m.num_triangles(), m.stats.point_cloud_contents_skipped, m.stats.files), (2, 1, 1));
        std::fs::write(dir.join("a.b3dm"), b"vctr\x01\0\0\0").unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Unsupported(m)) if m.contains("a.b3dm") && m.contains("vctr")));
        std::fs::remove_file(dir.join("a.b3dm")).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Io { path, .. }) if path.contains("a.b3dm")));
        std::fs::write(dir.join("a.b3dm"), &b).unwrap();
        // An unknown required extension; the 1.0 implicit-tiling extension; a remote content.
        let mut v: Value = serde_json::from_slice(&good).unwrap();
        v["extensionsRequired"] = json!(["3DTILES_bounding_volume_S2"]);
        std::fs::write(&ts, serde_json::to_vec(&v).unwrap()).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Unsupported(m)) if m.contains("3DTILES_bounding_volume_S2")));
        let mut v: Value = serde_json::from_slice(&good).unwrap();
        v["root"]["children"][0]["extensions"] = json!({"3DTILES_implicit_tiling": {"subdivisionScheme": "QUADTREE"}});
        std::fs::write(&ts, serde_json::to_vec(&v).unwrap()).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Unsupported(m)) if m.contains("implicit tiling")));
        let mut v: Value = serde_json::from_slice(&good).unwrap();
        v["root"]["children"][0]["content"]["uri"] = json!("https://example.com/a.b3dm");
        std::fs::write(&ts, serde_json::to_vec(&v).unwrap()).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Unsupported(m)) if m.contains("https")));
        std::fs::write(&ts, &good).unwrap();
        // Twenty tilesets each naming the next twice (2²⁰ tileset opens if walked): the open cap.
        for k in 0..20 {
            let next = json!({"uri": format!("d{}.json", k + 1)});
            let t = json!({"asset": {"version": "1.0"}, "root": {"geometricError": 0, "refine": "ADD", "children": [{"geometricError": 0, "content": next}, {"geometricError": 0, "content": next}]}});
            std::fs::write(dir.join(format!("d{k}.json")), serde_json::to_vec(&t).unwrap()).unwrap();
        }
        std::fs::write(dir.join("d20.json"), serde_json::to_vec(&json!({"asset": {"version": "1.0"}, "root": {"geometricError": 0, "content": {"uri": "root.glb"}}})).unwrap()).unwrap();
        let t = std::time::Instant::now();
        assert!(matches!(load(&dir.join("d0.json"), &o), Err(Error::ResourceLimit(m)) if m.contains("tileset files")));
        assert!(t.elapsed().as_secs_f64() < 20.0, "{:?}", t.elapsed());
        let cyc = json!({"asset": {"version": "1.0"}, "root": {"geometricError": 0, "refine": "ADD", "content": {"uri": "tileset.json"}}});
        std::fs::write(dir.join("sub/tileset.json"), serde_json::to_vec(&cyc).unwrap()).unwrap();
        assert!(matches!(load(&dir, &o), Err(Error::Parse { msg, .. }) if msg.contains("nested")));
        std::fs::remove_dir_all(&dir).ok();
    }
}
