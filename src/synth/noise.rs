//! Deterministic lattice value noise and fractal sums of it (texture grain, terrain relief).

use super::rng::hash01;

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Value noise in [0, 1) at `(x, y)` (lattice spacing 1), bilinear with a smoothstep.
pub fn value(seed: u64, x: f64, y: f64) -> f64 {
    let xf = x.floor();
    let yf = y.floor();
    let (ix, iy) = (xf as i64, yf as i64);
    let (tx, ty) = (smooth(x - xf), smooth(y - yf));
    let a = hash01(seed, ix, iy);
    let b = hash01(seed, ix + 1, iy);
    let c = hash01(seed, ix, iy + 1);
    let d = hash01(seed, ix + 1, iy + 1);
    let ab = a + (b - a) * tx;
    let cd = c + (d - c) * tx;
    ab + (cd - ab) * ty
}

/// Fractal sum of `octaves` value-noise layers, centred on 0, roughly in [-0.5, 0.5].
pub fn fbm(seed: u64, x: f64, y: f64, octaves: u32) -> f64 {
    let mut sum = 0.0;
    let mut amp = 0.5;
    let mut freq = 1.0;
    let mut norm = 0.0;
    for o in 0..octaves {
        sum += amp * (value(seed.wrapping_add(o as u64 * 7919), x * freq, y * freq) - 0.5);
        norm += amp;
        amp *= 0.5;
        freq *= 2.03;
    }
    if norm > 0.0 {
        sum / norm
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn continuous_and_bounded() {
        for i in 0..200 {
            let x = i as f64 * 0.137;
            let a = super::value(3, x, 0.5);
            let b = super::value(3, x + 1e-6, 0.5);
            assert!((0.0..1.0).contains(&a));
            assert!((a - b).abs() < 1e-4);
            assert!(super::fbm(3, x, 1.3, 4).abs() <= 0.5);
        }
    }
}
