//! Models a user may bring, in the contracts of the LightGlue-ONNX project (fabio-sim), behind the
//! same [`Extractor`] / [`Matcher`] interfaces:
//!
//! - extractors (SuperPoint, DISK, ALIKED): input `image` (1,1,H,W) grey or (1,3,H,W) RGB in
//!   [0, 1] → `keypoints` (1,N,2) pixels of the input (OpenCV convention), `scores` (1,N),
//!   `descriptors` (1,N,D);
//! - matchers (LightGlue): `kpts0` (1,M,2), `kpts1` (1,N,2) normalised as
//!   `(k − [W/2, H/2]) / (max(W,H)/2)`, `desc0`, `desc1` → either `matches0` (K,2) + `mscores0` (K),
//!   or `matches0` (1,M) (index or −1) + `mscores0` (1,M), or `scores` (1,M+1,N+1) (log-assignment,
//!   as XFeat's LighterGlue).
//!
//! The contract is recognised from the names and shapes. A manifest beside the model,
//! `<model>.onnx.manifest` with `key = value` lines, can rename tensors (`image`, `keypoints`,
//! `scores`, `descriptors`; `kpts0`, `kpts1`, `desc0`, `desc1`, `matches0`, `mscores0`) and set
//! `keypoints_unit = pixels | normalized` (ALIKED's [−1, 1] coordinates). Anything else is
//! `Error::Unsupported` listing the expected names and shapes.

use super::image::{prepare, prepare_exact, Planes};
use super::runtime::{self, IoSpec, Plan};
use super::{check_pair, mutual_argmax, Extractor, Features, ImageView, Match, Matcher};
use crate::{Error, Result};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use tract_onnx::prelude::*;

const EXPECTED_EXTRACTOR: &str = "input `image` (1,1,H,W) or (1,3,H,W) float32 in [0,1]; outputs `keypoints` \
(1,N,2), `scores` (1,N), `descriptors` (1,N,D)";
const EXPECTED_MATCHER: &str = "inputs `kpts0` (1,M,2), `kpts1` (1,N,2), `desc0` (1,M,D), `desc1` (1,N,D) \
float32; outputs `matches0` (K,2) int64 + `mscores0` (K), or `matches0` (1,M) + `mscores0` (1,M), or `scores` \
(1,M+1,N+1)";

/// `key = value` lines of `<model>.manifest`, if the file exists (see [`super::manifest`]).
fn manifest(model: &Path) -> Result<HashMap<String, String>> {
    super::manifest::read_manifest(model)
}

fn name<'a>(man: &'a HashMap<String, String>, key: &'a str) -> &'a str {
    man.get(key).map(|s| s.as_str()).unwrap_or(key)
}

fn find(specs: &[IoSpec], n: &str) -> Option<usize> {
    specs.iter().position(|s| s.name == n)
}

/// How keypoints come out of an extractor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum KeypointUnit {
    Pixels,
    /// ALIKED: [−1, 1] over (W−1, H−1).
    Normalized,
}

/// A LightGlue-ONNX extractor (SuperPoint / DISK / ALIKED).
pub struct OnnxExtractor {
    path: PathBuf,
    model: InferenceModel,
    planes: Planes,
    fixed: Option<(usize, usize)>,
    outputs: [usize; 3],
    unit: KeypointUnit,
    max_image_side: u32,
    max_keypoints: usize,
    exec: multithread::Executor,
    cache: runtime::PlanCache,
}

impl std::fmt::Debug for OnnxExtractor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxExtractor").field("path", &self.path).field("planes", &self.planes).finish()
    }
}

impl OnnxExtractor {
    /// Loads an extractor; images are downscaled to `max_image_side`, sides floored to multiples
    /// of 32 (or resized to the model's fixed size); at most `max_keypoints` are kept (best first).
    pub fn new(model_path: &Path, max_image_side: u32, max_keypoints: usize, threads: usize) -> Result<Self> {
        if max_image_side < 32 || max_keypoints == 0 || threads == 0 {
            return Err(Error::invalid("max_image_side ≥ 32, max_keypoints > 0 and threads > 0 needed"));
        }
        let man = manifest(model_path)?;
        let model = runtime::load_onnx(model_path)?;
        let (ins, outs) = runtime::describe(&model)?;
        let bad = |why: &str| {
            Error::Unsupported(format!(
                "{}: unknown extractor contract ({why}). Expected {EXPECTED_EXTRACTOR} (SuperPoint / DISK / ALIKED \
                 of LightGlue-ONNX, or a manifest); the model has inputs [{}], outputs [{}]",
                model_path.display(),
                runtime::list(&ins),
                runtime::list(&outs)
            ))
        };
        if ins.len() != 1 || ins[0].name != name(&man, "image") {
            return Err(bad("needs one input `image`"));
        }
        let dims = ins[0].dims.clone().ok_or_else(|| bad("input rank unknown"))?;
        if dims.len() != 4 || dims[0].unwrap_or(1) != 1 {
            return Err(bad("input is not (1,C,H,W)"));
        }
        let planes = match dims[1] {
            Some(1) => Planes::Gray,
            Some(3) => Planes::Rgb,
            _ => return Err(bad("input channels must be 1 or 3")),
        };
        let fixed = match (dims[2], dims[3]) {
            (Some(h), Some(w)) if h > 0 && w > 0 => Some((h as usize, w as usize)),
            _ => None,
        };
        let mut outputs = [0usize; 3];
        for (k, key) in ["keypoints", "scores", "descriptors"].iter().enumerate() {
            outputs[k] =
                find(&outs, name(&man, key)).ok_or_else(|| bad(&format!("no output `{}`", name(&man, key))))?;
        }
        let unit = match man.get("keypoints_unit").map(|s| s.as_str()) {
            None | Some("pixels") => KeypointUnit::Pixels,
            Some("normalized") => KeypointUnit::Normalized,
            Some(o) => return Err(Error::invalid(format!("manifest keypoints_unit `{o}`: pixels or normalized"))),
        };
        Ok(OnnxExtractor {
            path: model_path.to_path_buf(),
            model,
            planes,
            fixed,
            outputs,
            unit,
            max_image_side,
            max_keypoints,
            exec: runtime::executor(threads)?,
            cache: runtime::PlanCache::default(),
        })
    }

    fn plan(&mut self, c: usize, w: usize, h: usize) -> Result<Plan> {
        if let Some(p) = self.cache.get((h, w)) {
            return Ok(p);
        }
        let what = format!("{} at {w}×{h}", self.path.display());
        let m = self
            .model
            .clone()
            .with_input_fact(0, f32::fact([1, c, h, w]).into())
            .map_err(|e| runtime::model_err(&what, e))?;
        let p = runtime::optimise(&what, m)?;
        self.cache.insert((h, w), p.clone(), 4);
        Ok(p)
    }
}

/// Values of an output as f32 whatever its numeric type (keypoints may be int64).
fn as_f32(what: &str, v: &TValue) -> Result<Vec<f32>> {
    let t = v.cast_to::<f32>().map_err(|e| runtime::model_err(format!("{what}: not numeric"), e))?;
    let s = t.try_as_plain_ram().and_then(|p| p.as_slice::<f32>().map(|s| s.to_vec()));
    s.map_err(|e| runtime::model_err(what, e))
}

impl Extractor for OnnxExtractor {
    fn fork(&self, threads: usize) -> Result<Option<Box<dyn Extractor>>> {
        if threads == 0 {
            return Err(Error::invalid("threads must be > 0"));
        }
        Ok(Some(Box::new(OnnxExtractor {
            path: self.path.clone(),
            model: self.model.clone(),
            planes: self.planes,
            fixed: self.fixed,
            outputs: self.outputs,
            unit: self.unit,
            max_image_side: self.max_image_side,
            max_keypoints: self.max_keypoints,
            exec: runtime::executor(threads)?,
            cache: self.cache.clone(),
        })))
    }

    fn set_max_keypoints(&mut self, k: usize) -> Result<()> {
        if k == 0 {
            return Err(Error::invalid("max_keypoints must be > 0"));
        }
        self.max_keypoints = k;
        Ok(())
    }

    fn extract(&mut self, image: &ImageView) -> Result<Features> {
        let prep = match self.fixed {
            Some((h, w)) => prepare_exact(image, self.planes, w, h)?,
            None => prepare(image, self.planes, self.max_image_side, 32)?,
        };
        let (c, w, h) = (prep.planes, prep.width, prep.height);
        let plan = self.plan(c, w, h)?;
        let input = runtime::tensor(&[1, c, h, w], &prep.data)?;
        let what = self.path.display().to_string();
        let out = runtime::run(&what, &plan, &self.exec, tvec!(input.into_tvalue()))?;
        let get = |k: usize| out.get(self.outputs[k]).ok_or_else(|| Error::Model(format!("{what}: missing output")));
        let (kv, sv, dv) = (get(0)?, get(1)?, get(2)?);
        let n = sv.len();
        let ks = kv.shape();
        let ds = dv.shape();
        if ks.len() != 3 || ks[1] != n || ks[2] != 2 || ds.len() != 3 || ds[1] != n || ds[2] == 0 {
            return Err(Error::Model(format!(
                "{what}: outputs keypoints {ks:?}, scores {:?}, descriptors {ds:?} do not fit {EXPECTED_EXTRACTOR}",
                sv.shape()
            )));
        }
        let dim = ds[2];
        let (k, s, d) = (as_f32("keypoints", kv)?, as_f32("scores", sv)?, as_f32("descriptors", dv)?);
        let mut order: Vec<usize> = (0..n).filter(|&i| s[i].is_finite()).collect();
        order.sort_by(|&a, &b| s[b].total_cmp(&s[a]));
        order.truncate(self.max_keypoints);
        let mut f = Features::empty(dim, image.width, image.height);
        for i in order {
            let (mut x, mut y) = (k[2 * i], k[2 * i + 1]);
            if self.unit == KeypointUnit::Normalized {
                x = (x + 1.0) / 2.0 * (w as f32 - 1.0);
                y = (y + 1.0) / 2.0 * (h as f32 - 1.0);
            }
            // keypoints on padding are not image content
            if !prep.in_content(x.round(), y.round()) {
                continue;
            }
            let row = &d[i * dim..(i + 1) * dim];
            let nrm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            if !(nrm.is_finite() && nrm > 0.0) {
                continue;
            }
            f.keypoints.push(prep.to_original(x, y));
            f.scores.push(s[i]);
            f.descriptors.extend(row.iter().map(|v| v / nrm));
        }
        Ok(f)
    }
}

/// How a matcher's outputs are read.
#[derive(Clone, Copy, Debug)]
enum MatchOutput {
    /// `matches0` (K,2) + `mscores0` (K) — or (1,M) indices when `per_keypoint`.
    Pairs { matches: usize, mscores: usize },
    /// `scores` (1,M+1,N+1) log-assignment.
    LogAssignment { scores: usize },
}

/// A LightGlue-ONNX matcher (or any model with LighterGlue's `scores` output).
pub struct OnnxLightGlue {
    path: PathBuf,
    plan: Plan,
    inputs: [usize; 4],
    output: MatchOutput,
    min_score: f32,
    exec: multithread::Executor,
}

impl std::fmt::Debug for OnnxLightGlue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxLightGlue").field("path", &self.path).field("output", &self.output).finish()
    }
}

impl OnnxLightGlue {
    /// Loads a matcher and optimises it once (symbolic keypoint counts). `min_score` filters the
    /// matches by probability (0.1 as LightGlue).
    pub fn new(model_path: &Path, min_score: f32, threads: usize) -> Result<Self> {
        if !(min_score.is_finite() && (0.0..1.0).contains(&min_score)) || threads == 0 {
            return Err(Error::invalid(format!("min_score {min_score} must be in [0, 1), threads > 0")));
        }
        let man = manifest(model_path)?;
        let model = runtime::load_onnx(model_path)?;
        let (ins, outs) = runtime::describe(&model)?;
        let bad = |why: &str| {
            Error::Unsupported(format!(
                "{}: unknown matcher contract ({why}). Expected {EXPECTED_MATCHER} (LightGlue-ONNX, or a manifest); \
                 the model has inputs [{}], outputs [{}]",
                model_path.display(),
                runtime::list(&ins),
                runtime::list(&outs)
            ))
        };
        if ins.len() != 4 {
            return Err(bad("needs 4 inputs"));
        }
        let mut inputs = [0usize; 4];
        for (k, key) in ["kpts0", "kpts1", "desc0", "desc1"].iter().enumerate() {
            inputs[k] = find(&ins, name(&man, key)).ok_or_else(|| bad(&format!("no input `{}`", name(&man, key))))?;
        }
        let output =
            if let (Some(m), Some(s)) = (find(&outs, name(&man, "matches0")), find(&outs, name(&man, "mscores0"))) {
                MatchOutput::Pairs { matches: m, mscores: s }
            } else if let Some(s) = find(&outs, name(&man, "scores")) {
                MatchOutput::LogAssignment { scores: s }
            } else {
                return Err(bad("no `matches0` + `mscores0` nor `scores` output"));
            };
        let plan = runtime::optimise(&model_path.display().to_string(), model)?;
        Ok(OnnxLightGlue {
            path: model_path.to_path_buf(),
            plan,
            inputs,
            output,
            min_score,
            exec: runtime::executor(threads)?,
        })
    }
}

impl Matcher for OnnxLightGlue {
    fn match_pair(&mut self, f0: &Features, f1: &Features) -> Result<Vec<Match>> {
        check_pair(f0, f1)?;
        if f0.is_empty() || f1.is_empty() {
            return Ok(vec![]);
        }
        let (m, n, d) = (f0.len(), f1.len(), f0.dim);
        let mut tv: [Option<TValue>; 4] = [None, None, None, None];
        let norm = super::lighterglue::normalize_keypoints;
        tv[self.inputs[0]] = Some(runtime::tensor(&[1, m, 2], &norm(f0))?.into_tvalue());
        tv[self.inputs[1]] = Some(runtime::tensor(&[1, n, 2], &norm(f1))?.into_tvalue());
        tv[self.inputs[2]] = Some(runtime::tensor(&[1, m, d], &f0.descriptors)?.into_tvalue());
        tv[self.inputs[3]] = Some(runtime::tensor(&[1, n, d], &f1.descriptors)?.into_tvalue());
        let what = self.path.display().to_string();
        let out = runtime::run(&what, &self.plan, &self.exec, tv.into_iter().flatten().collect())?;
        let get = |i: usize| out.get(i).ok_or_else(|| Error::Model(format!("{what}: missing output")));
        let th = self.min_score;
        match self.output {
            MatchOutput::LogAssignment { scores } => {
                let v = get(scores)?;
                let (shape, s) = runtime::floats("scores", v)?;
                if shape != [1, m + 1, n + 1] {
                    return Err(Error::Model(format!("{what}: scores {shape:?}, expected [1, {}, {}]", m + 1, n + 1)));
                }
                Ok(mutual_argmax(s, m, n, n + 1, |v| v.exp() > th)
                    .into_iter()
                    .map(|(i0, i1, v)| Match { i0, i1, score: v.exp() })
                    .collect())
            }
            MatchOutput::Pairs { matches, mscores } => {
                let mv = get(matches)?;
                let idx = as_f32("matches0", mv)?;
                let sc = as_f32("mscores0", get(mscores)?)?;
                let shape = mv.shape().to_vec();
                let mut res = vec![];
                if shape.len() == 2 && shape[1] == 2 && !(shape[0] == 1 && m == 2 && sc.len() == m) {
                    // (K, 2) pairs
                    for (k, p) in idx.chunks_exact(2).enumerate() {
                        let s = sc.get(k).copied().unwrap_or(0.0);
                        if p[0] >= 0.0 && p[1] >= 0.0 && (p[0] as usize) < m && (p[1] as usize) < n && s > th {
                            res.push(Match { i0: p[0] as u32, i1: p[1] as u32, score: s });
                        }
                    }
                } else if shape.len() == 2 && shape[0] == 1 && shape[1] == m && sc.len() == m {
                    // (1, M): index into the second set or −1
                    for (i, (&j, &s)) in idx.iter().zip(&sc).enumerate() {
                        if j >= 0.0 && (j as usize) < n && s > th {
                            res.push(Match { i0: i as u32, i1: j as u32, score: s });
                        }
                    }
                } else {
                    return Err(Error::Model(format!(
                        "{what}: matches0 shape {shape:?} does not fit {EXPECTED_MATCHER}"
                    )));
                }
                Ok(res)
            }
        }
    }
}
