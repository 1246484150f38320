"""Coarse matching, log-domain Sinkhorn with a dustbin, mutual top-k and local-to-global registration
(docs/MODEL.md §6, §8, §9)."""
from __future__ import annotations

from typing import List, Tuple

import torch

from . import geometry

MASKED = -1e12   # log-score of padded rows and columns, as GeoTransformer


def coarse_matching(fx: torch.Tensor, fy: torch.Tensor, k: int) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Dual-normalised Gaussian correlation, global top-k (ties by flat index): (ref idx, src idx, scores)."""
    s = torch.exp(2.0 * fx @ fy.T - 2.0)
    s = (s / s.sum(1, keepdim=True)) * (s / s.sum(0, keepdim=True))
    k = min(k, s.numel())
    flat = s.flatten()
    order = torch.sort(-flat, stable=True).indices[:k]
    return order // s.shape[1], order % s.shape[1], flat[order]


def sinkhorn(scores: torch.Tensor, row_counts: torch.Tensor, col_counts: torch.Tensor, alpha: torch.Tensor,
             iterations: int) -> torch.Tensor:
    """Batched log-domain optimal transport with one dustbin row and column.

    scores: (B, M, N) padded; row_counts/col_counts: (B,) valid sizes. Returns (B, M+1, N+1) log-assignment,
    where the dustbin is the last row/column and entries of padded rows/columns are meaningless.
    """
    b, m, n = scores.shape
    dt = scores.dtype
    rows = torch.arange(m + 1, device=scores.device)
    cols = torch.arange(n + 1, device=scores.device)
    row_valid = rows[None, :] < row_counts[:, None]                   # (B, M+1), dustbin handled below
    col_valid = cols[None, :] < col_counts[:, None]
    row_valid[:, m] = True
    col_valid[:, n] = True
    z = torch.cat([scores, alpha.expand(b, m, 1)], 2)
    z = torch.cat([z, alpha.expand(b, 1, n + 1)], 1)
    valid = row_valid[:, :, None] & col_valid[:, None, :]
    z = torch.where(valid, z, torch.full_like(z, MASKED))
    mm, nn_ = row_counts.to(dt), col_counts.to(dt)
    norm = -torch.log(mm + nn_)                                       # (B,)
    log_mu = torch.where(row_valid, norm[:, None].expand(b, m + 1), torch.full((b, m + 1), MASKED, dtype=dt, device=scores.device))
    log_mu[:, m] = torch.log(nn_) + norm
    log_nu = torch.where(col_valid, norm[:, None].expand(b, n + 1), torch.full((b, n + 1), MASKED, dtype=dt, device=scores.device))
    log_nu[:, n] = torch.log(mm) + norm
    u = torch.zeros_like(log_mu)
    v = torch.zeros_like(log_nu)
    for _ in range(iterations):
        u = log_mu - torch.logsumexp(z + v[:, None, :], dim=2)
        v = log_nu - torch.logsumexp(z + u[:, :, None], dim=1)
    return z + u[:, :, None] + v[:, None, :] - norm[:, None, None]


def mutual_topk(scores: torch.Tensor, k: int, threshold: float) -> torch.Tensor:
    """Boolean (m, n): in the row's and the column's top-k (ties by smaller index) and >= threshold."""
    m, n = scores.shape
    row_rank = torch.empty_like(scores, dtype=torch.long)
    row_rank.scatter_(1, torch.sort(-scores, dim=1, stable=True).indices,
                      torch.arange(n, device=scores.device).expand(m, n).contiguous())
    col_rank = torch.empty_like(scores, dtype=torch.long)
    col_rank.scatter_(0, torch.sort(-scores, dim=0, stable=True).indices,
                      torch.arange(m, device=scores.device)[:, None].expand(m, n).contiguous())
    return (row_rank < k) & (col_rank < k) & (scores >= threshold)


def local_to_global(ref_pts: torch.Tensor, src_pts: torch.Tensor, weights: torch.Tensor,
                    groups: List[slice], config) -> torch.Tensor:
    """Every per-patch hypothesis refined by weighted Kabsch on its inliers; the one with the most inliers
    over all correspondences wins (ties: the earlier patch pair)."""
    if ref_pts.shape[0] < 3:
        raise geometry.GeometryError("fewer than 3 fine correspondences: registration failed")
    radius = config.acceptance_radius

    def inliers(t):
        return torch.linalg.vector_norm(geometry.apply(t, src_pts) - ref_pts, dim=1) < radius

    def collinear(mask):
        # second principal standard deviation of either side's inliers below v/2 (the rule of §2): Kabsch over
        # them would leave the rotation about their line to rounding
        for p in (ref_pts[mask], src_pts[mask]):
            p = p - p.mean(0)
            if float(torch.linalg.eigvalsh(p.T @ p / len(p))[1].clamp(min=0.0).sqrt()) < 0.5 * config.voxel_size:
                return True
        return False

    def refine(t):
        for _ in range(config.refinement_steps):
            mask = inliers(t)
            if int(mask.sum()) < 3 or collinear(mask):
                break
            t = geometry.kabsch(src_pts, ref_pts, weights * mask.double())
        return t

    best, best_count = None, -1
    for g in groups:
        if g.stop - g.start < config.min_patch_correspondences:
            continue
        t = refine(geometry.kabsch(src_pts[g], ref_pts[g], weights[g]))
        count = int(inliers(t).sum())
        if count > best_count:
            best, best_count = t, count
    if best is None:
        best = refine(geometry.kabsch(src_pts, ref_pts, weights))
    return best
