"""Index geometry in float64: equivariant subsampling, k-NN, patches, weighted Kabsch (docs/MODEL.md §2, §3, §7, §9).

Nothing here is learned and nothing needs gradients, so a pair's geometry is computed once (`prepare_cloud`)
and reused, e.g. across training epochs.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List

import numpy as np
import torch
from scipy.spatial import cKDTree

from .config import ModelConfig


class GeometryError(ValueError):
    """Input a model cannot run on (empty, non-finite or too small a cloud)."""


def check_cloud(points: np.ndarray, what: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise GeometryError(f"{what}: expected an (N, 3) array, got shape {points.shape}")
    if len(points) == 0:
        raise GeometryError(f"{what}: the cloud is empty")
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise GeometryError(f"{what}: point {int(np.argmax(bad))} is not finite")
    return points


TIE_BITS = 44
TIE_OFFSET = 0x5A3C75A3C75


def tie_key(d2) -> np.ndarray:
    """The comparison key of squared distances (docs/MODEL.md §0): the float64 bit pattern plus a fixed odd
    offset, rounded down to a multiple of 2^44 (8 significant bits). Monotone; merges values that differ by
    float32 rounding of a posed scan (~1e-5 relative), so ties on lattice-like scans stay ties in every pose."""
    d2 = np.ascontiguousarray(d2, dtype=np.float64)
    bits = d2.view(np.uint64)
    mask = np.uint64(~((1 << TIE_BITS) - 1) & 0xFFFFFFFFFFFFFFFF)
    rounded = ((bits + np.uint64(TIE_OFFSET)) & mask).view(np.float64)
    return np.where(np.isfinite(d2) & (d2 > 0), rounded, d2)


def visit_order(points: np.ndarray) -> np.ndarray:
    """Indices by squared distance to the centroid (as tie keys), ties by index (points are centred)."""
    key = tie_key(np.einsum("ij,ij->i", points, points))
    return np.argsort(key, kind="stable")


def radius_subsample(points: np.ndarray, candidates: np.ndarray, radius: float) -> np.ndarray:
    """Greedy Poisson-disk subsampling: visit `candidates` in order, keep a point when no kept point lies
    at squared distance < radius². Equivalently, each kept point suppresses the later candidates within
    the radius; the k-d tree only finds those candidates faster."""
    pts = points[candidates]
    tree = cKDTree(pts)
    r2 = tie_key(radius * radius)
    suppressed = np.zeros(len(pts), dtype=bool)
    kept = []
    for pos in range(len(pts)):
        if suppressed[pos]:
            continue
        kept.append(pos)
        near = np.asarray(tree.query_ball_point(pts[pos], radius * (1 + 1e-9)), dtype=np.int64)
        d = pts[near] - pts[pos]
        suppressed[near[tie_key(np.einsum("ij,ij->i", d, d)) < r2]] = True
    return candidates[np.asarray(kept, dtype=np.int64)]


def knn(queries: torch.Tensor, supports: torch.Tensor, k: int) -> torch.Tensor:
    """(Q, min(k, S)) indices of the nearest supports by (tie key of the squared distance, support index).

    The k-d tree is exact; candidates beyond the k-th cover key ties at the boundary, as many as it takes: the
    query widens until the farthest candidate's key exceeds the k-th's in every row."""
    q, s = queries.numpy(), supports.numpy()
    k = min(k, len(s))
    tree = cKDTree(s)
    extra = min(k + 8, len(s))            # room for supports whose key ties with the k-th
    while True:
        _, idx = tree.query(q, k=extra)
        idx = np.asarray(idx, dtype=np.int64).reshape(len(q), extra)
        d = tie_key(((s[idx] - q[:, None, :]) ** 2).sum(-1))
        if extra == len(s) or k == 0 or np.all(d[:, -1] > d[:, k - 1]):
            break
        extra = min(2 * extra, len(s))
    order = np.lexsort((idx, d), axis=1)[:, :k]
    return torch.from_numpy(np.take_along_axis(idx, order, 1))


@dataclass
class CloudGeometry:
    """Everything about one cloud that depends on coordinates only (float64, centred)."""

    centroid: torch.Tensor          # (3,) mean of the input, subtracted from all points
    points: torch.Tensor            # (N, 3) centred input
    level_indices: List[torch.Tensor]   # per level: input indices in kept order
    level_points: List[torch.Tensor]    # per level: (N_l, 3)
    down_neighbors: List[torch.Tensor]  # per level: (N_l, k) into the previous level (input for level 0)
    self_neighbors: List[torch.Tensor]  # per level: (N_l, k) into the same level
    up_neighbors: List[torch.Tensor]    # per level l < L-1: (N_l,) nearest point of level l+1
    patches: torch.Tensor           # (N_s, patch_size) dense positions, -1 padded
    patch_counts: torch.Tensor      # (N_s,)

    @property
    def superpoints(self) -> torch.Tensor:
        return self.level_points[-1]

    def to(self, device) -> "CloudGeometry":
        move = lambda xs: [x.to(device) for x in xs]
        return CloudGeometry(self.centroid.to(device), self.points.to(device), move(self.level_indices),
                             move(self.level_points), move(self.down_neighbors), move(self.self_neighbors),
                             move(self.up_neighbors), self.patches.to(device), self.patch_counts.to(device))


def prepare_cloud(points, config: ModelConfig, what: str = "cloud") -> CloudGeometry:
    pts = check_cloud(points, what)
    centroid = pts.mean(axis=0)
    pts = pts - centroid
    spread = np.sqrt(np.clip(np.linalg.eigvalsh(pts.T @ pts / len(pts)), 0.0, None))   # ascending
    if spread[1] < 0.5 * config.voxel_size:
        raise GeometryError(f"{what}: the cloud is collinear at the model's resolution (second principal "
                            f"extent {spread[1]:.3g} m < {0.5 * config.voxel_size:.3g} m); the rotation about "
                            f"its axis is undetermined")
    order = visit_order(pts)
    indices, candidates = [], order
    for level in range(config.num_levels):
        kept = radius_subsample(pts, candidates, config.voxel_size * 2.0 ** level)
        if len(kept) < 2:
            raise GeometryError(f"{what}: level {level} keeps {len(kept)} point(s); at least 2 are needed")
        indices.append(kept)
        candidates = kept
    if len(indices[-1]) < 4:
        raise GeometryError(f"{what}: only {len(indices[-1])} superpoints; at least 4 are needed")
    points_t = torch.from_numpy(pts)
    level_idx = [torch.from_numpy(i) for i in indices]
    level_pts = [points_t[i] for i in level_idx]
    down, selfn, up = [], [], []
    for level in range(config.num_levels):
        support = points_t if level == 0 else level_pts[level - 1]
        down.append(knn(level_pts[level], support, config.knn))
        selfn.append(knn(level_pts[level], level_pts[level], config.knn))
        if level < config.num_levels - 1:
            up.append(knn(level_pts[level], level_pts[level + 1], 1)[:, 0])
    patches, counts = build_patches(level_pts[config.dense_level], level_pts[-1], config.patch_size)
    return CloudGeometry(torch.from_numpy(centroid), points_t, level_idx, level_pts, down, selfn, up,
                         patches, counts)


def build_patches(dense: torch.Tensor, superpoints: torch.Tensor, patch_size: int):
    """Every dense point joins its nearest superpoint; a patch keeps its `patch_size` nearest members."""
    owner = knn(dense, superpoints, 1)[:, 0]
    dist = torch.from_numpy(tie_key(((dense - superpoints[owner]) ** 2).sum(-1).numpy()))
    n_s = superpoints.shape[0]
    patches = torch.full((n_s, patch_size), -1, dtype=torch.long)
    counts = torch.zeros(n_s, dtype=torch.long)
    # Sort by (owner, distance, index): stable sorts from the least significant key up.
    order = torch.sort(dist, stable=True).indices
    order = order[torch.sort(owner[order], stable=True).indices]
    owners_sorted = owner[order]
    for s in range(n_s):
        members = order[owners_sorted == s][:patch_size]
        patches[s, :len(members)] = members
        counts[s] = len(members)
    return patches, counts


def kabsch(src: torch.Tensor, ref: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted, reflection-corrected Procrustes (float64): T (4, 4) with ref ≈ R·src + t."""
    src, ref, w = src.double(), ref.double(), weights.double()
    w = torch.clamp(w, min=0.0)
    w = w / (w.sum() + 1e-5)
    total = w.sum()
    c_s = (w[:, None] * src).sum(0) / total
    c_r = (w[:, None] * ref).sum(0) / total
    h = ((src - c_s) * w[:, None]).T @ (ref - c_r)
    u, _, vt = torch.linalg.svd(h)
    v = vt.T
    d = torch.det(v @ u.T)
    sign = 1.0 if d >= 0 else -1.0
    rot = v @ torch.diag(torch.tensor([1.0, 1.0, sign], dtype=torch.float64)) @ u.T
    t = c_r - rot @ c_s
    out = torch.eye(4, dtype=torch.float64)
    out[:3, :3] = rot
    out[:3, 3] = t
    return out


def apply(transform: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    return points @ transform[:3, :3].T + transform[:3, 3]


def translation(t: torch.Tensor) -> torch.Tensor:
    out = torch.eye(4, dtype=torch.float64)
    out[:3, 3] = t
    return out
