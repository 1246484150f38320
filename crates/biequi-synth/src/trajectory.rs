//! Hand-held camera trajectories: a tour of free floor positions (through doors when it changes room,
//! returning now and then to places already seen), a centripetal Catmull–Rom spline through them walked
//! at a slowly varying speed, a look-at target interpolated along the same spline, and small hand shake
//! in position, pitch, yaw and roll.

use crate::geom::V3;
use crate::rng::SplitMix64;
use crate::scene::Scene;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// How the scanning person moves. Defaults in brackets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrajectoryConfig {
    /// Frame rate of the sensor, Hz (30).
    pub fps: f64,
    /// Mean walking speed, drawn per scene, m/s (0.1 – 0.3: scanning, not strolling).
    pub speed_min: f64,
    pub speed_max: f64,
    /// Camera height, drawn per scene, m (1.1 – 1.7).
    pub height_min: f64,
    pub height_max: f64,
    /// Amplitude of the slow roll, degrees (4).
    pub roll_deg: f64,
    /// Amplitude of the hand shake in position, m (0.006), and in pitch/yaw, degrees (0.8).
    pub shake_m: f64,
    pub shake_deg: f64,
    /// Probability that the next waypoint revisits an earlier one (0.3).
    pub revisit: f64,
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            fps: 30.0,
            speed_min: 0.1,
            speed_max: 0.3,
            height_min: 1.1,
            height_max: 1.7,
            roll_deg: 4.0,
            shake_m: 0.006,
            shake_deg: 0.8,
            revisit: 0.3,
        }
    }
}

fn free_point(scene: &Scene, rng: &mut SplitMix64) -> [f64; 2] {
    if let Some(g) = &scene.free_grid {
        let cells = g.free_cells();
        let mut last = [
            0.5 * (g.x0 * 2.0 + g.nx as f64 * g.cell),
            0.5 * (g.y0 * 2.0 + g.ny as f64 * g.cell),
        ];
        if cells.is_empty() {
            return last;
        }
        for _ in 0..400 {
            let c = *rng.pick(&cells);
            let p = [c[0] + rng.range(-0.05, 0.05), c[1] + rng.range(-0.05, 0.05)];
            last = p;
            if scene.is_free(p[0], p[1], 0.45, 0.35) {
                return p;
            }
        }
        return last;
    }
    let areas: Vec<f64> = scene.rects.iter().map(|r| (r.x1 - r.x0) * (r.y1 - r.y0)).collect();
    let total: f64 = areas.iter().sum();
    let mut last = [0.0; 2];
    for _ in 0..400 {
        let mut a = rng.range(0.0, total);
        let mut k = 0;
        while k + 1 < areas.len() && a > areas[k] {
            a -= areas[k];
            k += 1;
        }
        let r = &scene.rects[k];
        let p = [rng.range(r.x0, r.x1), rng.range(r.y0, r.y1)];
        last = p;
        if scene.is_free(p[0], p[1], 0.45, 0.35) {
            return p;
        }
    }
    last
}

fn segment_free(scene: &Scene, a: [f64; 2], b: [f64; 2]) -> bool {
    let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
    let n = (len / 0.1).ceil() as usize + 1;
    (0..=n).all(|k| {
        let t = k as f64 / n as f64;
        scene.is_free(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), 0.3, 0.25)
    })
}

/// Rectangles on the way from `a` to `b` (breadth-first over connections), as connection indices.
fn route(scene: &Scene, a: usize, b: usize) -> Vec<usize> {
    let n = scene.rects.len();
    let mut prev: Vec<Option<usize>> = vec![None; n];
    let mut seen = vec![false; n];
    seen[a] = true;
    let mut queue = std::collections::VecDeque::from([a]);
    while let Some(r) = queue.pop_front() {
        for (ci, c) in scene.connections.iter().enumerate() {
            if c.a == r && !seen[c.b] {
                seen[c.b] = true;
                prev[c.b] = Some(ci);
                queue.push_back(c.b);
            }
        }
    }
    let mut path = Vec::new();
    let mut r = b;
    while r != a {
        match prev[r] {
            Some(ci) => {
                path.push(ci);
                r = scene.connections[ci].a;
            }
            None => return Vec::new(),
        }
    }
    path.reverse();
    path
}

/// Waypoints (x, y) and whether each one is a passage point (look ahead there).
fn waypoints(scene: &Scene, length: f64, cfg: &TrajectoryConfig, rng: &mut SplitMix64) -> Vec<([f64; 2], bool)> {
    let mut pts: Vec<([f64; 2], bool)> = vec![(free_point(scene, rng), false)];
    let mut total = 0.0;
    let mut guard = 0;
    while total < length && guard < 500 {
        guard += 1;
        let cur = pts.last().unwrap().0;
        let revisit = pts.len() > 3 && rng.chance(cfg.revisit);
        let cand = if revisit {
            let k = rng.int(0, pts.len() as i64 - 3) as usize;
            let p = pts[k].0;
            [p[0] + rng.range(-0.3, 0.3), p[1] + rng.range(-0.3, 0.3)]
        } else {
            free_point(scene, rng)
        };
        let dist = ((cand[0] - cur[0]).powi(2) + (cand[1] - cur[1]).powi(2)).sqrt();
        if !(0.8..=4.0).contains(&dist) || !scene.is_free(cand[0], cand[1], 0.4, 0.3) {
            continue;
        }
        let (Some(ra), Some(rb)) = (scene.rect_at(cur[0], cur[1], 0.0), scene.rect_at(cand[0], cand[1], 0.0)) else {
            continue;
        };
        let mut chain: Vec<([f64; 2], bool)> = Vec::new();
        if ra != rb {
            for ci in route(scene, ra, rb) {
                let c = &scene.connections[ci];
                for off in [-0.5, 0.0, 0.5] {
                    chain.push(([c.centre[0] + off * c.normal[0], c.centre[1] + off * c.normal[1]], true));
                }
            }
            if chain.is_empty() {
                continue;
            }
        }
        chain.push((cand, false));
        // Each leg must stay in free space (legs through a passage are checked up to its approach point).
        let mut prev = cur;
        let mut ok = true;
        for (k, &(p, passage)) in chain.iter().enumerate() {
            let prev_passage = k > 0 && chain[k - 1].1;
            if !((passage && prev_passage) || segment_free(scene, prev, p)) {
                ok = false;
                break;
            }
            prev = p;
        }
        if !ok {
            continue;
        }
        for &(p, passage) in &chain {
            let last = pts.last().unwrap().0;
            total += ((p[0] - last[0]).powi(2) + (p[1] - last[1]).powi(2)).sqrt();
            pts.push((p, passage));
        }
    }
    if pts.len() < 2 {
        let p = pts[0].0;
        pts.push(([p[0] + 0.01, p[1]], false));
    }
    pts
}

/// A point worth looking at from `from`: with probability 0.8, the top of a random piece of furniture or
/// a point on a wall, 0.9–2.6 m away horizontally.
fn look_target(scene: &Scene, from: V3, rng: &mut SplitMix64) -> Option<V3> {
    if !rng.chance(0.8) {
        return None;
    }
    let mut cands: Vec<V3> = Vec::new();
    if let Some(g) = &scene.free_grid {
        for c in g.occupied.iter().step_by(7) {
            cands.push(V3::new(c[0], c[1], rng.range(0.3, 1.5)));
        }
    }
    for f in &scene.footprints {
        if f.height > 0.0 {
            cands.push(V3::new(
                0.5 * (f.min[0] + f.max[0]),
                0.5 * (f.min[1] + f.max[1]),
                f.height.min(1.6) * 0.8,
            ));
        }
    }
    for r in &scene.rects {
        for _ in 0..3 {
            let z = rng.range(0.3, 1.6);
            let u = rng.f64();
            cands.push(V3::new(r.x0 + u * (r.x1 - r.x0), r.y0, z));
            cands.push(V3::new(r.x0 + u * (r.x1 - r.x0), r.y1, z));
            cands.push(V3::new(r.x0, r.y0 + u * (r.y1 - r.y0), z));
            cands.push(V3::new(r.x1, r.y0 + u * (r.y1 - r.y0), z));
        }
    }
    let near: Vec<V3> = cands
        .into_iter()
        .filter(|c| {
            let d = (c.x - from.x).hypot(c.y - from.y);
            (0.9..=2.6).contains(&d)
        })
        .collect();
    if near.is_empty() {
        None
    } else {
        Some(*rng.pick(&near))
    }
}

/// Centripetal Catmull–Rom point between p1 and p2 at u ∈ [0, 1].
fn catmull_rom(p0: V3, p1: V3, p2: V3, p3: V3, u: f64) -> V3 {
    let knot = |a: V3, b: V3| (b - a).norm().sqrt().max(1e-4);
    let t0 = 0.0;
    let t1 = t0 + knot(p0, p1);
    let t2 = t1 + knot(p1, p2);
    let t3 = t2 + knot(p2, p3);
    let t = t1 + u * (t2 - t1);
    let a1 = p0 * ((t1 - t) / (t1 - t0)) + p1 * ((t - t0) / (t1 - t0));
    let a2 = p1 * ((t2 - t) / (t2 - t1)) + p2 * ((t - t1) / (t2 - t1));
    let a3 = p2 * ((t3 - t) / (t3 - t2)) + p3 * ((t - t2) / (t3 - t2));
    let b1 = a1 * ((t2 - t) / (t2 - t0)) + a2 * ((t - t0) / (t2 - t0));
    let b2 = a2 * ((t3 - t) / (t3 - t1)) + a3 * ((t - t1) / (t3 - t1));
    b1 * ((t2 - t) / (t2 - t1)) + b2 * ((t - t1) / (t2 - t1))
}

fn spline(pts: &[V3], seg: usize, u: f64) -> V3 {
    let n = pts.len();
    let g = |k: i64| -> V3 {
        if k < 0 {
            pts[0] * 2.0 - pts[1]
        } else if k as usize >= n {
            pts[n - 1] * 2.0 - pts[n - 2]
        } else {
            pts[k as usize]
        }
    };
    let s = seg as i64;
    catmull_rom(g(s - 1), g(s), g(s + 1), g(s + 2), u)
}

/// Camera poses `T_world_cam` for `n_frames` consecutive frames of a hand-held scan of `scene`.
pub fn camera_path(
    scene: &Scene,
    n_frames: usize,
    cfg: &TrajectoryConfig,
    rng: &mut SplitMix64,
) -> Vec<Isometry3<f64>> {
    let speed = rng.range(cfg.speed_min, cfg.speed_max);
    let height = rng.range(cfg.height_min, cfg.height_max);
    let duration = n_frames as f64 / cfg.fps;
    let wps = waypoints(scene, speed * duration * 1.15 + 1.0, cfg, rng);
    let pos: Vec<V3> = wps.iter().map(|(p, _)| V3::new(p[0], p[1], height)).collect();
    // View direction at each waypoint as (yaw, pitch): ahead along the walk through passages, otherwise
    // off to a side and down at something 1.5-3 m away. Yaw is unwrapped so the spline turns the short way.
    let mut look: Vec<V3> = Vec::with_capacity(pos.len());
    let mut prev_yaw: Option<f64> = None;
    for k in 0..pos.len() {
        let next = if k + 1 < pos.len() {
            pos[k + 1]
        } else {
            pos[k] * 2.0 - pos[k - 1]
        };
        let dir = next - pos[k];
        let travel = if dir.x.hypot(dir.y) < 1e-6 {
            prev_yaw.unwrap_or(0.0)
        } else {
            dir.y.atan2(dir.x)
        };
        let (mut yaw, dist, dz) = if wps[k].1 {
            (travel, 2.0, -0.2)
        } else if let Some(t) = look_target(scene, pos[k], rng) {
            // Something to scan: a piece of furniture or a stretch of wall 0.9–2.6 m away.
            let d = t - pos[k];
            (d.y.atan2(d.x), d.x.hypot(d.y), t.z - height)
        } else {
            (
                travel + rng.range(-1.4, 1.4),
                rng.range(1.5, 3.0),
                rng.range(0.2, 1.3) - height,
            )
        };
        if let Some(p) = prev_yaw {
            yaw = p + (yaw - p + std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI;
        }
        prev_yaw = Some(yaw);
        look.push(V3::new(yaw, dz.atan2(dist), 0.0));
    }
    // Dense arc-length table of the position spline.
    const SUB: usize = 24;
    let nseg = pos.len() - 1;
    let mut table: Vec<(f64, usize, f64)> = Vec::with_capacity(nseg * SUB + 1);
    let mut acc = 0.0;
    let mut last = pos[0];
    table.push((0.0, 0, 0.0));
    for seg in 0..nseg {
        for k in 1..=SUB {
            let u = k as f64 / SUB as f64;
            let p = spline(&pos, seg, u);
            acc += (p - last).norm();
            last = p;
            table.push((acc, seg, u));
        }
    }
    let total = acc;
    // Slowly varying speed (always positive) and hand shake: sums of sines with random phases.
    let mut sines = |n: usize, f_lo: f64, f_hi: f64| -> Vec<(f64, f64)> {
        (0..n).map(|_| (rng.range(f_lo, f_hi), rng.range(0.0, TAU))).collect()
    };
    let speed_w = sines(2, 0.05, 0.2);
    let shake: Vec<Vec<(f64, f64)>> = (0..6).map(|_| sines(3, 0.3, 1.5)).collect();
    let roll_w = sines(2, 0.05, 0.25);
    let bob_w = sines(1, 0.1, 0.3);
    let wave = |w: &[(f64, f64)], t: f64| w.iter().map(|(f, p)| (TAU * f * t + p).sin()).sum::<f64>() / w.len() as f64;
    let mut poses = Vec::with_capacity(n_frames);
    let mut s = 0.0f64;
    let mut cursor = 0usize;
    let mut lag: Option<(V3, V3)> = None;
    for f in 0..n_frames {
        let t = f as f64 / cfg.fps;
        let v = speed * (1.0 + 0.5 * wave(&speed_w, t));
        s = (s + v / cfg.fps).min(total);
        while cursor + 1 < table.len() && table[cursor + 1].0 < s {
            cursor += 1;
        }
        let (s0, seg0, u0) = table[cursor];
        let (seg, u) = if cursor + 1 < table.len() {
            let (s1, seg1, u1) = table[cursor + 1];
            let a = if s1 > s0 {
                ((s - s0) / (s1 - s0)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            // The last entry of a segment (u = 1) is the first point of the next one (u = 0).
            let (seg0, u0) = if seg1 != seg0 { (seg1, 0.0) } else { (seg0, u0) };
            (seg0, u0 + a * (u1 - u0))
        } else {
            (seg0, u0)
        };
        let mut p = spline(&pos, seg, u);
        // Two cascaded first-order lags (τ = 0.5 s) and a 45°/s rate limit: the hand turns smoothly.
        let raw = spline(&look, seg, u);
        let alpha = 1.0 - (-1.0 / (0.5 * cfg.fps)).exp();
        let max_step = 45f64.to_radians() / cfg.fps;
        let (v1, v2) = match lag {
            None => (raw, raw),
            Some((a, b)) => {
                let a: V3 = a + (raw - a) * alpha;
                let d: V3 = (a - b) * alpha;
                let n = d.norm();
                (a, b + if n > max_step { d * (max_step / n) } else { d })
            }
        };
        lag = Some((v1, v2));
        let view = v2;
        p.z += 0.05 * wave(&bob_w, t);
        for a in 0..3 {
            p[a] += cfg.shake_m * wave(&shake[a], t);
        }
        let pitch =
            view.y.clamp(-55f64.to_radians(), 25f64.to_radians()) + cfg.shake_deg.to_radians() * wave(&shake[3], t);
        let mut yaw = view.x;
        yaw += cfg.shake_deg.to_radians() * wave(&shake[4], t);
        let fwd = V3::new(pitch.cos() * yaw.cos(), pitch.cos() * yaw.sin(), pitch.sin());
        let up = V3::new(0.0, 0.0, 1.0);
        let x = fwd.cross(&up).normalize();
        let y = fwd.cross(&x);
        let r0 = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, fwd]));
        let roll = cfg.roll_deg.to_radians() * wave(&roll_w, t) + 0.3 * cfg.shake_deg.to_radians() * wave(&shake[5], t);
        let r = r0 * Rotation3::from_axis_angle(&nalgebra::Vector3::z_axis(), roll);
        poses.push(Isometry3::from_parts(
            Translation3::from(p),
            UnitQuaternion::from_rotation_matrix(&r),
        ));
    }
    poses
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::generate_scene;

    #[test]
    fn path_is_smooth_and_in_free_space() {
        for seed in 0..10 {
            let scene = generate_scene(seed);
            let mut rng = SplitMix64::new(seed);
            let poses = camera_path(&scene, 600, &TrajectoryConfig::default(), &mut rng);
            assert_eq!(poses.len(), 600);
            let mut inside = 0;
            for w in poses.windows(2) {
                let dp = (w[1].translation.vector - w[0].translation.vector).norm();
                let da = w[1].rotation.angle_to(&w[0].rotation);
                assert!(dp < 0.06, "seed {seed}: step {dp} m");
                assert!(da < 0.12, "seed {seed}: step {da} rad");
            }
            for p in &poses {
                let t = p.translation.vector;
                assert!(
                    scene.rect_at(t.x, t.y, -0.05).is_some(),
                    "seed {seed}: camera off the plan at {t:?}"
                );
                // Never inside geometry: count poses strictly inside some primitive's bounding box.
                let in_box = scene.bvh.prims.iter().any(|q| {
                    let b = q.aabb();
                    (0..3).all(|a| t[a] > b.min[a] + 0.01 && t[a] < b.max[a] - 0.01)
                });
                inside += in_box as usize;
            }
            assert!(inside <= 6, "seed {seed}: {inside}/600 poses inside geometry");
        }
    }
}
