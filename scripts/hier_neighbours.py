"""BENCHMARKS.md section 5: the shipped network run with other neighbour counts in its hierarchy (issue 16).

The hierarchy's edge MLPs are shared over a point's neighbours and max-pooled,
so the same tensors run with any ``hier_k``. For each count given, this prints
one forward batch's milliseconds (``--timing``: 32 random patches, one torch
thread, the inference copy, no sign heads; the counts alternate over the
rounds) or, on protocol clouds, the unoriented RMSE and seconds of
``refine_normals_array`` with each count (``init=`` the initialiser's normals,
computed once per cloud; ``--mode``, default ``fast``: ``auto`` would cap the
counts on clean clouds), one JSON line per cloud.

    python scripts/hier_neighbours.py --timing --ks 16,16,8:10,10,8
    python scripts/hier_neighbours.py --shapes train --names benchy3d,casting,feline,skull \\
        --variants clean,med,gradient --ks 16,16,8:12,12,8:10,10,8:10,16,8 --out out/hier_neighbours.jsonl
"""
from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def _nets(model, ks):
    from ocmg_o3d.net.network import OCMGNet
    from ocmg_o3d.refine import _resolve_model

    base = _resolve_model(model)
    nets = {}
    for k in ks:
        net = OCMGNet(replace(base.config, hier_k=k))
        net.load_state_dict(base.state_dict(), strict=True)
        nets["k" + "_".join(map(str, k))] = net.eval()
    return nets


def _timing(nets, rounds: int, batch: int, seed: int) -> None:
    import torch

    from ocmg_o3d.refine import _inference_net

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(seed)
    inf = {name: _inference_net(net) for name, net in nets.items()}
    cfg = next(iter(nets.values())).config
    m = next(iter(nets.values())).n_kept()
    patch = torch.randn(batch, cfg.n_patch, 3, generator=g)
    patch[:, :, 2] *= 0.05
    patch = torch.gather(patch, 1, patch.norm(dim=2).argsort(dim=1)[..., None].expand(-1, -1, 3))
    init = torch.nn.functional.normalize(torch.randn(batch, 3, generator=g), dim=1)
    pinit = torch.nn.functional.normalize(torch.randn(batch, m, 3, generator=g), dim=2)
    ms = {name: [] for name in inf}
    with torch.inference_mode():
        for _ in range(rounds):
            for name, net in inf.items():
                t = time.perf_counter()
                net(patch, None, init, pinit)
                ms[name].append(1000 * (time.perf_counter() - t))
    for name, v in ms.items():
        v = np.array(v[2:])
        print(f"{name}: min {v.min():.1f} ms, median {np.median(v):.1f} ms over {len(v)} batches of {batch}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ks", default="16,16,8:10,10,8", help="colon-separated hier_k triples")
    ap.add_argument("--model", default=None, help="weights file (default: the shipped model)")
    ap.add_argument("--timing", action="store_true", help="time one forward batch per count instead")
    ap.add_argument("--rounds", type=int, default=15)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--shapes", default="train")
    ap.add_argument("--names", default="benchy3d,casting,feline,skull")
    ap.add_argument("--variants", default="clean,med,gradient")
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mode", default="fast", choices=["fast", "balanced"])
    ap.add_argument("--out", default="", help="also append the JSON lines to this file")
    a = ap.parse_args(argv)
    ks = [tuple(int(x) for x in t.split(",")) for t in a.ks.split(":")]
    nets = _nets(a.model, ks)
    if a.timing:
        _timing(nets, a.rounds, a.batch, a.seed)
        return 0

    from ocmg_o3d.eval import bench, metrics, protocol
    from ocmg_o3d.refine import refine_normals_array

    init_fn = bench.get_estimator("init").fn
    out = Path(a.out) if a.out else None
    for shape in protocol.list_shapes(a.shapes, names=a.names.split(",")):
        for s in protocol.make_variants(shape, a.variants.split(","), n_points=a.points, seed=a.seed):
            init = init_fn(s.points, a.seed)
            row = {"shape": s.shape, "variant": s.variant}
            for name, net in nets.items():
                t = time.perf_counter()
                normals = refine_normals_array(s.points, init=init, model=net, mode=a.mode, seed=a.seed,
                                               return_confidence=False)
                row[name] = metrics.score(normals, s).as_dict()["rmse_u"]
                row[name + "_s"] = time.perf_counter() - t
            line = json.dumps(row)
            print(line, flush=True)
            if out is not None:
                with out.open("a") as f:
                    f.write(line + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
