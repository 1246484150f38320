//! Synthetic structured scenes for tests, docs and benchmarks: points on the surfaces of a furnished
//! room and overlapping spherical crops of it (cropping is pose-neutral: poses are applied afterwards).

use nalgebra::Vector3;

use crate::weights::SplitMix64;

/// Points sampled uniformly on the surfaces of a furnished room (floor, three walls, boxes), metres.
pub fn room(n: usize, seed: u64) -> Vec<[f64; 3]> {
    let mut r = SplitMix64::new(seed);
    // axis-aligned boxes: (min, max); the room shell is open on one side
    let mut boxes: Vec<([f64; 3], [f64; 3])> = Vec::new();
    for _ in 0..7 {
        let c = [r.uniform() * 5.0 + 0.5, r.uniform() * 4.0 + 0.5];
        let s = [
            0.3 + r.uniform() * 0.9,
            0.3 + r.uniform() * 0.9,
            0.3 + r.uniform() * 1.2,
        ];
        boxes.push((
            [c[0] - s[0] / 2.0, c[1] - s[1] / 2.0, 0.0],
            [c[0] + s[0] / 2.0, c[1] + s[1] / 2.0, s[2]],
        ));
    }
    // rectangles: origin, edge u, edge v
    let mut rects: Vec<([f64; 3], [f64; 3], [f64; 3])> = vec![
        ([0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [0.0, 5.0, 0.0]), // floor
        ([0.0, 0.0, 0.0], [6.0, 0.0, 0.0], [0.0, 0.0, 2.8]), // wall y=0
        ([0.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 2.8]), // wall x=0
        ([6.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 2.8]), // wall x=6
    ];
    for (lo, hi) in &boxes {
        let d = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        rects.push(([lo[0], lo[1], hi[2]], [d[0], 0.0, 0.0], [0.0, d[1], 0.0])); // top
        rects.push((*lo, [d[0], 0.0, 0.0], [0.0, 0.0, d[2]]));
        rects.push(([lo[0], hi[1], lo[2]], [d[0], 0.0, 0.0], [0.0, 0.0, d[2]]));
        rects.push((*lo, [0.0, d[1], 0.0], [0.0, 0.0, d[2]]));
        rects.push(([hi[0], lo[1], lo[2]], [0.0, d[1], 0.0], [0.0, 0.0, d[2]]));
    }
    let area = |u: &[f64; 3], v: &[f64; 3]| Vector3::from(*u).cross(&Vector3::from(*v)).norm();
    let areas: Vec<f64> = rects.iter().map(|(_, u, v)| area(u, v)).collect();
    let total: f64 = areas.iter().sum();
    let mut pts = Vec::with_capacity(n);
    for _ in 0..n {
        let mut t = r.uniform() * total;
        let mut k = 0;
        while k + 1 < rects.len() && t > areas[k] {
            t -= areas[k];
            k += 1;
        }
        let (o, u, v) = &rects[k];
        let (a, b) = (r.uniform(), r.uniform());
        let noise = 0.002;
        pts.push([
            o[0] + a * u[0] + b * v[0] + noise * r.normal(),
            o[1] + a * u[1] + b * v[1] + noise * r.normal(),
            o[2] + a * u[2] + b * v[2] + noise * r.normal(),
        ]);
    }
    pts
}

/// Points within `radius` of `c`.
pub fn crop(p: &[[f64; 3]], c: [f64; 3], radius: f64) -> Vec<[f64; 3]> {
    p.iter()
        .copied()
        .filter(|q| (q[0] - c[0]).powi(2) + (q[1] - c[1]).powi(2) + (q[2] - c[2]).powi(2) < radius * radius)
        .collect()
}

/// An overlapping pair of crops of one room: (reference, source), both in the room frame.
pub fn room_pair(n_room: usize, seed: u64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    room_pair_radius(n_room, seed, 2.6)
}

/// [`room_pair`] with a chosen crop radius (metres).
pub fn room_pair_radius(n_room: usize, seed: u64, radius: f64) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let p = room(n_room, seed);
    (crop(&p, [2.5, 2.2, 1.0], radius), crop(&p, [3.4, 2.8, 1.0], radius))
}
