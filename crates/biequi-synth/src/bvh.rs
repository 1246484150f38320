//! A bounding-volume hierarchy over the scene's primitives (median split on the longest centroid axis).

use crate::geom::{Aabb, Hit, Primitive, Ray, V3};

#[derive(Clone, Debug)]
struct Node {
    bounds: Aabb,
    /// Leaf: first primitive index into `order`; inner: index of the left child (right = left + 1).
    first: u32,
    /// Number of primitives for a leaf, 0 for an inner node.
    count: u32,
}

/// The scene geometry with its acceleration structure.
#[derive(Clone, Debug)]
pub struct Bvh {
    pub prims: Vec<Primitive>,
    order: Vec<u32>,
    nodes: Vec<Node>,
}

const LEAF: usize = 4;

impl Bvh {
    pub fn build(prims: Vec<Primitive>) -> Self {
        let boxes: Vec<Aabb> = prims.iter().map(|p| p.aabb()).collect();
        let mut order: Vec<u32> = (0..prims.len() as u32).collect();
        let mut nodes = vec![Node {
            bounds: Aabb::empty(),
            first: 0,
            count: 0,
        }];
        if !prims.is_empty() {
            build_rec(&boxes, &mut order, &mut nodes, 0, 0, prims.len());
        }
        Bvh { prims, order, nodes }
    }

    /// Nearest hit in (t_min, t_max).
    pub fn intersect(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<Hit> {
        if self.prims.is_empty() {
            return None;
        }
        let inv_d = V3::new(1.0 / ray.d.x, 1.0 / ray.d.y, 1.0 / ray.d.z);
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        self.nodes[0].bounds.hit(&ray.o, &inv_d, t_best)?;
        stack[sp] = 0;
        sp += 1;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if node.count > 0 {
                for k in node.first..node.first + node.count {
                    let pi = self.order[k as usize];
                    if let Some((t, n)) = self.prims[pi as usize].intersect(ray, t_min, t_best) {
                        t_best = t;
                        let n = if n.dot(&ray.d) > 0.0 { -n } else { n };
                        best = Some(Hit { t, n, prim: pi });
                    }
                }
            } else {
                let l = node.first as usize;
                let tl = self.nodes[l].bounds.hit(&ray.o, &inv_d, t_best);
                let tr = self.nodes[l + 1].bounds.hit(&ray.o, &inv_d, t_best);
                // Push the farther child first so the nearer is visited first.
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, l + 1) } else { (l + 1, l) };
                        stack[sp] = far as u32;
                        stack[sp + 1] = near as u32;
                        sp += 2;
                    }
                    (Some(_), None) => {
                        stack[sp] = l as u32;
                        sp += 1;
                    }
                    (None, Some(_)) => {
                        stack[sp] = (l + 1) as u32;
                        sp += 1;
                    }
                    (None, None) => {}
                }
            }
        }
        best
    }

    /// Reference implementation: test every primitive (used to check the BVH).
    pub fn intersect_brute(&self, ray: &Ray, t_min: f64, t_max: f64) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        for (i, p) in self.prims.iter().enumerate() {
            if let Some((t, n)) = p.intersect(ray, t_min, t_best) {
                t_best = t;
                let n = if n.dot(&ray.d) > 0.0 { -n } else { n };
                best = Some(Hit { t, n, prim: i as u32 });
            }
        }
        best
    }

    pub fn bounds(&self) -> Aabb {
        self.nodes[0].bounds
    }
}

fn build_rec(boxes: &[Aabb], order: &mut [u32], nodes: &mut Vec<Node>, node: usize, lo: usize, hi: usize) {
    let mut bounds = Aabb::empty();
    let mut cb = Aabb::empty();
    for &i in &order[lo..hi] {
        bounds.grow(&boxes[i as usize]);
        let c = boxes[i as usize].centre();
        cb.grow(&Aabb { min: c, max: c });
    }
    nodes[node].bounds = bounds;
    if hi - lo <= LEAF {
        nodes[node].first = lo as u32;
        nodes[node].count = (hi - lo) as u32;
        return;
    }
    let ext = cb.max - cb.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let mid = (lo + hi) / 2;
    // Deterministic: ties broken by primitive index.
    order[lo..hi].sort_unstable_by(|&a, &b| {
        let ca = boxes[a as usize].centre()[axis];
        let cb = boxes[b as usize].centre()[axis];
        ca.partial_cmp(&cb).unwrap().then(a.cmp(&b))
    });
    let left = nodes.len();
    nodes.push(Node {
        bounds: Aabb::empty(),
        first: 0,
        count: 0,
    });
    nodes.push(Node {
        bounds: Aabb::empty(),
        first: 0,
        count: 0,
    });
    nodes[node].first = left as u32;
    nodes[node].count = 0;
    build_rec(boxes, order, nodes, left, lo, mid);
    build_rec(boxes, order, nodes, left + 1, mid, hi);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    #[test]
    fn bvh_matches_brute_force() {
        let mut r = SplitMix64::new(3);
        let mut prims = Vec::new();
        for k in 0..300 {
            let c = V3::new(r.range(-5.0, 5.0), r.range(-5.0, 5.0), r.range(0.0, 3.0));
            prims.push(match k % 4 {
                3 => Primitive::triangle(
                    c,
                    c + V3::new(r.range(-0.5, 0.5), r.range(-0.5, 0.5), r.range(-0.5, 0.5)),
                    c + V3::new(r.range(-0.5, 0.5), r.range(-0.5, 0.5), r.range(-0.5, 0.5)),
                ),
                0 => Primitive::obox(
                    c,
                    V3::new(r.range(0.02, 0.5), r.range(0.02, 0.5), r.range(0.02, 0.5)),
                    r.range(0.0, 3.0),
                ),
                1 => Primitive::cylinder(c, r.range(0.02, 0.4), r.range(0.05, 1.0)),
                _ => Primitive::sphere(c, r.range(0.02, 0.3)),
            });
        }
        let bvh = Bvh::build(prims);
        let mut hits = 0;
        for _ in 0..5000 {
            let o = V3::new(r.range(-6.0, 6.0), r.range(-6.0, 6.0), r.range(-1.0, 4.0));
            let d = V3::new(r.normal(), r.normal(), r.normal()).normalize();
            let ray = Ray { o, d };
            let a = bvh.intersect(&ray, 1e-9, 100.0);
            let b = bvh.intersect_brute(&ray, 1e-9, 100.0);
            match (a, b) {
                (Some(a), Some(b)) => {
                    hits += 1;
                    assert!((a.t - b.t).abs() < 1e-12, "{} vs {}", a.t, b.t);
                }
                (None, None) => {}
                _ => panic!("bvh and brute force disagree"),
            }
        }
        assert!(hits > 500);
    }
}
