"""Training losses (seed paper §A.2, GeoTransformer's): the overlap-aware circle loss on superpoint features and
the negative log-likelihood of the Sinkhorn assignment with dustbins. Both use the ground truth only through
distances after aligning the source, so they are invariant to rigid motions of either cloud."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree

from . import geometry
from .geometry import CloudGeometry
from .model import BiEquiFormer


@dataclass
class LossConfig:
    match_radius: float = 0.05          # metres: dense points closer than this under the GT are a match
    positive_overlap: float = 0.1       # patch pairs above this overlap are positives
    positive_margin: float = 0.1
    negative_margin: float = 1.4
    log_scale: float = 24.0
    max_fine_pairs: int = 128           # GT patch pairs supervised by the fine loss per step


def patch_overlap(gx: CloudGeometry, gy: CloudGeometry, t_ref_src: torch.Tensor, dense_level: int,
                  radius: float) -> torch.Tensor:
    """(N_sx, N_sy): ½ (share of patch i's dense points with a match in patch j + the converse).

    Matches come from a k-d tree and are confirmed by the exact distance, so the cost follows the number of
    close pairs instead of N_dx × N_dy (it was a third of a training step's forward pass as a dense cdist)."""
    t_centred = geometry.translation(-gx.centroid) @ t_ref_src @ geometry.translation(gy.centroid)
    dx = gx.level_points[dense_level].numpy()
    dy = geometry.apply(t_centred, gy.level_points[dense_level]).numpy()
    owner_x = geometry.knn(gx.level_points[dense_level], gx.superpoints, 1)[:, 0].numpy()
    owner_y = geometry.knn(gy.level_points[dense_level], gy.superpoints, 1)[:, 0].numpy()
    n_sx, n_sy = gx.superpoints.shape[0], gy.superpoints.shape[0]
    # Candidates within a slightly larger radius, then the strict test on directly computed distances.
    close = cKDTree(dx).sparse_distance_matrix(cKDTree(dy), radius * (1 + 1e-9), output_type="ndarray")
    a, b = close["i"], close["j"]
    keep = np.sqrt(((dx[a] - dy[b]) ** 2).sum(-1)) < radius
    a, b = a[keep], b[keep]

    def share(rows, owner_rows, cols, n_rows, n_cols):
        # share[i, j]: fraction of patch i's points with at least one match owned by patch j.
        hits = np.zeros((len(owner_rows), n_cols), dtype=bool)
        hits[rows, cols] = True
        point, patch = np.nonzero(hits)
        counts = np.zeros((n_rows, n_cols))
        np.add.at(counts, (owner_rows[point], patch), 1.0)
        return counts / np.bincount(owner_rows, minlength=n_rows)[:, None]

    ov_x = share(a, owner_x, owner_y[b], n_sx, n_sy)
    ov_y = share(b, owner_y, owner_x[a], n_sy, n_sx).T
    return torch.from_numpy(0.5 * (ov_x + ov_y))


def circle_loss(fx: torch.Tensor, fy: torch.Tensor, overlap: torch.Tensor, cfg: LossConfig) -> torch.Tensor:
    overlap = overlap.to(fx.device, fx.dtype)
    d = torch.sqrt(torch.clamp(2.0 - 2.0 * fx @ fy.T, min=1e-12))
    pos = overlap > cfg.positive_overlap
    neg = overlap == 0
    w_pos = (torch.clamp(d - cfg.positive_margin, min=0) * torch.sqrt(overlap)).detach()
    w_neg = torch.clamp(cfg.negative_margin - d, min=0).detach()
    big = torch.finfo(fx.dtype).max / 4
    pos_logits = torch.where(pos, cfg.log_scale * (d - cfg.positive_margin) * w_pos, -big)
    neg_logits = torch.where(neg, cfg.log_scale * (cfg.negative_margin - d) * w_neg, -big)

    def side(dim):
        valid = pos.any(dim) & neg.any(dim)
        if not valid.any():
            return fx.sum() * 0.0
        value = F.softplus(torch.logsumexp(pos_logits, dim) + torch.logsumexp(neg_logits, dim)) / cfg.log_scale
        return value[valid].mean()

    return 0.5 * (side(1) + side(0))


def fine_loss(model: BiEquiFormer, fine_x, fine_y, gx, gy, t_ref_src, overlap, cfg: LossConfig,
              generator: Optional[torch.Generator]):
    candidates = torch.nonzero(overlap > cfg.positive_overlap)
    if len(candidates) == 0:
        return fine_x.sum() * 0.0
    if len(candidates) > cfg.max_fine_pairs:
        pick = torch.randperm(len(candidates), generator=generator)[:cfg.max_fine_pairs]
        candidates = candidates[torch.sort(pick).values]
    pi, pj = candidates[:, 0], candidates[:, 1]
    log_p, px, py, mx, my = model.fine_scores(fine_x, fine_y, gx, gy, pi, pj)
    t_centred = geometry.translation(-gx.centroid) @ t_ref_src @ geometry.translation(gy.centroid)
    lvl = model.config.dense_level
    dx = gx.level_points[lvl][px.clamp(min=0)]                          # (K, P, 3)
    dy = geometry.apply(t_centred, gy.level_points[lvl][py.clamp(min=0)])
    k, p = px.shape
    valid_x = torch.arange(p)[None] < mx[:, None]
    valid_y = torch.arange(py.shape[1])[None] < my[:, None]
    match = (torch.cdist(dx, dy) < cfg.match_radius) & valid_x[:, :, None] & valid_y[:, None, :]
    labels = torch.zeros(log_p.shape, dtype=torch.bool)
    labels[:, :p, :py.shape[1]] = match
    labels[:, :p, -1] = valid_x & ~match.any(2)
    labels[:, -1, :py.shape[1]] = valid_y & ~match.any(1)
    return -log_p[labels.to(log_p.device)].mean()


def pair_loss(model: BiEquiFormer, gx: CloudGeometry, gy: CloudGeometry, t_ref_src: torch.Tensor,
              cfg: LossConfig = LossConfig(), generator: Optional[torch.Generator] = None):
    """(total, coarse, fine) for one pair; gx/gy on the CPU, model on any device."""
    enc_x, _, fine_x = model.encode(gx)
    enc_y, _, fine_y = model.encode(gy)
    fx, fy = model.coarse_features(enc_x, enc_y, gx, gy)
    overlap = patch_overlap(gx, gy, t_ref_src, model.config.dense_level, cfg.match_radius)
    coarse = circle_loss(fx, fy, overlap, cfg)
    fine = fine_loss(model, fine_x, fine_y, gx, gy, t_ref_src, overlap, cfg, generator)
    return coarse + fine, coarse.detach(), fine.detach()
