"""Coarse transformer on superpoints (docs/MODEL.md §5): geometric structure embedding, intra-cloud self
attention on scalars and vectors, invariant cross attention, and the equivariant pair cross attention."""
from __future__ import annotations

import math
from typing import Tuple

import torch
from torch import nn

from .config import ModelConfig
from .geometry import tie_key
from .layers import HybridFFN, VNLinear, VNRMSNorm, layer_norm, vn_linear, vnorm

Features = Tuple[torch.Tensor, torch.Tensor]   # scalars (N, d), vectors (N, d_v, 3)


def sinusoid(u: torch.Tensor, dim: int) -> torch.Tensor:
    """Interleaved sinusoidal embedding (..., ) -> (..., dim)."""
    t = torch.arange(dim // 2, dtype=u.dtype, device=u.device)
    omega = torch.exp(-2.0 * t * math.log(10000.0) / dim)
    x = u[..., None] * omega
    # Written in place: torch.stack on a new last axis of size 2 is a slow strided copy on the CPU.
    out = torch.empty(x.shape + (2,), dtype=u.dtype, device=u.device)
    torch.sin(x, out=out[..., 0])
    torch.cos(x, out=out[..., 1])
    return out.flatten(-2)


def geometric_indices(points: torch.Tensor, config: ModelConfig):
    """Float64 distance index (N, N) and angle indices (N, N, k_a) of one cloud's superpoints."""
    n = points.shape[0]
    diff = points[None, :, :] - points[:, None, :]                     # (i, j, 3) = x_j - x_i
    dist = torch.sqrt((diff * diff).sum(-1))
    rho = dist / config.sigma_d
    k_a = min(config.angle_k, n - 1)
    if k_a == 0:
        return rho, None
    sq = torch.from_numpy(tie_key((diff * diff).sum(-1).cpu().numpy())).to(points.device)
    order = torch.sort(sq, dim=1, stable=True).indices[:, :k_a + 1]      # (N, k_a + 1)
    anchors = []
    for i in range(n):
        row = order[i]
        anchors.append(row[row != i][:k_a])
    anchors = torch.stack(anchors)                                       # (N, k_a)
    ref_vec = diff[torch.arange(n, device=points.device)[:, None], anchors]                    # (i, m, 3) = x_m - x_i
    cross = torch.linalg.cross(ref_vec[:, None, :, :].expand(n, n, k_a, 3),
                               diff[:, :, None, :].expand(n, n, k_a, 3), dim=-1)
    sin_part = torch.sqrt((cross * cross).sum(-1))
    cos_part = (ref_vec[:, None, :, :] * diff[:, :, None, :]).sum(-1)
    alpha = torch.atan2(sin_part, cos_part) * (180.0 / math.pi) / config.sigma_a
    return rho, alpha


class GeometricEmbedding(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        self.dist_proj = nn.Linear(config.geo_dim, config.geo_dim)
        self.angle_proj = nn.Linear(config.geo_dim, config.geo_dim)

    def forward(self, points: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
        rho, alpha = geometric_indices(points, self.config)
        d = self.config.geo_dim
        r = self.dist_proj(sinusoid(rho.to(dtype), d))
        if alpha is not None:
            # max with indices, not amax: the same values, and a backward pass that is a scatter instead of a
            # tie mask over the (N, N, k_a, d_g) tensor (half the embedding's training cost).
            r = r + self.angle_proj(sinusoid(alpha.to(dtype), d)).max(dim=2).values
        return r                                                          # (N, N, d_g)


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    return x.reshape(x.shape[0], heads, -1)


class SelfAttention(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        d, dv, h = config.d_model, config.d_vector, config.num_heads
        self.heads = h
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.geo_proj = nn.Linear(config.geo_dim, d, bias=False)
        self.qv, self.kv = VNLinear(dv, h), VNLinear(dv, h)
        self.vv, self.ov = VNLinear(dv, dv), VNLinear(dv, dv)
        self.norm_s = layer_norm(d)
        self.norm_v = VNRMSNorm(dv)

    def forward(self, s: torch.Tensor, v: torch.Tensor, geo: torch.Tensor) -> Features:
        h = self.heads
        n, d = s.shape
        dh = d // h
        q, k, vs = split_heads(self.q(s), h), split_heads(self.k(s), h), split_heads(self.v(s), h)
        w_r = self.geo_proj.weight.reshape(h, dh, -1)                      # (H, d_h, d_g)
        q_geo = torch.einsum("nhe,hef->nhf", q, w_r)                        # (N, H, d_g)
        e = torch.einsum("nhe,mhe->hnm", q, k) + torch.einsum("nhf,nmf->hnm", q_geo, geo)
        e = e / math.sqrt(dh) + torch.einsum("nhx,mhx->hnm", self.qv(v), self.kv(v))
        a = torch.softmax(e, dim=-1)
        out_s = torch.einsum("hnm,mhe->nhe", a, vs).reshape(n, d)
        s = self.norm_s(s + self.o(out_s))
        w = self.vv(v).reshape(n, h, -1, 3)
        u = torch.einsum("hnm,mhcx->nhcx", a, w).reshape(n, -1, 3)
        v = self.norm_v(v + self.ov(u))
        return s, v


class CrossAttention(nn.Module):
    """Invariant cross attention on scalars; also returns the head-averaged soft assignment."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        d = config.d_model
        self.heads = config.num_heads
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.norm_s = layer_norm(d)

    def forward(self, s_x: torch.Tensor, s_y: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h = self.heads
        n, d = s_x.shape
        dh = d // h
        q, k, vs = split_heads(self.q(s_x), h), split_heads(self.k(s_y), h), split_heads(self.v(s_y), h)
        a = torch.softmax(torch.einsum("nhe,mhe->hnm", q, k) / math.sqrt(dh), dim=-1)
        out = torch.einsum("hnm,mhe->nhe", a, vs).reshape(n, d)
        return self.norm_s(s_x + self.o(out)), a.mean(0)


class PairAttention(nn.Module):
    """Equivariant cross attention through soft partners and the bi-equivariant alignment (MODEL.md §5.4c)."""

    def __init__(self, config: ModelConfig):
        super().__init__()
        d, dv, h = config.d_model, config.d_vector, config.num_heads
        self.heads = h
        self.q, self.k, self.v, self.o = (nn.Linear(d, d) for _ in range(4))
        self.qv, self.kv = VNLinear(dv, h), VNLinear(dv, h)
        self.vv, self.ov = VNLinear(dv, dv), VNLinear(dv, dv)
        self.phi_norm = layer_norm(dv)
        self.norm_s = layer_norm(d)
        self.norm_v = VNRMSNorm(dv)

    def align(self, v_x: torch.Tensor, partner_v: torch.Tensor) -> torch.Tensor:
        """α_j[c] = B_j · P_j[c] with B_j = mean_c φ(V_x[j,c] ⊗ P_j[c]): frame of X, invariant to Y's pose."""
        norm = vnorm(v_x) * vnorm(partner_v)                                # (N, d_v) Frobenius norms
        scale = self.phi_norm(norm) / norm                                  # φ = LN(‖F‖)·F/‖F‖
        b = torch.einsum("nc,nca,ncb->nab", scale, v_x, partner_v) / v_x.shape[1]   # (N, 3, 3)
        return torch.einsum("nab,ncb->nca", b, partner_v)

    def forward(self, s_x: torch.Tensor, v_x: torch.Tensor, s_y: torch.Tensor, v_y: torch.Tensor,
                assignment: torch.Tensor) -> Features:
        h = self.heads
        n, d = s_x.shape
        dh = d // h
        partner_s = assignment @ s_y                                        # (N_x, d)
        partner_v = torch.einsum("nm,mcx->ncx", assignment, v_y)            # (N_x, d_v, 3)
        aligned = self.align(v_x, partner_v)
        q, k, vs = split_heads(self.q(s_x), h), split_heads(self.k(partner_s), h), split_heads(self.v(partner_s), h)
        e = torch.einsum("nhe,mhe->hnm", q, k) / math.sqrt(dh)
        e = e + torch.einsum("nhx,mhx->hnm", self.qv(v_x), self.kv(aligned))
        a = torch.softmax(e, dim=-1)
        s = self.norm_s(s_x + self.o(torch.einsum("hnm,mhe->nhe", a, vs).reshape(n, d)))
        w = self.vv(aligned).reshape(n, h, -1, 3)
        u = torch.einsum("hnm,mhcx->nhcx", a, w).reshape(n, -1, 3)
        return s, self.norm_v(v_x + self.ov(u))


class Block(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        self.self_attn = SelfAttention(config)
        self.self_ffn = HybridFFN(config.d_model, config.d_vector)
        self.cross_attn = CrossAttention(config)
        self.pair_attn = PairAttention(config)
        self.pair_ffn = HybridFFN(config.d_model, config.d_vector)

    def forward(self, x: Features, y: Features, geo_x: torch.Tensor, geo_y: torch.Tensor):
        x = self.self_ffn(*self.self_attn(*x, geo_x))
        y = self.self_ffn(*self.self_attn(*y, geo_y))
        sx_c, a_xy = self.cross_attn(x[0], y[0])
        sy_c, a_yx = self.cross_attn(y[0], x[0])
        x_new = self.pair_ffn(*self.pair_attn(sx_c, x[1], y[0], y[1], a_xy))
        y_new = self.pair_ffn(*self.pair_attn(sy_c, y[1], x[0], x[1], a_yx))
        return x_new, y_new


class CoarseTransformer(nn.Module):
    def __init__(self, config: ModelConfig):
        super().__init__()
        cs, cv = config.scalar_dims[-1], config.vector_dims[-1]
        self.in_proj_s = nn.Linear(cs, config.d_model)
        self.in_proj_v = VNLinear(cv, config.d_vector)
        self.geo = GeometricEmbedding(config)
        self.blocks = nn.ModuleList(Block(config) for _ in range(config.num_blocks))
        self.out_proj = nn.Linear(config.d_model, config.d_model)

    def forward(self, feats_x: Features, feats_y: Features, points_x: torch.Tensor, points_y: torch.Tensor,
                trace: dict = None):
        dtype = feats_x[0].dtype
        geo_x, geo_y = self.geo(points_x, dtype), self.geo(points_y, dtype)
        x = (self.in_proj_s(feats_x[0]), self.in_proj_v(feats_x[1]))
        y = (self.in_proj_s(feats_y[0]), self.in_proj_v(feats_y[1]))
        if trace is not None:
            trace["ref.geo_embedding"], trace["src.geo_embedding"] = geo_x, geo_y
        for b, block in enumerate(self.blocks):
            x, y = block(x, y, geo_x, geo_y)
            if trace is not None:
                trace[f"ref.block{b}.scalars"], trace[f"ref.block{b}.vectors"] = x
                trace[f"src.block{b}.scalars"], trace[f"src.block{b}.vectors"] = y
        fx = nn.functional.normalize(self.out_proj(x[0]), dim=-1, eps=1e-12)
        fy = nn.functional.normalize(self.out_proj(y[0]), dim=-1, eps=1e-12)
        return fx, fy
