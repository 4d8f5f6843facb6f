//! Loading part of a map: a disc around a point, for a city model too large to hold whole on
//! a small machine when the queries come from one neighbourhood (a drone's mission area, a
//! phone's GPS fix with its error).
//!
//! A 3D Tiles tileset skips every tile whose bounding volume lies outside the disc before its
//! content is read; any map then keeps the triangles whose x-y bounding box meets the disc, and
//! decodes only the textures those triangles use (a tile folder's other atlases are never
//! decoded). The crop is horizontal: everything above and below the disc stays.

use nalgebra::Vector3;

use super::{Georef, Mesh};
use crate::{Error, Result};

/// A disc of the map to load (see the module comment).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Region {
    pub centre: RegionCentre,
    /// Radius in metres (> 0).
    pub radius_m: f64,
}

/// Where a [`Region`] is centred.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RegionCentre {
    /// Map (CRS) x-y, as priors and poses are given.
    Map { x: f64, y: f64 },
    /// WGS84 latitude and longitude, converted through the map's georeference (a map without one
    /// is an error: its frame has no place on the Earth).
    Geodetic { lat_deg: f64, lon_deg: f64 },
}

impl Region {
    pub fn validate(&self) -> Result<()> {
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err(Error::invalid(format!("region radius {} m: must be finite and > 0", self.radius_m)));
        }
        match self.centre {
            RegionCentre::Map { x, y } => crate::error::ensure_finite("region centre", &[x, y]),
            RegionCentre::Geodetic { lat_deg, lon_deg } => crate::geo::ecef::Geodetic::new(lat_deg, lon_deg, 0.0).map(|_| ()),
        }
    }

    /// The disc in map x-y.
    pub(crate) fn resolve(&self, georef: Option<&Georef>) -> Result<Disc> {
        self.validate()?;
        let centre = match self.centre {
            RegionCentre::Map { x, y } => [x, y],
            RegionCentre::Geodetic { lat_deg, lon_deg } => {
                let g = georef.ok_or_else(|| {
                    Error::invalid("a region by latitude/longitude needs a georeferenced map (metadata.xml or an Earth-centred tileset)")
                })?;
                let crs = crate::geo::crs::Crs::parse(&g.srs)?;
                let p = crs.from_geodetic(&crate::geo::ecef::Geodetic::new(lat_deg, lon_deg, 0.0)?)?;
                [p.x, p.y]
            }
        };
        Ok(Disc { centre, radius_m: self.radius_m })
    }
}

/// A resolved [`Region`]: centre in map x-y, radius.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Disc {
    pub centre: [f64; 2],
    pub radius_m: f64,
}

impl Disc {
    /// Whether a sphere (map frame) can reach into the disc's cylinder.
    pub fn reaches_sphere(&self, c: &Vector3<f64>, r: f64) -> bool {
        let d = ((c.x - self.centre[0]).powi(2) + (c.y - self.centre[1]).powi(2)).sqrt();
        d <= self.radius_m + r
    }

    /// Whether an x-y box meets the disc.
    pub fn meets_box(&self, lo: [f64; 2], hi: [f64; 2]) -> bool {
        let dx = (lo[0] - self.centre[0]).max(self.centre[0] - hi[0]).max(0.0);
        let dy = (lo[1] - self.centre[1]).max(self.centre[1] - hi[1]).max(0.0);
        dx * dx + dy * dy <= self.radius_m * self.radius_m
    }
}

/// Keeps the triangles of `m` whose x-y box meets `disc` (world = `origin` + position), drops the
/// vertices and texture coordinates no kept triangle uses; returns the triangles dropped.
pub(crate) fn crop(m: &mut Mesh, origin: &Vector3<f64>, disc: &Disc) -> usize {
    let n = m.triangles.len();
    let has_uv = m.tri_texcoords.len() == n && n > 0;
    let has_mat = m.tri_material.len() == n && n > 0;
    let xy = |i: u32| {
        let p = m.positions[i as usize];
        [origin.x + p[0] as f64, origin.y + p[1] as f64]
    };
    let keep: Vec<bool> = m
        .triangles
        .iter()
        .map(|t| {
            let (a, b, c) = (xy(t[0]), xy(t[1]), xy(t[2]));
            let lo = [a[0].min(b[0]).min(c[0]), a[1].min(b[1]).min(c[1])];
            let hi = [a[0].max(b[0]).max(c[0]), a[1].max(b[1]).max(c[1])];
            disc.meets_box(lo, hi)
        })
        .collect();
    let kept = keep.iter().filter(|&&k| k).count();
    if kept == n {
        return 0;
    }
    // New indices of the vertices and texcoords that stay (u32::MAX: dropped).
    let mut vmap = vec![u32::MAX; m.positions.len()];
    let mut tmap = vec![u32::MAX; if has_uv { m.texcoords.len() } else { 0 }];
    let (mut nv, mut nt) = (0u32, 0u32);
    let mut k = 0;
    for i in 0..n {
        if !keep[i] {
            continue;
        }
        m.triangles[k] = renumber(m.triangles[i], &mut vmap, &mut nv);
        if has_uv {
            m.tri_texcoords[k] = renumber(m.tri_texcoords[i], &mut tmap, &mut nt);
        }
        if has_mat {
            m.tri_material[k] = m.tri_material[i];
        }
        k += 1;
    }
    m.triangles.truncate(k);
    if has_uv {
        m.tri_texcoords.truncate(k);
        m.texcoords = compact(&m.texcoords, &tmap, nt as usize);
    } else {
        m.tri_texcoords.clear();
    }
    if has_mat {
        m.tri_material.truncate(k);
    }
    m.positions = compact(&m.positions, &vmap, nv as usize);
    if !m.colors.is_empty() {
        m.colors = compact(&m.colors, &vmap, nv as usize);
    }
    n - kept
}

/// `t`'s indices in the new numbering `map` (old → new), numbering unseen ones from `*next` on.
fn renumber(mut t: [u32; 3], map: &mut [u32], next: &mut u32) -> [u32; 3] {
    for v in &mut t {
        if map[*v as usize] == u32::MAX {
            map[*v as usize] = *next;
            *next += 1;
        }
        *v = map[*v as usize];
    }
    t
}

/// `v` reordered by `map` (old index → new, `u32::MAX` dropped) into `len` entries.
fn compact<T: Copy + Default>(v: &[T], map: &[u32], len: usize) -> Vec<T> {
    let mut out = vec![T::default(); len];
    for (x, &j) in v.iter().zip(map) {
        if j != u32::MAX {
            out[j as usize] = *x;
        }
    }
    out
}
