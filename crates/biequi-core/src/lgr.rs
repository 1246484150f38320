//! Local-to-global registration (§9), float64.

use crate::config::ModelConfig;
use crate::error::{Error, Result};
use crate::geometry::{covariance_eigenvalues, dist2, kabsch, Point, Rigid};
use crate::matching::FineMatch;
use crate::tensor::use_avx2;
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

/// Pooled correspondences as coordinate columns, for [`Columns::inlier_mask`]: LGR tests every
/// correspondence under every hypothesis (about 2,700 masks of 10,000 on a 3DMatch pair), its hottest loop.
struct Columns {
    x: [Vec<f64>; 3],
    y: [Vec<f64>; 3],
}

impl Columns {
    fn new(xs: &[Point], ys: &[Point]) -> Self {
        let column = |p: &[Point], k: usize| p.iter().map(|q| q[k]).collect();
        Self {
            x: [column(xs, 0), column(xs, 1), column(xs, 2)],
            y: [column(ys, 0), column(ys, 1), column(ys, 2)],
        }
    }

    /// [`is_inlier`] of every correspondence under `t`.
    fn inlier_mask(&self, t: &Rigid, radius: f64) -> Vec<bool> {
        self.within(t, radius * radius)
    }

    /// Whether each correspondence's squared residual under `t` lies below `r2`, the residual bit for bit
    /// `dist2(&t.apply(y), x)`: the same operations in the same order (a 4-wide AVX2 loop where the CPU has
    /// it, see [`use_avx2`]).
    fn within(&self, t: &Rigid, r2: f64) -> Vec<bool> {
        let mut mask = vec![false; self.x[0].len()];
        #[cfg(target_arch = "x86_64")]
        if use_avx2() {
            // SAFETY: the CPU supports AVX2 and FMA (`use_avx2` checked it at runtime).
            unsafe { self.within_avx2(t, r2, &mut mask) };
            return mask;
        }
        self.within_body(t, r2, &mut mask);
        mask
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn within_avx2(&self, t: &Rigid, r2: f64, mask: &mut [bool]) {
        self.within_body(t, r2, mask)
    }

    #[inline(always)]
    fn within_body(&self, t: &Rigid, r2: f64, mask: &mut [bool]) {
        let (r, tt) = (&t.r, &t.t);
        let [x0, x1, x2] = &self.x;
        let [y0, y1, y2] = &self.y;
        let n = mask.len();
        let (x0, x1, x2, y0, y1, y2) = (&x0[..n], &x1[..n], &x2[..n], &y0[..n], &y1[..n], &y2[..n]);
        for i in 0..n {
            // nalgebra's matrix-vector product accumulates column by column: ((r·0 y0 + r·1 y1) + r·2 y2).
            let dx = r[(0, 0)] * y0[i] + r[(0, 1)] * y1[i] + r[(0, 2)] * y2[i] + tt[0] - x0[i];
            let dy = r[(1, 0)] * y0[i] + r[(1, 1)] * y1[i] + r[(1, 2)] * y2[i] + tt[1] - x1[i];
            let dz = r[(2, 0)] * y0[i] + r[(2, 1)] * y1[i] + r[(2, 2)] * y2[i] + tt[2] - x2[i];
            mask[i] = dx * dx + dy * dy + dz * dz < r2;
        }
    }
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
    let columns = Columns::new(&xs, &yy);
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
        let mut mask = columns.inlier_mask(&t, acceptance_radius);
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
            let next = columns.inlier_mask(&t, acceptance_radius);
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
    let inliers = columns.inlier_mask(&t, acceptance_radius);
    Ok(LgrResult {
        transform: t,
        inliers,
        winner,
        inlier_counts: ranked.iter().map(|r| r.1).collect(),
        candidates: ranked.into_iter().map(|(_, _, t)| t).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::SplitMix64;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn residuals_are_those_of_is_inlier_bit_for_bit_on_both_paths() {
        let mut r = SplitMix64::new(8);
        let mut point = |s: f64| [s * r.normal(), s * r.normal(), s * r.normal()];
        let ys: Vec<Point> = (0..301).map(|_| point(3.0)).collect();
        let xs: Vec<Point> = (0..301).map(|_| point(3.0)).collect();
        let t = Rigid {
            r: *Rotation3::new(Vector3::new(0.7, -1.9, 0.4)).matrix(),
            t: Vector3::new(0.3, -2.0, 1.1),
        };
        let columns = Columns::new(&xs, &ys);
        for scalar in [true, false] {
            crate::tensor::set_scalar_only(scalar);
            // Each residual is exactly `dist2(t·y, x)`: below the next float up, not below itself.
            for (i, (x, y)) in xs.iter().zip(&ys).enumerate() {
                let d2 = dist2(&t.apply(y), x);
                assert!(!columns.within(&t, d2)[i], "{i}, scalar only: {scalar}");
                assert!(
                    columns.within(&t, f64::from_bits(d2.to_bits() + 1))[i],
                    "{i}, scalar only: {scalar}"
                );
            }
            let expected: Vec<bool> = xs.iter().zip(&ys).map(|(x, y)| is_inlier(&t, x, y, 4.0)).collect();
            assert_eq!(columns.inlier_mask(&t, 4.0), expected);
        }
        crate::tensor::set_scalar_only(false);
    }
}
