//! Pose refinement: Levenberg–Marquardt on the reprojection error with robust losses, solved by
//! iteratively reweighted normal equations (Triggs et al., "Bundle Adjustment — A Modern
//! Synthesis", 2000, §4.3).
//!
//! Residual of correspondence `i`: `rᵢ = π(R·Xᵢ + t) − xᵢ` with `π(p) = (p_x/p_z, p_y/p_z)` on
//! normalised image coordinates (`xᵢ` is the unprojected pixel). Cost `½ Σ ρ(|rᵢ|²)` with `ρ` one of
//! [`LossKind`]. The update is `R ← exp([ω]ₓ)·R`, `t ← t + δt` (ω in camera axes), so the state
//! and the covariance order is **(ω_x, ω_y, ω_z, t_x, t_y, t_z)**: rotation (radians) then
//! translation (metres).
//!
//! Pixels enter through `camera.unproject` and the mean focal length: residuals are reported in
//! pixels as `f̄·|rᵢ|`, exact for pinhole cameras and a first-order approximation with distortion.

use super::gravity_prior::{GravityPrior, TiltTerm};
use super::PoseRt;
use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::pose::Pose;
use nalgebra::{Matrix2x6, Matrix3, Matrix6, Matrix6x4, Rotation3, UnitQuaternion, Vector2, Vector3, Vector6};

/// Robust loss applied to the squared residual norm `s = |r|²`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LossKind {
    /// `ρ(s) = s` (least squares).
    Trivial,
    /// `ρ(s) = s` for `s ≤ c²`, else `2c√s − c²`.
    Huber,
    /// `ρ(s) = c²·ln(1 + s/c²)`.
    Cauchy,
    /// `ρ(s) = min(s, c²)` (MSAC; points beyond `c` have zero weight).
    Truncated,
}

/// A loss with its scale `c` (in the residual's units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Loss {
    pub kind: LossKind,
    pub scale: f64,
}

impl Loss {
    /// `(ρ(s), ρ'(s))`.
    #[inline]
    pub fn eval(&self, s: f64) -> (f64, f64) {
        let c2 = self.scale * self.scale;
        match self.kind {
            LossKind::Trivial => (s, 1.0),
            LossKind::Huber => {
                if s <= c2 {
                    (s, 1.0)
                } else {
                    let r = s.sqrt();
                    (2.0 * self.scale * r - c2, self.scale / r)
                }
            }
            LossKind::Cauchy => {
                let u = 1.0 + s / c2;
                (c2 * u.ln(), 1.0 / u)
            }
            LossKind::Truncated => {
                if s < c2 {
                    (s, 1.0)
                } else {
                    (c2, 0.0)
                }
            }
        }
    }
}

/// Options of [`refine_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct RefineOptions {
    pub loss: LossKind,
    /// Loss scale in pixels (Huber/Cauchy scale, truncation radius).
    pub loss_scale_px: f64,
    pub max_iterations: usize,
    /// Stop when the largest gradient entry falls below this (normalised units).
    pub gradient_tol: f64,
    /// Stop when the step norm falls below this.
    pub step_tol: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            loss: LossKind::Cauchy,
            loss_scale_px: 2.0,
            max_iterations: 100,
            gradient_tol: 1e-12,
            step_tol: 1e-12,
        }
    }
}

impl RefineOptions {
    /// Checks the ranges of every field.
    pub fn validate(&self) -> Result<()> {
        if !(self.loss_scale_px > 0.0 && self.loss_scale_px.is_finite()) {
            return Err(Error::invalid(format!(
                "refine loss_scale_px {} must be positive",
                self.loss_scale_px
            )));
        }
        if self.max_iterations == 0 {
            return Err(Error::invalid("refine max_iterations must be positive"));
        }
        if !(self.gradient_tol >= 0.0 && self.step_tol >= 0.0) {
            return Err(Error::invalid("refine tolerances must be non-negative"));
        }
        Ok(())
    }
}

/// Output of [`refine_pose`].
#[derive(Clone, Debug, PartialEq)]
pub struct RefineResult {
    pub pose: Pose,
    /// Covariance of (ω_x, ω_y, ω_z, t_x, t_y, t_z) — rotation (rad, camera axes, left
    /// perturbation) then translation (m) — as `σ̂²·(JᵀWJ)⁻¹` with `J` in pixels and `σ̂²` the
    /// weighted residual variance per coordinate.
    pub covariance: Matrix6<f64>,
    /// Final cost `½ Σ ρ(|rᵢ|²)` in pixels².
    pub final_cost: f64,
    /// Initial cost, same units.
    pub initial_cost: f64,
    pub iterations: usize,
    /// RMS reprojection error in pixels over the correspondences with non-zero weight.
    pub rms_px: f64,
    /// Correspondences with non-zero weight at the end.
    pub num_used: usize,
}

/// Residual and its Jacobian with respect to (ω, δt) for one correspondence. `None` behind the
/// camera.
#[inline]
pub fn residual_jacobian(
    pose: &PoseRt,
    x3: &Vector3<f64>,
    x2: &Vector2<f64>,
) -> Option<(Vector2<f64>, Matrix2x6<f64>)> {
    let p = pose.r * x3;
    let pc = p + pose.t;
    if !(pc.z > 1e-12) {
        return None;
    }
    let iz = 1.0 / pc.z;
    let u = pc.x * iz;
    let v = pc.y * iz;
    let r = Vector2::new(u - x2.x, v - x2.y);
    // dπ/dpc = [[1/z, 0, −u/z], [0, 1/z, −v/z]]; dpc/dω = −[p]ₓ; dpc/dt = I.
    let (a0, a2) = (iz, -u * iz);
    let (b1, b2) = (iz, -v * iz);
    // Rows of −[p]ₓ: [0, p_z, −p_y], [−p_z, 0, p_x], [p_y, −p_x, 0].
    let j = Matrix2x6::new(
        a2 * p.y,
        a0 * p.z - a2 * p.x,
        -a0 * p.y,
        a0,
        0.0,
        a2,
        -b1 * p.z + b2 * p.y,
        -b2 * p.x,
        b1 * p.x,
        0.0,
        b1,
        b2,
    );
    Some((r, j))
}

/// Core of the refinement, shared with the RANSAC estimators (normalised units).
pub(crate) struct RefineCore {
    pub pose: PoseRt,
    pub cost: f64,
    pub initial_cost: f64,
    pub iterations: usize,
    pub hessian: Matrix6<f64>,
    pub weighted_sq: f64,
    pub num_used: usize,
}

/// Robust cost of `pose`; points behind the camera cost the loss at `behind` (a large residual).
#[inline]
fn cost_of(pose: &PoseRt, xs: &[Vector2<f64>], xw: &[Vector3<f64>], loss: &Loss, tilt: Option<&TiltTerm>) -> f64 {
    let mut c = tilt.map_or(0.0, |g| g.loss.eval(g.residual(pose).norm_squared()).0);
    let behind = loss.eval(1e6 * loss.scale * loss.scale).0;
    for (x2, x3) in xs.iter().zip(xw) {
        let pc = pose.r * x3 + pose.t;
        if !(pc.z > 1e-12) {
            c += behind;
            continue;
        }
        let du = pc.x / pc.z - x2.x;
        let dv = pc.y / pc.z - x2.y;
        c += loss.eval(du * du + dv * dv).0;
    }
    0.5 * c
}

fn normal_equations(
    pose: &PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    loss: &Loss,
    tilt: Option<&TiltTerm>,
) -> (Matrix6<f64>, Vector6<f64>, f64, usize) {
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    if let Some(term) = tilt {
        let (r, j) = (term.residual(pose), term.jacobian(pose));
        let (_, w) = term.loss.eval(r.norm_squared());
        let jt = j.transpose();
        h.fixed_view_mut::<3, 3>(0, 0).copy_from(&(jt * j * w));
        g.fixed_view_mut::<3, 1>(0, 0).copy_from(&(jt * r * w));
    }
    let mut wsq = 0.0;
    let mut used = 0;
    for (x2, x3) in xs.iter().zip(xw) {
        let Some((r, j)) = residual_jacobian(pose, x3, x2) else {
            continue;
        };
        let s = r.norm_squared();
        let (_, w) = loss.eval(s);
        if w <= 0.0 {
            continue;
        }
        used += 1;
        wsq += w * s;
        let jt = j.transpose();
        h += (jt * j) * w;
        g += jt * r * w;
    }
    (h, g, wsq, used)
}

fn orthonormalise(r: &Matrix3<f64>) -> Matrix3<f64> {
    let q = UnitQuaternion::from_matrix_eps(r, 1e-14, 50, UnitQuaternion::identity());
    q.to_rotation_matrix().into_inner()
}

/// LM on normalised coordinates; `loss.scale` is in normalised units.
pub(crate) fn refine_core(
    init: &PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    loss: &Loss,
    max_iterations: usize,
    grad_tol: f64,
    step_tol: f64,
) -> RefineCore {
    refine_core_axis(init, xs, xw, loss, max_iterations, grad_tol, step_tol, None, None)
}

/// Maps the 6-DoF normal equations `(H, g)` onto `(δθ, δt)` when the rotation may only turn
/// about the camera-frame axis `u` (ω = δθ·u): `P = [[u, 0], [0, I₃]]`, `H₄ = PᵀHP`, `g₄ = Pᵀg`.
/// Returned as 6×6 / 6-vectors with the rotation block collapsed into entry 0 (entries 1, 2
/// unused) so the LM loop stays shared.
fn reduce_to_axis(
    h: &Matrix6<f64>,
    g: &Vector6<f64>,
    u: &Vector3<f64>,
) -> (Matrix6<f64>, Vector6<f64>) {
    let mut p = nalgebra::Matrix6::<f64>::zeros();
    p[(0, 0)] = u.x;
    p[(1, 0)] = u.y;
    p[(2, 0)] = u.z;
    for k in 3..6 {
        p[(k, k)] = 1.0;
    }
    let mut h4 = p.transpose() * h * p;
    let g4 = p.transpose() * g;
    // Entries 1 and 2 are free directions of the reduced problem: pin them with a unit diagonal
    // (their gradient is zero, so their step is zero).
    h4[(1, 1)] = 1.0;
    h4[(2, 2)] = 1.0;
    (h4, g4)
}

/// Squared reprojection error of world point `x` against normalised image point `xs` under `m`;
/// infinite behind the camera. Shared by the RANSAC estimators' scoring loops.
#[inline(always)]
pub(crate) fn reprojection_sq(m: &PoseRt, x: &Vector3<f64>, xs: &Vector2<f64>) -> f64 {
    let pz = m.r[(2, 0)] * x.x + m.r[(2, 1)] * x.y + m.r[(2, 2)] * x.z + m.t.z;
    if !(pz > 0.0) {
        return f64::INFINITY;
    }
    let px = m.r[(0, 0)] * x.x + m.r[(0, 1)] * x.y + m.r[(0, 2)] * x.z + m.t.x;
    let py = m.r[(1, 0)] * x.x + m.r[(1, 1)] * x.y + m.r[(1, 2)] * x.z + m.t.y;
    let iz = 1.0 / pz;
    let du = px * iz - xs.x;
    let dv = py * iz - xs.y;
    du * du + dv * dv
}

/// The final robust polish after RANSAC: refines `model` on the inliers with the user's loss
/// (`opts`, scale in pixels over `focal`), optionally about `yaw_axis` only, and re-selects the
/// inliers at `th_sq` (normalised units). The model is kept when fewer than `min_used`
/// correspondences survive the loss.
#[allow(clippy::too_many_arguments)]
pub(crate) fn polish_on_inliers(
    model: &mut PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    inliers: &mut [bool],
    stats: &mut super::ransac::RansacStats,
    opts: &RefineOptions,
    focal: f64,
    th_sq: f64,
    min_used: usize,
    yaw_axis: Option<&Vector3<f64>>,
) {
    let (ix, iw) = subset(xs, xw, |i| inliers[i]);
    let loss = Loss { kind: opts.loss, scale: opts.loss_scale_px / focal };
    let c = refine_core_axis(model, &ix, &iw, &loss, opts.max_iterations, opts.gradient_tol, opts.step_tol, yaw_axis, None);
    if c.num_used >= min_used {
        adopt(model, c.pose, xs, xw, th_sq, inliers, stats);
    }
    stats.refinements += 1;
}

/// The correspondences `keep` selects, as the two arrays a refit takes.
fn subset(xs: &[Vector2<f64>], xw: &[Vector3<f64>], keep: impl Fn(usize) -> bool) -> (Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
    (0..xs.len()).filter(|&i| keep(i)).map(|i| (xs[i], xw[i])).unzip()
}

/// Makes `pose` the model, with its inliers at `th_sq` into `inliers` and `stats`.
fn adopt(
    model: &mut PoseRt,
    pose: PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    th_sq: f64,
    inliers: &mut [bool],
    stats: &mut super::ransac::RansacStats,
) {
    *model = pose;
    let cnt = mark_inliers(model, xs, xw, th_sq, inliers);
    stats.num_inliers = cnt;
    stats.inlier_ratio = cnt as f64 / xs.len() as f64;
}

/// Inlier sets up to this size are grown by [`grow_inliers`]: one point's leverage on the pose is
/// about `1/n`, so beyond it a point more moves the pose by less than the noise (and each
/// candidate costs a refit).
pub(crate) const GROW_MAX_INLIERS: usize = 60;

/// After the final polish: a correspondence outside the threshold (within 4× of it) joins the
/// inliers when the refit on the inliers and it (`opts`' loss) brings it inside and lowers the
/// MSAC score `Σ min(r², th²)` over all points; candidates nearest first, at most eight, each
/// tried once. Why: with 10–20 inliers, LO can settle in a pose that leaves a true inlier out
/// (its residual beyond the threshold, where the truncated loss has no gradient) and it stays
/// out: on the pnp_problems sets such points had 0.1–0.7 px of noise and 6.5 px of residual, and
/// the pose was 3–7 cm from the least squares on all the true inliers. `yaw_axis` (unit, camera
/// frame) keeps the refits in 4 DoF as in [`refine_core_axis`]; a refit must use `min_used` points.
#[allow(clippy::too_many_arguments)]
pub(crate) fn grow_inliers(
    model: &mut PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    inliers: &mut [bool],
    stats: &mut super::ransac::RansacStats,
    opts: &RefineOptions,
    focal: f64,
    th_sq: f64,
    min_used: usize,
    yaw_axis: Option<&Vector3<f64>>,
) {
    let count = inliers.iter().filter(|&&b| b).count();
    if count < min_used || count > GROW_MAX_INLIERS {
        return;
    }
    // Only where the noise is well below the threshold (σ̂ per axis ≤ threshold / 3, σ̂ from the
    // inliers' residuals): there a true inlier beyond the threshold means the pose is off, while
    // at σ near the threshold such points are the noise's tail and the MSAC score, truncated
    // inside the noise, is no guide (at 2 px noise and 4 px it made 3 of 30 poses worse).
    let ss: f64 = (0..xs.len()).filter(|&i| inliers[i]).map(|i| reprojection_sq(model, &xw[i], &xs[i])).sum();
    if !(ss / (2.0 * count as f64) <= th_sq / 9.0) {
        return;
    }
    let msac = |m: &PoseRt| -> f64 {
        xs.iter().zip(xw).map(|(x, w)| reprojection_sq(m, w, x).min(th_sq)).sum()
    };
    let mut cands: Vec<(f64, usize)> = (0..xs.len())
        .filter(|&i| !inliers[i])
        .map(|i| (reprojection_sq(model, &xw[i], &xs[i]), i))
        .filter(|&(r, _)| r < 16.0 * th_sq)
        .collect();
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    cands.truncate(8);
    let loss = Loss { kind: opts.loss, scale: opts.loss_scale_px / focal };
    let mut score = msac(model);
    for &(_, c) in &cands {
        if inliers[c] {
            continue;
        }
        let (ix, iw) = subset(xs, xw, |i| inliers[i] || i == c);
        let r = refine_core_axis(model, &ix, &iw, &loss, opts.max_iterations, opts.gradient_tol, opts.step_tol, yaw_axis, None);
        stats.refinements += 1;
        if r.num_used < min_used || reprojection_sq(&r.pose, &xw[c], &xs[c]) >= th_sq {
            continue;
        }
        let s = msac(&r.pose);
        if s < score {
            score = s;
            adopt(model, r.pose, xs, xw, th_sq, inliers, stats);
            stats.model_score = s;
        }
    }
}

/// Sets `mask[i]` to whether point `i` reprojects within `th_sq` under `model`; returns the count.
fn mark_inliers(model: &PoseRt, xs: &[Vector2<f64>], xw: &[Vector3<f64>], th_sq: f64, mask: &mut [bool]) -> usize {
    let mut cnt = 0;
    for (i, flag) in mask.iter_mut().enumerate() {
        *flag = reprojection_sq(model, &xw[i], &xs[i]) < th_sq;
        cnt += *flag as usize;
    }
    cnt
}

/// [`refine_core`] with an optional rotation axis `yaw_axis` (unit, camera frame): when given,
/// only the rotation about that axis and the translation are refined (4 DoF), which keeps a
/// known gravity direction (the axis is world up in camera coordinates, `R·e_z`, which turning
/// about it leaves fixed), and an optional tilt prior term `tilt` (see [`super::gravity_prior`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn refine_core_axis(
    init: &PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    loss: &Loss,
    max_iterations: usize,
    grad_tol: f64,
    step_tol: f64,
    yaw_axis: Option<&Vector3<f64>>,
    tilt: Option<&TiltTerm>,
) -> RefineCore {
    let mut pose = PoseRt {
        r: orthonormalise(&init.r),
        t: init.t,
    };
    let mut cost = cost_of(&pose, xs, xw, loss, tilt);
    let initial_cost = cost;
    let mut mu = 1e-4;
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        let (h, g, _, used) = normal_equations(&pose, xs, xw, loss, tilt);
        let (h, g) = match yaw_axis {
            Some(u) => reduce_to_axis(&h, &g, u),
            None => (h, g),
        };
        if used < 3 || g.amax() < grad_tol {
            break;
        }
        let mut accepted = false;
        let mut small_step = false;
        for _ in 0..8 {
            let mut a = h;
            for k in 0..6 {
                a[(k, k)] += mu * h[(k, k)].max(1e-12);
            }
            let Some(ch) = a.cholesky() else {
                mu *= 10.0;
                continue;
            };
            let d = ch.solve(&(-g));
            let w = match yaw_axis {
                Some(u) => u * d[0],
                None => Vector3::new(d[0], d[1], d[2]),
            };
            let cand = PoseRt {
                r: Rotation3::from_scaled_axis(w).into_inner() * pose.r,
                t: pose.t + Vector3::new(d[3], d[4], d[5]),
            };
            let c = cost_of(&cand, xs, xw, loss, tilt);
            if c <= cost {
                let rel = (cost - c) / cost.max(1e-300);
                pose = cand;
                cost = c;
                mu = (mu * 0.1).max(1e-10);
                accepted = true;
                small_step = d.norm() < step_tol * (1.0 + pose.t.norm()) || rel < 1e-12;
                break;
            }
            mu *= 10.0;
        }
        if !accepted || small_step {
            break;
        }
    }
    let (h, _, wsq, used) = normal_equations(&pose, xs, xw, loss, tilt);
    RefineCore {
        pose,
        cost,
        initial_cost,
        iterations: it,
        hessian: h,
        weighted_sq: wsq,
        num_used: used,
    }
}

/// Unprojects pixels to normalised image coordinates (`x/z, y/z` of the bearing).
pub(crate) fn normalise_points(
    points2d_px: &[Vector2<f64>],
    camera: &Camera,
) -> Result<Vec<Vector2<f64>>> {
    let mut out = Vec::with_capacity(points2d_px.len());
    for (i, p) in points2d_px.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite()) {
            return Err(Error::invalid(format!(
                "2D point #{i} is not finite ({}, {})",
                p.x, p.y
            )));
        }
        let b = camera.unproject(p).ok_or_else(|| {
            Error::invalid(format!(
                "2D point #{i} ({}, {}) cannot be unprojected",
                p.x, p.y
            ))
        })?;
        if !(b.z > 1e-9) {
            return Err(Error::Unsupported(format!(
                "2D point #{i}: bearing at or beyond 90° from the axis"
            )));
        }
        out.push(Vector2::new(b.x / b.z, b.y / b.z));
    }
    Ok(out)
}

/// Checks that the 2D and 3D correspondences have equal lengths and finite 3D points.
pub(crate) fn check_correspondences(
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    min: usize,
) -> Result<()> {
    if points2d_px.len() != points3d.len() {
        return Err(Error::invalid(format!(
            "{} 2D points but {} 3D points",
            points2d_px.len(),
            points3d.len()
        )));
    }
    if points3d.len() < min {
        return Err(Error::Degenerate(format!(
            "{} correspondences, at least {min} needed",
            points3d.len()
        )));
    }
    for (i, p) in points3d.iter().enumerate() {
        if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
            return Err(Error::invalid(format!("3D point #{i} is not finite")));
        }
    }
    Ok(())
}

/// Refines `initial` on every correspondence by robust LM (see the module docs).
pub fn refine_pose(
    initial: &Pose,
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    opts: &RefineOptions,
) -> Result<RefineResult> {
    refine_pose_impl(initial, points2d_px, points3d, camera, opts, None)
}

/// [`refine_pose`] with a soft prior on the camera's tilt (an IMU's gravity; see
/// [`super::gravity_prior`]): the maximum a posteriori pose. The covariance is the posterior's,
/// `σ̂²·(JᵀWJ + J_gᵀJ_g)⁻¹`, so it is tighter in tilt where the prior adds information.
pub fn refine_pose_with_gravity(
    initial: &Pose,
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    opts: &RefineOptions,
    prior: &GravityPrior,
) -> Result<RefineResult> {
    prior.validate()?;
    refine_pose_impl(initial, points2d_px, points3d, camera, opts, Some(prior))
}

fn refine_pose_impl(
    initial: &Pose,
    points2d_px: &[Vector2<f64>],
    points3d: &[Vector3<f64>],
    camera: &Camera,
    opts: &RefineOptions,
    prior: Option<&GravityPrior>,
) -> Result<RefineResult> {
    opts.validate()?;
    check_correspondences(points2d_px, points3d, 3)?;
    if !initial.is_finite() {
        return Err(Error::invalid("initial pose is not finite"));
    }
    let xs = normalise_points(points2d_px, camera)?;
    let f = camera.mean_focal();
    let loss = Loss {
        kind: opts.loss,
        scale: opts.loss_scale_px / f,
    };
    // About the points' centroid (see `super::centring`); the tilt prior needs only R.
    let (centred_points, origin) = super::centring::centred(points3d);
    let points3d = &centred_points[..];
    let initial = super::centring::to_centred(initial, &origin);
    let init = PoseRt {
        r: initial.rotation(),
        t: initial.t,
    };
    let tilt = prior.map(|p| p.term(f));
    let core = refine_core_axis(
        &init,
        &xs,
        points3d,
        &loss,
        opts.max_iterations,
        opts.gradient_tol,
        opts.step_tol,
        None,
        tilt.as_ref(),
    );
    if core.num_used < 3 {
        return Err(Error::Degenerate(format!(
            "only {} correspondences in front of the camera with non-zero weight",
            core.num_used
        )));
    }
    let pose_centred = core.pose.to_pose()?;
    let pose = super::centring::from_centred(&pose_centred, &origin);
    let dof = (2 * core.num_used) as f64 - 6.0;
    let sigma2_px = if dof > 0.0 {
        core.weighted_sq * f * f / dof
    } else {
        f64::NAN
    };
    let h_px = core.hessian * (f * f);
    let covariance = match h_px.try_inverse() {
        Some(hi) => super::centring::covariance_from_centred(&(hi * sigma2_px), &pose_centred, &origin),
        None => {
            return Err(Error::Degenerate(
                "pose is not observable from these correspondences (singular normal equations)"
                    .into(),
            ))
        }
    };
    let rms_px = (core.weighted_sq / core.num_used.max(1) as f64).sqrt() * f;
    Ok(RefineResult {
        pose,
        covariance,
        final_cost: core.cost * f * f,
        initial_cost: core.initial_cost * f * f,
        iterations: core.iterations,
        rms_px,
        num_used: core.num_used,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::sampler::SplitMix64;

    #[test]
    fn jacobian_matches_finite_differences() {
        let pose = PoseRt {
            r: Rotation3::from_scaled_axis(Vector3::new(0.3, -0.2, 0.5)).into_inner(),
            t: Vector3::new(0.2, -0.1, 4.0),
        };
        let x3 = Vector3::new(0.7, -0.4, 1.3);
        let x2 = Vector2::new(0.1, 0.05);
        let (r0, j) = residual_jacobian(&pose, &x3, &x2).unwrap();
        let h = 1e-7;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let p = PoseRt {
                r: Rotation3::from_scaled_axis(Vector3::new(d[0], d[1], d[2])).into_inner()
                    * pose.r,
                t: pose.t + Vector3::new(d[3], d[4], d[5]),
            };
            let (r1, _) = residual_jacobian(&p, &x3, &x2).unwrap();
            let num = (r1 - r0) / h;
            for row in 0..2 {
                assert!(
                    (num[row] - j[(row, k)]).abs() < 1e-5,
                    "col {k} row {row}: {} vs {}",
                    num[row],
                    j[(row, k)]
                );
            }
        }
    }

    #[test]
    fn losses_are_consistent() {
        for kind in [
            LossKind::Trivial,
            LossKind::Huber,
            LossKind::Cauchy,
            LossKind::Truncated,
        ] {
            let l = Loss { kind, scale: 1.5 };
            for s in [0.1, 1.0, 2.0, 5.0, 30.0] {
                let (r, w) = l.eval(s);
                let h = 1e-6;
                let num = (l.eval(s + h).0 - l.eval(s - h).0) / (2.0 * h);
                if !(kind == LossKind::Truncated && (s - 2.25f64).abs() < 1e-3) {
                    assert!((num - w).abs() < 1e-5, "{kind:?} s={s}: {num} vs {w}");
                }
                assert!(r >= 0.0);
            }
        }
    }

    fn synthetic(
        n: usize,
        noise_px: f64,
        outliers: usize,
        seed: u64,
    ) -> (Pose, Camera, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let mut rng = SplitMix64::new(seed);
        let cam = Camera::pinhole(1000, 800, 700.0, 710.0, 500.0, 400.0).unwrap();
        let gt = Pose::new(
            UnitQuaternion::from_scaled_axis(Vector3::new(0.1, 0.5, -0.2)),
            Vector3::new(0.5, -0.3, 2.0),
        );
        let mut p2 = Vec::new();
        let mut p3 = Vec::new();
        for i in 0..n {
            let px = Vector2::new(rng.uniform() * 1000.0, rng.uniform() * 800.0);
            let b = cam.unproject(&px).unwrap();
            let pc = b / b.z * (3.0 + 20.0 * rng.uniform());
            p3.push(gt.inverse().transform(&pc));
            let mut q = px + Vector2::new(rng.normal(), rng.normal()) * noise_px;
            if i < outliers {
                q = Vector2::new(rng.uniform() * 1000.0, rng.uniform() * 800.0);
            }
            p2.push(q);
        }
        (gt, cam, p2, p3)
    }

    #[test]
    fn converges_from_a_perturbed_pose_with_every_loss() {
        let (gt, cam, p2, p3) = synthetic(200, 0.0, 0, 5);
        let init = Pose::new(
            gt.q * UnitQuaternion::from_scaled_axis(Vector3::new(0.02, -0.03, 0.01)),
            gt.t + Vector3::new(0.1, 0.05, -0.2),
        );
        for loss in [
            LossKind::Trivial,
            LossKind::Huber,
            LossKind::Cauchy,
            LossKind::Truncated,
        ] {
            let opts = RefineOptions {
                loss,
                loss_scale_px: 50.0,
                ..Default::default()
            };
            let r = refine_pose(&init, &p2, &p3, &cam, &opts).unwrap();
            assert!(
                r.pose.angle_deg_to(&gt) < 1e-9 && (r.pose.t - gt.t).norm() < 1e-9,
                "{loss:?}: {:?}",
                r.pose
            );
            assert!(r.rms_px < 1e-6);
        }
    }

    #[test]
    fn robust_losses_ignore_outliers_and_covariance_matches_noise() {
        let (gt, cam, p2, p3) = synthetic(400, 1.0, 60, 9);
        let init = Pose::new(
            gt.q * UnitQuaternion::from_scaled_axis(Vector3::new(0.002, -0.003, 0.001)),
            gt.t + Vector3::new(0.01, 0.005, -0.02),
        );
        let opts = RefineOptions {
            loss: LossKind::Cauchy,
            loss_scale_px: 2.0,
            ..Default::default()
        };
        let r = refine_pose(&init, &p2, &p3, &cam, &opts).unwrap();
        assert!(
            r.pose.angle_deg_to(&gt) < 0.05 && r.pose.center_dist_to(&gt) < 0.05,
            "{} {}",
            r.pose.angle_deg_to(&gt),
            r.pose.center_dist_to(&gt)
        );
        // Translation standard deviation is plausible (positive, small) and the matrix symmetric.
        for k in 0..6 {
            assert!(r.covariance[(k, k)] > 0.0 && r.covariance[(k, k)].sqrt() < 0.05);
        }
        assert!((r.covariance - r.covariance.transpose()).amax() < 1e-12);
    }

    /// A facade 30 m away seen straight on through a narrow lens: the tilt and the height are
    /// nearly interchangeable, so the image alone leaves the tilt loose.
    fn facade(seed: u64, noise_px: f64) -> (Pose, Camera, Vec<Vector2<f64>>, Vec<Vector3<f64>>) {
        let mut rng = SplitMix64::new(seed);
        let cam = Camera::pinhole(640, 480, 2000.0, 2000.0, 320.0, 240.0).unwrap();
        // Camera looking along world +X, up = world +Z (x_cam = −Y, y_cam = −Z, z_cam = X).
        let r = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        let q = UnitQuaternion::from_matrix(&r);
        let gt = Pose::new(q, Vector3::new(0.3, -1.5, 0.2));
        let (mut p2, mut p3) = (Vec::new(), Vec::new());
        for _ in 0..150 {
            let px = Vector2::new(rng.uniform() * 640.0, rng.uniform() * 480.0);
            let b = cam.unproject(&px).unwrap();
            let pc = b / b.z * (30.0 + 0.3 * (rng.uniform() - 0.5));
            p3.push(gt.inverse().transform(&pc));
            p2.push(px + Vector2::new(rng.normal(), rng.normal()) * noise_px);
        }
        (gt, cam, p2, p3)
    }

    fn tilt_deg(a: &Pose, b: &Pose) -> f64 {
        let (ua, ub) = (a.rotation() * Vector3::z(), b.rotation() * Vector3::z());
        ua.dot(&ub).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn a_gravity_prior_keeps_exact_data_exact_and_leaves_yaw_free() {
        let (gt, cam, p2, p3) = facade(3, 0.0);
        // The prior's rotation differs from the truth by a turn about world up only.
        let yawed = Pose::new(gt.q * UnitQuaternion::from_scaled_axis(Vector3::z() * 0.4), gt.t);
        let prior = GravityPrior { up_cam: yawed.rotation() * Vector3::z(), sigma_deg: 0.5, pixel_sigma_px: 1.0 };
        let init = Pose::new(gt.q * UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.02, 0.01)), gt.t + Vector3::new(0.2, -0.1, 0.1));
        let r = refine_pose_with_gravity(&init, &p2, &p3, &cam, &RefineOptions::default(), &prior).unwrap();
        assert!(r.pose.angle_deg_to(&gt) < 1e-9 && r.pose.center_dist_to(&gt) < 1e-9, "{} {}", r.pose.angle_deg_to(&gt), r.pose.center_dist_to(&gt));
        let bad = GravityPrior { up_cam: Vector3::zeros(), ..prior };
        assert!(refine_pose_with_gravity(&init, &p2, &p3, &cam, &RefineOptions::default(), &bad).is_err());
    }

    #[test]
    fn a_gravity_prior_fixes_the_tilt_the_image_leaves_loose() {
        let (mut free, mut held, mut free_m, mut held_m, mut cov_free, mut cov_held) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for seed in 0..12 {
            let (gt, cam, p2, p3) = facade(100 + seed, 2.0);
            let opts = RefineOptions::default();
            let a = refine_pose(&gt, &p2, &p3, &cam, &opts).unwrap();
            // A sensor 0.3° off the truth, stated as σ = 0.5°.
            let sensor = Pose::new(gt.q * UnitQuaternion::from_scaled_axis(Vector3::new(0.3f64.to_radians(), 0.0, 0.0)), gt.t);
            let prior = GravityPrior { up_cam: sensor.rotation() * Vector3::z(), sigma_deg: 0.5, pixel_sigma_px: 2.0 };
            let b = refine_pose_with_gravity(&gt, &p2, &p3, &cam, &opts, &prior).unwrap();
            free += tilt_deg(&a.pose, &gt);
            held += tilt_deg(&b.pose, &gt);
            free_m += a.pose.center_dist_to(&gt);
            held_m += b.pose.center_dist_to(&gt);
            cov_free += a.covariance[(0, 0)];
            cov_held += b.covariance[(0, 0)];
        }
        // The image alone: most of a degree of tilt (and decimetres of height); with the prior,
        // about the sensor's error.
        assert!(free / 12.0 > 0.6, "the problem is not ill-conditioned: {free}");
        assert!(held < 0.4 * free && held / 12.0 < 0.4, "tilt {free} -> {held}");
        assert!(held_m < 0.7 * free_m, "centre {free_m} -> {held_m}");
        // The posterior covariance is tighter about the camera's x axis (the tilt here).
        assert!(cov_held < 0.5 * cov_free, "{cov_free} -> {cov_held}");
    }

    #[test]
    fn a_gravity_prior_far_off_pulls_with_bounded_force() {
        // A sensor 10° off, stated as σ = 0.5° (20σ), on the loose facade: quadratic, the prior
        // would win (~8° off the truth); Huber beyond 2σ bounds its pull, and the image keeps
        // the tilt (0.54° off the truth on average, measured).
        let mut off = 0.0;
        for seed in 0..6 {
            let (gt, cam, p2, p3) = facade(200 + seed, 2.0);
            let sensor = Pose::new(gt.q * UnitQuaternion::from_scaled_axis(Vector3::new(10f64.to_radians(), 0.0, 0.0)), gt.t);
            let prior = GravityPrior { up_cam: sensor.rotation() * Vector3::z(), sigma_deg: 0.5, pixel_sigma_px: 2.0 };
            let b = refine_pose_with_gravity(&gt, &p2, &p3, &cam, &RefineOptions::default(), &prior).unwrap();
            off += tilt_deg(&b.pose, &gt) / 6.0;
        }
        assert!(off < 2.0, "mean tilt error {off}° with a prior 10° off");
    }

    #[test]
    fn bad_input_is_an_error() {
        let (gt, cam, p2, p3) = synthetic(20, 0.0, 0, 1);
        let o = RefineOptions::default();
        assert!(refine_pose(&gt, &p2[..5], &p3, &cam, &o).is_err());
        assert!(refine_pose(&gt, &p2[..2], &p3[..2], &cam, &o).is_err());
        let mut bad = p2.clone();
        bad[3].x = f64::NAN;
        assert!(refine_pose(&gt, &bad, &p3, &cam, &o).is_err());
        assert!(refine_pose(
            &gt,
            &p2,
            &p3,
            &cam,
            &RefineOptions {
                loss_scale_px: -1.0,
                ..o.clone()
            }
        )
        .is_err());
    }
}

/// Polish by EM on a two-part model of the residuals: inliers Gaussian with spread σ (2-D), outliers
/// uniform over the image (`area`, normalised units²). Each round weighs every point by its
/// posterior inlier probability, re-estimates σ (at most half the inlier `threshold`, so that wide,
/// structured outliers cannot widen the inlier model) and the inlier share, and
/// takes Gauss–Newton steps on the weighted squares: with Gaussian noise this converges to the
/// maximum-likelihood pose, and it keeps the inliers a hard threshold cuts off (13 % of them at a
/// threshold of 2σ), where a robust loss also down-weights the good ones. Starts from σ and the
/// share of the current inliers. The result is kept only when it loses at most 1 % of the inliers
/// (it must not trade support for likelihood) and is finite; then the mask and counts are updated.
/// With `yaw_axis` (unit, camera frame) the steps turn about that axis only (4 DoF: a known
/// gravity is kept, to rounding).
#[allow(clippy::too_many_arguments)]
pub(crate) fn polish_mixture(
    model: &mut PoseRt,
    xs: &[Vector2<f64>],
    xw: &[Vector3<f64>],
    inliers: &mut [bool],
    stats: &mut super::ransac::RansacStats,
    area: f64,
    threshold: f64,
    rounds: usize,
    yaw_axis: Option<&Vector3<f64>>,
) {
    let n = xs.len();
    let th_sq = threshold * threshold;
    let max_sigma = 0.5 * threshold;
    let mut sw = 0.0;
    let mut sws = 0.0;
    for i in 0..n {
        if inliers[i] {
            let s = reprojection_sq(model, &xw[i], &xs[i]);
            if s.is_finite() {
                sw += 1.0;
                sws += s;
            }
        }
    }
    if sw < 6.0 || !(sws > 0.0) || !(area > 0.0) || !(max_sigma > 0.0) {
        return;
    }
    let max_var = max_sigma * max_sigma;
    let mut var = (sws / (2.0 * sw)).min(max_var);
    let mut gamma = (sw / n as f64).clamp(1e-3, 1.0 - 1e-3);
    let mut w = vec![0.0; n];
    let mut pose = *model;
    // The 4-DoF step d = B·δ with B = [[axis, 0], [0, I]]: solve Bᵀ H B δ = −Bᵀ g.
    let basis = yaw_axis.map(|a| {
        let mut b = Matrix6x4::zeros();
        b.fixed_view_mut::<3, 1>(0, 0).copy_from(a);
        b.fixed_view_mut::<3, 3>(3, 1).fill_with_identity();
        b
    });
    for _ in 0..rounds {
        // E step: posterior inlier probabilities.
        let a = gamma / (2.0 * std::f64::consts::PI * var);
        let b = (1.0 - gamma) / area;
        let (mut sw, mut sws) = (0.0, 0.0);
        for i in 0..n {
            let s = reprojection_sq(&pose, &xw[i], &xs[i]);
            w[i] = if s.is_finite() {
                let g = a * (-0.5 * s / var).exp();
                g / (g + b)
            } else {
                0.0
            };
            sw += w[i];
            if w[i] > 0.0 {
                sws += w[i] * s;
            }
        }
        if sw < 6.0 {
            return;
        }
        // M step: spread and share, then the pose by weighted Gauss–Newton.
        var = (sws / (2.0 * sw)).clamp(1e-24, max_var);
        gamma = (sw / n as f64).clamp(1e-3, 1.0 - 1e-3);
        for _ in 0..3 {
            let mut h = Matrix6::zeros();
            let mut g = Vector6::zeros();
            for i in 0..n {
                if w[i] < 1e-6 {
                    continue;
                }
                let Some((r, j)) = residual_jacobian(&pose, &xw[i], &xs[i]) else {
                    continue;
                };
                let jt = j.transpose();
                h += (jt * j) * w[i];
                g += jt * r * w[i];
            }
            let d = match &basis {
                None => {
                    let Some(ch) = h.cholesky() else {
                        return;
                    };
                    ch.solve(&(-g))
                }
                Some(b) => {
                    let Some(ch) = (b.transpose() * h * b).cholesky() else {
                        return;
                    };
                    b * ch.solve(&(-(b.transpose() * g)))
                }
            };
            if !d.iter().all(|v| v.is_finite()) {
                return;
            }
            pose = PoseRt {
                r: Rotation3::from_scaled_axis(Vector3::new(d[0], d[1], d[2])).into_inner() * pose.r,
                t: pose.t + Vector3::new(d[3], d[4], d[5]),
            };
            if d.amax() < 1e-12 {
                break;
            }
        }
    }
    let pose = PoseRt { r: orthonormalise(&pose.r), t: pose.t };
    if !(pose.r.iter().all(|v| v.is_finite()) && pose.t.iter().all(|v| v.is_finite())) {
        return;
    }
    let mut mask = vec![false; n];
    let cnt = mark_inliers(&pose, xs, xw, th_sq, &mut mask);
    if (cnt as f64) < 0.99 * stats.num_inliers as f64 {
        return;
    }
    *model = pose;
    inliers.copy_from_slice(&mask);
    stats.num_inliers = cnt;
    stats.inlier_ratio = cnt as f64 / n as f64;
}
