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


__all__ = ["ship_run"]


def ship_run(run: str | Path, dest: str | Path | None = None, *, name: str = "default") -> Path:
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
        "ocmg-o3d ship-model " + str(run) + ("" if name == "default" else f" --name {name}"),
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
