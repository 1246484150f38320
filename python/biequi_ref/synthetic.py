"""A small structured scene and an overlapping pair from it, for tests and golden vectors.

This is not the training data generator (that is `crates/biequi-synth`): it only needs to be deterministic,
non-degenerate and free of symmetries that would create exact ties.
"""
from __future__ import annotations

import numpy as np


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def random_pose(rng: np.random.Generator, max_translation: float = 2.0) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = random_rotation(rng)
    t[:3, 3] = rng.uniform(-max_translation, max_translation, size=3)
    return t


def transform(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ t[:3, :3].T + t[:3, 3]


def _box_surface(rng, lo, hi, n):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2)
    face = rng.choice(6, size=n, p=areas / areas.sum())
    p = lo + rng.uniform(size=(n, 3)) * size
    axis = face % 3
    side = face // 3
    p[np.arange(n), axis] = np.where(side == 0, lo[axis], hi[axis])
    return p


def scene(rng: np.random.Generator, n_points: int, extent: float = 2.0) -> np.ndarray:
    """A room corner (floor, two walls) with boxes and a cylinder, about `extent` metres across."""
    parts = []
    n_struct = n_points // 2
    floor = np.c_[rng.uniform(0, extent, (n_struct // 2, 2)), np.zeros(n_struct // 2)]
    wall_a = np.c_[rng.uniform(0, extent, n_struct // 4), np.zeros(n_struct // 4), rng.uniform(0, 1.2, n_struct // 4)]
    wall_b = np.c_[np.zeros(n_struct // 4), rng.uniform(0, extent, n_struct // 4), rng.uniform(0, 1.2, n_struct // 4)]
    parts += [floor, wall_a, wall_b]
    n_obj = n_points - sum(len(p) for p in parts)
    boxes = [((0.3, 0.4, 0.0), (0.8, 0.9, 0.45)), ((1.2, 0.2, 0.0), (1.5, 0.7, 0.8)),
             ((0.9, 1.3, 0.0), (1.6, 1.6, 0.3)), ((1.0, 1.35, 0.3), (1.25, 1.55, 0.6))]
    per = n_obj // (len(boxes) + 1)
    for lo, hi in boxes:
        parts.append(_box_surface(rng, lo, hi, per))
    n_cyl = n_obj - per * len(boxes)
    theta = rng.uniform(0, 2 * np.pi, n_cyl)
    parts.append(np.c_[0.4 + 0.12 * np.cos(theta), 1.5 + 0.12 * np.sin(theta), rng.uniform(0, 0.7, n_cyl)])
    pts = np.concatenate(parts)
    return pts + rng.normal(scale=0.002, size=pts.shape)


def overlapping_pair(seed: int = 0, n_points: int = 2000, extent: float = 2.0):
    """(reference, source, T_ref_src): two crops of one scene, the source moved by a random pose."""
    rng = np.random.default_rng(seed)
    world = scene(rng, int(n_points * 1.6), extent)
    centre_a = np.array([0.35, 0.45, 0.3]) * extent
    centre_b = np.array([0.6, 0.6, 0.3]) * extent
    da = np.linalg.norm(world - centre_a, axis=1)
    db = np.linalg.norm(world - centre_b, axis=1)
    ref = world[np.argsort(da, kind="stable")[:n_points]]
    src_world = world[np.argsort(db, kind="stable")[:n_points]]
    t_world_src = random_pose(rng)
    src = transform(np.linalg.inv(t_world_src), src_world)
    return ref, src, t_world_src
