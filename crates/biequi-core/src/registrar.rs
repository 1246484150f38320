//! The one obvious call: [`Registrar::register`].

use std::path::Path;
use std::time::Instant;

use crate::error::{Cloud, Degeneracy, Error, Result, WeightsError};
use crate::geometry::{centroid, covariance_eigenvalues, thin, Point, Rigid};
use crate::lgr::is_inlier;
use crate::model::{Model, RunParams, Timings, Trace};
use crate::refine::{icp, verify, DenseFeatures, Surface};
use crate::voxel::auto_voxel_size;
use crate::weights::ModelWeights;
use crate::{ModelConfig, PointCloud};

/// The per-cloud point cap that `biequi-small` was trained with (`python -m biequi_ref.train --point-limit`,
/// after thinning at half the voxel size): the default of [`RegisterOptions::max_points`]. Inputs at full
/// density cost the model about half its inlier ratio; caps of 9,000 and 12,000 raised it on validation
/// but not on the test sets, real scans included (models/TRAINING-LOG.md, "Input cap").
pub const TRAINING_POINT_LIMIT: usize = 6000;

/// The default of [`RegisterOptions::refine_iterations`]: ICP from a correct LGR estimate settles in 5–20.
pub const REFINE_ITERATIONS: usize = 30;

/// The default of [`RegisterOptions::verify_hypotheses`]. With the shipped weights, on the larger validation
/// splits, feature agreement registered three pairs more from the best 16 than from the best 8 (all in
/// low overlap, where the correct hypothesis often ranks low), and no more from 32 (models/TRAINING-LOG.md,
/// "Larger validation split; sixteen hypotheses verified").
pub const VERIFY_HYPOTHESES: usize = 16;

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
    /// `config.voxel_size` (0.025 m for `small`), the model's training scale. The value used is
    /// [`Registration::voxel_size`].
    pub voxel_size: Option<f64>,
    /// Coarse top-K. Default: `config.num_correspondences` (256 for `small`).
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
    /// Worker threads. `None` (default): the current rayon pool (the global pool unless called inside
    /// `ThreadPool::install`). `Some(n)`: a pool of n threads for this call. Results do not depend on the
    /// thread count (bitwise identical; tested for 1 and 2 threads).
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
}

/// A cloud after checks, centring, scaling and thinning: the model frame that
/// [`Registrar::register_traced`]'s trace positions are in.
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
    if max_points == 0 {
        return Ok(Prepared {
            points,
            input_index: (0..p.len()).collect(),
            centroid: c,
        });
    }
    // Thinned like the training data, then centred on what is kept, as the trainer centres its clouds.
    let input_index = thin(&points, 0.5 * voxel, max_points);
    let kept: Vec<Point> = input_index.iter().map(|&i| points[i]).collect();
    let ck = centroid(&kept);
    let points = kept
        .iter()
        .map(|q| [q[0] - ck[0], q[1] - ck[1], q[2] - ck[2]])
        .collect();
    let centroid = [c[0] + ck[0] / scale, c[1] + ck[1] / scale, c[2] + ck[2] / scale];
    Ok(Prepared {
        points,
        input_index,
        centroid,
    })
}

impl Registrar {
    /// Load a weight file from disk.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        Self::new(&std::fs::read(path)?)
    }

    /// Load weights from safetensors bytes: checks metadata, every tensor's shape and dtype, and rejects
    /// files with tensors the model never uses ([`WeightsError::UnusedTensors`]).
    pub fn new(bytes: &[u8]) -> Result<Self> {
        let w = ModelWeights::from_bytes(bytes)?;
        let model = Model::new(&w.config, w.store.root())?;
        let unused = w.store.unused();
        if !unused.is_empty() {
            return Err(WeightsError::UnusedTensors { names: unused }.into());
        }
        Ok(Self { model })
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.model.config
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
        self.register_traced(reference, source, opts).map(|(r, _)| r)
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
        let (reference, source) = (reference.points_f64(), source.points_f64());
        match opts.threads {
            Some(0) => Err(Error::InvalidOptions("threads must be ≥ 1".into())),
            Some(n) => {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .map_err(|e| Error::InvalidOptions(format!("cannot build a {n}-thread pool: {e}")))?;
                pool.install(|| self.run(&reference, &source, opts))
            }
            None => self.run(&reference, &source, opts),
        }
    }

    fn run(&self, reference: &[Point], source: &[Point], opts: &RegisterOptions) -> Result<(Registration, Trace)> {
        let t_all = Instant::now();
        let cfg = &self.model.config;
        let voxel_size = match opts.voxel_size {
            // No estimate: the clouds have no extent, which `prepare` reports as its own error.
            None => auto_voxel_size(reference, source, cfg.voxel_size).unwrap_or(cfg.voxel_size),
            Some(v) if v > 0.0 && v.is_finite() => v,
            Some(v) => {
                return Err(Error::InvalidOptions(format!(
                    "voxel_size must be positive and finite, got {v}"
                )))
            }
        };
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
        let mut timings = Timings::default();
        let t = Instant::now();
        let max_points = opts.max_points.unwrap_or(TRAINING_POINT_LIMIT);
        let x = prepare(reference, Cloud::Reference, scale, cfg.voxel_size, max_points)?;
        let y = prepare(source, Cloud::Source, scale, cfg.voxel_size, max_points)?;
        timings.prepare = t.elapsed().as_secs_f64();
        let (trace, lgr) = self.model.run(&x.points, &y.points, &params, &mut timings)?;
        let lgr = lgr?;
        let t = Instant::now();
        let t_model = match opts.refine_iterations.unwrap_or(REFINE_ITERATIONS) {
            0 => lgr.transform,
            // Source: its dense level (a third of the points); reference: every point the model saw.
            n => {
                let dl = cfg.dense_level;
                let [rt, st] = &trace.clouds;
                let dense = &st.pyramid.points[dl];
                let surface = Surface::new(&x.points);
                let m = opts
                    .verify_hypotheses
                    .unwrap_or(VERIFY_HYPOTHESES)
                    .min(lgr.candidates.len());
                let start = match m {
                    0 | 1 => lgr.transform,
                    m => {
                        let features = DenseFeatures::new(
                            &rt.pyramid.points[dl],
                            &rt.fine_features,
                            &st.fine_features,
                            cfg.fine_dim(),
                        );
                        verify(
                            &surface,
                            dense,
                            &features,
                            &lgr.candidates[..m],
                            acceptance,
                            cfg.voxel_size,
                        )
                        .unwrap_or(lgr.transform)
                    }
                };
                icp(&surface, dense, &start, acceptance, n)
            }
        };
        timings.refine = t.elapsed().as_secs_f64();
        // Model frame → input frame: x = R y + (c_x − R c_y + t'/s).
        let r = t_model.r;
        let cx = nalgebra::Vector3::from(x.centroid);
        let cy = nalgebra::Vector3::from(y.centroid);
        let rigid = Rigid {
            r,
            t: cx - r * cy + t_model.t / scale,
        };
        let dl = cfg.dense_level;
        let ix = &trace.clouds[0].pyramid.indices[dl];
        let iy = &trace.clouds[1].pyramid.indices[dl];
        let correspondences: Vec<Correspondence> = trace
            .fine
            .iter()
            .map(|f| {
                let inlier = is_inlier(&t_model, &x.points[ix[f.ref_idx]], &y.points[iy[f.src_idx]], acceptance);
                let (ri, si) = (x.input_index[ix[f.ref_idx]], y.input_index[iy[f.src_idx]]);
                Correspondence {
                    ref_index: ri,
                    src_index: si,
                    ref_point: reference[ri],
                    src_point: source[si],
                    score: f.score,
                    inlier,
                }
            })
            .collect();
        let inlier_count = correspondences.iter().filter(|c| c.inlier).count();
        let l = cfg.num_levels - 1;
        timings.total = t_all.elapsed().as_secs_f64();
        let reg = Registration {
            t_ref_src: rigid.to_array(),
            inlier_ratio: inlier_count as f64 / correspondences.len().max(1) as f64,
            inlier_count,
            correspondences,
            num_superpoints: [
                trace.clouds[0].pyramid.indices[l].len(),
                trace.clouds[1].pyramid.indices[l].len(),
            ],
            voxel_size,
            timings,
        };
        Ok((reg, trace))
    }
}
