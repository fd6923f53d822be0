"""Refinement heads: unoriented normal and orientation sign.

*Position Feature Fusion* embeds each point's neighbour coordinates with a
Local Feature Extraction block (a ``3 + pos_channels``-d position code) and
merges it with the patch feature through residual blocks.
*Weighted Normal Prediction*: per-point weights ``w = 0.01 + sigmoid(phi9(f'))``,
``F_n = maxpool(phi10(f' * w))`` and a **bias-free** ``Linear(C, 3)``, so that
``n(-F_n) = -n(F_n)`` exactly.
*Orientation Sign Refinement*: ``F_n^+ = F_n * sgn_MST`` and ``F_n^- = -F_n^+``
(augmentation in feature space); two heads ``phi+`` / ``phi-`` score
``[F_n^+-, F_P, F_D]``; the output sign is ``sgn(phi+ - phi-)``.
*Point normals* (this project's patch-to-patch extension): each kept point's
fused feature, concatenated with ``F_n``, goes through a small MLP and a
bias-free linear map to its own unoriented normal.
"""

from __future__ import annotations

import torch
from torch import nn

from ._nn import ResBlock1d, knn, mlp1d, mlp_fc
from .local_features import LocalFeatureExtraction

__all__ = ["PositionFeatureFusion", "WeightedNormalPrediction", "SignRefinement", "PointNormalHead",
           "RESIDUAL_GAIN"]

#: Starting gain of the initial normal in residual heads (``n = normalize(W F + g n_init)``).
RESIDUAL_GAIN = 3.0


class PositionFeatureFusion(nn.Module):
    """``(p (B,3,M), f (B,C,M))`` -> ``f' (B, width, M)``."""

    def __init__(self, c_in: int, *, k: int = 16, pos_channels: int = 64, width: int = 128, n_blocks: int = 3):
        super().__init__()
        self.k = k
        self.pos = LocalFeatureExtraction(3, width=pos_channels, n_blocks=1, k=k)
        blocks = [ResBlock1d(c_in + 3 + pos_channels, width)]
        blocks += [ResBlock1d(width, width) for _ in range(n_blocks - 1)]
        self.blocks = nn.Sequential(*blocks)
        self.out_channels = width

    def forward(self, p: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        code = torch.cat([p, self.pos(p, p, knn(p, p, self.k))], dim=1)
        return self.blocks(torch.cat([f, code], dim=1))


class WeightedNormalPrediction(nn.Module):
    """Weighted pooling to the normal feature ``F_n (B, C)`` and a bias-free linear map to ``(B, 3)``."""

    def __init__(self, channels: int):
        super().__init__()
        self.phi9 = mlp1d((channels, channels // 2, 1), last_act=False)
        self.phi10 = mlp1d((channels, channels))
        self.linear = nn.Linear(channels, 3, bias=False)

    def forward(self, f: torch.Tensor):
        """Returns ``weights (B, M)``, ``F_n (B, C)``."""
        w = 0.01 + torch.sigmoid(self.phi9(f))
        return w.squeeze(1), self.phi10(f * w).amax(dim=2)

    def normal(self, F_n: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        """Unit normal from the normal feature (odd in ``F_n``), plus ``residual (B, 3)`` before normalising."""
        n = self.linear(F_n)
        if residual is not None:
            n = n + residual
        return n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)


class SignRefinement(nn.Module):
    """The two sign heads ``phi+`` and ``phi-`` on ``[F_n^+-, F_P, F_D]`` -> logits ``(B,)``.

    With ``augment=False`` (ablation) there is one head on ``[F_n^+, F_P, F_D]``
    and the second logit is its negative.
    """

    def __init__(self, c_normal: int, c_patch: int, c_sample: int, hidden=(512, 128), *, augment: bool = True):
        super().__init__()
        c = c_normal + c_patch + c_sample
        self.pos = mlp_fc((c, *hidden, 1))
        self.neg = mlp_fc((c, *hidden, 1)) if augment else None

    def forward(self, F_n: torch.Tensor, sgn_mst: torch.Tensor, F_P: torch.Tensor, F_D: torch.Tensor):
        f_pos = F_n * sgn_mst.unsqueeze(1)
        lp = self.pos(torch.cat([f_pos, F_P, F_D], dim=1)).squeeze(1)
        if self.neg is None:
            return lp, -lp
        return lp, self.neg(torch.cat([-f_pos, F_P, F_D], dim=1)).squeeze(1)


class PointNormalHead(nn.Module):
    """``(f' (B, C, M), F_n (B, C))`` -> unit normals ``(B, 3, M)`` of the kept points (sign arbitrary)."""

    def __init__(self, channels: int):
        super().__init__()
        self.mlp = mlp1d((2 * channels, channels, channels))
        self.linear = nn.Conv1d(channels, 3, 1, bias=False)

    def forward(self, f: torch.Tensor, F_n: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        """``residual (B, 3, M)`` (scaled initial normals) is added before normalising."""
        x = torch.cat([f, F_n.unsqueeze(-1).expand_as(f)], dim=1)
        n = self.linear(self.mlp(x))
        if residual is not None:
            n = n + residual
        return n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)
