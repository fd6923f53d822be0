"""OCMG-Net assembled from its parts, and its frozen configurations.

Inputs of :meth:`OCMGNet.forward` are already in the PCA frame of the patch
(see :mod:`ocmg_o3d.net.patches`): the patch ``P`` (query first, points sorted
by distance, radius 1), the global subsample ``D`` and the initial normal.
The network rotates them by its QSTN, predicts the unoriented normal
``n_u`` and the two sign logits, and rotates ``n_u`` back:
``n = Psi_n(P R) R^-1 * Psi_s(D R, P R, sgn_MST) * sgn_MST``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import torch
from torch import nn

from ._nn import knn, mlp1d, mlp_fc
from .heads import (RESIDUAL_GAIN, PointNormalHead, PositionFeatureFusion, SignRefinement,
                    WeightedNormalPrediction)
from .hierarchy import HierarchicalFusion
from .local_features import LocalFeatureExtraction, MultiScaleLocalFeatures
from .qstn import QSTN
from .scales import ScaleSelector, n_scales

__all__ = ["ADDED_KEYS", "SELECTOR_FIELDS", "SELECTOR_PREFIXES", "OCMGConfig", "PAPER", "CPU", "CPU_P2P", "CPU_P2P_RES", "CPU_P2P_RES_NOAUG",
           "CPU_P2P_RES_SPAN", "CPU_P2P_RES_K10", "CONFIGS", "OCMGNet", "config_from_dict", "count_parameters"]


@dataclass(frozen=True)
class OCMGConfig:
    """Every size of the network; stored with each checkpoint and weights file.

    The defaults are the paper configuration (DESIGN.md section 2).
    ``patch_to_patch`` adds a per-point normal head on the points kept by the
    hierarchy (the ``M`` nearest to the query), so one forward pass predicts
    ``M`` unoriented normals (see :mod:`ocmg_o3d.refine`).
    ``init_residual`` makes both normal heads residual to the initial normals:
    ``n = normalize(W F + g * n_init)`` with a learned gain ``g`` (started at
    :data:`ocmg_o3d.net.heads.RESIDUAL_GAIN`), so an untrained network returns the
    initial normals and training learns corrections.
    ``sign_augment=False`` is the paper's ablation "without data augmentation
    in the normal feature space": one sign head ``phi`` on ``[F_n sgn_MST,
    F_P, F_D]`` instead of the pair ``phi+`` / ``phi-`` (``logit_neg`` is then
    ``-logit_pos``).
    ``patch_span > 0`` makes the patch's footprint follow the noise without an
    oracle: the ``n_patch`` points are every ``d``-th of the ``d * n_patch``
    nearest, with ``d`` from the initialiser's neighbourhood rule on the cloud
    (:func:`ocmg_o3d.net.patches.patch_dilation`); ``0`` is the plain nearest
    ``n_patch``. The weights do not depend on it.
    ``scale_hidden > 0`` adds a per-point scale selector
    (:class:`ocmg_o3d.net.scales.ScaleSelector`, that many hidden units): before
    the patches are built, each initial normal is replaced by a learned blend of
    it and ``3 + scale_steps`` plane fits, from the 16 nearest points to wide smooth
    neighbourhoods (same side); ``0``: none. ``scale_steps`` is the number of wide
    fits (:func:`ocmg_o3d.net.scales.multiscale_fits`' ``steps``), ``scale_context``
    the neighbours over which the selector sees how each fit's normals agree
    (its ``context``; ``0``: not at all), ``scale_members`` the number of MLPs
    whose weights it averages. ``scan_scale_members > 0`` adds a second selector
    of the same sizes with that many members (trained with virtual depth-camera
    scans in the mix), used instead of the first for the points whose sensor is
    known (a viewpoint given, or a cloud stored in its sensor's frame); ``0``:
    none, every point takes the first. ``scan_selector_final`` makes that second
    selector's normals final: the network does not refine the points whose sensor
    is known (a network trained on closed clouds that makes scans worse; needs
    ``scan_scale_members > 0``).
    ``scale_small`` adds plane fits of fewer points after the wide ones to the
    first selector (:func:`ocmg_o3d.net.scales.multiscale_fits`' ``small``;
    ``()``: none), ``scan_scale_small`` to the scan selector (the first of the
    first selector's: its fits are read out of those, not computed again).
    """

    name: str = "paper"
    n_patch: int = 700
    n_sample: int = 1200
    qstn_widths: tuple = (64, 128, 1024)
    qstn_fc: tuple = (512, 256)
    lfe_scales: tuple = (16, 32)
    lfe_width: int = 24
    lfe_growth: int = 12
    lfe_blocks: int = 4
    channels: tuple = (128, 256)
    hier_ratios: tuple = (2 / 3, 2 / 3, 2 / 3, 1.0)
    hier_k: tuple = (32, 32, 16, 16)
    global_channels: int = 128
    sample_k: int = 8
    sample_channels: int = 128
    sample_ratios: tuple = (0.5, 0.5, 1.0)
    sample_hier_k: tuple = (16, 16, 16)
    code_points: int = 103
    pff_k: int = 16
    pff_pos_channels: int = 64
    pff_width: int = 128
    pff_blocks: int = 3
    head_hidden: tuple = (512, 128)
    patch_to_patch: bool = False
    init_residual: bool = False
    sign_augment: bool = True
    patch_span: float = 0.0
    scale_hidden: int = 0
    scale_steps: int = 8
    scale_context: int = 0
    scale_members: int = 1
    scan_scale_members: int = 0
    scan_selector_final: bool = False
    scale_small: tuple = ()
    scan_scale_small: tuple = ()

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


#: Config keys added after weights were first shipped, with the value that files written before them mean.
ADDED_KEYS = {"sign_augment": True, "patch_span": 0.0, "scale_hidden": 0, "scale_steps": 8, "scale_context": 0,
              "scale_members": 1, "scan_scale_members": 0, "scan_selector_final": False, "scale_small": (),
              "scan_scale_small": ()}

#: The config fields of the scale selectors (the network's own tensors do not depend on them).
SELECTOR_FIELDS = ("scale_hidden", "scale_steps", "scale_context", "scale_members", "scan_scale_members",
                   "scan_selector_final", "scale_small", "scan_scale_small")
#: The state-dict key prefixes of the scale selectors' tensors.
SELECTOR_PREFIXES = ("scale_selector.", "scan_scale_selector.")


def config_from_dict(d: dict) -> OCMGConfig:
    """Rebuild a config; unknown or missing keys raise ``ValueError`` (strict).

    Only the keys of :data:`ADDED_KEYS` may be missing (files older than the
    key); they take the value listed there.
    """
    names = {f.name for f in fields(OCMGConfig)}
    d = {**{k: v for k, v in ADDED_KEYS.items() if k not in d}, **d}
    unknown, missing = set(d) - names, names - set(d)
    if unknown or missing:
        raise ValueError(f"config mismatch: unknown keys {sorted(unknown)}, missing keys {sorted(missing)}")
    return OCMGConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


#: The paper's configuration (N_P = 700, N_D = 1200).
PAPER = OCMGConfig()

#: The CPU configuration: same modules, sized for a 2-core CPU, one normal per query.
CPU = OCMGConfig(
    name="cpu", n_patch=128, n_sample=256, qstn_widths=(32, 64, 256), qstn_fc=(128, 64),
    lfe_scales=(8, 16), lfe_width=16, lfe_growth=8, lfe_blocks=3, channels=(64, 128),
    hier_ratios=(0.5, 0.5, 1.0), hier_k=(16, 16, 8), global_channels=64, sample_k=8,
    sample_channels=64, sample_ratios=(0.5, 0.5, 1.0), sample_hier_k=(8, 8, 8), code_points=16,
    pff_k=8, pff_pos_channels=32, pff_width=64, pff_blocks=2, head_hidden=(128, 64),
)

#: The shipped configuration: CPU sizes, a smaller global draw (N_D = 128) and the
#: patch-to-patch head (each forward pass predicts the normals of the 32 kept points).
CPU_P2P = replace(CPU, name="cpu-p2p", n_sample=128, patch_to_patch=True)

#: As :data:`CPU_P2P`, with both normal heads residual to the initial normals.
CPU_P2P_RES = replace(CPU_P2P, name="cpu-p2p-res", init_residual=True)

#: Ablation of :data:`CPU_P2P_RES`: one sign head, no feature-space augmentation.
CPU_P2P_RES_NOAUG = replace(CPU_P2P_RES, name="cpu-p2p-res-noaug", sign_augment=False)

#: :data:`CPU_P2P_RES` whose patch footprint follows the noise (``patch_span`` 1.5: at the protocol's
#: med / high noise, where the initialiser's rule picks k = 211-273 on 100K points, every 2nd-3rd
#: of the nearest points; the plain patch on clean, low-noise and variable-density clouds).
CPU_P2P_RES_SPAN = replace(CPU_P2P_RES, name="cpu-p2p-res-span", patch_span=1.5)

#: :data:`CPU_P2P_RES` with 10 neighbours in the hierarchy's first two layers, as ``mode="auto"`` first ran the
#: shipped tensors on clean clouds (:data:`ocmg_o3d.refine.AUTO_HIER_K`, now 12; ``hier_k`` only sets how many
#: neighbours the shared edge MLPs are max-pooled over, not the tensors): for fine-tuning the shipped network as it
#: ran there (``checkpoints/k10-ft``: better on validation, not on the test split; BENCHMARKS.md section 5).
CPU_P2P_RES_K10 = replace(CPU_P2P_RES, name="cpu-p2p-res-k10", hier_k=(10, 10, 8))

#: Configurations by name (``ocmg-o3d train --config``).
CONFIGS = {c.name: c for c in (PAPER, CPU, CPU_P2P, CPU_P2P_RES, CPU_P2P_RES_NOAUG, CPU_P2P_RES_SPAN,
                               CPU_P2P_RES_K10)}


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


class OCMGNet(nn.Module):
    """OCMG-Net built from an :class:`OCMGConfig`."""

    def __init__(self, config: OCMGConfig = PAPER):
        super().__init__()
        c = config
        self.config = c
        C = c.channels[-1]
        self.qstn = QSTN(c.qstn_widths, c.qstn_fc)
        self.local = MultiScaleLocalFeatures(c.lfe_scales, width=c.lfe_width, growth=c.lfe_growth,
                                             n_blocks=c.lfe_blocks, out_channels=c.channels)
        self.hier = HierarchicalFusion(C, c.global_channels, c.hier_ratios, c.hier_k)
        n_g = len(c.hier_ratios)
        self.phi13 = mlp_fc((C + n_g * c.global_channels, c.global_channels), last_act=True)
        self.sample_local = LocalFeatureExtraction(3, width=c.lfe_width, growth=c.lfe_growth,
                                                   n_blocks=c.lfe_blocks, k=c.sample_k)
        self.sample_proj = mlp1d((self.sample_local.out_channels, c.sample_channels))
        self.sample_hier = HierarchicalFusion(c.sample_channels, c.global_channels, c.sample_ratios,
                                              c.sample_hier_k, output_global=True)
        self.phi12 = mlp_fc(((len(c.sample_ratios) + 1) * c.global_channels, c.global_channels), last_act=True)
        self.pff = PositionFeatureFusion(C, k=c.pff_k, pos_channels=c.pff_pos_channels, width=c.pff_width,
                                         n_blocks=c.pff_blocks)
        self.wnp = WeightedNormalPrediction(c.pff_width)
        self.sign = SignRefinement(c.pff_width, c.global_channels, c.global_channels, c.head_hidden,
                                   augment=c.sign_augment)
        self.point_head = PointNormalHead(c.pff_width) if c.patch_to_patch else None
        self.residual_gain = nn.Parameter(torch.tensor(RESIDUAL_GAIN)) if c.init_residual else None
        self.scale_selector = (ScaleSelector(n_scales(c.scale_steps, c.scale_small), c.scale_hidden, c.scale_context,
                                             c.scale_members, small=c.scale_small) if c.scale_hidden else None)
        if c.scan_scale_members and not c.scale_hidden:
            raise ValueError("scan_scale_members needs scale_hidden > 0 (the scan selector has the first's sizes)")
        if c.scan_selector_final and not c.scan_scale_members:
            raise ValueError("scan_selector_final needs scan_scale_members > 0 (a scan selector to make final)")
        if tuple(c.scan_scale_small) != tuple(c.scale_small)[: len(c.scan_scale_small)]:
            raise ValueError(f"scan_scale_small {list(c.scan_scale_small)} must be the first of scale_small "
                             f"{list(c.scale_small)} (the scan selector reads the first selector's fits)")
        self.scan_scale_selector = (ScaleSelector(n_scales(c.scale_steps, c.scan_scale_small), c.scale_hidden,
                                                  c.scale_context, c.scan_scale_members, small=c.scan_scale_small)
                                    if c.scan_scale_members else None)
        if c.init_residual:  # start close to the initial normals: small learned part
            with torch.no_grad():
                self.wnp.linear.weight.mul_(0.1)
                if self.point_head is not None:
                    self.point_head.linear.weight.mul_(0.1)

    def n_point_init(self) -> int:
        """How many per-point initial normals ``forward`` needs (``M`` for residual patch-to-patch, else 0)."""
        c = self.config
        return self.n_kept() if c.patch_to_patch and c.init_residual else 0

    def n_kept(self) -> int:
        """Points of the patch left after the hierarchy (where weights are predicted)."""
        return self.hier.sizes(self.config.n_patch)[-1]

    def forward(self, patch: torch.Tensor, sample: torch.Tensor, n_init: torch.Tensor,
                point_init: torch.Tensor | None = None) -> dict:
        """
        Parameters
        ----------
        patch : Tensor, shape (B, N_P, 3)
            Patch in the PCA frame, query first, sorted by distance, radius 1.
        sample : Tensor, shape (B, N_D, 3), or None
            Global subsample in the same frame and scale. ``None`` skips the
            subsample branch and the sign heads (the normals do not depend on
            them): no ``logit_pos`` / ``logit_neg`` / ``sign`` outputs, and
            ``normal`` is ``normal_u`` agreeing with ``n_init``.
        n_init : Tensor, shape (B, 3)
            Initial oriented normal in the same frame.
        point_init : Tensor, shape (B, M, 3), optional
            Initial normals of the ``M`` kept points (same frame); needed by
            ``patch_to_patch`` models with ``init_residual``.

        Returns
        -------
        dict of Tensor
            ``normal_u (B,3)`` unoriented normal (patch frame), ``sgn_mst (B,)``
            its sign agreeing with ``n_init``, ``logit_pos`` / ``logit_neg (B,)``,
            ``sign (B,)`` final sign relative to ``sgn_mst``, ``normal (B,3)``
            the oriented normal, ``weights (B, M)``, ``rotation (B,3,3)`` (QSTN);
            with ``patch_to_patch`` also ``point_normals (B, M, 3)``, unoriented
            unit normals of the ``M`` kept points (patch frame, arbitrary sign).
        """
        p = patch.transpose(1, 2)
        R = self.qstn(p)
        Rt = R.transpose(1, 2)
        pr = torch.bmm(Rt, p)
        c = self.config
        # one neighbour search per point set, shared by the local features and the first hierarchy layer
        idx_p = knn(pr, pr, max(*c.lfe_scales, c.hier_k[0]))
        f = self.local(pr, idx_p)
        p_last, f_last, g_p = self.hier(pr, f, idx_p)
        h = self.pff(p_last, f_last)
        weights, F_n = self.wnp(h)
        if self.residual_gain is None:
            n_rot = self.wnp.normal(F_n)
        else:
            n_rot = self.wnp.normal(F_n, residual=self.residual_gain * torch.bmm(Rt, n_init.unsqueeze(-1)).squeeze(-1))
        n_u = torch.bmm(R, n_rot.unsqueeze(-1)).squeeze(-1)
        sgn = torch.where((n_u * n_init).sum(dim=1) >= 0, 1.0, -1.0).detach()
        out = {"normal_u": n_u, "sgn_mst": sgn, "normal": n_u * sgn.unsqueeze(1), "weights": weights, "rotation": R}
        if sample is not None:
            F_P = self.phi13(torch.cat([f_last[:, :, : c.code_points].amax(dim=2), *g_p], dim=1))
            dr = torch.bmm(Rt, sample.transpose(1, 2))
            idx_d = knn(dr, dr, max(c.sample_k, c.sample_hier_k[0]))
            fd = self.sample_proj(self.sample_local(dr, dr, idx_d[:, :c.sample_k]))
            _, _, g_d = self.sample_hier(dr, fd, idx_d)
            F_D = self.phi12(torch.cat(g_d, dim=1))
            lp, ln = self.sign(F_n, sgn, F_P, F_D)
            s = torch.where(lp >= ln, 1.0, -1.0)
            out.update(logit_pos=lp, logit_neg=ln, sign=s, normal=n_u * (sgn * s).unsqueeze(1))
        if self.point_head is not None:
            res = None
            if self.residual_gain is not None:
                if point_init is None:
                    raise ValueError("this model is residual to the initial normals: pass point_init (B, M, 3)")
                res = self.residual_gain * torch.bmm(Rt, point_init.transpose(1, 2))
            out["point_normals"] = torch.bmm(R, self.point_head(h, F_n, residual=res)).transpose(1, 2)
        return out
