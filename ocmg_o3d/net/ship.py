"""Copy a finished training run's weights into the package, with a model card.

    ocmg-o3d ship-model runs/cpu-p2p [--name scans]

Checks the weights load strictly (hash, config, tensors), copies
``model.safetensors`` / ``.json`` / ``.sha256`` to
``ocmg_o3d/weights/ocmg_cpu.*`` (or the file of another shipped model name;
renaming inside the hash file), and writes ``ocmg_o3d/weights/README.md``
(``README_<name>.md``) from the run: the command (``RUN/COMMAND``),
settings, wall time (from the run's file times) and the validation log.
"""
from __future__ import annotations

import json
import shutil
from datetime import datetime, timezone
from pathlib import Path


__all__ = ["ship_run", "attach_selectors", "reconfigure"]


def _extra_of(path) -> dict:
    """The ``extra`` record in a weights file's safetensors metadata (``{}`` if none)."""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as fh:
        return json.loads((fh.metadata() or {}).get("extra", "{}"))


def attach_selectors(weights: str | Path, source: str | Path, out: str | Path) -> str:
    """Write ``out``: the network of ``weights`` with the scale selectors of ``source``.

    A network fine-tuned on the selector's output (``ocmg-o3d train --init-selector``) is trained without the
    selectors' tensors; this puts them back, unchanged, so that the file runs as the shipped model does.

    Parameters
    ----------
    weights : str or Path
        A weights file (``.safetensors`` with its ``.sha256``) whose network is kept.
    source : str or Path
        A weights file or shipped model name whose ``scale_selector`` (and ``scan_scale_selector``, if any)
        are copied. Its network must have the same config up to ``name``, ``patch_span`` and ``hier_k`` (the
        run's are kept: none of them changes the tensors).
    out : str or Path
        The ``.safetensors`` to write (with ``.json`` and ``.sha256``); may be ``source`` itself.

    Returns
    -------
    str
        The sha256 of ``out``.
    """
    from dataclasses import replace

    from ..refine import weights_file
    from .checkpoint import load_weights, save_weights, sha256_of
    from .network import SELECTOR_FIELDS as fields
    from .network import SELECTOR_PREFIXES, OCMGNet

    src_path = weights_file(source)
    net, sel = load_weights(weights), load_weights(src_path)
    if sel.scale_selector is None:
        raise ValueError(f"{src_path.name} has no scale selector to attach")
    if net.scale_selector is not None:
        raise ValueError(f"{Path(weights).name} already has a scale selector")
    if replace(sel.config, name=net.config.name, patch_span=net.config.patch_span, hier_k=net.config.hier_k,
               **{f: getattr(net.config, f) for f in fields}) != net.config:
        raise ValueError(f"the networks of {Path(weights).name} ({net.config.name!r}) and {src_path.name} "
                         f"({sel.config.name!r}) differ in more than their name, patch_span and hier_k")
    new = OCMGNet(replace(net.config, **{f: getattr(sel.config, f) for f in fields}))
    state = {k: v for k, v in sel.state_dict().items() if k.startswith(SELECTOR_PREFIXES)}
    state.update(net.state_dict())
    new.load_state_dict(state, strict=True)

    kept = _extra_of(weights)
    carried = {k: v for k, v in _extra_of(src_path).items() if k in ("scale_selector", "scan_scale_selector")}
    extra = {**kept, **carried, "selectors_from": src_path.name, "selectors_from_sha256": sha256_of(src_path)}
    return save_weights(new, out, extra=extra)


def reconfigure(weights: str | Path, out: str | Path, **changes) -> str:
    """Write ``out``: the tensors of ``weights``, unchanged, under a config with ``changes``.

    For config fields that decide how a model runs, not what tensors it has
    (``scan_selector_final``, ``patch_span``); the new config must load the same
    tensors strictly.

    Parameters
    ----------
    weights : str or Path
        A weights file or shipped model name.
    out : str or Path
        The ``.safetensors`` to write (with ``.json`` and ``.sha256``); may be ``weights`` itself.
    **changes
        Config fields and their new values.

    Returns
    -------
    str
        The sha256 of ``out``.
    """
    from dataclasses import fields, replace

    from ..refine import weights_file
    from .checkpoint import load_weights, save_weights, sha256_of
    from .network import OCMGConfig, OCMGNet

    src = weights_file(weights)
    unknown = sorted(set(changes) - {f.name for f in fields(OCMGConfig)})
    if unknown or not changes:
        raise ValueError(f"need config fields to change; got {sorted(changes)}"
                         + (f" ({unknown} are not config fields)" if unknown else ""))
    old = load_weights(src)
    new = OCMGNet(replace(old.config, **changes))
    missing, unexpected = new.load_state_dict(old.state_dict(), strict=False)
    if missing or unexpected:
        raise ValueError(f"the config {changes} changes the tensors of {src.name}: missing {sorted(missing)[:3]}, "
                         f"unexpected {sorted(unexpected)[:3]}")
    extra = _extra_of(src)
    extra["reconfigured"] = {"from_sha256": sha256_of(src), "changes": changes}
    return save_weights(new, out, extra=extra)


def ship_run(run: str | Path, dest: str | Path | None = None, *, name: str = "default",
             selectors_from: str | None = None) -> Path:
    """Copy ``RUN/model.safetensors`` (+ ``.json``) into ``dest`` as the shipped weights and write the card.

    Parameters
    ----------
    run : str or Path
        Training output folder (holds ``model.safetensors``, ``log.jsonl``, ``COMMAND``).
    dest : str or Path, optional
        Default: the package's ``weights`` folder.
    name : str, default "default"
        Which shipped model (:data:`ocmg_o3d.refine.SHIPPED_MODELS`) the run becomes; its card is
        ``README.md`` for ``default``, ``README_<name>.md`` otherwise.
    selectors_from : str, optional
        A weights file or shipped model name whose scale selectors join the run's network
        (:func:`attach_selectors`; for a run trained with ``--init-selector``); read before the target is
        written, so it may be the model being replaced.

    Returns
    -------
    Path of the shipped ``.safetensors``.
    """
    from ..refine import SHIPPED_MODELS, shipped_weights_path
    from .checkpoint import load_weights, sha256_of
    from .network import count_parameters

    run = Path(run)
    if name not in SHIPPED_MODELS:
        raise ValueError(f"no shipped model named {name!r}; shipped: {', '.join(SHIPPED_MODELS)}")
    dest = shipped_weights_path().parent if dest is None else Path(dest)
    src = run / "model.safetensors"
    net = load_weights(src)
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / SHIPPED_MODELS[name]
    if selectors_from:
        digest = attach_selectors(src, selectors_from, target)
    else:
        shutil.copyfile(src, target)
        shutil.copyfile(src.with_suffix(".json"), target.with_suffix(".json"))
        digest = sha256_of(target)
        target.with_suffix(".sha256").write_text(f"{digest}  {target.name}\n")
    load_weights(target)  # the shipped copy loads strictly too

    meta = json.loads(src.with_suffix(".json").read_text())
    log = [json.loads(line) for line in (run / "log.jsonl").read_text().splitlines() if line.strip()]
    vals = [r for r in log if "val_rmse_net_u" in r]
    command = (run / "COMMAND").read_text().strip() if (run / "COMMAND").is_file() else "(not recorded)"
    t0 = min(p.stat().st_mtime for p in [run / "COMMAND"] if p.is_file()) if (run / "COMMAND").is_file() else None
    t1 = src.stat().st_mtime
    wall = f"{(t1 - t0) / 60:.1f} min (from the run's file times, loading of clouds included)" if t0 else "unknown"
    lines = [
        f"# Shipped model: `{target.name}`" + ("" if name == "default" else f" (`model=\"{name}\"`)"),
        "",
        f"- configuration `{net.config.name}` ({count_parameters(net):,} parameters), rebuilt from the config in "
        "the `.json` / safetensors metadata and loaded strictly (`ocmg_o3d.net.checkpoint.load_weights`);",
        f"- sha256 `{digest}` (`{target.with_suffix('.sha256').name}`), {target.stat().st_size / 1e6:.2f} MB;",
        "- trained on this project's CPU (2 cores, no GPU) on the **train** split of `../shared/data/meshes` "
        "only (the protocol variants of the command, 100K points each"
        + (", and virtual depth-camera scans of the same meshes (`--scan-views`, `--scan-merged`)"
           if "--scan-" in command else "")
        + "; validation on the held-apart train shapes named in the log), never on the test split;",
    ]
    if selectors_from:
        full = json.loads(target.with_suffix(".json").read_text())
        lines.append(f"- its scale selectors copied unchanged from `{full['selectors_from']}` (sha256 "
                     f"`{full['selectors_from_sha256']}`; `ocmg-o3d ship-model --selectors-from`);")
    init_from = meta.get("settings", {}).get("init_from")
    if init_from:
        lines.append(f"- fine-tuned from `{init_from}` (sha256 `{meta.get('init_from_sha256', 'not recorded')}`);")
    lines += [
        f"- finished {datetime.fromtimestamp(t1, timezone.utc):%Y-%m-%d %H:%M} UTC; wall time {wall}.",
        "",
        "Command (run from the repository root; `--cache` only stores the initial normals):",
        "",
        "```bash",
        command,
        "ocmg-o3d ship-model " + str(run) + ("" if name == "default" else f" --name {name}")
        + (f" --selectors-from {selectors_from}" if selectors_from else ""),
        "```",
        "",
        "Settings: `" + json.dumps(meta.get("settings", {}), sort_keys=True) + "`",
        "",
        "Validation (query-point RMSE in degrees against the CND-modified target, 500 random queries per "
        "held-apart cloud; `net` = the network's query normal, `init` = the initialiser it started from):",
        "",
        "| step | net unoriented | net oriented | init unoriented | init oriented |",
        "|---|---|---|---|---|",
    ]
    for r in vals:
        lines.append(f"| {r['step']} | {r['val_rmse_net_u']:.2f} | {r['val_rmse_net_o']:.2f} | "
                     f"{r['val_rmse_init_u']:.2f} | {r['val_rmse_init_o']:.2f} |")
    if "val_rmse_net_u" in meta:
        lines.append(f"| final | {meta['val_rmse_net_u']:.2f} | {meta['val_rmse_net_o']:.2f} | "
                     f"{meta['val_rmse_init_u']:.2f} | {meta['val_rmse_init_o']:.2f} |")
    (dest / ("README.md" if name == "default" else f"README_{name}.md")).write_text("\n".join(lines) + "\n")
    return target
