//! Five-point essential matrix (Nistér, "An Efficient Solution to the Five-Point Relative Pose
//! Problem", PAMI 2004) in the Gröbner-basis / action-matrix form of Stewénius, Engels & Nistér
//! ("Recent Developments on Direct Relative Orientation", ISPRS 2006).
//!
//! Five equations `x̃₁ᵀEx̃₀ = 0` leave a 4-dimensional null space, `E = x·X + y·Y + z·Z + W`.
//! The constraints `det E = 0` and `2EEᵀE − tr(EEᵀ)E = 0` are ten cubics in `(x, y, z)` over
//! twenty monomials. Gauss–Jordan elimination of the ten cubic monomials leaves each of them as a
//! combination of the basis `b = [x², xy, y², xz, yz, z², x, y, z, 1]`; multiplication by `x` maps
//! `b` into cubics and basis elements, which gives the 10×10 action matrix `M` with `M·b = x·b`.
//! Real eigenvalues of `M` are the `x` of the (up to 10) solutions; `y, z` come from the
//! eigenvectors. Relative poses (`x₁ = R·x₀ + t`, `E = [t]ₓR`) by the SVD decomposition of E
//! (Hartley & Zisserman §9.6.2) with a cheirality test.
//!
//! Preconditions: five correspondences in normalised image coordinates, in general position.

use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};

/// Index of monomial `x^a y^b z^c` (a + b + c ≤ 3) in the order of the module docs.
const fn mono(a: usize, b: usize, c: usize) -> usize {
    match (a, b, c) {
        (3, 0, 0) => 0,
        (2, 1, 0) => 1,
        (1, 2, 0) => 2,
        (0, 3, 0) => 3,
        (2, 0, 1) => 4,
        (1, 1, 1) => 5,
        (0, 2, 1) => 6,
        (1, 0, 2) => 7,
        (0, 1, 2) => 8,
        (0, 0, 3) => 9,
        (2, 0, 0) => 10,
        (1, 1, 0) => 11,
        (0, 2, 0) => 12,
        (1, 0, 1) => 13,
        (0, 1, 1) => 14,
        (0, 0, 2) => 15,
        (1, 0, 0) => 16,
        (0, 1, 0) => 17,
        (0, 0, 1) => 18,
        _ => 19,
    }
}

const EXPS: [(usize, usize, usize); 20] = [
    (3, 0, 0),
    (2, 1, 0),
    (1, 2, 0),
    (0, 3, 0),
    (2, 0, 1),
    (1, 1, 1),
    (0, 2, 1),
    (1, 0, 2),
    (0, 1, 2),
    (0, 0, 3),
    (2, 0, 0),
    (1, 1, 0),
    (0, 2, 0),
    (1, 0, 1),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];

/// A polynomial of degree ≤ 3 in (x, y, z) with its degree (for cheap products).
#[derive(Clone, Copy)]
struct Poly {
    c: [f64; 20],
    deg: usize,
}

impl Poly {
    fn zero(deg: usize) -> Self {
        Poly { c: [0.0; 20], deg }
    }
    fn first(deg: usize) -> usize {
        match deg {
            0 => 19,
            1 => 16,
            2 => 10,
            _ => 0,
        }
    }
    fn mul(&self, o: &Poly) -> Poly {
        let mut r = Poly::zero(self.deg + o.deg);
        for i in Poly::first(self.deg)..20 {
            let a = self.c[i];
            if a == 0.0 {
                continue;
            }
            let (ai, bi, ci) = EXPS[i];
            for j in Poly::first(o.deg)..20 {
                let (aj, bj, cj) = EXPS[j];
                r.c[mono(ai + aj, bi + bj, ci + cj)] += a * o.c[j];
            }
        }
        r
    }
    fn add(&mut self, o: &Poly) {
        for i in 0..20 {
            self.c[i] += o.c[i];
        }
        self.deg = self.deg.max(o.deg);
    }
    fn scale(&self, s: f64) -> Poly {
        let mut r = *self;
        for v in r.c.iter_mut() {
            *v *= s;
        }
        r
    }
}

/// Null space of an r×9 matrix (r < 9) by Gauss–Jordan elimination with partial pivoting;
/// fills `out` with 9 − r vectors, `false` when the rank is below r. The row count is a constant
/// so that the loops unroll (this runs once per RANSAC sample).
pub(crate) fn null_space_rows<const R: usize>(a: &mut [[f64; 9]; R], out: &mut [[f64; 9]]) -> bool {
    let rows = R;
    let scale = a
        .iter()
        .flat_map(|r| r.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale > 0.0) || !scale.is_finite() || out.len() != 9 - rows {
        return false;
    }
    let mut pivot_col = [0usize; 9];
    let mut free = [0usize; 9];
    let (mut row, mut nfree) = (0, 0);
    for col in 0..9 {
        if row == rows {
            free[nfree] = col;
            nfree += 1;
            continue;
        }
        let (mut best, mut bv) = (row, a[row][col].abs());
        for r in row + 1..rows {
            if a[r][col].abs() > bv {
                best = r;
                bv = a[r][col].abs();
            }
        }
        if bv < 1e-12 * scale {
            if nfree >= 9 - rows {
                return false;
            }
            free[nfree] = col;
            nfree += 1;
            continue;
        }
        a.swap(row, best);
        // One reciprocal instead of nine divisions: this runs once per RANSAC sample.
        let ip = 1.0 / a[row][col];
        for c in 0..9 {
            a[row][c] *= ip;
        }
        for r in 0..rows {
            if r != row {
                let f = a[r][col];
                if f != 0.0 {
                    for c in 0..9 {
                        a[r][c] -= f * a[row][c];
                    }
                }
            }
        }
        pivot_col[row] = col;
        row += 1;
    }
    if row != rows || nfree != 9 - rows {
        return false;
    }
    for k in 0..nfree {
        out[k] = [0.0; 9];
        out[k][free[k]] = 1.0;
        for r in 0..rows {
            out[k][pivot_col[r]] = -a[r][free[k]];
        }
    }
    true
}

/// The five-point solver: appends up to 10 essential matrices (unit Frobenius norm,
/// `x̃₁ᵀEx̃₀ = 0`) for five correspondences in normalised coordinates; returns the count.
pub fn essential_5pt(
    x0: &[Vector2<f64>; 5],
    x1: &[Vector2<f64>; 5],
    out: &mut Vec<Matrix3<f64>>,
) -> usize {
    let mut a = [[0.0; 9]; 5];
    for i in 0..5 {
        a[i] = super::fundamental_8pt::epipolar_row(&x0[i], &x1[i]);
    }
    let mut ns = [[0.0; 9]; 4];
    if !null_space_rows(&mut a, &mut ns) {
        return 0;
    }
    // Orthonormalise the basis (Gram–Schmidt): the elimination basis can be badly scaled, which
    // costs digits in the action matrix.
    for k in 0..4 {
        for j in 0..k {
            let d: f64 = (0..9).map(|i| ns[k][i] * ns[j][i]).sum();
            for i in 0..9 {
                ns[k][i] -= d * ns[j][i];
            }
        }
        let n = ns[k].iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(n > 0.0) {
            return 0;
        }
        for v in ns[k].iter_mut() {
            *v /= n;
        }
    }
    // E entries as linear polynomials: x·X + y·Y + z·Z + W.
    let mut e = [[Poly::zero(1); 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            let k = 3 * r + c;
            let p = &mut e[r][c];
            p.c[16] = ns[0][k];
            p.c[17] = ns[1][k];
            p.c[18] = ns[2][k];
            p.c[19] = ns[3][k];
        }
    }
    let mut eqs = [[0.0; 20]; 10];
    // det E (cofactor expansion on the first row).
    let mut det = e[0][0].mul(&e[1][1].mul(&e[2][2]));
    det.add(&e[0][0].mul(&e[1][2].mul(&e[2][1])).scale(-1.0));
    det.add(&e[0][1].mul(&e[1][2].mul(&e[2][0])));
    det.add(&e[0][1].mul(&e[1][0].mul(&e[2][2])).scale(-1.0));
    det.add(&e[0][2].mul(&e[1][0].mul(&e[2][1])));
    det.add(&e[0][2].mul(&e[1][1].mul(&e[2][0])).scale(-1.0));
    eqs[0] = det.c;
    // EEᵀ (quadratic) and its trace.
    let mut eet = [[Poly::zero(2); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            let mut s = Poly::zero(2);
            for k in 0..3 {
                s.add(&e[i][k].mul(&e[j][k]));
            }
            eet[i][j] = s;
        }
    }
    let mut tr = eet[0][0];
    tr.add(&eet[1][1]);
    tr.add(&eet[2][2]);
    let half_tr = tr.scale(-0.5);
    // EEᵀE − ½ tr(EEᵀ) E = 0 (the trace constraint, halved).
    for i in 0..3 {
        for j in 0..3 {
            let mut s = half_tr.mul(&e[i][j]);
            for k in 0..3 {
                s.add(&eet[i][k].mul(&e[k][j]));
            }
            eqs[1 + 3 * i + j] = s.c;
        }
    }
    // Gauss–Jordan: eliminate the ten cubic monomials (columns 0..10).
    for col in 0..10 {
        let (mut best, mut bv) = (col, eqs[col][col].abs());
        for r in col + 1..10 {
            if eqs[r][col].abs() > bv {
                best = r;
                bv = eqs[r][col].abs();
            }
        }
        if !(bv > 1e-14) || !bv.is_finite() {
            return 0;
        }
        eqs.swap(col, best);
        let p = eqs[col][col];
        for c in 0..20 {
            eqs[col][c] /= p;
        }
        for r in 0..10 {
            if r != col {
                let f = eqs[r][col];
                if f != 0.0 {
                    for c in 0..20 {
                        eqs[r][c] -= f * eqs[col][c];
                    }
                }
            }
        }
    }
    // Action matrix of x on b = monomials 10..20.
    let mut m = SMatrix::<f64, 10, 10>::zeros();
    let targets: [usize; 10] = [0, 1, 2, 4, 5, 7, 10, 11, 13, 16];
    for (j, &tg) in targets.iter().enumerate() {
        if tg < 10 {
            for k in 0..10 {
                m[(j, k)] = -eqs[tg][10 + k];
            }
        } else {
            m[(j, tg - 10)] = 1.0;
        }
    }
    let start = out.len();
    let eig = m.complex_eigenvalues();
    let mscale = m.amax().max(1.0);
    for ev in eig.iter() {
        if ev.im.abs() > 1e-8 * mscale.max(ev.re.abs()) {
            continue;
        }
        let lam = ev.re;
        // Eigenvector by inverse iteration on the (slightly shifted) singular system.
        let mut a = m;
        for k in 0..10 {
            a[(k, k)] -= lam + 1e-11 * mscale;
        }
        let lu = a.lu();
        let mut v = SMatrix::<f64, 10, 1>::from_element(1.0);
        let mut ok = true;
        for _ in 0..3 {
            match lu.solve(&v) {
                Some(w) => {
                    let n = w.norm();
                    if !(n > 0.0 && n.is_finite()) {
                        ok = false;
                        break;
                    }
                    v = w / n;
                }
                None => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok || v[9].abs() < 1e-12 {
            continue;
        }
        let (x, y, z) = (v[6] / v[9], v[7] / v[9], v[8] / v[9]);
        let mut em = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                let k = 3 * r + c;
                em[(r, c)] = x * ns[0][k] + y * ns[1][k] + z * ns[2][k] + ns[3][k];
            }
        }
        let n = em.norm();
        if n > 0.0 && n.is_finite() {
            out.push(em / n);
        }
    }
    out.len() - start
}

/// The four (R, t) decompositions of an essential matrix (`E = [t]ₓR`, `|t| = 1`).
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<[(Matrix3<f64>, Vector3<f64>); 4]> {
    let svd = e.svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * vt;
    let r2 = u * w.transpose() * vt;
    let t = u.column(2).into_owned();
    Some([(r1, t), (r1, -t), (r2, t), (r2, -t)])
}

/// Depths `(λ₀, λ₁)` of the midpoint triangulation of bearings `b0`, `b1` under `x₁ = R·x₀ + t`.
pub fn triangulate_depths(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    b0: &Vector3<f64>,
    b1: &Vector3<f64>,
) -> Option<(f64, f64)> {
    // λ₁b₁ = λ₀Rb₀ + t → least squares in (λ₀, λ₁).
    let a = r * b0;
    let (aa, ab, bb) = (a.dot(&a), a.dot(b1), b1.dot(b1));
    let (at, bt) = (a.dot(t), b1.dot(t));
    let det = aa * bb - ab * ab;
    if det.abs() < 1e-15 * aa * bb {
        return None;
    }
    let l0 = (ab * bt - bb * at) / det;
    let l1 = (aa * bt - ab * at) / det;
    Some((l0, l1))
}

/// The decomposition of `e` with the most correspondences in front of both cameras, and that
/// count. `x0`, `x1` are normalised coordinates; `use_idx` selects the correspondences to test.
pub fn pose_from_essential(
    e: &Matrix3<f64>,
    x0: &[Vector2<f64>],
    x1: &[Vector2<f64>],
    use_idx: &[usize],
) -> Option<(Matrix3<f64>, Vector3<f64>, usize)> {
    let cands = decompose_essential(e)?;
    let mut best: Option<(Matrix3<f64>, Vector3<f64>, usize)> = None;
    for (r, t) in cands {
        let mut cnt = 0;
        for &i in use_idx {
            let b0 = Vector3::new(x0[i].x, x0[i].y, 1.0);
            let b1 = Vector3::new(x1[i].x, x1[i].y, 1.0);
            if let Some((l0, l1)) = triangulate_depths(&r, &t, &b0, &b1) {
                if l0 > 0.0 && l1 > 0.0 {
                    cnt += 1;
                }
            }
        }
        if best.as_ref().is_none_or(|b| cnt > b.2) {
            best = Some((r, t, cnt));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;
    use nalgebra::Rotation3;

    fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
    }

    #[test]
    fn exact_data_recovers_e_and_the_pose() {
        let mut rng = SplitMix64::new(11);
        let mut worst: f64 = 0.0;
        for _ in 0..200 {
            let r = Rotation3::from_scaled_axis(
                Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.3,
            )
            .into_inner();
            let t = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
            let e_true = skew(&t) * r;
            let e_true = e_true / e_true.norm();
            let mut x0 = [Vector2::zeros(); 5];
            let mut x1 = [Vector2::zeros(); 5];
            for k in 0..5 {
                let p = Vector3::new(rng.uniform() - 0.5, rng.uniform() - 0.5, 1.0)
                    * (3.0 + 5.0 * rng.uniform());
                let q = r * p + t;
                x0[k] = Vector2::new(p.x / p.z, p.y / p.z);
                x1[k] = Vector2::new(q.x / q.z, q.y / q.z);
            }
            let mut out = Vec::new();
            essential_5pt(&x0, &x1, &mut out);
            let best = out
                .iter()
                .map(|e| (e - e_true).amax().min((e + e_true).amax()))
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(best);
            let idx: Vec<usize> = (0..5).collect();
            let e_best = out.iter().min_by(|a, b| {
                let da = (*a - e_true).amax().min((*a + e_true).amax());
                let db = (*b - e_true).amax().min((*b + e_true).amax());
                da.total_cmp(&db)
            });
            let (rr, tt, cnt) = pose_from_essential(e_best.unwrap(), &x0, &x1, &idx).unwrap();
            assert_eq!(cnt, 5);
            assert!(
                (rr - r).amax() < 1e-6 && (tt - t).amax() < 1e-6,
                "best {best} R {} t {}",
                (rr - r).amax(),
                (tt - t).amax()
            );
        }
        assert!(worst < 1e-9, "worst {worst}");
    }

    #[test]
    fn degenerate_input_gives_nothing() {
        let x = [Vector2::new(0.1, 0.2); 5];
        let mut out = Vec::new();
        assert_eq!(essential_5pt(&x, &x, &mut out), 0);
    }
}
