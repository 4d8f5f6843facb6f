//! Tiled exports: a directory whose mesh files (recursively) form one map, such as
//! ContextCapture's `Data/Tile_*/Tile_*.obj`.
//!
//! # Level-of-detail exports
//! A ContextCapture production with level of detail writes, per tile, the nodes of a tree as
//! `Tile_+000_+000_L<level>_<key>.obj`: one more key character per level, a child's key starting
//! with its parent's (`_L16_0` → `_L17_00` … `_L17_03`), and sometimes a root `Tile_+000_+000.obj`.
//! Loading every file would stack each coarse level over the fine surface (decimetres above or
//! below it: renders and depths of the wrong surface, and a third more triangles). So, by
//! default ([`LodSelection::Finest`]), only the tree's leaves load: the nodes no other node
//! refines, i.e. the full-resolution surface once, also where branches end at different levels.
//! A tile whose names do not form such a tree (level minus key length not constant) loads every
//! file, as does a folder without such names.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// Which nodes of a level-of-detail tile export to load (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LodSelection {
    /// The finest node of every branch: the full-resolution surface once.
    #[default]
    Finest,
    /// The finest nodes at or coarser than this level (fewer triangles for a small machine);
    /// where a tile has no node that coarse, its coarsest level. In a 3D Tiles tileset the
    /// level is the tree depth (root 1; an external tileset's root is the tile naming it), and a
    /// tile at the level without content of its own passes the cut to its children.
    UpToLevel(u32),
    /// Every mesh file found, level-of-detail or not.
    AllFiles,
}

impl std::str::FromStr for LodSelection {
    type Err = Error;

    /// `finest`, `all`, or a level number (`18`: the finest nodes at or coarser than level 18).
    fn from_str(s: &str) -> Result<Self> {
        match s.trim() {
            "finest" => Ok(LodSelection::Finest),
            "all" => Ok(LodSelection::AllFiles),
            t => match t.parse::<u32>() {
                Ok(l) if l > 0 => Ok(LodSelection::UpToLevel(l)),
                _ => Err(Error::invalid(format!("level of detail {s:?}: want finest, all or a level > 0"))),
            },
        }
    }
}

/// The mesh files of a tiled folder and what the level-of-detail selection left out.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct TileList {
    /// The files to load, sorted by path.
    pub files: Vec<PathBuf>,
    /// Files of a level-of-detail tree not loaded: coarser levels of a refined node (or, with
    /// [`LodSelection::UpToLevel`], finer levels than asked).
    pub lod_files_skipped: usize,
}

/// All `*.obj` files under `dir` (recursively, sorted by path), or, when there is none, all
/// `*.ply` files, or else all `*.glb` / `*.gltf` files, reduced to one level of detail by `lod`.
/// `Parse` error when the directory holds none.
pub fn find_tiles(dir: &Path, lod: LodSelection) -> Result<TileList> {
    // By format, in order of preference: a folder holding an OBJ export beside its PLY or glTF
    // copies loads one of them, not the surface twice.
    let mut found: [Vec<PathBuf>; 3] = Default::default();
    walk(dir, &mut found, 0)?;
    let Some(mut files) = found.into_iter().find(|f| !f.is_empty()) else {
        return Err(Error::parse(dir, 0, "directory holds no .obj, .ply, .glb or .gltf mesh"));
    };
    files.sort();
    let all = files.len();
    let files = select_lod(files, lod);
    Ok(TileList { lod_files_skipped: all - files.len(), files })
}

/// `(tile, level, key)` of a level-of-detail node name `<tile>_L<level>_<key>`.
fn lod_name(stem: &str) -> Option<(&str, u32, &str)> {
    let (head, key) = stem.rsplit_once('_')?;
    let (tile, level) = head.rsplit_once("_L")?;
    let level_ok = (1..=3).contains(&level.len()) && level.bytes().all(|b| b.is_ascii_digit());
    let key_ok = !key.is_empty() && key.bytes().all(|b| b.is_ascii_alphanumeric());
    if tile.is_empty() || !level_ok || !key_ok {
        return None;
    }
    Some((tile, level.parse().ok()?, key))
}

/// One tile's level-of-detail nodes and its root file, if any.
#[derive(Default)]
struct LodTile {
    nodes: Vec<(u32, String, PathBuf)>,
    root: Option<PathBuf>,
}

/// The files `lod` keeps of `files` (sorted), in the same order.
fn select_lod(files: Vec<PathBuf>, lod: LodSelection) -> Vec<PathBuf> {
    if lod == LodSelection::AllFiles {
        return files;
    }
    let stem = |p: &Path| p.file_stem().and_then(|s| s.to_str()).map(str::to_owned);
    let dir = |p: &Path| p.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut tiles: BTreeMap<(PathBuf, String), LodTile> = BTreeMap::new();
    for f in &files {
        if let Some((tile, level, key)) = stem(f).as_deref().and_then(lod_name) {
            let t = tiles.entry((dir(f), tile.to_owned())).or_default();
            t.nodes.push((level, key.to_owned(), f.clone()));
        }
    }
    for f in &files {
        if let Some(t) = stem(f).and_then(|s| tiles.get_mut(&(dir(f), s))) {
            t.root = Some(f.clone());
        }
    }
    let mut dropped: HashSet<PathBuf> = HashSet::new();
    for t in tiles.values() {
        dropped.extend(lod_dropped(t, lod));
    }
    files.into_iter().filter(|f| !dropped.contains(f)).collect()
}

/// The files of one tile that `lod` leaves out: none when its names do not form a tree.
fn lod_dropped(t: &LodTile, lod: LodSelection) -> Vec<PathBuf> {
    let depth = |(level, key, _): &(u32, String, PathBuf)| i64::from(*level) - key.len() as i64;
    let Some(first) = t.nodes.first().map(depth) else { return Vec::new() };
    if t.nodes.iter().any(|n| depth(n) != first) {
        return Vec::new();
    }
    let cap = match lod {
        LodSelection::UpToLevel(l) => l.max(t.nodes.iter().map(|n| n.0).min().unwrap_or(l)),
        _ => u32::MAX,
    };
    // Every proper prefix of a kept candidate's key is a node it refines.
    let refined: HashSet<&str> = t
        .nodes
        .iter()
        .filter(|n| n.0 <= cap)
        .flat_map(|(_, key, _)| (1..key.len()).map(move |i| &key[..i]))
        .collect();
    let mut out: Vec<PathBuf> = t
        .nodes
        .iter()
        .filter(|(level, key, _)| *level > cap || refined.contains(key.as_str()))
        .map(|n| n.2.clone())
        .collect();
    out.extend(t.root.clone());
    out
}

fn walk(dir: &Path, found: &mut [Vec<PathBuf>; 3], depth: usize) -> Result<()> {
    // Deep enough for any export layout; bounds symlink loops.
    if depth > 16 {
        return Ok(());
    }
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let p = entry.path();
        if p.is_dir() {
            walk(&p, found, depth + 1)?;
            continue;
        }
        match p
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("obj") => found[0].push(p),
            Some("ply") => found[1].push(p),
            Some("glb" | "gltf") => found[2].push(p),
            _ => {}
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paths(names: &[&str]) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = names.iter().map(PathBuf::from).collect();
        v.sort();
        v
    }

    /// A tile whose L16 node 00 is refined at L17, the other L16 nodes not, with a root file; and
    /// a tile without levels.
    fn tree() -> Vec<PathBuf> {
        paths(&[
            "D/Tile_A/Tile_A.obj",
            "D/Tile_A/Tile_A_L15_0.obj",
            "D/Tile_A/Tile_A_L16_00.obj",
            "D/Tile_A/Tile_A_L16_01.obj",
            "D/Tile_A/Tile_A_L16_02.obj",
            "D/Tile_A/Tile_A_L16_03.obj",
            "D/Tile_A/Tile_A_L17_000.obj",
            "D/Tile_A/Tile_A_L17_003.obj",
            "D/Tile_B/Tile_B.obj",
        ])
    }

    /// `tree()` without the files of tile A named in `left_out`.
    fn tree_without(left_out: &[&str]) -> Vec<PathBuf> {
        let out: Vec<PathBuf> = left_out.iter().map(|n| Path::new("D/Tile_A").join(n)).collect();
        tree().into_iter().filter(|f| !out.contains(f)).collect()
    }

    #[test]
    fn the_finest_node_of_each_branch_loads() {
        let kept = select_lod(tree(), LodSelection::Finest);
        assert_eq!(kept, tree_without(&["Tile_A.obj", "Tile_A_L15_0.obj", "Tile_A_L16_00.obj"]));
    }

    #[test]
    fn a_level_cap_keeps_the_finest_nodes_at_or_above_it() {
        let kept = select_lod(tree(), LodSelection::UpToLevel(16));
        assert_eq!(kept, tree_without(&["Tile_A.obj", "Tile_A_L15_0.obj", "Tile_A_L17_000.obj", "Tile_A_L17_003.obj"]));
        // Coarser than every node: the coarsest level there is.
        let kept = select_lod(tree(), LodSelection::UpToLevel(3));
        assert_eq!(kept, paths(&["D/Tile_A/Tile_A_L15_0.obj", "D/Tile_B/Tile_B.obj"]));
        assert_eq!(select_lod(tree(), LodSelection::AllFiles), tree());
    }

    #[test]
    fn names_that_do_not_form_a_tree_load_whole() {
        // Level minus key length not constant: not a LOD export, every file loads.
        let v = paths(&["x/scan_L1_a.obj", "x/scan_L2_b.obj", "x/scan.obj"]);
        assert_eq!(select_lod(v.clone(), LodSelection::Finest), v);
        // Plain tiles and look-alikes that are not node names.
        let v = paths(&["t/Tile_+000_+000.obj", "t/a_L_0.obj", "t/b_Lx_0.obj", "t/c_L1_.obj", "t/_L1_0.obj", "t/d_L1234_0.obj"]);
        assert_eq!(select_lod(v.clone(), LodSelection::Finest), v);
        // The same tile name in two folders: two trees.
        let v = paths(&["a/T_L1_0.obj", "a/T_L2_00.obj", "b/T_L1_0.obj"]);
        assert_eq!(select_lod(v, LodSelection::Finest), paths(&["a/T_L2_00.obj", "b/T_L1_0.obj"]));
    }

    #[test]
    fn lod_selection_parses_from_text() {
        assert_eq!("finest".parse::<LodSelection>().unwrap(), LodSelection::Finest);
        assert_eq!("all".parse::<LodSelection>().unwrap(), LodSelection::AllFiles);
        assert_eq!(" 18 ".parse::<LodSelection>().unwrap(), LodSelection::UpToLevel(18));
        for bad in ["0", "-1", "coarse", "", "1.5"] {
            assert!(bad.parse::<LodSelection>().is_err(), "{bad:?}");
        }
    }
}
