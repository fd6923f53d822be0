"""Multi-scale Local Feature Aggregation.

A *Local Feature Extraction* block is a dense graph convolution: for each
point and each of its k neighbours it forms
``(phi1(f_i), phi1(f_ij), phi1(f_i) - phi1(f_ij))``, passes it through a
skip-connection MLP and max-pools over the neighbours; blocks are densely
connected (the first emits ``width`` channels, each further one appends
``growth``). Two extractors at two neighbourhood sizes are fused by
*Attentional Feature Fusion*: ``a = sigmoid(MLP(maxpool(y1 + y2)))``,
``y = phi3(a * y1 + (1 - a) * y2)``.
"""

from __future__ import annotations

import torch
from torch import nn

from ._nn import gather, knn, mlp1d, mlp2d, pointwise_weight

__all__ = ["EdgeBlock", "LocalFeatureExtraction", "AttentionalFeatureFusion", "MultiScaleLocalFeatures"]


class EdgeBlock(nn.Module):
    """One graph-conv block: ``(B, C_in, N)`` + neighbours ``(B, k, N)`` -> ``(B, C_out, N)``."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.phi1 = mlp1d((c_in, c_out))
        self.body = mlp2d((3 * c_out, c_out, c_out))
        self.short = nn.Conv2d(3 * c_out, c_out, 1, bias=False)
        self._factored = None  # set by factor_() for inference

    def factor_(self) -> None:
        """Per-point factorisation of the first body layer and the shortcut (see :func:`ocmg_o3d.net._nn.factor_edge_layers`)."""
        w, b = pointwise_weight(self.body[0])
        ws, bs = pointwise_weight(self.short)
        c = w.shape[1] // 3  # edge feature (centre, neighbour, centre - neighbour), c channels each
        wc = torch.cat([w[:, :c] + w[:, 2 * c:], ws[:, :c] + ws[:, 2 * c:]])
        wn = torch.cat([w[:, c:2 * c] - w[:, 2 * c:], ws[:, c:2 * c] - ws[:, 2 * c:]])
        self._factored = (wc, wn, torch.cat([b, bs]), w.shape[0])

    def forward(self, f: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        h = self.phi1(f)
        if self._factored is not None:
            wc, wn, bias, c = self._factored
            pre = gather(torch.matmul(wn, h), idx).add_((torch.matmul(wc, h) + bias[:, None]).unsqueeze(2))
            return torch.relu((self.body[1:](pre[:, :c]) + pre[:, c:]).amax(dim=2))  # relu commutes with max
        nb = gather(h, idx)
        centre = h.unsqueeze(2).expand_as(nb)
        e = torch.cat([centre, nb, centre - nb], dim=1)
        return torch.relu(self.body(e) + self.short(e)).amax(dim=2)


class LocalFeatureExtraction(nn.Module):
    """Densely connected stack of :class:`EdgeBlock` at one neighbourhood size.

    Output channels: ``width + growth * (n_blocks - 1)``.
    """

    def __init__(self, c_in: int = 3, *, width: int = 24, growth: int = 12, n_blocks: int = 4, k: int = 16):
        super().__init__()
        self.k = k
        blocks, c = [EdgeBlock(c_in, width)], width
        for _ in range(n_blocks - 1):
            blocks.append(EdgeBlock(c, growth))
            c += growth
        self.blocks = nn.ModuleList(blocks)
        self.out_channels = c

    def forward(self, f: torch.Tensor, points: torch.Tensor, idx: torch.Tensor | None = None) -> torch.Tensor:
        """``f (B, C_in, N)``, ``points (B, 3, N)`` -> ``(B, out_channels, N)``."""
        if idx is None:
            idx = knn(points, points, self.k)
        y = self.blocks[0](f, idx)
        for blk in self.blocks[1:]:
            y = torch.cat([y, blk(y, idx)], dim=1)
        return y


class AttentionalFeatureFusion(nn.Module):
    """Channel attention between two feature maps of equal shape ``(B, C, N)``."""

    def __init__(self, channels: int, hidden: int | None = None):
        super().__init__()
        hidden = hidden or max(channels // 2, 8)
        self.mlp = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, channels))

    def forward(self, y1: torch.Tensor, y2: torch.Tensor) -> torch.Tensor:
        a = torch.sigmoid(self.mlp((y1 + y2).amax(dim=2))).unsqueeze(-1)
        return a * y1 + (1.0 - a) * y2


class MultiScaleLocalFeatures(nn.Module):
    """Two :class:`LocalFeatureExtraction` at ``k=scales``, fused, then ``phi3``.

    Parameters
    ----------
    scales : tuple of int, default (16, 32)
    width, growth, n_blocks : int
        Extractor sizes (default 24, 12, 4: 60 channels).
    out_channels : tuple of int, default (128, 256)
        ``phi3`` widths.
    """

    def __init__(self, scales=(16, 32), *, width: int = 24, growth: int = 12, n_blocks: int = 4,
                 out_channels=(128, 256)):
        super().__init__()
        self.extractors = nn.ModuleList(
            LocalFeatureExtraction(3, width=width, growth=growth, n_blocks=n_blocks, k=k) for k in scales)
        c = self.extractors[0].out_channels
        self.fusion = AttentionalFeatureFusion(c) if len(scales) > 1 else None
        self.phi3 = mlp1d((c, *out_channels))
        self.out_channels = out_channels[-1]
        self.scales = tuple(scales)

    def forward(self, points: torch.Tensor, idx: torch.Tensor | None = None) -> torch.Tensor:
        """``points (B, 3, N)`` -> ``(B, out_channels, N)``; ``idx (B, k, N)``: :func:`~ocmg_o3d.net._nn.knn`
        of ``points`` among themselves with ``k >= max(scales)`` (searched when missing)."""
        if idx is None:
            idx = knn(points, points, max(self.scales))  # one neighbour search, sliced per scale
        ys = [ex(points, points, idx[:, :ex.k]) for ex in self.extractors]
        y = ys[0] if self.fusion is None else self.fusion(ys[0], ys[1])
        return self.phi3(y)
