"""QSTN: a PointNet that predicts a rotation as a unit quaternion.

PointNet ``3 -> 64 -> 128 -> 1024``, max-pool, ``1024 -> 512 -> 256 -> 4``;
the identity quaternion is added to the output so an untrained QSTN starts
near the identity, then it is normalised and turned into ``R`` (det +1).
Points (rows) are rotated as ``P R``.
"""

from __future__ import annotations

import torch
from torch import nn

from ._nn import mlp1d, mlp_fc

__all__ = ["QSTN", "quaternion_to_matrix"]


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(B, 3, 3)`` from quaternions ``(B, 4)`` as ``(w, x, y, z)``; normalised first."""
    q = q / q.norm(dim=1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=1).reshape(-1, 3, 3)


class QSTN(nn.Module):
    """Quaternion spatial transformer.

    Parameters
    ----------
    widths : tuple of int, default (64, 128, 1024)
        Per-point layer widths.
    fc : tuple of int, default (512, 256)
        Fully connected widths before the 4-d output.
    """

    def __init__(self, widths=(64, 128, 1024), fc=(512, 256)):
        super().__init__()
        self.point = mlp1d((3, *widths))
        self.head = mlp_fc((widths[-1], *fc, 4))
        self.register_buffer("identity", torch.tensor([1.0, 0.0, 0.0, 0.0]), persistent=False)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """``points (B, 3, N)`` -> rotation ``R (B, 3, 3)``."""
        g = self.point(points).amax(dim=2)
        return quaternion_to_matrix(self.head(g) + self.identity)
