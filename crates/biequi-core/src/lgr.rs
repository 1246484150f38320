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

/// Whether the inlier correspondences `xs ↔ ys` are collinear at the model's resolution on either side
/// (second principal standard deviation below `voxel / 2`, the rule of §2): Kabsch over them leaves the
/// rotation about their line to rounding, so refinement stops there (§9).
fn collinear(xs: &[Point], ys: &[Point], voxel: f64) -> bool {
    [xs, ys]
        .iter()
        .any(|p| covariance_eigenvalues(p)[1].max(0.0).sqrt() < 0.5 * voxel)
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
    // `refinement_steps` re-estimations from the inliers, each with the inlier count of its result. A
    // Kabsch fit over the inliers alone equals the fit over every correspondence with zero weight on the
    // rest, bit for bit (the zero terms add nothing), and once the inliers repeat, every further step
    // reproduces the same transform: stopping there returns what the full loop would.
    let refine = |mut t: Rigid| -> (Rigid, usize) {
        let mut mask = inlier_mask(&t, &xs, &yy, acceptance_radius);
        let (mut xin, mut yin, mut win) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..cfg.refinement_steps {
            xin.clear();
            yin.clear();
            win.clear();
            for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
                xin.push(xs[i]);
                yin.push(yy[i]);
                win.push(w[i]);
            }
            if xin.len() < 3 || collinear(&xin, &yin, cfg.voxel_size) {
                break;
            }
            t = kabsch(&yin, &xin, &win);
            let next = inlier_mask(&t, &xs, &yy, acceptance_radius);
            let settled = next == mask;
            mask = next;
            if settled {
                break;
            }
        }
        (t, mask.iter().filter(|&&m| m).count())
    };
    // Each hypothesis is refined before it is scored, so hypotheses compete at their best: on the
    // validation splits a correct one wins more often than by raw counts (models/TRAINING-LOG.md,
    // "Refinement stage").
    let mut ranked: Vec<(Option<usize>, usize, Rigid)> = ranges
        .par_iter()
        .enumerate()
        .filter(|(_, &(a, b))| b - a >= cfg.min_patch_correspondences.max(1))
        .map(|(p, &(a, b))| {
            let (t, count) = refine(kabsch(&yy[a..b], &xs[a..b], &w[a..b]));
            (Some(p), count, t)
        })
        .collect();
    if ranked.is_empty() {
        let (t, count) = refine(kabsch(&yy, &xs, &w));
        ranked.push((None, count, t));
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
