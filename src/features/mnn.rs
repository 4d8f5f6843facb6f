//! Mutual nearest neighbours on cosine similarity: XFeat's `match(min_cossim = 0.82)`, no model.

use super::{check_pair, mutual_argmax, Features, Match, Matcher};
use crate::{Error, Result};

/// Keeps (i, j) when j is i's most similar descriptor, i is j's, and their cosine > `min_cosine`.
/// Descriptors must be L2-normalised (as every extractor here returns them).
#[derive(Clone, Copy, Debug)]
pub struct MutualNearest {
    /// Minimum cosine similarity (XFeat: 0.82).
    pub min_cosine: f32,
}

impl Default for MutualNearest {
    fn default() -> Self {
        MutualNearest { min_cosine: 0.82 }
    }
}

impl MutualNearest {
    /// Checks the threshold is a number in [−1, 1].
    pub fn validate(&self) -> Result<()> {
        if !(-1.0..=1.0).contains(&self.min_cosine) {
            return Err(Error::invalid(format!("min_cosine {} outside [-1, 1]", self.min_cosine)));
        }
        Ok(())
    }
}

impl Matcher for MutualNearest {
    fn match_pair(&mut self, f0: &Features, f1: &Features) -> Result<Vec<Match>> {
        self.validate()?;
        check_pair(f0, f1)?;
        let (m, n, d) = (f0.len(), f1.len(), f0.dim);
        if m == 0 || n == 0 {
            return Ok(vec![]);
        }
        // m × n similarity in blocks of rows; 1024² floats = 4 MB, fine for the sizes used here
        let mut sim = vec![0f32; m * n];
        for i in 0..m {
            let a = &f0.descriptors[i * d..(i + 1) * d];
            let row = &mut sim[i * n..(i + 1) * n];
            for (j, r) in row.iter_mut().enumerate() {
                let b = &f1.descriptors[j * d..(j + 1) * d];
                *r = a.iter().zip(b).map(|(x, y)| x * y).sum();
            }
        }
        let t = self.min_cosine;
        Ok(mutual_argmax(&sim, m, n, n, |v| v > t).into_iter().map(|(i0, i1, score)| Match { i0, i1, score }).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats(desc: &[[f32; 2]]) -> Features {
        let n = desc.len();
        Features {
            keypoints: (0..n).map(|i| [i as f32, 0.0]).collect(),
            scores: vec![1.0; n],
            descriptors: desc
                .iter()
                .flat_map(|d| {
                    let l = (d[0] * d[0] + d[1] * d[1]).sqrt();
                    [d[0] / l, d[1] / l]
                })
                .collect(),
            dim: 2,
            image_width: 10,
            image_height: 10,
        }
    }

    #[test]
    fn features_mnn_mutual_and_threshold() {
        let a = feats(&[[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]);
        let b = feats(&[[0.0, 1.0], [1.0, 0.05], [-1.0, 0.0]]);
        let m = MutualNearest::default().match_pair(&a, &b).unwrap();
        // a0↔b1, a1↔b0 mutual; a2 (45°) is nobody's best; b2 (opposite) has cosine < 0.82
        assert_eq!(m.iter().map(|m| (m.i0, m.i1)).collect::<Vec<_>>(), vec![(0, 1), (1, 0)]);
        assert!((m[1].score - 1.0).abs() < 1e-6);
        let e = Features::empty(2, 10, 10);
        assert!(MutualNearest::default().match_pair(&a, &e).unwrap().is_empty());
        let mut c = feats(&[[1.0, 0.0]]);
        c.dim = 1;
        c.descriptors = vec![1.0];
        assert!(MutualNearest::default().match_pair(&a, &c).is_err());
        assert!(MutualNearest { min_cosine: f32::NAN }.match_pair(&a, &b).is_err());
    }
}
