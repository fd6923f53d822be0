"""Model weights (safetensors + config + sha256) and resumable training checkpoints.

A weights file ``NAME.safetensors`` carries its :class:`~ocmg_o3d.net.network.OCMGConfig`
as JSON in the safetensors metadata; ``NAME.json`` holds the same config for
people, and ``NAME.sha256`` the file's hash. Loading verifies the hash,
rebuilds the model from the stored config and loads the tensors strictly.

Training checkpoints are ``torch.save`` dicts written atomically
(temporary file + ``os.replace``), so a kill never leaves a half-written one.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import torch

from .network import OCMGConfig, OCMGNet, config_from_dict

__all__ = ["sha256_of", "save_weights", "load_weights", "save_checkpoint", "load_checkpoint"]

_FORMAT = "ocmg_o3d-weights-1"


def sha256_of(path) -> str:
    """Hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_weights(model: OCMGNet, path, *, extra: dict | None = None) -> str:
    """Write ``path`` (.safetensors), ``.json`` and ``.sha256`` beside it; return the hash."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"format": _FORMAT, "config": json.dumps(model.config.to_dict(), sort_keys=True)}
    if extra:
        meta["extra"] = json.dumps(extra, sort_keys=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    _atomic_write(path, lambda p: save_file(state, str(p), metadata=meta))
    digest = sha256_of(path)
    path.with_suffix(".json").write_text(json.dumps({"config": model.config.to_dict(), **(extra or {})},
                                                    indent=2, sort_keys=True) + "\n")
    path.with_suffix(".sha256").write_text(f"{digest}  {path.name}\n")
    return digest


def load_weights(path, *, config: OCMGConfig | None = None, check_hash: bool = True) -> OCMGNet:
    """Rebuild an :class:`OCMGNet` from a weights file, strictly.

    Raises
    ------
    FileNotFoundError
        Missing weights file.
    ValueError
        Hash mismatch, a file that is not an ocmg_o3d weights file, a
        stored config that differs from ``config`` (when given), or tensors
        that do not match the model (missing, unexpected or mis-shaped).
    """
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file not found: {path}")
    if check_hash:
        hash_file = path.with_suffix(".sha256")
        if not hash_file.is_file():
            raise ValueError(f"no hash file {hash_file.name} beside {path.name}")
        expected = hash_file.read_text().split()[0]
        actual = sha256_of(path)
        if actual != expected:
            raise ValueError(f"{path.name}: sha256 {actual[:12]}... does not match {hash_file.name} "
                             f"({expected[:12]}...); the file is corrupted or was replaced")
    try:
        with safe_open(str(path), framework="pt") as fh:
            meta = fh.metadata() or {}
        state = load_file(str(path))
    except Exception as exc:
        raise ValueError(f"{path.name} is not a readable safetensors file: {exc}") from exc
    if meta.get("format") != _FORMAT or "config" not in meta:
        raise ValueError(f"{path.name} is not an ocmg_o3d weights file (metadata {sorted(meta)})")
    stored = config_from_dict(json.loads(meta["config"]))
    if config is not None and stored != config:
        raise ValueError(f"{path.name} holds config {stored.name!r} which differs from the requested "
                         f"{config.name!r}")
    model = OCMGNet(stored)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path.name}: tensors do not match the stored config: {exc}") from exc
    return model.eval()


def save_checkpoint(path, **state) -> None:
    """Atomically ``torch.save`` a training checkpoint dict to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, lambda p: torch.save(state, p))


def load_checkpoint(path, *, config: OCMGConfig | None = None) -> dict:
    """Load a training checkpoint; refuse one whose stored config differs from ``config``."""
    ck = torch.load(Path(path), map_location="cpu", weights_only=False)
    stored = config_from_dict(ck["config"])
    if config is not None and stored != config:
        raise ValueError(f"checkpoint {path} was trained with config {stored.name!r}, "
                         f"not the requested {config.name!r}")
    ck["config"] = stored
    return ck
