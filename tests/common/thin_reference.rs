//! The thinning as it was before the parallel grid (`geometry::{visit_order, subsample_level, thin}` up to
//! commit 5f33fad): a sequential sort and a `HashMap` of cells. Kept as the reference that the fast version
//! must match bit for bit (tests/thinning.rs) and as the "old" side of benches/thinning.rs.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use biequi::geometry::{dist2, tie_key, Point, THIN_RADIUS_GROWTH};

/// The visit order: indices sorted by the tie key of `‖p‖²`, ties by index.
pub fn visit_order(p: &[Point]) -> Vec<usize> {
    let d: Vec<f64> = p
        .iter()
        .map(|q| tie_key(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]))
        .collect();
    let mut order: Vec<usize> = (0..p.len()).collect();
    order.sort_by(|&a, &b| d[a].total_cmp(&d[b]).then(a.cmp(&b)));
    order
}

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
}

fn cell_of(p: &Point, r: f64) -> [i64; 3] {
    let f = |x: f64| (x / r).floor().clamp(-1e15, 1e15) as i64;
    [f(p[0]), f(p[1]), f(p[2])]
}

/// One greedy radius level: keep a candidate when no kept point lies at tie key `< tie_key(r²)`.
pub fn subsample_level(p: &[Point], candidates: &[usize], r: f64) -> Vec<usize> {
    let r2 = tie_key(r * r);
    let mut grid: HashMap<[i64; 3], Vec<usize>, BuildHasherDefault<CellHasher>> = HashMap::default();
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

/// The trainer's thinning: `spacing`, then 1.25× larger radii while more than `limit` remain. Ascending.
pub fn thin(p: &[Point], spacing: f64, limit: usize) -> Vec<usize> {
    let mut kept = subsample_level(p, &visit_order(p), spacing);
    let mut radius = spacing;
    while limit > 0 && kept.len() > limit {
        radius *= THIN_RADIUS_GROWTH;
        kept = subsample_level(p, &kept, radius);
    }
    kept.sort_unstable();
    kept
}
