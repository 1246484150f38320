//! A hashed uniform grid for fixed-radius neighbour queries (overlap and correspondences).

use std::collections::{HashMap, HashSet};
use std::hash::{BuildHasherDefault, Hasher};

/// Hasher for packed cell keys: the SplitMix64 finaliser, so every key bit reaches the bucket bits.
#[derive(Default, Clone, Copy)]
pub struct CellHasher(u64);

impl Hasher for CellHasher {
    fn finish(&self) -> u64 {
        crate::rng::mix64(self.0)
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = self.0.rotate_left(8) ^ b as u64;
        }
    }
    fn write_u64(&mut self, x: u64) {
        self.0 ^= x;
    }
}

pub type CellMap<V> = HashMap<u64, V, BuildHasherDefault<CellHasher>>;
pub type CellSet = HashSet<u64, BuildHasherDefault<CellHasher>>;

/// Packs integer cell coordinates (each within ±2^20) into one key.
#[inline]
pub fn cell_key(ix: i64, iy: i64, iz: i64) -> u64 {
    const OFF: i64 = 1 << 20;
    const MASK: u64 = (1 << 21) - 1;
    (((ix + OFF) as u64 & MASK) << 42) | (((iy + OFF) as u64 & MASK) << 21) | ((iz + OFF) as u64 & MASK)
}

#[inline]
fn cell_of(p: [f64; 3], inv: f64) -> [i64; 3] {
    [
        (p[0] * inv).floor() as i64,
        (p[1] * inv).floor() as i64,
        (p[2] * inv).floor() as i64,
    ]
}

/// Points bucketed by cells of side `cell`; answers queries of radius ≤ `cell`.
pub struct PointGrid<'a> {
    pts: &'a [[f32; 3]],
    inv: f64,
    order: Vec<u32>,
    ranges: CellMap<(u32, u32)>,
    /// Cells within one cell of an occupied one: a query outside it has no neighbour within `cell`.
    near: CellSet,
}

impl<'a> PointGrid<'a> {
    pub fn new(pts: &'a [[f32; 3]], cell: f64) -> Self {
        let inv = 1.0 / cell;
        let mut keyed: Vec<(u64, u32)> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let c = cell_of([p[0] as f64, p[1] as f64, p[2] as f64], inv);
                (cell_key(c[0], c[1], c[2]), i as u32)
            })
            .collect();
        keyed.sort_unstable();
        let mut ranges: CellMap<(u32, u32)> = CellMap::default();
        let mut near: CellSet = CellSet::default();
        let mut k = 0;
        while k < keyed.len() {
            let key = keyed[k].0;
            let start = k;
            while k < keyed.len() && keyed[k].0 == key {
                k += 1;
            }
            ranges.insert(key, (start as u32, k as u32));
        }
        for key in ranges.keys() {
            let ix = (key >> 42) as i64 - (1 << 20);
            let iy = ((key >> 21) & ((1 << 21) - 1)) as i64 - (1 << 20);
            let iz = (key & ((1 << 21) - 1)) as i64 - (1 << 20);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        near.insert(cell_key(ix + dx, iy + dy, iz + dz));
                    }
                }
            }
        }
        let order = keyed.into_iter().map(|(_, i)| i).collect();
        PointGrid {
            pts,
            inv,
            order,
            ranges,
            near,
        }
    }

    /// Nearest point within `r` (≤ cell) of `q`: its index and squared distance. Ties go to the lower index.
    pub fn nearest_within(&self, q: [f64; 3], r: f64) -> Option<(u32, f64)> {
        let mut best: Option<(u32, f64)> = None;
        self.for_each_within(q, r, |i, d2| {
            if best.is_none_or(|(bi, bd)| d2 < bd || (d2 == bd && i < bi)) {
                best = Some((i, d2));
            }
        });
        best
    }

    /// Calls `f(index, squared distance)` for every point within `r` (≤ cell) of `q`.
    pub fn for_each_within(&self, q: [f64; 3], r: f64, mut f: impl FnMut(u32, f64)) {
        let c = cell_of(q, self.inv);
        if !self.near.contains(&cell_key(c[0], c[1], c[2])) {
            return;
        }
        let r2 = r * r;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(&(a, b)) = self.ranges.get(&cell_key(c[0] + dx, c[1] + dy, c[2] + dz)) {
                        for &i in &self.order[a as usize..b as usize] {
                            let p = self.pts[i as usize];
                            let d2 = (p[0] as f64 - q[0]).powi(2)
                                + (p[1] as f64 - q[1]).powi(2)
                                + (p[2] as f64 - q[2]).powi(2);
                            if d2 <= r2 {
                                f(i, d2);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Whether any point lies within `r` (≤ cell) of `q`.
    pub fn any_within(&self, q: [f64; 3], r: f64) -> bool {
        let c = cell_of(q, self.inv);
        if !self.near.contains(&cell_key(c[0], c[1], c[2])) {
            return false;
        }
        let r2 = r * r;
        // The query's own cell first: usually it settles the question.
        let own = (0i64, 0i64, 0i64);
        let neighbours = std::iter::once(own).chain(
            (-1..=1)
                .flat_map(|dx| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| (dx, dy, dz))))
                .filter(|&d| d != own),
        );
        for (dx, dy, dz) in neighbours {
            if let Some(&(a, b)) = self.ranges.get(&cell_key(c[0] + dx, c[1] + dy, c[2] + dz)) {
                for &i in &self.order[a as usize..b as usize] {
                    let p = self.pts[i as usize];
                    let d2 = (p[0] as f64 - q[0]).powi(2) + (p[1] as f64 - q[1]).powi(2) + (p[2] as f64 - q[2]).powi(2);
                    if d2 <= r2 {
                        return true;
                    }
                }
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    #[test]
    fn grid_matches_brute_force() {
        let mut r = SplitMix64::new(5);
        let pts: Vec<[f32; 3]> = (0..3000)
            .map(|_| {
                [
                    r.range(-1.0, 1.0) as f32,
                    r.range(-1.0, 1.0) as f32,
                    r.range(-0.2, 0.2) as f32,
                ]
            })
            .collect();
        let g = PointGrid::new(&pts, 0.05);
        for _ in 0..3000 {
            let q = [r.range(-1.2, 1.2), r.range(-1.2, 1.2), r.range(-0.4, 0.4)];
            let rad = r.range(0.005, 0.05);
            let mut best: Option<(u32, f64)> = None;
            for (i, p) in pts.iter().enumerate() {
                let d2 = (p[0] as f64 - q[0]).powi(2) + (p[1] as f64 - q[1]).powi(2) + (p[2] as f64 - q[2]).powi(2);
                if d2 <= rad * rad && best.is_none_or(|(_, bd)| d2 < bd) {
                    best = Some((i as u32, d2));
                }
            }
            assert_eq!(g.nearest_within(q, rad), best);
            assert_eq!(g.any_within(q, rad), best.is_some());
        }
    }
}
