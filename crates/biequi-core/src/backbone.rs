//! The multi-level point pyramid (§2–3) and the hybrid encoder/decoder (§4.3).

use std::time::Instant;

use crate::config::ModelConfig;
use crate::error::WeightsError;
use crate::geometry::{knn, subsample, Knn, Point};
use crate::layers::{Feats, HybridConv, HybridUnary};
use crate::weights::Vb;

/// Subsampled levels of one cloud plus every neighbourhood the backbone needs.
#[derive(Debug, Clone)]
pub struct Pyramid {
    /// `I_l`: indices into the input cloud, in visit order.
    pub indices: Vec<Vec<usize>>,
    /// `X_l = P[I_l]`.
    pub points: Vec<Vec<Point>>,
    /// For l ≥ 1, the position of each level-l point within level l−1; for l = 0, its input index.
    pub parent_pos: Vec<Vec<usize>>,
    /// Strided neighbourhoods: level 0 queries X_0 in P; level l queries X_l in X_{l−1}.
    pub knn_down: Vec<Knn>,
    /// Non-strided neighbourhoods: X_l in X_l.
    pub knn_self: Vec<Knn>,
    /// Decoder upsampling: for l < L−1, `knn(X_l, X_{l+1}, 1)`.
    pub knn_up: Vec<Knn>,
    /// Seconds spent subsampling and in k-NN.
    pub timings: (f64, f64),
}

impl Pyramid {
    /// Build levels and neighbourhoods for `p` (already centred and scaled to model units).
    /// Returns the level counts for the caller's `TooFewPoints` check via [`Pyramid::indices`].
    pub fn new(p: &[Point], cfg: &ModelConfig) -> Self {
        let t0 = Instant::now();
        let indices = subsample(p, cfg.voxel_size, cfg.num_levels);
        let points: Vec<Vec<Point>> = indices.iter().map(|ix| ix.iter().map(|&i| p[i]).collect()).collect();
        let mut parent_pos = vec![indices[0].clone()];
        for l in 1..cfg.num_levels {
            // Level l is a subsequence of level l−1 (both in visit order): merge-walk positions.
            let mut pos = Vec::with_capacity(indices[l].len());
            let mut it = 0usize;
            for &i in &indices[l] {
                while indices[l - 1][it] != i {
                    it += 1;
                }
                pos.push(it);
            }
            parent_pos.push(pos);
        }
        let t_sub = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let mut knn_down = Vec::new();
        let mut knn_self = Vec::new();
        let mut knn_up = Vec::new();
        for l in 0..cfg.num_levels {
            let sup: &[Point] = if l == 0 { p } else { &points[l - 1] };
            knn_down.push(knn(&points[l], sup, cfg.knn));
            knn_self.push(if cfg.blocks_per_level > 0 {
                knn(&points[l], &points[l], cfg.knn)
            } else {
                Knn {
                    k: 0,
                    idx: vec![],
                    dist2: vec![],
                }
            });
        }
        for l in 0..cfg.num_levels.saturating_sub(1) {
            knn_up.push(if l >= cfg.dense_level {
                knn(&points[l], &points[l + 1], 1)
            } else {
                Knn {
                    k: 0,
                    idx: vec![],
                    dist2: vec![],
                }
            });
        }
        Self {
            indices,
            points,
            parent_pos,
            knn_down,
            knn_self,
            knn_up,
            timings: (t_sub, t1.elapsed().as_secs_f64()),
        }
    }
}

/// One encoder level: a strided `down` layer and residual `blocks`.
#[derive(Debug, Clone)]
pub struct Level {
    /// Strided layer.
    pub down: HybridConv,
    /// Non-strided residual layers.
    pub blocks: Vec<HybridConv>,
}

/// Encoder outputs per level and the decoder output at the dense level.
#[derive(Debug, Clone)]
pub struct BackboneOutput {
    /// `(S_l, V_l)` for every level.
    pub encoder: Vec<Feats>,
    /// `(S'_l, V'_l)` for `dense_level ≤ l < L−1` (index l; lower entries are empty), then L−1 = encoder.
    pub decoder: Vec<Option<Feats>>,
}

impl BackboneOutput {
    /// Dense features `(S'_dense, V'_dense)`.
    pub fn dense(&self, cfg: &ModelConfig) -> &Feats {
        self.decoder[cfg.dense_level]
            .as_ref()
            .unwrap_or(&self.encoder[cfg.dense_level])
    }
}

/// The hybrid backbone (`backbone.*`).
#[derive(Debug, Clone)]
pub struct Backbone {
    /// `backbone.levels.{l}`.
    pub levels: Vec<Level>,
    /// `backbone.decoder.{l}` for dense_level ≤ l ≤ L−2 (index l; others None).
    pub decoder: Vec<Option<HybridUnary>>,
    cfg: ModelConfig,
}

impl Backbone {
    /// Weights under `backbone`.
    pub fn new(vb: Vb<'_>, cfg: &ModelConfig) -> Result<Self, WeightsError> {
        let l_n = cfg.num_levels;
        let dims: Vec<(usize, usize)> = (0..l_n).map(|l| (cfg.scalar_dims[l], cfg.vector_dims[l])).collect();
        let mut levels = Vec::new();
        for l in 0..l_n {
            let r = cfg.voxel_size * 2f64.powi(l as i32);
            let vl = vb.pp("levels").pp(l);
            let input = if l == 0 { (1, 0) } else { dims[l - 1] };
            let down = HybridConv::new(vl.pp("down"), input, dims[l], r)?;
            let blocks = (0..cfg.blocks_per_level)
                .map(|b| HybridConv::new(vl.pp("blocks").pp(b), dims[l], dims[l], r))
                .collect::<Result<_, _>>()?;
            levels.push(Level { down, blocks });
        }
        let mut decoder = vec![None; l_n];
        for l in (cfg.dense_level..l_n.saturating_sub(1)).rev() {
            let up = dims[l + 1];
            decoder[l] = Some(HybridUnary::new(
                vb.pp("decoder").pp(l),
                (dims[l].0 + up.0, dims[l].1 + up.1),
                dims[l],
            )?);
        }
        Ok(Self {
            levels,
            decoder,
            cfg: cfg.clone(),
        })
    }

    /// Run encoder and decoder on a pyramid built from input points `p`.
    pub fn forward(&self, p: &[Point], pyr: &Pyramid) -> BackboneOutput {
        let cfg = &self.cfg;
        let mut enc: Vec<Feats> = Vec::new();
        for (l, level) in self.levels.iter().enumerate() {
            let x = &pyr.points[l];
            let (sup_pos, sup) = if l == 0 {
                (
                    p,
                    Feats {
                        n: p.len(),
                        cs: 1,
                        cv: 0,
                        s: vec![1.0; p.len()],
                        v: vec![],
                    },
                )
            } else {
                (&pyr.points[l - 1][..], enc[l - 1].clone())
            };
            let ctr = sup.gather(&pyr.parent_pos[l]);
            let mut f = level.down.forward(x, sup_pos, &pyr.knn_down[l], &sup, &ctr);
            for blk in &level.blocks {
                let d = blk.forward(x, x, &pyr.knn_self[l], &f, &f);
                for (a, b) in f.s.iter_mut().zip(&d.s) {
                    *a += *b;
                }
                for (a, b) in f.v.iter_mut().zip(&d.v) {
                    *a += *b;
                }
            }
            enc.push(f);
        }
        let l_n = cfg.num_levels;
        let mut dec: Vec<Option<Feats>> = vec![None; l_n];
        for l in (cfg.dense_level..l_n.saturating_sub(1)).rev() {
            let coarser = dec[l + 1].as_ref().unwrap_or(&enc[l + 1]);
            let up = coarser.gather(&pyr.knn_up[l].idx);
            let cat = enc[l].concat(&up);
            dec[l] = Some(self.decoder[l].as_ref().expect("decoder built").forward(&cat));
        }
        BackboneOutput {
            encoder: enc,
            decoder: dec,
        }
    }
}
