//! Model manifests: `<model>.onnx.manifest` beside a LightGlue-ONNX model, `key = value` lines
//! (`#` starts a comment) that rename the model's tensors. Parsed without tract so that the
//! parser can be fuzzed and used on its own.

use crate::{Error, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Longest manifest accepted: a manifest names a handful of tensors.
const MAX_MANIFEST_BYTES: usize = 64 << 10;

/// Parses manifest text; `origin` names it in errors (with the line number). A key given twice
/// or an empty key or value is an error.
pub fn parse_manifest(text: &str, origin: &str) -> Result<HashMap<String, String>> {
    if text.len() > MAX_MANIFEST_BYTES {
        return Err(Error::parse(origin, 0, format!("manifest larger than {MAX_MANIFEST_BYTES} bytes")));
    }
    let mut m = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (k, v) = line.split_once('=').ok_or_else(|| Error::parse(origin, i + 1, "expected `key = value`"))?;
        let (k, v) = (k.trim(), v.trim());
        if k.is_empty() || v.is_empty() {
            return Err(Error::parse(origin, i + 1, "empty key or value"));
        }
        if m.insert(k.to_string(), v.to_string()).is_some() {
            return Err(Error::parse(origin, i + 1, format!("key {k:?} given twice")));
        }
    }
    Ok(m)
}

/// The manifest of `model` (`<model>.manifest`), empty when there is none.
pub fn read_manifest(model: &Path) -> Result<HashMap<String, String>> {
    let mut p = model.as_os_str().to_owned();
    p.push(".manifest");
    let p = PathBuf::from(p);
    if !p.is_file() {
        return Ok(HashMap::new());
    }
    let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
    parse_manifest(&text, &p.display().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifest_lines_parse_and_errors_name_the_line() {
        let m = parse_manifest("# renames\nimage = img\n\nkeypoints=kp # trailing\n", "m").unwrap();
        assert_eq!(m["image"], "img");
        assert_eq!(m["keypoints"], "kp");
        let e = parse_manifest("image = a\nbogus\n", "f.manifest").unwrap_err().to_string();
        assert!(e.contains("f.manifest:2"), "{e}");
        assert!(parse_manifest("a = 1\na = 2\n", "m").is_err());
        assert!(parse_manifest(" = x\n", "m").is_err());
        assert!(parse_manifest(&"x".repeat(MAX_MANIFEST_BYTES + 1), "m").is_err());
    }
}
