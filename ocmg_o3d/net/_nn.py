"""Small torch building blocks shared by the network modules.

Tensors follow the channels-first convention of point networks:
features ``(B, C, N)``, points ``(B, 3, N)``; neighbour indices
``(B, k, N)`` (int64, into the last axis) and neighbour features
``(B, C, k, N)``: neighbours before points, so that max-pooling over the
neighbours (``amax(dim=2)``) runs over contiguous rows (11x faster than over
a last axis of ``k`` on this project's CPU, measured; the same numbers).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

__all__ = ["knn", "gather", "mlp1d", "mlp2d", "ResBlock1d", "mlp_fc", "fuse_batchnorm", "PointwiseMatmul", "convs_to_matmul",
           "pointwise_weight", "factor_edge_layers"]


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
    Tensor, shape (B, k, M), int64
        Row ``j`` holds each query's ``j``-th nearest point (nearest first), so
        ``idx[:, :k2]`` are the ``k2`` nearest for any ``k2 <= k``.
    """
    d = torch.cdist(queries.transpose(1, 2), points.transpose(1, 2))
    k = min(k, points.shape[-1])
    if d.requires_grad or d.device.type != "cpu" or d.dtype not in (torch.float32, torch.float64):
        return d.topk(k, dim=-1, largest=False, sorted=True).indices.transpose(1, 2)
    # inference on a CPU: numpy's partition, then a sort of the k kept, takes 0.60-0.65x the time of torch's topk
    # at the network's sizes (32 patches of 128 points, k = 16, cdist included, one core of this project's
    # machine) and gives the same indices where no two distances tie (BENCHMARKS.md section 5)
    dn = d.numpy()
    part = (np.argpartition(dn, k - 1, axis=-1)[..., :k] if k < dn.shape[-1]
            else np.broadcast_to(np.arange(k), dn.shape))
    order = np.argsort(np.take_along_axis(dn, part, axis=-1), axis=-1, kind="stable")
    return torch.from_numpy(np.take_along_axis(part, order, axis=-1).astype(np.int64, copy=False)).transpose(1, 2)


def gather(features: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Neighbour features: ``(B, C, N)`` gathered by ``(B, k, M)`` -> ``(B, C, k, M)``."""
    b, c, _ = features.shape
    _, k, m = idx.shape
    flat = idx.reshape(b, 1, k * m).expand(b, c, k * m)
    return features.gather(2, flat).reshape(b, c, k, m)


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


def fuse_batchnorm(module: nn.Module) -> nn.Module:
    """Fold every BatchNorm that directly follows a 1x1 conv or linear layer into it, in place.

    In eval mode, BatchNorm is a per-channel affine map, so ``bn(conv(x))``
    equals one conv with scaled weights and a shifted bias (to float rounding:
    about 1e-4 degrees on the predicted normals, measured). Saves the separate
    BatchNorm pass at inference. Only for a module in eval mode; returns it.
    """
    from torch.nn.utils.fusion import fuse_conv_bn_eval, fuse_linear_bn_eval

    if module.training:
        raise ValueError("fuse_batchnorm needs a module in eval mode (it folds the running statistics)")
    for seq in module.modules():
        if not isinstance(seq, nn.Sequential):
            continue
        items = list(seq._modules.items())
        for (name_a, a), (name_b, b) in zip(items[:-1], items[1:]):
            if not isinstance(b, (nn.BatchNorm1d, nn.BatchNorm2d)) or not b.track_running_stats:
                continue
            if isinstance(a, (nn.Conv1d, nn.Conv2d)):
                seq._modules[name_a] = fuse_conv_bn_eval(a, b)
            elif isinstance(a, nn.Linear):
                seq._modules[name_a] = fuse_linear_bn_eval(a, b)
            else:
                continue
            seq._modules[name_b] = nn.Identity()
    return module


class PointwiseMatmul(nn.Module):
    """A 1x1 convolution as one batched matmul: ``(B, C_in, *S) -> (B, C_out, *S)``.

    Same arithmetic as ``nn.Conv1d/Conv2d(C_in, C_out, 1)``, but on this
    project's CPU torch's oneDNN path for 1x1 convolutions ran 1.4-10x slower
    than ``torch.matmul`` at the network's shapes (e.g. 64 -> 64 channels on
    32 x 128 x 16 edges: 17.6 ms vs 3.2 ms, measured), so inference swaps them.
    """

    def __init__(self, conv: nn.Module):
        super().__init__()
        self.weight = nn.Parameter(conv.weight.detach().reshape(conv.out_channels, conv.in_channels).clone(),
                                   requires_grad=False)
        self.bias = None if conv.bias is None else nn.Parameter(conv.bias.detach().clone(), requires_grad=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c = x.shape[:2]
        y = torch.matmul(self.weight, x.reshape(b, c, -1))
        if self.bias is not None:
            y.add_(self.bias.view(1, -1, 1))
        return y.reshape(b, -1, *x.shape[2:])


def convs_to_matmul(module: nn.Module) -> nn.Module:
    """Replace every 1x1, stride-1, ungrouped Conv1d/Conv2d in ``module`` by :class:`PointwiseMatmul`, in place."""
    for parent in module.modules():
        for name, child in list(parent._modules.items()):
            if (isinstance(child, (nn.Conv1d, nn.Conv2d)) and all(k == 1 for k in child.kernel_size)
                    and all(st == 1 for st in child.stride) and child.groups == 1
                    and all(p == 0 for p in child.padding) and all(d == 1 for d in child.dilation)):
                parent._modules[name] = PointwiseMatmul(child)
    return module


def pointwise_weight(layer: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """``(W (C_out, C_in), b (C_out,))`` of a 1x1 Conv1d/Conv2d or :class:`PointwiseMatmul` (zero bias if none)."""
    if isinstance(layer, PointwiseMatmul):
        w = layer.weight
    elif isinstance(layer, (nn.Conv1d, nn.Conv2d)) and all(k == 1 for k in layer.kernel_size):
        w = layer.weight.reshape(layer.out_channels, layer.in_channels)
    else:
        raise TypeError(f"expected a 1x1 convolution or PointwiseMatmul; got {type(layer).__name__}")
    b = torch.zeros(w.shape[0], dtype=w.dtype, device=w.device) if layer.bias is None else layer.bias
    return w.detach().clone(), b.detach().clone()


def factor_edge_layers(module: nn.Module) -> nn.Module:
    """Precompute, in place, the per-point factorisation of every edge MLP's first layer (inference only).

    An edge feature such as ``(f_i, f_j, f_i - f_j)`` enters a linear layer,
    so ``W (f_i, f_j, f_i - f_j) + b = (W_1 + W_3) f_i + b + (W_2 - W_3) f_j``:
    both terms are computed once per point and only added per edge (one
    gather), instead of concatenating and multiplying ``k`` edges per point.
    The same numbers to float rounding. Calls ``factor_()`` of every
    submodule that has one (:class:`ocmg_o3d.net.local_features.EdgeBlock`,
    :class:`ocmg_o3d.net.hierarchy.HierarchyLayer`). Only for a module in eval
    mode; returns it.
    """
    if module.training:
        raise ValueError("factor_edge_layers needs a module in eval mode (training uses the unfactored layers)")
    for m in module.modules():
        if hasattr(m, "factor_"):
            m.factor_()
    return module
