//! `biequi._biequi`: the native half of the `biequi` Python package (the typed facade is
//! `python/biequi/__init__.py`; call that, not this).
//!
//! - Inputs: C-contiguous, aligned, native-endian (N, 3) float64 arrays are borrowed without copying;
//!   float32 ones are widened once. The facade (`biequi._points`) brings every other array-like into one
//!   of these forms with numpy, whose failures are Python exceptions (a huge strided or broadcast array
//!   copied here would abort on allocation failure instead); anything else raises `biequi.InputError`
//!   naming the shape and dtype it got.
//! - The GIL is released while Rust works (`Python::detach`), so other Python threads run meanwhile.
//! - Fork safety: each `Registrar` owns its rayon pool, tagged with the process id that built it. In a
//!   forked child (multiprocessing, data loaders) the pool's worker threads do not exist, so the first
//!   call there builds a fresh pool and leaks the dead one (dropping it could wait on locks that
//!   vanished threads held). The global rayon pool is never used.
//! - Errors never cross the boundary as panics: engine errors map to typed exceptions
//!   (`biequi.errors`), and a panic inside the engine is caught and raised as `biequi.BiequiError`.

use std::borrow::Cow;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use biequi_core::{Cloud, CloudInput, Error as CoreError, PreparedCloud, RegisterOptions, Registrar, EMBEDDED_MODEL};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyMemoryError, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyType};

/// An exception class of `biequi.errors` (falls back to `ValueError` if that module is missing).
fn raise(py: Python<'_>, class: &str, msg: String) -> PyErr {
    match py
        .import("biequi.errors")
        .and_then(|m| m.getattr(class))
        .and_then(|c| Ok(c.cast_into::<PyType>()?))
    {
        Ok(cls) => PyErr::from_type(cls, msg),
        Err(_) => PyValueError::new_err(msg),
    }
}

fn core_error(py: Python<'_>, e: CoreError) -> PyErr {
    let msg = e.to_string();
    match e {
        CoreError::EmptyCloud { .. }
        | CoreError::NonFinite { .. }
        | CoreError::Degenerate { .. }
        | CoreError::TooFewPoints { .. }
        | CoreError::InvalidOptions(_) => raise(py, "InputError", msg),
        CoreError::Weights(_) => raise(py, "WeightsError", msg),
        CoreError::NoCorrespondences { .. } => raise(py, "RegistrationError", msg),
        CoreError::Io(ref io) if io.kind() == std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(msg),
        CoreError::Io(_) => PyOSError::new_err(msg),
        #[allow(unreachable_patterns)]
        _ => raise(py, "BiequiError", msg),
    }
}

fn io_error(py: Python<'_>, e: biequi_io::IoError) -> PyErr {
    let msg = e.to_string();
    match e {
        biequi_io::IoError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        biequi_io::IoError::Io { .. } => PyOSError::new_err(msg),
        _ => raise(py, "PointCloudFileError", msg),
    }
}

/// Run engine code with the GIL released, turning a panic into `BiequiError`.
fn detached<T: Send>(py: Python<'_>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    py.detach(|| catch_unwind(AssertUnwindSafe(f))).map_err(|p| {
        let what = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        raise(
            py,
            "BiequiError",
            format!("internal error in the biequi engine (please report): {what}"),
        )
    })
}

/// An input cloud: a borrowed float64 array, or a widened float32 copy.
enum Input<'py> {
    Borrowed(numpy::PyReadonlyArray2<'py, f64>),
    Owned(Vec<[f64; 3]>),
}

impl Input<'_> {
    fn points(&self) -> &[[f64; 3]] {
        match self {
            Input::Borrowed(a) => a.as_slice().expect("checked C-contiguous").as_chunks::<3>().0,
            Input::Owned(v) => v,
        }
    }
}

/// Borrow or widen an (N, 3) float64/float32 array that is C-contiguous and aligned (slices of other
/// memory would be undefined behaviour); `name` is used in the error message.
fn input<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Input<'py>> {
    let bad = |problem: String| raise(py, "InputError", format!("{name} must be {problem}"));
    let Ok(a) = obj.cast::<PyUntypedArray>() else {
        let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_default();
        return Err(bad(format!("an (N, 3) numpy array, got an object of type {ty}")));
    };
    let got = format!("shape {} dtype {}", shape_str(a.shape()), a.dtype());
    if !(a.ndim() == 2 && a.shape()[1] == 3) {
        return Err(bad(format!("an (N, 3) array, got {got}")));
    }
    if !(a.is_c_contiguous() && a.is_aligned()) {
        return Err(bad(format!("C-contiguous and aligned, got {got}")));
    }
    if let Ok(a) = obj.cast::<PyArray2<f64>>() {
        return Ok(Input::Borrowed(a.readonly()));
    }
    if let Ok(a) = obj.cast::<PyArray2<f32>>() {
        let ro = a.readonly();
        let flat = ro.as_slice().expect("checked C-contiguous");
        let mut points = Vec::new();
        points
            .try_reserve_exact(flat.len() / 3)
            .map_err(|_| PyMemoryError::new_err(format!("{name}: no memory to widen {got} to float64")))?;
        points.extend(
            flat.as_chunks::<3>()
                .0
                .iter()
                .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]),
        );
        return Ok(Input::Owned(points));
    }
    Err(bad(format!("native-endian float32 or float64, got {got}")))
}

/// Either cloud of `register`: an array, or a cloud from `Registrar.prepare`.
enum Side<'py> {
    Points(Input<'py>),
    Prepared(Bound<'py, PyPreparedCloud>),
}

impl Side<'_> {
    fn cloud(&self) -> CloudInput<'_> {
        match self {
            Side::Points(p) => CloudInput::from(p.points()),
            Side::Prepared(p) => CloudInput::Prepared(&p.get().inner),
        }
    }
}

fn side<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Side<'py>> {
    match obj.cast::<PyPreparedCloud>() {
        Ok(p) => Ok(Side::Prepared(p.clone())),
        Err(_) => input(py, obj, name).map(Side::Points),
    }
}

/// A cloud brought once through every stage that depends on it alone. See `biequi.Registrar.prepare`.
#[pyclass(frozen, module = "biequi._biequi", name = "PreparedCloud")]
struct PyPreparedCloud {
    inner: PreparedCloud,
}

#[pymethods]
impl PyPreparedCloud {
    /// Points the model sees (after thinning).
    #[getter]
    fn num_points(&self) -> usize {
        self.inner.frame().points.len()
    }

    /// The voxel size (input units) it was prepared at.
    #[getter]
    fn voxel_size(&self) -> f64 {
        self.inner.voxel_size()
    }

    /// Seconds the preparation took.
    #[getter]
    fn seconds(&self) -> f64 {
        self.inner.timings().total
    }

    fn __repr__(&self) -> String {
        format!("biequi.PreparedCloud(num_points={})", self.num_points())
    }
}

/// A shape as Python prints it: `(5, 2)`, `(6,)`.
fn shape_str(s: &[usize]) -> String {
    match s {
        [n] => format!("({n},)"),
        _ => format!("({})", s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    }
}

/// A loaded model. See `biequi.Registrar`.
#[pyclass(frozen, module = "biequi._biequi", name = "Registrar")]
struct PyRegistrar {
    inner: Registrar,
    opts: RegisterOptions,
    threads: usize,
    weights: String,
    /// The safetensors bytes it was loaded from, kept for pickling (`None`: the embedded model, which a
    /// pickle names instead of carrying).
    weight_bytes: Option<Vec<u8>>,
    /// (pid that built it, pool).
    pool: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>>,
}

impl PyRegistrar {
    fn pool(&self, py: Python<'_>) -> PyResult<Arc<rayon::ThreadPool>> {
        let pid = std::process::id();
        let mut g = self.pool.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((p, pool)) = g.as_ref() {
            if *p == pid {
                return Ok(pool.clone());
            }
        }
        if let Some((_, dead)) = g.take() {
            // Forked child: the pool's threads are gone; never drop it (see the module docs).
            std::mem::forget(dead);
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(self.threads)
            .thread_name(|i| format!("biequi-{i}"))
            .build()
            .map_err(|e| raise(py, "BiequiError", format!("cannot start {} threads: {e}", self.threads)))?;
        let pool = Arc::new(pool);
        *g = Some((pid, pool.clone()));
        Ok(pool)
    }
}

#[pymethods]
impl PyRegistrar {
    #[new]
    #[allow(clippy::too_many_arguments)] // one per Python keyword argument
    #[pyo3(signature = (weights=None, *, voxel_size=None, threads=None, max_points=None, refine_iterations=None, verify_hypotheses=None, second_look=None, num_correspondences=None, sinkhorn_iterations=None, acceptance_radius=None))]
    fn new(
        py: Python<'_>,
        weights: Option<&Bound<'_, PyAny>>,
        voxel_size: Option<f64>,
        threads: Option<i64>,
        max_points: Option<i64>,
        refine_iterations: Option<i64>,
        verify_hypotheses: Option<i64>,
        second_look: Option<f64>,
        num_correspondences: Option<i64>,
        sinkhorn_iterations: Option<i64>,
        acceptance_radius: Option<f64>,
    ) -> PyResult<Self> {
        let positive = |name: &str, v: Option<f64>| match v {
            Some(x) if !(x > 0.0 && x.is_finite()) => Err(raise(
                py,
                "InputError",
                format!("{name} must be positive and finite, got {x}"),
            )),
            _ => Ok(()),
        };
        positive("voxel_size", voxel_size)?;
        positive("acceptance_radius", acceptance_radius)?;
        if let Some(p) = second_look.filter(|p| !(0.0..=1.0).contains(p)) {
            return Err(raise(
                py,
                "InputError",
                format!("second_look must be a confidence in [0, 1], got {p}"),
            ));
        }
        // Counts arrive as i64 so that a negative one is an InputError naming it, not an OverflowError.
        let count = |name: &str, v: Option<i64>, least: i64| match v {
            Some(n) if n < least => Err(raise(
                py,
                "InputError",
                format!("{name} must be at least {least}, got {n}"),
            )),
            v => Ok(v.map(|n| n as usize)),
        };
        let threads = count("threads", threads, 1)?;
        let max_points = count("max_points", max_points, 0)?;
        let refine_iterations = count("refine_iterations", refine_iterations, 0)?;
        let verify_hypotheses = count("verify_hypotheses", verify_hypotheses, 0)?;
        let num_correspondences = count("num_correspondences", num_correspondences, 1)?;
        let sinkhorn_iterations = count("sinkhorn_iterations", sinkhorn_iterations, 0)?;
        let (bytes, label): (Cow<'_, [u8]>, String) = match weights {
            None => {
                let m = EMBEDDED_MODEL.ok_or_else(|| {
                    raise(py, "WeightsError", "this build of biequi has no embedded model (models/biequi-small.safetensors was absent when it was built): pass Registrar(weights=PATH)".into())
                })?;
                (Cow::Borrowed(m.bytes), format!("embedded {}", m.name))
            }
            Some(w) => {
                if let Ok(b) = w.cast::<PyBytes>() {
                    (Cow::Owned(b.as_bytes().to_vec()), "<bytes>".to_string())
                } else {
                    let p: PathBuf = w
                        .extract()
                        .map_err(|_| PyValueError::new_err("weights must be a path, bytes or None"))?;
                    let b = std::fs::read(&p).map_err(|e| {
                        let msg = format!("{}: {e}", p.display());
                        if e.kind() == std::io::ErrorKind::NotFound {
                            PyFileNotFoundError::new_err(msg)
                        } else {
                            PyOSError::new_err(msg)
                        }
                    })?;
                    (Cow::Owned(b), p.display().to_string())
                }
            }
        };
        let inner = detached(py, || Registrar::new(&bytes))?.map_err(|e| {
            let err = core_error(py, e);
            raise(py, "WeightsError", format!("{label}: {}", err.value(py)))
        })?;
        let mut opts = RegisterOptions::default();
        opts.voxel_size = voxel_size;
        opts.max_points = max_points;
        opts.refine_iterations = refine_iterations;
        opts.verify_hypotheses = verify_hypotheses;
        opts.second_look = second_look;
        opts.num_correspondences = num_correspondences;
        opts.sinkhorn_iterations = sinkhorn_iterations;
        opts.acceptance_radius = acceptance_radius;
        let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        Ok(Self {
            inner,
            opts,
            threads,
            weights: label,
            weight_bytes: match bytes {
                Cow::Borrowed(_) => None,
                Cow::Owned(b) => Some(b),
            },
            pool: Mutex::new(None),
        })
    }

    /// Register `source` onto `reference`; returns a dict (the facade wraps it).
    fn register<'py>(
        &self,
        py: Python<'py>,
        reference: &Bound<'py, PyAny>,
        source: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let x = side(py, reference, "reference")?;
        let y = side(py, source, "source")?;
        let pool = self.pool(py)?;
        let (xr, yr) = (x.cloud(), y.cloud());
        let r = detached(py, || pool.install(|| self.inner.register_prepared(xr, yr, &self.opts)))?
            .map_err(|e| core_error(py, e))?;
        let k = r.correspondences.len();
        let idx: Vec<i64> = r
            .correspondences
            .iter()
            .flat_map(|c| [c.ref_index as i64, c.src_index as i64])
            .collect();
        let scores: Vec<f32> = r.correspondences.iter().map(|c| c.score).collect();
        let inliers: Vec<bool> = r.correspondences.iter().map(|c| c.inlier).collect();
        let t: Vec<f64> = r.t_ref_src.iter().flatten().copied().collect();
        let d = PyDict::new(py);
        d.set_item(
            "transform",
            Array2::from_shape_vec((4, 4), t).expect("4×4").into_pyarray(py),
        )?;
        d.set_item(
            "correspondences",
            Array2::from_shape_vec((k, 2), idx).expect("K×2").into_pyarray(py),
        )?;
        d.set_item("scores", PyArray1::from_vec(py, scores))?;
        d.set_item("inliers", PyArray1::from_vec(py, inliers))?;
        d.set_item("inlier_count", r.inlier_count)?;
        d.set_item("inlier_ratio", r.inlier_ratio)?;
        d.set_item("num_superpoints", (r.num_superpoints[0], r.num_superpoints[1]))?;
        d.set_item("voxel_size", r.voxel_size)?;
        d.set_item("confidence", r.confidence)?;
        d.set_item("verdict", r.verdict.map(|v| v.as_str()))?;
        d.set_item("looks", r.looks)?;
        d.set_item("max_points", r.max_points)?;
        let signals = PyDict::new(py);
        for name in biequi_core::Signals::NAMES {
            signals.set_item(name, r.signals.get(name))?;
        }
        d.set_item("signals", signals)?;
        let tm = &r.timings;
        let timings = PyDict::new(py);
        for (name, v) in [
            ("prepare", tm.prepare),
            ("subsample", tm.subsample),
            ("knn", tm.knn),
            ("backbone", tm.backbone),
            ("geo_embedding", tm.geo_embedding),
            ("transformer", tm.transformer),
            ("coarse_matching", tm.coarse_matching),
            ("patches", tm.patches),
            ("fine_matching", tm.fine_matching),
            ("lgr", tm.lgr),
            ("refine", tm.refine),
            ("total", tm.total),
        ] {
            timings.set_item(name, v)?;
        }
        d.set_item("timings", timings)?;
        Ok(d)
    }

    /// Prepare `points` for many registrations; `role` ("reference" or "source") names it in errors.
    #[pyo3(signature = (points, role="reference"))]
    fn prepare(&self, py: Python<'_>, points: &Bound<'_, PyAny>, role: &str) -> PyResult<PyPreparedCloud> {
        let role = match role {
            "reference" => Cloud::Reference,
            "source" => Cloud::Source,
            _ => {
                return Err(raise(
                    py,
                    "InputError",
                    format!("role must be \"reference\" or \"source\", got {role:?}"),
                ))
            }
        };
        let p = input(py, points, "points")?;
        let pool = self.pool(py)?;
        let pr = p.points();
        let inner = detached(py, || pool.install(|| self.inner.prepare_with(pr, role, &self.opts)))?
            .map_err(|e| core_error(py, e))?;
        Ok(PyPreparedCloud { inner })
    }

    /// The model configuration as JSON.
    fn config_json(&self) -> String {
        self.inner.config().to_json()
    }

    /// Worker threads of this registrar.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    /// Where the weights came from.
    #[getter]
    fn weights(&self) -> String {
        self.weights.clone()
    }

    /// The safetensors bytes of a model loaded from a file or bytes; None for the embedded model.
    #[getter]
    fn weight_bytes<'py>(&self, py: Python<'py>) -> Option<Bound<'py, PyBytes>> {
        self.weight_bytes.as_deref().map(|b| PyBytes::new(py, b))
    }

    /// The voxel size option (None: the model's).
    #[getter]
    fn voxel_size(&self) -> Option<f64> {
        self.opts.voxel_size
    }
}

/// Read an (N, 3) float64 array from a .ply, .pcd, .xyz/.txt/.csv or .npy file.
#[pyfunction]
fn read_point_cloud<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let pts = detached(py, || biequi_io::read_point_cloud(&path))?.map_err(|e| io_error(py, e))?;
    let n = pts.len();
    Ok(Array2::from_shape_vec((n, 3), pts.into_flattened())
        .expect("N×3")
        .into_pyarray(py))
}

/// The name of the embedded weight file, or None.
#[pyfunction]
fn embedded_weights() -> Option<&'static str> {
    EMBEDDED_MODEL.map(|m| m.name)
}

#[pymodule]
fn _biequi(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("VERIFY_HYPOTHESES", biequi_core::VERIFY_HYPOTHESES)?;
    m.add("REFINE_ITERATIONS", biequi_core::REFINE_ITERATIONS)?;
    m.add("TRAINING_POINT_LIMIT", biequi_core::TRAINING_POINT_LIMIT)?;
    m.add("SECOND_LOOK_BELOW", biequi_core::SECOND_LOOK_BELOW)?;
    m.add_class::<PyRegistrar>()?;
    m.add_class::<PyPreparedCloud>()?;
    m.add_function(wrap_pyfunction!(read_point_cloud, m)?)?;
    m.add_function(wrap_pyfunction!(embedded_weights, m)?)?;
    Ok(())
}
