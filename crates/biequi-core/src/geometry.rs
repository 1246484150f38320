//! Float64 geometry: pose-equivariant subsampling (MODEL.md §2), k-NN (§3), patches (§7) and weighted
//! Kabsch (§9). Every tie is broken by the smaller index.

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

/// Number of low mantissa bits dropped by [`tie_key`] (52 − 44 = 8 significant bits kept).
pub const TIE_BITS: u32 = 44;

/// The comparison key of a squared distance: `d²` rounded to 8 significant bits (relative quantum
/// 2⁻⁸ ≈ 0.4 % of d², 0.2 % of the distance; boundaries at a fixed odd offset of the bit pattern), monotone
/// non-decreasing. Every geometric decision (visit order, radius test, k-NN and patch order) compares these
/// keys and breaks equal keys by index.
///
/// Why: on lattice-like data (voxel-grid-downsampled scans such as the 3DMatch fragments) many distances
/// tie *exactly* in one pose and differ after a rotation, so an exact comparison breaks the tie by index in
/// one pose and by rounding in the other, and equivariance is lost. With keys, both poses see the same tie
/// unless rounding straddles a quantum boundary. The quantum is this coarse because scans arrive as float32:
/// rounding a rotated cloud to float32 moves its squared distances by up to ~1e-5 relative, and with 32
/// significant bits (the former quantum) 10 % of the k-NN rows of a real 3DMatch pair changed with the pose
/// (`examples/pose_flips.rs`); with 8, almost none do. Distances within 0.2 % of each other are treated as
/// ties, far below any scanner's precision.
#[inline]
pub fn tie_key(d2: f64) -> f64 {
    if !(d2.is_finite() && d2 > 0.0) {
        return d2;
    }
    // Round the bit pattern to a multiple of 2^TIE_BITS with the boundary at an arbitrary odd offset, not
    // at the midpoint: squared distances of float32-derived coordinates are "round" binary numbers and
    // would sit exactly on a midpoint boundary, where rounding noise flips the key.
    const OFFSET: u64 = 0x5A3_C75A_3C75;
    let mask = !((1u64 << TIE_BITS) - 1);
    f64::from_bits((d2.to_bits() + OFFSET) & mask)
}

/// A distance at most this fraction of another has a strictly smaller [`tie_key`]: the squares differ by
/// 2⁻⁶ relative, more than the key's quantum (at most 2⁻⁸ of the value).
const KEY_SEPARATED: f64 = 1.0 - 1.0 / 128.0;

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
/// Keys and sort are parallel; the order is a total one (key, index), so it does not depend on threads.
pub fn visit_order(p: &[Point]) -> Vec<usize> {
    let mut keyed: Vec<u128> = p
        .par_iter()
        .enumerate()
        .map(|(i, q)| {
            let d = tie_key(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]);
            (u128::from(total_order_bits(d)) << 64) | i as u128
        })
        .collect();
    keyed.par_sort_unstable();
    keyed.into_par_iter().map(|k| k as u64 as usize).collect()
}

/// A `u64` whose unsigned order is `f64::total_cmp`'s order of `x` (the standard library's mapping).
#[inline]
fn total_order_bits(x: f64) -> u64 {
    let b = x.to_bits() as i64;
    ((b ^ (((b >> 63) as u64) >> 1) as i64) as u64) ^ (1 << 63)
}

/// `x.floor().clamp(-1e15, 1e15) as i64`, exactly (NaN: 0), without the libm call `floor` compiles to
/// on baseline x86-64 (no SSE4.1): it was 1.6 % of a registration's time, in the grids' cell lookups.
/// Clamped so absurd coordinates cannot overflow; clamping keeps neighbouring cells adjacent.
#[inline]
fn cell_index(x: f64) -> i64 {
    let c = x.clamp(-1e15, 1e15);
    // Exact: |c| ≤ 1e15 < 2⁵³. Truncation rounds toward zero; below zero, a fraction means one lower.
    let t = c as i64;
    t - ((t as f64) > c) as i64
}

#[inline]
fn cell_of(p: &Point, r: f64) -> [i64; 3] {
    let f = |x: f64| cell_index(x / r);
    [f(p[0]), f(p[1]), f(p[2])]
}

/// Cells per chunk of the parallel neighbour-row build (fixed, so the work split ignores the thread count).
const GRID_CHUNK: usize = 4096;

/// Offsets of the nine neighbour rows `(dy, dz)`, the candidate's own row first (most rejections end there).
const ROWS: [(i64, i64); 9] = [
    (0, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
    (-1, 0),
    (1, 0),
    (-1, 1),
    (0, 1),
    (1, 1),
];

/// The candidates of one [`subsample_level`] round bucketed into cubic cells of side `r` (a hash grid
/// whose hash is the cell's linear index in the candidates' bounding box): cells are the sorted distinct
/// linear indices, and for every cell the occupied cells among its 3×3×3 neighbours, stored per row
/// `(dy, dz)` as a range of cell ids (the cells x−1, x, x+1 of a row are adjacent in sorted order).
struct RadiusGrid {
    /// Cell id of each candidate position.
    cell: Vec<u32>,
    /// `(cells, 9)`: first cell id of each neighbour row.
    row_start: Vec<u32>,
    /// `(cells, 9)`: number of occupied cells in that row (0–3).
    row_len: Vec<u8>,
}

impl RadiusGrid {
    /// The grid of `pts` (the candidates' points, in visit order).
    fn new(pts: &[Point], r: f64) -> Self {
        // Bounding box of the finite coordinates. A point with a non-finite coordinate is at a non-finite
        // distance from every point, so it neither blocks nor is blocked; any cell will do for it.
        let (lo, hi) = pts
            .par_iter()
            .fold(
                || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
                |(mut lo, mut hi), &q| {
                    for k in 0..3 {
                        if q[k].is_finite() {
                            lo[k] = lo[k].min(q[k]);
                            hi[k] = hi[k].max(q[k]);
                        }
                    }
                    (lo, hi)
                },
            )
            .reduce(
                || ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
                |a, b| {
                    (
                        [0, 1, 2].map(|k| a.0[k].min(b.0[k])),
                        [0, 1, 2].map(|k| a.1[k].max(b.1[k])),
                    )
                },
            );
        let (lo, hi) = (
            [0, 1, 2].map(|k| if lo[k] <= hi[k] { lo[k] } else { 0.0 }),
            [0, 1, 2].map(|k| if lo[k] <= hi[k] { hi[k] } else { 0.0 }),
        );
        // Side r (the cells of the original hash map) unless the linear index would overflow: then coarser
        // cells, which keep the 27-cell test exact since every point within r stays in a neighbouring cell.
        const MAX_LINEAR: f64 = (1u64 << 62) as f64;
        let span = |c: f64| -> f64 {
            (0..3)
                .map(|k| (hi[k] / c).floor() - (lo[k] / c).floor() + 3.0)
                .product()
        };
        let side = if span(r) <= MAX_LINEAR {
            r
        } else {
            let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
            let c = (extent / (1u64 << 20) as f64).max(r);
            if c.is_finite() {
                c
            } else {
                f64::MAX
            }
        };
        let (c_lo, c_hi) = (cell_of(&lo, side), cell_of(&hi, side));
        // One empty cell of margin on each side, so that every neighbour index is in range.
        let dims = [0, 1, 2].map(|k| (c_hi[k] - c_lo[k] + 3) as u64);
        let linear = |q: &Point| -> u64 {
            let c = cell_of(q, side);
            let at = |k: usize| (c[k].clamp(c_lo[k], c_hi[k]) - c_lo[k] + 1) as u64;
            at(0) + dims[0] * (at(1) + dims[1] * at(2))
        };
        let mut keyed: Vec<u128> = pts
            .par_iter()
            .enumerate()
            .map(|(pos, q)| (u128::from(linear(q)) << 64) | pos as u128)
            .collect();
        keyed.par_sort_unstable();
        let mut cell = vec![0u32; pts.len()];
        let mut cell_key: Vec<u64> = Vec::new();
        for &e in &keyed {
            let key = (e >> 64) as u64;
            if cell_key.last() != Some(&key) {
                cell_key.push(key);
            }
            cell[e as u64 as usize] = (cell_key.len() - 1) as u32;
        }
        drop(keyed);
        // Row (dy, dz) of a cell starts at the cell x−1 of that row: a key offset that is the same for every
        // cell, so within a chunk of cells the row starts are found by one merge walk over the sorted keys.
        let row_offset = ROWS.map(|(dy, dz)| -1 + dims[0] as i64 * (dy + dims[1] as i64 * dz));
        let mut row_start = vec![0u32; cell_key.len() * 9];
        let mut row_len = vec![0u8; cell_key.len() * 9];
        row_start
            .par_chunks_mut(GRID_CHUNK * 9)
            .zip(row_len.par_chunks_mut(GRID_CHUNK * 9))
            .enumerate()
            .for_each(|(chunk, (starts, lens))| {
                let cells = &cell_key[chunk * GRID_CHUNK..(chunk * GRID_CHUNK + starts.len() / 9)];
                for (row, &offset) in row_offset.iter().enumerate() {
                    let target = |key: u64| (key as i64 + offset) as u64;
                    let mut j = cell_key.partition_point(|&k| k < target(cells[0]));
                    for (c, &key) in cells.iter().enumerate() {
                        let first = target(key);
                        while j < cell_key.len() && cell_key[j] < first {
                            j += 1;
                        }
                        let len = cell_key[j..].iter().take(3).take_while(|&&k| k <= first + 2).count();
                        starts[c * 9 + row] = j as u32;
                        lens[c * 9 + row] = len as u8;
                    }
                }
            });
        Self {
            cell,
            row_start,
            row_len,
        }
    }
}

/// One level of §2: visit `candidates` (indices into `p`, already in visit order) and keep a point when
/// no kept point lies at squared distance `< r²` (compared as [`tie_key`]s). Returns the kept indices in
/// visit order.
///
/// The greedy visit is sequential by definition; a `RadiusGrid` of cell side r, built in parallel,
/// limits each test to the kept points of the 27 surrounding cells, which gives exactly the naive result
/// in O(N) (plus a parallel sort). At most `u32::MAX` candidates.
pub fn subsample_level(p: &[Point], candidates: &[usize], r: f64) -> Vec<usize> {
    assert!(
        candidates.len() < u32::MAX as usize,
        "subsample_level: more than 2³² − 1 candidates"
    );
    if candidates.is_empty() {
        return Vec::new();
    }
    let r2 = tie_key(r * r);
    // One gather into visit order: the grid build and the greedy visit then read the points in sequence
    // (on a 3M-point cloud the three scattered reads of `p` were most of the round's time).
    let pts: Vec<Point> = candidates.par_iter().map(|&i| p[i]).collect();
    let grid = RadiusGrid::new(&pts, r);
    const NONE: u32 = u32::MAX;
    // Kept points per cell as linked lists: the most recent kept point of each cell, and the one before.
    let mut head = vec![NONE; grid.row_len.len() / 9];
    let mut previous: Vec<u32> = Vec::new();
    let mut kept_points: Vec<Point> = Vec::new();
    let mut kept = Vec::new();
    for (pos, (q, &i)) in pts.iter().zip(candidates).enumerate() {
        // Consecutive candidates lie far apart (visit order is by distance from the centroid), so every
        // visit misses the cache: fetch a later candidate's neighbour rows, then their cells' heads.
        if let Some(&later) = grid.cell.get(pos + 2 * PREFETCH_AHEAD) {
            prefetch(&grid.row_start, later as usize * 9);
            prefetch(&grid.row_len, later as usize * 9);
        }
        if let Some(&later) = grid.cell.get(pos + PREFETCH_AHEAD) {
            for row in later as usize * 9..later as usize * 9 + 9 {
                prefetch(&head, grid.row_start[row] as usize);
            }
        }
        let c = grid.cell[pos] as usize;
        let blocked = (c * 9..c * 9 + 9).any(|row| {
            let start = grid.row_start[row] as usize;
            head[start..start + grid.row_len[row] as usize].iter().any(|&first| {
                let mut j = first;
                while j != NONE {
                    if tie_key(dist2(q, &kept_points[j as usize])) < r2 {
                        return true;
                    }
                    j = previous[j as usize];
                }
                false
            })
        });
        if !blocked {
            previous.push(head[c]);
            head[c] = kept.len() as u32;
            kept_points.push(*q);
            kept.push(i);
        }
    }
    kept
}

/// How many candidates ahead [`subsample_level`] fetches the cells it will test.
const PREFETCH_AHEAD: usize = 8;

/// A hint to fetch `v[i]` into the cache (none where `i` is out of range or off x86-64).
#[inline(always)]
fn prefetch<T>(v: &[T], i: usize) {
    #[cfg(target_arch = "x86_64")]
    if let Some(x) = v.get(i) {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        // SAFETY: SSE is part of the x86-64 baseline; a prefetch only hints and never faults.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (v, i);
}

/// Growth of the thinning radius per round of [`thin`].
pub const THIN_RADIUS_GROWTH: f64 = 1.25;

/// The trainer's input thinning (`biequi_ref.data.cap_points`) of a **centred** cloud: subsample at
/// `spacing`, then, while more than `limit` points remain (`limit` 0: no cap), subsample the kept points
/// again at a [`THIN_RADIUS_GROWTH`]× larger radius. Every round is the radius rule in visit order, so the
/// kept set moves with the cloud under rigid motions, like every level. Returns ascending indices.
pub fn thin(p: &[Point], spacing: f64, limit: usize) -> Vec<usize> {
    let mut kept = cap(p, subsample_level(p, &visit_order(p), spacing), spacing, limit);
    kept.sort_unstable();
    kept
}

/// The rounds of [`thin`] after the first: `spaced` (indices into `p`, in visit order, subsampled at
/// `spacing`) subsampled again at growing radii while more than `limit` remain (`limit` 0: none). Keeps
/// visit order.
pub fn cap(p: &[Point], spaced: Vec<usize>, spacing: f64, limit: usize) -> Vec<usize> {
    let mut kept = spaced;
    let mut radius = spacing;
    while limit > 0 && kept.len() > limit {
        radius *= THIN_RADIUS_GROWTH;
        kept = subsample_level(p, &kept, radius);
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

/// A uniform grid over support points that answers [`knn`]-exact queries.
///
/// Supports are bucketed into cubic cells of side `h` (dense cell array, points stored in cell order).
/// A query gathers the cells of growing Chebyshev rings `R = 0, 1, …` around its own cell; every support
/// not yet gathered lies at distance ≥ R·h. Once at least k gathered candidates have `d² ≤ (R·h·(1 −
/// 2⁻⁷))²` (a tie key strictly below that of any ungathered point), the k smallest candidates by
/// ([`tie_key`], index) are exactly the contract's set. `h` only affects speed, never the result.
pub struct KnnIndex<'a> {
    support: &'a [Point],
    grid: Option<Grid>,
}

struct Grid {
    h: f64,
    origin: Point,
    dims: [i64; 3],
    /// CSR cell starts into `pts`/`ids`, `dims[0]·dims[1]·dims[2] + 1` entries; cell (x, y, z) is
    /// `x + dims[0]·(y + dims[1]·z)`.
    start: Vec<u32>,
    pts: Vec<Point>,
    ids: Vec<u32>,
}

/// Target mean number of supports per non-empty cell.
const GRID_OCCUPANCY: f64 = 6.0;

impl Grid {
    fn cell(&self, p: &Point) -> [i64; 3] {
        let f = |k: usize| cell_index((p[k] - self.origin[k]) / self.h);
        [f(0), f(1), f(2)]
    }

    /// Bucket `s` with cell side `h`; None when the cell array would be unreasonably large.
    fn build(s: &[Point], lo: Point, h: f64) -> Option<Grid> {
        let mut dims = [0i64; 3];
        let mut hi = lo;
        for p in s {
            for k in 0..3 {
                hi[k] = hi[k].max(p[k]);
            }
        }
        for k in 0..3 {
            dims[k] = ((hi[k] - lo[k]) / h).floor() as i64 + 1;
        }
        let ncell = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        if ncell > 32 * s.len() as i64 + 4096 || s.len() >= u32::MAX as usize {
            return None;
        }
        let mut g = Grid {
            h,
            origin: lo,
            dims,
            start: vec![0u32; ncell as usize + 1],
            pts: Vec::new(),
            ids: Vec::new(),
        };
        let cells: Vec<usize> = s
            .iter()
            .map(|p| {
                let c = g.cell(p);
                let c = [
                    c[0].clamp(0, dims[0] - 1),
                    c[1].clamp(0, dims[1] - 1),
                    c[2].clamp(0, dims[2] - 1),
                ];
                (c[0] + dims[0] * (c[1] + dims[1] * c[2])) as usize
            })
            .collect();
        for &c in &cells {
            g.start[c + 1] += 1;
        }
        for i in 0..ncell as usize {
            g.start[i + 1] += g.start[i];
        }
        let mut fill: Vec<u32> = g.start[..ncell as usize].to_vec();
        g.pts = vec![[0.0; 3]; s.len()];
        g.ids = vec![0; s.len()];
        for (j, &c) in cells.iter().enumerate() {
            let at = fill[c] as usize;
            fill[c] += 1;
            g.pts[at] = s[j];
            g.ids[at] = j as u32;
        }
        Some(g)
    }

    /// A grid whose non-empty cells hold about [`GRID_OCCUPANCY`] supports (two refinement steps from a
    /// surface-density guess); None for degenerate extents.
    fn new(s: &[Point]) -> Option<Grid> {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in s {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let ext = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f64, f64::max);
        if !ext.is_finite() {
            return None;
        }
        let mut h = if ext > 0.0 {
            ext / (s.len() as f64 / GRID_OCCUPANCY).sqrt().max(1.0)
        } else {
            1.0
        };
        let mut g = Grid::build(s, lo, h);
        for _ in 0..2 {
            let Some(gr) = &g else { break };
            let nonempty = gr.start.windows(2).filter(|w| w[1] > w[0]).count().max(1);
            let occ = s.len() as f64 / nonempty as f64;
            let f = (GRID_OCCUPANCY / occ).sqrt();
            if (0.8..1.25).contains(&f) {
                break;
            }
            h *= f.clamp(0.25, 4.0);
            g = Grid::build(s, lo, h);
        }
        // too many cells: coarser until it fits (always terminates: one cell fits)
        while g.is_none() && ext > 0.0 {
            h *= 2.0;
            g = Grid::build(s, lo, h);
            if h > 4.0 * ext {
                break;
            }
        }
        g
    }

    /// Call `row([y, z], x0, x1)` for every row segment `x0..=x1` of the cells at Chebyshev distance
    /// exactly `r` from cell `c` that lies inside the grid, z then y then x ascending. Returns whether the
    /// block `[c − r, c + r]` covers the whole grid.
    fn shell(&self, c: [i64; 3], r: i64, mut row: impl FnMut([i64; 2], i64, i64)) -> bool {
        let d = self.dims;
        let mut clipped = |x0: i64, x1: i64, y: i64, z: i64| {
            let (x0, x1) = (x0.max(0), x1.min(d[0] - 1));
            if x0 <= x1 {
                row([y, z], x0, x1);
            }
        };
        for z in (c[2] - r).max(0)..=(c[2] + r).min(d[2] - 1) {
            for y in (c[1] - r).max(0)..=(c[1] + r).min(d[1] - 1) {
                if r == 0 || (z - c[2]).abs() == r || (y - c[1]).abs() == r {
                    clipped(c[0] - r, c[0] + r, y, z);
                } else {
                    clipped(c[0] - r, c[0] - r, y, z);
                    clipped(c[0] + r, c[0] + r, y, z);
                }
            }
        }
        (0..3).all(|k| c[k] - r <= 0 && c[k] + r >= d[k] - 1)
    }

    /// Positions in `pts` / `ids` of the supports in cells `x0..=x1` of row `(y, z)`.
    fn span(&self, [y, z]: [i64; 2], x0: i64, x1: i64) -> std::ops::Range<usize> {
        let base = self.dims[0] * (y + self.dims[1] * z);
        self.start[(base + x0) as usize] as usize..self.start[(base + x1 + 1) as usize] as usize
    }

    /// Append the supports of the cells at Chebyshev distance exactly `r` from cell `c` to `out` as
    /// (d², index). Returns whether the ring block `[c − r, c + r]` covers the whole grid.
    fn ring(&self, q: &Point, c: [i64; 3], r: i64, out: &mut Vec<(f64, usize)>) -> bool {
        self.shell(c, r, |yz, x0, x1| {
            for k in self.span(yz, x0, x1) {
                out.push((dist2(q, &self.pts[k]), self.ids[k] as usize));
            }
        })
    }
}

impl<'a> KnnIndex<'a> {
    /// Build the grid (falls back to brute force for tiny or degenerate supports).
    pub fn new(support: &'a [Point]) -> Self {
        let grid = if support.len() > 64 { Grid::new(support) } else { None };
        Self { support, grid }
    }

    /// The indexed points.
    pub fn support(&self) -> &'a [Point] {
        self.support
    }

    /// The `k` nearest supports of `q`, sorted by (squared distance, index), into `out` as (d², index).
    pub fn query(&self, q: &Point, k: usize, out: &mut Vec<(f64, usize)>) {
        out.clear();
        let n = self.support.len();
        let k = k.min(n);
        if k == 0 {
            return;
        }
        let grid = match &self.grid {
            Some(g) if k < n => g,
            _ => {
                out.extend(self.support.iter().enumerate().map(|(j, s)| (dist2(q, s), j)));
                sort_pairs(out);
                out.truncate(k);
                return;
            }
        };
        let c = grid.cell(q);
        let mut r = 0i64;
        // every candidate whose key exceeds this one's is beyond the k-th (None: keep all)
        let mut keep: Option<f64> = None;
        loop {
            if r > 64 {
                // far outside the grid (or a very sparse corner): plain brute force
                out.clear();
                out.extend(self.support.iter().enumerate().map(|(j, s)| (dist2(q, s), j)));
                break;
            }
            if grid.ring(q, c, r, out) {
                break;
            }
            if r > 0 {
                let bound = (r as f64 * grid.h * KEY_SEPARATED).powi(2);
                if out.iter().filter(|e| e.0 <= bound).count() >= k {
                    keep = Some(tie_key(bound));
                    break;
                }
            }
            r += 1;
        }
        // Replace each d² by its key once (at least k candidates have key ≤ kb, so the k-th key is
        // ≤ kb: tie_key is monotone), select and sort by (key, index), then restore the k distances.
        let kb = keep.unwrap_or(f64::INFINITY);
        out.retain_mut(|e| {
            e.0 = tie_key(e.0);
            e.0 <= kb
        });
        let cmp = |a: &(f64, usize), b: &(f64, usize)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if out.len() > k {
            out.select_nth_unstable_by(k - 1, cmp);
            out.truncate(k);
        }
        out.sort_unstable_by(cmp);
        for e in out.iter_mut() {
            e.0 = dist2(q, &self.support[e.1]);
        }
    }

    /// [`KnnIndex::nearest_within`] told of a support `hint` near `q` (in ICP, the previous iteration's
    /// neighbour of the same point): the same answer, from the smaller box that can still hold a support
    /// whose tie key does not exceed the hint's.
    pub fn nearest_within_hinted(&self, q: &Point, radius: f64, hint: Option<usize>) -> Option<(f64, usize)> {
        let r2 = radius * radius;
        if let (Some(j), Some(grid)) = (hint, &self.grid) {
            let d2 = dist2(q, &self.support[j]);
            if d2 < r2 {
                // Every support farther than √d² / KEY_SEPARATED has a strictly larger key than the hint.
                let reach = (d2.sqrt() / KEY_SEPARATED * (1.0 + 1e-9)).min(radius);
                if let Some(best) = grid.nearest_in_box(q, reach, r2) {
                    return best;
                }
            }
        }
        self.nearest_within(q, radius)
    }

    /// The nearest support of `q` as (d², index) if it lies closer than `radius`: exactly
    /// [`KnnIndex::query`]'s first neighbour when that one is within `radius`, None otherwise. The search
    /// stops at `radius`, so a query far from every support costs a few cells instead of a scan.
    pub fn nearest_within(&self, q: &Point, radius: f64) -> Option<(f64, usize)> {
        let r2 = radius * radius;
        let Some(grid) = &self.grid else {
            let mut best = None;
            for (j, p) in self.support.iter().enumerate() {
                offer(&mut best, dist2(q, p), j, r2);
            }
            return best;
        };
        if let Some(best) = grid.nearest_in_box(q, radius, r2) {
            return best;
        }
        let c = grid.cell(q);
        let mut best = None;
        let mut r = 0i64;
        loop {
            let covered = grid.nearest_in_ring(q, c, r, r2, &mut best);
            // Every support not visited yet is farther than `reach`, with a strictly larger tie key.
            let reach = r as f64 * grid.h * KEY_SEPARATED;
            if covered || reach >= radius || best.is_some_and(|b: (f64, usize)| b.0 <= reach * reach) {
                break;
            }
            r += 1;
        }
        best
    }
}

/// Keep `(d², j)` in `best` if it lies within `r2` and precedes the current best by (tie key, index).
#[inline]
fn offer(best: &mut Option<(f64, usize)>, d2: f64, j: usize, r2: f64) {
    if d2 < r2 {
        let better = match *best {
            None => true,
            Some((b, i)) => tie_key(d2).total_cmp(&tie_key(b)).then(j.cmp(&i)).is_lt(),
        };
        if better {
            *best = Some((d2, j));
        }
    }
}

/// Most cells [`Grid::nearest_in_box`] scans; a larger box is searched ring by ring, which can stop early.
const BOX_CELLS: i64 = 27;

impl Grid {
    /// The support of smallest (tie key, index) with d² < `r2` among those in the cells that meet the box
    /// `q ± reach` (a reach below the cell side meets at most 27, mostly 8), scanned row by row: the points
    /// of a row's cells are contiguous. The exhaustive answer whenever every candidate lies within `reach`.
    /// None (search by rings instead) when the box meets more than [`BOX_CELLS`]; a ring search visits at
    /// least 27 cells and pays per cell, which made it most of the ICP's time (docs/DEPENDENCIES.md, kiddo).
    fn nearest_in_box(&self, q: &Point, reach: f64, r2: f64) -> Option<Option<(f64, usize)>> {
        // Widened by a sliver of h: a point rounded into a neighbouring cell stays inside (as in the rings).
        let slack = self.h * 1e-6 + reach * 1e-12;
        let mut lo = [0i64; 3];
        let mut hi = [0i64; 3];
        let mut cells = 1i64;
        for k in 0..3 {
            let at = |v: f64| cell_index((v - self.origin[k]) / self.h);
            let (a, b) = (at(q[k] - reach - slack), at(q[k] + reach + slack));
            if b < 0 || a >= self.dims[k] {
                return Some(None);
            }
            (lo[k], hi[k]) = (a.max(0), b.min(self.dims[k] - 1));
            cells *= hi[k] - lo[k] + 1;
        }
        if cells > BOX_CELLS {
            return None;
        }
        let gap = |k: usize, i: i64| {
            let lo = self.origin[k] + i as f64 * self.h - slack;
            (lo - q[k]).max(q[k] - lo - self.h - 2.0 * slack).max(0.0)
        };
        // A row farther than the reach (or the radius) holds no candidate.
        let prune = (reach * reach).min(r2);
        let mut best = None;
        for z in lo[2]..=hi[2] {
            let gz = gap(2, z);
            for y in lo[1]..=hi[1] {
                let gy = gap(1, y);
                if gy * gy + gz * gz > prune {
                    continue;
                }
                for k in self.span([y, z], lo[0], hi[0]) {
                    offer(&mut best, dist2(q, &self.pts[k]), self.ids[k] as usize, r2);
                }
            }
        }
        Some(best)
    }

    /// [`KnnIndex::nearest_within`]'s visit of the cells at Chebyshev distance exactly `r` from cell `c`:
    /// offers their supports to `best`, skipping each cell whose box lies beyond `r2` or whose nearest
    /// possible point would have a larger tie key than the current best (so the result is the exhaustive
    /// one). Returns whether the ring block `[c − r, c + r]` covers the whole grid.
    fn nearest_in_ring(&self, q: &Point, c: [i64; 3], r: i64, r2: f64, best: &mut Option<(f64, usize)>) -> bool {
        // The box of a cell, widened by a sliver of h: a point rounded into a neighbouring cell stays inside.
        let slack = self.h * 1e-6;
        let gap = |k: usize, i: i64| {
            let lo = self.origin[k] + i as f64 * self.h - slack;
            let hi = lo + self.h + 2.0 * slack;
            (lo - q[k]).max(q[k] - hi).max(0.0)
        };
        self.shell(c, r, |[y, z], x0, x1| {
            let (gy, gz) = (gap(1, y), gap(2, z));
            for x in x0..=x1 {
                let gx = gap(0, x);
                let lb2 = gx * gx + gy * gy + gz * gz;
                if lb2 >= r2 || best.is_some_and(|(b, _)| tie_key(lb2) > tie_key(b)) {
                    continue;
                }
                for k in self.span([y, z], x, x) {
                    offer(best, dist2(q, &self.pts[k]), self.ids[k] as usize, r2);
                }
            }
        })
    }
}

/// [`KnnIndex::nearest_within`] for all queries (parallel; results do not depend on threads).
pub fn nearest_within(index: &KnnIndex<'_>, queries: &[Point], radius: f64) -> Vec<Option<(f64, usize)>> {
    queries.par_iter().map(|q| index.nearest_within(q, radius)).collect()
}

/// [`KnnIndex::nearest_within_hinted`] for all queries, `hints[i]` for `queries[i]` (parallel; results do
/// not depend on threads, and equal [`nearest_within`]'s whatever the hints).
pub fn nearest_within_hinted(
    index: &KnnIndex<'_>,
    queries: &[Point],
    radius: f64,
    hints: &[Option<usize>],
) -> Vec<Option<(f64, usize)>> {
    queries
        .par_iter()
        .zip(hints)
        .map(|(q, &h)| index.nearest_within_hinted(q, radius, h))
        .collect()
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
        idx.par_chunks_mut(k_eff)
            .zip(d2.par_chunks_mut(k_eff))
            .zip(queries.par_iter())
            .for_each_init(Vec::new, |buf, ((ri, rd), q)| {
                index.query(q, k_eff, buf);
                for (t, &(d, j)) in buf.iter().enumerate() {
                    ri[t] = j;
                    rd[t] = d;
                }
            });
    }
    Knn {
        k: k_eff,
        idx,
        dist2: d2,
    }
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
    Knn {
        k: k_eff,
        idx,
        dist2: dd,
    }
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
        Self {
            r: Matrix3::identity(),
            t: Vector3::zeros(),
        }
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
        for (i, row) in m.iter_mut().take(3).enumerate() {
            *row = [self.r[(i, 0)], self.r[(i, 1)], self.r[(i, 2)], self.t[i]];
        }
        m[3][3] = 1.0;
        m
    }
    /// From a homogeneous 4×4 row-major array (the last row is ignored).
    pub fn from_array(m: &[[f64; 4]; 4]) -> Self {
        let r = Matrix3::from_fn(|i, j| m[i][j]);
        Self {
            r,
            t: Vector3::new(m[0][3], m[1][3], m[2][3]),
        }
    }
    /// Composition `self ∘ other`.
    pub fn compose(&self, o: &Rigid) -> Rigid {
        Rigid {
            r: self.r * o.r,
            t: self.r * o.t + self.t,
        }
    }
    /// Inverse transform.
    pub fn inverse(&self) -> Rigid {
        let rt = self.r.transpose();
        Rigid {
            r: rt,
            t: -(rt * self.t),
        }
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
    fn thinning_caps_the_count_and_keeps_spacing() {
        let p = cloud(5000, 4, false);
        let c = centroid(&p);
        let centred: Vec<Point> = p.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect();
        let all = thin(&centred, 0.01, 0);
        let capped = thin(&centred, 0.01, 800);
        assert!(
            all.len() > 800 && capped.len() <= 800 && capped.len() > 400,
            "{} {}",
            all.len(),
            capped.len()
        );
        assert!(capped.windows(2).all(|w| w[0] < w[1]), "ascending input indices");
        // The capped set is the radius rule at the final radius applied to the spacing round's survivors.
        let mut r = 0.01;
        let mut expect = subsample_level(&centred, &visit_order(&centred), r);
        while expect.len() > 800 {
            r *= THIN_RADIUS_GROWTH;
            expect = subsample_level_naive(&centred, &expect, r);
        }
        expect.sort_unstable();
        assert_eq!(capped, expect);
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
    fn cell_index_is_the_clamped_floor() {
        let mut r = crate::weights::SplitMix64::new(3);
        let mut xs = vec![
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.5,
            -0.5,
            1e-300,
            -1e-300,
            2.5e15,
            -2.5e15,
            f64::NAN,
        ];
        xs.extend([f64::INFINITY, f64::NEG_INFINITY, 1e15, -1e15, 1e15 - 0.5, -1e15 + 0.5]);
        xs.extend((0..10_000).map(|i| r.normal() * 10f64.powi(i % 17 - 3)));
        for x in xs {
            assert_eq!(cell_index(x), x.floor().clamp(-1e15, 1e15) as i64, "{x}");
        }
    }

    #[test]
    fn a_hint_closer_than_a_tied_winner_still_finds_the_winner() {
        // Supports 0 and 1 tie by key; 1 is the closer, 0 wins by index, and a cell boundary runs between
        // their distances from the query. Hinted with 1, the search must still reach 0's cell.
        let d0 = 0.1f64;
        let d1 = (1..1000)
            .map(|k| d0 * (1.0 - k as f64 * 1e-5))
            .find(|d1| tie_key(d1 * d1) == tie_key(d0 * d0))
            .expect("a closer distance with the same key");
        let mut support = vec![[d0, 0.0, 0.0], [0.0, d1, 0.0]];
        support.extend((0..100).map(|i| [1.0 + (i % 10) as f64 * 0.1, 1.0 + (i / 10) as f64 * 0.1, 1.0]));
        let h = 0.2;
        let boundary = 0.5 * (d0 + d1);
        let index = KnnIndex {
            support: &support,
            grid: Grid::build(&support, [boundary - 3.0 * h, -3.0 * h, -3.0 * h], h),
        };
        let q = [0.0; 3];
        let winner = Some((d0 * d0, 0));
        assert_eq!(index.nearest_within(&q, 0.5), winner);
        assert_eq!(index.nearest_within_hinted(&q, 0.5, Some(1)), winner);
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
        // flat, lattice and mixed-density supports; queries inside, on and far outside the grid
        let mut r = crate::weights::SplitMix64::new(21);
        let mut flat: Vec<Point> = (0..3000)
            .map(|i| [(i % 60) as f64 * 0.02, (i / 60) as f64 * 0.02, 0.0])
            .collect();
        flat.extend((0..500).map(|_| [r.uniform() * 0.1, r.uniform() * 0.1, r.uniform() * 0.01]));
        let mut qs: Vec<Point> = flat.iter().step_by(7).copied().collect();
        qs.extend([[5.0, 5.0, 5.0], [-0.3, 0.5, 0.0], [0.6, 0.6, 100.0], [1e6, 0.0, 0.0]]);
        for k in [1, 4, 16, 17, 60] {
            assert_eq!(knn(&qs, &flat, k), knn_naive(&qs, &flat, k), "flat k={k}");
        }
        // the radius-bounded nearest neighbour is the first neighbour when it is close enough, also for
        // queries scattered about the support's edges
        let lattice = cloud(2000, 5, true);
        let scattered: Vec<Point> = flat
            .iter()
            .step_by(5)
            .map(|p| {
                [
                    p[0] + 0.4 * r.normal(),
                    p[1] + 0.4 * r.normal(),
                    p[2] + 0.05 * r.normal(),
                ]
            })
            .collect();
        for (support, queries) in [(&flat, &qs), (&flat, &scattered), (&lattice, &cloud(300, 15, true))] {
            let one = knn_naive(queries, support, 1);
            let index = KnnIndex::new(support);
            for radius in [0.005, 0.03, 0.2, 10.0] {
                let expected: Vec<Option<(f64, usize)>> = (0..queries.len())
                    .map(|i| Some((one.dist2[i], one.idx[i])).filter(|e| e.0 < radius * radius))
                    .collect();
                assert_eq!(nearest_within(&index, queries, radius), expected, "radius {radius}");
                // Any hint gives the same answer: the true neighbour, a tied or a far support, none.
                for hint in [0, 1, 2, 3] {
                    let hints: Vec<Option<usize>> = (0..queries.len())
                        .map(|i| match hint {
                            0 => Some(one.idx[i]),
                            1 => Some((one.idx[i] + 1) % support.len()),
                            2 => Some((i * 7919) % support.len()),
                            _ => None,
                        })
                        .collect();
                    let got = nearest_within_hinted(&index, queries, radius, &hints);
                    assert_eq!(got, expected, "radius {radius}, hint {hint}");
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
        let t = Rigid {
            r: rot([0.3, -1.0, 0.5], 2.5),
            t: Vector3::new(1.0, -2.0, 0.5),
        };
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
            (
                0.000_179_999_656_680_251_97f64,
                0.000_179_999_656_680_250_9,
                0.000_179_999_656_680_254_52,
            ),
            (
                0.000_719_998_626_721_007_9,
                0.000_719_998_626_720_992_4,
                0.000_719_998_626_721_014_4,
            ),
        ] {
            assert_eq!(tie_key(a), tie_key(b));
            assert_eq!(tie_key(a), tie_key(c));
        }
        assert!(tie_key(1.0) < tie_key(1.0 + 1e-2));
        // a 1.34 cm lattice distance of a float32 scan, and the same after rotating it and rounding to float32
        let (p, q) = ([-1.5f32, 0.932, 1.2], [-1.494f32, 0.944, 1.2]);
        let a = dist2(&p.map(f64::from), &q.map(f64::from));
        for angle in [0.3f64, 0.7, 1.1, 2.0] {
            let (s, c) = angle.sin_cos();
            let rot = |v: [f32; 3]| {
                let v = v.map(f64::from);
                [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]].map(|x| x as f32 as f64)
            };
            let b = dist2(&rot(p), &rot(q));
            assert!(a != b && (b / a - 1.0).abs() < 1e-5);
            assert_eq!(tie_key(a), tie_key(b), "angle {angle}");
        }
        let mut r = crate::weights::SplitMix64::new(1);
        let mut v: Vec<f64> = (0..10_000).map(|_| r.uniform()).collect();
        v.sort_by(f64::total_cmp);
        assert!(v.windows(2).all(|w| tie_key(w[0]) <= tie_key(w[1])));
        assert_eq!(tie_key(0.0), 0.0);
    }
}
