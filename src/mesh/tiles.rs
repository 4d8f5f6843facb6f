//! Tiled exports: a directory whose mesh files (recursively) form one map, such as
//! ContextCapture's `Data/Tile_*/Tile_*.obj`.

use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// All `*.obj` files under `dir` (recursively, sorted by path), or, when there is none, all
/// `*.ply` files. `Parse` error when the directory holds neither.
pub fn find_tiles(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut obj = Vec::new();
    let mut ply = Vec::new();
    walk(dir, &mut obj, &mut ply, 0)?;
    let mut files = if obj.is_empty() { ply } else { obj };
    if files.is_empty() {
        return Err(Error::parse(dir, 0, "directory holds no .obj or .ply mesh"));
    }
    files.sort();
    Ok(files)
}

fn walk(dir: &Path, obj: &mut Vec<PathBuf>, ply: &mut Vec<PathBuf>, depth: usize) -> Result<()> {
    // Deep enough for any export layout; bounds symlink loops.
    if depth > 16 {
        return Ok(());
    }
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let p = entry.path();
        if p.is_dir() {
            walk(&p, obj, ply, depth + 1)?;
            continue;
        }
        match p
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref()
        {
            Some("obj") => obj.push(p),
            Some("ply") => ply.push(p),
            _ => {}
        }
    }
    Ok(())
}
