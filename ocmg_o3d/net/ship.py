"""Copy a finished training run's weights into the package, with a model card.

    ocmg-o3d ship-model runs/cpu-p2p

Checks the weights load strictly (hash, config, tensors), copies
``model.safetensors`` / ``.json`` / ``.sha256`` to
``ocmg_o3d/weights/ocmg_cpu.*`` (renaming inside the hash file), and writes
``ocmg_o3d/weights/README.md`` from the run: the command (``RUN/COMMAND``),
settings, wall time (from the run's file times) and the validation log.
"""
from __future__ import annotations

import json
import shutil
from datetime import datetime, timezone
from pathlib import Path


__all__ = ["ship_run"]


def ship_run(run: str | Path, dest: str | Path | None = None) -> Path:
    """Copy ``RUN/model.safetensors`` (+ ``.json``) into ``dest`` as the shipped weights and write the card.

    Parameters
    ----------
    run : str or Path
        Training output folder (holds ``model.safetensors``, ``log.jsonl``, ``COMMAND``).
    dest : str or Path, optional
        Default: the package's ``weights`` folder.

    Returns
    -------
    Path of the shipped ``.safetensors``.
    """
    from ..refine import SHIPPED_WEIGHTS, shipped_weights_path
    from .checkpoint import load_weights, sha256_of
    from .network import count_parameters

    run = Path(run)
    dest = shipped_weights_path().parent if dest is None else Path(dest)
    src = run / "model.safetensors"
    net = load_weights(src)
    dest.mkdir(parents=True, exist_ok=True)
    target = dest / SHIPPED_WEIGHTS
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
        "# Shipped model: `ocmg_cpu.safetensors`",
        "",
        f"- configuration `{net.config.name}` ({count_parameters(net):,} parameters), rebuilt from the config in "
        "the `.json` / safetensors metadata and loaded strictly (`ocmg_o3d.net.checkpoint.load_weights`);",
        f"- sha256 `{digest}` (`ocmg_cpu.sha256`), {target.stat().st_size / 1e6:.2f} MB;",
        "- trained on this project's CPU (2 cores, no GPU) on the **train** split of `../shared/data/meshes` "
        "only (all six protocol variants, 100K points each; validation on the held-apart train shapes named "
        "in the log), never on the test split;",
        f"- finished {datetime.fromtimestamp(t1, timezone.utc):%Y-%m-%d %H:%M} UTC; wall time {wall}.",
        "",
        "Command (run from the repository root; `--cache` only stores the initial normals):",
        "",
        "```bash",
        command,
        "ocmg-o3d ship-model " + str(run),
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
    (dest / "README.md").write_text("\n".join(lines) + "\n")
    return target
