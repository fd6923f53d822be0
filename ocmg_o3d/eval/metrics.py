"""Normal-estimation metrics of ``PROTOCOL.md`` part A.

All angles are in degrees. *Unoriented* errors use ``arccos|n . g|``
(0-90), *oriented* ones ``arccos(n . g)`` (0-180). RMSE compares with the
annotated normal of the same point; CND (Chamfer Normal Distance, the
paper's metric) with the normal of the nearest point of the clean cloud.
For oriented scores a cloud whose normals are mostly reversed is flipped
as a whole first (as SHS-Net's evaluation does) and the flip is reported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

__all__ = [
    "angle_errors", "rmse", "needs_global_flip", "cnd_targets", "pgp", "pgp_curve", "pgp_auc", "auroc",
    "ShapeScore", "score", "average_scores", "PGP_THRESHOLDS",
]

#: The usual PGP thresholds (degrees).
PGP_THRESHOLDS = (5, 10, 15, 20, 25, 30)


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=1, keepdims=True)
    if (n == 0).any() or not np.isfinite(n).all():
        raise ValueError("normals contain zero-length or non-finite vectors")
    return v / n


def angle_errors(normals, truth, *, oriented: bool) -> np.ndarray:
    """Per-point angle between ``normals`` and ``truth`` in degrees.

    Parameters
    ----------
    normals, truth : array_like, shape (N, 3)
        Need not be unit length; zero vectors raise ``ValueError``.
    oriented : bool
        ``True``: ``arccos(n.g)`` in [0, 180]; ``False``: ``arccos|n.g|`` in [0, 90].

    Returns
    -------
    ndarray, shape (N,), float64
    """
    n, g = _unit(normals), _unit(truth)
    if n.shape != g.shape:
        raise ValueError(f"normals {n.shape} and truth {g.shape} differ in shape")
    d = np.einsum("ij,ij->i", n, g)
    if not oriented:
        d = np.abs(d)
    return np.degrees(np.arccos(np.clip(d, -1.0, 1.0)))


def needs_global_flip(normals, truth) -> bool:
    """True when more than half of the oriented angles exceed 90 degrees."""
    return bool((angle_errors(normals, truth, oriented=True) > 90.0).mean() > 0.5)


def rmse(angles: np.ndarray) -> float:
    """Root mean square of ``angles`` (degrees)."""
    a = np.asarray(angles, dtype=np.float64)
    return float(np.sqrt(np.mean(a * a)))


def auroc(score, positive) -> float:
    """Area under the ROC curve of ``score`` (N,) (higher = more likely positive) for the boolean labels
    ``positive`` (N,): the Mann-Whitney statistic, ties counted half (0.5: chance; 1: every positive above
    every negative). NaN when either class is empty."""
    from scipy.stats import rankdata

    score, positive = np.asarray(score, dtype=np.float64), np.asarray(positive, dtype=bool)
    pos, neg = score[positive], score[~positive]
    if not len(pos) or not len(neg):
        return float("nan")
    ranks = rankdata(np.concatenate([pos, neg]))
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def cnd_targets(points, clean_points, clean_normals) -> np.ndarray:
    """Normal of the nearest clean point for each point (the CND target).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    clean_points : ndarray, shape (M, 3)
    clean_normals : ndarray, shape (M, 3)

    Returns
    -------
    ndarray, shape (N, 3)
    """
    from scipy.spatial import cKDTree

    _, j = cKDTree(np.asarray(clean_points, dtype=np.float64)).query(np.asarray(points, dtype=np.float64))
    return np.asarray(clean_normals, dtype=np.float64)[j]


def pgp(angles, thresholds: Sequence[float] = PGP_THRESHOLDS) -> np.ndarray:
    """Percentage of good points: fraction of ``angles`` below each threshold."""
    a = np.asarray(angles, dtype=np.float64)
    return np.array([(a < t).mean() for t in thresholds])


def pgp_curve(angles, *, max_angle: float = 90.0, step: float = 1.0):
    """PGP-alpha curve: ``(alphas, fraction of angles < alpha)`` for alpha in [0, max_angle]."""
    alphas = np.arange(0.0, max_angle + step / 2, step)
    a = np.sort(np.asarray(angles, dtype=np.float64))
    return alphas, np.searchsorted(a, alphas, side="left") / max(len(a), 1)


def pgp_auc(angles, *, max_angle: float = 90.0) -> float:
    """Area under the PGP-alpha curve on [0, max_angle], normalised to [0, 1].

    Equals ``mean(max(0, 1 - angle / max_angle))``: 1 for perfect normals.
    """
    a = np.asarray(angles, dtype=np.float64)
    return float(np.mean(np.clip(1.0 - a / max_angle, 0.0, 1.0)))


@dataclass(frozen=True)
class ShapeScore:
    """Scores of one cloud (degrees, AUC in [0, 1])."""

    rmse_u: float
    rmse_o: float
    cnd_u: float
    cnd_o: float
    auc_u: float
    auc_o: float
    flipped: bool

    def as_dict(self) -> dict:
        return asdict(self)


def score(normals, sample, *, subset: bool = True, return_angles: bool = False):
    """Score predicted normals on a :class:`ocmg_o3d.eval.protocol.Sample`.

    Parameters
    ----------
    normals : ndarray, shape (N, 3)
        Predicted normals for every point of ``sample.points``.
    sample : Sample
    subset : bool, default True
        Evaluate on ``sample.eval_idx`` only (the protocol); else all points.
    return_angles : bool, default False
        Also return a dict of the per-point angle arrays (for PGP plots).

    Returns
    -------
    ShapeScore, or (ShapeScore, dict) when ``return_angles``.
    """
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != sample.points.shape:
        raise ValueError(f"normals have shape {normals.shape}; the sample has {sample.points.shape}")
    idx = sample.eval_idx if subset else np.arange(len(normals))
    n = normals[idx]
    g = sample.normals[idx]
    c = cnd_targets(sample.points[idx], sample.clean_points, sample.clean_normals)
    flip = needs_global_flip(n, g)
    no = -n if flip else n
    ang = {
        "rmse_u": angle_errors(n, g, oriented=False),
        "rmse_o": angle_errors(no, g, oriented=True),
        "cnd_u": angle_errors(n, c, oriented=False),
        "cnd_o": angle_errors(no, c, oriented=True),
    }
    s = ShapeScore(rmse(ang["rmse_u"]), rmse(ang["rmse_o"]), rmse(ang["cnd_u"]), rmse(ang["cnd_o"]),
                   pgp_auc(ang["rmse_u"], max_angle=90.0), pgp_auc(ang["rmse_o"], max_angle=180.0), flip)
    return (s, ang) if return_angles else s


def average_scores(scores: Iterable[ShapeScore | Mapping]) -> dict:
    """Mean of each metric over shapes; ``flipped`` becomes a count."""
    rows = [s.as_dict() if isinstance(s, ShapeScore) else dict(s) for s in scores]
    if not rows:
        raise ValueError("no scores to average")
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "flipped"}
    out["flipped"] = int(sum(bool(r["flipped"]) for r in rows))
    out["n"] = len(rows)
    return out
