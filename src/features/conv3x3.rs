//! A 3×3, stride-1, zero-padded convolution of one NCHW f32 image with its bias and an optional
//! ReLU, computed directly with AVX2 + FMA: a tract op put in place of tract's own convolution
//! where tract would run it as lazy im2col + a matrix product (≥ 16 input channels).
//!
//! Why: at two threads those products ran at about half of onnxruntime's speed on the XFeat
//! backbone's 24- and 64-channel layers (session 20: taking the five such layers out of the
//! graph cut tract's time by ~2× what it cut onnxruntime's), while the rest of tract's plan is
//! kept. A block of 16 outputs × 6 output channels is held in 12 AVX registers; the 9 taps × input
//! channels stream through them with one broadcast weight per channel, over a zero-bordered copy
//! of the input so that no tap needs a bounds test. Each output keeps the order of tract's own
//! product (one accumulator over input channel, then tap, with FMA; bias, then ReLU), so the
//! results are the same bits (checked on the XFeat backbone at 640×480).
//!
//! Preconditions (checked by [`substitute`], which leaves any other convolution to tract): kernel
//! 3×3 OIHW, group 1, dilation 1, stride 1, padding 1 on every side, batch 1, f32, ≥ 16 input
//! channels, constant weights and bias, an x86-64 CPU with AVX2 and FMA (the module is built for
//! x86-64 only; elsewhere every convolution stays tract's). Stride 2 was tried (the
//! same loop over the input's four parity phases) and left to tract: no faster end to end.
//! `RENDERLOC_TRACT_CONV=1` keeps tract's convolution everywhere (diagnosis, comparisons).

use std::cell::RefCell;
use std::sync::Arc;
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::cnn::{Conv, KernelFormat, PaddingSpec};
use tract_onnx::tract_core::ops::nn::DataFormat;

/// Output channels per register block.
const CB: usize = 6;
/// Outputs along a row per register block (two AVX vectors).
const XB: usize = 16;

/// The substituted convolution. Weights are packed once, at substitution, per block of [`CB`]
/// output channels as `[block][ci][tap][CB]` (zeros past the last channel).
#[derive(Clone)]
pub(crate) struct Conv3x3 {
    cin: usize,
    cout: usize,
    /// Input (and output) height and width.
    h: usize,
    w: usize,
    relu: bool,
    packed: Arc<Vec<f32>>,
    bias: Arc<Vec<f32>>,
}

impl std::fmt::Debug for Conv3x3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Conv3x3({}→{}, {}×{}, relu {})", self.cin, self.cout, self.h, self.w, self.relu)
    }
}

impl PartialEq for Conv3x3 {
    fn eq(&self, o: &Self) -> bool {
        (self.cin, self.cout, self.h, self.w, self.relu) == (o.cin, o.cout, o.h, o.w, o.relu)
            && self.packed == o.packed
            && self.bias == o.bias
    }
}
impl Eq for Conv3x3 {}

impl Conv3x3 {
    /// From OIHW weights `(cout, cin, 3, 3)` and a bias of `cout`.
    fn new(cin: usize, cout: usize, (h, w): (usize, usize), weights: &[f32], bias: &[f32], relu: bool) -> Option<Self> {
        if weights.len() != cout * cin * 9 || bias.len() != cout || cin == 0 || cout == 0 || h == 0 || w == 0 {
            return None;
        }
        let blocks = cout.div_ceil(CB);
        let mut packed = vec![0f32; blocks * cin * 9 * CB];
        for co in 0..cout {
            let (b, j) = (co / CB, co % CB);
            for ci in 0..cin {
                for t in 0..9 {
                    packed[((b * cin + ci) * 9 + t) * CB + j] = weights[(co * cin + ci) * 9 + t];
                }
            }
        }
        Some(Conv3x3 { cin, cout, h, w, relu, packed: Arc::new(packed), bias: Arc::new(bias.to_vec()) })
    }

    /// Row stride of the zero-bordered input copy: a zero column, the row, a zero column.
    /// Outputs are computed along the copy's rows run together: output `(y, x)` sits at run
    /// position `q = y · wp + x` and its tap `(ky, kx)` at `q + ky · wp + kx` of the channel's
    /// plane, so a block of [`XB`] positions needs no row logic; positions with `x ≥ w` (two of
    /// every `w + 2`) are computed and dropped.
    fn padded_width(&self) -> usize {
        self.w + 2
    }

    /// Floats per input channel in the copy.
    fn channel_len(&self) -> usize {
        (self.h + 2) * self.padded_width()
    }

    /// Floats of the copy, with slack for the last block's loads: they reach at most `XB + 1`
    /// floats past the last channel (the last tap is one row and one column short of its end).
    fn padded_len(&self) -> usize {
        self.cin * self.channel_len() + 2 * XB
    }

    /// Channel `ci` of `input` into its bordered plane `dst` (all of it written).
    fn fill(&self, input: &[f32], ci: usize, dst: &mut [f32]) {
        let (h, w, wp) = (self.h, self.w, self.padded_width());
        let src = &input[ci * h * w..(ci + 1) * h * w];
        dst[..wp].fill(0.0);
        dst[(h + 1) * wp..].fill(0.0);
        for y in 0..h {
            let row = &mut dst[(y + 1) * wp..(y + 2) * wp];
            row[0] = 0.0;
            row[1..1 + w].copy_from_slice(&src[y * w..(y + 1) * w]);
            row[1 + w] = 0.0;
        }
    }

    /// `out` (cout × h × w) from `input` (cin × h × w), blocks split over `threads` workers.
    fn compute(&self, input: &[f32], out: &mut [f32], threads: usize, pool: Option<&rayon::ThreadPool>) {
        let mut run = |pad: &mut Vec<f32>| {
            // Every float of the copy is written (planes, zero borders, slack), so a reused
            // buffer needs no clearing first; the channels are filled in parallel too.
            pad.resize(self.padded_len(), 0.0);
            let cl = self.channel_len();
            let (planes, spare) = pad.split_at_mut(self.cin * cl);
            spare.fill(0.0);
            match pool {
                Some(p) if threads > 1 => p.install(|| {
                    use rayon::prelude::*;
                    planes.par_chunks_mut(cl).enumerate().for_each(|(ci, d)| self.fill(input, ci, d))
                }),
                _ => planes.chunks_mut(cl).enumerate().for_each(|(ci, d)| self.fill(input, ci, d)),
            }
            let pad = &pad[..];
            let out_ptr = SendPtr(out.as_mut_ptr());
            let blocks = (self.h * self.padded_width()).div_ceil(XB);
            let chunks = if threads > 1 { (2 * threads).min(blocks) } else { 1 };
            let part = |c: usize| {
                let out_ptr = &out_ptr;
                for blk in (c * blocks / chunks)..((c + 1) * blocks / chunks) {
                    // SAFETY: AVX2 and FMA were detected at substitution; blocks are disjoint
                    // output positions, each in one chunk; `block` stays inside `pad` and `out`.
                    unsafe { self.block(pad, blk * XB, out_ptr.0) };
                }
            };
            match pool {
                Some(p) if chunks > 1 => p.install(|| {
                    use rayon::prelude::*;
                    (0..chunks).into_par_iter().for_each(part)
                }),
                _ => (0..chunks).for_each(part),
            }
        };
        // The bordered copy is reused per thread. A worker waiting inside this op may steal
        // another run's convolution: that one finds the buffer borrowed and takes a fresh one.
        SCRATCH.with(|s| match s.try_borrow_mut() {
            Ok(mut b) => run(&mut b),
            Err(_) => run(&mut Vec::new()),
        });
    }

    /// Run positions `q0..q0 + XB` for every output channel. Loads `XB` floats of `pad` from
    /// `ci · channel_len + q0 + ky · wp + kx` for each input channel and tap: with `q0 < h · wp`
    /// they end before `padded_len`. Writes only outputs `(y, x)` with `y < h`, `x < w`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block(&self, pad: &[f32], q0: usize, out: *mut f32) {
        use std::arch::x86_64::*;
        let (h, w, wp) = (self.h, self.w, self.padded_width());
        let plane = self.channel_len();
        let mut off = [0usize; 9];
        for ky in 0..3 {
            for kx in 0..3 {
                off[ky * 3 + kx] = ky * wp + kx;
            }
        }
        // Whole vectors go straight to one output row when the block lies inside its valid part.
        let (y0, x0) = (q0 / wp, q0 % wp);
        let one_row = y0 < h && x0 + XB <= w;
        let zero = _mm256_setzero_ps();
        for b in 0..self.cout.div_ceil(CB) {
            let (mut c00, mut c01, mut c10, mut c11, mut c20, mut c21) = (zero, zero, zero, zero, zero, zero);
            let (mut c30, mut c31, mut c40, mut c41, mut c50, mut c51) = (zero, zero, zero, zero, zero, zero);
            let mut wt = self.packed.as_ptr().add(b * self.cin * 9 * CB);
            let mut base = pad.as_ptr().add(q0);
            for _ in 0..self.cin {
                for &o in &off {
                    let src = base.add(o);
                    let a0 = _mm256_loadu_ps(src);
                    let a1 = _mm256_loadu_ps(src.add(8));
                    // Named accumulators, not an array: an indexed array was spilled to the stack.
                    macro_rules! channel {
                        ($j:expr, $lo:ident, $hi:ident) => {
                            let k = _mm256_broadcast_ss(&*wt.add($j));
                            $lo = _mm256_fmadd_ps(a0, k, $lo);
                            $hi = _mm256_fmadd_ps(a1, k, $hi);
                        };
                    }
                    channel!(0, c00, c01);
                    channel!(1, c10, c11);
                    channel!(2, c20, c21);
                    channel!(3, c30, c31);
                    channel!(4, c40, c41);
                    channel!(5, c50, c51);
                    wt = wt.add(CB);
                }
                base = base.add(plane);
            }
            let acc = [[c00, c01], [c10, c11], [c20, c21], [c30, c31], [c40, c41], [c50, c51]];
            for (j, a) in acc.iter().enumerate() {
                let co = b * CB + j;
                if co >= self.cout {
                    break;
                }
                let bias = _mm256_set1_ps(*self.bias.get_unchecked(co));
                let mut lanes = [0f32; XB];
                for (v, &acc) in a.iter().enumerate() {
                    let mut r = _mm256_add_ps(acc, bias);
                    if self.relu {
                        r = _mm256_max_ps(r, zero);
                    }
                    _mm256_storeu_ps(lanes.as_mut_ptr().add(8 * v), r);
                }
                let plane_out = out.add(co * h * w);
                if one_row {
                    std::ptr::copy_nonoverlapping(lanes.as_ptr(), plane_out.add(y0 * w + x0), XB);
                } else {
                    for (i, &v) in lanes.iter().enumerate() {
                        let q = q0 + i;
                        let (y, x) = (q / wp, q % wp);
                        if y < h && x < w {
                            *plane_out.add(y * w + x) = v;
                        }
                    }
                }
            }
        }
    }
}

std::thread_local! {
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// An output pointer shared by the chunks of one `compute` call (here and in `attention`).
pub(super) struct SendPtr(pub(super) *mut f32);
// SAFETY: the pointer is only used to write disjoint output positions from the chunks of one
// `compute` call, which outlives them.
unsafe impl Sync for SendPtr {}
unsafe impl Send for SendPtr {}

impl Op for Conv3x3 {
    fn name(&self) -> StaticName {
        "Conv3x3Avx2".into()
    }

    fn info(&self) -> TractResult<Vec<String>> {
        Ok(vec![format!("{}→{} at {}×{}, relu {}", self.cin, self.cout, self.h, self.w, self.relu)])
    }

    fn validation(&self) -> Validation {
        Validation::Rounding
    }

    op_as_typed_op!();
}

impl EvalOp for Conv3x3 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = args_1!(inputs);
        ensure!(
            x.datum_type() == f32::datum_type() && x.shape() == [1, self.cin, self.h, self.w],
            "Conv3x3Avx2: input {:?} {:?}, expected f32 [1, {}, {}, {}]",
            x.datum_type(),
            x.shape(),
            self.cin,
            self.h,
            self.w
        );
        let input = contiguous(&x)?;
        let mut out = vec![0f32; self.cout * self.h * self.w];
        on_pool(|threads, pool| self.compute(&input, &mut out, threads, pool));
        let out = tract_ndarray::Array4::from_shape_vec((1, self.cout, self.h, self.w), out)?;
        Ok(tvec!(out.into_tensor().into_tvalue()))
    }
}

impl TypedOp for Conv3x3 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(inputs.len() == 1);
        Ok(tvec!(f32::fact([1, self.cout, self.h, self.w])))
    }

    fn cost(&self, _inputs: &[&TypedFact]) -> TractResult<TVec<(Cost, TDim)>> {
        Ok(tvec!((Cost::FMA(f32::datum_type()), (self.cout * self.cin * 9 * self.h * self.w).into())))
    }

    as_op!();
}

/// The f32 data of a tensor in row-major order: tract's tensors are contiguous, and a strided
/// one (which tract can produce) is copied.
pub(super) fn contiguous(x: &TValue) -> TractResult<std::borrow::Cow<'_, [f32]>> {
    if x.strides() == &*Tensor::natural_strides(x.shape()) {
        Ok(x.try_as_plain_ram()?.as_slice::<f32>()?.into())
    } else {
        Ok(x.to_plain_array_view::<f32>()?.iter().copied().collect::<Vec<f32>>().into())
    }
}

/// Calls `f` with the thread count and pool of the tract run this op evaluates in.
pub(super) fn on_pool(f: impl FnOnce(usize, Option<&rayon::ThreadPool>)) {
    match &tract_linalg::multithread::current_tract_executor() {
        tract_linalg::multithread::Executor::MultiThread(pool) => f(pool.current_num_threads(), Some(pool)),
        _ => f(1, None),
    }
}

/// Whether the CPU has AVX2 and FMA.
pub(super) fn avx2_fma() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

/// Whether this machine runs the kernel and the caller did not ask for tract's convolution.
fn enabled() -> bool {
    std::env::var("RENDERLOC_TRACT_CONV").map(|v| v != "1").unwrap_or(true) && avx2_fma()
}

/// The constant f32 values behind an outlet, if it is a constant.
pub(super) fn konst(model: &TypedModel, o: OutletId) -> Option<Vec<f32>> {
    let k = model.outlet_fact(o).ok()?.konst.clone()?;
    let k = k.cast_to::<f32>().ok()?;
    let v = k.try_as_plain_ram().ok()?.as_slice::<f32>().ok()?.to_vec();
    Some(v)
}

/// The substitute for `node` if it is a convolution the kernel covers, and whether it absorbs
/// the ReLU that is its only successor (then that successor's id).
fn candidate(model: &TypedModel, node: &TypedNode) -> Option<(Conv3x3, usize)> {
    let conv = node.op_as::<Conv>()?;
    let ps = &conv.pool_spec;
    let ok_spec = conv.group == 1
        && conv.q_params.is_none()
        && matches!(conv.kernel_fmt, KernelFormat::OIHW)
        && ps.data_format == DataFormat::NCHW
        && ps.kernel_shape.as_slice() == [3, 3]
        && ps.dilations().iter().all(|&d| d == 1)
        && ps.strides().iter().all(|&s| s == 1)
        && matches!(&ps.padding, PaddingSpec::Explicit(b, a) if b.iter().chain(a.iter()).all(|&p| p == 1));
    if !ok_spec || node.inputs.len() != 3 {
        return None;
    }
    let fact = model.outlet_fact(node.inputs[0]).ok()?;
    if fact.datum_type != f32::datum_type() {
        return None;
    }
    let shape = fact.shape.as_concrete()?;
    let &[1, cin, h, w] = shape else { return None };
    // Narrow layers stay with tract's direct convolution (its four-channel kernel suits them).
    if cin < 16 || cin != ps.input_channels {
        return None;
    }
    let cout = ps.output_channels;
    // The output tract expects must be ours.
    if node.outputs[0].fact.shape.as_concrete() != Some(&[1, cout, h, w][..]) {
        return None;
    }
    let weights = konst(model, node.inputs[1])?;
    let bias = konst(model, node.inputs[2])?;
    let bias = if bias.len() == 1 { vec![bias[0]; cout] } else { bias };
    // Fuse a following ReLU (max with a constant 0) when the convolution feeds only it.
    let succ = &node.outputs[0].successors;
    let relu = if succ.len() == 1 {
        let s = model.node(succ[0].node);
        let is_max = s.op_as::<TypedBinOp>().is_some_and(|b| b.0.name() == "Max");
        let other = s.inputs.iter().find(|i| **i != OutletId::new(node.id, 0));
        let zero = other.and_then(|o| konst(model, *o)).is_some_and(|v| v.len() == 1 && v[0] == 0.0);
        (is_max && zero && s.inputs.len() == 2).then_some(s.id)
    } else {
        None
    };
    let op = Conv3x3::new(cin, cout, (h, w), &weights, &bias, relu.is_some())?;
    Some((op, relu.unwrap_or(node.id)))
}

/// Puts [`Conv3x3`] in place of every convolution (and its ReLU) that it covers; returns how
/// many. A no-op where the CPU lacks AVX2 / FMA.
pub(crate) fn substitute(model: &mut TypedModel) -> TractResult<usize> {
    if !enabled() {
        return Ok(0);
    }
    let mut n = 0;
    for id in model.eval_order()? {
        let node = model.node(id);
        let Some((op, last)) = candidate(model, node) else { continue };
        let mut patch = TypedModelPatch::default();
        let x = patch.tap_model(model, node.inputs[0])?;
        let y = patch.wire_node(format!("{}.conv3x3", node.name), op, &[x])?[0];
        patch.shunt_outside(model, OutletId::new(last, 0), y)?;
        patch.apply(model)?;
        n += 1;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::super::runtime::testing::{converted_model, uniform};
    use super::*;
    use crate::estimate::sampler::SplitMix64;

    /// The f64 reference of a zero-padded 3×3 convolution with bias and optional ReLU.
    fn reference(c: &Conv3x3, w8: &[f32], input: &[f32]) -> Vec<f32> {
        let (h, w) = (c.h, c.w);
        let mut out = vec![0f32; c.cout * h * w];
        for co in 0..c.cout {
            for y in 0..h {
                for x in 0..w {
                    let mut a = c.bias[co] as f64;
                    for ci in 0..c.cin {
                        for ky in 0..3 {
                            for kx in 0..3 {
                                let (iy, ix) = (y as isize + ky as isize - 1, x as isize + kx as isize - 1);
                                if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                    continue;
                                }
                                a += w8[(co * c.cin + ci) * 9 + ky * 3 + kx] as f64
                                    * input[(ci * h + iy as usize) * w + ix as usize] as f64;
                            }
                        }
                    }
                    out[(co * h + y) * w + x] = if c.relu { a.max(0.0) as f32 } else { a as f32 };
                }
            }
        }
        out
    }

    #[test]
    fn matches_the_reference_on_borders_channel_tails_and_both_paths() {
        if !enabled() {
            return; // nothing substituted on this CPU
        }
        let mut rng = SplitMix64::new(7);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("pool");
        // 64 and 128 channels leave 4 and 2 channels in the last block of 6; 5 rows split
        // unevenly; widths 20, 10 and 1 put blocks across rows and past the last one.
        let cases = [
            (24, 24, 5, 16, true),
            (16, 64, 7, 32, false),
            (32, 128, 3, 48, true),
            (16, 24, 4, 20, true),
            (17, 128, 3, 10, false),
            (16, 6, 1, 1, false),
        ];
        for (cin, cout, h, w, relu) in cases {
            let w8 = uniform(&mut rng, cout * cin * 9, -0.5, 0.5);
            let bias = uniform(&mut rng, cout, -0.5, 0.5);
            let input = uniform(&mut rng, cin * h * w, -0.5, 0.5);
            let c = Conv3x3::new(cin, cout, (h, w), &w8, &bias, relu).expect("shapes");
            let want = reference(&c, &w8, &input);
            for threads in [1, 2] {
                // NaN first: every output must be written.
                let mut out = vec![f32::NAN; want.len()];
                c.compute(&input, &mut out, threads, Some(&pool));
                let err = out.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
                assert!(err < 1e-5, "{cin}→{cout} {h}×{w} threads {threads}: max error {err}");
            }
        }
    }

    /// The converted XFeat backbone (`make models`), substituted and not, on one random image:
    /// the wide stride-1 layers are ours and every output is the same. Needs AVX2 + FMA.
    #[test]
    fn substituted_backbone_gives_tract_s_outputs() {
        if !enabled() {
            return;
        }
        let path = converted_model("xfeat_backbone.onnx");
        let (h, w) = (96, 128);
        let typed = super::super::runtime::load_onnx(&path)
            .expect("load")
            .with_input_fact(0, f32::fact([1, 1, h, w]).into())
            .and_then(|m| m.into_typed())
            .and_then(|m| m.into_decluttered())
            .expect("typed");
        let mut ours = typed.clone();
        // The nine 3×3 stride-1 layers with ≥ 16 input channels: block2 (2), block3, block4 (2),
        // block5 (2), block_fusion (2).
        assert_eq!(substitute(&mut ours).expect("substitute"), 9);
        let image = uniform(&mut SplitMix64::new(3), h * w, 0.0, 1.0);
        let run = |m: TypedModel| {
            let plan = m.into_optimized().and_then(|m| m.into_runnable()).expect("plan");
            let x = Tensor::from_shape(&[1, 1, h, w], &image).expect("tensor");
            plan.run(tvec!(x.into_tvalue())).expect("run")
        };
        let (a, b) = (run(typed), run(ours));
        assert_eq!(a.len(), b.len());
        for (a, b) in a.iter().zip(&b) {
            let (a, b) = (super::super::runtime::floats("a", a).expect("f32").1, super::super::runtime::floats("b", b).expect("f32").1);
            let d = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
            assert!(a.len() == b.len() && d <= 1e-5, "outputs differ by {d}");
        }
    }

    #[test]
    fn rejects_inconsistent_shapes() {
        assert!(Conv3x3::new(2, 3, (4, 16), &[0.0; 10], &[0.0; 3], false).is_none());
        assert!(Conv3x3::new(2, 3, (4, 16), &[0.0; 54], &[0.0; 2], false).is_none());
        assert!(Conv3x3::new(2, 3, (0, 16), &[0.0; 54], &[0.0; 3], false).is_none());
        assert!(Conv3x3::new(2, 3, (4, 16), &[0.0; 54], &[0.0; 3], false).is_some());
    }
}
