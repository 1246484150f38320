//! The one obvious call: [`Registrar::register`].

use std::borrow::Cow;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use crate::confidence::{measure, ConfidenceModel, Evidence, Signals, Verdict};

use crate::error::{Cloud, Degeneracy, Error, Result, WeightsError};
use crate::geometry::{cap, centroid, covariance_eigenvalues, subsample_level, visit_order, Point, Rigid};
use crate::lgr::is_inlier;
use crate::model::{join_timed, EncodedCloud, Model, RunParams, Timings, Trace};
use crate::refine::{icp, surface_normals, verify, DenseFeatures, Surface, SurfaceNormal};
use crate::voxel::{pair_radius, robust_radius, voxel_for_radius};
use crate::weights::ModelWeights;
use crate::{ModelConfig, PointCloud};

/// The per-cloud point cap that `biequi-small` was trained with (`python -m biequi_ref.train --point-limit`,
/// after thinning at half the voxel size): the default of [`RegisterOptions::max_points`]. Inputs at full
/// density cost the model about half its inlier ratio; caps of 9,000 and 12,000 raised it on validation
/// but not on the test sets, real scans included (models/TRAINING-LOG.md, "Input cap").
pub const TRAINING_POINT_LIMIT: usize = 6000;

/// The default of [`RegisterOptions::refine_iterations`]: ICP from a correct LGR estimate settles in 5–20.
pub const REFINE_ITERATIONS: usize = 30;

/// The default of [`RegisterOptions::verify_hypotheses`]. On every validation set (real and synthetic) the
/// verification score chooses correctly on 11 pairs more from the best 16 than from the best 8 (mostly in low
/// overlap, where the correct hypothesis often ranks low; models/TRAINING-LOG.md, "Verification by spread"), and
/// the score before it on no more from 32 or 64 ("Verification by agreement and consensus").
pub const VERIFY_HYPOTHESES: usize = 16;

/// The default of [`RegisterOptions::second_look`]: below this confidence the engine registers the pair
/// again at a denser cap and keeps the clearly more confident answer. On the real validation scenes a second
/// look at 0.3 runs on 11 % of the 3DMatch and 51 % of the 3DLoMatch pairs (models/TRAINING-LOG.md, "Second
/// look", "Confidence refit").
pub const SECOND_LOOK_BELOW: f64 = 0.3;

/// The second look's thinning cap, as a multiple of [`RegisterOptions::max_points`]: a denser input gives
/// the model other superpoints and other matches, and on the pairs the first look gets wrong, often right ones.
pub const SECOND_LOOK_POINTS: f64 = 1.5;

/// How much more confident the second look's answer must be to replace the first. Two answers about as
/// confident are ones the engine cannot tell apart, and a choice between them by a hair's breadth would turn
/// with the poses wherever the denser look's own signals do (models/TRAINING-LOG.md, "Confidence refit").
pub const SECOND_LOOK_MARGIN: f64 = 0.01;

/// Options of one registration. Every field defaults to `None`, meaning "use the model's value".
///
/// ```
/// let o = biequi_core::RegisterOptions::default().with_threads(2).with_voxel_size(0.05);
/// assert_eq!(o.threads, Some(2));
/// ```
#[derive(Debug, Clone, Default, PartialEq)]
#[non_exhaustive]
pub struct RegisterOptions {
    /// Voxel size of the input data in the input's units: the engine scales the inputs by
    /// `config.voxel_size / voxel_size` and scales the translation back — exact, since the model uses no
    /// other absolute length. `None` (default): auto, estimated from the inputs
    /// ([`voxel::auto_voxel_size`](crate::voxel::auto_voxel_size)); indoor scans in metres get
    /// `config.voxel_size` (0.025 m for `small`), the model's training scale. A [`PreparedCloud`] carries
    /// the size it was prepared at ([`PreparedCloud::voxel_size`]), and with `None` that size is the
    /// pair's. The value used is [`Registration::voxel_size`].
    pub voxel_size: Option<f64>,
    /// Coarse top-K. Default: the weight file's `config.num_correspondences` (512 in the shipped
    /// `biequi-small.safetensors`, chosen on real validation scans; 256 in [`ModelConfig::small`], which
    /// trains with it).
    pub num_correspondences: Option<usize>,
    /// Sinkhorn iterations. Default: `config.sinkhorn_iterations` (100 for `small`).
    pub sinkhorn_iterations: Option<usize>,
    /// LGR inlier radius in the input's units. Default: `config.acceptance_radius` (0.1 m) scaled like
    /// `voxel_size`.
    pub acceptance_radius: Option<f64>,
    /// Thin each input to the density the model was trained at: radius subsampling at half the model's
    /// voxel size (model units), then at growing radii until at most this many points remain — the
    /// trainer's rule ([`geometry::thin`](crate::geometry::thin)), equivariant like every level. `None`
    /// (default): [`TRAINING_POINT_LIMIT`]. `Some(0)`: no thinning; the model sees every input point.
    pub max_points: Option<usize>,
    /// Iterations of the final ICP refinement ([`refine::icp`](crate::refine::icp)) on the clouds the model
    /// saw, pairs within the acceptance radius. `None` (default): [`REFINE_ITERATIONS`]. `Some(0)`: the
    /// local-to-global transform as it is (no verification either).
    pub refine_iterations: Option<usize>,
    /// How many of the best local-to-global hypotheses the refinement stage verifies
    /// ([`refine::verify`](crate::refine::verify): a short ICP each, then the one whose overlapping dense
    /// points agree best in the model's features wins) before the final ICP. `None` (default):
    /// [`VERIFY_HYPOTHESES`]. `Some(0)` or `Some(1)`: the local-to-global winner.
    pub verify_hypotheses: Option<usize>,
    /// When the confidence is below this, register again with the inputs thinned to
    /// [`SECOND_LOOK_POINTS`]× `max_points` and keep that answer if it is more confident by more than
    /// [`SECOND_LOOK_MARGIN`] ([`Registration::looks`] says whether it ran). `None` (default):
    /// [`SECOND_LOOK_BELOW`]. `Some(0.0)`: never. Needs the weight file's confidence model and thinning
    /// (`max_points` not 0). The choice compares pose-invariant confidences, so it moves with the inputs like
    /// every stage.
    pub second_look: Option<f64>,
    /// Worker threads. `None` (default): the current rayon pool (the global pool unless called inside
    /// `ThreadPool::install`). `Some(n)`: the registrar's pool of n threads, built on first use and kept
    /// (clones and concurrent calls share it). Results do not depend on the thread count (bitwise
    /// identical; tested for 1 and 2 threads).
    pub threads: Option<usize>,
}

impl RegisterOptions {
    /// Set [`RegisterOptions::voxel_size`].
    pub fn with_voxel_size(mut self, v: f64) -> Self {
        self.voxel_size = Some(v);
        self
    }
    /// Set [`RegisterOptions::num_correspondences`].
    pub fn with_num_correspondences(mut self, k: usize) -> Self {
        self.num_correspondences = Some(k);
        self
    }
    /// Set [`RegisterOptions::sinkhorn_iterations`].
    pub fn with_sinkhorn_iterations(mut self, n: usize) -> Self {
        self.sinkhorn_iterations = Some(n);
        self
    }
    /// Set [`RegisterOptions::acceptance_radius`].
    pub fn with_acceptance_radius(mut self, r: f64) -> Self {
        self.acceptance_radius = Some(r);
        self
    }
    /// Set [`RegisterOptions::max_points`].
    pub fn with_max_points(mut self, n: usize) -> Self {
        self.max_points = Some(n);
        self
    }

    /// Set [`RegisterOptions::refine_iterations`].
    pub fn with_refine_iterations(mut self, n: usize) -> Self {
        self.refine_iterations = Some(n);
        self
    }

    /// Set [`RegisterOptions::verify_hypotheses`].
    pub fn with_verify_hypotheses(mut self, n: usize) -> Self {
        self.verify_hypotheses = Some(n);
        self
    }

    /// Set [`RegisterOptions::second_look`].
    pub fn with_second_look(mut self, below: f64) -> Self {
        self.second_look = Some(below);
        self
    }

    /// Set [`RegisterOptions::threads`].
    pub fn with_threads(mut self, n: usize) -> Self {
        self.threads = Some(n);
        self
    }
}

/// One fine correspondence, in the caller's indices and coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Correspondence {
    /// Index into the reference input.
    pub ref_index: usize,
    /// Index into the source input.
    pub src_index: usize,
    /// The reference point (input coordinates).
    pub ref_point: [f64; 3],
    /// The source point (input coordinates).
    pub src_point: [f64; 3],
    /// Fine matching score in (0, 1].
    pub score: f32,
    /// Whether it is an inlier of the final transform.
    pub inlier: bool,
}

/// The result of [`Registrar::register`].
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// `T_ref_src` (row-major homogeneous 4×4): `x_ref ≈ R · y_src + t`.
    pub t_ref_src: [[f64; 4]; 4],
    /// Pooled fine correspondences (coarse-pair order).
    pub correspondences: Vec<Correspondence>,
    /// Correspondences within the acceptance radius under `t_ref_src`.
    pub inlier_count: usize,
    /// `inlier_count / correspondences.len()`.
    pub inlier_ratio: f64,
    /// Superpoints of reference and source.
    pub num_superpoints: [usize; 2],
    /// The voxel size the inputs were registered at (input units): [`RegisterOptions::voxel_size`] or
    /// its estimate.
    pub voxel_size: f64,
    /// What the engine measured of its own answer; pose-invariant.
    pub signals: Signals,
    /// The probability that `t_ref_src` meets the 3DMatch criterion (RMSE below 0.2 m at model scale),
    /// from the weight file's calibrated [`ConfidenceModel`]; None when the file has none. Calibrated for
    /// the default options.
    pub confidence: Option<f64>,
    /// [`Verdict::of`] the confidence at the default thresholds; None without a confidence.
    pub verdict: Option<Verdict>,
    /// How many registrations this answer was chosen from: 1, or 2 when the first's confidence was below
    /// [`RegisterOptions::second_look`].
    pub looks: usize,
    /// The thinning cap the answer was registered at: [`RegisterOptions::max_points`], or the second look's.
    pub max_points: usize,
    /// Seconds per stage.
    pub timings: Timings,
}

impl Registration {
    /// The transform as a [`Rigid`].
    pub fn rigid(&self) -> Rigid {
        Rigid::from_array(&self.t_ref_src)
    }
}

/// A loaded model ready to register point clouds.
///
/// ```
/// use biequi_core::{ModelConfig, ModelWeights, Registrar, RegisterOptions};
/// # fn cloud(n: usize, seed: u64) -> Vec<[f64; 3]> {
/// #     let mut r = biequi_core::SplitMix64::new(seed);
/// #     (0..n).map(|_| [r.uniform() * 2.0, r.uniform() * 2.0, r.uniform() * 0.5]).collect()
/// # }
/// // A seeded random model (trained weights load the same way with `Registrar::from_file`).
/// let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 1))?;
/// let reference = cloud(3000, 1);
/// // the source is the reference moved by 1 m along x
/// let source: Vec<[f64; 3]> = reference.iter().map(|p| [p[0] - 1.0, p[1], p[2]]).collect();
/// match reg.register_with(&reference, &source, &RegisterOptions::default().with_threads(1)) {
///     Ok(r) => println!("T_ref_src = {:?}, {} inliers", r.t_ref_src, r.inlier_count),
///     Err(biequi_core::Error::NoCorrespondences { .. }) => {} // possible with random weights
///     Err(e) => return Err(e.into()),
/// }
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone)]
pub struct Registrar {
    model: Model,
    /// Distinguishes loaded models (clones share it), so a [`PreparedCloud`] is only used by its own model.
    id: u64,
    confidence: Option<ConfidenceModel>,
    /// The pools of [`RegisterOptions::threads`], one per thread count, built on first use and kept (clones
    /// share them): a pool per call would start and stop its threads every time.
    pools: Arc<Pools>,
}

/// [`Registrar`]'s kept thread pools: (thread count, pool).
type Pools = Mutex<Vec<(usize, Arc<rayon::ThreadPool>)>>;

/// The next [`Registrar::id`].
static NEXT_MODEL_ID: AtomicU64 = AtomicU64::new(0);

/// A cloud after checks, centring, scaling and thinning: the model frame that
/// [`Registrar::register_traced`]'s trace positions are in.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// The points the model sees, in model units about their centroid.
    pub points: Vec<Point>,
    /// Input index of each of `points`.
    pub input_index: Vec<usize>,
    /// Input coordinates of the model frame's origin.
    pub centroid: Point,
}

/// Bring one input cloud into the model frame, as [`Registrar::register`] does: reject empty, non-finite
/// and degenerate clouds, centre, multiply by `scale` (model units per input unit), then thin at half of
/// `voxel` (model units) to at most `max_points` (0: keep every point) and centre on what is kept.
pub fn prepare(p: &[Point], cloud: Cloud, scale: f64, voxel: f64, max_points: usize) -> Result<Prepared> {
    Ok(Spaced::new(p, cloud, scale, voxel, max_points > 0)?
        .cap(voxel, max_points)
        .0)
}

/// A checked cloud after the first round of thinning (at half the voxel size), which every cap shares:
/// what a second look re-thins from without the raw cloud.
#[derive(Debug)]
struct Spaced {
    /// Model units, about the input centroid; visit order.
    points: Vec<Point>,
    /// Input index of each of `points`.
    input_index: Vec<usize>,
    /// Input coordinates of each of `points`.
    input_points: Vec<Point>,
    /// Input coordinates of the input centroid.
    centroid: Point,
    scale: f64,
}

impl Spaced {
    /// [`prepare`]'s checks, centring and scaling, then the first round of [`thin`](crate::geometry::thin) when `space` (every
    /// point, in input order, otherwise).
    fn new(p: &[Point], cloud: Cloud, scale: f64, voxel: f64, space: bool) -> Result<Self> {
        if p.is_empty() {
            return Err(Error::EmptyCloud { cloud });
        }
        if let Some(index) = p.iter().position(|q| !q.iter().all(|v| v.is_finite())) {
            return Err(Error::NonFinite { cloud, index });
        }
        let c = centroid(p);
        // Centring first is exact for the model (it is translation invariant) and keeps ~1e7 coordinates
        // from eating the float64 mantissa in distances.
        let points: Vec<Point> = p
            .iter()
            .map(|q| [(q[0] - c[0]) * scale, (q[1] - c[1]) * scale, (q[2] - c[2]) * scale])
            .collect();
        if points.iter().all(|q| *q == points[0]) || p.iter().all(|q| q == &p[0]) {
            return Err(Error::Degenerate {
                cloud,
                kind: Degeneracy::AllIdentical,
            });
        }
        // MODEL.md §2 (choice): second principal standard deviation below v/2 (model units) = collinear.
        let ev = covariance_eigenvalues(&points);
        #[allow(clippy::neg_cmp_op_on_partial_ord)] // negated so that NaN fails the check too
        if !(ev[1].max(0.0).sqrt() >= 0.5 * voxel) {
            return Err(Error::Degenerate {
                cloud,
                kind: Degeneracy::Collinear,
            });
        }
        let input_index = if space {
            subsample_level(&points, &visit_order(&points), 0.5 * voxel)
        } else {
            (0..p.len()).collect()
        };
        Ok(Self {
            points: input_index.iter().map(|&i| points[i]).collect(),
            input_points: input_index.iter().map(|&i| p[i]).collect(),
            input_index,
            centroid: c,
            scale,
        })
    }

    /// The rest of [`thin`](crate::geometry::thin) to at most `max_points` (0: every point), in input order, centred on what is
    /// kept, and the kept points' input coordinates.
    fn cap(&self, voxel: f64, max_points: usize) -> (Prepared, Vec<Point>) {
        let mut kept = cap(&self.points, (0..self.points.len()).collect(), 0.5 * voxel, max_points);
        kept.sort_unstable_by_key(|&k| self.input_index[k]);
        // Unthinned, the points are centred already; centring again would only move them by rounding.
        let ck = if max_points == 0 {
            [0.0; 3]
        } else {
            centroid(&kept.iter().map(|&k| self.points[k]).collect::<Vec<_>>())
        };
        let points = kept
            .iter()
            .map(|&k| {
                let q = self.points[k];
                [q[0] - ck[0], q[1] - ck[1], q[2] - ck[2]]
            })
            .collect();
        let (c, s) = (self.centroid, self.scale);
        let prepared = Prepared {
            points,
            input_index: kept.iter().map(|&k| self.input_index[k]).collect(),
            centroid: [c[0] + ck[0] / s, c[1] + ck[1] / s, c[2] + ck[2] / s],
        };
        (prepared, kept.iter().map(|&k| self.input_points[k]).collect())
    }
}

impl Registrar {
    /// Load a weight file from disk.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        Self::new(&std::fs::read(path)?)
    }

    /// Load weights from safetensors bytes: checks metadata (the confidence model too, when the file has
    /// one), every tensor's shape and dtype, and rejects files with tensors the model never uses
    /// ([`WeightsError::UnusedTensors`]).
    pub fn new(bytes: &[u8]) -> Result<Self> {
        let w = ModelWeights::from_bytes(bytes)?;
        let model = Model::new(&w.config, w.store.root())?;
        let unused = w.store.unused();
        if !unused.is_empty() {
            return Err(WeightsError::UnusedTensors { names: unused }.into());
        }
        Ok(Self {
            model,
            id: NEXT_MODEL_ID.fetch_add(1, Ordering::Relaxed),
            confidence: w.confidence,
            pools: Arc::default(),
        })
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.model.config
    }

    /// The calibrated confidence model of the weight file, if it has one.
    pub fn confidence_model(&self) -> Option<&ConfidenceModel> {
        self.confidence.as_ref()
    }

    /// The network (for research use of the pieces).
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Register `source` onto `reference` with default options. Points: any [`PointCloud`] (slices,
    /// `Vec`s or arrays of `[f64; 3]`, `[f32; 3]` or `nalgebra::Point3`).
    pub fn register<R, S>(&self, reference: &R, source: &S) -> Result<Registration>
    where
        R: PointCloud + ?Sized,
        S: PointCloud + ?Sized,
    {
        self.register_with(reference, source, &RegisterOptions::default())
    }

    /// Register with options.
    pub fn register_with<R, S>(&self, reference: &R, source: &S, opts: &RegisterOptions) -> Result<Registration>
    where
        R: PointCloud + ?Sized,
        S: PointCloud + ?Sized,
    {
        self.register_prepared(reference, source, opts)
    }

    /// Register with either cloud raw points or a [`PreparedCloud`] (from [`Registrar::prepare_with`] with
    /// the same `max_points`, and the same `voxel_size` or `None`): the result is bitwise that of
    /// [`Registrar::register_with`] on the raw points at [`PreparedCloud::voxel_size`], while the prepared
    /// cloud's own stages are not run again. Its stages' timings are
    /// not in this call's [`Registration::timings`] ([`PreparedCloud::timings`] has them).
    ///
    /// ```
    /// use biequi_core::{Cloud, ModelConfig, ModelWeights, Registrar, RegisterOptions};
    /// # let mut r = biequi_core::SplitMix64::new(3);
    /// # let map: Vec<[f64; 3]> = (0..4000).map(|_| [r.uniform() * 4.0, r.uniform() * 4.0, r.uniform()]).collect();
    /// # let scan: Vec<[f64; 3]> = map.iter().take(2500).map(|p| [p[0] + 0.3, p[1], p[2]]).collect();
    /// let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 1))?;
    /// let opts = RegisterOptions::default().with_threads(1);
    /// let prepared = reg.prepare_with(&map, Cloud::Reference, &opts)?;
    /// // every scan against the map reuses the map's thinning, pyramid, features, embedding and normals
    /// let fast = reg.register_prepared(&prepared, &scan, &opts);
    /// let plain = reg.register_with(&map, &scan, &opts);
    /// match (fast, plain) {
    ///     (Ok(a), Ok(b)) => assert_eq!((a.t_ref_src, a.correspondences), (b.t_ref_src, b.correspondences)),
    ///     (a, b) => assert_eq!(a.err().map(|e| e.to_string()), b.err().map(|e| e.to_string())),
    /// }
    /// # Ok::<(), biequi_core::Error>(())
    /// ```
    pub fn register_prepared<'a, 'b>(
        &self,
        reference: impl Into<CloudInput<'a>>,
        source: impl Into<CloudInput<'b>>,
        opts: &RegisterOptions,
    ) -> Result<Registration> {
        let (reference, source) = (reference.into(), source.into());
        self.in_pool(opts, || self.run(reference, source, opts, false))
            .map(|(r, _)| r)
    }

    /// Register and also return every intermediate (model frame: the centred, scaled and thinned inputs;
    /// indices in the trace count within the thinned clouds).
    pub fn register_traced<R, S>(
        &self,
        reference: &R,
        source: &S,
        opts: &RegisterOptions,
    ) -> Result<(Registration, Trace)>
    where
        R: PointCloud + ?Sized,
        S: PointCloud + ?Sized,
    {
        let (reference, source) = (CloudInput::from(reference), CloudInput::from(source));
        let (r, trace) = self.in_pool(opts, || self.run(reference, source, opts, true))?;
        Ok((r, trace.expect("a traced run keeps its trace")))
    }

    /// Bring one cloud through every stage that depends on it alone, with default options; `role` only
    /// names the cloud in errors. See [`Registrar::prepare_with`].
    pub fn prepare<P: PointCloud + ?Sized>(&self, points: &P, role: Cloud) -> Result<PreparedCloud> {
        self.prepare_with(points, role, &RegisterOptions::default())
    }

    /// Bring one cloud through every stage that depends on it alone (checks, centring, scaling, thinning,
    /// pyramid and neighbourhoods, backbone and fine features, patches, ICP normals) for
    /// [`Registrar::register_prepared`] as reference or source, any number of times. `opts.voxel_size`
    /// (`None`: auto, estimated from this cloud alone) and `opts.max_points` shape the result, which the
    /// registrations that use it must not contradict; `opts.threads` as in registration. `role` only names
    /// the cloud in errors. The cloud at the second look's cap ([`RegisterOptions::second_look`]) is made the
    /// first time a registration needs it, then kept.
    pub fn prepare_with<P: PointCloud + ?Sized>(
        &self,
        points: &P,
        role: Cloud,
        opts: &RegisterOptions,
    ) -> Result<PreparedCloud> {
        let points = points.points_f64();
        let voxel_size = match opts.voxel_size {
            None => self.auto_voxel(robust_radius(&points)),
            Some(v) => checked_voxel(v)?,
        };
        let settings = self.settings(opts, voxel_size)?;
        self.in_pool(opts, || {
            let t = Instant::now();
            let mut timings = Timings::default();
            let prepared = self.prepare_cloud(&points, role, &settings, &mut timings)?;
            let t_normals = Instant::now();
            prepared.normals();
            timings.refine = t_normals.elapsed().as_secs_f64();
            timings.total = t.elapsed().as_secs_f64();
            Ok(PreparedCloud { timings, ..prepared })
        })
    }

    /// The kept pool of `n` threads.
    fn pool(&self, n: usize) -> Result<Arc<rayon::ThreadPool>> {
        // A poisoned lock only means another call panicked while holding it; the list is still whole.
        let mut pools = self.pools.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((_, p)) = pools.iter().find(|(k, _)| *k == n) {
            return Ok(p.clone());
        }
        let p = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .map_err(|e| Error::InvalidOptions(format!("cannot build a {n}-thread pool: {e}")))?;
        let p = Arc::new(p);
        pools.push((n, p.clone()));
        Ok(p)
    }

    /// `f` in a pool of `opts.threads` threads (the current pool when `None`).
    fn in_pool<T: Send>(&self, opts: &RegisterOptions, f: impl FnOnce() -> Result<T> + Send) -> Result<T> {
        match opts.threads {
            Some(0) => Err(Error::InvalidOptions("threads must be ≥ 1".into())),
            Some(n) => self.pool(n)?.install(f),
            None => f(),
        }
    }

    /// [`voxel_for_radius`] of a cloud's or a pair's robust radius; the model's own voxel when the clouds
    /// have no extent, which [`prepare`] rejects with its own error.
    fn auto_voxel(&self, radius: f64) -> f64 {
        let model_voxel = self.model.config.voxel_size;
        voxel_for_radius(radius, model_voxel).unwrap_or(model_voxel)
    }

    /// The voxel size (input units) of a registration: the option, else a prepared cloud's own, else the
    /// pair's estimate. Two prepared clouds that disagree are reported by [`Registrar::prepared`].
    fn pair_voxel(&self, opts: &RegisterOptions, reference: &CloudInput<'_>, source: &CloudInput<'_>) -> Result<f64> {
        match (opts.voxel_size, reference, source) {
            (Some(v), ..) => checked_voxel(v),
            (None, CloudInput::Prepared(p), _) | (None, _, CloudInput::Prepared(p)) => Ok(p.voxel_size),
            (None, CloudInput::Points(x), CloudInput::Points(y)) => Ok(self.auto_voxel(pair_radius(x, y))),
        }
    }

    /// The options in model units for inputs at `voxel_size` (checked by the caller), checked.
    fn settings(&self, opts: &RegisterOptions, voxel_size: f64) -> Result<Settings> {
        let cfg = &self.model.config;
        let scale = cfg.voxel_size / voxel_size;
        let acceptance = match opts.acceptance_radius {
            None => cfg.acceptance_radius,
            Some(r) if r > 0.0 && r.is_finite() => r * scale,
            Some(r) => {
                return Err(Error::InvalidOptions(format!(
                    "acceptance_radius must be positive, got {r}"
                )))
            }
        };
        let params = RunParams {
            num_correspondences: opts.num_correspondences.unwrap_or(cfg.num_correspondences),
            sinkhorn_iterations: opts.sinkhorn_iterations.unwrap_or(cfg.sinkhorn_iterations),
            acceptance_radius: acceptance,
        };
        if params.num_correspondences == 0 {
            return Err(Error::InvalidOptions("num_correspondences must be ≥ 1".into()));
        }
        let second_look = opts.second_look.unwrap_or(SECOND_LOOK_BELOW);
        if !(0.0..=1.0).contains(&second_look) {
            return Err(Error::InvalidOptions(format!(
                "second_look must be a confidence in [0, 1], got {second_look}"
            )));
        }
        Ok(Settings {
            voxel_size,
            scale,
            max_points: opts.max_points.unwrap_or(TRAINING_POINT_LIMIT),
            second_look,
            params,
        })
    }

    /// Checks, centring, scaling, thinning ([`prepare`]) and the model's one-cloud stages; no normals.
    fn prepare_cloud(
        &self,
        points: &[[f64; 3]],
        role: Cloud,
        settings: &Settings,
        timings: &mut Timings,
    ) -> Result<PreparedCloud> {
        let t = Instant::now();
        let voxel = self.model.config.voxel_size;
        let spaced = Spaced::new(points, role, settings.scale, voxel, settings.max_points > 0)?;
        timings.prepare += t.elapsed().as_secs_f64();
        self.cap_and_encode(Arc::new(spaced), role, settings, timings)
    }

    /// [`Registrar::prepare_cloud`] from the first round of thinning on.
    fn cap_and_encode(
        &self,
        spaced: Arc<Spaced>,
        role: Cloud,
        settings: &Settings,
        timings: &mut Timings,
    ) -> Result<PreparedCloud> {
        let t = Instant::now();
        let (frame, input_points) = spaced.cap(self.model.config.voxel_size, settings.max_points);
        timings.prepare += t.elapsed().as_secs_f64();
        let encoded = self.model.encode(&frame.points, role, timings)?;
        Ok(PreparedCloud {
            frame,
            input_points,
            encoded,
            spaced,
            second_look: OnceLock::new(),
            normals: OnceLock::new(),
            model_id: self.id,
            voxel_size: settings.voxel_size,
            scale: settings.scale,
            max_points: settings.max_points,
            timings: Timings::default(),
        })
    }

    /// A prepared cloud for `input`: borrowed when it was prepared with these settings, made otherwise.
    fn prepared<'a>(
        &self,
        input: CloudInput<'a>,
        role: Cloud,
        settings: &Settings,
        timings: &mut Timings,
    ) -> Result<Cow<'a, PreparedCloud>> {
        match input {
            CloudInput::Points(p) => Ok(Cow::Owned(self.prepare_cloud(&p, role, settings, timings)?)),
            CloudInput::Prepared(p) if p.model_id != self.id => Err(Error::InvalidOptions(format!(
                "the prepared {role} was made by another Registrar: prepare it with this one"
            ))),
            CloudInput::Prepared(p) if p.scale == settings.scale && p.max_points == settings.max_points => {
                Ok(Cow::Borrowed(p))
            }
            CloudInput::Prepared(p) => Err(Error::InvalidOptions(format!(
                "the prepared {role} was made at voxel size {} and max_points {}, this registration asks \
                 for {} and {}: prepare both clouds with the same voxel_size and max_points",
                p.voxel_size, p.max_points, settings.voxel_size, settings.max_points
            ))),
        }
    }

    fn run(
        &self,
        reference: CloudInput<'_>,
        source: CloudInput<'_>,
        opts: &RegisterOptions,
        traced: bool,
    ) -> Result<(Registration, Option<Trace>)> {
        let t_all = Instant::now();
        let settings = self.settings(opts, self.pair_voxel(opts, &reference, &source)?)?;
        let mut timings = Timings::default();
        let (x, y) = join_timed(
            |t| self.prepared(reference, Cloud::Reference, &settings, t),
            |t| self.prepared(source, Cloud::Source, &settings, t),
            &mut timings,
        );
        let (mut x, mut y) = (x?, y?);
        let mut best = self.look(&x, &y, &settings, opts, traced, &mut timings)?;
        let unsure = best.0.confidence.is_some_and(|c| c < settings.second_look);
        if unsure && settings.max_points > 0 {
            // A cloud prepared for this call alone gives back its geometric embedding (the largest part of a
            // big cloud's encoding) before the second look makes its own, so the two are never held at once.
            for cloud in [&mut x, &mut y] {
                if let Cow::Owned(p) = cloud {
                    p.encoded.geo = Vec::new();
                }
            }
            let denser = Settings {
                max_points: (settings.max_points as f64 * SECOND_LOOK_POINTS).round() as usize,
                ..settings.clone()
            };
            let (dx, dy) = join_timed(
                |t| self.second_look_cloud(&x, Cloud::Reference, &denser, t),
                |t| self.second_look_cloud(&y, Cloud::Source, &denser, t),
                &mut timings,
            );
            // The second look only ever replaces the first: a failure of its own (no correspondences at
            // that density) leaves the first answer.
            if let (Some(dx), Some(dy)) = (dx, dy) {
                if let Ok(second) = self.look(dx, dy, &denser, opts, traced, &mut timings) {
                    let clearly_better = second
                        .0
                        .confidence
                        .zip(best.0.confidence)
                        .is_some_and(|(s, f)| s > f + SECOND_LOOK_MARGIN);
                    if clearly_better {
                        best = second;
                    }
                }
            }
            best.0.looks = 2;
        }
        timings.total = t_all.elapsed().as_secs_f64();
        best.0.timings = timings;
        Ok(best)
    }

    /// `prepared` capped at the second look's density (made once per prepared cloud, then kept).
    fn second_look_cloud<'p>(
        &self,
        prepared: &'p PreparedCloud,
        role: Cloud,
        settings: &Settings,
        timings: &mut Timings,
    ) -> Option<&'p PreparedCloud> {
        prepared
            .second_look
            .get_or_init(|| {
                let denser = self
                    .cap_and_encode(prepared.spaced.clone(), role, settings, timings)
                    .ok()?;
                if role == Cloud::Reference {
                    denser.normals();
                }
                Some(Box::new(denser))
            })
            .as_deref()
    }

    /// One registration of two prepared clouds (no `timings.total`: the caller's).
    fn look(
        &self,
        x: &PreparedCloud,
        y: &PreparedCloud,
        settings: &Settings,
        opts: &RegisterOptions,
        traced: bool,
        timings: &mut Timings,
    ) -> Result<(Registration, Option<Trace>)> {
        let cfg = &self.model.config;
        let acceptance = settings.params.acceptance_radius;
        let (fine, trace, lgr) = if traced {
            let (trace, lgr) = self
                .model
                .run_encoded(&x.encoded, &y.encoded, &settings.params, timings);
            (trace.fine.clone(), Some(trace), lgr)
        } else {
            let (fine, lgr) = self.model.correspond(&x.encoded, &y.encoded, &settings.params, timings);
            (fine, None, lgr)
        };
        let lgr = lgr?;
        let t = Instant::now();
        let dl = cfg.dense_level;
        // Source: its dense level (a third of the points); reference: every point the model saw.
        let dense = &y.encoded.pyramid.points[dl];
        let normals = x.normals();
        let features = DenseFeatures::new(
            &x.encoded.pyramid.points[dl],
            x.encoded.pyramid.indices[dl].iter().map(|&k| normals[k]).collect(),
            &x.encoded.fine_features,
            &y.encoded.fine_features,
            cfg.fine_dim(),
        );
        let mut verified = None;
        let t_model = match opts.refine_iterations.unwrap_or(REFINE_ITERATIONS) {
            0 => lgr.transform,
            n => {
                let surface = Surface::with_normals(&x.frame.points, normals.iter().map(|n| n.normal).collect());
                let m = opts
                    .verify_hypotheses
                    .unwrap_or(VERIFY_HYPOTHESES)
                    .min(lgr.candidates.len());
                if m > 1 {
                    verified = verify(
                        &surface,
                        dense,
                        &features,
                        &fine,
                        &lgr.candidates[..m],
                        acceptance,
                        cfg.voxel_size,
                    );
                }
                let start = verified.as_ref().map_or(lgr.transform, |v| v.transform);
                icp(&surface, dense, &start, acceptance, n)
            }
        };
        timings.refine += t.elapsed().as_secs_f64();
        // Model frame → input frame: x = R y + (c_x − R c_y + t'/s).
        let r = t_model.r;
        let cx = nalgebra::Vector3::from(x.frame.centroid);
        let cy = nalgebra::Vector3::from(y.frame.centroid);
        let rigid = Rigid {
            r,
            t: cx - r * cy + t_model.t / settings.scale,
        };
        let ix = &x.encoded.pyramid.indices[dl];
        let iy = &y.encoded.pyramid.indices[dl];
        let correspondences: Vec<Correspondence> = fine
            .iter()
            .map(|f| {
                let (kx, ky) = (ix[f.ref_idx], iy[f.src_idx]);
                Correspondence {
                    ref_index: x.frame.input_index[kx],
                    src_index: y.frame.input_index[ky],
                    ref_point: x.input_points[kx],
                    src_point: y.input_points[ky],
                    score: f.score,
                    inlier: is_inlier(&t_model, &x.frame.points[kx], &y.frame.points[ky], acceptance),
                }
            })
            .collect();
        let inlier_count = correspondences.iter().filter(|c| c.inlier).count();
        let l = cfg.num_levels - 1;
        let num_superpoints = [x.encoded.pyramid.indices[l].len(), y.encoded.pyramid.indices[l].len()];
        let signals = measure(&Evidence {
            dense_source: dense,
            features: &features,
            transform: &t_model,
            lgr: &lgr,
            verified: verified.as_ref(),
            inlier_count,
            correspondences: correspondences.len(),
            superpoints: num_superpoints,
            acceptance_radius: acceptance,
            pair_radius: cfg.voxel_size,
        });
        let confidence = self.confidence.as_ref().map(|m| m.confidence(&signals));
        let reg = Registration {
            t_ref_src: rigid.to_array(),
            inlier_ratio: inlier_count as f64 / correspondences.len().max(1) as f64,
            inlier_count,
            correspondences,
            num_superpoints,
            voxel_size: settings.voxel_size,
            signals,
            confidence,
            verdict: confidence.map(Verdict::of),
            looks: 1,
            max_points: settings.max_points,
            timings: Timings::default(),
        };
        Ok((reg, trace))
    }
}

/// [`RegisterOptions`] in model units, checked.
#[derive(Clone)]
struct Settings {
    /// Input units.
    voxel_size: f64,
    /// Model units per input unit: `config.voxel_size / voxel_size`.
    scale: f64,
    /// Thinning cap (0: none).
    max_points: usize,
    /// [`RegisterOptions::second_look`] (0: never).
    second_look: f64,
    params: RunParams,
}

/// One cloud after every stage that depends on it alone ([`Registrar::prepare_with`]); either cloud of
/// [`Registrar::register_prepared`], any number of times. It holds the thinned cloud (at most `max_points`
/// points) and the first round of thinning's points, which a second look re-caps, not the raw input. Its
/// largest part is the superpoints' geometric embedding, `N_s² × d_g` floats: about 9 MB for a 3DMatch
/// fragment's 190 superpoints, 460 MB for a whole 3M-point room's 1,343.
#[derive(Debug, Clone)]
pub struct PreparedCloud {
    frame: Prepared,
    /// Input coordinates of `frame.points`.
    input_points: Vec<Point>,
    encoded: EncodedCloud,
    /// The first round of thinning, which the second look re-caps.
    spaced: Arc<Spaced>,
    /// The cloud at the second look's cap, made the first time a registration needs it.
    second_look: OnceLock<Option<Box<PreparedCloud>>>,
    /// Normals for ICP and verification, made the first time the cloud is a reference (at once by
    /// [`Registrar::prepare_with`]).
    normals: OnceLock<Vec<SurfaceNormal>>,
    /// The [`Registrar::id`] that made it.
    model_id: u64,
    voxel_size: f64,
    scale: f64,
    max_points: usize,
    timings: Timings,
}

impl PreparedCloud {
    /// The points the model sees (model units, about their centroid) and their input indices.
    pub fn frame(&self) -> &Prepared {
        &self.frame
    }

    /// The model's one-cloud stages.
    pub fn encoded(&self) -> &EncodedCloud {
        &self.encoded
    }

    /// The voxel size (input units) it was prepared at: the option, or its own estimate with `None`.
    pub fn voxel_size(&self) -> f64 {
        self.voxel_size
    }

    /// Seconds per stage of the preparation (`refine`: the ICP normals; `total`: the whole call).
    pub fn timings(&self) -> &Timings {
        &self.timings
    }

    fn normals(&self) -> &Vec<SurfaceNormal> {
        self.normals.get_or_init(|| surface_normals(&self.frame.points))
    }
}

/// Either cloud of [`Registrar::register_prepared`]: raw points (any [`PointCloud`]) or a
/// `&PreparedCloud`.
#[derive(Debug, Clone)]
pub enum CloudInput<'a> {
    /// Points in input units, prepared during the call.
    Points(Cow<'a, [Point]>),
    /// A cloud prepared beforehand.
    Prepared(&'a PreparedCloud),
}

impl<'a, C: PointCloud + ?Sized> From<&'a C> for CloudInput<'a> {
    fn from(p: &'a C) -> Self {
        CloudInput::Points(p.points_f64())
    }
}

impl<'a> From<&'a PreparedCloud> for CloudInput<'a> {
    fn from(p: &'a PreparedCloud) -> Self {
        CloudInput::Prepared(p)
    }
}

/// An explicit voxel size, checked.
fn checked_voxel(v: f64) -> Result<f64> {
    if v > 0.0 && v.is_finite() {
        Ok(v)
    } else {
        Err(Error::InvalidOptions(format!(
            "voxel_size must be positive and finite, got {v}"
        )))
    }
}
