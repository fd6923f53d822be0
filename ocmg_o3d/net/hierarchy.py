"""Hierarchical Geometric Information Fusion.

The points of a patch are ordered by distance to the query, so keeping the
first ``N_{h+1} = round(rho_h * N_h)`` points shrinks the patch around its
centre. Layer ``h`` computes

- a global vector ``G_h = phi6(maxpool(phi5(f_h)))`` (``global_channels``),
- a local structure of each kept point from its ``s_h`` neighbours among the
  ``N_h`` points: odd layers (1st, 3rd, ...) use positions,
  ``Concat(p_i, p_i - p_ij, phi8(p_i - p_ij))``; even layers high-level
  features, ``Concat(p_i, p_i - p_ij, f_i - f_ij)``;
  ``g_{h+1} = maxpool(phi7(.)) + g_h`` (residual when available),
- ``f_{h+1} = phi4(G_h, G_{h-1}, g_{h+1}) + f_h`` on the kept points
  (cross-scale: the previous layer's global vector is an input too).
"""

from __future__ import annotations

import torch
from torch import nn

from ._nn import gather, knn, mlp1d, mlp2d, pointwise_weight

__all__ = ["HierarchyLayer", "HierarchicalFusion"]


class HierarchyLayer(nn.Module):
    """One downsampling layer (see the module docstring)."""

    def __init__(self, channels: int, global_channels: int, k: int, odd: bool, pos_channels: int = 32):
        super().__init__()
        self.k, self.odd = k, odd
        self.phi5 = mlp1d((channels, channels))
        self.phi6 = nn.Sequential(nn.Linear(channels, global_channels), nn.ReLU(inplace=True))
        if odd:
            self.phi8 = mlp2d((3, pos_channels))
            c_local = 6 + pos_channels
        else:
            self.phi8 = None
            c_local = 6 + channels
        self.phi7 = mlp2d((c_local, channels, channels))
        self.phi4 = mlp1d((2 * global_channels + channels, channels), last_act=False)
        self._factored = None  # set by factor_() for inference

    def factor_(self) -> None:
        """Per-point factorisation of ``phi7``'s first layer in even layers (see
        :func:`ocmg_o3d.net._nn.factor_edge_layers`).

        There the input ``(p_i, p_i - p_j, f_i - f_j)`` gives
        ``(W_c + W_r) p_i + W_f f_i + b - (W_r p_j + W_f f_j)``. Odd layers are left as they are: their
        ``phi8(p_i - p_j)`` part stays per edge, and factoring the rest made them slower (measured).
        """
        if self.odd:
            return
        w, b = pointwise_weight(self.phi7[0])
        self._factored = (w[:, :3], w[:, 3:6], w[:, 6:], b)  # W_c, W_r, W_f, b

    def forward(self, p, f, g_prev, G_prev, n_next: int, idx=None):
        """
        Parameters
        ----------
        p : Tensor (B, 3, N_h);  f : Tensor (B, C, N_h)
        g_prev : Tensor (B, C, N_h) or None;  G_prev : Tensor (B, Cg) or None
        n_next : int
        idx : Tensor (B, k', N_h) int64, optional
            :func:`~ocmg_o3d.net._nn.knn` of ``p`` among itself with ``k' >= k``;
            the kept points are the first ``n_next``, so their neighbours are
            ``idx[:, :k, :n_next]`` (searched when missing).

        Returns
        -------
        p_next (B, 3, n_next), f_next (B, C, n_next), g_next (B, C, n_next), G_h (B, Cg)
        """
        G = self.phi6(self.phi5(f).amax(dim=2))
        if G_prev is None:
            G_prev = torch.zeros_like(G)
        p_next = p[:, :, :n_next]
        idx = knn(p_next, p, self.k) if idx is None else idx[:, :min(self.k, p.shape[-1]), :n_next]
        if self._factored is not None:
            g = self._factored_local(p, f, p_next, idx, n_next)
        else:
            g = self._local(p, f, p_next, idx, n_next)
        if g_prev is not None:
            g = g + g_prev[:, :, :n_next]
        glob = torch.cat([G, G_prev], dim=1).unsqueeze(-1).expand(-1, -1, n_next)
        f_next = self.phi4(torch.cat([glob, g], dim=1)) + f[:, :, :n_next]
        return p_next, f_next, g, G

    def _local(self, p, f, p_next, idx, n_next):
        """``maxpool(phi7(local structure))`` as the paper writes it: ``(B, C, n_next)``."""
        rel = p_next.unsqueeze(2) - gather(p, idx)  # p_i - p_ij
        centre = p_next.unsqueeze(2).expand_as(rel)
        if self.odd:
            local = torch.cat([centre, rel, self.phi8(rel)], dim=1)
        else:
            df = f[:, :, :n_next].unsqueeze(2) - gather(f, idx)
            local = torch.cat([centre, rel, df], dim=1)
        return self.phi7(local).amax(dim=2)

    def _factored_local(self, p, f, p_next, idx, n_next):
        """:meth:`_local` of an even layer with ``phi7``'s first layer applied per point (same numbers)."""
        w_c, w_r, w_f, b = self._factored
        per_point = torch.matmul(w_r, p) + torch.matmul(w_f, f)  # W_r p_j + W_f f_j, subtracted per edge
        centre = torch.matmul(w_c, p_next) + per_point[:, :, :n_next] + b[:, None]  # (W_c + W_r) p_i + W_f f_i + b
        pre = gather(per_point, idx).neg_().add_(centre.unsqueeze(2))
        return self.phi7[1:](pre).amax(dim=2)


class HierarchicalFusion(nn.Module):
    """Stack of :class:`HierarchyLayer` with keep ratios ``ratios`` and neighbour sizes ``ks``.

    ``forward(p (B,3,N), f (B,C,N), idx=None)`` returns ``(p_last, f_last, [G_1, ..., G_L])``;
    ``idx (B, k', N)``, the neighbours of ``p`` among itself with ``k'`` at least the first layer's ``k``,
    saves that layer's search;
    with ``output_global`` a global vector of the last layer's output is
    appended (for branches that use only the globals, such as ``D``).
    """

    def __init__(self, channels: int, global_channels: int, ratios, ks, *, output_global: bool = False):
        super().__init__()
        self.out_global = (nn.Sequential(mlp1d((channels, channels)), _MaxPool(),
                                         nn.Linear(channels, global_channels), nn.ReLU(inplace=True))
                           if output_global else None)
        if len(ratios) != len(ks):
            raise ValueError(f"ratios ({len(ratios)}) and ks ({len(ks)}) differ in length")
        self.ratios = tuple(float(r) for r in ratios)
        self.layers = nn.ModuleList(
            HierarchyLayer(channels, global_channels, k, odd=(i % 2 == 0)) for i, k in enumerate(ks))

    def sizes(self, n: int) -> list[int]:
        """Point counts after each layer for an input of ``n`` points."""
        out = []
        for r in self.ratios:
            n = max(1, int(round(n * r)))
            out.append(n)
        return out

    @staticmethod
    def kept(n: int, ratios) -> int:
        """Points left after layers with keep ratios ``ratios`` (without building a model)."""
        for r in ratios:
            n = max(1, int(round(n * float(r))))
        return n

    def forward(self, p: torch.Tensor, f: torch.Tensor, idx: torch.Tensor | None = None):
        g, G, globals_ = None, None, []
        for layer, n_next in zip(self.layers, self.sizes(p.shape[-1])):
            p, f, g, G = layer(p, f, g, G, n_next, idx)
            idx = None  # a search over the input points serves the first layer only
            globals_.append(G)
        if self.out_global is not None:
            globals_.append(self.out_global(f))
        return p, f, globals_


class _MaxPool(nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.amax(dim=2)
