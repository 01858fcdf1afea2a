//! `adaspace_embedded._native`: the embedded session as a Python extension (PyO3). The
//! Python package (`python/adaspace_embedded/`) wraps `Core` in a `Session` with the gRPC
//! client's method names and result types; this module does the work: argument checks
//! with the gRPC client's and the server's messages, queries with the GIL released, and
//! errors raised as the `adaspace.errors` classes the gRPC client raises.

mod error;
mod session;
mod spec;

use std::{
    cell::RefCell,
    path::PathBuf,
    sync::atomic::{AtomicBool, AtomicU64, Ordering},
    time::Duration,
};

use adaspace_core::ErrorFn;
use numpy::{
    ndarray::{Array1, Array2, Array3},
    IntoPyArray, PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods,
};
use pyo3::{
    exceptions::PyTypeError,
    prelude::*,
    types::{PyBool, PyDict, PyInt, PyList},
};

use error::EmbedError;
use session::Session;
use spec::PolicyArgs;

/// Bumped in every child after `fork()` (the Python package registers the hook), so a
/// session created before the fork knows it is a copy without a worker thread.
static FORK_GENERATION: AtomicU64 = AtomicU64::new(0);

/// The `os.register_at_fork(after_in_child=...)` hook.
#[pyfunction]
fn _after_fork_in_child() {
    FORK_GENERATION.fetch_add(1, Ordering::AcqRel);
}

/// The `adaspace.errors` exception for `e`: the class the gRPC client raises for the
/// same status.
fn py_error(py: Python<'_>, e: &EmbedError) -> PyErr {
    let raise = || -> PyResult<PyErr> {
        let cls = py.import("adaspace.errors")?.getattr(e.code().class_name())?;
        Ok(PyErr::from_value(cls.call1((e.to_string(),))?))
    };
    raise().unwrap_or_else(|import_failed| import_failed)
}

struct Failed(EmbedError);

impl From<EmbedError> for Failed {
    fn from(e: EmbedError) -> Self {
        Self(e)
    }
}

impl From<adaspace_core::SpaceError> for Failed {
    fn from(e: adaspace_core::SpaceError) -> Self {
        Self(e.into())
    }
}

impl From<Failed> for PyErr {
    fn from(Failed(e): Failed) -> Self {
        Python::attach(|py| py_error(py, &e))
    }
}

type Res<T> = Result<T, Failed>;

fn client(msg: String) -> Failed {
    Failed(EmbedError::Client(msg))
}

/// A Python tuple's repr of a shape: `()`, `(3,)`, `(2, 3)`.
fn shape_repr(shape: &[usize]) -> String {
    match shape {
        [one] => format!("({one},)"),
        _ => format!("({})", shape.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")),
    }
}

/// `k` as the gRPC client checks it: an integer (not a bool) in the u32 range.
fn k_arg(k: &Bound<'_, PyAny>) -> Res<u64> {
    let repr = || k.repr().map(|r| r.to_string()).unwrap_or_default();
    if k.is_instance_of::<PyBool>() {
        return Err(client(format!("k must be an integer; got {}", repr())));
    }
    match k.extract::<u64>() {
        Ok(v) if v <= u64::from(u32::MAX) => Ok(v),
        Ok(_) => Err(client(format!(
            "k must be a 32-bit unsigned integer (>= 1); got {}",
            k.str().map(|s| s.to_string()).unwrap_or_default()
        ))),
        // An integer out of range, or not an integer at all (numpy integers pass).
        Err(_) if k.is_instance_of::<PyInt>() || k.hasattr("__index__").unwrap_or(false) => {
            Err(client(format!(
                "k must be a 32-bit unsigned integer (>= 1); got {}",
                k.str().map(|s| s.to_string()).unwrap_or_default()
            )))
        }
        Err(_) => Err(client(format!("k must be an integer; got {}", repr()))),
    }
}

fn error_fn(kind: &str, power: Option<f64>) -> Res<ErrorFn> {
    Ok(match kind {
        "direct" => ErrorFn::Direct,
        "square" => ErrorFn::Square,
        "sqrt" => ErrorFn::Sqrt,
        "power" => match power {
            Some(p) => ErrorFn::power(p)?,
            None => return Err(client("error_fn=\"power\" needs power=<exponent>".into())),
        },
        other => {
            return Err(client(format!(
                "error_fn must be one of ['direct', 'power', 'sqrt', 'square'] or a power \
                 exponent; got {other:?}"
            )))
        }
    })
}

thread_local! {
    /// Per-thread unit-cube import buffer: a stream of queries allocates it once.
    static UNIT: RefCell<Vec<f64>> = const { RefCell::new(Vec::new()) };
}

/// One embedded session. Thread-safe: any number of threads may query at once.
#[pyclass(frozen, module = "adaspace_embedded._native")]
struct Core {
    session: Session,
    /// `FORK_GENERATION` when the session was created.
    generation: u64,
    closed: AtomicBool,
}

impl Core {
    fn wrap(session: Session) -> Self {
        Self {
            session,
            generation: FORK_GENERATION.load(Ordering::Acquire),
            closed: AtomicBool::new(false),
        }
    }

    fn live(&self) -> Res<()> {
        if self.closed.load(Ordering::Acquire) {
            return Err(EmbedError::Closed { id: self.session.shared.id.clone() }.into());
        }
        Ok(())
    }

    fn forked(&self) -> bool {
        self.generation != FORK_GENERATION.load(Ordering::Acquire)
    }

    /// Not closed and not a forked copy: the worker is there.
    fn owned(&self) -> Res<()> {
        self.live()?;
        if self.forked() {
            return Err(EmbedError::Forked { id: self.session.shared.id.clone() }.into());
        }
        Ok(())
    }
}

// One positional argument per Python keyword, as the two pymethods pass them.
#[allow(clippy::too_many_arguments)]
fn policy_args(
    mode: String,
    adapt_every: u64,
    warmup: u64,
    max_iterations: u32,
    holdout_fraction: Option<f64>,
    min_level: u32,
    expansion: String,
    split: Option<String>,
    schedule: (u64, u64, Option<f64>),
    refine_steps: Option<u32>,
) -> PolicyArgs {
    let (min_interval, max_interval, decay_half_life) = schedule;
    PolicyArgs {
        mode,
        adapt_every,
        warmup,
        max_iterations,
        holdout_fraction,
        min_level,
        expansion,
        split,
        min_interval,
        max_interval,
        decay_half_life,
        refine_steps,
    }
}

#[pymethods]
impl Core {
    /// Validates the spec and policy as the server does, builds the initial tree
    /// (adapted to `preset`, a (S, n) float32 array, if it has rows) and starts the
    /// adaptation thread. The GIL is released while the preset is adapted to.
    ///
    /// With `path`: a file there is opened instead (its spec must be this one; its
    /// policy, tree, version and counters are the session's; `id` and `preset` are not
    /// used), and without one the new session is written there before this returns.
    #[new]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (id, low, high, size, error_fn_kind, power, max_depth, name, mode,
        adapt_every, warmup, max_iterations, holdout_fraction, min_level, expansion,
        preset, buffer_samples, path=None, split=None, min_interval=0, max_interval=0,
        decay_half_life=None, refine_steps=None))]
    fn new(
        py: Python<'_>,
        id: String,
        low: Vec<f64>,
        high: Vec<f64>,
        size: u64,
        error_fn_kind: &str,
        power: Option<f64>,
        max_depth: u32,
        name: String,
        mode: String,
        adapt_every: u64,
        warmup: u64,
        max_iterations: u32,
        holdout_fraction: Option<f64>,
        min_level: u32,
        expansion: String,
        preset: Option<&Bound<'_, PyArrayDyn<f32>>>,
        buffer_samples: usize,
        path: Option<PathBuf>,
        split: Option<String>,
        min_interval: u64,
        max_interval: u64,
        decay_half_life: Option<f64>,
        refine_steps: Option<u32>,
    ) -> PyResult<Self> {
        let ef = error_fn(error_fn_kind, power)?;
        let spec = spec::new_spec(low, high, size, ef, max_depth, name).map_err(Failed)?;
        let policy = policy_args(
            mode,
            adapt_every,
            warmup,
            max_iterations,
            holdout_fraction,
            min_level,
            expansion,
            split,
            (min_interval, max_interval, decay_half_life),
            refine_steps,
        )
        .resolve(&spec, None)
        .map_err(Failed)?;
        if let Some(p) = &path {
            let opened = py.detach(|| Session::open(p, Some(&spec), buffer_samples));
            if let Some(session) = opened.map_err(Failed)? {
                return Ok(Self::wrap(session));
            }
        }
        let mut preset_unit = Vec::new();
        if let Some(p) = preset {
            let p = p.readonly();
            let values: Vec<f32> = p.as_array().iter().copied().collect();
            spec.bounds
                .import_batch("preset_samples", &values, &mut preset_unit)
                .map_err(Failed::from)?;
        }
        let session = py
            .detach(|| Session::create(id, spec, policy, &preset_unit, buffer_samples, path))
            .map_err(Failed)?;
        Ok(Self::wrap(session))
    }

    /// The session stored at `path`, whatever its spec (`NotFound` without a file).
    #[staticmethod]
    fn open(py: Python<'_>, path: PathBuf, buffer_samples: usize) -> PyResult<Self> {
        match py.detach(|| Session::open(&path, None, buffer_samples)).map_err(Failed)? {
            Some(session) => Ok(Self::wrap(session)),
            None => Err(Failed(EmbedError::NoFile { path }).into()),
        }
    }

    /// The k nearest actions to each proto-action: `(actions (B, K, n) float32, keys
    /// (B, K) uint64, distances (B, K) float32, version, K, k_truncated)`. A float32
    /// C-contiguous input is read in place; anything else goes through
    /// `numpy.asarray(x, float32)`, as the gRPC client sends it.
    #[pyo3(signature = (proto_actions, k=None, record=true))]
    #[allow(clippy::type_complexity)]
    fn nearest<'py>(
        &self,
        py: Python<'py>,
        proto_actions: &Bound<'py, PyAny>,
        k: Option<&Bound<'py, PyAny>>,
        record: bool,
    ) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>, u64, usize, bool)> {
        self.live()?;
        let shared = &self.session.shared;
        let converted;
        let arr = match proto_actions.cast::<PyArrayDyn<f32>>() {
            Ok(a) => a,
            Err(_) => {
                let np = py.import("numpy")?;
                let f32_dtype = np.getattr("float32")?;
                converted = np.getattr("asarray")?.call1((proto_actions, f32_dtype))?;
                converted.cast::<PyArrayDyn<f32>>()?
            }
        };
        let n = shared.spec.dims();
        let (rows, cols) = match arr.shape() {
            [c] => (1, *c),
            [r, c] => (*r, *c),
            other => {
                return Err(client(format!(
                    "proto_actions must have shape (n,) or (B, n); got {}",
                    shape_repr(other)
                ))
                .into())
            }
        };
        if cols != n {
            return Err(client(format!(
                "proto-actions have {cols} coordinates but session {} has {n} dims",
                shared.id
            ))
            .into());
        }
        let k = match k {
            None => 1,
            Some(k) => k_arg(k)?,
        };
        shared.check_k(k).map_err(Failed)?;
        if rows == 0 {
            return Err(Failed(EmbedError::EmptyBatch { dims: n }).into());
        }
        let can_record = !self.forked();
        let readonly = arr.readonly();
        let answer = UNIT.with_borrow_mut(|unit| -> Res<session::Answer> {
            // Import (box -> unit cube, NaN check) with the GIL held: the array's memory
            // is Python's, and another thread could write to it once the GIL is released.
            match readonly.as_slice() {
                Ok(values) => shared.bounds_import(values, unit)?,
                Err(_) => {
                    let values: Vec<f32> = readonly.as_array().iter().copied().collect();
                    shared.bounds_import(&values, unit)?
                }
            }
            let unit: &[f64] = unit;
            Ok(py.detach(|| shared.answer(unit, k as usize, record, can_record)))
        })?;
        let kk = answer.k;
        let actions = Array3::from_shape_vec((rows, kk, n), answer.found.actions)
            .expect("rows x K x n actions")
            .into_pyarray(py)
            .into_any();
        let keys = Array2::from_shape_vec((rows, kk), answer.found.keys)
            .expect("rows x K keys")
            .into_pyarray(py)
            .into_any();
        let distances = Array2::from_shape_vec((rows, kk), answer.found.distances)
            .expect("rows x K distances")
            .into_pyarray(py)
            .into_any();
        Ok((actions, keys, distances, answer.found.version, kk, answer.k_truncated))
    }

    /// Adapts now and waits for the report (a dict of `AdaptReport` fields), the GIL
    /// released meanwhile. `timeout` (s): past it, `DeadlineExceeded`, and the
    /// adaptation goes on in the background, as on the server.
    #[pyo3(signature = (max_iterations=0, timeout=None))]
    fn adapt<'py>(
        &self,
        py: Python<'py>,
        max_iterations: u32,
        timeout: Option<f64>,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.owned()?;
        let max_iterations =
            spec::max_iterations("max_iterations", max_iterations).map_err(Failed)?;
        let timeout = match timeout {
            Some(t) if t.is_finite() && t >= 0.0 => Some(Duration::from_secs_f64(t)),
            Some(t) => {
                return Err(client(format!(
                    "timeout must be a finite number of seconds >= 0; got {t}"
                ))
                .into())
            }
            None => None,
        };
        let report = py.detach(|| self.session.adapt(max_iterations, timeout)).map_err(Failed)?;
        let d = PyDict::new(py);
        d.set_item("samples", report.samples)?;
        d.set_item("mean_error_before", report.mean_error_before)?;
        d.set_item("mean_error_after", report.mean_error_after)?;
        d.set_item("size_before", report.size_before)?;
        d.set_item("size_after", report.size_after)?;
        d.set_item("pruned", report.pruned)?;
        d.set_item("expanded", report.expanded)?;
        d.set_item("swapped", report.swapped)?;
        d.set_item("stop_reason", report.stop_reason.as_str())?;
        d.set_item("version_before", report.version_before)?;
        d.set_item("version_after", report.version_after)?;
        d.set_item("seconds", report.seconds)?;
        d.set_item("holdout_samples", report.holdout_samples)?;
        d.set_item("holdout_error_before", report.holdout_error_before)?;
        d.set_item("holdout_error_after", report.holdout_error_after)?;
        let iterations = PyList::empty(py);
        for it in &report.iterations {
            let i = PyDict::new(py);
            i.set_item("iteration", it.iteration)?;
            i.set_item("size", it.size)?;
            i.set_item("pruned", it.pruned)?;
            i.set_item("expanded", it.expanded)?;
            i.set_item("changed", it.changed)?;
            i.set_item("mean_node_error", it.mean_node_error)?;
            i.set_item("sample_mean_error", it.sample_mean_error)?;
            iterations.append(i)?;
        }
        d.set_item("iterations", iterations)?;
        Ok(d)
    }

    /// `(version, points (P, n) float64 box coordinates, keys (P,) uint64, levels (P,)
    /// uint32)` of the serving set.
    #[allow(clippy::type_complexity)]
    fn action_set<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<(u64, Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        self.live()?;
        let set = self.session.shared.current();
        let n = set.dims();
        let points = Array2::from_shape_vec((set.len(), n), set.box_points().to_vec())
            .expect("P x n points")
            .into_pyarray(py)
            .into_any();
        let keys = Array1::from(set.keys().to_vec()).into_pyarray(py).into_any();
        let levels: Vec<u32> = set.levels().iter().map(|&l| u32::from(l)).collect();
        let levels = Array1::from(levels).into_pyarray(py).into_any();
        Ok((set.version(), points, keys, levels))
    }

    /// The counters (a dict of `SessionStats` fields; `last_swap_at_ms` 0 = never).
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.live()?;
        let s = self.session.shared.stats();
        let c = s.counters;
        let d = PyDict::new(py);
        d.set_item("queries", c.queries)?;
        d.set_item("recorded_samples", c.recorded_samples)?;
        d.set_item("buffer_fill", s.buffer_fill)?;
        d.set_item("buffer_capacity", s.buffer_capacity)?;
        d.set_item("adaptations", c.adaptations)?;
        d.set_item("swaps", c.swaps)?;
        d.set_item("refused_swaps", c.refused_swaps)?;
        d.set_item("last_mean_error", c.last_mean_error)?;
        d.set_item("best_mean_error", c.best_mean_error)?;
        d.set_item("version", s.version)?;
        d.set_item("points", s.points)?;
        d.set_item("last_swap_at_ms", c.last_swap_at_ms)?;
        d.set_item("resolution_p50", s.distances.resolution)?;
        d.set_item("reach_p50", s.distances.reach)?;
        d.set_item("dropped_samples", s.dropped_samples)?;
        d.set_item("persist_failures", s.persist_failures)?;
        d.set_item("last_schedule_decision", s.schedule.last_decision.as_str())?;
        d.set_item("skipped_adaptations", s.schedule.skipped)?;
        d.set_item("schedule_error_rise", s.schedule.error_rise)?;
        Ok(d)
    }

    /// The spec and the policy, resolved (a dict of `SessionInfo` fields and the
    /// policy's holdout and rules).
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let shared = &self.session.shared;
        let spec = &shared.spec;
        let p = shared.policy();
        let set = shared.current();
        let (kind, power) = match spec.error_fn {
            ErrorFn::Direct => ("direct", 0.0),
            ErrorFn::Square => ("square", 0.0),
            ErrorFn::Sqrt => ("sqrt", 0.0),
            ErrorFn::Power(p) => ("power", p),
        };
        let d = PyDict::new(py);
        d.set_item("id", &shared.id)?;
        d.set_item("name", &spec.name)?;
        d.set_item("dims", spec.dims())?;
        d.set_item("low", spec.bounds.low().to_vec())?;
        d.set_item("high", spec.bounds.high().to_vec())?;
        d.set_item("size", spec.size)?;
        d.set_item("error_fn", kind)?;
        d.set_item("power", power)?;
        d.set_item("adaptation", spec::mode_str(p.mode))?;
        d.set_item("adapt_every", p.adapt_every)?;
        d.set_item("warmup", p.warmup)?;
        d.set_item("max_iterations", p.max_iterations)?;
        d.set_item("max_depth", spec.max_depth)?;
        d.set_item("version", set.version())?;
        d.set_item("points", set.len())?;
        d.set_item("created_at_ms", shared.created_at_ms)?;
        d.set_item("holdout_fraction", p.holdout.fraction())?;
        d.set_item("min_level", p.rules.min_level)?;
        d.set_item("expansion", p.rules.expansion.as_str())?;
        d.set_item("split", p.split.as_str())?;
        d.set_item("min_interval", p.min_interval)?;
        d.set_item("max_interval", p.max_interval)?;
        d.set_item("decay_half_life", p.decay.map(f64::from))?;
        d.set_item("refine_steps", p.refine_steps)?;
        d.set_item("path", shared.path.as_ref().map(|p| p.to_string_lossy().into_owned()))?;
        Ok(d)
    }

    /// Replaces the policy whole (the Python side fills in the current values for the
    /// arguments left out; `split` may only name the session's own). Refused, with
    /// nothing changed, when a value is.
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (mode, adapt_every, warmup, max_iterations, holdout_fraction, min_level,
        expansion, split=None, min_interval=0, max_interval=0, decay_half_life=None,
        refine_steps=None))]
    fn update_policy(
        &self,
        mode: String,
        adapt_every: u64,
        warmup: u64,
        max_iterations: u32,
        holdout_fraction: Option<f64>,
        min_level: u32,
        expansion: String,
        split: Option<String>,
        min_interval: u64,
        max_interval: u64,
        decay_half_life: Option<f64>,
        refine_steps: Option<u32>,
    ) -> PyResult<()> {
        self.owned()?;
        let shared = &self.session.shared;
        let policy = policy_args(
            mode,
            adapt_every,
            warmup,
            max_iterations,
            holdout_fraction,
            min_level,
            expansion,
            split,
            (min_interval, max_interval, decay_half_life),
            refine_steps,
        )
        .resolve(&shared.spec, Some(shared.policy().split))
        .map_err(Failed)?;
        self.session.set_policy(policy);
        Ok(())
    }

    /// Stops the adaptation thread (after the job it is on) and closes the handle.
    fn close(&self, py: Python<'_>) {
        if !self.closed.swap(true, Ordering::AcqRel) && !self.forked() {
            py.detach(|| self.session.stop());
        }
    }

    #[getter]
    fn closed(&self) -> bool {
        self.closed.load(Ordering::Acquire)
    }

    /// Whether this session was inherited through `fork()` (see `EmbedError::Forked`).
    #[getter]
    fn forked_copy(&self) -> bool {
        self.forked()
    }

    fn __reduce__(&self) -> PyResult<()> {
        Err(PyTypeError::new_err(
            "an embedded adaspace session cannot be pickled: it owns an adaptation thread \
             and its state lives in this process; create one per process, or share one \
             session between processes through the gRPC server",
        ))
    }
}

impl session::Shared {
    /// Box rows (f32, as the wire carries them) to unit-cube rows, refusing NaN/inf.
    fn bounds_import(&self, values: &[f32], unit: &mut Vec<f64>) -> Res<()> {
        Ok(self.spec.bounds.import_batch("proto_actions", values, unit)?)
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Core>()?;
    m.add_function(wrap_pyfunction!(_after_fork_in_child, m)?)?;
    Ok(())
}
