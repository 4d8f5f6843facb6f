//! The Render2Loc / hloc dataset layout: a map (mesh file or tile folder, optional
//! `metadata.xml`), a query image folder, an intrinsics list, a priors file and optionally GT
//! poses — all keyed by the query name (the image path relative to the query folder).

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::files::{read_intrinsics, read_poses};
use crate::pose::Pose;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One query: its name, image path, camera and prior.
#[derive(Clone, Debug)]
pub struct QueryItem {
    pub name: String,
    pub image_path: PathBuf,
    pub camera: Camera,
    pub prior: Pose,
}

/// A dataset's queries (in the order of the intrinsics list) and optional ground truth.
#[derive(Clone, Debug, Default)]
pub struct Dataset {
    pub queries: Vec<QueryItem>,
    pub gt: Vec<(String, Pose)>,
    /// Names in the intrinsics list with no prior (reported, not localized).
    pub without_prior: Vec<String>,
}

impl Dataset {
    /// Reads the lists. Images are not opened here (a missing image fails only its query).
    pub fn load(queries_dir: &Path, intrinsics: &Path, priors: &Path, gt: Option<&Path>) -> Result<Dataset> {
        Dataset::with_priors(queries_dir, intrinsics, read_poses(priors)?, &priors.display().to_string(), gt)
    }

    /// As [`Dataset::load`] with the priors already made (e.g. from sensor readings, see
    /// `crate::localize::prior_from_sensors`); `source` names them in errors.
    pub fn with_priors(queries_dir: &Path, intrinsics: &Path, priors: Vec<(String, Pose)>, source: &str, gt: Option<&Path>) -> Result<Dataset> {
        if !queries_dir.is_dir() {
            return Err(Error::io(queries_dir, std::io::Error::new(std::io::ErrorKind::NotFound, "query folder not found")));
        }
        let cams = read_intrinsics(intrinsics)?;
        let prior_of: HashMap<String, Pose> = priors.into_iter().collect();
        let mut ds = Dataset::default();
        for (name, camera) in cams {
            match prior_of.get(&name) {
                Some(p) => ds.queries.push(QueryItem { image_path: queries_dir.join(&name), name, camera, prior: *p }),
                None => ds.without_prior.push(name),
            }
        }
        if ds.queries.is_empty() {
            return Err(Error::invalid(format!(
                "no query of {} has a prior in {source}",
                intrinsics.display()
            )));
        }
        if let Some(g) = gt {
            ds.gt = read_poses(g)?;
        }
        Ok(ds)
    }
}

/// Loads an image file as RGB8 (`width`, `height`, bytes); the decoder is
/// [`crate::features::image::load_rgb`].
pub fn load_rgb8(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let img = crate::features::image::load_rgb(path)?;
    Ok((img.width, img.height, img.data))
}
