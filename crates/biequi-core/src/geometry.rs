//! Float64 geometry: pose-equivariant subsampling (MODEL.md §2), k-NN (§3), patches (§7) and weighted
//! Kabsch (§9). Every tie is broken by the smaller index.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

/// A 3-D point in float64.
pub type Point = [f64; 3];

/// Squared distance, summed x, y, z in that order (the contract's definition).
#[inline]
pub fn dist2(a: &Point, b: &Point) -> f64 {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let dz = a[2] - b[2];
    dx * dx + dy * dy + dz * dz
}

/// Number of low mantissa bits dropped by [`tie_key`] (52 − 20 = 32 significant bits kept).
pub const TIE_BITS: u32 = 20;

/// The comparison key of a squared distance: `d²` rounded to 32 significant bits (relative quantum
/// 2⁻³² ≈ 2.3e-10, boundaries at a fixed odd offset of the bit pattern), monotone non-decreasing. Every geometric decision (visit order, radius test, k-NN and
/// patch order) compares these keys and breaks equal keys by index.
///
/// Why: on lattice-like data (voxel-grid-downsampled scans such as the 3DMatch fragments) many distances
/// tie *exactly* in one pose, and after a rotation the same distances differ by float64 rounding
/// (~1e-16 relative), so an exact comparison breaks the tie by index in one pose and by rounding in the
/// other, and equivariance is lost. With keys, both poses see the same tie (unless rounding straddles a
/// quantum boundary, probability ~1e-6 per tie). Distinct distances closer than 2.3e-10 relative are
/// treated as ties, which float64 geometry cannot resolve pose-independently anyway.
#[inline]
pub fn tie_key(d2: f64) -> f64 {
    if !(d2.is_finite() && d2 > 0.0) {
        return d2;
    }
    // Round the bit pattern to a multiple of 2^TIE_BITS with the boundary at an arbitrary offset, not at
    // the midpoint: squared distances of float32-derived coordinates are "round" binary numbers and would
    // sit exactly on a midpoint boundary, where rounding noise flips the key.
    const OFFSET: u64 = 0x5A3C7;
    let mask = !((1u64 << TIE_BITS) - 1);
    f64::from_bits((d2.to_bits() + OFFSET) & mask)
}

/// Arithmetic mean of a non-empty cloud (sequential f64 sum).
pub fn centroid(p: &[Point]) -> Point {
    let mut c = [0.0; 3];
    for q in p {
        for k in 0..3 {
            c[k] += q[k];
        }
    }
    let n = p.len().max(1) as f64;
    [c[0] / n, c[1] / n, c[2] / n]
}

/// The visit order of §2 for a **centred** cloud: indices sorted by `‖p‖²` (x² + y² + z²), ties by index.
pub fn visit_order(p: &[Point]) -> Vec<usize> {
    let d: Vec<f64> = p.iter().map(|q| q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).collect();
    let mut order: Vec<usize> = (0..p.len()).collect();
    let d: Vec<f64> = d.into_iter().map(tie_key).collect();
    order.sort_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b)));
    order
}

/// A multiply-xor hasher for integer cell keys (SipHash dominated the subsampling time).
#[derive(Default)]
struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for c in bytes.chunks(8) {
            let mut b = [0u8; 8];
            b[..c.len()].copy_from_slice(c);
            self.write_u64(u64::from_le_bytes(b));
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
}

type CellMap = HashMap<[i64; 3], Vec<usize>, BuildHasherDefault<CellHasher>>;

#[inline]
fn cell_of(p: &Point, r: f64) -> [i64; 3] {
    // Clamped so absurd coordinates cannot overflow; clamping keeps neighbouring cells adjacent.
    let f = |x: f64| (x / r).floor().clamp(-1e15, 1e15) as i64;
    [f(p[0]), f(p[1]), f(p[2])]
}

/// One level of §2: visit `candidates` (indices into `p`, already in visit order) and keep a point when
/// no kept point lies at squared distance `< r²` (compared as [`tie_key`]s). A hash grid of cell size r accelerates the test and
/// gives exactly the naive result. Returns the kept indices in visit order.
pub fn subsample_level(p: &[Point], candidates: &[usize], r: f64) -> Vec<usize> {
    let r2 = tie_key(r * r);
    let mut grid: CellMap = CellMap::default();
    let mut kept = Vec::new();
    for &i in candidates {
        let c = cell_of(&p[i], r);
        let mut free = true;
        'outer: for dx in -1..=1i64 {
            for dy in -1..=1i64 {
                for dz in -1..=1i64 {
                    if let Some(v) = grid.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        if v.iter().any(|&j| tie_key(dist2(&p[i], &p[j])) < r2) {
                            free = false;
                            break 'outer;
                        }
                    }
                }
            }
        }
        if free {
            grid.entry(c).or_default().push(i);
            kept.push(i);
        }
    }
    kept
}

/// The O(N·kept) oracle of [`subsample_level`].
pub fn subsample_level_naive(p: &[Point], candidates: &[usize], r: f64) -> Vec<usize> {
    let mut kept: Vec<usize> = Vec::new();
    for &i in candidates {
        if kept.iter().all(|&j| tie_key(dist2(&p[i], &p[j])) >= tie_key(r * r)) {
            kept.push(i);
        }
    }
    kept
}

/// The full pyramid `I_0 ⊃ … ⊃ I_{L−1}` (indices into `p`, each level in visit order), radii v·2^l.
/// `p` must be centred (MODEL.md §2 step 0; [`crate::Registrar`] centres its inputs).
pub fn subsample(p: &[Point], voxel: f64, levels: usize) -> Vec<Vec<usize>> {
    let mut out: Vec<Vec<usize>> = Vec::with_capacity(levels);
    let order = visit_order(p);
    for l in 0..levels {
        let r = voxel * 2f64.powi(l as i32);
        let cand = if l == 0 { &order } else { &out[l - 1] };
        let kept = subsample_level(p, cand, r);
        out.push(kept);
    }
    out
}

/// k-NN result: for each query, `k_eff = min(k, |S|)` support indices sorted by ([`tie_key`] of the
/// squared distance, index),
/// and those squared distances.
#[derive(Debug, Clone, PartialEq)]
pub struct Knn {
    /// Neighbours per query (`min(k, |S|)`).
    pub k: usize,
    /// `(Q, k)` row-major support indices.
    pub idx: Vec<usize>,
    /// `(Q, k)` squared distances.
    pub dist2: Vec<f64>,
}

impl Knn {
    /// Neighbours of query `q`.
    pub fn row(&self, q: usize) -> &[usize] {
        &self.idx[q * self.k..(q + 1) * self.k]
    }
}

/// A k-d tree over support points that answers [`knn`]-exact queries.
pub struct KnnIndex<'a> {
    support: &'a [Point],
    tree: Option<ImmutableKdTree<f64, 3>>,
}

impl<'a> KnnIndex<'a> {
    /// Build the tree (kiddo's immutable k-d tree; falls back to brute force if it cannot be built).
    pub fn new(support: &'a [Point]) -> Self {
        let tree = if support.len() > 64 { ImmutableKdTree::new_from_slice(support).ok() } else { None };
        Self { support, tree }
    }

    /// The `k` nearest supports of `q`, sorted by (squared distance, index), into `out` as (d², index).
    pub fn query(&self, q: &Point, k: usize, out: &mut Vec<(f64, usize)>) {
        out.clear();
        let n = self.support.len();
        let k = k.min(n);
        if k == 0 {
            return;
        }
        let tree = match &self.tree {
            Some(t) if k < n => t,
            _ => {
                out.extend(self.support.iter().enumerate().map(|(j, s)| (dist2(q, s), j)));
                sort_pairs(out);
                out.truncate(k);
                return;
            }
        };
        // Ask for one extra neighbour: if the k-th and (k+1)-th distances are clearly apart, the k
        // returned items are exactly the set of the contract (ties inside the set are re-sorted by
        // index). Otherwise (a tie across the boundary) collect every point up to that distance.
        let res = tree.query(q).nearest_n::<SquaredEuclidean<f64>>(NonZeroUsize::new(k + 1).unwrap()).execute();
        out.extend(res.iter().map(|r| {
            let j = r.item as usize;
            (dist2(q, &self.support[j]), j)
        }));
        sort_pairs(out);
        let dk = out[k - 1].0;
        let dk1 = out[k].0;
        if tie_key(dk1) == tie_key(dk) || dk1 <= dk * (1.0 + 1e-9) + 1e-300 {
            // A tie across the boundary (common on lattice-like scans): first try a wider k-NN; only if
            // the tie extends past it, collect everything up to that distance.
            let wide = (2 * k + 8).min(n);
            let res = tree.query(q).nearest_n::<SquaredEuclidean<f64>>(NonZeroUsize::new(wide).unwrap()).execute();
            out.clear();
            out.extend(res.iter().map(|r| {
                let j = r.item as usize;
                (dist2(q, &self.support[j]), j)
            }));
            sort_pairs(out);
            let last = out[out.len() - 1].0;
            if wide == n || (tie_key(last) != tie_key(dk) && last > dk * (1.0 + 1e-9) + 1e-300) {
                out.truncate(k);
                return;
            }
            let radius = dk1 * (1.0 + 1e-6) + 1e-300;
            let all = tree.query(q).within::<SquaredEuclidean<f64>>(radius).unsorted().execute();
            out.clear();
            out.extend(all.iter().map(|r| {
                let j = r.item as usize;
                (dist2(q, &self.support[j]), j)
            }));
            sort_pairs(out);
        }
        out.truncate(k);
    }
}

fn sort_pairs(v: &mut [(f64, usize)]) {
    v.sort_by(|a, b| tie_key(a.0).total_cmp(&tie_key(b.0)).then(a.1.cmp(&b.1)));
}

/// `knn(Q, S, k)` of §3 for all queries (parallel over queries; results do not depend on threads).
pub fn knn(queries: &[Point], support: &[Point], k: usize) -> Knn {
    let index = KnnIndex::new(support);
    knn_with(&index, queries, k)
}

/// [`knn`] with a prebuilt index.
pub fn knn_with(index: &KnnIndex<'_>, queries: &[Point], k: usize) -> Knn {
    let k_eff = k.min(index.support.len());
    let mut idx = vec![0usize; queries.len() * k_eff];
    let mut d2 = vec![0f64; queries.len() * k_eff];
    if k_eff > 0 {
        idx.par_chunks_mut(k_eff).zip(d2.par_chunks_mut(k_eff)).zip(queries.par_iter()).for_each_init(
            Vec::new,
            |buf, ((ri, rd), q)| {
                index.query(q, k_eff, buf);
                for (t, &(d, j)) in buf.iter().enumerate() {
                    ri[t] = j;
                    rd[t] = d;
                }
            },
        );
    }
    Knn { k: k_eff, idx, dist2: d2 }
}

/// Brute-force oracle of [`knn`].
pub fn knn_naive(queries: &[Point], support: &[Point], k: usize) -> Knn {
    let k_eff = k.min(support.len());
    let mut idx = Vec::new();
    let mut dd = Vec::new();
    for q in queries {
        let mut v: Vec<(f64, usize)> = support.iter().enumerate().map(|(j, s)| (dist2(q, s), j)).collect();
        sort_pairs(&mut v);
        for &(d, j) in &v[..k_eff] {
            idx.push(j);
            dd.push(d);
        }
    }
    Knn { k: k_eff, idx, dist2: dd }
}

/// Patches of §7: every dense point joins its nearest superpoint; each patch lists member positions
/// (into the dense level) sorted by (distance to the superpoint, dense position), truncated to
/// `patch_size`.
pub fn patches(dense: &[Point], superpoints: &[Point], patch_size: usize) -> Vec<Vec<usize>> {
    let nn = knn(dense, superpoints, 1);
    let mut members: Vec<Vec<(f64, usize)>> = vec![Vec::new(); superpoints.len()];
    for p in 0..dense.len() {
        members[nn.idx[p]].push((nn.dist2[p], p));
    }
    members
        .into_iter()
        .map(|mut m| {
            sort_pairs(&mut m);
            m.truncate(patch_size);
            m.into_iter().map(|(_, p)| p).collect()
        })
        .collect()
}

/// A rigid transform `x = R·y + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Rotation.
    pub r: Matrix3<f64>,
    /// Translation.
    pub t: Vector3<f64>,
}

impl Rigid {
    /// The identity.
    pub fn identity() -> Self {
        Self { r: Matrix3::identity(), t: Vector3::zeros() }
    }
    /// Apply to a point.
    #[inline]
    pub fn apply(&self, p: &Point) -> Point {
        let v = self.r * Vector3::new(p[0], p[1], p[2]) + self.t;
        [v[0], v[1], v[2]]
    }
    /// As a homogeneous 4×4 row-major array.
    pub fn to_array(&self) -> [[f64; 4]; 4] {
        let mut m = [[0.0; 4]; 4];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = self.r[(i, j)];
            }
            m[i][3] = self.t[i];
        }
        m[3][3] = 1.0;
        m
    }
    /// From a homogeneous 4×4 row-major array (the last row is ignored).
    pub fn from_array(m: &[[f64; 4]; 4]) -> Self {
        let r = Matrix3::from_fn(|i, j| m[i][j]);
        Self { r, t: Vector3::new(m[0][3], m[1][3], m[2][3]) }
    }
    /// Composition `self ∘ other`.
    pub fn compose(&self, o: &Rigid) -> Rigid {
        Rigid { r: self.r * o.r, t: self.r * o.t + self.t }
    }
    /// Inverse transform.
    pub fn inverse(&self) -> Rigid {
        let rt = self.r.transpose();
        Rigid { r: rt, t: -(rt * self.t) }
    }
}

/// Weighted Kabsch of §9: the rigid transform minimising `Σ w ‖R·src + t − ref‖²`.
/// `w ← max(w, 0)`, `w ← w / (Σw + 1e-5)`. Uses nalgebra's 3×3 SVD.
///
/// Degenerate input (all weights zero, or fewer than 3 non-collinear weighted points) still returns a
/// proper rotation: the SVD of a rank-deficient H is well defined, the sign fix keeps det R = +1, and the
/// unobservable rotation components come out of the SVD's choice of singular vectors. With all weights
/// zero H = 0, the SVD gives U = V = I and R = I; the translation is then `c_r − c_s` of zero-weighted
/// centroids, i.e. 0. If the SVD itself fails to converge the identity rotation is used.
pub fn kabsch(src: &[Point], reference: &[Point], w: &[f64]) -> Rigid {
    debug_assert!(src.len() == reference.len() && src.len() == w.len());
    let wsum: f64 = w.iter().map(|&x| x.max(0.0)).sum();
    let denom = wsum + 1e-5;
    let wn: Vec<f64> = w.iter().map(|&x| x.max(0.0) / denom).collect();
    let sw: f64 = wn.iter().sum();
    let mut cs = Vector3::zeros();
    let mut cr = Vector3::zeros();
    for i in 0..src.len() {
        cs += wn[i] * Vector3::from(src[i]);
        cr += wn[i] * Vector3::from(reference[i]);
    }
    if sw > 0.0 {
        cs /= sw;
        cr /= sw;
    }
    let mut h = Matrix3::zeros();
    for i in 0..src.len() {
        let a = Vector3::from(src[i]) - cs;
        let b = Vector3::from(reference[i]) - cr;
        h += wn[i] * a * b.transpose();
    }
    let r = rotation_from_h(&h);
    Rigid { r, t: cr - r * cs }
}

fn rotation_from_h(h: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = h.svd(true, true);
    let (Some(u), Some(vt)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    if !u.iter().chain(vt.iter()).all(|x| x.is_finite()) {
        return Matrix3::identity();
    }
    let v = vt.transpose();
    let det = (v * u.transpose()).determinant();
    let s = if det < 0.0 { -1.0 } else { 1.0 };
    v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, s)) * u.transpose()
}

/// Eigenvalues (ascending) of the covariance of a cloud, for degeneracy checks.
pub fn covariance_eigenvalues(p: &[Point]) -> [f64; 3] {
    let c = Vector3::from(centroid(p));
    let mut m = Matrix3::zeros();
    for q in p {
        let d = Vector3::from(*q) - c;
        m += d * d.transpose();
    }
    m /= p.len().max(1) as f64;
    let e = m.symmetric_eigenvalues();
    let mut v = [e[0], e[1], e[2]];
    v.sort_by(|a, b| a.total_cmp(b));
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::SplitMix64;

    fn cloud(n: usize, seed: u64, grid: bool) -> Vec<Point> {
        let mut r = SplitMix64::new(seed);
        (0..n)
            .map(|_| {
                let mut p = [r.uniform(), r.uniform(), r.uniform() * 0.5];
                if grid {
                    // lattice values: many exact distance ties and duplicates
                    for x in p.iter_mut() {
                        *x = (*x * 8.0).floor() * 0.125;
                    }
                }
                p
            })
            .collect()
    }

    #[test]
    fn subsampling_matches_naive_oracle() {
        for (seed, grid) in [(1, false), (2, true), (3, false)] {
            let p = cloud(3000, seed, grid);
            let order = visit_order(&p);
            for r in [0.01, 0.05, 0.125, 0.3] {
                assert_eq!(subsample_level(&p, &order, r), subsample_level_naive(&p, &order, r));
            }
            let pyr = subsample(&p, 0.03, 4);
            for l in 1..4 {
                assert!(pyr[l].iter().all(|i| pyr[l - 1].contains(i)), "levels nested");
            }
        }
    }

    #[test]
    fn knn_matches_brute_force_with_ties() {
        for (seed, grid) in [(4, false), (5, true)] {
            let s = cloud(2000, seed, grid);
            let q = cloud(300, seed + 10, grid);
            for k in [1, 5, 16, 40] {
                assert_eq!(knn(&q, &s, k), knn_naive(&q, &s, k), "k={k} grid={grid}");
            }
            // self query finds itself first
            let kk = knn(&s[..500], &s[..500], 3);
            if !grid {
                for i in 0..500 {
                    assert_eq!(kk.row(i)[0], i);
                }
            }
        }
        // fewer supports than k
        let s = cloud(5, 9, false);
        assert_eq!(knn(&s, &s, 10).k, 5);
        // many duplicates do not break the tree
        let mut d = vec![[0.5, 0.5, 0.5]; 500];
        d.extend(cloud(500, 11, false));
        assert_eq!(knn(&d[..50], &d, 8), knn_naive(&d[..50], &d, 8));
    }

    #[test]
    fn patches_are_sorted_and_cover() {
        let p = cloud(1000, 12, false);
        let pyr = subsample(&p, 0.1, 2);
        let dense: Vec<Point> = pyr[0].iter().map(|&i| p[i]).collect();
        let sup: Vec<Point> = pyr[1].iter().map(|&i| p[i]).collect();
        let pt = patches(&dense, &sup, 10_000);
        assert_eq!(pt.iter().map(Vec::len).sum::<usize>(), dense.len());
        for (s, m) in pt.iter().enumerate() {
            assert!(!m.is_empty());
            assert_eq!(dist2(&dense[m[0]], &sup[s]), 0.0);
        }
    }

    fn rot(axis: [f64; 3], ang: f64) -> Matrix3<f64> {
        *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(Vector3::from(axis)), ang).matrix()
    }

    #[test]
    fn kabsch_recovers_known_transform() {
        let src = cloud(100, 13, false);
        let t = Rigid { r: rot([0.3, -1.0, 0.5], 2.5), t: Vector3::new(1.0, -2.0, 0.5) };
        let reference: Vec<Point> = src.iter().map(|p| t.apply(p)).collect();
        let w = vec![1.0; 100];
        let e = kabsch(&src, &reference, &w);
        assert!((e.r - t.r).abs().max() < 1e-9 && (e.t - t.t).abs().max() < 1e-9);
        assert!((e.r.determinant() - 1.0).abs() < 1e-12);
        // planar (rank-2) input still gives the proper rotation
        let flat: Vec<Point> = src.iter().map(|p| [p[0], p[1], 0.0]).collect();
        let rf: Vec<Point> = flat.iter().map(|p| t.apply(p)).collect();
        let e = kabsch(&flat, &rf, &w);
        assert!((e.r - t.r).abs().max() < 1e-9, "planar");
        // all-zero weights: identity, no NaN
        let e = kabsch(&src, &reference, &vec![0.0; 100]);
        assert!(e.r.iter().all(|x| x.is_finite()) && (e.r.determinant() - 1.0).abs() < 1e-9);
    }
}

#[cfg(test)]
mod tie_tests {
    use super::*;

    #[test]
    fn tie_key_is_monotone_and_merges_rounding_noise() {
        // the same lattice distance (3DMatch fragment) in two poses
        for (a, b, c) in [
            (0.000_179_999_656_680_251_97f64, 0.000_179_999_656_680_250_9, 0.000_179_999_656_680_254_52),
            (0.000_719_998_626_721_007_9, 0.000_719_998_626_720_992_4, 0.000_719_998_626_721_014_4),
        ] {
            assert_eq!(tie_key(a), tie_key(b));
            assert_eq!(tie_key(a), tie_key(c));
        }
        assert!(tie_key(1.0) < tie_key(1.0 + 1e-9));
        let mut r = crate::weights::SplitMix64::new(1);
        let mut v: Vec<f64> = (0..10_000).map(|_| r.uniform()).collect();
        v.sort_by(f64::total_cmp);
        assert!(v.windows(2).all(|w| tie_key(w[0]) <= tie_key(w[1])));
        assert_eq!(tie_key(0.0), 0.0);
    }
}
