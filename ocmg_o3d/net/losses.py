"""The paper's five losses (section "Loss Function").

With ``t`` the CND-modified target (normal of the nearest clean point, in the
patch frame), ``n_u`` the unoriented prediction, ``R`` the QSTN rotation:

- ``L1 = |t x n_u|`` (sine loss);
- ``L2 = |(t R) x z|`` (the QSTN's z-axis should follow the normal);
- ``L3 = mean_i (w_i - w*_i)^2`` with ``w*_i = exp(-(p_i . t)^2 / delta^2)``,
  ``delta = max(0.05^2, 0.3 mean_i (p_i . t)^2)`` over the ``M`` kept points;
- ``L4 = BCE(phi+, [sgn_MST n_u . t > 0]) + BCE(phi-, [-sgn_MST n_u . t > 0])``;
- ``L5 = exp(-(sigmoid(phi+) - sigmoid(phi-))^2)`` (contrastive).

Total ``0.1 L1 + 0.5 L2 + 1 L3 + 0.1 L4 + 0.1 L5`` (batch means). With the
patch-to-patch head (:class:`ocmg_o3d.net.heads.PointNormalHead`) a sixth term
``L6 = mean_i |t_i x n_i|`` over the kept points is added with weight
:data:`POINT_WEIGHT`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["WEIGHTS", "POINT_WEIGHT", "sine_loss", "point_sine_loss", "qstn_z_loss", "weight_targets", "weight_loss", "sign_loss",
           "contrastive_loss", "total_loss"]

#: Paper weights of L1..L5.
WEIGHTS = (0.1, 0.5, 1.0, 0.1, 0.1)
#: Weight of L6 (per-point sine loss of the patch-to-patch head); not from the paper.
POINT_WEIGHT = 0.2


def sine_loss(n: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """L1: mean ``|t x n|`` over the batch (``(B, 3)`` each)."""
    return torch.linalg.cross(t, n, dim=1).norm(dim=1).mean()


def point_sine_loss(n: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """L6: mean ``|t_i x n_i|`` over ``(B, M, 3)`` predictions and targets (sign-free)."""
    return torch.linalg.cross(t, n, dim=2).norm(dim=2).mean()


def qstn_z_loss(rotation: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """L2: mean ``|(t R) x z|``: the xy-length of the target in the QSTN frame."""
    tr = torch.bmm(t.unsqueeze(1), rotation).squeeze(1)
    return tr[:, :2].norm(dim=1).mean()


def weight_targets(points: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``w*`` of L3 for kept points ``(B, M, 3)`` and targets ``(B, 3)`` -> ``(B, M)``."""
    d2 = torch.einsum("bmi,bi->bm", points, t) ** 2
    delta = torch.clamp(0.3 * d2.mean(dim=1, keepdim=True), min=0.05 ** 2)
    return torch.exp(-d2 / delta ** 2)


def weight_loss(weights: torch.Tensor, points: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """L3: MSE between predicted weights ``(B, M)`` and :func:`weight_targets`."""
    return F.mse_loss(weights, weight_targets(points, t))


def sign_labels(n_u: torch.Tensor, sgn_mst: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """1 where the MST-signed prediction agrees with the target's side, else 0."""
    return ((sgn_mst * (n_u * t).sum(dim=1)) > 0).float()


def sign_loss(logit_pos, logit_neg, labels) -> torch.Tensor:
    """L4: ``BCE(phi+, label) + BCE(phi-, 1 - label)`` (with logits)."""
    return (F.binary_cross_entropy_with_logits(logit_pos, labels)
            + F.binary_cross_entropy_with_logits(logit_neg, 1.0 - labels))


def contrastive_loss(logit_pos, logit_neg) -> torch.Tensor:
    """L5: mean ``exp(-(sigmoid(phi+) - sigmoid(phi-))^2)``."""
    return torch.exp(-(torch.sigmoid(logit_pos) - torch.sigmoid(logit_neg)) ** 2).mean()


def total_loss(out: dict, target: torch.Tensor, kept_points: torch.Tensor,
               weights=WEIGHTS, point_target: torch.Tensor | None = None,
               sign_augment: bool = True) -> tuple[torch.Tensor, dict]:
    """Weighted sum of L1..L5 and the terms (floats) for logging.

    Parameters
    ----------
    out : dict
        Output of :class:`ocmg_o3d.net.network.OCMGNet`.
    target : Tensor (B, 3)
        Target normals in the patch frame.
    kept_points : Tensor (B, M, 3)
        The first ``M`` patch points (those the weights are predicted for).
    point_target : Tensor (B, M, 3), optional
        Their targets; required when ``out`` has ``point_normals`` (adds L6).
    sign_augment : bool, default True
        False for a network with one sign head (ablation without feature-space
        augmentation): L4 is then ``BCE(phi, label)`` alone and L5 (which
        contrasts the pair of heads) is 0.
    """
    l1 = sine_loss(out["normal_u"], target)
    l2 = qstn_z_loss(out["rotation"], target)
    l3 = weight_loss(out["weights"], kept_points, target)
    labels = sign_labels(out["normal_u"].detach(), out["sgn_mst"], target)
    if sign_augment:
        l4 = sign_loss(out["logit_pos"], out["logit_neg"], labels)
        l5 = contrastive_loss(out["logit_pos"], out["logit_neg"])
    else:
        l4 = F.binary_cross_entropy_with_logits(out["logit_pos"], labels)
        l5 = torch.zeros((), dtype=l4.dtype, device=l4.device)
    terms = (l1, l2, l3, l4, l5)
    total = sum(w * t for w, t in zip(weights, terms))
    if "point_normals" in out:
        if point_target is None:
            raise ValueError("the network predicts point normals; total_loss needs point_target")
        l6 = point_sine_loss(out["point_normals"], point_target)
        total = total + POINT_WEIGHT * l6
        terms = (*terms, l6)
    return total, {f"L{i + 1}": float(t.detach()) for i, t in enumerate(terms)}
