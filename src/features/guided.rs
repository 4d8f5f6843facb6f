//! Guided mutual nearest neighbours: descriptor matching restricted to a pixel radius, for two
//! images that are already nearly aligned (the query and a render at the current pose estimate).
//!
//! Once the localizer has a pose within a few centimetres, a render at that pose overlays the
//! query to a few pixels. Searching each keypoint's match only among the other image's keypoints
//! within `radius_px` removes almost every distractor a global nearest-neighbour search has to
//! beat, so a far lower similarity suffices (domain gaps such as night photos against day
//! textures) at a fraction of a learned matcher's cost.

use super::{check_pair, Features, Match};
use crate::{Error, Result};

/// Options of [`guided_mutual_nearest`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GuidedOptions {
    /// Search radius between keypoint positions, pixels (both images in the same pixel frame).
    pub radius_px: f32,
    /// Minimum cosine similarity of a kept pair.
    pub min_cosine: f32,
}

impl Default for GuidedOptions {
    fn default() -> Self {
        GuidedOptions { radius_px: 12.0, min_cosine: 0.5 }
    }
}

impl GuidedOptions {
    /// Radius positive and finite, cosine in [−1, 1].
    pub fn validate(&self) -> Result<()> {
        if !(self.radius_px.is_finite() && self.radius_px > 0.0) {
            return Err(Error::invalid(format!("guided radius_px must be positive, got {}", self.radius_px)));
        }
        if !(-1.0..=1.0).contains(&self.min_cosine) {
            return Err(Error::invalid(format!("guided min_cosine {} outside [-1, 1]", self.min_cosine)));
        }
        Ok(())
    }
}

/// Keypoints of one image bucketed into square cells of the search radius.
struct Grid {
    cell: f32,
    cols: usize,
    rows: usize,
    /// Start of each cell's run in `order` (cols·rows + 1 entries).
    start: Vec<u32>,
    order: Vec<u32>,
}

impl Grid {
    fn new(f: &Features, cell: f32) -> Grid {
        let cols = ((f.image_width as f32 / cell).ceil() as usize).clamp(1, 4096);
        let rows = ((f.image_height as f32 / cell).ceil() as usize).clamp(1, 4096);
        let key = |k: &[f32; 2]| -> usize {
            let cx = ((k[0] / cell).max(0.0) as usize).min(cols - 1);
            let cy = ((k[1] / cell).max(0.0) as usize).min(rows - 1);
            cy * cols + cx
        };
        let mut start = vec![0u32; cols * rows + 1];
        for k in &f.keypoints {
            start[key(k) + 1] += 1;
        }
        for c in 0..cols * rows {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut order = vec![0u32; f.keypoints.len()];
        for (i, k) in f.keypoints.iter().enumerate() {
            let c = key(k);
            order[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Grid { cell, cols, rows, start, order }
    }

    /// Calls `visit(j)` for every keypoint in the 3 × 3 cells around `p`.
    fn around(&self, p: &[f32; 2], mut visit: impl FnMut(usize)) {
        // clamped like the bucketing, so a keypoint outside the frame still finds its own cell
        let cx = ((p[0] / self.cell).max(0.0) as usize).min(self.cols - 1) as i64;
        let cy = ((p[1] / self.cell).max(0.0) as usize).min(self.rows - 1) as i64;
        for y in (cy - 1).max(0)..=(cy + 1).min(self.rows as i64 - 1) {
            for x in (cx - 1).max(0)..=(cx + 1).min(self.cols as i64 - 1) {
                let c = y as usize * self.cols + x as usize;
                for &j in &self.order[self.start[c] as usize..self.start[c + 1] as usize] {
                    visit(j as usize);
                }
            }
        }
    }
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    // 8 lanes: the compiler keeps them in a vector register
    let mut acc = [0f32; 8];
    let n = a.len() - a.len() % 8;
    for k in (0..n).step_by(8) {
        for l in 0..8 {
            acc[l] += a[k + l] * b[k + l];
        }
    }
    acc.iter().sum::<f32>() + a[n..].iter().zip(&b[n..]).map(|(x, y)| x * y).sum::<f32>()
}

/// Pairs (i, j) where j is the most similar keypoint of `f1` within `radius_px` of keypoint i of
/// `f0`, i is the most similar of `f0` within the radius of j, and the cosine is ≥ `min_cosine`.
/// Keypoint coordinates of both sets must be in the same pixel frame (same camera); descriptors
/// L2-normalised. Output sorted by `i0`; deterministic.
pub fn guided_mutual_nearest(f0: &Features, f1: &Features, opts: &GuidedOptions) -> Result<Vec<Match>> {
    opts.validate()?;
    check_pair(f0, f1)?;
    let (m, n, d) = (f0.len(), f1.len(), f0.dim);
    if m == 0 || n == 0 {
        return Ok(vec![]);
    }
    let r2 = opts.radius_px * opts.radius_px;
    let g1 = Grid::new(f1, opts.radius_px);
    let g0 = Grid::new(f0, opts.radius_px);
    let best_of = |from: &Features, i: usize, to: &Features, grid: &Grid| -> Option<(usize, f32)> {
        let p = &from.keypoints[i];
        let a = &from.descriptors[i * d..(i + 1) * d];
        let mut best: Option<(usize, f32)> = None;
        grid.around(p, |j| {
            let q = &to.keypoints[j];
            let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
            if dx * dx + dy * dy > r2 {
                return;
            }
            let s = dot(a, &to.descriptors[j * d..(j + 1) * d]);
            // ties go to the lower index, so the result does not depend on the grid's order
            if best.map_or(true, |(bj, bs)| s > bs || (s == bs && j < bj)) {
                best = Some((j, s));
            }
        });
        best
    };
    let mut out = Vec::new();
    for i in 0..m {
        let Some((j, s)) = best_of(f0, i, f1, &g1) else { continue };
        if s < opts.min_cosine {
            continue;
        }
        if let Some((back, _)) = best_of(f1, j, f0, &g0) {
            if back == i {
                out.push(Match { i0: i as u32, i1: j as u32, score: s });
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats(kp: &[[f32; 2]], desc: &[[f32; 2]]) -> Features {
        crate::features::test_features(kp, desc, 100, 100)
    }

    #[test]
    fn features_guided_only_within_radius_and_mutual() {
        // a0 and a1 have the same descriptor; only b0 near a0 may match it, the far b1 never
        let a = feats(&[[10.0, 10.0], [80.0, 80.0], [50.0, 50.0]], &[[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]]);
        let b = feats(&[[12.0, 11.0], [40.0, 40.0], [52.0, 50.0]], &[[1.0, 0.1], [1.0, 0.0], [0.1, 1.0]]);
        let o = GuidedOptions { radius_px: 8.0, min_cosine: 0.5 };
        let m = guided_mutual_nearest(&a, &b, &o).unwrap();
        assert_eq!(m.iter().map(|m| (m.i0, m.i1)).collect::<Vec<_>>(), vec![(0, 0), (2, 2)]);
        // a global MNN would pair a0 or a1 with the exact copy b1 instead
        let g = crate::features::MutualNearest { min_cosine: 0.5 };
        let gm = crate::features::Matcher::match_pair(&mut { g }, &a, &b).unwrap();
        assert!(gm.iter().any(|m| m.i1 == 1));
        // every true pair is more than 1 px apart
        let none = guided_mutual_nearest(&a, &b, &GuidedOptions { radius_px: 1.0, min_cosine: 0.5 }).unwrap();
        assert!(none.is_empty());
        let strict = guided_mutual_nearest(&a, &b, &GuidedOptions { radius_px: 8.0, min_cosine: 0.999 }).unwrap();
        assert!(strict.is_empty(), "{strict:?}");
    }

    #[test]
    fn features_guided_bad_options_and_empty_sets() {
        let a = feats(&[[1.0, 1.0]], &[[1.0, 0.0]]);
        let e = Features::empty(2, 100, 100);
        assert!(guided_mutual_nearest(&a, &e, &GuidedOptions::default()).unwrap().is_empty());
        for o in [GuidedOptions { radius_px: 0.0, min_cosine: 0.5 }, GuidedOptions { radius_px: f32::NAN, min_cosine: 0.5 }, GuidedOptions { radius_px: 4.0, min_cosine: 2.0 }] {
            assert!(guided_mutual_nearest(&a, &a, &o).is_err());
        }
        // keypoints outside the image frame are clamped into border cells, not out of bounds
        let odd = feats(&[[-50.0, 500.0], [1e9, -1e9]], &[[1.0, 0.0], [0.0, 1.0]]);
        let r = guided_mutual_nearest(&odd, &odd, &GuidedOptions { radius_px: 4.0, min_cosine: 0.5 }).unwrap();
        assert_eq!(r.len(), 2);
    }
}
