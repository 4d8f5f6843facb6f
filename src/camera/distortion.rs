//! Lens distortion maps of the COLMAP models, their analytic Jacobians, their inverses and
//! their valid regions.
//!
//! All perspective models (SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV) are evaluated with the
//! FULL_OPENCV formula, which contains the others when the extra coefficients are zero
//! (COLMAP `models.h`, OpenCV `projectPoints`):
//!
//! ```text
//! s = u² + v²,  ρ(s) = (1 + k1 s + k2 s² + k3 s³) / (1 + k4 s + k5 s² + k6 s³)
//! x = ρ u + 2 p1 u v + p2 (s + 2u²)
//! y = ρ v + 2 p2 u v + p1 (s + 2v²)
//! ```
//!
//! OPENCV_FISHEYE (Kannala–Brandt as in COLMAP and `cv2.fisheye`) maps the angle θ from the axis
//! to the distorted radius `θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`.
//!
//! **Valid region.** A radial map `r ↦ r ρ(r²)` (or `θ ↦ θ_d(θ)`) is invertible only up to its
//! first turning point; beyond it several rays land on the same pixel. The valid region is the
//! undistorted radius `r < r_max` (θ < θ_max for the fisheye) where the radial map is strictly
//! increasing (and, for the rational model, its denominator positive). Tangential terms are not
//! part of this bound; for them unprojection additionally requires the 2-D Newton iteration to
//! converge with a positive Jacobian determinant. Perspective models are also capped at
//! `r = 1000` (89.94° off axis) and the fisheye at θ = π.

use std::cell::RefCell;

/// Largest undistorted normalised radius considered for perspective models (89.94°).
pub(crate) const PERSPECTIVE_R_CAP: f64 = 1000.0;

/// Perspective distortion coefficients in the FULL_OPENCV layout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Persp {
    /// k1..k6.
    pub k: [f64; 6],
    pub p1: f64,
    pub p2: f64,
}

impl Persp {
    /// Whether the tangential terms vanish (the map is then purely radial).
    #[inline]
    pub fn radial_only(&self) -> bool {
        self.p1 == 0.0 && self.p2 == 0.0
    }

    /// ρ(s), and dρ/ds, and the denominator D(s).
    #[inline]
    fn rho(&self, s: f64) -> (f64, f64, f64) {
        let k = &self.k;
        let n = 1.0 + s * (k[0] + s * (k[1] + s * k[2]));
        let dn = k[0] + s * (2.0 * k[1] + s * 3.0 * k[2]);
        let d = 1.0 + s * (k[3] + s * (k[4] + s * k[5]));
        let dd = k[3] + s * (2.0 * k[4] + s * 3.0 * k[5]);
        let inv = 1.0 / d;
        (n * inv, (dn * d - n * dd) * inv * inv, d)
    }

    /// Distorts normalised coordinates.
    #[inline]
    pub fn distort(&self, u: f64, v: f64) -> (f64, f64) {
        let s = u * u + v * v;
        let (rho, _, _) = self.rho(s);
        let uv = u * v;
        (
            rho * u + 2.0 * self.p1 * uv + self.p2 * (s + 2.0 * u * u),
            rho * v + 2.0 * self.p2 * uv + self.p1 * (s + 2.0 * v * v),
        )
    }

    /// Distorts and returns the 2×2 Jacobian `[[dx/du, dx/dv], [dy/du, dy/dv]]`.
    #[inline]
    pub fn distort_jac(&self, u: f64, v: f64) -> ((f64, f64), [[f64; 2]; 2]) {
        let s = u * u + v * v;
        let (rho, drho, _) = self.rho(s);
        let (p1, p2) = (self.p1, self.p2);
        let uv = u * v;
        let x = rho * u + 2.0 * p1 * uv + p2 * (s + 2.0 * u * u);
        let y = rho * v + 2.0 * p2 * uv + p1 * (s + 2.0 * v * v);
        let j = [
            [
                rho + 2.0 * drho * u * u + 2.0 * p1 * v + 6.0 * p2 * u,
                2.0 * drho * uv + 2.0 * p1 * u + 2.0 * p2 * v,
            ],
            [
                2.0 * drho * uv + 2.0 * p2 * v + 2.0 * p1 * u,
                rho + 2.0 * drho * v * v + 2.0 * p2 * u + 6.0 * p1 * v,
            ],
        ];
        ((x, y), j)
    }

    /// Radial map f(r) = r ρ(r²) and its derivative; the denominator for the validity test.
    #[inline]
    fn radial(&self, r: f64) -> (f64, f64, f64) {
        let s = r * r;
        let (rho, drho, d) = self.rho(s);
        (r * rho, rho + 2.0 * s * drho, d)
    }

    /// First turning point of the radial map (or the cap), and the distorted radius there.
    fn compute_valid(&self) -> (f64, f64) {
        let ok = |r: f64| {
            let (_, df, d) = self.radial(r);
            df > 0.0 && d > 0.0
        };
        let r_max = first_failure(ok, PERSPECTIVE_R_CAP);
        (r_max, self.radial(r_max).0)
    }

    /// Inverts the radial part only: the r in [0, r_max] with f(r) = rd.
    pub fn undistort_radius(&self, rd: f64, r_max: f64) -> Option<f64> {
        solve_monotone(
            |r| {
                let (f, df, _) = self.radial(r);
                (f, df)
            },
            rd,
            r_max,
        )
    }
}

/// Fisheye coefficients k1..k4.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Fisheye {
    pub k: [f64; 4],
}

impl Fisheye {
    /// θ_d(θ) and dθ_d/dθ.
    #[inline]
    pub fn theta_d(&self, t: f64) -> (f64, f64) {
        let k = &self.k;
        let t2 = t * t;
        let poly = 1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])));
        let dpoly =
            1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])));
        (t * poly, dpoly)
    }

    fn compute_valid(&self) -> (f64, f64) {
        let t_max = first_failure(|t| self.theta_d(t).1 > 0.0, std::f64::consts::PI);
        (t_max, self.theta_d(t_max).0)
    }

    /// The θ in [0, θ_max] with θ_d(θ) = rd.
    pub fn undistort_theta(&self, rd: f64, t_max: f64) -> Option<f64> {
        solve_monotone(|t| self.theta_d(t), rd, t_max)
    }
}

/// The first x in (0, cap] where `ok(x)` fails (refined by bisection), or `cap`.
/// Scans a grid fine near the axis and geometric beyond 10 so that the first turning point of
/// realistic lenses is found; `ok(0)` is assumed true (every map has slope 1 at the centre).
fn first_failure(ok: impl Fn(f64) -> bool, cap: f64) -> f64 {
    let mut prev = 0.0;
    let mut x = 0.0;
    loop {
        x = if x < 10.0 { x + 0.002 } else { x * 1.005 };
        if x >= cap {
            x = cap;
        }
        if !ok(x) {
            let (mut lo, mut hi) = (prev, x);
            for _ in 0..80 {
                let mid = 0.5 * (lo + hi);
                if ok(mid) {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return lo;
        }
        if x >= cap {
            return cap;
        }
        prev = x;
    }
}

/// Solves f(x) = y for x in [0, hi] where f is increasing with f(0) = 0; safeguarded Newton
/// (bisection whenever a step leaves the bracket), so it always converges inside the bracket.
pub(crate) fn solve_monotone(f: impl Fn(f64) -> (f64, f64), y: f64, hi: f64) -> Option<f64> {
    if !(y >= 0.0) {
        return None;
    }
    if y == 0.0 {
        return Some(0.0);
    }
    let (fhi, _) = f(hi);
    if !(y <= fhi) {
        return None;
    }
    let (mut lo, mut hi) = (0.0, hi);
    let mut x = y.min(hi);
    for _ in 0..200 {
        let (fx, dfx) = f(x);
        let r = fx - y;
        if r == 0.0 {
            return Some(x);
        }
        if r > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let mut xn = x - r / dfx;
        if !(xn > lo && xn < hi) {
            xn = 0.5 * (lo + hi);
        }
        // A step of 1e-14·x leaves an error of order (1e-14)², i.e. at rounding level.
        if (xn - x).abs() <= 1e-14 * x.max(1e-300) || hi - lo <= 1e-16 * hi {
            return Some(xn);
        }
        x = xn;
    }
    None
}

/// Inverts the full perspective map (with tangential terms) by Newton's method with the
/// analytic Jacobian, started from the radial-only inverse. Returns `None` unless it converges
/// to ‖residual‖ ≤ 1e-13 (1 + ‖target‖) inside the valid region with a positive Jacobian.
pub(crate) fn undistort_persp(d: &Persp, xd: f64, yd: f64, r_max: f64) -> Option<(f64, f64)> {
    let rd = (xd * xd + yd * yd).sqrt();
    if d.radial_only() {
        let r = d.undistort_radius(rd, r_max)?;
        if rd == 0.0 {
            return Some((0.0, 0.0));
        }
        let s = r / rd;
        return Some((xd * s, yd * s));
    }
    // Start from the radial-only inverse (or the distorted point itself beyond it).
    let (mut u, mut v) = match d.undistort_radius(rd, r_max) {
        Some(r) if rd > 0.0 => (xd * r / rd, yd * r / rd),
        _ => (xd, yd),
    };
    let tol = 1e-13 * (1.0 + rd);
    for _ in 0..100 {
        let ((x, y), j) = d.distort_jac(u, v);
        let (ex, ey) = (x - xd, y - yd);
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        if !(det > 0.0) || !det.is_finite() {
            return None;
        }
        let du = (j[1][1] * ex - j[0][1] * ey) / det;
        let dv = (-j[1][0] * ex + j[0][0] * ey) / det;
        // Damp steps that would jump far (keeps the iteration inside one sheet of the map).
        let step = (du * du + dv * dv).sqrt();
        let lim = 0.5 * (1.0 + (u * u + v * v).sqrt());
        let scale = if step > lim { lim / step } else { 1.0 };
        u -= du * scale;
        v -= dv * scale;
        if !(u.is_finite() && v.is_finite()) {
            return None;
        }
        if (u * u + v * v).sqrt() > r_max * (1.0 + 1e-9) + 1e-12 {
            return None;
        }
        if step <= 1e-14 * (1.0 + (u * u + v * v).sqrt()) {
            break;
        }
    }
    let ((x, y), j) = d.distort_jac(u, v);
    let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
    let res = ((x - xd).powi(2) + (y - yd).powi(2)).sqrt();
    if res <= tol && det > 0.0 && (u * u + v * v).sqrt() <= r_max {
        Some((u, v))
    } else {
        None
    }
}

/// The valid region of a distortion: maximal undistorted radius (θ for the fisheye) and the
/// distorted radius it maps to.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Valid {
    pub max_undistorted: f64,
    pub max_distorted: f64,
}

#[derive(Clone, Copy)]
struct CacheEntry {
    fisheye: bool,
    coeffs: [f64; 8],
    valid: Valid,
}

const CACHE_SIZE: usize = 4;

thread_local! {
    // Computing the turning point scans the radial map (microseconds); `project` is called
    // millions of times with the same few cameras, so the result is memoised per thread
    // (Camera is a plain struct with public fields and cannot carry the value itself).
    static CACHE: RefCell<([Option<CacheEntry>; CACHE_SIZE], usize)> =
        const { RefCell::new(([None; CACHE_SIZE], 0)) };
}

fn cached(fisheye: bool, coeffs: [f64; 8], compute: impl FnOnce() -> Valid) -> Valid {
    let hit = CACHE.with(|c| {
        let c = c.borrow();
        c.0.iter()
            .flatten()
            .find(|e| e.fisheye == fisheye && e.coeffs == coeffs)
            .map(|e| e.valid)
    });
    if let Some(v) = hit {
        return v;
    }
    let valid = compute();
    CACHE.with(|c| {
        let mut c = c.borrow_mut();
        let slot = c.1;
        c.0[slot] = Some(CacheEntry {
            fisheye,
            coeffs,
            valid,
        });
        c.1 = (slot + 1) % CACHE_SIZE;
    });
    valid
}

/// Valid region of a perspective distortion (memoised).
pub(crate) fn valid_persp(d: &Persp) -> Valid {
    let k = d.k;
    let key = [k[0], k[1], k[2], k[3], k[4], k[5], d.p1, d.p2];
    cached(false, key, || {
        let (a, b) = d.compute_valid();
        Valid {
            max_undistorted: a,
            max_distorted: b,
        }
    })
}

/// Valid region of a fisheye distortion (memoised).
pub(crate) fn valid_fisheye(d: &Fisheye) -> Valid {
    let k = d.k;
    let key = [k[0], k[1], k[2], k[3], 0.0, 0.0, 0.0, 0.0];
    cached(true, key, || {
        let (a, b) = d.compute_valid();
        Valid {
            max_undistorted: a,
            max_distorted: b,
        }
    })
}
