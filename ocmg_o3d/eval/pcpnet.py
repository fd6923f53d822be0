"""Reader and writer for PCPNet-format folders.

A PCPNet folder holds, per cloud ``<name>``: ``<name>.xyz`` (points, one
``x y z`` per line), optionally ``<name>.normals`` (same layout),
``<name>.pidx`` (zero-based evaluation indices, one per line) and
``<name>.curv``; plus list files (``*.txt``, one cloud name per line).
Noisy clouds are named ``<base>_noise_white_<s>`` and share the base
cloud's point order, so ``<base>`` is their clean counterpart.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from .protocol import Sample, eval_subset

__all__ = ["PCPNetCloud", "read_cloud", "write_cloud", "read_list", "write_list", "variant_of",
           "base_name", "samples_from_folder"]

_NOISE_RE = re.compile(r"_noise_white_([0-9.eE+-]+)$")


@dataclass(frozen=True)
class PCPNetCloud:
    """One cloud of a PCPNet folder (arrays ``float64``, indices ``int64``)."""

    name: str
    points: np.ndarray = field(repr=False)
    normals: np.ndarray | None = field(default=None, repr=False)
    pidx: np.ndarray | None = field(default=None, repr=False)


def _load(path: Path, cols: int) -> np.ndarray:
    arr = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if arr.size == 0:
        arr = arr.reshape(0, cols)
    if arr.shape[1] != cols:
        raise ValueError(f"{path}: expected {cols} columns per line, found {arr.shape[1]}")
    return arr


def read_cloud(folder, name: str) -> PCPNetCloud:
    """Read ``<folder>/<name>.xyz`` and its optional ``.normals`` / ``.pidx``.

    Raises
    ------
    FileNotFoundError
        If the ``.xyz`` file is missing.
    ValueError
        If the files disagree in length or the indices are out of range.
    """
    folder = Path(folder)
    xyz = folder / f"{name}.xyz"
    if not xyz.is_file():
        raise FileNotFoundError(f"PCPNet cloud not found: {xyz}")
    pts = _load(xyz, 3)
    nrm = None
    if (folder / f"{name}.normals").is_file():
        nrm = _load(folder / f"{name}.normals", 3)
        if len(nrm) != len(pts):
            raise ValueError(f"{name}: {len(pts)} points but {len(nrm)} normals")
    pidx = None
    if (folder / f"{name}.pidx").is_file():
        pidx = np.loadtxt(folder / f"{name}.pidx", dtype=np.int64, ndmin=1)
        if pidx.size and (pidx.min() < 0 or pidx.max() >= len(pts)):
            raise ValueError(f"{name}.pidx has indices outside [0, {len(pts)})")
    return PCPNetCloud(name, pts, nrm, pidx)


def write_cloud(folder, name: str, points, normals=None, pidx=None, *, precision: int = 6) -> None:
    """Write a cloud in PCPNet format (``%.{precision}f`` as the generator does)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fmt = f"%.{precision}f"
    np.savetxt(folder / f"{name}.xyz", np.asarray(points, dtype=np.float64), fmt=fmt)
    if normals is not None:
        np.savetxt(folder / f"{name}.normals", np.asarray(normals, dtype=np.float64), fmt=fmt)
    if pidx is not None:
        np.savetxt(folder / f"{name}.pidx", np.asarray(pidx, dtype=np.int64), fmt="%d")


def read_list(path) -> list[str]:
    """Names in a PCPNet list file (blank lines ignored)."""
    return [ln.strip() for ln in Path(path).read_text().splitlines() if ln.strip()]


def write_list(path, names: Sequence[str]) -> None:
    """Write a PCPNet list file."""
    Path(path).write_text("".join(f"{n}\n" for n in names))


def base_name(name: str) -> str:
    """Name of the clean counterpart (noise suffix removed)."""
    return _NOISE_RE.sub("", name)


def variant_of(name: str) -> str:
    """Protocol variant of a PCPNet cloud name (``clean``, ``low``, ``med``, ``high``, ``stripe``, ``gradient``)."""
    if name.endswith("_ddist_minmax_layers"):
        return "stripe"
    if name.endswith("_ddist_minmax"):
        return "gradient"
    m = _NOISE_RE.search(name)
    if not m:
        return "clean"
    s = float(m.group(1))
    for variant, level in (("low", 0.01), ("med", 0.05), ("high", 0.1)):
        if abs(s - level) < 1e-9:
            return variant
    return f"noise{s:g}"


def samples_from_folder(folder, names: Sequence[str]) -> Iterator[Sample]:
    """Yield protocol :class:`~ocmg_o3d.eval.protocol.Sample` objects from a PCPNet folder.

    The clean counterpart of a noisy cloud is its base cloud when present
    (same point order, as the generator guarantees), else the cloud itself.
    The evaluation subset is the cloud's ``.pidx`` when present, else the
    protocol's fixed subset.
    """
    folder = Path(folder)
    for name in names:
        c = read_cloud(folder, name)
        if c.normals is None:
            raise ValueError(f"{name}: no .normals file; cannot score it")
        base = base_name(name)
        clean = c
        if base != name and (folder / f"{base}.xyz").is_file():
            clean = read_cloud(folder, base)
        if clean.normals is None:
            clean = c
        idx = c.pidx if c.pidx is not None else eval_subset(len(c.points))
        yield Sample(base, variant_of(name), c.points, c.normals, clean.points, clean.normals, idx)
