//! Wavefront MTL: the part a flat-colour / texture renderer needs (`newmtl`, `Kd`, `map_Kd`).

use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// One `newmtl` block.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct MtlEntry {
    pub name: String,
    pub diffuse: [u8; 3],
    /// `map_Kd` resolved relative to the MTL's directory.
    pub map_kd: Option<PathBuf>,
}

/// Parses an MTL file; `Parse` errors carry the line.
pub(crate) fn parse_mtl(path: &Path) -> Result<Vec<MtlEntry>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let text = String::from_utf8_lossy(&bytes);
    let dir = path.parent().unwrap_or(Path::new(""));
    let mut out: Vec<MtlEntry> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        let Some((key, rest)) = split_key(line) else {
            continue;
        };
        let cur = out.last_mut();
        match key {
            "newmtl" => {
                if rest.is_empty() {
                    return Err(Error::parse(path, line_no, "newmtl without a name"));
                }
                out.push(MtlEntry {
                    name: rest.to_string(),
                    diffuse: [255; 3],
                    map_kd: None,
                });
            }
            "Kd" => {
                let cur = cur.ok_or_else(|| Error::parse(path, line_no, "Kd before newmtl"))?;
                let v: Vec<f64> = rest
                    .split_whitespace()
                    .map(|s| s.parse::<f64>())
                    .collect::<std::result::Result<_, _>>()
                    .map_err(|_| {
                        Error::parse(path, line_no, format!("Kd {rest:?}: not numbers"))
                    })?;
                if v.is_empty() || v.len() > 3 || v.iter().any(|x| !x.is_finite()) {
                    return Err(Error::parse(
                        path,
                        line_no,
                        format!("Kd {rest:?}: expected 1 or 3 finite numbers"),
                    ));
                }
                let g = |k: usize| (v[k.min(v.len() - 1)].clamp(0.0, 1.0) * 255.0).round() as u8;
                cur.diffuse = [g(0), g(1), g(2)];
            }
            "map_Kd" => {
                let cur = cur.ok_or_else(|| Error::parse(path, line_no, "map_Kd before newmtl"))?;
                let file = strip_map_options(rest);
                if file.is_empty() {
                    return Err(Error::parse(path, line_no, "map_Kd without a file name"));
                }
                // Exports from Windows tools use backslashes.
                cur.map_kd = Some(dir.join(file.replace('\\', "/")));
            }
            _ => {}
        }
    }
    Ok(out)
}

fn split_key(line: &str) -> Option<(&str, &str)> {
    if line.is_empty() {
        return None;
    }
    match line.find(char::is_whitespace) {
        Some(i) => Some((&line[..i], line[i..].trim())),
        None => Some((line, "")),
    }
}

/// Drops `map_*` options (`-s u v w`, `-o …`, `-bm x`, `-clamp on`, …); the rest is the file
/// name (which may contain spaces).
fn strip_map_options(rest: &str) -> String {
    let toks: Vec<&str> = rest.split_whitespace().collect();
    let mut i = 0;
    while i < toks.len() && toks[i].starts_with('-') && toks[i].len() > 1 {
        let nargs = match toks[i] {
            "-s" | "-o" | "-t" => {
                // Up to three numbers.
                let mut n = 0;
                while n < 3 && i + 1 + n < toks.len() && toks[i + 1 + n].parse::<f64>().is_ok() {
                    n += 1;
                }
                n
            }
            "-mm" => 2,
            _ => 1,
        };
        i += 1 + nargs;
    }
    toks.get(i..).map(|t| t.join(" ")).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_and_kd() {
        assert_eq!(
            strip_map_options("-s 1 1 1 -o 0 0 -clamp on tex a.jpg"),
            "tex a.jpg"
        );
        assert_eq!(strip_map_options("Tile_0.jpg"), "Tile_0.jpg");
        let d = std::env::temp_dir().join(format!("renderloc-mtl-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("a.mtl");
        std::fs::write(
            &p,
            "# c\nnewmtl m0\nKd 1 0.5 0\nmap_Kd sub\\t.png\nnewmtl m1\nKd 0.2\n",
        )
        .unwrap();
        let m = parse_mtl(&p).unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].diffuse, [255, 128, 0]);
        assert_eq!(m[0].map_kd.as_deref(), Some(d.join("sub/t.png").as_path()));
        assert_eq!(m[1].diffuse, [51, 51, 51]);
        std::fs::write(&p, "newmtl m0\nKd 1 x 0\n").unwrap();
        assert!(matches!(parse_mtl(&p), Err(Error::Parse { line: 2, .. })));
        std::fs::write(&p, "Kd 1 1 1\n").unwrap();
        assert!(matches!(parse_mtl(&p), Err(Error::Parse { line: 1, .. })));
        let _ = std::fs::remove_dir_all(&d);
    }
}
