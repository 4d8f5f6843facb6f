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
        let mut sim = vec![0f32; m * n];
        similarity(&f0.descriptors, &f1.descriptors, d, &mut sim);
        let t = self.min_cosine;
        Ok(mutual_argmax(&sim, m, n, n, |v| v > t).into_iter().map(|(i0, i1, score)| Match { i0, i1, score }).collect())
    }
}

/// `out[i·n + j] = a_i · b_j` for row-major descriptor sets `a` (m × d) and `b` (n × d).
///
/// `b` is transposed once so that an R × W block of outputs accumulates in vector registers
/// along `j` (no horizontal sums); a plain iterator sum per pair is a serial dependency chain
/// and ran ~10× slower. The CPU is checked at run time: with AVX-512F and FMA an 8 × 32 block
/// (16 zmm accumulators, fused multiply-adds) runs about 4× faster than the AVX2 4 × 16 one;
/// every path agrees with the exact dot products to float rounding.
pub(crate) fn similarity(a: &[f32], b: &[f32], d: usize, out: &mut [f32]) {
    if d == 0 {
        out.iter_mut().for_each(|v| *v = 0.0);
        return;
    }
    let n = b.len() / d;
    let mut bt = vec![0f32; n * d];
    for j in 0..n {
        for k in 0..d {
            bt[k * n + j] = b[j * d + k];
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the features the function is compiled for were just detected.
            unsafe { similarity_avx512(a, &bt, n, d, out) };
            return;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            unsafe { similarity_avx2(a, &bt, n, d, out) };
            return;
        }
    }
    similarity_portable(a, &bt, n, d, out)
}

/// 8 rows × 32 columns per block in 16 zmm accumulators; the edges as plain dot products.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn similarity_avx512(a: &[f32], bt: &[f32], n: usize, d: usize, out: &mut [f32]) {
    use std::arch::x86_64::*;
    const R: usize = 8;
    const W: usize = 32;
    let m = a.len() / d;
    let (m_full, n_full) = (m / R * R, n / W * W);
    // The bounds the unchecked loads below rely on.
    if bt.len() < n * d || out.len() < m * n {
        return;
    }
    let (ap, bp, op) = (a.as_ptr(), bt.as_ptr(), out.as_mut_ptr());
    for i0 in (0..m_full).step_by(R) {
        for j0 in (0..n_full).step_by(W) {
            let mut acc = [_mm512_setzero_ps(); 2 * R];
            for k in 0..d {
                // SAFETY: k < d, j0 + W ≤ n, i0 + R ≤ m: inside the slices checked above.
                let b0 = _mm512_loadu_ps(bp.add(k * n + j0));
                let b1 = _mm512_loadu_ps(bp.add(k * n + j0 + 16));
                for r in 0..R {
                    let av = _mm512_set1_ps(*ap.add((i0 + r) * d + k));
                    acc[2 * r] = _mm512_fmadd_ps(av, b0, acc[2 * r]);
                    acc[2 * r + 1] = _mm512_fmadd_ps(av, b1, acc[2 * r + 1]);
                }
            }
            for r in 0..R {
                let o = op.add((i0 + r) * n + j0);
                _mm512_storeu_ps(o, acc[2 * r]);
                _mm512_storeu_ps(o.add(16), acc[2 * r + 1]);
            }
        }
    }
    // Right edge (columns ≥ n_full) of the full row blocks, then the bottom rows.
    if n_full < n {
        edge_columns(a, bt, n, d, out, 0..m_full, n_full);
    }
    if m_full < m {
        edge_columns(a, bt, n, d, out, m_full..m, 0);
    }
}

/// Plain dot products for rows `rows` and columns `j_from..n` (the blocks' leftovers). Inlined
/// into its `fma` caller, where `mul_add` is one instruction.
#[inline(always)]
fn edge_columns(a: &[f32], bt: &[f32], n: usize, d: usize, out: &mut [f32], rows: std::ops::Range<usize>, j_from: usize) {
    for i in rows {
        for j in j_from..n {
            let mut s = 0f32;
            for k in 0..d {
                s = a[i * d + k].mul_add(bt[k * n + j], s);
            }
            out[i * n + j] = s;
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn similarity_avx2(a: &[f32], bt: &[f32], n: usize, d: usize, out: &mut [f32]) {
    similarity_portable(a, bt, n, d, out)
}

/// The kernel over `bt` (d × n, `b` transposed), in 4 × 16 blocks.
#[inline(always)]
fn similarity_portable(a: &[f32], bt: &[f32], n: usize, d: usize, out: &mut [f32]) {
    const R: usize = 4;
    const W: usize = 16;
    let m = a.len() / d;
    let mut i0 = 0;
    while i0 < m {
        let rows = R.min(m - i0);
        let mut j0 = 0;
        while j0 < n {
            let w = W.min(n - j0);
            let mut acc = [[0f32; W]; R];
            if rows == R && w == W {
                for k in 0..d {
                    let bv: &[f32; W] = match bt[k * n + j0..k * n + j0 + W].try_into() {
                        Ok(v) => v,
                        Err(_) => return,
                    };
                    for (r, accr) in acc.iter_mut().enumerate() {
                        let av = a[(i0 + r) * d + k];
                        for l in 0..W {
                            accr[l] += av * bv[l];
                        }
                    }
                }
            } else {
                for k in 0..d {
                    let bv = &bt[k * n + j0..k * n + j0 + w];
                    for (r, accr) in acc.iter_mut().enumerate().take(rows) {
                        let av = a[(i0 + r) * d + k];
                        for l in 0..w {
                            accr[l] += av * bv[l];
                        }
                    }
                }
            }
            for (r, accr) in acc.iter().enumerate().take(rows) {
                out[(i0 + r) * n + j0..(i0 + r) * n + j0 + w].copy_from_slice(&accr[..w]);
            }
            j0 += w;
        }
        i0 += rows;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats(desc: &[[f32; 2]]) -> Features {
        let kp: Vec<[f32; 2]> = (0..desc.len()).map(|i| [i as f32, 0.0]).collect();
        crate::features::test_features(&kp, desc, 10, 10)
    }

    #[test]
    #[ignore]
    fn features_similarity_speed() {
        let (m, n, d) = (1024, 1024, 64);
        let a: Vec<f32> = (0..m * d).map(|k| ((k * 37 % 101) as f32 - 50.0) / 50.0).collect();
        let b: Vec<f32> = (0..n * d).map(|k| ((k * 53 % 97) as f32 - 48.0) / 48.0).collect();
        let mut out = vec![0f32; m * n];
        let t = std::time::Instant::now();
        for _ in 0..10 {
            similarity(&a, &b, d, &mut out);
        }
        eprintln!("similarity 1024x1024x64: {:.2} ms", t.elapsed().as_secs_f64() * 100.0);
        let t = std::time::Instant::now();
        for _ in 0..10 {
            std::hint::black_box(crate::features::mutual_argmax(&out, m, n, n, |v| v > 0.8));
        }
        eprintln!("mutual_argmax: {:.2} ms", t.elapsed().as_secs_f64() * 100.0);
    }

    #[test]
    fn features_similarity_matches_naive_dot_products() {
        // Sizes that exercise full blocks (4 × 16 and 8 × 32), leftover rows and columns and a dimension tail.
        for (m, n, d) in [(9usize, 5usize, 64usize), (3, 7, 13), (4, 4, 8), (1, 1, 1), (17, 70, 64), (8, 32, 64)] {
            let a: Vec<f32> = (0..m * d).map(|k| ((k * 37 % 101) as f32 - 50.0) / 50.0).collect();
            let b: Vec<f32> = (0..n * d).map(|k| ((k * 53 % 97) as f32 - 48.0) / 48.0).collect();
            let mut out = vec![f32::NAN; m * n];
            similarity(&a, &b, d, &mut out);
            for i in 0..m {
                for j in 0..n {
                    let naive: f64 = (0..d).map(|k| a[i * d + k] as f64 * b[j * d + k] as f64).sum();
                    assert!((out[i * n + j] as f64 - naive).abs() < 1e-4, "{m}x{n}x{d} ({i},{j}): {} vs {naive}", out[i * n + j]);
                }
            }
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
