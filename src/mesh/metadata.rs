//! ContextCapture-style `metadata.xml`: the CRS of a map and the origin its file coordinates
//! are relative to.
//!
//! ```xml
//! <ModelMetadata version="1">
//!   <SRS>EPSG:32650</SRS>
//!   <SRSOrigin>500000,3400000,50</SRSOrigin>
//! </ModelMetadata>
//! ```
//! CRS coordinates = file coordinates + `SRSOrigin`. A missing `SRSOrigin` means (0, 0, 0); a
//! missing or empty `SRS` gives an empty `srs` string (a local frame).

use std::path::Path;

use super::Georef;
use crate::{Error, Result};

/// Parses a `metadata.xml` file. `Parse` errors name the file (and the line for XML errors).
pub fn read_metadata_xml(path: &Path) -> Result<Georef> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_metadata_xml(&text, path)
}

/// Parses the text of a `metadata.xml`; `path` is only used in error messages.
pub fn parse_metadata_xml(text: &str, path: &Path) -> Result<Georef> {
    let doc = roxmltree::Document::parse(text)
        .map_err(|e| Error::parse(path, e.pos().row as usize, format!("metadata.xml: {e}")))?;
    let root = doc.root_element();
    if root.tag_name().name() != "ModelMetadata" {
        return Err(Error::parse(
            path,
            line_of(&doc, root.range().start),
            format!(
                "root element is <{}>, expected <ModelMetadata>",
                root.tag_name().name()
            ),
        ));
    }
    let mut g = Georef::default();
    for child in root.children().filter(|n| n.is_element()) {
        match child.tag_name().name() {
            "SRS" => g.srs = child.text().unwrap_or("").trim().to_string(),
            "SRSOrigin" => {
                let line = line_of(&doc, child.range().start);
                let t = child.text().unwrap_or("").trim();
                // ContextCapture writes "x,y,z"; accept whitespace separation too.
                let vals: Vec<&str> = t
                    .split(|c: char| c == ',' || c.is_whitespace())
                    .filter(|s| !s.is_empty())
                    .collect();
                if vals.len() != 3 {
                    return Err(Error::parse(
                        path,
                        line,
                        format!("SRSOrigin {t:?}: expected three numbers"),
                    ));
                }
                for (k, v) in vals.iter().enumerate() {
                    let x: f64 = v.parse().map_err(|_| {
                        Error::parse(
                            path,
                            line,
                            format!("SRSOrigin {t:?}: {v:?} is not a number"),
                        )
                    })?;
                    if !x.is_finite() {
                        return Err(Error::parse(
                            path,
                            line,
                            format!("SRSOrigin {t:?} is not finite"),
                        ));
                    }
                    g.srs_origin[k] = x;
                }
            }
            _ => {}
        }
    }
    Ok(g)
}

fn line_of(doc: &roxmltree::Document, byte: usize) -> usize {
    doc.text_pos_at(byte).row as usize
}

/// Writes a ContextCapture-style `metadata.xml` for `georef`.
pub fn write_metadata_xml(path: &Path, georef: &Georef) -> Result<()> {
    crate::error::ensure_finite("SRSOrigin", &georef.srs_origin)?;
    let o = georef.srs_origin;
    let text = format!(
        "<?xml version=\"1.0\" encoding=\"utf-8\"?>\n<ModelMetadata version=\"1\">\n\t<SRS>{}</SRS>\n\t<SRSOrigin>{},{},{}</SRSOrigin>\n\t<Texture>\n\t\t<ColorSource>Visible</ColorSource>\n\t</Texture>\n</ModelMetadata>\n",
        xml_escape(&georef.srs),
        o[0],
        o[1],
        o[2]
    );
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let d = std::env::temp_dir().join(format!("renderloc-meta-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("metadata.xml");
        let g = Georef {
            srs: "EPSG:32650".into(),
            srs_origin: [500000.0, 3400000.0, 50.25],
        };
        write_metadata_xml(&p, &g).unwrap();
        assert_eq!(read_metadata_xml(&p).unwrap(), g);
        let g2 = parse_metadata_xml(
            "<ModelMetadata version=\"1\"><SRS>ENU:30.1,120.2</SRS><SRSOrigin>1 2 3</SRSOrigin></ModelMetadata>",
            &p,
        )
        .unwrap();
        assert_eq!(g2.srs_origin, [1.0, 2.0, 3.0]);
        assert_eq!(g2.srs, "ENU:30.1,120.2");
        let bad = parse_metadata_xml(
            "<ModelMetadata>\n<SRSOrigin>1,2</SRSOrigin></ModelMetadata>",
            &p,
        );
        assert!(matches!(bad, Err(Error::Parse { line: 2, .. })), "{bad:?}");
        assert!(matches!(
            parse_metadata_xml("<Other/>", &p),
            Err(Error::Parse { .. })
        ));
        assert!(matches!(
            parse_metadata_xml("<ModelMetadata>", &p),
            Err(Error::Parse { .. })
        ));
        let _ = std::fs::remove_dir_all(&d);
    }
}
