//! `biequi._biequi`: the native half of the `biequi` Python package (the typed facade is
//! `python/biequi/__init__.py`; call that, not this).
//!
//! - Inputs: (N, 3) float64 arrays are borrowed without copying when C-contiguous; float32 or strided
//!   arrays are converted once. Anything else raises `biequi.InputError` (a `ValueError`) naming the
//!   shape and dtype it got.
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

use biequi_core::{Error as CoreError, RegisterOptions, Registrar, EMBEDDED_MODEL};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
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

/// An input cloud: a borrowed C-contiguous float64 array, or a converted copy.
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

/// View or convert an (N, 3) float array; `name` is used in the error message.
fn input<'py>(py: Python<'py>, obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Input<'py>> {
    let describe = || -> String {
        match obj.cast::<PyUntypedArray>() {
            Ok(a) => format!("shape {} dtype {}", shape_str(&a.shape()), a.dtype()),
            Err(_) => format!(
                "an object of type {}",
                obj.get_type().name().map(|n| n.to_string()).unwrap_or_default()
            ),
        }
    };
    let bad = || {
        raise(
            py,
            "InputError",
            format!("{name} must be an (N, 3) float32 or float64 array, got {}", describe()),
        )
    };
    let shape_ok = obj
        .cast::<PyUntypedArray>()
        .map(|a| a.ndim() == 2 && a.shape()[1] == 3)
        .unwrap_or(false);
    if !shape_ok {
        return Err(bad());
    }
    if let Ok(a) = obj.cast::<PyArray2<f64>>() {
        let ro = a.readonly();
        // `as_slice` also accepts Fortran order, whose memory is not row-major: check C order.
        if a.is_c_contiguous() && ro.as_slice().is_ok() {
            return Ok(Input::Borrowed(ro));
        }
        return Ok(Input::Owned(
            ro.as_array().rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect(),
        ));
    }
    if let Ok(a) = obj.cast::<PyArray2<f32>>() {
        let ro = a.readonly();
        return Ok(Input::Owned(
            ro.as_array()
                .rows()
                .into_iter()
                .map(|r| [r[0] as f64, r[1] as f64, r[2] as f64])
                .collect(),
        ));
    }
    Err(bad())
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
    #[pyo3(signature = (weights=None, *, voxel_size=None, threads=None, max_points=None, refine_iterations=None, verify_hypotheses=None, num_correspondences=None, sinkhorn_iterations=None, acceptance_radius=None))]
    fn new(
        py: Python<'_>,
        weights: Option<&Bound<'_, PyAny>>,
        voxel_size: Option<f64>,
        threads: Option<usize>,
        max_points: Option<usize>,
        refine_iterations: Option<usize>,
        verify_hypotheses: Option<usize>,
        num_correspondences: Option<usize>,
        sinkhorn_iterations: Option<usize>,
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
        if threads == Some(0) {
            return Err(raise(py, "InputError", "threads must be at least 1, got 0".into()));
        }
        if num_correspondences == Some(0) {
            return Err(raise(
                py,
                "InputError",
                "num_correspondences must be at least 1, got 0".into(),
            ));
        }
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
        opts.num_correspondences = num_correspondences;
        opts.sinkhorn_iterations = sinkhorn_iterations;
        opts.acceptance_radius = acceptance_radius;
        let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        Ok(Self {
            inner,
            opts,
            threads,
            weights: label,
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
        let x = input(py, reference, "reference")?;
        let y = input(py, source, "source")?;
        let pool = self.pool(py)?;
        let (xr, yr) = (x.points(), y.points());
        let r = detached(py, || pool.install(|| self.inner.register_with(xr, yr, &self.opts)))?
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
    m.add_class::<PyRegistrar>()?;
    m.add_function(wrap_pyfunction!(read_point_cloud, m)?)?;
    m.add_function(wrap_pyfunction!(embedded_weights, m)?)?;
    Ok(())
}
