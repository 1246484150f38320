//! The whole network (`Model`) and its forward pass on two prepared clouds, with an optional trace of
//! every stage (used by the parity tests).

use std::time::Instant;

use crate::backbone::{Backbone, BackboneOutput, Pyramid};
use crate::config::ModelConfig;
use crate::error::{Cloud, Error, Result, WeightsError};
use crate::geometry::{patches, Point};
use crate::lgr::{local_to_global, LgrResult};
use crate::matching::{coarse_matching, fine_matching, CoarseMatch, FineHead, FineMatch};
use crate::transformer::{Transformer, TransformerTrace};
use crate::weights::Vb;

/// BiEquiFormer with its weights.
#[derive(Debug, Clone)]
pub struct Model {
    /// Hyper-parameters.
    pub config: ModelConfig,
    /// `backbone.*`.
    pub backbone: Backbone,
    /// `transformer.*`.
    pub transformer: Transformer,
    /// `fine.*`.
    pub fine: FineHead,
}

/// Per-run knobs the model itself does not fix (already converted to model units).
#[derive(Debug, Clone)]
pub struct RunParams {
    /// Coarse top-K.
    pub num_correspondences: usize,
    /// Sinkhorn iterations.
    pub sinkhorn_iterations: usize,
    /// LGR inlier radius (model units).
    pub acceptance_radius: f64,
}

/// Everything one cloud went through.
#[derive(Debug, Clone)]
pub struct CloudTrace {
    /// Levels and neighbourhoods.
    pub pyramid: Pyramid,
    /// Encoder and decoder outputs.
    pub backbone: BackboneOutput,
    /// `(N_dense, d_f)`.
    pub fine_features: Vec<f32>,
    /// `(N_s, d)` coarse features.
    pub coarse_features: Vec<f32>,
    /// Patches: dense positions per superpoint.
    pub patches: Vec<Vec<usize>>,
}

/// Wall-clock seconds per stage (both clouds together); the stages add up to `total` less the
/// caller's overhead.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    /// Input checks, centring, scaling.
    pub prepare: f64,
    /// Equivariant subsampling. The two clouds' pyramids build concurrently; their wall time is split
    /// between `subsample` and `knn` in proportion to the work each step took.
    pub subsample: f64,
    /// All k-NN queries (see `subsample`).
    pub knn: f64,
    /// Encoder + decoder.
    pub backbone: f64,
    /// Geometric structure embedding.
    pub geo_embedding: f64,
    /// Transformer blocks and projections.
    pub transformer: f64,
    /// Coarse matching.
    pub coarse_matching: f64,
    /// Patches and fine features.
    pub patches: f64,
    /// Sinkhorn and mutual top-k over all coarse pairs.
    pub fine_matching: f64,
    /// Local-to-global registration.
    pub lgr: f64,
    /// Refinement stage: hypothesis verification and ICP (`RegisterOptions::verify_hypotheses`, `refine_iterations`).
    pub refine: f64,
    /// Wall time of the whole call.
    pub total: f64,
}

/// Every intermediate of one forward pass.
#[derive(Debug, Clone)]
pub struct Trace {
    /// Reference and source.
    pub clouds: [CloudTrace; 2],
    /// Geometric embeddings and per-block features.
    pub transformer: TransformerTrace,
    /// Coarse pairs.
    pub coarse: Vec<CoarseMatch>,
    /// Pooled fine correspondences.
    pub fine: Vec<FineMatch>,
    /// `log P` of coarse pair 0, `(m+1, n+1)`.
    pub pair0_log_p: Option<Vec<f32>>,
    /// LGR outcome (model frame).
    pub lgr: Option<LgrResult>,
}

impl Model {
    /// Build from weights (names per docs/MODEL.md).
    pub fn new(cfg: &ModelConfig, vb: Vb<'_>) -> std::result::Result<Self, WeightsError> {
        cfg.validate()?;
        Ok(Self {
            config: cfg.clone(),
            backbone: Backbone::new(vb.pp("backbone"), cfg)?,
            transformer: Transformer::new(vb.pp("transformer"), cfg)?,
            fine: FineHead::new(vb.pp("fine"), cfg)?,
        })
    }

    /// Subsample and check level sizes.
    pub fn pyramid(&self, p: &[Point], cloud: Cloud) -> Result<Pyramid> {
        let pyr = Pyramid::new(p, &self.config);
        let l_n = self.config.num_levels;
        for (l, ix) in pyr.indices.iter().enumerate() {
            let needed = if l == l_n - 1 { 4 } else { 2 };
            if ix.len() < needed {
                return Err(Error::TooFewPoints {
                    cloud,
                    level: l,
                    got: ix.len(),
                    needed,
                });
            }
        }
        Ok(pyr)
    }

    /// The forward pass on two clouds in model units (centred, scaled). Returns the full trace; `lgr` is
    /// `Err(NoCorrespondences)` when fewer than 3 correspondences survive.
    pub fn run(
        &self,
        x: &[Point],
        y: &[Point],
        params: &RunParams,
        timings: &mut Timings,
    ) -> Result<(Trace, Result<LgrResult>)> {
        let cfg = &self.config;
        let t = Instant::now();
        let (px, py) = rayon::join(|| self.pyramid(x, Cloud::Reference), || self.pyramid(y, Cloud::Source));
        let (px, py) = (px?, py?);
        // The two pyramids build concurrently: split their wall time by each step's share of the work.
        let wall = t.elapsed().as_secs_f64();
        let (sub, nn) = (px.timings.0 + py.timings.0, px.timings.1 + py.timings.1);
        let share = if sub + nn > 0.0 { sub / (sub + nn) } else { 0.5 };
        timings.subsample += wall * share;
        timings.knn += wall * (1.0 - share);
        let t = Instant::now();
        let (bx, by) = rayon::join(|| self.backbone.forward(x, &px), || self.backbone.forward(y, &py));
        timings.backbone += t.elapsed().as_secs_f64();
        let l = cfg.num_levels - 1;
        let mut ttrace = TransformerTrace::default();
        let (fx, fy, tt) = self.transformer.forward(
            &px.points[l],
            &py.points[l],
            &bx.encoder[l],
            &by.encoder[l],
            Some(&mut ttrace),
        );
        timings.geo_embedding += tt[0];
        timings.transformer += tt[1];
        let t = Instant::now();
        let (nx, ny, d) = (px.points[l].len(), py.points[l].len(), cfg.d_model);
        let coarse = coarse_matching(&fx, &fy, nx, ny, d, params.num_correspondences);
        timings.coarse_matching += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let dl = cfg.dense_level;
        let ((gx, patx), (gy, paty)) = rayon::join(
            || {
                (
                    self.fine.features(bx.dense(cfg)),
                    patches(&px.points[dl], &px.points[l], cfg.patch_size),
                )
            },
            || {
                (
                    self.fine.features(by.dense(cfg)),
                    patches(&py.points[dl], &py.points[l], cfg.patch_size),
                )
            },
        );
        timings.patches += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let df = cfg.fine_dim();
        let (fine, pair0) = fine_matching(
            &gx,
            &gy,
            df,
            &patx,
            &paty,
            &coarse,
            cfg,
            params.sinkhorn_iterations,
            self.fine.dustbin,
            true,
        );
        timings.fine_matching += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let lgr = local_to_global(
            &px.points[dl],
            &py.points[dl],
            &fine,
            coarse.len(),
            cfg,
            params.acceptance_radius,
        );
        timings.lgr += t.elapsed().as_secs_f64();
        let trace = Trace {
            clouds: [
                CloudTrace {
                    pyramid: px,
                    backbone: bx,
                    fine_features: gx,
                    coarse_features: fx,
                    patches: patx,
                },
                CloudTrace {
                    pyramid: py,
                    backbone: by,
                    fine_features: gy,
                    coarse_features: fy,
                    patches: paty,
                },
            ],
            transformer: ttrace,
            coarse,
            fine,
            pair0_log_p: pair0,
            lgr: lgr.as_ref().ok().cloned(),
        };
        Ok((trace, lgr))
    }
}
