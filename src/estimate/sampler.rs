//! Minimal-sample generators for RANSAC and the seeded RNG they draw from.
//!
//! - [`UniformSampler`]: `k` distinct indices uniformly from `0..n` (rejection of repeats; `k` is
//!   tiny, so this beats a partial shuffle and allocates nothing).
//! - [`ProsacSampler`]: PROSAC (Chum & Matas, CVPR 2005) draws from a growing prefix of the
//!   correspondences sorted best-first, reaching uniform sampling after `T_N` samples.

use crate::error::{Error, Result};

/// SplitMix64 (Steele, Lea & Flood 2014): a tiny, fast, well-mixed seeded generator.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator from `seed` (every seed, including 0, is fine).
    pub fn new(seed: u64) -> Self {
        SplitMix64 {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
        }
    }
    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `0..n` (`n > 0`), by Lemire's multiply-shift (bias < n / 2⁶⁴).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
    /// Uniform in `[0, 1)`.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
}

/// A minimal-sample generator.
pub trait Sampler {
    /// Fills `out` (length = sample size) with distinct indices.
    fn sample(&mut self, rng: &mut SplitMix64, out: &mut [usize]);
}

/// Draws `k` distinct indices from `0..n` into `out`.
#[inline]
fn draw_distinct(rng: &mut SplitMix64, n: usize, out: &mut [usize]) {
    let k = out.len();
    let mut i = 0;
    while i < k {
        let c = rng.below(n);
        if out[..i].contains(&c) {
            continue;
        }
        out[i] = c;
        i += 1;
    }
}

/// Uniform sampling of distinct indices.
#[derive(Clone, Debug)]
pub struct UniformSampler {
    n: usize,
}

impl UniformSampler {
    /// Samples of size `k` from `n` items (`n ≥ k` is the caller's check).
    pub fn new(n: usize, _k: usize) -> Self {
        UniformSampler { n }
    }
}

impl Sampler for UniformSampler {
    fn sample(&mut self, rng: &mut SplitMix64, out: &mut [usize]) {
        draw_distinct(rng, self.n, out);
    }
}

/// PROSAC: progressive sampling from the top of a best-first order.
#[derive(Clone, Debug)]
pub struct ProsacSampler {
    order: Vec<usize>,
    m: usize,
    t: usize,
    n: usize,
    t_n: f64,
    t_n_prime: f64,
}

impl ProsacSampler {
    /// `order`: indices best-first; `m`: sample size; `t_total`: the sample count after which
    /// PROSAC has grown to the whole set (`T_N`).
    pub fn new(order: Vec<usize>, m: usize, t_total: usize) -> Result<Self> {
        let big_n = order.len();
        if big_n < m || m == 0 {
            return Err(Error::Degenerate(format!(
                "PROSAC: {big_n} items for samples of {m}"
            )));
        }
        // T_m = T_N · C(m, m) / C(N, m): the expected samples that use only the top m.
        let mut t_n = t_total.max(1) as f64;
        for i in 0..m {
            t_n *= (m - i) as f64 / (big_n - i) as f64;
        }
        Ok(ProsacSampler {
            order,
            m,
            t: 0,
            n: m,
            t_n,
            t_n_prime: 1.0,
        })
    }
}

impl Sampler for ProsacSampler {
    fn sample(&mut self, rng: &mut SplitMix64, out: &mut [usize]) {
        let big_n = self.order.len();
        self.t += 1;
        if (self.t as f64) > self.t_n_prime && self.n < big_n {
            let t_next = self.t_n * (self.n + 1) as f64 / (self.n + 1 - self.m) as f64;
            self.t_n_prime += (t_next - self.t_n).ceil();
            self.t_n = t_next;
            self.n += 1;
        }
        if self.t_n_prime < self.t as f64 || self.n == self.m {
            // Uniform from the current prefix.
            draw_distinct(rng, self.n, out);
        } else {
            // m − 1 from the prefix without its last element, plus that element.
            let k = out.len();
            draw_distinct(rng, self.n - 1, &mut out[..k - 1]);
            out[k - 1] = self.n - 1;
        }
        for o in out.iter_mut() {
            *o = self.order[*o];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uniform_draws_distinct_and_is_seeded() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        let mut s = UniformSampler::new(10, 4);
        let mut x = [0usize; 4];
        let mut y = [0usize; 4];
        let mut counts = [0usize; 10];
        for _ in 0..5000 {
            s.sample(&mut a, &mut x);
            s.sample(&mut b, &mut y);
            assert_eq!(x, y);
            for i in 0..4 {
                for j in 0..i {
                    assert_ne!(x[i], x[j]);
                }
                counts[x[i]] += 1;
            }
        }
        // 20000 draws over 10 items: each near 2000.
        for c in counts {
            assert!((1700..2300).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn prosac_starts_at_the_top_and_grows_to_everything() {
        let order: Vec<usize> = (0..100).rev().collect();
        let mut s = ProsacSampler::new(order, 3, 2000).unwrap();
        let mut rng = SplitMix64::new(1);
        let mut x = [0usize; 3];
        s.sample(&mut rng, &mut x);
        let mut first = x;
        first.sort();
        assert_eq!(first, [97, 98, 99]);
        let mut seen_low = false;
        for _ in 0..5000 {
            s.sample(&mut rng, &mut x);
            assert!(x[0] != x[1] && x[1] != x[2] && x[0] != x[2]);
            seen_low |= x.iter().any(|&v| v < 5);
        }
        assert!(seen_low);
    }
}
