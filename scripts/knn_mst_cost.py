"""BENCHMARKS.md section 5: the default against its neighbour search and MST edge list as before, in one process.

    python scripts/knn_mst_cost.py --clouds cad_part:clean,cad_part:stripe,cad_part:gradient --repeats 3 \\
        --out benchmarks/knn_mst/in_process.md

For each ``SHAPE:VARIANT`` of ``--clouds`` (100K points, protocol seed
``--seed``), interleaved ``--repeats`` times in this one process:
:func:`ocmg_o3d.refine.refine_normals_array` with its defaults as shipped
(``now``), and with the two functions of 2026-12-25 put back as they were
(``before``): the network's neighbour search by ``torch.topk``
(:func:`ocmg_o3d.net._nn.knn`) and scipy's MST over each undirected edge once
(``np.unique`` of the edge keys; :func:`ocmg_o3d.initializer._orient_mst`).
The order of the two alternates per repeat. Writes each run's seconds, the
ratio ``now / before`` per repeat and on the sums, and the largest difference
of the normals.

With ``--parts``, the two functions alone instead, each cloud's repeats
interleaved: the MST on its PCA normals (k = 30, the MST's 10 neighbours;
whether every sign is the same), and the neighbour search of one forward
batch's patches (``--batch`` patches of 128 points, k = 16, one thread, the
median of 20 calls).

    python scripts/knn_mst_cost.py --parts --clouds cad_part:clean,fertility:gradient,homer:stripe \
        --repeats 5 --out benchmarks/knn_mst/parts.md
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path


def _topk_knn(queries, points, k):
    """The neighbour search as it was: torch's topk on the distances."""
    import torch

    d = torch.cdist(queries.transpose(1, 2), points.transpose(1, 2))
    return d.topk(min(k, points.shape[-1]), dim=-1, largest=False, sorted=True).indices.transpose(1, 2)


def _unique_edges_mst(points, normals, k, nbrs=None):
    """:func:`ocmg_o3d.initializer._orient_mst` as it was: each undirected edge once (``np.unique``)."""
    import numpy as np
    from scipy.spatial import cKDTree

    from ocmg_o3d.initializer import _mst_signs

    n = len(points)
    kk = int(min(k, n - 1))
    nb = cKDTree(points).query(points, k=kk + 1, workers=-1)[1] if nbrs is None else nbrs[:, :kk + 1]
    rows, cols = np.repeat(np.arange(n), kk), nb[:, 1:].ravel()
    key = np.unique(np.minimum(rows, cols).astype(np.int64) * n + np.maximum(rows, cols))
    return _mst_signs(points, normals, key // n, key % n)


def _parts(a) -> int:
    import numpy as np
    import torch
    from scipy.spatial import cKDTree

    from ocmg_o3d import initializer
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.net._nn import knn
    from ocmg_o3d.net.patches import build_batch, prepared_cloud

    def timed(fn, *args):
        t0 = time.perf_counter()
        out = fn(*args)
        return time.perf_counter() - t0, out

    lines = [f"{a.points} points, seed {a.seed}, {a.repeats} interleaved repeats per cloud.", "",
             "| cloud | MST s `before` (median) | MST s `now` | now / before | same signs | knn ms `before` | "
             "knn ms `now` | now / before | same indices |", "|---|---|---|---|---|---|---|---|---|"]
    torch.set_num_threads(1)
    for spec in a.clouds.split(","):
        name, variant = spec.split(":")
        shape = protocol.list_shapes(a.shapes, names=[name])[0]
        (s,) = protocol.make_variants(shape, (variant,), n_points=a.points, seed=a.seed)
        p = s.points
        normals = initializer._pca_o3d(p, 30)
        nb = cKDTree(p).query(p, k=11)[1]
        mst = {"before": [], "now": []}
        same = True
        for rep in range(a.repeats):
            ref = None
            for kind in (("before", "now") if rep % 2 == 0 else ("now", "before")):
                fn = _unique_edges_mst if kind == "before" else initializer._orient_mst
                t, out = timed(fn, p, normals, 10, nb)
                mst[kind].append(t)
                same &= ref is None or np.array_equal(out, ref)
                ref = out
        cloud = prepared_cloud(p, normals)
        q = np.random.default_rng(a.seed).choice(len(p), a.batch, replace=False)
        patch = torch.from_numpy(build_batch(cloud, q, 128, 0, rng=np.random.default_rng(0))["patch"]).transpose(1, 2)
        ks = {"before": [], "now": []}
        with torch.inference_mode():
            idx = {"before": _topk_knn(patch, patch, 16), "now": knn(patch, patch, 16)}
            for rep in range(a.repeats):
                for kind in (("before", "now") if rep % 2 == 0 else ("now", "before")):
                    fn = _topk_knn if kind == "before" else knn
                    ks[kind].append(np.median([timed(fn, patch, patch, 16)[0] for _ in range(20)]) * 1e3)
        mb, mn, kb, kn = (float(np.median(x)) for x in (mst["before"], mst["now"], ks["before"], ks["now"]))
        lines.append(f"| {name} {variant} | {mb:.3f} | {mn:.3f} | {mn / mb:.3f} | {'yes' if same else 'NO'} | "
                     f"{kb:.2f} | {kn:.2f} | {kn / kb:.3f} | "
                     f"{'yes' if torch.equal(idx['before'], idx['now']) else 'no (ties)'} |")
        print(lines[-1], flush=True)
    _write(lines, a.out)
    return 0


def _write(lines: list, out: str) -> None:
    """Write the table's ``lines`` to ``out`` (its folder made) and print them."""
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", default="test")
    ap.add_argument("--clouds", default="cad_part:clean", help="comma-separated SHAPE:VARIANT")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--parts", action="store_true", help="time the two functions alone")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--out", default="out/knn_mst_cost.md")
    a = ap.parse_args(argv)
    if a.parts:
        return _parts(a)

    import numpy as np
    import torch

    from ocmg_o3d import initializer
    from ocmg_o3d.eval import protocol
    from ocmg_o3d.net import heads, hierarchy, local_features, network
    from ocmg_o3d.refine import refine_normals_array

    users = (heads, hierarchy, local_features, network)  # the modules that call knn by name
    shipped = {"knn": network.knn, "mst": initializer._orient_mst}

    def use(kind):
        knn, mst = (shipped["knn"], shipped["mst"]) if kind == "now" else (_topk_knn, _unique_edges_mst)
        for m in users:
            m.knn = knn
        initializer._orient_mst = mst

    lines = [f"{a.points} points, seed {a.seed}, one process, torch threads {torch.get_num_threads()}, "
             f"{a.repeats} interleaved repeats (the order alternating).", "",
             "| cloud | seconds `before` | seconds `now` | now / before per repeat | **now / before on the sums** | "
             "max normal difference |", "|---|---|---|---|---|---|"]
    try:
        for spec in a.clouds.split(","):
            name, variant = spec.split(":")
            shape = protocol.list_shapes(a.shapes, names=[name])[0]
            (s,) = protocol.make_variants(shape, (variant,), n_points=a.points, seed=a.seed)
            secs, out = {"before": [], "now": []}, {}
            for rep in range(a.repeats):
                for kind in (("before", "now") if rep % 2 == 0 else ("now", "before")):
                    use(kind)
                    t0 = time.perf_counter()
                    out[kind] = refine_normals_array(s.points, seed=a.seed, return_confidence=False)
                    secs[kind].append(time.perf_counter() - t0)
                    print(f"{spec} repeat {rep} {kind}: {secs[kind][-1]:.1f} s", flush=True)
            b, n = secs["before"], secs["now"]
            lines.append(f"| {name} {variant} | {', '.join(f'{x:.1f}' for x in b)} | "
                         f"{', '.join(f'{x:.1f}' for x in n)} | {', '.join(f'{y / x:.3f}' for x, y in zip(b, n))} | "
                         f"**{sum(n) / sum(b):.3f}** | "
                         f"{np.abs(out['now'] - out['before']).max():.1e} |")
    finally:
        use("now")
    _write(lines, a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
