//! The whole network (`Model`) and its forward pass on two prepared clouds, with an optional trace of
//! every stage (used by the parity tests).

use std::time::Instant;

use crate::backbone::{Backbone, BackboneOutput, Pyramid};
use crate::config::ModelConfig;
use crate::error::{Cloud, Error, Result, WeightsError};
use crate::geometry::{patches, Point};
use crate::layers::Feats;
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

/// The stages of one cloud that need no other cloud: levels and neighbourhoods, backbone, fine features,
/// patches, the superpoints' geometric embedding and the transformer's one-cloud start ([`Model::encode`];
/// a [`crate::PreparedCloud`] keeps them).
#[derive(Debug, Clone)]
pub struct EncodedCloud {
    /// Levels and neighbourhoods.
    pub pyramid: Pyramid,
    /// Encoder and decoder outputs.
    pub backbone: BackboneOutput,
    /// `(N_dense, d_f)`.
    pub fine_features: Vec<f32>,
    /// Patches: dense positions per superpoint.
    pub patches: Vec<Vec<usize>>,
    /// `(N_s, N_s, d_g)`: the geometric structure embedding of the superpoints (§5.2). The largest part of
    /// a big cloud's encoding (1,343 superpoints: 460 MB), and of its pair stages' time when not kept.
    pub geo: Vec<f32>,
    /// The superpoints' features after the transformer's one-cloud start
    /// ([`Transformer::first_self_stage`]).
    pub first_self: Feats,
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
    /// `(N_s, N_s, d_g)` geometric embedding.
    pub geo: Vec<f32>,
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
    /// Geometric structure embedding (one cloud's stage: a prepared cloud has it).
    pub geo_embedding: f64,
    /// Transformer blocks and projections (the one-cloud start is a prepared cloud's, like the embedding).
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

impl Timings {
    /// The stages one cloud goes through alone (prepare to patches, the geometric embedding and the
    /// transformer's one-cloud start).
    fn per_cloud(&mut self) -> [&mut f64; 7] {
        [
            &mut self.prepare,
            &mut self.subsample,
            &mut self.knn,
            &mut self.backbone,
            &mut self.geo_embedding,
            &mut self.transformer,
            &mut self.patches,
        ]
    }
}

/// Run the one-cloud work `a` and `b` concurrently, each recording its stages in its own [`Timings`], and
/// add the wall time to `timings`' per-cloud stages in proportion to each stage's share of the work.
pub(crate) fn join_timed<A: Send, B: Send>(
    a: impl FnOnce(&mut Timings) -> A + Send,
    b: impl FnOnce(&mut Timings) -> B + Send,
    timings: &mut Timings,
) -> (A, B) {
    let t = Instant::now();
    let ((ra, mut ta), (rb, mut tb)) = rayon::join(
        || {
            let mut t = Timings::default();
            (a(&mut t), t)
        },
        || {
            let mut t = Timings::default();
            (b(&mut t), t)
        },
    );
    let wall = t.elapsed().as_secs_f64();
    let stages: Vec<f64> = ta
        .per_cloud()
        .into_iter()
        .zip(tb.per_cloud())
        .map(|(x, y)| *x + *y)
        .collect();
    let work: f64 = stages.iter().sum();
    for (total, stage) in timings.per_cloud().into_iter().zip(stages) {
        *total += if work > 0.0 { wall * stage / work } else { 0.0 };
    }
    (ra, rb)
}

/// The pair stages of one forward pass: transformer, coarse and fine matching, local-to-global.
struct PairTrace {
    transformer: TransformerTrace,
    coarse_features: [Vec<f32>; 2],
    coarse: Vec<CoarseMatch>,
    fine: Vec<FineMatch>,
    pair0_log_p: Option<Vec<f32>>,
}

/// Every intermediate of one forward pass.
#[derive(Debug, Clone)]
pub struct Trace {
    /// Reference and source.
    pub clouds: [CloudTrace; 2],
    /// Per-block features.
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

    /// The stages of the forward pass that see one cloud only, on `p` in model units (centred, scaled):
    /// pyramid ([`Error::TooFewPoints`] when a level is too small), backbone, fine features, patches, the
    /// geometric embedding and [`Transformer::first_self_stage`]. Adds their seconds to `timings`.
    pub fn encode(&self, p: &[Point], cloud: Cloud, timings: &mut Timings) -> Result<EncodedCloud> {
        let cfg = &self.config;
        let t = Instant::now();
        let pyramid = self.pyramid(p, cloud)?;
        let (sub, nn) = pyramid.timings;
        let share = if sub + nn > 0.0 { sub / (sub + nn) } else { 0.5 };
        let wall = t.elapsed().as_secs_f64();
        timings.subsample += wall * share;
        timings.knn += wall * (1.0 - share);
        let t = Instant::now();
        let backbone = self.backbone.forward(p, &pyramid);
        timings.backbone += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (dl, l) = (cfg.dense_level, cfg.num_levels - 1);
        let fine_features = self.fine.features(backbone.dense(cfg));
        let patches = patches(&pyramid.points[dl], &pyramid.points[l], cfg.patch_size);
        timings.patches += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let geo = self.transformer.geo.forward(&pyramid.points[l]);
        timings.geo_embedding += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let first_self = self.transformer.first_self_stage(&backbone.encoder[l], &geo);
        timings.transformer += t.elapsed().as_secs_f64();
        Ok(EncodedCloud {
            pyramid,
            backbone,
            fine_features,
            patches,
            geo,
            first_self,
        })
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
        let (ex, ey) = join_timed(
            |t| self.encode(x, Cloud::Reference, t),
            |t| self.encode(y, Cloud::Source, t),
            timings,
        );
        let (ex, ey) = (ex?, ey?);
        let (pair, lgr) = self.match_pair(&ex, &ey, params, true, timings);
        Ok((Trace::new([ex, ey], pair, &lgr), lgr))
    }

    /// The forward pass from two encoded clouds on: the full trace and the local-to-global result.
    pub(crate) fn run_encoded(
        &self,
        x: &EncodedCloud,
        y: &EncodedCloud,
        params: &RunParams,
        timings: &mut Timings,
    ) -> (Trace, Result<LgrResult>) {
        let (pair, lgr) = self.match_pair(x, y, params, true, timings);
        (Trace::new([x.clone(), y.clone()], pair, &lgr), lgr)
    }

    /// The pooled fine correspondences and the local-to-global result of two encoded clouds, untraced.
    pub(crate) fn correspond(
        &self,
        x: &EncodedCloud,
        y: &EncodedCloud,
        params: &RunParams,
        timings: &mut Timings,
    ) -> (Vec<FineMatch>, Result<LgrResult>) {
        let (pair, lgr) = self.match_pair(x, y, params, false, timings);
        (pair.fine, lgr)
    }

    /// Transformer, coarse and fine matching and local-to-global of two encoded clouds; `traced` keeps the
    /// transformer's per-block features and coarse pair 0's matching matrix.
    fn match_pair(
        &self,
        x: &EncodedCloud,
        y: &EncodedCloud,
        params: &RunParams,
        traced: bool,
        timings: &mut Timings,
    ) -> (PairTrace, Result<LgrResult>) {
        let cfg = &self.config;
        let (px, py) = (&x.pyramid, &y.pyramid);
        let l = cfg.num_levels - 1;
        let mut transformer = TransformerTrace::default();
        let t = Instant::now();
        let (fx, fy) = self.transformer.forward(
            &x.first_self,
            &y.first_self,
            &x.geo,
            &y.geo,
            traced.then_some(&mut transformer),
        );
        timings.transformer += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (nx, ny, d) = (px.points[l].len(), py.points[l].len(), cfg.d_model);
        let coarse = coarse_matching(&fx, &fy, nx, ny, d, params.num_correspondences);
        timings.coarse_matching += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let (fine, pair0_log_p) = fine_matching(
            &x.fine_features,
            &y.fine_features,
            cfg.fine_dim(),
            &x.patches,
            &y.patches,
            &coarse,
            cfg,
            params.sinkhorn_iterations,
            self.fine.dustbin,
            traced,
        );
        timings.fine_matching += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let dl = cfg.dense_level;
        let lgr = local_to_global(
            &px.points[dl],
            &py.points[dl],
            &fine,
            coarse.len(),
            cfg,
            params.acceptance_radius,
        );
        timings.lgr += t.elapsed().as_secs_f64();
        let pair = PairTrace {
            transformer,
            coarse_features: [fx, fy],
            coarse,
            fine,
            pair0_log_p,
        };
        (pair, lgr)
    }
}

impl Trace {
    fn new(clouds: [EncodedCloud; 2], pair: PairTrace, lgr: &Result<LgrResult>) -> Self {
        let [fx, fy] = pair.coarse_features;
        let [x, y] = clouds;
        let cloud = |e: EncodedCloud, coarse_features: Vec<f32>| CloudTrace {
            pyramid: e.pyramid,
            backbone: e.backbone,
            fine_features: e.fine_features,
            coarse_features,
            patches: e.patches,
            geo: e.geo,
        };
        Self {
            clouds: [cloud(x, fx), cloud(y, fy)],
            transformer: pair.transformer,
            coarse: pair.coarse,
            fine: pair.fine,
            pair0_log_p: pair.pair0_log_p,
            lgr: lgr.as_ref().ok().cloned(),
        }
    }
}
