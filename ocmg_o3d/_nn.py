"""Small torch building blocks shared by the network modules.

Tensors follow the channels-first convention of point networks:
features ``(B, C, N)``, neighbour features ``(B, C, N, k)``, points
``(B, 3, N)``, neighbour indices ``(B, N, k)`` (int64, into the last axis).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["knn", "gather", "mlp1d", "mlp2d", "ResBlock1d", "mlp_fc"]


def knn(queries: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices of the ``k`` nearest ``points`` of each query (self included).

    Parameters
    ----------
    queries : Tensor, shape (B, 3, M)
    points : Tensor, shape (B, 3, N)
    k : int
        Clamped to ``N``.

    Returns
    -------
    Tensor, shape (B, M, k), int64
    """
    d = torch.cdist(queries.transpose(1, 2), points.transpose(1, 2))
    return d.topk(min(k, points.shape[-1]), dim=-1, largest=False, sorted=True).indices


def gather(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Neighbour features: ``(B, C, N)`` gathered by ``(B, M, k)`` -> ``(B, C, M, k)``."""
    b, c, _ = features.shape
    _, m, k = idx.shape
    flat = idx.reshape(b, 1, m * k).expand(b, c, m * k)
    return features.gather(2, flat).reshape(b, c, m, k)


def _mlp(layer, norm, channels, last_act: bool) -> nn.Sequential:
    """``layer(a, b, bias) + norm(b) + ReLU`` per step; the last step plain (with bias) unless ``last_act``."""
    layers = []
    for i, (a, b) in enumerate(zip(channels[:-1], channels[1:])):
        act = i < len(channels) - 2 or last_act
        layers.append(layer(a, b, not act))
        if act:
            layers += [norm(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def mlp1d(channels, *, last_act: bool = True) -> nn.Sequential:
    """Shared per-point MLP (1x1 Conv1d + BatchNorm + ReLU)."""
    return _mlp(lambda a, b, bias: nn.Conv1d(a, b, 1, bias=bias), nn.BatchNorm1d, channels, last_act)


def mlp2d(channels, *, last_act: bool = True) -> nn.Sequential:
    """Shared per-edge MLP (1x1 Conv2d + BatchNorm + ReLU)."""
    return _mlp(lambda a, b, bias: nn.Conv2d(a, b, 1, bias=bias), nn.BatchNorm2d, channels, last_act)


def mlp_fc(channels, *, last_act: bool = False) -> nn.Sequential:
    """Fully connected MLP on ``(B, C)`` vectors (Linear + BatchNorm + ReLU)."""
    return _mlp(lambda a, b, bias: nn.Linear(a, b), nn.BatchNorm1d, channels, last_act)


class ResBlock1d(nn.Module):
    """Residual per-point block: ``relu(x W1) W2 + shortcut(x)``, then ReLU (the paper's skip-connection block)."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.body = nn.Sequential(nn.Conv1d(c_in, c_out, 1, bias=False), nn.BatchNorm1d(c_out), nn.ReLU(inplace=True),
                                  nn.Conv1d(c_out, c_out, 1, bias=False), nn.BatchNorm1d(c_out))
        self.short = nn.Identity() if c_in == c_out else nn.Sequential(nn.Conv1d(c_in, c_out, 1, bias=False),
                                                                      nn.BatchNorm1d(c_out))
        self.act = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.act(self.body(x) + self.short(x))
