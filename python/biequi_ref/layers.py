"""Hybrid scalar/vector layers (docs/MODEL.md §4, §5.4 HybridFFN).

Shapes: scalars (N, C), vectors (N, C, 3). A VN-linear weight (C_out, C_in) maps V ↦ W·V per point, so it
commutes with any rotation acting on the last axis.
"""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import nn
import torch.nn.functional as F

NORM_EPS = 1e-8      # inside the square root of every vector norm
VNRMS_EPS = 1e-6
LN_EPS = 1e-5
LEAKY_SLOPE = 0.1


def vnorm(v: torch.Tensor) -> torch.Tensor:
    """Per-channel norm of (..., C, 3) vectors with the contract's ε: (..., C)."""
    return torch.sqrt((v * v).sum(-1) + NORM_EPS)


def vn_linear(weight: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(C_out, C_in) · (..., C_in, 3) -> (..., C_out, 3)."""
    return torch.einsum("oc,...ck->...ok", weight, v)


class VNLinear(nn.Module):
    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.weight = nn.Parameter(torch.randn(c_out, c_in) / c_in ** 0.5)

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        return vn_linear(self.weight, v)


class VNRMSNorm(nn.Module):
    """V_c ← γ_c · V_c / sqrt(mean_c ‖V_c‖² + ε): acts on norms only, keeps no statistics."""

    def __init__(self, channels: int):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels))

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        ms = (v * v).sum(-1).mean(-1, keepdim=True)              # (..., 1)
        return v * (self.weight / torch.sqrt(ms + VNRMS_EPS))[..., None]


def layer_norm(channels: int) -> nn.LayerNorm:
    return nn.LayerNorm(channels, eps=LN_EPS)


def leaky(x: torch.Tensor) -> torch.Tensor:
    return F.leaky_relu(x, LEAKY_SLOPE)


class HybridConv(nn.Module):
    """k-NN aggregation over relative geometry and neighbour features (MODEL.md §4.1)."""

    def __init__(self, cs_in: int, cv_in: int, cs_out: int, cv_out: int, residual: bool):
        super().__init__()
        if residual and (cs_in, cv_in) != (cs_out, cv_out):
            raise ValueError("a residual HybridConv keeps its widths")
        self.residual = residual
        if cv_in > 0:
            self.vec_nbr = VNLinear(cv_in, cv_out)
            self.vec_ctr = VNLinear(cv_in, cv_out)
        self.vec_rel = VNLinear(1, cv_out)
        self.sca_nbr = nn.Linear(cs_in, cs_out, bias=False)
        self.sca_ctr = nn.Linear(cs_in, cs_out)
        self.sca_rel = nn.Linear(1, cs_out, bias=False)
        self.sca_norm = nn.Linear(cv_out, cs_out, bias=False)
        self.gate = nn.Linear(cs_out, cv_out)
        self.norm_s = layer_norm(cs_out)
        self.norm_v = VNRMSNorm(cv_out)
        self.cv_in = cv_in

    def forward(self, s_sup: torch.Tensor, v_sup: Optional[torch.Tensor], s_q: torch.Tensor,
                v_q: Optional[torch.Tensor], rel: torch.Tensor, nbr: torch.Tensor
                ) -> Tuple[torch.Tensor, torch.Tensor]:
        # rel: (Q, K, 3) relative vectors (p_j - p_i)/r; nbr: (Q, K) support indices.
        m = self.vec_rel.weight[None, None, :, 0, None] * rel[:, :, None, :]        # (Q, K, C', 3)
        if self.cv_in > 0:
            m = m + self.vec_nbr(v_sup)[nbr] + self.vec_ctr(v_q)[:, None]
        n = vnorm(m)                                                                # (Q, K, C')
        rho = torch.linalg.vector_norm(rel, dim=-1, keepdim=True)                  # (Q, K, 1)
        h = self.sca_nbr(s_sup)[nbr] + self.sca_ctr(s_q)[:, None] + self.sca_rel(rho) + self.sca_norm(n)
        g = torch.sigmoid(self.gate(h))                                             # (Q, K, C')
        s_out = self.norm_s(leaky(h).mean(1))
        v_out = self.norm_v((g[..., None] * m).mean(1))
        if self.residual:
            return s_q + s_out, v_q + v_out
        return s_out, v_out


class HybridUnary(nn.Module):
    """Pointwise hybrid layer used by the decoder (MODEL.md §4.2)."""

    def __init__(self, cs_in: int, cv_in: int, cs_out: int, cv_out: int):
        super().__init__()
        self.vec = VNLinear(cv_in, cv_out)
        self.sca = nn.Linear(cs_in, cs_out)
        self.sca_norm = nn.Linear(cv_out, cs_out, bias=False)
        self.gate = nn.Linear(cs_out, cv_out)
        self.norm_s = layer_norm(cs_out)
        self.norm_v = VNRMSNorm(cv_out)

    def forward(self, s: torch.Tensor, v: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        m = self.vec(v)
        h = self.sca(s) + self.sca_norm(vnorm(m))
        g = torch.sigmoid(self.gate(h))
        return self.norm_s(leaky(h)), self.norm_v(g[..., None] * m)


class HybridFFN(nn.Module):
    """Feed-forward block over scalars and vectors with invariant gating (MODEL.md §5.4)."""

    def __init__(self, d: int, d_v: int):
        super().__init__()
        self.vec_in = VNLinear(d_v, d_v)
        self.vec_out = VNLinear(d_v, d_v)
        self.fc1 = nn.Linear(d + d_v, 2 * d)
        self.fc2 = nn.Linear(2 * d, d)
        self.gate = nn.Linear(2 * d, d_v)
        self.norm_s = layer_norm(d)
        self.norm_v = VNRMSNorm(d_v)

    def forward(self, s: torch.Tensor, v: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        n = vnorm(self.vec_in(v))
        h = torch.relu(self.fc1(torch.cat([s, n], -1)))
        s = self.norm_s(s + self.fc2(h))
        v = self.norm_v(v + torch.sigmoid(self.gate(h))[..., None] * self.vec_out(v))
        return s, v
