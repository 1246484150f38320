"""The BiEquiFormer registration model (docs/MODEL.md), end to end.

`BiEquiFormer.register(reference, source)` returns `T_ref_src`. The pieces (`prepare`, `encode`,
`coarse_features`, `fine_match`) are separate so training can supervise each stage.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch
from torch import nn

from . import geometry, matching
from .config import ModelConfig
from .geometry import CloudGeometry
from .layers import HybridConv, HybridUnary
from .transformer import CoarseTransformer

Features = Tuple[torch.Tensor, torch.Tensor]


class Level(nn.Module):
    def __init__(self, config: ModelConfig, level: int):
        super().__init__()
        cs, cv = config.scalar_dims[level], config.vector_dims[level]
        cs_in, cv_in = (1, 0) if level == 0 else (config.scalar_dims[level - 1], config.vector_dims[level - 1])
        self.down = HybridConv(cs_in, cv_in, cs, cv, residual=False)
        self.blocks = nn.ModuleList(HybridConv(cs, cv, cs, cv, residual=True)
                                    for _ in range(config.blocks_per_level))


class Backbone(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.levels = nn.ModuleList(Level(config, l) for l in range(config.num_levels))
        dec = {}
        cs_up, cv_up = config.scalar_dims[-1], config.vector_dims[-1]
        for l in range(config.num_levels - 2, config.dense_level - 1, -1):
            cs, cv = config.scalar_dims[l], config.vector_dims[l]
            dec[str(l)] = HybridUnary(cs + cs_up, cv + cv_up, cs, cv)
            cs_up, cv_up = cs, cv
        self.decoder = nn.ModuleDict(dec)

    def forward(self, geom: CloudGeometry, dtype: torch.dtype) -> Tuple[List[Features], Features]:
        cfg = self.config
        n_in = geom.points.shape[0]
        s_sup = torch.ones(n_in, 1, dtype=dtype, device=self.levels[0].down.sca_ctr.weight.device)
        v_sup = None
        sup_pts = geom.points
        encoder = []
        for l, level in enumerate(self.levels):
            radius = cfg.voxel_size * 2.0 ** l
            q_pts = geom.level_points[l]
            if l == 0:
                s_q, v_q = s_sup[geom.level_indices[0]], None
            else:
                # Level l points are level l-1 points: their own features are the centre features.
                s_q, v_q = s_sup[self._positions(geom, l)], v_sup[self._positions(geom, l)]
            rel = self._rel(sup_pts, q_pts, geom.down_neighbors[l], radius, s_sup)
            s, v = level.down(s_sup, v_sup, s_q, v_q, rel, geom.down_neighbors[l])
            rel = self._rel(q_pts, q_pts, geom.self_neighbors[l], radius, s_sup)
            for block in level.blocks:
                s, v = block(s, v, s, v, rel, geom.self_neighbors[l])
            encoder.append((s, v))
            s_sup, v_sup, sup_pts = s, v, q_pts
        s_up, v_up = encoder[-1]
        for l in range(cfg.num_levels - 2, cfg.dense_level - 1, -1):
            up = geom.up_neighbors[l]
            s_cat = torch.cat([encoder[l][0], s_up[up]], 1)
            v_cat = torch.cat([encoder[l][1], v_up[up]], 1)
            s_up, v_up = self.decoder[str(l)](s_cat, v_cat)
        return encoder, (s_up, v_up)

    @staticmethod
    def _positions(geom: CloudGeometry, level: int) -> torch.Tensor:
        """Positions of level `level`'s points within level `level-1`."""
        prev = geom.level_indices[level - 1]
        lookup = torch.full((geom.points.shape[0],), -1, dtype=torch.long, device=prev.device)
        lookup[prev] = torch.arange(len(prev), device=prev.device)
        return lookup[geom.level_indices[level]]

    @staticmethod
    def _rel(sup_pts, q_pts, nbr, radius, like):
        rel = (sup_pts[nbr] - q_pts[:, None, :]) / radius                      # float64
        return rel.to(dtype=like.dtype, device=like.device)


class FineHead(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        cv = config.vector_dims[config.dense_level]
        self.gram = nn.Linear(cv * cv, config.gram_dim)
        self.dustbin = nn.Parameter(torch.ones(1))

    def forward(self, dense: Features) -> torch.Tensor:
        s, v = dense
        gram = torch.einsum("ncx,ndx->ncd", v, v).flatten(1)
        return torch.cat([self.gram(gram), s], 1)                                 # (N, d_f)


@dataclass
class Registration:
    transform: np.ndarray              # (4, 4) float64, T_ref_src
    ref_indices: np.ndarray            # (M,) input indices of the reference points of each correspondence
    src_indices: np.ndarray            # (M,) input indices of the source points
    scores: np.ndarray                 # (M,)
    inlier_count: int
    inlier_ratio: float
    trace: Dict[str, torch.Tensor] = field(default_factory=dict, repr=False)


class BiEquiFormer(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config.validate()
        self.backbone = Backbone(config)
        self.transformer = CoarseTransformer(config)
        self.fine = FineHead(config)

    @property
    def dtype(self) -> torch.dtype:
        return self.fine.gram.weight.dtype

    def prepare(self, points, what: str = "cloud") -> CloudGeometry:
        return geometry.prepare_cloud(points, self.config, what)

    def encode(self, geom: CloudGeometry):
        device = self.fine.gram.weight.device
        if geom.points.device != device:
            geom = geom.to(device)
        encoder, dense = self.backbone(geom, self.dtype)
        return encoder, dense, self.fine(dense)

    def coarse_features(self, enc_x, enc_y, geom_x: CloudGeometry, geom_y: CloudGeometry, trace=None):
        dev = self.fine.gram.weight.device
        return self.transformer(enc_x[-1], enc_y[-1], geom_x.superpoints.to(dev), geom_y.superpoints.to(dev),
                                trace)

    def fine_scores(self, fine_x: torch.Tensor, fine_y: torch.Tensor, geom_x: CloudGeometry,
                    geom_y: CloudGeometry, pairs_x: torch.Tensor, pairs_y: torch.Tensor):
        """Sinkhorn log-assignments (K, P+1, P+1) for the coarse pairs, with the patch indices and sizes."""
        mx, my = geom_x.patch_counts[pairs_x], geom_y.patch_counts[pairs_y]
        # Pad only to the largest selected patch: padding never changes the result, only the cost.
        px = geom_x.patches[pairs_x][:, :int(mx.max())]                          # (K, P_x) dense positions
        py = geom_y.patches[pairs_y][:, :int(my.max())]
        dev = fine_x.device
        fx = fine_x[px.clamp(min=0).to(dev)]
        fy = fine_y[py.clamp(min=0).to(dev)]
        z = torch.einsum("kad,kbd->kab", fx, fy) / math.sqrt(self.config.fine_dim)
        log_p = matching.sinkhorn(z, mx.to(dev), my.to(dev), self.fine.dustbin, self.config.sinkhorn_iterations)
        return log_p, px, py, mx, my

    @torch.no_grad()
    def register(self, reference, source, trace: bool = False) -> Registration:
        cfg = self.config
        gx, gy = self.prepare(reference, "reference"), self.prepare(source, "source")
        t: Optional[dict] = {} if trace else None
        enc_x, dense_x, fine_x = self.encode(gx)
        enc_y, dense_y, fine_y = self.encode(gy)
        if t is not None:
            for name, g, enc, dense, fine in (("ref", gx, enc_x, dense_x, fine_x), ("src", gy, enc_y, dense_y, fine_y)):
                for l, (s, v) in enumerate(enc):
                    t[f"{name}.level{l}.indices"] = g.level_indices[l]
                    t[f"{name}.level{l}.scalars"], t[f"{name}.level{l}.vectors"] = s, v
                t[f"{name}.dense.scalars"], t[f"{name}.dense.vectors"] = dense
                t[f"{name}.fine_features"] = fine
                t[f"{name}.patches"] = g.patches
        fx, fy = self.coarse_features(enc_x, enc_y, gx, gy, t)
        ci, cj, cscore = matching.coarse_matching(fx, fy, cfg.num_correspondences)
        log_p, px, py, mx, my = self.fine_scores(fine_x, fine_y, gx, gy, ci.cpu(), cj.cpu())
        ref_pos, src_pos, weights, groups = [], [], [], []
        count = 0
        for k in range(len(ci)):
            m, n = int(mx[k]), int(my[k])
            scores = torch.exp(log_p[k, :m, :n]).double().cpu()
            a, b = torch.nonzero(matching.mutual_topk(scores, cfg.fine_topk, cfg.fine_confidence), as_tuple=True)
            ref_pos.append(px[k, a])
            src_pos.append(py[k, b])
            weights.append(scores[a, b])
            groups.append(slice(count, count + len(a)))
            count += len(a)
        ref_pos, src_pos, weights = torch.cat(ref_pos), torch.cat(src_pos), torch.cat(weights)
        dense_x = gx.level_points[cfg.dense_level]
        dense_y = gy.level_points[cfg.dense_level]
        if t is not None:
            t["ref.coarse_features"], t["src.coarse_features"] = fx, fy
            t["coarse.ref"], t["coarse.src"], t["coarse.scores"] = ci, cj, cscore
            t["fine.pair0.log_p"] = torch.cat([torch.cat([log_p[0, :int(mx[0]), :int(my[0])],
                                                          log_p[0, :int(mx[0]), -1:]], 1),
                                               torch.cat([log_p[0, -1:, :int(my[0])], log_p[0, -1:, -1:]], 1)], 0)
            t["fine.ref"], t["fine.src"], t["fine.scores"] = ref_pos, src_pos, weights
            t["fine.all_log_p"] = [log_p[k, :int(mx[k]), :int(my[k])] for k in range(len(ci))]
        t_centred = matching.local_to_global(dense_x[ref_pos], dense_y[src_pos], weights,
                                             groups, cfg)
        transform = geometry.translation(gx.centroid) @ t_centred @ geometry.translation(-gy.centroid)
        residual = torch.linalg.vector_norm(geometry.apply(t_centred, dense_y[src_pos]) - dense_x[ref_pos], dim=1)
        inliers = int((residual < cfg.acceptance_radius).sum())
        if t is not None:
            t["transform"] = transform
        ref_idx = gx.level_indices[cfg.dense_level][ref_pos]
        src_idx = gy.level_indices[cfg.dense_level][src_pos]
        return Registration(transform.numpy(), ref_idx.numpy(), src_idx.numpy(), weights.numpy(), inliers,
                            inliers / max(len(weights), 1), t or {})
