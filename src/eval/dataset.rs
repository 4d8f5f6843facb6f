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
        check_query_dir(queries_dir)?;
        let cams = read_intrinsics(intrinsics)?;
        let priors_list = read_poses(priors)?;
        let gt = gt.map(read_poses).transpose()?.unwrap_or_default();
        let names = (intrinsics.display().to_string(), priors.display().to_string());
        Dataset::from_lists(queries_dir, cams, priors_list, gt, (&names.0, &names.1))
    }

    /// The dataset of lists already read (priors made from sensor readings, say; see
    /// `crate::localize::prior_from_sensors`): the queries of `cameras` that have a prior, in
    /// their order. `names` (the intrinsics' and the priors' sources) name them in errors.
    pub fn from_lists(
        queries_dir: &Path,
        cameras: Vec<(String, Camera)>,
        priors: Vec<(String, Pose)>,
        gt: Vec<(String, Pose)>,
        names: (&str, &str),
    ) -> Result<Dataset> {
        check_query_dir(queries_dir)?;
        let prior_of: HashMap<String, Pose> = priors.into_iter().collect();
        let mut ds = Dataset { gt, ..Dataset::default() };
        for (name, camera) in cameras {
            match prior_of.get(&name) {
                Some(p) => ds.queries.push(QueryItem { image_path: queries_dir.join(&name), name, camera, prior: *p }),
                None => ds.without_prior.push(name),
            }
        }
        if ds.queries.is_empty() {
            return Err(Error::invalid(format!("no query of {} has a prior in {}", names.0, names.1)));
        }
        Ok(ds)
    }
}

/// The query folder exists (checked before any list is read).
pub fn check_query_dir(queries_dir: &Path) -> Result<()> {
    if queries_dir.is_dir() {
        Ok(())
    } else {
        Err(Error::io(queries_dir, std::io::Error::new(std::io::ErrorKind::NotFound, "query folder not found")))
    }
}

/// Loads an image file as RGB8 (`width`, `height`, bytes); the decoder is
/// [`crate::features::image::load_rgb`].
pub fn load_rgb8(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let img = crate::features::image::load_rgb(path)?;
    Ok((img.width, img.height, img.data))
}
