"""Headless renders of results (Open3D OffscreenRenderer; Vulkan on llvmpipe without a GPU).

Open3D aborts at exit when two OffscreenRenderers were alive in one process,
so :class:`Renderer` wraps a single one that every picture reuses; create one
per process (the gallery command does).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["Renderer", "normal_colors", "error_colors", "facing_colors", "render_gallery", "render_scan_gallery"]


def normal_colors(normals: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] from unit normals: ``(n + 1) / 2``."""
    return np.clip((np.asarray(normals, dtype=np.float64) + 1.0) / 2.0, 0.0, 1.0)


def error_colors(angles: np.ndarray, *, vmax: float = 60.0) -> np.ndarray:
    """Heat-map RGB for angle errors in degrees (0 blue ... ``vmax`` and above red)."""
    import matplotlib

    return matplotlib.colormaps["jet"](np.clip(np.asarray(angles) / vmax, 0.0, 1.0))[:, :3]


class Renderer:
    """One reusable offscreen renderer.

    Parameters
    ----------
    width, height : int, default 480, 400
    """

    def __init__(self, width: int = 480, height: int = 400):
        import open3d as o3d

        self._o3d = o3d
        self._r = o3d.visualization.rendering.OffscreenRenderer(int(width), int(height))
        self._r.scene.set_background([1.0, 1.0, 1.0, 1.0])
        # no tone mapping: the colours given (normal maps, error scales, the CPU shading) are the colours drawn
        self._r.scene.view.set_post_processing(False)

    def _camera(self, pts: np.ndarray, view, eye=None, up=None) -> None:
        centre = (pts.min(axis=0) + pts.max(axis=0)) / 2.0
        if eye is None:
            radius = float(np.linalg.norm(np.ptp(pts, axis=0))) / 2.0 or 1.0
            d = np.asarray(view, dtype=np.float64)
            d /= np.linalg.norm(d)
            eye = centre + d * radius * 2.6
        else:
            d = np.asarray(eye, dtype=np.float64) - centre
            d /= np.linalg.norm(d)
        if up is None:
            up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
        self._r.setup_camera(45.0, centre, np.asarray(eye, dtype=np.float64), np.asarray(up, dtype=np.float64))

    def cloud(self, points, colors, *, view=(1.0, -1.2, 0.8), point_size: float = 2.0, eye=None,
              up=None) -> np.ndarray:
        """Render a coloured cloud; returns an ``(H, W, 3) uint8`` image.

        ``eye`` (a camera position, e.g. a scan's sensor) overrides ``view``; ``up``: the image's up vector.
        """
        o3d = self._o3d
        pts = np.asarray(points, dtype=np.float64)
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, dtype=np.float64))
        mat = o3d.visualization.rendering.MaterialRecord()
        mat.shader, mat.point_size = "defaultUnlit", float(point_size)
        return self._draw(pc, mat, pts, view, eye, up)

    def mesh(self, mesh, *, view=(1.0, -1.2, 0.8), color=(0.75, 0.78, 0.85), eye=None, up=None,
             point_size: float = 2.5) -> np.ndarray:
        """Render a triangle mesh as its vertices shaded by a headlight; returns an ``(H, W, 3) uint8`` image
        (``eye``, ``up`` as :meth:`cloud`).

        The shading is computed here (:func:`_shaded`, Lambert from the camera's direction) and the vertices are
        drawn as ``point_size`` pixel points with the unlit point shader, dense enough on Poisson meshes to read
        as a surface. Triangles are not drawn: on llvmpipe the OffscreenRenderer's mesh shaders, lit and unlit,
        stalled at full CPU in ``render_to_image`` on the gallery's Poisson meshes after other geometry had been
        drawn (2026-12-24: ``cube_analytic_sharp``, low noise, 50K points, more than a minute, reproducibly in
        some scripts and not in others); its point shader never did.
        """
        m = self._o3d.geometry.TriangleMesh(mesh)
        verts = np.asarray(m.vertices)
        centre = (verts.min(axis=0) + verts.max(axis=0)) / 2.0
        light = (np.asarray(eye, dtype=np.float64) - centre) if eye is not None else np.asarray(view, dtype=np.float64)
        return self.cloud(verts, _shaded(m, light, color=color), view=view, point_size=point_size, eye=eye, up=up)

    def _draw(self, geom, mat, pts, view, eye=None, up=None) -> np.ndarray:
        scene = self._r.scene
        scene.clear_geometry()
        scene.add_geometry("g", geom, mat)
        scene.scene.set_sun_light([-0.5, 0.5, -1.0], [1.0, 1.0, 1.0], 75000)
        scene.scene.enable_sun_light(True)
        self._camera(pts, view, eye, up)
        return np.asarray(self._r.render_to_image()).copy()


def _panel(images, titles, path, suptitle: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(images), figsize=(3.6 * len(images), 3.4))
    for ax, im, t in zip(np.atleast_1d(axes), images, titles):
        ax.imshow(im)
        ax.set_title(t, fontsize=9)
        ax.axis("off")
    fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def render_gallery(out_dir, *, shapes=("cube_analytic_smooth", "torus_analytic"), noise: str = "high",
                   n_points: int = 100_000, seed: int = 0, model=None, progress: bool = True) -> list[Path]:
    """Render the gallery into ``out_dir``; returns the written PNG paths.

    Pictures: clouds coloured by their normals; CND error heat maps
    (Open3D PCA+MST k=30, the ocmg_o3d initialiser, the refined normals of
    the shipped model or ``model``) on the ``noise`` variant; Poisson meshes
    from each normal source; denoising before/after with the initialiser's
    and the refined normals.
    """
    from tqdm import tqdm

    from ..eval import metrics, protocol
    from ..eval.bench import get_estimator
    from .denoising import denoise_points
    from .reconstruction import reconstruct

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sources = {"Open3D PCA+MST k=30": get_estimator("o3d-k30"), "ocmg_o3d initialiser": get_estimator("init"),
               "ocmg_o3d refined": get_estimator("ocmg", model=model)}
    # compute everything before the renderer exists: Open3D's Poisson was seen to hang
    # when run while an OffscreenRenderer is alive in the same process
    jobs = []
    for name in tqdm(shapes, desc="gallery data", disable=not progress):
        s = next(protocol.make_variants(name, (noise,), n_points=n_points, seed=seed))
        normals = {k: e.fn(s.points, seed) for k, e in sources.items()}
        cnd = metrics.cnd_targets(s.points, s.clean_points, s.clean_normals)
        errors = {}
        for k, n in normals.items():
            flip = metrics.needs_global_flip(n, cnd)
            errors[k] = metrics.angle_errors(-n if flip else n, cnd, oriented=True)
        meshes = {k: reconstruct(s.points, normals=n, depth=7) for k, n in normals.items()}
        denoised = {k: denoise_points(s.points, normals[k]) for k in ("ocmg_o3d initialiser", "ocmg_o3d refined")}
        jobs.append((name, s, normals, errors, meshes, denoised))
    r = Renderer()
    written = []
    for name, s, normals, errors, meshes, denoised in tqdm(jobs, desc="gallery renders", disable=not progress):
        imgs, titles = [r.cloud(s.points, normal_colors(s.normals))], ["true normals"]
        for k, ang in errors.items():
            imgs.append(r.cloud(s.points, error_colors(ang)))
            titles.append(f"{k}\noriented CND {metrics.rmse(ang):.1f} deg")
        path = out / f"{name}_{noise}_cnd_error.png"
        _panel(imgs, titles, path, f"{name}, {noise} noise: oriented CND error (blue 0, red >= 60 deg)")
        written.append(path)
        path = out / f"{name}_{noise}_normals.png"
        _panel([r.cloud(s.points, normal_colors(n)) for n in normals.values()], list(normals), path,
               f"{name}, {noise} noise: points coloured by normal (n + 1) / 2")
        written.append(path)
        path = out / f"{name}_{noise}_poisson.png"
        _panel([r.mesh(m) for m in meshes.values()], [f"Poisson from {k}" for k in meshes], path,
               f"{name}, {noise} noise: Poisson surfaces (depth 7; dark: inside out)")
        written.append(path)
        col = normal_colors(normals["ocmg_o3d refined"])
        path = out / f"{name}_{noise}_denoise.png"
        _panel([r.cloud(s.points, col)] + [r.cloud(d, col) for d in denoised.values()],
               ["noisy input"] + [f"denoised ({k} normals)" for k in denoised],
               path, f"{name}, {noise} noise: normal-guided denoising (15 neighbours, 15 iterations)")
        written.append(path)
    return written


def facing_colors(normals: np.ndarray, points: np.ndarray, sensor) -> np.ndarray:
    """RGB of a facing map: blue-grey where ``n . (sensor - p) > 0`` (faces the sensor), red where not."""
    away = np.einsum("ij,ij->i", normals, np.asarray(sensor, dtype=np.float64) - points) <= 0
    return np.where(away[:, None], [0.85, 0.05, 0.05], [0.35, 0.45, 0.6])


def _shaded(mesh, light, *, color=(0.75, 0.78, 0.85)) -> np.ndarray:
    """``(V, 3)`` vertex colours of ``mesh``: ``color`` lit by a directional ``light`` (the direction toward it;
    Lambert, one-sided, 0.2 ambient: a surface turned inside out, its vertex normals away from the light, is dark)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(mesh)
    m.compute_vertex_normals()
    n = np.asarray(m.vertex_normals)
    d = np.asarray(light, dtype=np.float64)
    d = d / (np.linalg.norm(d) or 1.0)
    lam = np.clip(n @ d, 0.0, 1.0)
    return np.clip(np.asarray(color, dtype=np.float64)[None, :] * (0.2 + 0.8 * lam)[:, None], 0, 1)


def render_scan_gallery(scan, out_dir, *, n_points: int = 100_000, seed: int = 0, model=None,
                        depth: int = 8, progress: bool = True) -> list[Path]:
    """Pictures of a real scan whose file records its sensor (PCD ``VIEWPOINT``; the default line is taken).

    ``<name>_normals.png``: points coloured by normal; ``<name>_facing.png``: facing maps (red: facing
    away from the sensor) for Open3D PCA+MST (k=30), the initialiser and ocmg without a viewpoint, and
    ocmg with the file's; ``<name>_poisson.png``: Poisson surfaces (``depth``, lowest-density 10 % of
    vertices trimmed) from ocmg's normals with and without the viewpoint, and from Open3D PCA+MST. Invalid (NaN) pixels are dropped and
    ``n_points`` drawn (seeded). Seen from the sensor.
    """
    import warnings

    from tqdm import tqdm

    from ..cloud_io import read_cloud
    from ..eval.bench import get_estimator
    from ..eval.scans import facing
    from ..refine import refine_normals_array
    from ..viewpoint import read_viewpoint
    from .reconstruction import reconstruct

    scan = Path(scan)
    sensor = read_viewpoint(scan, default_is_sensor=True)
    if sensor is None:
        raise ValueError(f"{scan}: the file records no sensor position (PCD VIEWPOINT)")
    p = read_cloud(scan, invalid="drop").point.positions.numpy().astype(np.float64)
    if len(p) > n_points:
        p = p[np.sort(np.random.default_rng(seed).choice(len(p), n_points, replace=False))]
    normals = {}
    steps = [("Open3D PCA+MST k=30", lambda: get_estimator("o3d-k30").fn(p, seed)),
             ("initialiser", lambda: get_estimator("init").fn(p, seed)),
             ("ocmg", lambda: refine_normals_array(p, model=model, seed=seed, return_confidence=False)),
             ("ocmg + viewpoint", lambda: refine_normals_array(p, viewpoint=sensor, model=model, seed=seed, return_confidence=False))]
    for name, fn in tqdm(steps, desc="scan gallery data", disable=not progress):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            normals[name] = fn()
    # trim: the lowest-density 10 % of vertices, the closing bubble Poisson puts around an open scene
    meshes = {k: reconstruct(p, normals=normals[k], depth=depth, trim=0.1)
              for k in ("ocmg + viewpoint", "ocmg", "Open3D PCA+MST k=30")}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # seen from the sensor, image up = the camera's -y (depth cameras store y pointing down); a sensor at the
    # centre of its points (a panoramic scan) is looked at from farther back
    centre = (p.min(axis=0) + p.max(axis=0)) / 2.0
    eye = sensor if np.linalg.norm(sensor - centre) > 0.1 * np.linalg.norm(np.ptp(p, axis=0)) else None
    cam = {"eye": eye, "up": np.array([0.0, -1.0, 0.0]), "view": sensor - centre if eye is not None else (1, -1.2, 0.8)}
    r = Renderer()
    stem = scan.stem.replace(".", "_")
    written = []
    path = out / f"{stem}_normals.png"
    _panel([r.cloud(p, normal_colors(n), **cam) for n in normals.values()], list(normals), path,
           f"{scan.name}: {len(p)} points coloured by normal (n + 1) / 2, seen from the sensor")
    written.append(path)
    path = out / f"{stem}_facing.png"
    _panel([r.cloud(p, facing_colors(n, p, sensor), **cam) for n in normals.values()],
           [f"{k}\n{facing(n, p, np.broadcast_to(sensor, p.shape)):.2f} % facing" for k, n in normals.items()],
           path, f"{scan.name}: red = normal facing away from the sensor")
    written.append(path)
    path = out / f"{stem}_poisson.png"
    _panel([r.mesh(m, **cam) for m in meshes.values()],
           [f"Poisson from {k}\n{len(m.triangles)} triangles" for k, m in meshes.items()], path,
           f"{scan.name}: Poisson surfaces (depth {depth}), shaded by a headlight (dark: inside out)")
    written.append(path)
    return written
