//! Local-to-global registration (§9), float64.

use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::geometry::{dist2, kabsch, Point, Rigid};
use crate::matching::FineMatch;

/// Outcome of LGR.
#[derive(Debug, Clone)]
pub struct LgrResult {
    /// Final `T_ref_src` (model frame).
    pub transform: Rigid,
    /// Inlier mask of the pooled correspondences under the final transform.
    pub inliers: Vec<bool>,
    /// Index of the winning coarse pair (None when the all-correspondence fallback was used).
    pub winner: Option<usize>,
}

/// Whether the correspondence (x, y) lies within `radius` under `t` (`‖t·y − x‖ < radius`): the one inlier
/// test of LGR and of the final result.
pub fn is_inlier(t: &Rigid, x: &Point, y: &Point, radius: f64) -> bool {
    dist2(&t.apply(y), x) < radius * radius
}

fn inlier_mask(t: &Rigid, xs: &[Point], ys: &[Point], radius: f64) -> Vec<bool> {
    xs.iter().zip(ys).map(|(x, y)| is_inlier(t, x, y, radius)).collect()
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
    let mut best: Option<(usize, usize, Rigid)> = None;
    for (p, &(a, b)) in ranges.iter().enumerate() {
        if b - a < cfg.min_patch_correspondences.max(1) {
            continue;
        }
        let t = kabsch(&yy[a..b], &xs[a..b], &w[a..b]);
        let score = xs
            .iter()
            .zip(&yy)
            .filter(|(x, y)| is_inlier(&t, x, y, acceptance_radius))
            .count();
        if best.as_ref().map_or(true, |(_, s, _)| score > *s) {
            best = Some((p, score, t));
        }
    }
    let (winner, mut t) = match best {
        Some((p, _, t)) => (Some(p), t),
        None => (None, kabsch(&yy, &xs, &w)),
    };
    for _ in 0..cfg.refinement_steps {
        let mask = inlier_mask(&t, &xs, &yy, acceptance_radius);
        if mask.iter().filter(|&&m| m).count() < 3 {
            continue;
        }
        let wm: Vec<f64> = w.iter().zip(&mask).map(|(w, &m)| if m { *w } else { 0.0 }).collect();
        t = kabsch(&yy, &xs, &wm);
    }
    let inliers = inlier_mask(&t, &xs, &yy, acceptance_radius);
    Ok(LgrResult {
        transform: t,
        inliers,
        winner,
    })
}
