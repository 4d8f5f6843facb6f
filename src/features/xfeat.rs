//! Sparse XFeat (Potje et al., CVPR 2024) on tract: the backbone ONNX (`xfeat_backbone*.onnx`:
//! `image` (1,1,H,W) → `feats`, `heatmap`, `nms`, `reliability`) and XFeat's own post-processing,
//! reproduced operation by operation from `XFeat.detectAndCompute` of the original code:
//! candidates `nms > threshold`; score = heatmap (nearest) × reliability (bilinear) sampled with
//! XFeat's grid (`2·x/(W−1) − 1`, `grid_sample(align_corners = False)`, zero padding); top-k by
//! score; descriptors bicubic-sampled (A = −0.75) on the same grid and L2-normalised.
//!
//! The model is parsed once; a plan is optimised once per input resolution and cached.

use super::image::{prepare, Planes, Prepared};
use super::runtime::{self, IoSpec, Plan};
use super::{Extractor, Features, ImageView};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tract_onnx::prelude::*;

/// Options of [`XFeat`].
#[derive(Clone, Debug)]
pub struct XFeatOptions {
    /// Keep at most this many keypoints, best score first (XFeat's `top_k`).
    pub max_keypoints: usize,
    /// Candidates need `nms > detection_threshold` (XFeat: 0.05).
    pub detection_threshold: f32,
    /// Images whose longer side exceeds this are downscaled first (then floored to multiples of 32).
    pub max_image_side: u32,
    /// tract threads (1 = single-threaded).
    pub threads: usize,
    /// Optimised plans kept, one per input resolution (least recently used dropped).
    pub max_cached_resolutions: usize,
}

impl Default for XFeatOptions {
    fn default() -> Self {
        XFeatOptions {
            max_keypoints: 1024,
            detection_threshold: 0.05,
            max_image_side: 1600,
            threads: 2,
            max_cached_resolutions: 4,
        }
    }
}

impl XFeatOptions {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        if self.max_keypoints == 0 {
            return Err(Error::invalid("max_keypoints must be > 0"));
        }
        if !(self.detection_threshold.is_finite() && self.detection_threshold >= 0.0) {
            return Err(Error::invalid(format!("detection_threshold {} must be ≥ 0", self.detection_threshold)));
        }
        if self.max_image_side < 32 {
            return Err(Error::invalid(format!("max_image_side {} must be ≥ 32", self.max_image_side)));
        }
        if self.threads == 0 || self.threads > 256 {
            return Err(Error::invalid(format!("threads {} must be in 1..=256", self.threads)));
        }
        if self.max_cached_resolutions == 0 {
            return Err(Error::invalid("max_cached_resolutions must be > 0"));
        }
        Ok(())
    }
}

/// Timings of the last [`XFeat::extract`] call, milliseconds.
#[derive(Clone, Copy, Debug, Default)]
pub struct XFeatStats {
    /// Conversion and resizing.
    pub prepare_ms: f64,
    /// tract optimisation for a resolution not yet cached (0 when cached).
    pub optimise_ms: f64,
    /// The backbone network.
    pub backbone_ms: f64,
    /// Candidates, scores, top-k, descriptor sampling.
    pub post_ms: f64,
    /// Network input size (width, height).
    pub input_size: (usize, usize),
    /// Candidates above the threshold before top-k.
    pub candidates: usize,
}

/// Dense outputs of the backbone for one image of `width × height` (multiples of 32).
#[derive(Clone, Debug)]
pub struct BackboneOutput {
    /// (64, height/8, width/8), L2-normalised along the channels.
    pub feats: Vec<f32>,
    /// (height, width) keypoint probability.
    pub heatmap: Vec<f32>,
    /// (height, width): heatmap at 5×5 local maxima, else 0.
    pub nms: Vec<f32>,
    /// (height/8, width/8).
    pub reliability: Vec<f32>,
    /// Descriptor channels (64).
    pub dim: usize,
    /// Input width.
    pub width: usize,
    /// Input height.
    pub height: usize,
}

const EXPECTED: &str = "input `image` (1,1,H,W) float32 with H, W symbolic or fixed multiples of 32; \
outputs `feats` (1,64,H/8,W/8), `heatmap` (1,1,H,W), `nms` (1,1,H,W), `reliability` (1,1,H/8,W/8)";

/// The XFeat sparse extractor. See the module documentation.
pub struct XFeat {
    path: PathBuf,
    model: InferenceModel,
    fixed: Option<(usize, usize)>,
    outputs: [usize; 4],
    opts: XFeatOptions,
    exec: multithread::Executor,
    cache: runtime::PlanCache,
    stats: XFeatStats,
}

impl std::fmt::Debug for XFeat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("XFeat").field("path", &self.path).field("opts", &self.opts).finish()
    }
}

fn contract_error(path: &Path, ins: &[IoSpec], outs: &[IoSpec], why: &str) -> Error {
    Error::Unsupported(format!(
        "{}: not an XFeat backbone ({why}). Expected {EXPECTED}; the model has inputs [{}], outputs [{}]",
        path.display(),
        runtime::list(ins),
        runtime::list(outs)
    ))
}

impl XFeat {
    /// Loads the backbone ONNX (e.g. `xfeat_backbone.onnx`, symbolic H, W; a fixed-size export
    /// works for images prepared to exactly that size). Checks the input/output contract.
    pub fn new(model_path: &Path, opts: XFeatOptions) -> Result<XFeat> {
        opts.validate()?;
        let model = runtime::load_onnx(model_path)?;
        let (ins, outs) = runtime::describe(&model)?;
        if ins.len() != 1 {
            return Err(contract_error(model_path, &ins, &outs, "needs exactly one input"));
        }
        let mut fixed = None;
        match &ins[0].dims {
            Some(d) if d.len() == 4 && d[0].unwrap_or(1) == 1 && d[1].unwrap_or(1) == 1 => {
                if let (Some(h), Some(w)) = (d[2], d[3]) {
                    if h <= 0 || w <= 0 || h % 32 != 0 || w % 32 != 0 {
                        return Err(contract_error(model_path, &ins, &outs, "fixed input size not a multiple of 32"));
                    }
                    fixed = Some((h as usize, w as usize));
                }
            }
            None => {}
            _ => return Err(contract_error(model_path, &ins, &outs, "input is not (1,1,H,W)")),
        }
        let mut outputs = [0usize; 4];
        for (k, name) in ["feats", "heatmap", "nms", "reliability"].iter().enumerate() {
            outputs[k] = outs
                .iter()
                .position(|o| o.name == *name)
                .ok_or_else(|| contract_error(model_path, &ins, &outs, &format!("no output `{name}`")))?;
        }
        let exec = runtime::executor(opts.threads)?;
        Ok(XFeat {
            path: model_path.to_path_buf(),
            model,
            fixed,
            outputs,
            opts,
            exec,
            cache: runtime::PlanCache::default(),
            stats: XFeatStats::default(),
        })
    }

    /// The options in use.
    pub fn options(&self) -> &XFeatOptions {
        &self.opts
    }

    /// Changes the number of keypoints kept (no re-optimisation needed).
    pub fn set_max_keypoints(&mut self, k: usize) -> Result<()> {
        if k == 0 {
            return Err(Error::invalid("max_keypoints must be > 0"));
        }
        self.opts.max_keypoints = k;
        Ok(())
    }

    /// Timings of the last extraction.
    pub fn last_stats(&self) -> XFeatStats {
        self.stats
    }

    /// The plan for an input of `width × height`, optimised on first use and cached.
    fn plan(&mut self, width: usize, height: usize) -> Result<Plan> {
        if let Some(p) = self.cache.get((height, width)) {
            self.stats.optimise_ms = 0.0;
            return Ok(p);
        }
        if let Some((fh, fw)) = self.fixed {
            if (fh, fw) != (height, width) {
                return Err(Error::Unsupported(format!(
                    "{}: fixed-size XFeat backbone {fw}×{fh} cannot run a {width}×{height} input; use the \
                     symbolic-size export (xfeat_backbone.onnx)",
                    self.path.display()
                )));
            }
        }
        let t = Instant::now();
        let what = format!("{} at {width}×{height}", self.path.display());
        let m = self
            .model
            .clone()
            .with_input_fact(0, f32::fact([1, 1, height, width]).into())
            .map_err(|e| runtime::model_err(&what, e))?;
        let p = runtime::optimise(&what, m)?;
        self.stats.optimise_ms = t.elapsed().as_secs_f64() * 1e3;
        self.cache.insert((height, width), p.clone(), self.opts.max_cached_resolutions);
        Ok(p)
    }

    /// Optimises the plan for images of this size ahead of time (start-up instead of first image).
    pub fn warm_up(&mut self, image_width: u32, image_height: u32) -> Result<()> {
        let blank = vec![0u8; image_width as usize * image_height as usize];
        let v = ImageView::packed(&blank, image_width, image_height, super::PixelFormat::Gray8)?;
        let p = prepare(&v, Planes::Gray, self.opts.max_image_side, 32)?;
        self.plan(p.width, p.height).map(|_| ())
    }

    /// Runs only the network on a prepared grey image (benchmarks, parity checks).
    pub fn backbone(&mut self, prep: &Prepared) -> Result<BackboneOutput> {
        if prep.planes != 1 || prep.width % 32 != 0 || prep.height % 32 != 0 || prep.width == 0 || prep.height == 0 {
            return Err(Error::invalid(format!(
                "XFeat needs one grey plane with sides multiple of 32, got {} planes {}×{}",
                prep.planes, prep.width, prep.height
            )));
        }
        let (w, h) = (prep.width, prep.height);
        let plan = self.plan(w, h)?;
        let input = runtime::tensor(&[1, 1, h, w], &prep.data)?;
        let t = Instant::now();
        let what = format!("{} at {w}×{h}", self.path.display());
        let out = runtime::run(&what, &plan, &self.exec, tvec!(input.into_tvalue()))?;
        self.stats.backbone_ms = t.elapsed().as_secs_f64() * 1e3;
        let get = |k: usize, name: &str, expect: &[usize]| -> Result<Vec<f32>> {
            let v = out.get(self.outputs[k]).ok_or_else(|| Error::Model(format!("{what}: missing output {name}")))?;
            let (shape, data) = runtime::floats(name, v)?;
            if shape != expect {
                return Err(Error::Model(format!("{what}: output {name} has shape {shape:?}, expected {expect:?}")));
            }
            Ok(data.to_vec())
        };
        let feats_v = out.get(self.outputs[0]).ok_or_else(|| Error::Model(format!("{what}: missing feats")))?;
        let dim = feats_v.shape().get(1).copied().unwrap_or(0);
        if dim == 0 {
            return Err(Error::Model(format!("{what}: feats has shape {:?}", feats_v.shape())));
        }
        Ok(BackboneOutput {
            feats: get(0, "feats", &[1, dim, h / 8, w / 8])?,
            heatmap: get(1, "heatmap", &[1, 1, h, w])?,
            nms: get(2, "nms", &[1, 1, h, w])?,
            reliability: get(3, "reliability", &[1, 1, h / 8, w / 8])?,
            dim,
            width: w,
            height: h,
        })
    }

    /// Per-node backbone time on a prepared image, ms per run, slowest first (tuning aid).
    pub fn profile_backbone(&mut self, prep: &Prepared, reps: usize) -> Result<Vec<(String, String, f64)>> {
        let plan = self.plan(prep.width, prep.height)?;
        let input = runtime::tensor(&[1, 1, prep.height, prep.width], &prep.data)?;
        runtime::profile("backbone profile", &plan, &self.exec, tvec!(input.into_tvalue()), reps)
    }

    /// Sparse keypoints from the backbone outputs (XFeat's `detectAndCompute` after the network).
    pub fn sparse(&self, prep: &Prepared, b: &BackboneOutput) -> Features {
        sparse_from_backbone(prep, b, self.opts.detection_threshold, self.opts.max_keypoints).0
    }
}

/// XFeat's grid coordinate for pixel `x` of a `size_full` axis sampled on a `size_map` axis:
/// `normgrid` then `grid_sampler_unnormalize(align_corners = False)`, in float32 like torch.
#[inline]
fn grid_coord(x: f32, size_full: usize, size_map: usize) -> f32 {
    let g = 2.0f32 * (x / (size_full as f32 - 1.0)) - 1.0;
    ((g + 1.0) * size_map as f32 - 1.0) / 2.0
}

/// Bilinear sample with zero padding (torch `grid_sample` semantics) of a single-channel map.
fn bilinear(map: &[f32], w: usize, h: usize, ix: f32, iy: f32) -> f32 {
    let (x0, y0) = (ix.floor(), iy.floor());
    let (tx, ty) = (ix - x0, iy - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let mut acc = 0.0f32;
    for (dy, wy) in [(0i64, 1.0 - ty), (1, ty)] {
        for (dx, wx) in [(0i64, 1.0 - tx), (1, tx)] {
            let (x, y) = (x0 + dx, y0 + dy);
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                acc += map[y as usize * w + x as usize] * wx * wy;
            }
        }
    }
    acc
}

/// torch's cubic convolution weights (A = −0.75) for fraction t.
#[inline]
fn cubic_weights(t: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let c1 = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    [c2(t + 1.0), c1(t), c1(1.0 - t), c2(2.0 - t)]
}

/// Bicubic sample of all channels of a (c, h, w) map with zero padding per tap, into `out`.
fn bicubic(map: &[f32], c: usize, w: usize, h: usize, ix: f32, iy: f32, out: &mut [f32]) {
    let (x0, y0) = (ix.floor(), iy.floor());
    let wx = cubic_weights(ix - x0);
    let wy = cubic_weights(iy - y0);
    let (x0, y0) = (x0 as i64 - 1, y0 as i64 - 1);
    out.iter_mut().for_each(|v| *v = 0.0);
    // torch interpolates the 4 rows first, then the column; same sums, f32 as torch
    for (j, &wyj) in wy.iter().enumerate() {
        let y = y0 + j as i64;
        if y < 0 || y as usize >= h {
            continue;
        }
        for (i, &wxi) in wx.iter().enumerate() {
            let x = x0 + i as i64;
            if x < 0 || x as usize >= w {
                continue;
            }
            let wgt = wxi * wyj;
            let base = y as usize * w + x as usize;
            for (ch, o) in out.iter_mut().enumerate().take(c) {
                *o += map[ch * w * h + base] * wgt;
            }
        }
    }
}

/// The post-processing proper; returns the features and the number of candidates.
pub(crate) fn sparse_from_backbone(
    prep: &Prepared,
    b: &BackboneOutput,
    threshold: f32,
    top_k: usize,
) -> (Features, usize) {
    let (w, h) = (b.width, b.height);
    let (w8, h8) = (w / 8, h / 8);
    // candidates on image content (not padding), in row-major order as torch's nonzero()
    let mut cand: Vec<(f32, u32, u32)> = vec![];
    for y in 0..prep.content_height.min(h) {
        let row = &b.nms[y * w..(y + 1) * w];
        for (x, &v) in row.iter().enumerate().take(prep.content_width.min(w)) {
            if v > threshold && !(x == 0 && y == 0) {
                // torch's nearest sample of the heatmap rounds the last column/row to outside → 0
                let heat = if x == w - 1 || y == h - 1 { 0.0 } else { b.heatmap[y * w + x] };
                let rel = bilinear(&b.reliability, w8, h8, grid_coord(x as f32, w, w8), grid_coord(y as f32, h, h8));
                cand.push((heat * rel, x as u32, y as u32));
            }
        }
    }
    let n_cand = cand.len();
    // best first; stable so ties keep the scan order
    cand.sort_by(|a, b| b.0.total_cmp(&a.0));
    cand.truncate(top_k);
    cand.retain(|c| c.0 > 0.0);
    let dim = b.dim;
    let mut f = Features::empty(dim, prep.original_width, prep.original_height);
    f.keypoints.reserve(cand.len());
    f.descriptors = vec![0.0; cand.len() * dim];
    for (k, &(s, x, y)) in cand.iter().enumerate() {
        let d = &mut f.descriptors[k * dim..(k + 1) * dim];
        bicubic(&b.feats, dim, w8, h8, grid_coord(x as f32, w, w8), grid_coord(y as f32, h, h8), d);
        let n = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        d.iter_mut().for_each(|v| *v /= n);
        f.keypoints.push(prep.to_original(x as f32, y as f32));
        f.scores.push(s);
    }
    (f, n_cand)
}

impl Extractor for XFeat {
    fn set_max_keypoints(&mut self, k: usize) -> Result<()> {
        XFeat::set_max_keypoints(self, k)
    }

    fn fork(&self, threads: usize) -> Result<Option<Box<dyn Extractor>>> {
        let opts = XFeatOptions { threads, ..self.opts.clone() };
        opts.validate()?;
        Ok(Some(Box::new(XFeat {
            path: self.path.clone(),
            model: self.model.clone(),
            fixed: self.fixed,
            outputs: self.outputs,
            exec: runtime::executor(threads)?,
            opts,
            cache: self.cache.clone(),
            stats: XFeatStats::default(),
        })))
    }

    fn extract(&mut self, image: &ImageView) -> Result<Features> {
        let t = Instant::now();
        let prep = prepare(image, Planes::Gray, self.opts.max_image_side, 32)?;
        self.stats.prepare_ms = t.elapsed().as_secs_f64() * 1e3;
        let b = self.backbone(&prep)?;
        let t = Instant::now();
        let (f, n) = sparse_from_backbone(&prep, &b, self.opts.detection_threshold, self.opts.max_keypoints);
        self.stats.post_ms = t.elapsed().as_secs_f64() * 1e3;
        self.stats.input_size = (prep.width, prep.height);
        self.stats.candidates = n;
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_cubic_weights_sum_to_one_and_interpolate() {
        for t in [0.0f32, 0.25, 0.5, 0.9] {
            let w = cubic_weights(t);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        }
        assert_eq!(cubic_weights(0.0), [0.0, 1.0, 0.0, 0.0]);
        // Keys' kernel with A = −0.75 (torch's) reproduces constants, not ramps: check a constant
        // inside the map, and the ramp only with the bilinear sampler.
        let (w, h) = (8usize, 6usize);
        let flat = vec![3.5f32; w * h];
        let mut out = [0f32];
        bicubic(&flat, 1, w, h, 3.3, 2.6, &mut out);
        assert!((out[0] - 3.5).abs() < 1e-5, "{}", out[0]);
        let map: Vec<f32> = (0..w * h).map(|i| (i % w) as f32 * 2.0 + (i / w) as f32).collect();
        assert!((bilinear(&map, w, h, 3.3, 2.6) - (3.3 * 2.0 + 2.6)).abs() < 1e-4);
        // zero padding outside
        assert!((bilinear(&map, w, h, -0.5, 0.0) - 0.0).abs() < 1e-6);
    }

    #[test]
    fn features_grid_coord_is_xfeat_normgrid() {
        // x = 0 → −0.5 on any map, x = W−1 → w − 0.5
        assert!((grid_coord(0.0, 640, 80) + 0.5).abs() < 1e-6);
        assert!((grid_coord(639.0, 640, 80) - 79.5).abs() < 1e-5);
    }
}
