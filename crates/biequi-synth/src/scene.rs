//! Procedural indoor scenes: a floor plan of one to three axis-aligned rectangles (single room, L-shape,
//! adjoining room behind a door), walls with doors, windows and recesses, floor and ceiling (with beams and
//! lamps), furniture assembled from primitives, and clutter on its surfaces and on the floor.
//!
//! World frame: metres, z up, floor at z = 0. Everything is decided by one `SplitMix64` stream seeded from
//! the scene seed, so a seed is a scene.

use crate::assets::{AssetLibrary, MeshRole};
use crate::bvh::Bvh;
use crate::geom::{Primitive, V3};
use crate::rng::SplitMix64;

/// One rectangle of the floor plan; rectangles with the same `room` are joined without a wall (an L-shape).
#[derive(Clone, Debug, PartialEq)]
pub struct Rect {
    pub x0: f64,
    pub y0: f64,
    pub x1: f64,
    pub y1: f64,
    pub room: usize,
}

impl Rect {
    pub fn contains(&self, x: f64, y: f64, margin: f64) -> bool {
        x >= self.x0 + margin && x <= self.x1 - margin && y >= self.y0 + margin && y <= self.y1 - margin
    }
    fn w(&self) -> f64 {
        self.x1 - self.x0
    }
    fn d(&self) -> f64 {
        self.y1 - self.y0
    }
}

/// A passage between two rectangles: an open boundary (L-shape) or a door.
#[derive(Clone, Debug, PartialEq)]
pub struct Connection {
    pub a: usize,
    pub b: usize,
    /// Centre of the passage on the boundary line (x, y).
    pub centre: [f64; 2],
    /// Unit normal of the boundary pointing from `a` into `b`.
    pub normal: [f64; 2],
}

/// 2-D footprint of a piece of furniture (axis-aligned bounds of its rotated base) or a reserved zone.
#[derive(Clone, Debug, PartialEq)]
pub struct Footprint {
    pub min: [f64; 2],
    pub max: [f64; 2],
    /// Height of the object; 0 for a reserved zone (in front of a door) that only keeps furniture away.
    pub height: f64,
}

/// Catalogue meshes to mix into the procedural rooms.
#[derive(Clone, Copy, Debug)]
pub struct MeshMix<'a> {
    pub lib: &'a AssetLibrary,
    /// Probability that a piece of furniture is a catalogue mesh instead of primitives.
    pub furniture_share: f64,
    /// Probability that a clutter object is a catalogue prop.
    pub prop_share: f64,
}

/// Free floor of a mesh room on a 10 cm grid: a cell is free when the room's floor is below it, walls
/// surround it, and no surface lies over it between 5 cm and 2 m height.
#[derive(Clone, Debug)]
pub struct FreeGrid {
    pub x0: f64,
    pub y0: f64,
    pub cell: f64,
    pub nx: usize,
    pub ny: usize,
    pub free: Vec<bool>,
    /// Cells with geometry between 5 cm and 2 m: things to look at.
    pub occupied: Vec<[f64; 2]>,
}

impl FreeGrid {
    /// Free with every cell within `margin` free too.
    pub fn is_free(&self, x: f64, y: f64, margin: f64) -> bool {
        let r = (margin / self.cell).ceil() as i64;
        let ci = ((x - self.x0) / self.cell).floor() as i64;
        let cj = ((y - self.y0) / self.cell).floor() as i64;
        for dj in -r..=r {
            for di in -r..=r {
                let (i, j) = (ci + di, cj + dj);
                if i < 0
                    || j < 0
                    || i >= self.nx as i64
                    || j >= self.ny as i64
                    || !self.free[j as usize * self.nx + i as usize]
                {
                    return false;
                }
            }
        }
        true
    }

    /// Centres of the free cells.
    pub fn free_cells(&self) -> Vec<[f64; 2]> {
        (0..self.nx * self.ny)
            .filter(|&k| self.free[k])
            .map(|k| {
                [
                    self.x0 + ((k % self.nx) as f64 + 0.5) * self.cell,
                    self.y0 + ((k / self.nx) as f64 + 0.5) * self.cell,
                ]
            })
            .collect()
    }
}

/// A generated scene.
#[derive(Clone, Debug)]
pub struct Scene {
    /// For a whole mesh room: its free floor (then `rects` is its bounding rectangle and is_free uses this).
    pub free_grid: Option<FreeGrid>,
    /// Library indices of the meshes placed in the scene (sorted).
    pub meshes_used: Vec<usize>,
    pub seed: u64,
    /// Ceiling height (m).
    pub height: f64,
    pub rects: Vec<Rect>,
    pub connections: Vec<Connection>,
    pub footprints: Vec<Footprint>,
    pub bvh: Bvh,
}

impl Scene {
    /// Index of the rectangle containing (x, y) at least `margin` from its sides.
    pub fn rect_at(&self, x: f64, y: f64, margin: f64) -> Option<usize> {
        self.rects.iter().position(|r| r.contains(x, y, margin))
    }

    /// True when (x, y) is on the floor plan and at least `margin` from every piece of furniture.
    pub fn is_free(&self, x: f64, y: f64, wall_margin: f64, margin: f64) -> bool {
        if let Some(g) = &self.free_grid {
            return g.is_free(x, y, wall_margin.max(margin));
        }
        self.rect_at(x, y, wall_margin).is_some()
            && self.footprints.iter().all(|f| {
                f.height == 0.0
                    || x < f.min[0] - margin
                    || x > f.max[0] + margin
                    || y < f.min[1] - margin
                    || y > f.max[1] + margin
            })
    }
}

const WALL_T: f64 = 0.15;
const INNER_T: f64 = 0.10;

/// Local frame of a piece of furniture: origin on the floor at the footprint centre, rotated by `th` about z.
/// Local x runs along the width, local +y towards the back (the wall for wall-standing pieces).
#[derive(Clone, Copy, Debug)]
struct Frame2 {
    x: f64,
    y: f64,
    z: f64,
    th: f64,
}

impl Frame2 {
    fn pt(&self, lx: f64, ly: f64) -> (f64, f64) {
        let (s, c) = self.th.sin_cos();
        (self.x + c * lx - s * ly, self.y + s * lx + c * ly)
    }
    fn bx(&self, lo: [f64; 3], hi: [f64; 3]) -> Primitive {
        let (cx, cy) = self.pt((lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5);
        let half = V3::new((hi[0] - lo[0]) * 0.5, (hi[1] - lo[1]) * 0.5, (hi[2] - lo[2]) * 0.5);
        Primitive::obox(V3::new(cx, cy, self.z + (lo[2] + hi[2]) * 0.5), half, self.th)
    }
    fn cyl(&self, lx: f64, ly: f64, lz: f64, r: f64, h: f64) -> Primitive {
        let (cx, cy) = self.pt(lx, ly);
        Primitive::cylinder(V3::new(cx, cy, self.z + lz), r, h)
    }
    fn sph(&self, lx: f64, ly: f64, lz: f64, r: f64) -> Primitive {
        let (cx, cy) = self.pt(lx, ly);
        Primitive::sphere(V3::new(cx, cy, self.z + lz), r)
    }
    fn sub(&self, lx: f64, ly: f64, lz: f64, dth: f64) -> Frame2 {
        let (x, y) = self.pt(lx, ly);
        Frame2 {
            x,
            y,
            z: self.z + lz,
            th: self.th + dth,
        }
    }
    /// Axis-aligned bounds of the local rectangle [-w/2, w/2] × [-d/2, d/2].
    fn footprint(&self, w: f64, d: f64, height: f64) -> Footprint {
        let mut min = [f64::INFINITY; 2];
        let mut max = [f64::NEG_INFINITY; 2];
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let (x, y) = self.pt(sx * w * 0.5, sy * d * 0.5);
            min = [min[0].min(x), min[1].min(y)];
            max = [max[0].max(x), max[1].max(y)];
        }
        Footprint { min, max, height }
    }
}

/// The room-facing face of a wall piece where furniture can stand.
#[derive(Clone, Debug)]
struct WallSpan {
    rect: usize,
    /// Start of the span on the interior face (x, y), unit direction along it, and its length.
    p0: [f64; 2],
    dir: [f64; 2],
    len: f64,
    /// Unit normal pointing into the room.
    inward: [f64; 2],
    /// Tallest piece that fits (below a window sill, or the ceiling).
    max_height: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum OpeningKind {
    Door,
    Window,
    /// An alcove (or a corridor stub behind an exterior door) of the given depth.
    Recess(f64),
}

#[derive(Clone, Copy, Debug)]
struct Opening {
    u0: f64,
    u1: f64,
    z0: f64,
    z1: f64,
    kind: OpeningKind,
}

/// One side of a rectangle: the line `perp = c`, running along axis `along` from `a` to `b`; `s` is the
/// sign of the outward normal along the other axis.
#[derive(Clone, Copy, Debug)]
struct Edge {
    along: usize,
    c: f64,
    a: f64,
    b: f64,
    s: f64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum RoomKind {
    Living,
    Bedroom,
    Kitchen,
    Office,
    Storage,
}

struct Builder<'r> {
    rng: &'r mut SplitMix64,
    mix: Option<MeshMix<'r>>,
    used: std::collections::BTreeSet<usize>,
    furniture_meshes: Vec<usize>,
    prop_meshes: Vec<usize>,
    h: f64,
    rects: Vec<Rect>,
    prims: Vec<Primitive>,
    foot: Vec<Footprint>,
    spans: Vec<WallSpan>,
    connections: Vec<Connection>,
}

/// Build the scene of `seed` from primitives only.
pub fn generate_scene(seed: u64) -> Scene {
    generate_scene_with(seed, None)
}

/// Build the scene of `seed`, with catalogue meshes when `mix` is given (without it the scene is exactly
/// [`generate_scene`]'s).
pub fn generate_scene_with(seed: u64, mix: Option<MeshMix<'_>>) -> Scene {
    let mut rng = SplitMix64::new(crate::rng::child_seed(seed, 0x5CE4E));
    let h = rng.range(2.4, 3.1);
    let mut b = Builder {
        rng: &mut rng,
        mix,
        used: Default::default(),
        furniture_meshes: mix.map_or(Vec::new(), |m| m.lib.with_role(MeshRole::Furniture)),
        prop_meshes: mix.map_or(Vec::new(), |m| m.lib.with_role(MeshRole::Prop)),
        h,
        rects: Vec::new(),
        prims: Vec::new(),
        foot: Vec::new(),
        spans: Vec::new(),
        connections: Vec::new(),
    };
    b.layout();
    b.shell();
    let kinds = [
        RoomKind::Living,
        RoomKind::Bedroom,
        RoomKind::Kitchen,
        RoomKind::Office,
        RoomKind::Storage,
    ];
    let n_rooms = b.rects.iter().map(|r| r.room).max().unwrap_or(0) + 1;
    let room_kinds: Vec<RoomKind> = (0..n_rooms).map(|_| *b.rng.pick(&kinds)).collect();
    for ri in 0..b.rects.len() {
        let kind = room_kinds[b.rects[ri].room];
        b.furnish(ri, kind);
    }
    let Builder {
        prims,
        foot,
        rects,
        connections,
        used,
        ..
    } = b;
    Scene {
        free_grid: None,
        meshes_used: used.into_iter().collect(),
        seed,
        height: h,
        rects,
        connections,
        footprints: foot,
        bvh: Bvh::build(prims),
    }
}

/// A scene made of one whole furnished room of the library (index `mi`, role Room).
pub fn room_scene(seed: u64, lib: &AssetLibrary, mi: usize) -> Scene {
    let m = &lib.meshes[mi];
    let prims: Vec<Primitive> = m
        .triangles
        .iter()
        .map(|t| Primitive::triangle(t[0], t[1], t[2]))
        .collect();
    let bvh = Bvh::build(prims);
    let b = bvh.bounds();
    let cell = 0.1;
    let (x0, y0) = (b.min.x, b.min.y);
    let nx = ((b.max.x - x0) / cell).ceil() as usize + 1;
    let ny = ((b.max.y - y0) / cell).ceil() as usize + 1;
    // Occupied: sample every triangle at ≤ 4 cm and mark the cells of samples between 5 cm and 2 m.
    let mut occ = vec![false; nx * ny];
    for t in &m.triangles {
        let (e1, e2) = (t[1] - t[0], t[2] - t[0]);
        let (lo, hi) = (t[0].z.min(t[1].z).min(t[2].z), t[0].z.max(t[1].z).max(t[2].z));
        if hi < 0.05 || lo > 2.0 {
            continue;
        }
        let n = ((e1.norm().max(e2.norm()) / 0.04).ceil() as usize).max(1);
        for a in 0..=n {
            for c in 0..=(n - a) {
                let p = t[0] + e1 * (a as f64 / n as f64) + e2 * (c as f64 / n as f64);
                if p.z < 0.05 || p.z > 2.0 {
                    continue;
                }
                let i = ((p.x - x0) / cell).floor() as usize;
                let j = ((p.y - y0) / cell).floor() as usize;
                if i < nx && j < ny {
                    occ[j * nx + i] = true;
                }
            }
        }
    }
    let mut free = vec![false; nx * ny];
    let mut occupied = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let (x, y) = (x0 + (i as f64 + 0.5) * cell, y0 + (j as f64 + 0.5) * cell);
            if occ[j * nx + i] {
                occupied.push([x, y]);
                continue;
            }
            let o = V3::new(x, y, 1.0);
            let down = bvh.intersect(
                &crate::geom::Ray {
                    o,
                    d: V3::new(0.0, 0.0, -1.0),
                },
                1e-6,
                2.0,
            );
            let floor = down.is_some_and(|h| h.t > 0.9 && h.t < 1.1);
            // Enclosed: eight horizontal rays at 1.2 m all meet something within 25 m.
            let enclosed = (0..8).all(|k| {
                let a = k as f64 * std::f64::consts::FRAC_PI_4;
                let d = V3::new(a.cos(), a.sin(), 0.0);
                bvh.intersect(
                    &crate::geom::Ray {
                        o: V3::new(x, y, 1.2),
                        d,
                    },
                    1e-6,
                    25.0,
                )
                .is_some()
            });
            free[j * nx + i] = floor && enclosed;
        }
    }
    let grid = FreeGrid {
        x0,
        y0,
        cell,
        nx,
        ny,
        free,
        occupied,
    };
    Scene {
        free_grid: Some(grid),
        meshes_used: vec![mi],
        seed,
        height: b.max.z,
        rects: vec![Rect {
            x0: b.min.x,
            y0: b.min.y,
            x1: b.max.x,
            y1: b.max.y,
            room: 0,
        }],
        connections: Vec::new(),
        footprints: Vec::new(),
        bvh,
    }
}

impl<'r> Builder<'r> {
    fn layout(&mut self) {
        let r = &mut *self.rng;
        let w = r.range(3.0, 7.0);
        let d = r.range(3.0, 6.0);
        self.rects.push(Rect {
            x0: 0.0,
            y0: 0.0,
            x1: w,
            y1: d,
            room: 0,
        });
        if r.chance(0.45) {
            // L-shape: a wing on the +x side, flush with the bottom or the top wall.
            let w2 = r.range(1.6, 3.2);
            let d2 = r.range(1.6, (d - 0.6).min(3.5));
            let (y0, y1) = if r.chance(0.5) { (0.0, d2) } else { (d - d2, d) };
            self.rects.push(Rect {
                x0: w,
                y0,
                x1: w + w2,
                y1,
                room: 0,
            });
        }
        if r.chance(0.5) {
            // Adjoining room on the +y side, behind an interior wall with a door.
            let w3 = r.range(2.5, 5.0).min(w);
            let xa = r.range(0.0, (w - w3).max(0.0));
            let d3 = r.range(2.5, 4.5);
            self.rects.push(Rect {
                x0: xa,
                y0: d,
                x1: xa + w3,
                y1: d + d3,
                room: 1,
            });
        }
    }

    fn edges(&self, ri: usize) -> [Edge; 4] {
        let r = &self.rects[ri];
        [
            Edge {
                along: 0,
                c: r.y0,
                a: r.x0,
                b: r.x1,
                s: -1.0,
            },
            Edge {
                along: 0,
                c: r.y1,
                a: r.x0,
                b: r.x1,
                s: 1.0,
            },
            Edge {
                along: 1,
                c: r.x0,
                a: r.y0,
                b: r.y1,
                s: -1.0,
            },
            Edge {
                along: 1,
                c: r.x1,
                a: r.y0,
                b: r.y1,
                s: 1.0,
            },
        ]
    }

    fn inside_any(&self, x: f64, y: f64) -> bool {
        self.rects.iter().any(|r| r.contains(x, y, 0.0))
    }

    /// A passage between rectangles `a` and `b`, recorded in both directions (`normal` points into `b`).
    fn connect(&mut self, a: usize, b: usize, centre: [f64; 2], normal: [f64; 2]) {
        self.connections.push(Connection { a, b, centre, normal });
        self.connections.push(Connection {
            a: b,
            b: a,
            centre,
            normal: [-normal[0], -normal[1]],
        });
    }

    /// World point of (along u, perpendicular p) for an edge's axis.
    fn xy(along: usize, u: f64, p: f64) -> (f64, f64) {
        if along == 0 {
            (u, p)
        } else {
            (p, u)
        }
    }

    fn push_box2(&mut self, along: usize, u: [f64; 2], p: [f64; 2], z: [f64; 2]) {
        if u[1] - u[0] < 1e-6 || z[1] - z[0] < 1e-6 {
            return;
        }
        let (x0, y0) = Self::xy(along, u[0], p[0].min(p[1]));
        let (x1, y1) = Self::xy(along, u[1], p[0].max(p[1]));
        self.prims.push(Primitive::aabox(
            V3::new(x0.min(x1), y0.min(y1), z[0]),
            V3::new(x0.max(x1), y0.max(y1), z[1]),
        ));
    }

    /// Walls, floors, ceilings, openings and fixtures.
    fn shell(&mut self) {
        let h = self.h;
        // Floors and ceilings.
        for r in self.rects.clone() {
            self.prims.push(Primitive::aabox(
                V3::new(r.x0 - 0.2, r.y0 - 0.2, -0.1),
                V3::new(r.x1 + 0.2, r.y1 + 0.2, 0.0),
            ));
            self.prims.push(Primitive::aabox(
                V3::new(r.x0 - 0.2, r.y0 - 0.2, h),
                V3::new(r.x1 + 0.2, r.y1 + 0.2, h + 0.1),
            ));
        }
        let baseboards = self.rng.chance(0.7);
        let mut n_windows = 0;
        let mut n_recess = 0;
        let mut ext_door = false;
        for ri in 0..self.rects.len() {
            for e in self.edges(ri) {
                // Split the edge into parts shared with another rectangle and exterior parts.
                let mut shared: Vec<(f64, f64, usize)> = Vec::new();
                for qi in 0..self.rects.len() {
                    if qi == ri {
                        continue;
                    }
                    for f in self.edges(qi) {
                        if f.along == e.along && (f.c - e.c).abs() < 1e-9 && f.s == -e.s {
                            let lo = e.a.max(f.a);
                            let hi = e.b.min(f.b);
                            if hi - lo > 1e-6 {
                                shared.push((lo, hi, qi));
                            }
                        }
                    }
                }
                shared.sort_by(|x, y| x.0.partial_cmp(&y.0).unwrap());
                let mut exterior: Vec<(f64, f64)> = Vec::new();
                let mut u = e.a;
                for &(lo, hi, _) in &shared {
                    if lo > u + 1e-6 {
                        exterior.push((u, lo));
                    }
                    u = u.max(hi);
                }
                if e.b > u + 1e-6 {
                    exterior.push((u, e.b));
                }
                for &(lo, hi, qi) in &shared {
                    let (cx, cy) = Self::xy(e.along, (lo + hi) * 0.5, e.c);
                    let mut n = [0.0; 2];
                    n[1 - e.along] = e.s;
                    if self.rects[qi].room == self.rects[ri].room {
                        if ri < qi {
                            self.connect(ri, qi, [cx, cy], n);
                        }
                        continue;
                    }
                    if ri > qi {
                        continue; // the lower index builds the shared wall
                    }
                    let dw = self.rng.range(0.8, 1.0).min(hi - lo - 0.3);
                    let u0 = self.rng.range(lo + 0.15, hi - 0.15 - dw);
                    let dh = self.rng.range(2.0, 2.15).min(h - 0.1);
                    let door = Opening {
                        u0,
                        u1: u0 + dw,
                        z0: 0.0,
                        z1: dh,
                        kind: OpeningKind::Door,
                    };
                    let (dx, dy) = Self::xy(e.along, u0 + dw * 0.5, e.c);
                    self.connect(ri, qi, [dx, dy], n);
                    // Keep furniture out of the swing zone on both sides.
                    let (ax, ay) = Self::xy(e.along, u0 - 0.1, e.c - 0.9);
                    let (bx, by) = Self::xy(e.along, u0 + dw + 0.1, e.c + 0.9);
                    self.foot.push(Footprint {
                        min: [ax.min(bx), ay.min(by)],
                        max: [ax.max(bx), ay.max(by)],
                        height: 0.0,
                    });
                    let p = [e.c - INNER_T * 0.5, e.c + INNER_T * 0.5];
                    self.wall(e, lo, hi, 0.0, 0.0, p, &[door], false);
                    // Furniture spans on both faces of the interior wall.
                    for (side, rect, face) in [
                        (e.s, ri, e.c - e.s * INNER_T * 0.5),
                        (-e.s, qi, e.c + e.s * INNER_T * 0.5),
                    ] {
                        self.add_span(rect, e.along, face, side, lo, u0, h);
                        self.add_span(rect, e.along, face, side, u0 + dw, hi, h);
                    }
                }
                for (lo, hi) in exterior {
                    // Extend past the rectangle's corner when the corner is outside the plan, closing it.
                    let (axo, ayo) = Self::xy(e.along, lo - WALL_T * 0.5, e.c + e.s * WALL_T * 0.5);
                    let (bxo, byo) = Self::xy(e.along, hi + WALL_T * 0.5, e.c + e.s * WALL_T * 0.5);
                    let ext_a = if !self.inside_any(axo, ayo) { WALL_T } else { 0.0 };
                    let ext_b = if !self.inside_any(bxo, byo) { WALL_T } else { 0.0 };
                    let mut ops: Vec<Opening> = Vec::new();
                    let len = hi - lo;
                    let try_add =
                        |rng: &mut SplitMix64, w: f64, z0: f64, z1: f64, kind: OpeningKind, ops: &mut Vec<Opening>| {
                            if len < w + 0.5 {
                                return false;
                            }
                            for _ in 0..8 {
                                let u0 = rng.range(lo + 0.25, hi - 0.25 - w);
                                if ops.iter().all(|o| u0 > o.u1 + 0.3 || u0 + w < o.u0 - 0.3) {
                                    ops.push(Opening {
                                        u0,
                                        u1: u0 + w,
                                        z0,
                                        z1,
                                        kind,
                                    });
                                    return true;
                                }
                            }
                            false
                        };
                    if !ext_door && self.rng.chance(0.35) {
                        let w = self.rng.range(0.8, 1.0);
                        let z1 = self.rng.range(2.0, 2.15).min(h - 0.1);
                        let depth = self.rng.range(0.8, 1.6);
                        ext_door = try_add(self.rng, w, 0.0, z1, OpeningKind::Recess(depth), &mut ops);
                    }
                    if n_recess < 1 && self.rng.chance(0.2) {
                        let w = self.rng.range(0.8, 2.0);
                        let z1 = if self.rng.chance(0.5) {
                            h
                        } else {
                            self.rng.range(2.0, h - 0.1)
                        };
                        let depth = self.rng.range(0.3, 0.8);
                        if try_add(self.rng, w, 0.0, z1, OpeningKind::Recess(depth), &mut ops) {
                            n_recess += 1;
                        }
                    }
                    let mut k = 0;
                    while n_windows < 4 && k < 2 && self.rng.chance(0.45) {
                        let w = self.rng.range(0.6, 1.8);
                        let z0 = self.rng.range(0.7, 1.0);
                        let z1 = self.rng.range(1.9, 2.3).min(h - 0.15);
                        if try_add(self.rng, w, z0, z1, OpeningKind::Window, &mut ops) {
                            n_windows += 1;
                        }
                        k += 1;
                    }
                    ops.sort_by(|x, y| x.u0.partial_cmp(&y.u0).unwrap());
                    let p = [e.c, e.c + e.s * WALL_T];
                    self.wall(e, lo, hi, ext_a, ext_b, p, &ops, baseboards);
                    // Furniture spans between floor-reaching openings (below windows limited to the sill).
                    let mut u = lo;
                    for o in &ops {
                        match o.kind {
                            OpeningKind::Window => {
                                self.add_span(ri, e.along, e.c, -e.s, u, o.u0, h);
                                self.add_span(ri, e.along, e.c, -e.s, o.u0, o.u1, o.z0 - 0.05);
                            }
                            _ => {
                                self.add_span(ri, e.along, e.c, -e.s, u, o.u0, h);
                                if o.kind != OpeningKind::Door {
                                    let (ax, ay) = Self::xy(e.along, o.u0 - 0.1, e.c);
                                    let (bx, by) = Self::xy(e.along, o.u1 + 0.1, e.c - e.s * 0.9);
                                    self.foot.push(Footprint {
                                        min: [ax.min(bx), ay.min(by)],
                                        max: [ax.max(bx), ay.max(by)],
                                        height: 0.0,
                                    });
                                }
                            }
                        }
                        u = o.u1;
                    }
                    self.add_span(ri, e.along, e.c, -e.s, u, hi, h);
                }
            }
        }
        // Ceiling beams, lamps and pillars.
        for ri in 0..self.rects.len() {
            let r = self.rects[ri].clone();
            if self.rng.chance(0.25) {
                let bw = self.rng.range(0.2, 0.35);
                let bd = self.rng.range(0.15, 0.35);
                if self.rng.chance(0.5) {
                    let y = self.rng.range(r.y0 + 0.5, r.y1 - 0.5);
                    self.prims.push(Primitive::aabox(
                        V3::new(r.x0, y - bw / 2.0, h - bd),
                        V3::new(r.x1, y + bw / 2.0, h),
                    ));
                } else {
                    let x = self.rng.range(r.x0 + 0.5, r.x1 - 0.5);
                    self.prims.push(Primitive::aabox(
                        V3::new(x - bw / 2.0, r.y0, h - bd),
                        V3::new(x + bw / 2.0, r.y1, h),
                    ));
                }
            }
            if self.rng.chance(0.6) {
                let (x, y) = (r.x0 + r.w() * 0.5, r.y0 + r.d() * 0.5);
                let drop = self.rng.range(0.05, 0.6);
                let rad = self.rng.range(0.15, 0.3);
                self.prims
                    .push(Primitive::cylinder(V3::new(x, y, h - drop), 0.008, drop));
                self.prims
                    .push(Primitive::cylinder(V3::new(x, y, h - drop - 0.12), rad, 0.12));
            }
            if self.rng.chance(0.2) {
                let s = self.rng.range(0.25, 0.45);
                let x = if self.rng.chance(0.5) { r.x0 } else { r.x1 - s };
                let y = if self.rng.chance(0.5) { r.y0 } else { r.y1 - s };
                self.prims
                    .push(Primitive::aabox(V3::new(x, y, 0.0), V3::new(x + s, y + s, h)));
                self.foot.push(Footprint {
                    min: [x, y],
                    max: [x + s, y + s],
                    height: h,
                });
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn add_span(&mut self, rect: usize, along: usize, face: f64, inward_sign: f64, lo: f64, hi: f64, max_height: f64) {
        if hi - lo < 0.4 || max_height < 0.3 {
            return;
        }
        let (x0, y0) = Self::xy(along, lo, face);
        let mut dir = [0.0; 2];
        dir[along] = 1.0;
        let mut inward = [0.0; 2];
        inward[1 - along] = inward_sign;
        self.spans.push(WallSpan {
            rect,
            p0: [x0, y0],
            dir,
            len: hi - lo,
            inward,
            max_height,
        });
    }

    /// A wall piece from `lo - ext_a` to `hi + ext_b` between perpendicular coordinates `p`, with openings.
    #[allow(clippy::too_many_arguments)]
    fn wall(
        &mut self,
        e: Edge,
        lo: f64,
        hi: f64,
        ext_a: f64,
        ext_b: f64,
        p: [f64; 2],
        ops: &[Opening],
        baseboard: bool,
    ) {
        let h = self.h;
        let mut u = lo - ext_a;
        let bb = [e.c, e.c - e.s * 0.012];
        for o in ops {
            self.push_box2(e.along, [u, o.u0], p, [0.0, h]);
            if baseboard {
                self.push_box2(e.along, [u.max(lo), o.u0], bb, [0.0, 0.08]);
            }
            self.push_box2(e.along, [o.u0, o.u1], p, [0.0, o.z0]);
            self.push_box2(e.along, [o.u0, o.u1], p, [o.z1, h]);
            match o.kind {
                OpeningKind::Window => {
                    // Sill, and often a radiator below it.
                    self.push_box2(
                        e.along,
                        [o.u0 - 0.05, o.u1 + 0.05],
                        [e.c - e.s * 0.05, e.c + e.s * 0.02],
                        [o.z0 - 0.03, o.z0],
                    );
                    if baseboard {
                        self.push_box2(e.along, [o.u0, o.u1], bb, [0.0, 0.08]);
                    }
                    if self.rng.chance(0.5) && o.z0 > 0.6 {
                        let rz1 = o.z0 - self.rng.range(0.1, 0.2);
                        let m = (o.u1 - o.u0) * 0.1;
                        self.push_box2(
                            e.along,
                            [o.u0 + m, o.u1 - m],
                            [e.c - e.s * 0.04, e.c - e.s * 0.12],
                            [0.15, rz1],
                        );
                    }
                }
                OpeningKind::Recess(depth) => {
                    let back = e.c + e.s * (WALL_T + depth);
                    let pin = e.c + e.s * WALL_T;
                    // Back wall, side walls, floor and ceiling of the alcove.
                    self.push_box2(
                        e.along,
                        [o.u0 - WALL_T, o.u1 + WALL_T],
                        [back, back + e.s * WALL_T],
                        [0.0, h],
                    );
                    self.push_box2(e.along, [o.u0 - WALL_T, o.u0], [pin, back], [0.0, h]);
                    self.push_box2(e.along, [o.u1, o.u1 + WALL_T], [pin, back], [0.0, h]);
                    self.push_box2(e.along, [o.u0, o.u1], [e.c, back], [-0.1, 0.0]);
                    self.push_box2(e.along, [o.u0, o.u1], [e.c, back], [o.z1, o.z1 + 0.05]);
                }
                OpeningKind::Door => {}
            }
            u = o.u1;
        }
        self.push_box2(e.along, [u, hi + ext_b], p, [0.0, h]);
        if baseboard {
            self.push_box2(e.along, [u, hi], bb, [0.0, 0.08]);
        }
    }

    fn inside_plan(&self, f: &Footprint) -> bool {
        [
            (f.min[0], f.min[1]),
            (f.max[0], f.min[1]),
            (f.min[0], f.max[1]),
            (f.max[0], f.max[1]),
        ]
        .iter()
        .all(|&(x, y)| self.rects.iter().any(|r| r.contains(x, y, -1e-9)))
    }

    fn collides(&self, f: &Footprint, margin: f64) -> bool {
        self.foot.iter().any(|g| {
            f.min[0] < g.max[0] + margin
                && f.max[0] > g.min[0] - margin
                && f.min[1] < g.max[1] + margin
                && f.max[1] > g.min[1] - margin
        })
    }

    /// A frame with its back against a random wall span of rectangle `ri`, for a piece w × d × height.
    fn place_at_wall(&mut self, ri: usize, w: f64, d: f64, height: f64) -> Option<Frame2> {
        let cands: Vec<usize> = (0..self.spans.len())
            .filter(|&k| self.spans[k].rect == ri && self.spans[k].len >= w + 0.1 && self.spans[k].max_height >= height)
            .collect();
        if cands.is_empty() {
            return None;
        }
        for _ in 0..12 {
            let s = self.spans[*self.rng.pick(&cands)].clone();
            let u = self.rng.range(0.05, s.len - w - 0.05) + w * 0.5;
            let gap = self.rng.range(0.0, 0.04) + 0.005;
            let x = s.p0[0] + s.dir[0] * u + s.inward[0] * (gap + d * 0.5);
            let y = s.p0[1] + s.dir[1] * u + s.inward[1] * (gap + d * 0.5);
            let th = s.inward[0].atan2(-s.inward[1]);
            let fr = Frame2 { x, y, z: 0.0, th };
            let f = fr.footprint(w, d, height);
            if self.inside_plan(&f) && !self.collides(&f, 0.03) {
                self.foot.push(f);
                return Some(fr);
            }
        }
        None
    }

    /// A free-standing frame in rectangle `ri`, at least `margin` from other furniture.
    fn place_free(&mut self, ri: usize, w: f64, d: f64, height: f64, margin: f64, any_yaw: bool) -> Option<Frame2> {
        let r = self.rects[ri].clone();
        let ext = 0.5 * (w * w + d * d).sqrt();
        for _ in 0..16 {
            let x = self.rng.range(r.x0 + 0.2, r.x1 - 0.2);
            let y = self.rng.range(r.y0 + 0.2, r.y1 - 0.2);
            let th = if any_yaw {
                self.rng.range(0.0, std::f64::consts::TAU)
            } else {
                (self.rng.int(0, 3) as f64) * std::f64::consts::FRAC_PI_2 + self.rng.range(-0.15, 0.15)
            };
            let fr = Frame2 { x, y, z: 0.0, th };
            let f = fr.footprint(w, d, height);
            let _ = ext;
            if self.inside_plan(&f) && !self.collides(&f, margin) {
                self.foot.push(f);
                return Some(fr);
            }
        }
        None
    }

    fn furnish(&mut self, ri: usize, kind: RoomKind) {
        let r = self.rects[ri].clone();
        let area = r.w() * r.d();
        let n_main = ((area / 3.5).round() as i64).clamp(1, 8);
        use RoomKind::*;
        let main: &[fn(&mut Self, usize)] = match kind {
            Living => &[
                Self::sofa,
                Self::table_with_chairs,
                Self::shelf,
                Self::tv_stand,
                Self::cabinet,
                Self::lamp,
            ],
            Bedroom => &[Self::bed, Self::cabinet, Self::desk, Self::shelf, Self::tall_cabinet],
            Kitchen => &[
                Self::counter,
                Self::table_with_chairs,
                Self::cabinet,
                Self::tall_cabinet,
            ],
            Office => &[
                Self::desk,
                Self::desk,
                Self::shelf,
                Self::cabinet,
                Self::table_with_chairs,
            ],
            Storage => &[
                Self::shelf,
                Self::shelf,
                Self::box_stack,
                Self::tall_cabinet,
                Self::box_stack,
            ],
        };
        // The first item of each list anchors the room; the rest are drawn at random.
        if !((ri > 0 && self.rects[ri].room == 0 && self.rects.len() > 1 && self.rng.chance(0.5))
            || self.mesh_furniture(ri))
        {
            main[0](self, ri);
        }
        for _ in 0..n_main {
            let f = *self.rng.pick(main);
            if !self.mesh_furniture(ri) {
                f(self, ri);
            }
        }
        let n_small = self.rng.int(2, 6);
        for _ in 0..n_small {
            let f = *self.rng.pick(&[
                Self::box_stack as fn(&mut Self, usize),
                Self::bin,
                Self::plant,
                Self::chair_free,
                Self::floor_clutter,
            ]);
            f(self, ri);
        }
        if self.rng.chance(0.7) {
            self.wall_decor(ri);
        }
    }

    // ---- catalogue meshes ------------------------------------------------------------------------------

    /// Adds mesh `mi`, scaled by `scale` and turned by `quarter` · 90° in frame `fr`.
    fn add_mesh(&mut self, fr: &Frame2, mi: usize, scale: f64, quarter: i64) {
        let lib = self.mix.expect("meshes need a library").lib;
        let th = fr.th + quarter as f64 * std::f64::consts::FRAC_PI_2;
        let (sn, cs) = th.sin_cos();
        let place = |v: &V3| {
            V3::new(
                fr.x + scale * (cs * v.x - sn * v.y),
                fr.y + scale * (sn * v.x + cs * v.y),
                fr.z + scale * v.z,
            )
        };
        for t in &lib.meshes[mi].triangles {
            self.prims
                .push(Primitive::triangle(place(&t[0]), place(&t[1]), place(&t[2])));
        }
        self.used.insert(mi);
    }

    /// With probability `furniture_share`, places a catalogue piece of furniture (against a wall or free,
    /// a quarter turn at random, scaled 0.9–1.1) and returns true; false leaves the slot to primitives.
    fn mesh_furniture(&mut self, ri: usize) -> bool {
        let Some(mix) = self.mix else { return false };
        if self.furniture_meshes.is_empty() || !self.rng.chance(mix.furniture_share) {
            return false;
        }
        let mi = *self.rng.pick(&self.furniture_meshes.clone());
        let scale = self.rng.range(0.9, 1.1);
        let quarter = self.rng.int(0, 3);
        let size = mix.lib.meshes[mi].size * scale;
        let (w, d) = if quarter % 2 == 0 {
            (size.x, size.y)
        } else {
            (size.y, size.x)
        };
        let fr = if self.rng.chance(0.6) {
            self.place_at_wall(ri, w, d, size.z)
        } else {
            self.place_free(ri, w, d, size.z, 0.3, false)
        };
        if let Some(fr) = fr {
            self.add_mesh(&fr, mi, scale, quarter);
        }
        true
    }

    /// With probability `prop_share`, a catalogue prop at `c` (at most `max_w` across); true if placed.
    fn mesh_prop(&mut self, c: &Frame2, max_w: f64) -> bool {
        let Some(mix) = self.mix else { return false };
        if self.prop_meshes.is_empty() || !self.rng.chance(mix.prop_share) {
            return false;
        }
        let fits: Vec<usize> = self
            .prop_meshes
            .iter()
            .copied()
            .filter(|&i| mix.lib.meshes[i].size.x.max(mix.lib.meshes[i].size.y) <= max_w)
            .collect();
        if fits.is_empty() {
            return false;
        }
        let mi = *self.rng.pick(&fits);
        let scale = self.rng.range(0.9, 1.1);
        self.add_mesh(c, mi, scale, 0);
        true
    }

    // ---- furniture -------------------------------------------------------------------------------------

    fn legs(&mut self, fr: &Frame2, w: f64, d: f64, h: f64, inset: f64, round: bool) {
        let t = 0.045;
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            let lx = sx * (w * 0.5 - inset);
            let ly = sy * (d * 0.5 - inset);
            if round {
                self.prims.push(fr.cyl(lx, ly, 0.0, t * 0.5, h));
            } else {
                self.prims
                    .push(fr.bx([lx - t / 2.0, ly - t / 2.0, 0.0], [lx + t / 2.0, ly + t / 2.0, h]));
            }
        }
    }

    fn table_with_chairs(&mut self, ri: usize) {
        let round = self.rng.chance(0.3);
        let (w, d) = if round {
            let r = self.rng.range(0.4, 0.6);
            (2.0 * r, 2.0 * r)
        } else {
            (self.rng.range(0.8, 1.8), self.rng.range(0.6, 1.0))
        };
        let h = self.rng.range(0.72, 0.78);
        // Reserve room for chairs around the table.
        let Some(fr) = self.place_free(ri, w + 1.0, d + 1.0, h, 0.2, false) else {
            return;
        };
        let tt = self.rng.range(0.025, 0.05);
        if round {
            self.prims.push(fr.cyl(0.0, 0.0, h - tt, w * 0.5, tt));
            self.prims.push(fr.cyl(0.0, 0.0, 0.0, 0.05, h - tt));
            self.prims.push(fr.cyl(0.0, 0.0, 0.0, 0.25, 0.03));
        } else {
            self.prims
                .push(fr.bx([-w / 2.0, -d / 2.0, h - tt], [w / 2.0, d / 2.0, h]));
            let roundl = self.rng.chance(0.4);
            self.legs(&fr, w, d, h - tt, 0.06, roundl);
        }
        self.clutter_on(&fr, w * 0.8, d * 0.8, h, 4);
        let n_ch = self.rng.int(0, 4);
        let sides = [
            (0.0, -(d / 2.0 + 0.3), 0.0),
            (0.0, d / 2.0 + 0.3, std::f64::consts::PI),
            (-(w / 2.0 + 0.3), 0.0, -std::f64::consts::FRAC_PI_2),
            (w / 2.0 + 0.3, 0.0, std::f64::consts::FRAC_PI_2),
        ];
        for &(lx, ly, dth) in sides.iter().take(n_ch as usize) {
            // Chairs face the table: their back (local +y) points away from it.
            let jitter = self.rng.range(-0.25, 0.25);
            let c = fr.sub(
                lx + self.rng.range(-0.1, 0.1),
                ly,
                0.0,
                dth + std::f64::consts::PI + jitter,
            );
            self.chair(&c);
        }
    }

    fn chair(&mut self, fr: &Frame2) {
        let s = self.rng.range(0.4, 0.48);
        let sh = self.rng.range(0.43, 0.48);
        let t = 0.035;
        self.prims
            .push(fr.bx([-s / 2.0, -s / 2.0, sh - t], [s / 2.0, s / 2.0, sh]));
        let round = self.rng.chance(0.5);
        self.legs(fr, s, s, sh - t, 0.03, round);
        let bh = self.rng.range(0.3, 0.5);
        self.prims
            .push(fr.bx([-s / 2.0, s / 2.0 - 0.03, sh], [s / 2.0, s / 2.0, sh + bh]));
    }

    fn chair_free(&mut self, ri: usize) {
        if let Some(fr) = self.place_free(ri, 0.5, 0.5, 0.9, 0.15, true) {
            self.chair(&fr);
        }
    }

    fn shelf(&mut self, ri: usize) {
        let w = self.rng.range(0.6, 1.6);
        let d = self.rng.range(0.25, 0.4);
        let h = self.rng.range(0.8, 2.1);
        let Some(fr) = self.place_at_wall(ri, w, d, h) else {
            return;
        };
        let t = 0.02;
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0, 0.0], [-w / 2.0 + t, d / 2.0, h]));
        self.prims
            .push(fr.bx([w / 2.0 - t, -d / 2.0, 0.0], [w / 2.0, d / 2.0, h]));
        self.prims
            .push(fr.bx([-w / 2.0, d / 2.0 - 0.01, 0.0], [w / 2.0, d / 2.0, h]));
        let n = ((h / 0.35) as i64).max(2);
        let step = h / n as f64;
        for k in 0..=n {
            let z = (k as f64 * step).min(h - t);
            self.prims
                .push(fr.bx([-w / 2.0 + t, -d / 2.0, z], [w / 2.0 - t, d / 2.0 - 0.01, z + t]));
            if k < n {
                self.books(&fr, -w / 2.0 + t, w / 2.0 - t, d, z + t, step - t - 0.02);
            }
        }
    }

    /// A row of books (and the odd box) on a shelf board from `x0` to `x1` at height `z`.
    fn books(&mut self, fr: &Frame2, x0: f64, x1: f64, d: f64, z: f64, max_h: f64) {
        if max_h < 0.1 {
            return;
        }
        let mut x = x0 + self.rng.range(0.0, 0.1);
        let fill = self.rng.range(0.2, 0.95);
        while x < x1 - 0.03 {
            if !self.rng.chance(fill) {
                x += self.rng.range(0.05, 0.25);
                continue;
            }
            let bw = self.rng.range(0.015, 0.06);
            let bh = self.rng.range(0.5, 0.95) * max_h;
            let bd = self.rng.range(0.6, 0.95) * (d - 0.02);
            if x + bw > x1 {
                break;
            }
            let yb = d / 2.0 - 0.01;
            self.prims.push(fr.bx([x, yb - bd, z], [x + bw, yb, z + bh]));
            x += bw
                + if self.rng.chance(0.2) {
                    self.rng.range(0.005, 0.05)
                } else {
                    0.001
                };
        }
    }

    fn sofa(&mut self, ri: usize) {
        let w = self.rng.range(1.5, 2.4);
        let d = self.rng.range(0.8, 1.0);
        let Some(fr) = self.place_at_wall(ri, w, d, 0.9) else {
            return;
        };
        let base = self.rng.range(0.35, 0.45);
        let bt = self.rng.range(0.15, 0.25);
        let aw = self.rng.range(0.12, 0.25);
        let bh = self.rng.range(0.75, 0.9);
        let ah = self.rng.range(0.55, 0.65);
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0, 0.08], [w / 2.0, d / 2.0, base]));
        self.prims
            .push(fr.bx([-w / 2.0, d / 2.0 - bt, base], [w / 2.0, d / 2.0, bh]));
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0, base], [-w / 2.0 + aw, d / 2.0 - bt, ah]));
        self.prims
            .push(fr.bx([w / 2.0 - aw, -d / 2.0, base], [w / 2.0, d / 2.0 - bt, ah]));
        self.legs(&fr, w, d, 0.08, 0.05, true);
        let n = self.rng.int(2, 3);
        let cw = (w - 2.0 * aw) / n as f64;
        for k in 0..n {
            let x = -w / 2.0 + aw + k as f64 * cw;
            self.prims.push(fr.bx(
                [x + 0.01, -d / 2.0 + 0.02, base],
                [x + cw - 0.01, d / 2.0 - bt, base + 0.1],
            ));
        }
        if self.rng.chance(0.6) {
            let x = self.rng.range(-w / 2.0 + aw + 0.1, w / 2.0 - aw - 0.5);
            self.prims.push(
                fr.sub(x + 0.2, d / 2.0 - bt - 0.1, base + 0.1, self.rng.range(-0.3, 0.3))
                    .bx([-0.2, -0.06, 0.0], [0.2, 0.06, 0.35]),
            );
        }
        // A coffee table in front, sometimes.
        if self.rng.chance(0.5) {
            let tw = self.rng.range(0.8, 1.2);
            let td = self.rng.range(0.45, 0.6);
            let c = fr.sub(0.0, -d / 2.0 - 0.35 - td / 2.0, 0.0, 0.0);
            let f = c.footprint(tw, td, 0.45);
            if self.inside_plan(&f) && !self.collides(&f, 0.05) {
                self.foot.push(f);
                let th = self.rng.range(0.35, 0.45);
                self.prims
                    .push(c.bx([-tw / 2.0, -td / 2.0, th - 0.04], [tw / 2.0, td / 2.0, th]));
                self.legs(&c, tw, td, th - 0.04, 0.04, false);
                self.clutter_on(&c, tw * 0.8, td * 0.8, th, 3);
            }
        }
    }

    fn bed(&mut self, ri: usize) {
        let w = *self.rng.pick(&[0.9, 1.2, 1.4, 1.6, 1.8]) + 0.1;
        let l = self.rng.range(2.0, 2.2);
        let Some(fr) = self.place_at_wall(ri, w, l, 1.2) else {
            return;
        };
        let fh = self.rng.range(0.2, 0.35);
        let mh = self.rng.range(0.18, 0.25);
        self.prims
            .push(fr.bx([-w / 2.0, -l / 2.0, 0.05], [w / 2.0, l / 2.0, fh]));
        self.legs(&fr, w, l, 0.05, 0.05, false);
        self.prims.push(fr.bx(
            [-w / 2.0 + 0.03, -l / 2.0 + 0.03, fh],
            [w / 2.0 - 0.03, l / 2.0 - 0.08, fh + mh],
        ));
        let hb = self.rng.range(0.9, 1.2);
        self.prims
            .push(fr.bx([-w / 2.0, l / 2.0 - 0.06, 0.0], [w / 2.0, l / 2.0, hb]));
        // Duvet over most of the mattress, pillows at the head.
        self.prims.push(fr.bx(
            [-w / 2.0 + 0.01, -l / 2.0 + 0.01, fh + mh],
            [w / 2.0 - 0.01, l / 2.0 - 0.5, fh + mh + 0.06],
        ));
        let np = if w > 1.3 { 2 } else { 1 };
        for k in 0..np {
            let pw = (w - 0.2) / np as f64;
            let x = -w / 2.0 + 0.1 + k as f64 * pw;
            self.prims.push(fr.bx(
                [x + 0.03, l / 2.0 - 0.45, fh + mh],
                [x + pw - 0.03, l / 2.0 - 0.12, fh + mh + 0.13],
            ));
        }
        // Nightstand beside the head.
        let side = if self.rng.chance(0.5) { 1.0 } else { -1.0 };
        let c = fr.sub(side * (w / 2.0 + 0.3), l / 2.0 - 0.25, 0.0, 0.0);
        let f = c.footprint(0.45, 0.4, 0.55);
        if self.inside_plan(&f) && !self.collides(&f, 0.02) {
            self.foot.push(f);
            self.prims.push(c.bx([-0.22, -0.2, 0.0], [0.22, 0.2, 0.55]));
            self.prims.push(c.bx([-0.2, -0.21, 0.3], [0.2, -0.2, 0.5]));
            self.clutter_on(&c, 0.35, 0.3, 0.55, 2);
        }
    }

    fn cabinet_body(&mut self, fr: &Frame2, w: f64, d: f64, h: f64, z0: f64) {
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0 + 0.02, z0], [w / 2.0, d / 2.0, z0 + h]));
        let nd = ((w / 0.5).round() as i64).max(1);
        let dw = w / nd as f64;
        let drawers = self.rng.chance(0.4);
        for k in 0..nd {
            let x = -w / 2.0 + k as f64 * dw;
            if drawers {
                let nr = ((h / 0.25) as i64).clamp(1, 5);
                let rh = h / nr as f64;
                for j in 0..nr {
                    let z = z0 + j as f64 * rh;
                    self.prims.push(fr.bx(
                        [x + 0.004, -d / 2.0, z + 0.004],
                        [x + dw - 0.004, -d / 2.0 + 0.02, z + rh - 0.004],
                    ));
                    self.prims.push(fr.bx(
                        [x + dw / 2.0 - 0.06, -d / 2.0 - 0.025, z + rh / 2.0 - 0.01],
                        [x + dw / 2.0 + 0.06, -d / 2.0, z + rh / 2.0 + 0.01],
                    ));
                }
            } else {
                self.prims.push(fr.bx(
                    [x + 0.004, -d / 2.0, z0 + 0.004],
                    [x + dw - 0.004, -d / 2.0 + 0.02, z0 + h - 0.004],
                ));
                let hx = if k % 2 == 0 { x + dw - 0.06 } else { x + 0.04 };
                self.prims.push(fr.bx(
                    [hx, -d / 2.0 - 0.025, z0 + h * 0.5 - 0.08],
                    [hx + 0.02, -d / 2.0, z0 + h * 0.5 + 0.08],
                ));
            }
        }
    }

    fn cabinet(&mut self, ri: usize) {
        let w = self.rng.range(0.4, 1.4);
        let d = self.rng.range(0.4, 0.6);
        let h = self.rng.range(0.6, 1.2);
        let Some(fr) = self.place_at_wall(ri, w, d, h) else {
            return;
        };
        self.cabinet_body(&fr, w, d, h, 0.0);
        self.clutter_on(&fr, w * 0.9, d * 0.8, h, 3);
    }

    fn tall_cabinet(&mut self, ri: usize) {
        let w = self.rng.range(0.6, 1.8);
        let d = self.rng.range(0.45, 0.65);
        let h = self.rng.range(1.7, 2.2).min(self.h - 0.1);
        let Some(fr) = self.place_at_wall(ri, w, d, h) else {
            return;
        };
        self.cabinet_body(&fr, w, d, h, 0.0);
        if self.rng.chance(0.5) {
            self.box_on(&fr, h);
        }
    }

    fn tv_stand(&mut self, ri: usize) {
        let w = self.rng.range(1.0, 2.0);
        let d = self.rng.range(0.35, 0.5);
        let h = self.rng.range(0.4, 0.6);
        let Some(fr) = self.place_at_wall(ri, w, d, h + 0.8) else {
            return;
        };
        self.cabinet_body(&fr, w, d, h, 0.0);
        let tw = self.rng.range(0.8, (w - 0.1).min(1.5));
        let th = tw * 0.58;
        self.prims.push(fr.bx([-0.15, -0.1, h], [0.15, 0.1, h + 0.02]));
        self.prims.push(fr.bx([-0.03, 0.0, h], [0.03, 0.04, h + 0.12]));
        // Black glossy screen: many missing returns.
        self.prims.push(
            fr.bx([-tw / 2.0, -0.01, h + 0.08], [tw / 2.0, 0.04, h + 0.08 + th])
                .with_dropout(0.5),
        );
    }

    fn counter(&mut self, ri: usize) {
        let w = self.rng.range(1.5, 3.5);
        let d = 0.62;
        let Some(fr) = self.place_at_wall(ri, w, d, 2.2f64.min(self.h - 0.1)) else {
            return;
        };
        let h = self.rng.range(0.86, 0.92);
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0 + 0.08, 0.0], [w / 2.0, d / 2.0, 0.1]));
        self.cabinet_body(&fr, w, d - 0.03, h - 0.14, 0.1);
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0 - 0.02, h - 0.04], [w / 2.0, d / 2.0, h]));
        // Sink: a basin cut as a darker box below the top.
        if self.rng.chance(0.6) {
            let x = self.rng.range(-w / 2.0 + 0.4, w / 2.0 - 0.4);
            self.prims.push(fr.cyl(x, 0.15, h, 0.012, 0.3));
            self.prims
                .push(fr.bx([x - 0.012, -0.05, h + 0.28], [x + 0.012, 0.15, h + 0.3]));
        }
        self.clutter_on(&fr, w * 0.9, d * 0.7, h, 5);
        if self.rng.chance(0.7) {
            let z0 = self.rng.range(1.4, 1.55);
            let top = (z0 + 0.7).min(self.h - 0.05);
            let ud = 0.35;
            let c = fr.sub(0.0, d / 2.0 - ud / 2.0, 0.0, 0.0);
            self.cabinet_body(&c, w, ud, top - z0, z0);
        }
    }

    fn desk(&mut self, ri: usize) {
        let w = self.rng.range(1.0, 1.8);
        let d = self.rng.range(0.6, 0.8);
        let h = self.rng.range(0.72, 0.76);
        let Some(fr) = self.place_at_wall(ri, w, d, h + 0.5) else {
            return;
        };
        self.prims
            .push(fr.bx([-w / 2.0, -d / 2.0, h - 0.03], [w / 2.0, d / 2.0, h]));
        if self.rng.chance(0.5) {
            self.legs(&fr, w, d, h - 0.03, 0.04, false);
        } else {
            let pw = 0.42;
            let side = if self.rng.chance(0.5) { 1.0 } else { -1.0 };
            let c = fr.sub(side * (w / 2.0 - pw / 2.0), 0.0, 0.0, 0.0);
            self.cabinet_body(&c, pw, d - 0.05, h - 0.03, 0.0);
            // A panel leg at the other end.
            let xs = -side * (w / 2.0 - 0.012);
            self.prims
                .push(fr.bx([xs - 0.012, -d / 2.0 + 0.05, 0.0], [xs + 0.012, d / 2.0, h - 0.03]));
        }
        // Monitor on a stand, keyboard.
        let mw = self.rng.range(0.45, 0.7);
        let mh = mw * 0.6;
        let mx = self.rng.range(-w / 2.0 + mw / 2.0 + 0.05, w / 2.0 - mw / 2.0 - 0.05);
        let m = fr.sub(mx, d / 2.0 - 0.2, h, self.rng.range(-0.3, 0.3));
        self.prims.push(m.bx([-0.12, -0.1, 0.0], [0.12, 0.1, 0.015]));
        self.prims.push(m.bx([-0.025, 0.0, 0.0], [0.025, 0.03, 0.15]));
        self.prims.push(
            m.bx([-mw / 2.0, -0.03, 0.1], [mw / 2.0, 0.0, 0.1 + mh])
                .with_dropout(0.35),
        );
        self.prims.push(
            fr.sub(mx, -d / 2.0 + 0.15, h, self.rng.range(-0.2, 0.2))
                .bx([-0.22, -0.07, 0.0], [0.22, 0.07, 0.025]),
        );
        self.clutter_on(&fr, w * 0.9, d * 0.5, h, 3);
        if self.rng.chance(0.7) {
            let c = fr.sub(
                self.rng.range(-0.3, 0.3),
                -d / 2.0 - 0.35,
                0.0,
                std::f64::consts::PI + self.rng.range(-0.6, 0.6),
            );
            let f = c.footprint(0.6, 0.6, 0.95);
            if self.inside_plan(&f) && !self.collides(&f, 0.0) {
                self.foot.push(f);
                self.office_chair(&c);
            }
        }
    }

    fn office_chair(&mut self, fr: &Frame2) {
        self.prims.push(fr.cyl(0.0, 0.0, 0.0, 0.3, 0.05));
        self.prims.push(fr.cyl(0.0, 0.0, 0.05, 0.03, 0.4));
        self.prims.push(fr.bx([-0.25, -0.25, 0.45], [0.25, 0.25, 0.53]));
        self.prims.push(fr.bx([-0.22, 0.2, 0.55], [0.22, 0.27, 1.0]));
    }

    fn box_on(&mut self, fr: &Frame2, z: f64) {
        let w = self.rng.range(0.2, 0.5);
        let d = self.rng.range(0.2, 0.4);
        let h = self.rng.range(0.15, 0.35);
        let c = fr.sub(self.rng.range(-0.1, 0.1), 0.0, z, self.rng.range(-0.3, 0.3));
        self.prims.push(c.bx([-w / 2.0, -d / 2.0, 0.0], [w / 2.0, d / 2.0, h]));
    }

    fn box_stack(&mut self, ri: usize) {
        let w = self.rng.range(0.3, 0.7);
        let d = self.rng.range(0.3, 0.6);
        let at_wall = self.rng.chance(0.5);
        let fr = if at_wall {
            self.place_at_wall(ri, w + 0.1, d + 0.1, 1.2)
        } else {
            self.place_free(ri, w + 0.1, d + 0.1, 1.2, 0.2, true)
        };
        let Some(fr) = fr else { return };
        let mut z = 0.0;
        let (mut bw, mut bd) = (w, d);
        for _ in 0..self.rng.int(1, 3) {
            let h = self.rng.range(0.2, 0.45);
            let c = fr.sub(
                self.rng.range(-0.03, 0.03),
                self.rng.range(-0.03, 0.03),
                z,
                self.rng.range(-0.2, 0.2),
            );
            self.prims
                .push(c.bx([-bw / 2.0, -bd / 2.0, 0.0], [bw / 2.0, bd / 2.0, h]));
            z += h;
            bw *= self.rng.range(0.7, 1.0);
            bd *= self.rng.range(0.7, 1.0);
        }
    }

    fn bin(&mut self, ri: usize) {
        let r = self.rng.range(0.12, 0.2);
        let Some(fr) = self.place_free(ri, 2.0 * r, 2.0 * r, 0.5, 0.1, true) else {
            return;
        };
        self.prims.push(fr.cyl(0.0, 0.0, 0.0, r, self.rng.range(0.3, 0.6)));
    }

    fn plant(&mut self, ri: usize) {
        let r = self.rng.range(0.12, 0.25);
        let Some(fr) = self.place_free(ri, 2.0 * r + 0.2, 2.0 * r + 0.2, 1.2, 0.1, true) else {
            return;
        };
        let ph = self.rng.range(0.2, 0.45);
        self.prims.push(fr.cyl(0.0, 0.0, 0.0, r, ph));
        let n = self.rng.int(2, 5);
        for _ in 0..n {
            let fr2 = self.rng.range(0.1, 0.25);
            let (lx, ly) = (self.rng.range(-r, r), self.rng.range(-r, r));
            let lz = ph + self.rng.range(0.05, 0.6);
            self.prims.push(fr.sph(lx, ly, lz, fr2));
        }
    }

    fn lamp(&mut self, ri: usize) {
        let Some(fr) = self.place_free(ri, 0.4, 0.4, 1.7, 0.1, true) else {
            return;
        };
        let h = self.rng.range(1.3, 1.8);
        self.prims.push(fr.cyl(0.0, 0.0, 0.0, 0.15, 0.03));
        self.prims.push(fr.cyl(0.0, 0.0, 0.03, 0.015, h - 0.03));
        self.prims
            .push(fr.cyl(0.0, 0.0, h - 0.1, self.rng.range(0.15, 0.22), 0.25));
    }

    fn floor_clutter(&mut self, ri: usize) {
        let n = self.rng.int(1, 4);
        for _ in 0..n {
            let Some(fr) = self.place_free(ri, 0.35, 0.35, 0.3, 0.05, true) else {
                continue;
            };
            match self.rng.int(0, 2) {
                0 => {
                    let r = self.rng.range(0.08, 0.15);
                    self.prims.push(fr.sph(0.0, 0.0, r, r));
                }
                1 => {
                    let (w, d, h) = (
                        self.rng.range(0.15, 0.35),
                        self.rng.range(0.1, 0.3),
                        self.rng.range(0.1, 0.3),
                    );
                    self.prims.push(fr.bx([-w / 2.0, -d / 2.0, 0.0], [w / 2.0, d / 2.0, h]));
                }
                _ => {
                    let r = self.rng.range(0.05, 0.15);
                    self.prims.push(fr.cyl(0.0, 0.0, 0.0, r, self.rng.range(0.1, 0.4)));
                }
            }
        }
    }

    /// Small objects on a surface of size w × d at height z in frame `fr`.
    fn clutter_on(&mut self, fr: &Frame2, w: f64, d: f64, z: f64, max_n: i64) {
        let n = self.rng.int(max_n / 2, max_n + 2);
        for _ in 0..n {
            let lx = self.rng.range(-w / 2.0, w / 2.0);
            let ly = self.rng.range(-d / 2.0, d / 2.0);
            let c = fr.sub(lx, ly, z, self.rng.range(0.0, std::f64::consts::TAU));
            if self.mesh_prop(&c, w.min(d).max(0.1)) {
                continue;
            }
            match self.rng.int(0, 5) {
                0 => {
                    // cup / can
                    let r = self.rng.range(0.03, 0.05);
                    self.prims.push(c.cyl(0.0, 0.0, 0.0, r, self.rng.range(0.08, 0.14)));
                }
                1 => {
                    // bottle
                    let r = self.rng.range(0.03, 0.045);
                    let h = self.rng.range(0.18, 0.3);
                    self.prims.push(c.cyl(0.0, 0.0, 0.0, r, h * 0.7));
                    self.prims.push(c.cyl(0.0, 0.0, h * 0.7, r * 0.4, h * 0.3));
                }
                2 => {
                    // book stack
                    let mut zz = 0.0;
                    for _ in 0..self.rng.int(1, 4) {
                        let bh = self.rng.range(0.015, 0.05);
                        let (bw, bd) = (self.rng.range(0.13, 0.25), self.rng.range(0.18, 0.3));
                        self.prims.push(
                            c.sub(0.0, 0.0, zz, self.rng.range(-0.2, 0.2))
                                .bx([-bw / 2.0, -bd / 2.0, 0.0], [bw / 2.0, bd / 2.0, bh]),
                        );
                        zz += bh;
                    }
                }
                3 => {
                    // laptop, open
                    self.prims.push(c.bx([-0.17, -0.12, 0.0], [0.17, 0.12, 0.018]));
                    self.prims
                        .push(c.bx([-0.17, 0.11, 0.018], [0.17, 0.125, 0.24]).with_dropout(0.2));
                }
                4 => {
                    // bowl / pot
                    let r = self.rng.range(0.07, 0.14);
                    self.prims.push(c.cyl(0.0, 0.0, 0.0, r, self.rng.range(0.05, 0.12)));
                }
                _ => {
                    let s = self.rng.range(0.04, 0.2);
                    let h = self.rng.range(0.03, 0.2);
                    self.prims.push(c.bx([-s / 2.0, -s * 0.4, 0.0], [s / 2.0, s * 0.4, h]));
                }
            }
        }
    }

    /// Pictures, whiteboards and wall shelves: small reliefs on the large wall planes.
    fn wall_decor(&mut self, ri: usize) {
        let cands: Vec<usize> = (0..self.spans.len())
            .filter(|&k| self.spans[k].rect == ri && self.spans[k].max_height >= self.h - 0.01)
            .collect();
        let n = self.rng.int(1, 3);
        for _ in 0..n {
            if cands.is_empty() {
                return;
            }
            let s = self.spans[*self.rng.pick(&cands)].clone();
            let w = self.rng.range(0.3, 1.2).min(s.len - 0.2);
            if w < 0.2 {
                continue;
            }
            let hgt = self.rng.range(0.3, 0.9);
            let z0 = self.rng.range(1.1, (self.h - hgt - 0.15).max(1.15));
            let u = self.rng.range(0.1, s.len - w - 0.1) + w / 2.0;
            let depth = if self.rng.chance(0.2) {
                0.2
            } else {
                self.rng.range(0.015, 0.04)
            };
            let x = s.p0[0] + s.dir[0] * u + s.inward[0] * depth / 2.0;
            let y = s.p0[1] + s.dir[1] * u + s.inward[1] * depth / 2.0;
            let th = s.inward[0].atan2(-s.inward[1]);
            let fr = Frame2 { x, y, z: z0, th };
            if depth > 0.1 {
                // A wall shelf: a board, with things on it.
                self.prims
                    .push(fr.bx([-w / 2.0, -depth / 2.0, 0.0], [w / 2.0, depth / 2.0, 0.025]));
                self.clutter_on(&fr.sub(0.0, 0.0, 0.025, 0.0), w * 0.8, depth * 0.5, 0.0, 3);
            } else {
                self.prims
                    .push(fr.bx([-w / 2.0, -depth / 2.0, 0.0], [w / 2.0, depth / 2.0, hgt]));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_deterministic_and_varied() {
        let a = generate_scene(11);
        let b = generate_scene(11);
        assert_eq!(a.bvh.prims, b.bvh.prims);
        let mut shapes = std::collections::BTreeSet::new();
        for s in 0..40 {
            let sc = generate_scene(s);
            assert!(
                sc.bvh.prims.len() > 30,
                "scene {s} has {} primitives",
                sc.bvh.prims.len()
            );
            shapes.insert(sc.rects.len());
            // The plan leaves free floor for the camera.
            let (mut free, mut total) = (0usize, 0usize);
            for r in &sc.rects {
                for i in 0..20 {
                    for j in 0..20 {
                        let x = r.x0 + (i as f64 + 0.5) / 20.0 * r.w();
                        let y = r.y0 + (j as f64 + 0.5) / 20.0 * r.d();
                        free += sc.is_free(x, y, 0.4, 0.3) as usize;
                        total += 1;
                    }
                }
            }
            assert!(
                free as f64 > 0.05 * total as f64,
                "scene {s}: free floor {free}/{total}"
            );
        }
        assert!(shapes.len() >= 2, "floor plans do not vary: {shapes:?}");
    }
}
