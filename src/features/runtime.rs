//! The thin layer over tract shared by the learned extractors and matchers: loading with clear
//! errors, describing a model's inputs/outputs, thread pools, and running without panics.

use crate::{Error, Result};
use std::collections::HashMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::{Mutex, OnceLock};
use tract_onnx::prelude::*;
use tract_onnx::tract_hir::infer::Factoid;

/// An optimised, runnable tract plan.
pub(crate) type Plan = Arc<TypedRunnableModel>;

/// Plans optimised per input size (height, width), most recently used first, shared by an
/// extractor and its forks so that a size is optimised once for all of them.
#[derive(Clone, Default)]
pub(crate) struct PlanCache(Arc<Mutex<Vec<((usize, usize), Plan)>>>);

impl PlanCache {
    fn entries(&self) -> std::sync::MutexGuard<'_, Vec<((usize, usize), Plan)>> {
        // A poisoned lock only means a panic elsewhere while holding it; the list stays valid.
        self.0.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The plan for `key`, moved to the front.
    pub(crate) fn get(&self, key: (usize, usize)) -> Option<Plan> {
        let mut g = self.entries();
        let i = g.iter().position(|(k, _)| *k == key)?;
        let e = g.remove(i);
        let p = e.1.clone();
        g.insert(0, e);
        Some(p)
    }

    /// Adds `plan` for `key` in front, keeping at most `cap` sizes.
    pub(crate) fn insert(&self, key: (usize, usize), plan: Plan, cap: usize) {
        let mut g = self.entries();
        g.retain(|(k, _)| *k != key);
        g.insert(0, (key, plan));
        g.truncate(cap.max(1));
    }
}

/// Runs `f`, turning a panic inside tract into `Error::Model`.
pub(crate) fn no_panic<T>(what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(r) => r,
        Err(p) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            Err(Error::Model(format!("{what}: tract panicked: {msg}")))
        }
    }
}

/// tract's error with its cause chain, as `Error::Model`.
pub(crate) fn model_err(what: impl std::fmt::Display, e: TractError) -> Error {
    Error::Model(format!("{what}: {e:#}"))
}

/// Parses an ONNX file. A missing file names the path and how to get the models.
pub(crate) fn load_onnx(path: &Path) -> Result<InferenceModel> {
    if !path.is_file() {
        return Err(Error::Model(format!(
            "model file {} not found (run `make models` to fetch the XFeat weights and convert them, \
             or pass the model path explicitly)",
            path.display()
        )));
    }
    no_panic(&path.display().to_string(), || {
        tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| model_err(format!("{}: not a readable ONNX model", path.display()), e))
    })
}

/// Name and shape of one model input or output; `dims` is `None` where the rank is unknown and a
/// `None` entry marks a symbolic dimension.
#[derive(Clone, Debug)]
pub(crate) struct IoSpec {
    pub name: String,
    pub dims: Option<Vec<Option<i64>>>,
    pub text: String,
}

fn spec(name: String, fact: &InferenceFact) -> IoSpec {
    let dims = fact.shape.as_concrete_finite().ok().flatten().map(|v| v.into_iter().map(|d| Some(d as i64)).collect());
    // as_concrete_finite is all-or-nothing: fall back to per-dimension values for symbolic shapes
    let dims = dims.or_else(|| {
        if fact.shape.is_open() {
            None
        } else {
            Some(fact.shape.dims().map(|d| d.concretize().and_then(|d| d.to_i64().ok())).collect())
        }
    });
    IoSpec { name, dims, text: format!("{fact:?}") }
}

/// Inputs and outputs of a parsed model, in order.
pub(crate) fn describe(model: &InferenceModel) -> Result<(Vec<IoSpec>, Vec<IoSpec>)> {
    let mut ins = vec![];
    for (i, o) in model.input_outlets().map_err(|e| model_err("inputs", e))?.iter().enumerate() {
        let f = model.input_fact(i).map_err(|e| model_err("input fact", e))?;
        ins.push(spec(model.node(o.node).name.clone(), f));
    }
    let mut outs = vec![];
    for o in model.output_outlets().map_err(|e| model_err("outputs", e))? {
        let name = model.outlet_label(*o).map(|s| s.to_string()).unwrap_or_else(|| model.node(o.node).name.clone());
        let f = model.outlet_fact(*o).map_err(|e| model_err("output fact", e))?;
        outs.push(spec(name, f));
    }
    Ok((ins, outs))
}

/// Human-readable list `name shape, …`.
pub(crate) fn list(specs: &[IoSpec]) -> String {
    specs.iter().map(|s| format!("{} ({})", s.name, s.text)).collect::<Vec<_>>().join(", ")
}

/// One shared tract executor per thread count: rayon pools are not free to create, and a pool per
/// model made every new localizer spawn threads whose malloc arenas outlive them (+18 MB resident
/// in `bench soak` against +3.6 MB with shared pools). The pools hold no state that affects
/// results.
pub(crate) fn executor(threads: usize) -> Result<multithread::Executor> {
    if threads <= 1 {
        return Ok(multithread::Executor::SingleThread);
    }
    static POOLS: OnceLock<Mutex<HashMap<usize, multithread::Executor>>> = OnceLock::new();
    let pools = POOLS.get_or_init(|| Mutex::new(HashMap::new()));
    let mut g = pools.lock().map_err(|_| Error::Model("thread pool registry poisoned".into()))?;
    if let Some(e) = g.get(&threads) {
        return Ok(e.clone());
    }
    let e = no_panic("thread pool", || Ok(multithread::Executor::multithread(threads)))?;
    g.insert(threads, e.clone());
    Ok(e)
}

/// Optimises a typed model and makes it runnable.
pub(crate) fn optimise(what: &str, model: InferenceModel) -> Result<Plan> {
    no_panic(what, || {
        let err = |e| model_err(format!("{what}: optimising"), e);
        #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
        let mut typed = model.into_typed().and_then(|m| m.into_decluttered()).map_err(err)?;
        // Our AVX2 3×3 convolution where tract would take im2col (see `conv3x3`) and attention
        // where tract would run product, softmax, product (see `attention`); none elsewhere.
        #[cfg(target_arch = "x86_64")]
        {
            super::conv3x3::substitute(&mut typed).map_err(err)?;
            super::attention::substitute(&mut typed).map_err(err)?;
        }
        let typed = typed.into_optimized().map_err(err)?;
        typed.into_runnable().map_err(|e| model_err(format!("{what}: planning"), e))
    })
}

/// Runs `f` (a whole tract run) on a worker of `exec`'s pool when no other run is there, else
/// on the calling thread (directly when single-threaded).
///
/// tract's parallel ops each `install` their work into the pool. Called from outside the pool,
/// every such op hands its work to the pool's threads and puts the caller to sleep until they
/// are done, then wakes it for the next op: two thread switches per parallel node, a few
/// hundred per backbone run. From inside one of the pool's workers, rayon runs each `install`
/// in place and the worker takes part in the op's chunks, the other worker stealing the rest.
///
/// One such run at a time, process-wide: a worker waiting inside an op steals queued jobs, and
/// a second whole run stolen there would enter tract's matmul on a thread whose per-thread
/// scratch the first still holds ("RefCell already borrowed", then an abort). Runs that find
/// the slot taken go the old way, from their own thread; what the pool's workers can steal
/// from those are op chunks, which take no such scratch. A `try_lock`, so a thread already
/// inside a run (a caller's rayon worker stealing its next job) never waits on itself.
fn in_pool<T: Send>(exec: &multithread::Executor, f: impl FnOnce() -> T + Send) -> T {
    static SLOT: Mutex<()> = Mutex::new(());
    match exec {
        multithread::Executor::MultiThread(pool) if pool.current_num_threads() > 1 => {
            let guard = match SLOT.try_lock() {
                Ok(g) => Some(g),
                // A panic inside an earlier run (caught by `no_panic`) leaves the slot usable.
                Err(std::sync::TryLockError::Poisoned(p)) => Some(p.into_inner()),
                Err(std::sync::TryLockError::WouldBlock) => None,
            };
            match guard {
                Some(_held) => pool.install(f),
                None => f(),
            }
        }
        _ => f(),
    }
}

/// Runs a plan on the executor.
pub(crate) fn run(what: &str, plan: &Plan, exec: &multithread::Executor, inputs: TVec<TValue>) -> Result<TVec<TValue>> {
    no_panic(what, || {
        in_pool(exec, || multithread::multithread_tract_scope(exec.clone(), || plan.run(inputs)))
            .map_err(|e| model_err(format!("{what}: running"), e))
    })
}

/// A float tensor from a slice and shape.
pub(crate) fn tensor(shape: &[usize], data: &[f32]) -> Result<Tensor> {
    Tensor::from_shape(shape, data).map_err(|e| model_err("input tensor", e))
}

/// Shape and data of a float output.
pub(crate) fn floats<'a>(what: &str, v: &'a TValue) -> Result<(&'a [usize], &'a [f32])> {
    let s = v
        .try_as_plain_ram()
        .and_then(|p| p.as_slice::<f32>())
        .map_err(|e| model_err(format!("{what}: output is not float32"), e))?;
    Ok((v.shape(), s))
}

/// Per-node time of `reps` runs (ms per run), slowest first: (node name, op, ms). For tuning.
pub(crate) fn profile(
    what: &str,
    plan: &Plan,
    exec: &multithread::Executor,
    inputs: TVec<TValue>,
    reps: usize,
) -> Result<Vec<(String, String, f64)>> {
    no_panic(what, || {
        let model = plan.model();
        let mut times = vec![0f64; model.nodes().len()];
        let mut state = plan.spawn().map_err(|e| model_err(what, e))?;
        for _ in 0..reps.max(1) {
            // In the pool, as `run` does, so that the figures are those of a run.
            in_pool(exec, || {
                multithread::multithread_tract_scope(exec.clone(), || {
                    state.run_plan_with_eval(inputs.clone(), |ctx, st, node, input| {
                        let t = std::time::Instant::now();
                        let r = tract_onnx::tract_core::plan::eval(ctx, st, node, input);
                        times[node.id] += t.elapsed().as_secs_f64() * 1e3;
                        r
                    })
                })
            })
            .map_err(|e| model_err(what, e))?;
        }
        let mut v: Vec<(String, String, f64)> = model
            .nodes()
            .iter()
            .map(|n| {
                // The op's own description (e.g. the matmul kernel tract picked) helps tuning.
                let info = n.op().info().map(|v| v.join("; ")).unwrap_or_default();
                let op = if info.is_empty() { n.op().name().to_string() } else { format!("{} [{info}]", n.op().name()) };
                (n.name.clone(), op, times[n.id] / reps.max(1) as f64)
            })
            .collect();
        v.sort_by(|a, b| b.2.total_cmp(&a.2));
        Ok(v)
    })
}

/// Test helpers shared by the kernels' tests (`conv3x3`, `attention`).
#[cfg(test)]
pub(crate) mod testing {
    /// `len` floats uniform in `[lo, hi)` from the project's seeded generator.
    pub(crate) fn uniform(rng: &mut crate::estimate::sampler::SplitMix64, len: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..len).map(|_| lo + (hi - lo) * rng.uniform() as f32).collect()
    }

    /// A converted model (`make models`): `$RENDERLOC_MODELS/<file>`, else `build/models/<file>`
    /// of the checkout; panics with how to get it when absent.
    pub(crate) fn converted_model(file: &str) -> std::path::PathBuf {
        let dir = std::env::var_os("RENDERLOC_MODELS")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("build/models"));
        let path = dir.join(file);
        assert!(path.is_file(), "{} not found (run `make models`)", path.display());
        path
    }
}
