//! One head of scaled dot-product attention, `softmax(s · Q·Kᵀ) · V` row by row, in f32 with
//! AVX2 + FMA: a tract op put in place of the chain tract's declutter leaves for it, a product
//! `mk,nk->mn`, an optional product by a scalar constant, a softmax over the last axis and a
//! product `mk,kn->mn` (each of LighterGlue's 24 attentions), with leading batch / head axes.
//!
//! Why: tract runs the chain as four nodes, writes the M × N probabilities (1 MB at 512 × 512)
//! and packs them again for the second product; at two threads the chain took ~1.4 ms per
//! attention against onnxruntime's ~0.8 ms (session 21 profiles). Here each block of [`RB`]
//! queries computes its scores into a scratch of `RB × N` floats that stays in L1 / L2, takes
//! the softmax in place and multiplies by V at once; blocks are split over tract's pool.
//!
//! Numerics: scores as tract's product (one FMA accumulator per score over the head dimension in
//! order, then the scalar product); `exp` a Cephes-style polynomial (relative error < 4e-7
//! against libm, 0 below e⁻⁸⁷·³); each output row is `Σⱼ eⱼ · Vⱼ` times `1 / Σⱼ eⱼ` rather than tract's normalised
//! probabilities times V, so results differ from tract's in the last bits.
//!
//! Preconditions (checked by [`substitute`], which leaves any other chain to tract): f32
//! operands of one rank r ≥ 2 with no quantisation, Q `[…, M, d]`, K `[…, N, d]`, V `[…, N, dv]`,
//! the r − 2 leading axes (batch, heads: LightGlue-ONNX models have 4 heads) in place and the same
//! in all three (no broadcasting), each head computed in turn; the softmax over the key axis; the
//! scores, the scalar product and the softmax each with the next node as their only successor;
//! an x86-64 CPU with AVX2 and FMA.
//! `RENDERLOC_TRACT_ATTENTION=1` keeps tract's chain (diagnosis, comparisons).

use super::conv3x3::{avx2_fma, contiguous, konst, on_pool, SendPtr};
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::einsum::EinSum;
use tract_onnx::tract_core::ops::nn::{Softmax, SoftmaxKind};

/// Queries per block: six rows broadcast against two vectors of keys or value columns (12
/// accumulators).
const RB: usize = 6;
/// Keys per score tile and value columns per output tile (two AVX vectors).
const KB: usize = 16;

/// The substituted attention; `scale` multiplies the scores before the softmax.
#[derive(Clone, Debug)]
pub(crate) struct Attention {
    scale: f32,
}

impl PartialEq for Attention {
    fn eq(&self, o: &Self) -> bool {
        self.scale.to_bits() == o.scale.to_bits()
    }
}
impl Eq for Attention {}

/// Shapes of one evaluation.
#[derive(Clone, Copy)]
struct Dims {
    m: usize,
    n: usize,
    d: usize,
    dv: usize,
    /// `n` rounded up to [`KB`] (the score rows' stride).
    np: usize,
    /// `dv` rounded up to [`KB`] (the packed V's width, whole tiles).
    dvp: usize,
}

impl Attention {
    /// `out` (`m × dv`) from `q` (`m × d`), `k` (`n × d`) and `v` (`n × dv`), all row-major;
    /// `n ≥ 1`. Query blocks are split over `threads` workers.
    fn compute(&self, q: &[f32], k: &[f32], v: &[f32], (m, n, d, dv): (usize, usize, usize, usize), out: &mut [f32], threads: usize, pool: Option<&rayon::ThreadPool>) {
        let dims = Dims { m, n, d, dv, np: n.div_ceil(KB) * KB, dvp: dv.div_ceil(KB) * KB };
        // Kᵀ by tiles of 16 keys, `[j / 16][c][j % 16]`, zero past the last key, and V by tiles
        // of 16 columns, `[c / 16][j][c % 16]`, zero past the last column: each tile's sweep
        // reads one contiguous run.
        let mut kt = vec![0f32; d * dims.np];
        for (j, row) in k.chunks_exact(d).enumerate() {
            let tile = &mut kt[(j / KB) * KB * d..];
            for (c, &x) in row.iter().enumerate() {
                tile[c * KB + j % KB] = x;
            }
        }
        let mut vt = vec![0f32; n * dims.dvp];
        for (j, row) in v.chunks_exact(dv).enumerate() {
            for (c, &x) in row.iter().enumerate() {
                vt[((c / KB) * n + j) * KB + c % KB] = x;
            }
        }
        let (kt, vp) = (&kt[..], &vt[..]);
        let out_ptr = SendPtr(out.as_mut_ptr());
        let blocks = m.div_ceil(RB);
        let chunks = if threads > 1 { (2 * threads).min(blocks) } else { 1 };
        let part = |c: usize| {
            let out_ptr = &out_ptr;
            let mut scores = vec![0f32; RB * dims.np];
            for b in (c * blocks / chunks)..((c + 1) * blocks / chunks) {
                // SAFETY: AVX2 and FMA were detected at substitution; blocks write disjoint
                // output rows, each block in one chunk; every access stays inside the slices
                // sized above (see `block`).
                unsafe { self.block(q, kt, vp, dims, b * RB, &mut scores, out_ptr.0) };
            }
        };
        match pool {
            Some(p) if chunks > 1 => p.install(|| {
                use rayon::prelude::*;
                (0..chunks).into_par_iter().for_each(part)
            }),
            _ => (0..chunks).for_each(part),
        }
    }

    /// Queries `i0..i0 + RB` (rows past `m` repeat the last one and are not written): scores into
    /// `scores` (`RB × np`), their softmax in place, then the output rows.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block(&self, q: &[f32], kt: &[f32], vp: &[f32], dm: Dims, i0: usize, scores: &mut [f32], out: *mut f32) {
        use std::arch::x86_64::*;
        let Dims { m, n, d, dv, np, dvp } = dm;
        let zero = _mm256_setzero_ps();
        let mut rows = [std::ptr::null::<f32>(); RB];
        for (r, p) in rows.iter_mut().enumerate() {
            *p = q.as_ptr().add((i0 + r).min(m - 1) * d);
        }
        let s = scores.as_mut_ptr();
        for jt in (0..np).step_by(KB) {
            let mut t = [0f32; RB * KB];
            tile(rows, kt.as_ptr().add(jt * d), d, &mut t);
            for r in 0..RB {
                for (l, &x) in t[r * KB..(r + 1) * KB].iter().enumerate() {
                    *s.add(r * np + jt + l) = x * self.scale;
                }
            }
        }
        // Softmax of each row in place (unnormalised: exp(s − max)); padding keys give 0.
        let mut inv = [0f32; RB];
        for (r, inv) in inv.iter_mut().enumerate() {
            let row = s.add(r * np);
            for j in n..np {
                *row.add(j) = f32::NEG_INFINITY;
            }
            let mut mx = _mm256_set1_ps(f32::NEG_INFINITY);
            for j in (0..np).step_by(8) {
                mx = _mm256_max_ps(mx, _mm256_loadu_ps(row.add(j)));
            }
            let max = _mm256_set1_ps(hmax(mx));
            let mut sum = zero;
            for j in (0..np).step_by(8) {
                let e = exp(_mm256_sub_ps(_mm256_loadu_ps(row.add(j)), max));
                _mm256_storeu_ps(row.add(j), e);
                sum = _mm256_add_ps(sum, e);
            }
            *inv = 1.0 / hsum(sum);
        }
        // Output tiles: Σⱼ eⱼ · V[j][c..c + 16] over the real keys, times 1 / Σⱼ eⱼ.
        let mut prows = [std::ptr::null::<f32>(); RB];
        for (r, p) in prows.iter_mut().enumerate() {
            *p = s.add(r * np);
        }
        for ct in (0..dvp).step_by(KB) {
            let mut t = [0f32; RB * KB];
            tile(prows, vp.as_ptr().add(ct * n), n, &mut t);
            let width = KB.min(dv - ct);
            for r in 0..RB.min(m - i0) {
                let dst = out.add((i0 + r) * dv + ct);
                for (l, &x) in t[r * KB..r * KB + width].iter().enumerate() {
                    *dst.add(l) = x * inv[r];
                }
            }
        }
    }
}

/// The 6 × 16 product tile `t[r][l] = Σᵢ a[r][i] · b[i][l]` over `len` steps: `a` six rows of
/// `len` floats, `b` `len` rows of 16 contiguous floats. One FMA accumulator per output, in
/// order of `i`.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn tile(a: [*const f32; RB], b: *const f32, len: usize, t: &mut [f32; RB * KB]) {
    use std::arch::x86_64::*;
    let zero = _mm256_setzero_ps();
    // Named accumulators, not an array: an indexed array was spilled to the stack (conv3x3).
    let (mut c00, mut c01, mut c10, mut c11, mut c20, mut c21) = (zero, zero, zero, zero, zero, zero);
    let (mut c30, mut c31, mut c40, mut c41, mut c50, mut c51) = (zero, zero, zero, zero, zero, zero);
    let [a0, a1, a2, a3, a4, a5] = a;
    let mut bp = b;
    for i in 0..len {
        let (b0, b1) = (_mm256_loadu_ps(bp), _mm256_loadu_ps(bp.add(8)));
        macro_rules! row {
            ($a:ident, $lo:ident, $hi:ident) => {
                let x = _mm256_broadcast_ss(&*$a.add(i));
                $lo = _mm256_fmadd_ps(x, b0, $lo);
                $hi = _mm256_fmadd_ps(x, b1, $hi);
            };
        }
        row!(a0, c00, c01);
        row!(a1, c10, c11);
        row!(a2, c20, c21);
        row!(a3, c30, c31);
        row!(a4, c40, c41);
        row!(a5, c50, c51);
        bp = bp.add(KB);
    }
    let p = t.as_mut_ptr();
    for (r, (lo, hi)) in [(c00, c01), (c10, c11), (c20, c21), (c30, c31), (c40, c41), (c50, c51)].into_iter().enumerate() {
        _mm256_storeu_ps(p.add(r * KB), lo);
        _mm256_storeu_ps(p.add(r * KB + 8), hi);
    }
}

/// Largest of the eight lanes.
#[target_feature(enable = "avx2,fma")]
unsafe fn hmax(v: std::arch::x86_64::__m256) -> f32 {
    let mut l = [0f32; 8];
    std::arch::x86_64::_mm256_storeu_ps(l.as_mut_ptr(), v);
    l.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}

/// Sum of the eight lanes.
#[target_feature(enable = "avx2,fma")]
unsafe fn hsum(v: std::arch::x86_64::__m256) -> f32 {
    let mut l = [0f32; 8];
    std::arch::x86_64::_mm256_storeu_ps(l.as_mut_ptr(), v);
    l.iter().sum()
}

/// `eˣ` per lane for `x ≤ 0` (Cephes `expf`: `x = n·ln 2 + r`, a degree-5 polynomial in `r`
/// times `2ⁿ`); lanes below −87.3 (where `2ⁿ` would leave the normal range) and −∞ give 0, NaN
/// stays NaN (so a NaN score makes its row NaN, as in tract's softmax).
#[target_feature(enable = "avx2,fma")]
unsafe fn exp(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let x_in = x;
    let lo = _mm256_set1_ps(-87.3);
    let live = _mm256_cmp_ps::<_CMP_GE_OQ>(x, lo);
    let x = _mm256_max_ps(x, lo);
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(x, _mm256_set1_ps(std::f32::consts::LOG2_E)));
    // r = x − n·ln 2 in two parts, so that r keeps its low bits.
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693_359_4), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.121_944_4e-4), r);
    let mut p = _mm256_set1_ps(1.987_569_1e-4);
    for c in [1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 0.166_666_65, 0.5] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    let y = _mm256_fmadd_ps(_mm256_mul_ps(p, r), r, _mm256_add_ps(r, _mm256_set1_ps(1.0)));
    let pow2 = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127))));
    let e = _mm256_and_ps(_mm256_mul_ps(y, pow2), live);
    _mm256_blendv_ps(e, x_in, _mm256_cmp_ps::<_CMP_UNORD_Q>(x_in, x_in))
}

impl Op for Attention {
    fn name(&self) -> StaticName {
        "AttentionAvx2".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("scale {}", self.scale)])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    op_as_typed_op!();
}

impl EvalOp for Attention {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let (q, k, v) = args_3!(inputs);
        let r = q.rank();
        let ok = |x: &TValue| x.datum_type() == f32::datum_type() && x.rank() == r;
        ensure!(r >= 2 && ok(&k) && ok(&v), "AttentionAvx2: Q, K, V must be f32 of one rank ≥ 2");
        let (qs, ks, vs) = (q.shape(), k.shape(), v.shape());
        let (m, d, n, dv) = (qs[r - 2], qs[r - 1], ks[r - 2], vs[r - 1]);
        ensure!(
            ks[r - 1] == d && vs[r - 2] == n && d > 0 && qs[..r - 2] == ks[..r - 2] && qs[..r - 2] == vs[..r - 2],
            "AttentionAvx2: Q {qs:?}, K {ks:?}, V {vs:?} do not fit"
        );
        ensure!(n > 0 || m == 0, "AttentionAvx2: a softmax over zero keys");
        let heads: usize = qs[..r - 2].iter().product();
        let mut out = vec![0f32; heads * m * dv];
        if m > 0 && dv > 0 {
            let (q, k, v) = (contiguous(&q)?, contiguous(&k)?, contiguous(&v)?);
            // Leading axes (batch, heads) one after the other, each split over the pool.
            for (h, o) in out.chunks_exact_mut(m * dv).enumerate() {
                let (q, k, v) = (&q[h * m * d..][..m * d], &k[h * n * d..][..n * d], &v[h * n * dv..][..n * dv]);
                on_pool(|threads, pool| self.compute(q, k, v, (m, n, d, dv), o, threads, pool));
            }
        }
        let shape: TVec<usize> = qs[..r - 1].iter().copied().chain([dv]).collect();
        let out = tract_ndarray::ArrayD::from_shape_vec(tract_ndarray::IxDyn(&shape), out)?;
        Ok(tvec!(out.into_tensor().into_tvalue()))
    }
}

impl TypedOp for Attention {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let r = inputs.first().map(|f| f.rank()).unwrap_or(0);
        ensure!(inputs.len() == 3 && r >= 2 && inputs.iter().all(|f| f.rank() == r));
        let q = &inputs[0].shape;
        let shape: TVec<TDim> = q.iter().take(r - 1).cloned().chain([inputs[2].shape[r - 1].clone()]).collect();
        Ok(tvec!(TypedFact::dt_shape(f32::datum_type(), shape)))
    }

    fn cost(&self, inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        let (q, k, v) = (&inputs[0].shape, &inputs[1].shape, &inputs[2].shape);
        let r = q.rank();
        let heads: TDim = q.iter().take(r - 2).cloned().product();
        Ok(tvec!((Cost::FMA(f32::datum_type()), heads * &q[r - 2] * &k[r - 2] * (q[r - 1].clone() + &v[r - 1]))))
    }

    as_op!();
}

/// Whether this machine runs the kernel and the caller did not ask for tract's chain.
fn enabled() -> bool {
    std::env::var("RENDERLOC_TRACT_ATTENTION").map(|v| v != "1").unwrap_or(true) && avx2_fma()
}

/// Whether `axes` is a product of two rank-`r` operands over their last two axes,
/// `out[…][i][j] = Σ_c a[…][i][c] · b[…][c][j]` (or `b[…][j][c]` when `b_transposed`), the
/// `r − 2` leading axes in place in both and in the output (batch, heads).
fn is_matmul(axes: &AxesMapping, b_transposed: bool, r: usize) -> bool {
    if r < 2 || axes.input_count() != 2 || axes.iter_all_axes().count() != r + 1 {
        return false;
    }
    let (i, c) = (r - 2, r - 1);
    let (bj, bc) = if b_transposed { (i, c) } else { (c, i) };
    let mut want: Vec<(Vec<usize>, Vec<usize>, Vec<usize>)> = (0..i).map(|p| (vec![p], vec![p], vec![p])).collect();
    want.extend([(vec![i], vec![], vec![i]), (vec![], vec![bj], vec![c]), (vec![c], vec![bc], vec![])]);
    want.iter().all(|w| {
        axes.iter_all_axes().any(|a| {
            a.inputs.len() == 2
                && a.outputs.len() == 1
                && (a.inputs[0].as_slice(), a.inputs[1].as_slice(), a.outputs[0].as_slice())
                    == (w.0.as_slice(), w.1.as_slice(), w.2.as_slice())
        })
    })
}

/// An f32 product with no quantisation on `node`, with two inputs.
fn plain_einsum(node: &TypedNode) -> Option<&EinSum> {
    let e = node.op_as::<EinSum>()?;
    (e.q_params.is_none() && e.operating_dt == f32::datum_type() && node.inputs.len() == 2).then_some(e)
}

/// The substitute for `node` if it is the value product of an attention chain: the op and its
/// Q, K, V outlets.
fn candidate(model: &TypedModel, node: &TypedNode) -> Option<(Attention, [OutletId; 3])> {
    let single = |n: &TypedNode| n.outputs.len() == 1 && n.outputs[0].successors.len() == 1;
    let r = node.outputs.first()?.fact.rank();
    if !is_matmul(&plain_einsum(node)?.axes, false, r) {
        return None;
    }
    let sm_node = model.node(node.inputs[0].node);
    let sm = sm_node.op_as::<Softmax>()?;
    if sm.kind != SoftmaxKind::Softmax || sm.quant_output_dt.is_some() || sm.axes.as_slice() != [r - 1] || !single(sm_node) {
        return None;
    }
    // An optional product by a scalar constant between the scores and the softmax.
    let mut pre = model.node(sm_node.inputs[0].node);
    let mut scale = 1.0f32;
    if pre.op_as::<TypedBinOp>().is_some_and(|b| b.0.name() == "Mul") && pre.inputs.len() == 2 && single(pre) {
        let (c, x) = match (konst(model, pre.inputs[0]), konst(model, pre.inputs[1])) {
            (None, Some(c)) => (c, pre.inputs[0]),
            (Some(c), None) => (c, pre.inputs[1]),
            _ => return None,
        };
        if c.len() != 1 || model.outlet_fact(x).ok()?.shape != pre.outputs[0].fact.shape {
            return None;
        }
        scale = c[0];
        pre = model.node(x.node);
    }
    if !is_matmul(&plain_einsum(pre)?.axes, true, r) || !single(pre) {
        return None;
    }
    let io = [pre.inputs[0], pre.inputs[1], node.inputs[1]];
    let facts: Vec<&TypedFact> = io.iter().map(|o| model.outlet_fact(*o).ok()).collect::<Option<_>>()?;
    if facts.iter().any(|f| f.datum_type != f32::datum_type() || f.rank() != r) {
        return None;
    }
    let (q, k, v) = (&facts[0].shape, &facts[1].shape, &facts[2].shape);
    // No broadcasting: the leading axes are the same in Q, K and V.
    let out: TVec<TDim> = q.iter().take(r - 1).cloned().chain([v[r - 1].clone()]).collect();
    if q[r - 1] != k[r - 1] || k[r - 2] != v[r - 2] || q[..r - 2] != k[..r - 2] || q[..r - 2] != v[..r - 2] || node.outputs[0].fact.shape.dims() != out.as_slice() {
        return None;
    }
    Some((Attention { scale }, io))
}

/// Puts [`Attention`] in place of every attention chain it covers; returns how many. A no-op
/// where the CPU lacks AVX2 / FMA.
pub(crate) fn substitute(model: &mut TypedModel) -> TractResult<usize> {
    if !enabled() {
        return Ok(0);
    }
    let mut count = 0;
    for id in model.eval_order()? {
        let node = model.node(id);
        let Some((op, io)) = candidate(model, node) else { continue };
        let mut patch = TypedModelPatch::default();
        let taps = io.iter().map(|o| patch.tap_model(model, *o)).collect::<TractResult<TVec<_>>>()?;
        let y = patch.wire_node(format!("{}.attention", node.name), op, &taps)?[0];
        patch.shunt_outside(model, OutletId::new(id, 0), y)?;
        patch.apply(model)?;
        count += 1;
    }
    Ok(count)
}

#[cfg(test)]
mod tests {
    use super::super::runtime::testing::{converted_model, uniform};
    use super::*;
    use crate::estimate::sampler::SplitMix64;

    /// f64 reference: softmax(scale · Q·Kᵀ) · V.
    fn reference(q: &[f32], k: &[f32], v: &[f32], (m, n, d, dv): (usize, usize, usize, usize), scale: f32) -> Vec<f32> {
        let mut out = vec![0f32; m * dv];
        for i in 0..m {
            let s: Vec<f64> = (0..n)
                .map(|j| (0..d).map(|c| q[i * d + c] as f64 * k[j * d + c] as f64).sum::<f64>() * scale as f64)
                .collect();
            let mx = s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let e: Vec<f64> = s.iter().map(|x| (x - mx).exp()).collect();
            let sum: f64 = e.iter().sum();
            for c in 0..dv {
                out[i * dv + c] = ((0..n).map(|j| e[j] * v[j * dv + c] as f64).sum::<f64>() / sum) as f32;
            }
        }
        out
    }

    #[test]
    fn matches_the_reference_on_tails_and_both_paths() {
        if !enabled() {
            return; // nothing substituted on this CPU
        }
        let mut rng = SplitMix64::new(11);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("pool");
        // Query counts off the block of 6, key counts off the tile of 16, value widths off the
        // tile (20, 5) and on it (96), one key, one query; the large scale makes peaked rows.
        let cases = [(512, 512, 96, 96, 0.102), (7, 13, 5, 20, 1.0), (1, 1, 3, 5, 0.5), (37, 50, 96, 96, 3.0), (6, 16, 16, 16, 0.25)];
        for (m, n, d, dv, scale) in cases {
            let q = uniform(&mut rng, m * d, -2.0, 2.0);
            let k = uniform(&mut rng, n * d, -2.0, 2.0);
            let v = uniform(&mut rng, n * dv, -0.5, 0.5);
            let want = reference(&q, &k, &v, (m, n, d, dv), scale);
            let op = Attention { scale };
            for threads in [1, 2] {
                // NaN first: every output must be written.
                let mut out = vec![f32::NAN; m * dv];
                op.compute(&q, &k, &v, (m, n, d, dv), &mut out, threads, Some(&pool));
                let err = out.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                // Scores of up to ~500 carry f32 rounding of ~3e-5 into the exponent.
                assert!(err <= 1e-5, "{m}×{n}, d {d}, dv {dv}, {threads} threads: max |Δ| {err}");
            }
        }
    }

    /// NaN propagates as through tract's softmax: a NaN query makes its row NaN, a NaN key
    /// (one NaN score in every row) makes every row NaN, rather than dropping out of the sum.
    #[test]
    fn nan_scores_propagate() {
        if !enabled() {
            return;
        }
        let (m, n, d, dv) = (8, 20, 4, 3);
        let q: Vec<f32> = (0..m * d).map(|i| (i % 5) as f32 * 0.1).collect();
        let k: Vec<f32> = (0..n * d).map(|i| (i % 7) as f32 * 0.1).collect();
        let v: Vec<f32> = (0..n * dv).map(|i| (i % 3) as f32).collect();
        let run = |q: &[f32], k: &[f32]| {
            let mut out = vec![0f32; m * dv];
            Attention { scale: 1.0 }.compute(q, k, &v, (m, n, d, dv), &mut out, 1, None);
            out
        };
        let mut qn = q.clone();
        qn[2 * d + 1] = f32::NAN;
        for (i, row) in run(&qn, &k).chunks(dv).enumerate() {
            assert!(if i == 2 { row.iter().all(|x| x.is_nan()) } else { row.iter().all(|x| x.is_finite()) }, "row {i}: {row:?}");
        }
        let mut kn = k.clone();
        kn[5 * d] = f32::NAN;
        assert!(run(&q, &kn).iter().all(|x| x.is_nan()));
    }

    #[test]
    fn exp_is_close_to_libm_and_zero_far_below() {
        if !avx2_fma() {
            return;
        }
        use std::arch::x86_64::*;
        let xs: Vec<f32> = (0..4000).map(|i| -(i as f32) * 0.0219).chain([0.0, -87.0, -90.0, f32::NEG_INFINITY, f32::NAN]).collect();
        for x in xs {
            // SAFETY: AVX2 and FMA are present (checked above).
            let got = unsafe {
                let mut l = [0f32; 8];
                _mm256_storeu_ps(l.as_mut_ptr(), exp(_mm256_set1_ps(x)));
                l[0]
            };
            let want = (x as f64).exp();
            if x.is_nan() {
                assert!(got.is_nan(), "exp(NaN) = {got}");
            } else if x < -87.3 {
                assert_eq!(got, 0.0, "exp({x})");
            } else {
                assert!(((got as f64 - want) / want).abs() < 4e-7, "exp({x}) = {got}, want {want}");
            }
        }
    }

    /// A multi-head chain, as LightGlue-ONNX models have (batch 2 × 3 heads, Q·Kᵀ scaled, softmax
    /// over the keys, times V), wired in tract, substituted and not: one substitution, the same
    /// outputs; with the softmax over the other axis, none.
    #[test]
    fn substitutes_a_multi_head_chain_and_only_that() {
        if !enabled() {
            return;
        }
        use tract_onnx::tract_core::ops::math::mul;
        let (b, h, m, n, d, dv) = (2, 3, 11, 29, 8, 12);
        let build = |softmax_axis: usize| -> TypedModel {
            let mut g = TypedModel::default();
            let q = g.add_source("q", f32::fact([b, h, m, d])).expect("q");
            let k = g.add_source("k", f32::fact([b, h, n, d])).expect("k");
            let v = g.add_source("v", f32::fact([b, h, n, dv])).expect("v");
            let qk = EinSum::new("bhmk,bhnk->bhmn".parse().expect("axes"), f32::datum_type());
            let s = g.wire_node("qk", qk, &[q, k]).expect("qk")[0];
            let c = g.add_const("scale", tensor4(&[[[[0.35f32]]]])).expect("const");
            let s = g.wire_node("scaled", mul(), &[s, c]).expect("mul")[0];
            let sm = Softmax { axes: tvec![softmax_axis], quant_output_dt: None, kind: SoftmaxKind::Softmax };
            let p = g.wire_node("softmax", sm, &[s]).expect("softmax")[0];
            let pv = EinSum::new("bhmn,bhnd->bhmd".parse().expect("axes"), f32::datum_type());
            let o = g.wire_node("pv", pv, &[p, v]).expect("pv")[0];
            g.select_output_outlets(&[o]).expect("outputs");
            g.into_decluttered().expect("declutter")
        };
        let mut rng = SplitMix64::new(9);
        let mut rnd = |len: usize| uniform(&mut rng, len, -1.5, 1.5);
        let data = [(rnd(b * h * m * d), [b, h, m, d]), (rnd(b * h * n * d), [b, h, n, d]), (rnd(b * h * n * dv), [b, h, n, dv])];
        let run = |g: TypedModel| {
            let plan = g.into_optimized().and_then(|g| g.into_runnable()).expect("plan");
            let x = data.iter().map(|(v, s)| Tensor::from_shape(s, v).expect("tensor").into_tvalue()).collect();
            let y = plan.run(x).expect("run");
            assert_eq!(y[0].shape(), [b, h, m, dv]);
            super::super::runtime::floats("y", &y[0]).expect("f32").1.to_vec()
        };
        let theirs = build(3);
        let mut ours = theirs.clone();
        assert_eq!(substitute(&mut ours).expect("substitute"), 1);
        let (a, o) = (run(theirs), run(ours));
        let diff = a.iter().zip(&o).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(diff <= 1e-5, "outputs differ by {diff}");
        let mut other_axis = build(2);
        assert_eq!(substitute(&mut other_axis).expect("substitute"), 0);
    }

    /// The converted LighterGlue (`make models`), substituted and not, on random keypoints and
    /// descriptors: all 24 attentions are ours and the log-scores agree.
    #[test]
    fn substituted_lighterglue_gives_tract_s_scores() {
        if !enabled() {
            return;
        }
        let path = converted_model("xfeat_lighterglue.onnx");
        let (m, n) = (45, 70);
        let mut model = super::super::runtime::load_onnx(&path).expect("load");
        for (i, shape) in [[1, m, 2], [1, n, 2], [1, m, 64], [1, n, 64]].iter().enumerate() {
            model = model.with_input_fact(i, f32::fact(shape).into()).expect("fact");
        }
        let typed = model.into_typed().and_then(|m| m.into_decluttered()).expect("typed");
        let mut ours = typed.clone();
        assert_eq!(substitute(&mut ours).expect("substitute"), 24);
        let mut rng = SplitMix64::new(5);
        let mut rnd = |len: usize, norm: bool| {
            let mut v = uniform(&mut rng, len, -0.5, 0.5);
            if norm {
                for d in v.chunks_mut(64) {
                    let l = d.iter().map(|x| x * x).sum::<f32>().sqrt();
                    d.iter_mut().for_each(|x| *x /= l);
                }
            }
            v
        };
        let inputs = [(rnd(2 * m, false), [1, m, 2]), (rnd(2 * n, false), [1, n, 2]), (rnd(64 * m, true), [1, m, 64]), (rnd(64 * n, true), [1, n, 64])];
        let run = |model: TypedModel| {
            let plan = model.into_optimized().and_then(|m| m.into_runnable()).expect("plan");
            let x = inputs.iter().map(|(d, s)| Tensor::from_shape(s, d).expect("tensor").into_tvalue()).collect();
            plan.run(x).expect("run")
        };
        let (a, b) = (run(typed), run(ours));
        let (a, b) = (super::super::runtime::floats("a", &a[0]).expect("f32").1, super::super::runtime::floats("b", &b[0]).expect("f32").1);
        assert_eq!(a.len(), (m + 1) * (n + 1));
        // Log-probabilities: compared as probabilities, where their rounding matters.
        let d = a.iter().zip(b).map(|(x, y)| (x.exp() - y.exp()).abs()).fold(0f32, f32::max);
        // tract against onnxruntime: 1.6e-4 on the bench's pair.
        assert!(a.len() == b.len() && d <= 5e-5, "probabilities differ by {d}");
    }
}

