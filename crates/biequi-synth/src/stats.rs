//! Descriptive statistics of a point cloud, applied identically to synthetic and real fragments.

use crate::grid::PointGrid;
use crate::rng::SplitMix64;
use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use serde::Serialize;

/// Statistics of one cloud. Lengths in metres.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct CloudStats {
    pub points: usize,
    /// Mean distance from a point to its nearest neighbour (over at most 20 000 evenly strided points).
    pub mean_nn: f64,
    /// Diagonal of the axis-aligned bounding box.
    pub extent: f64,
    /// Share of points on the large planes: greedy RANSAC peels off planes (inlier band ±2 cm) while the
    /// best one holds at least 5 % of the cloud, at most 8 planes; the share is their inliers / points.
    pub plane_share: f64,
    /// Surface thickness: median over sampled points of √λ_min of the covariance of the neighbours within
    /// 5 cm (needs ≥ 10 neighbours); noise makes it grow.
    pub roughness: f64,
}

/// Computes [`CloudStats`] (deterministic: fixed sampling and a fixed RANSAC seed).
pub fn cloud_stats(pts: &[[f32; 3]]) -> CloudStats {
    let n = pts.len();
    if n == 0 {
        return CloudStats {
            points: 0,
            mean_nn: 0.0,
            extent: 0.0,
            plane_share: 0.0,
            roughness: 0.0,
        };
    }
    let v = |p: &[f32; 3]| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for p in pts {
        lo = lo.inf(&v(p));
        hi = hi.sup(&v(p));
    }
    let stride = n.div_ceil(20_000).max(1);
    // Nearest neighbour: search radii 5 cm, then 20 cm for the rare isolated point.
    let g5 = PointGrid::new(pts, 0.05);
    let g20 = PointGrid::new(pts, 0.2);
    let (mut sum, mut cnt) = (0.0, 0usize);
    for k in (0..n).step_by(stride) {
        let q = [pts[k][0] as f64, pts[k][1] as f64, pts[k][2] as f64];
        let mut best = f64::INFINITY;
        g5.for_each_within(q, 0.05, |i, d2| {
            if i as usize != k && d2 < best {
                best = d2
            }
        });
        if !best.is_finite() {
            g20.for_each_within(q, 0.2, |i, d2| {
                if i as usize != k && d2 < best {
                    best = d2
                }
            });
        }
        if best.is_finite() {
            sum += best.sqrt();
            cnt += 1;
        }
    }
    let mean_nn = if cnt > 0 { sum / cnt as f64 } else { 0.0 };
    // Roughness.
    let mut rough: Vec<f64> = Vec::new();
    for k in (0..n).step_by(n.div_ceil(4000).max(1)) {
        let q = [pts[k][0] as f64, pts[k][1] as f64, pts[k][2] as f64];
        let mut acc: Vec<Vector3<f64>> = Vec::new();
        g5.for_each_within(q, 0.05, |i, _| acc.push(v(&pts[i as usize])));
        if acc.len() < 10 {
            continue;
        }
        let c = acc.iter().sum::<Vector3<f64>>() / acc.len() as f64;
        let cov = acc
            .iter()
            .fold(Matrix3::zeros(), |m, p| m + (p - c) * (p - c).transpose())
            / acc.len() as f64;
        let ev = SymmetricEigen::new(cov).eigenvalues;
        rough.push(ev.min().max(0.0).sqrt());
    }
    rough.sort_by(|a, b| a.partial_cmp(b).unwrap());
    let roughness = if rough.is_empty() { 0.0 } else { rough[rough.len() / 2] };
    // Greedy RANSAC on a subsample of at most 20 000 points.
    let sub: Vec<Vector3<f64>> = pts.iter().step_by(stride).map(v).collect();
    let mut alive = vec![true; sub.len()];
    let mut rng = SplitMix64::new(0x9_1A4E);
    let mut on_planes = 0usize;
    for _ in 0..8 {
        let idx: Vec<usize> = (0..sub.len()).filter(|&i| alive[i]).collect();
        if idx.len() < 3 {
            break;
        }
        let mut best: Option<(usize, Vector3<f64>, f64)> = None;
        for _ in 0..300 {
            let a = sub[*rng.pick(&idx)];
            let b = sub[*rng.pick(&idx)];
            let c = sub[*rng.pick(&idx)];
            let nrm = (b - a).cross(&(c - a));
            if nrm.norm() < 1e-9 {
                continue;
            }
            let nrm = nrm.normalize();
            let d = nrm.dot(&a);
            let count = idx
                .iter()
                .step_by(4)
                .filter(|&&i| (nrm.dot(&sub[i]) - d).abs() < 0.02)
                .count();
            if best.is_none_or(|(bc, _, _)| count > bc) {
                best = Some((count, nrm, d));
            }
        }
        let Some((_, nrm, d)) = best else { break };
        let inl: Vec<usize> = idx
            .iter()
            .copied()
            .filter(|&i| (nrm.dot(&sub[i]) - d).abs() < 0.02)
            .collect();
        if (inl.len() as f64) < 0.05 * sub.len() as f64 {
            break;
        }
        on_planes += inl.len();
        for i in inl {
            alive[i] = false;
        }
    }
    CloudStats {
        points: n,
        mean_nn,
        extent: (hi - lo).norm(),
        plane_share: on_planes as f64 / sub.len() as f64,
        roughness,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_of_a_noisy_plane_and_a_grid() {
        let mut r = SplitMix64::new(2);
        // A 1 m × 1 m plane sampled every 1 cm, σ = 2 mm off-plane noise.
        let mut pts = Vec::new();
        for i in 0..100 {
            for j in 0..100 {
                pts.push([i as f32 * 0.01, j as f32 * 0.01, (0.002 * r.normal()) as f32]);
            }
        }
        let s = cloud_stats(&pts);
        assert_eq!(s.points, 10_000);
        assert!((s.extent - 2f64.sqrt() * 0.99).abs() < 0.02, "{s:?}");
        assert!(s.plane_share > 0.99, "{s:?}");
        assert!(s.mean_nn > 0.006 && s.mean_nn < 0.0105, "{s:?}");
        assert!(s.roughness > 0.0015 && s.roughness < 0.0025, "{s:?}");
    }
}
