//! Local-to-global registration (§9), float64.

use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::geometry::{covariance_eigenvalues, dist2, kabsch, Point, Rigid};
use crate::matching::FineMatch;
use rayon::prelude::*;

/// Outcome of LGR.
#[derive(Debug, Clone)]
pub struct LgrResult {
    /// Final `T_ref_src` (model frame): the best of `candidates`.
    pub transform: Rigid,
    /// Inlier mask of the pooled correspondences under the final transform.
    pub inliers: Vec<bool>,
    /// Index of the winning coarse pair (None when the all-correspondence fallback was used).
    pub winner: Option<usize>,
    /// Every refined hypothesis, best first (inlier count descending, ties: the earlier coarse pair); the
    /// first is `transform`. The engine's verification stage ([`crate::refine::verify`]) chooses among the
    /// leading ones.
    pub candidates: Vec<Rigid>,
    /// The inlier count of each of `candidates` (descending).
    pub inlier_counts: Vec<usize>,
}

/// Whether the correspondence (x, y) lies within `radius` under `t` (`‖t·y − x‖ < radius`): the one inlier
/// test of LGR and of the final result.
pub fn is_inlier(t: &Rigid, x: &Point, y: &Point, radius: f64) -> bool {
    dist2(&t.apply(y), x) < radius * radius
}

fn inlier_mask(t: &Rigid, xs: &[Point], ys: &[Point], radius: f64) -> Vec<bool> {
    xs.iter().zip(ys).map(|(x, y)| is_inlier(t, x, y, radius)).collect()
}

/// Whether the masked correspondences are collinear at the model's resolution on either side (second
/// principal standard deviation below `voxel / 2`, the rule of §2): Kabsch over them leaves the rotation about
/// their line to rounding, so refinement stops there (§9).
fn collinear(xs: &[Point], ys: &[Point], mask: &[bool], voxel: f64) -> bool {
    [xs, ys].iter().any(|p| {
        let kept: Vec<Point> = p.iter().zip(mask).filter(|(_, &m)| m).map(|(q, _)| *q).collect();
        covariance_eigenvalues(&kept)[1].max(0.0).sqrt() < 0.5 * voxel
    })
}

/// Run §9 on pooled correspondences. `xr`, `ys`: dense positions of both clouds (model frame).
pub fn local_to_global(
    xr: &[Point],
    ys: &[Point],
    corr: &[FineMatch],
    num_pairs: usize,
    cfg: &ModelConfig,
    acceptance_radius: f64,
) -> Result<LgrResult> {
    if corr.len() < 3 {
        return Err(Error::NoCorrespondences { found: corr.len() });
    }
    let xs: Vec<Point> = corr.iter().map(|c| xr[c.ref_idx]).collect();
    let yy: Vec<Point> = corr.iter().map(|c| ys[c.src_idx]).collect();
    let w: Vec<f64> = corr.iter().map(|c| c.score as f64).collect();
    // Correspondences are pooled in coarse-pair order: contiguous ranges per pair.
    let mut ranges = vec![(0usize, 0usize); num_pairs];
    let mut i = 0;
    while i < corr.len() {
        let p = corr[i].pair;
        let mut j = i;
        while j < corr.len() && corr[j].pair == p {
            j += 1;
        }
        ranges[p] = (i, j);
        i = j;
    }
    let count = |t: &Rigid| {
        xs.iter()
            .zip(&yy)
            .filter(|(x, y)| is_inlier(t, x, y, acceptance_radius))
            .count()
    };
    let refine = |mut t: Rigid| {
        for _ in 0..cfg.refinement_steps {
            let mask = inlier_mask(&t, &xs, &yy, acceptance_radius);
            if mask.iter().filter(|&&m| m).count() < 3 || collinear(&xs, &yy, &mask, cfg.voxel_size) {
                break;
            }
            let wm: Vec<f64> = w.iter().zip(&mask).map(|(w, &m)| if m { *w } else { 0.0 }).collect();
            t = kabsch(&yy, &xs, &wm);
        }
        t
    };
    // Each hypothesis is refined before it is scored, so hypotheses compete at their best: on the
    // validation splits a correct one wins more often than by raw counts (models/TRAINING-LOG.md,
    // "Refinement stage").
    let mut ranked: Vec<(Option<usize>, usize, Rigid)> = ranges
        .par_iter()
        .enumerate()
        .filter(|(_, &(a, b))| b - a >= cfg.min_patch_correspondences.max(1))
        .map(|(p, &(a, b))| {
            let t = refine(kabsch(&yy[a..b], &xs[a..b], &w[a..b]));
            (Some(p), count(&t), t)
        })
        .collect();
    if ranked.is_empty() {
        let t = refine(kabsch(&yy, &xs, &w));
        ranked.push((None, count(&t), t));
    }
    // Stable: ties keep coarse-pair order.
    ranked.sort_by_key(|r| std::cmp::Reverse(r.1));
    let (winner, _, t) = ranked[0];
    let inliers = inlier_mask(&t, &xs, &yy, acceptance_radius);
    Ok(LgrResult {
        transform: t,
        inliers,
        winner,
        inlier_counts: ranked.iter().map(|r| r.1).collect(),
        candidates: ranked.into_iter().map(|(_, _, t)| t).collect(),
    })
}
