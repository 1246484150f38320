"""Registration metrics (seed paper §A.4; GeoTransformer's evaluation)."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def project_so3(r: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt)) or 1.0
    return u @ np.diag([1.0, 1.0, d]) @ vt


def rotation_error_deg(r_est: np.ndarray, r_gt: np.ndarray) -> float:
    c = np.clip((np.trace(r_est.T @ project_so3(r_gt)) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def registration_errors(t_est: np.ndarray, t_gt: np.ndarray, src_points: np.ndarray) -> dict:
    """RMSE of the source points under T_gt⁻¹·T_est, RRE (degrees) and RTE (metres)."""
    delta = np.linalg.inv(t_gt) @ t_est
    moved = src_points @ delta[:3, :3].T + delta[:3, 3]
    rmse = float(np.sqrt(np.mean(np.sum((moved - src_points) ** 2, axis=1))))
    return {"rmse": rmse, "rre_deg": rotation_error_deg(t_est[:3, :3], t_gt[:3, :3]),
            "rte_m": float(np.linalg.norm(t_est[:3, 3] - t_gt[:3, 3]))}


def overlap_constraint(reference: np.ndarray, source: np.ndarray, t_ref_src: np.ndarray, radius: float = 0.0375,
                       neighbours: int = 16, limit: int = 5000) -> np.ndarray:
    """How firmly the ground-truth overlap of a pair pins down a rigid motion: the eigenvalues, ascending, of the
    scale-free point-to-plane Hessian H = mean(a aᵀ), a = [n; (p − c) × n / ρ], over the source points that
    `t_ref_src` lays within `radius` of the reference (at most `limit`, evenly strided). n: the least principal
    axis of the point's `neighbours` nearest reference points; c, ρ: the overlap's centroid and RMS radius.

    A plane leaves three motions free (two slides, a spin), two planes one (the slide along their crease): the
    smallest eigenvalues are then ~0, and no method that sees only geometry can tell the true pose from its
    neighbours. The eigenvalues do not depend on the pair's pose. An empty overlap gives zeros.
    """
    tree = cKDTree(reference)
    moved = source @ t_ref_src[:3, :3].T + t_ref_src[:3, 3]
    dist, _ = tree.query(moved, distance_upper_bound=radius)
    overlap = moved[np.isfinite(dist)]
    if len(overlap) > limit:
        overlap = overlap[:: -(-len(overlap) // limit)]
    if len(overlap) < neighbours:
        return np.zeros(6)
    _, near = tree.query(overlap, k=neighbours)
    local = reference[near]
    local -= local.mean(axis=1, keepdims=True)
    normals = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))[1][:, :, 0]
    centred = overlap - overlap.mean(axis=0)
    rho = np.sqrt(np.mean(np.sum(centred ** 2, axis=1)))
    a = np.hstack([normals, np.cross(centred, normals) / rho])
    return np.linalg.eigvalsh(a.T @ a / len(a))
