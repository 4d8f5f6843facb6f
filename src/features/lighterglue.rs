//! LighterGlue (XFeat's LightGlue, 64-d descriptors) on tract: `kpts0` (1,M,2), `kpts1` (1,N,2)
//! normalised as `(k − [W/2, H/2]) / (max(W,H)/2)` with k in OpenCV pixels (LightGlue's
//! `normalize_keypoints` on XFeat keypoints), `desc0` (1,M,64), `desc1` (1,N,64) → `scores`
//! (1,M+1,N+1) log-assignment. Matches: mutual arg-max over `scores[:M,:N]` with
//! `exp(score) > min_score` (LightGlue's `filter_matches`). Symbolic M, N: optimised once.

use super::runtime::{self, Plan};
use super::{check_pair, mutual_argmax, Features, Match, Matcher};
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;
use tract_onnx::prelude::*;

/// Options of [`LighterGlue`].
#[derive(Clone, Debug)]
pub struct LighterGlueOptions {
    /// Keep matches with probability `exp(score)` above this (XFeat / LightGlue: 0.1).
    pub min_score: f32,
    /// tract threads.
    pub threads: usize,
}

impl Default for LighterGlueOptions {
    fn default() -> Self {
        LighterGlueOptions { min_score: 0.1, threads: 2 }
    }
}

impl LighterGlueOptions {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<()> {
        if !(self.min_score.is_finite() && (0.0..1.0).contains(&self.min_score)) {
            return Err(Error::invalid(format!("min_score {} must be in [0, 1)", self.min_score)));
        }
        if self.threads == 0 || self.threads > 256 {
            return Err(Error::invalid(format!("threads {} must be in 1..=256", self.threads)));
        }
        Ok(())
    }
}

/// Timings of the last match, milliseconds.
#[derive(Clone, Copy, Debug, Default)]
pub struct LighterGlueStats {
    /// The network.
    pub network_ms: f64,
    /// Mutual arg-max.
    pub post_ms: f64,
}

const EXPECTED: &str = "inputs `kpts0` (1,M,2), `kpts1` (1,N,2), `desc0` (1,M,D), `desc1` (1,N,D) float32; \
output `scores` (1,M+1,N+1) log-assignment";

/// The LighterGlue matcher. See the module documentation.
pub struct LighterGlue {
    path: PathBuf,
    plan: Plan,
    /// Input index of kpts0, kpts1, desc0, desc1.
    inputs: [usize; 4],
    output: usize,
    dim: Option<usize>,
    fixed_n: Option<usize>,
    opts: LighterGlueOptions,
    exec: multithread::Executor,
    stats: LighterGlueStats,
    /// Plans optimised for one exact keypoint count pair (see [`LighterGlue::prepare_shape`]).
    shaped: Vec<((usize, usize), Plan)>,
}

impl std::fmt::Debug for LighterGlue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LighterGlue").field("path", &self.path).field("opts", &self.opts).finish()
    }
}

/// LightGlue's keypoint normalisation; `k` in COLMAP pixels (converted to OpenCV's by −0.5).
pub fn normalize_keypoints(f: &Features) -> Vec<f32> {
    let (w, h) = (f.image_width as f32, f.image_height as f32);
    let scale = w.max(h) / 2.0;
    f.keypoints.iter().flat_map(|k| [(k[0] - 0.5 - w / 2.0) / scale, (k[1] - 0.5 - h / 2.0) / scale]).collect()
}

impl LighterGlue {
    /// Loads `xfeat_lighterglue.onnx` (symbolic M, N; a fixed-N export only takes exactly N
    /// keypoints per image) and optimises it once.
    pub fn new(model_path: &Path, opts: LighterGlueOptions) -> Result<Self> {
        opts.validate()?;
        let model = runtime::load_onnx(model_path)?;
        let (ins, outs) = runtime::describe(&model)?;
        let bad = |why: &str| {
            Error::Unsupported(format!(
                "{}: not a LighterGlue matcher ({why}). Expected {EXPECTED}; the model has inputs [{}], outputs [{}]",
                model_path.display(),
                runtime::list(&ins),
                runtime::list(&outs)
            ))
        };
        if ins.len() != 4 {
            return Err(bad("needs 4 inputs"));
        }
        let mut inputs = [0usize; 4];
        for (k, name) in ["kpts0", "kpts1", "desc0", "desc1"].iter().enumerate() {
            inputs[k] = ins.iter().position(|s| s.name == *name).ok_or_else(|| bad(&format!("no input `{name}`")))?;
            if let Some(d) = &ins[inputs[k]].dims {
                if d.len() != 3 || (k < 2 && d[2] != Some(2)) {
                    return Err(bad(&format!("input `{name}` has the wrong rank or width")));
                }
            }
        }
        let output = outs.iter().position(|s| s.name == "scores").ok_or_else(|| bad("no output `scores`"))?;
        let d0 = ins[inputs[2]].dims.as_ref().and_then(|d| d[2]).map(|d| d as usize);
        let fixed_n = ins[inputs[0]].dims.as_ref().and_then(|d| d[1]).map(|d| d as usize);
        let what = model_path.display().to_string();
        let plan = runtime::optimise(&what, model)?;
        Ok(LighterGlue {
            path: model_path.to_path_buf(),
            plan,
            inputs,
            output,
            dim: d0,
            fixed_n,
            exec: runtime::executor(opts.threads)?,
            opts,
            stats: LighterGlueStats::default(),
            shaped: Vec::new(),
        })
    }

    /// Optimises a plan for exactly `m × n` keypoints, used from then on for pairs of that size
    /// (the symbolic plan runs every other size). tract folds the shapes into the kernels, so
    /// the usual size — the localizer's `learned_max_keypoints` on both sides — runs faster;
    /// costs one optimisation (~0.5 s) up front. Which plan runs depends only on the pair's
    /// size, never on the call history, so results stay reproducible.
    pub fn prepare_shape(&mut self, m: usize, n: usize) -> Result<()> {
        if m == 0 || n == 0 || self.shaped.iter().any(|(k, _)| *k == (m, n)) {
            return Ok(());
        }
        if self.fixed_n.is_some() {
            return Ok(()); // a fixed-size export is already concrete
        }
        let d = self.dim.ok_or_else(|| Error::Unsupported(format!("{}: descriptor size not fixed in the model", self.path.display())))?;
        let what = format!("{} at {m}×{n} keypoints", self.path.display());
        let mut model = runtime::load_onnx(&self.path)?;
        let facts = [(self.inputs[0], [1, m, 2]), (self.inputs[1], [1, n, 2]), (self.inputs[2], [1, m, d]), (self.inputs[3], [1, n, d])];
        for (i, shape) in facts {
            model = model.with_input_fact(i, f32::fact(shape).into()).map_err(|e| runtime::model_err(&what, e))?;
        }
        let plan = runtime::optimise(&what, model)?;
        self.shaped.push(((m, n), plan));
        Ok(())
    }

    /// Timings of the last match.
    pub fn last_stats(&self) -> LighterGlueStats {
        self.stats
    }

    fn inputs_of(&self, f0: &Features, f1: &Features) -> Result<TVec<TValue>> {
        let (m, n, d) = (f0.len(), f1.len(), f0.dim);
        let mut tv: [Option<TValue>; 4] = [None, None, None, None];
        tv[self.inputs[0]] = Some(runtime::tensor(&[1, m, 2], &normalize_keypoints(f0))?.into_tvalue());
        tv[self.inputs[1]] = Some(runtime::tensor(&[1, n, 2], &normalize_keypoints(f1))?.into_tvalue());
        tv[self.inputs[2]] = Some(runtime::tensor(&[1, m, d], &f0.descriptors)?.into_tvalue());
        tv[self.inputs[3]] = Some(runtime::tensor(&[1, n, d], &f1.descriptors)?.into_tvalue());
        Ok(tv.into_iter().flatten().collect())
    }

    /// The plan for `m × n` keypoints: the one shaped for that size when there is one.
    fn plan_for(&self, m: usize, n: usize) -> &Plan {
        self.shaped.iter().find(|(k, _)| *k == (m, n)).map_or(&self.plan, |(_, p)| p)
    }

    /// Per-node network time on one pair, ms per run, slowest first (tuning aid).
    pub fn profile_pair(&mut self, f0: &Features, f1: &Features, reps: usize) -> Result<Vec<(String, String, f64)>> {
        check_pair(f0, f1)?;
        let inputs = self.inputs_of(f0, f1)?;
        runtime::profile("lighterglue profile", self.plan_for(f0.len(), f1.len()), &self.exec, inputs, reps)
    }

    /// The raw log-assignment (M+1)×(N+1), row-major, for parity checks and benchmarks.
    pub fn log_assignment(&mut self, f0: &Features, f1: &Features) -> Result<Vec<f32>> {
        check_pair(f0, f1)?;
        let (m, n) = (f0.len(), f1.len());
        if let Some(d) = self.dim {
            if f0.dim != d || f1.dim != d {
                return Err(Error::invalid(format!(
                    "{}: needs {d}-d descriptors, got {} and {}",
                    self.path.display(),
                    f0.dim,
                    f1.dim
                )));
            }
        }
        if let Some(k) = self.fixed_n {
            if m != k || n != k {
                return Err(Error::invalid(format!(
                    "{}: fixed-size matcher needs exactly {k} keypoints per image, got {m} and {n}",
                    self.path.display()
                )));
            }
        }
        let inputs = self.inputs_of(f0, f1)?;
        let t = Instant::now();
        let what = self.path.display().to_string();
        let out = runtime::run(&what, self.plan_for(m, n), &self.exec, inputs)?;
        self.stats.network_ms = t.elapsed().as_secs_f64() * 1e3;
        let v = out.get(self.output).ok_or_else(|| Error::Model(format!("{what}: missing output scores")))?;
        let (shape, data) = runtime::floats("scores", v)?;
        if shape != [1, m + 1, n + 1] {
            return Err(Error::Model(format!(
                "{what}: scores has shape {shape:?}, expected [1, {}, {}]",
                m + 1,
                n + 1
            )));
        }
        Ok(data.to_vec())
    }
}

impl Matcher for LighterGlue {
    fn prepare_shape(&mut self, m: usize, n: usize) -> Result<()> {
        LighterGlue::prepare_shape(self, m, n)
    }

    fn match_pair(&mut self, f0: &Features, f1: &Features) -> Result<Vec<Match>> {
        check_pair(f0, f1)?;
        if f0.is_empty() || f1.is_empty() {
            return Ok(vec![]);
        }
        let (m, n) = (f0.len(), f1.len());
        let s = self.log_assignment(f0, f1)?;
        let t = Instant::now();
        let th = self.opts.min_score;
        let out = mutual_argmax(&s, m, n, n + 1, |v| v.exp() > th)
            .into_iter()
            .map(|(i0, i1, v)| Match { i0, i1, score: v.exp() })
            .collect();
        self.stats.post_ms = t.elapsed().as_secs_f64() * 1e3;
        Ok(out)
    }
}
