"""ocmg_o3d: correctly oriented normals for Open3D point clouds (OCMG-Net).

Public surface::

    initial_normals(pcd, *, viewpoint=None, k=None, k_mst=None,         # data-driven PCA + MST
                    k_orient=None, sign_repair=True,                    #   + thin-wall sign repair
                    poisson_signs=True, seed=0)                         #   + Poisson sign check
    estimate_initial_normals(points, ...)                               # the same on (N, 3) arrays
    refine_normals(pcd, *, viewpoint=None, init=None, model=None,       # OCMG-Net refinement
                   mode="auto", poisson_signs=True, seed=0)
    Direction(vector), OrientationWarning, read_viewpoint(path)         # where the sensor was
    reconstruct(pcd, *, depth=8, backend="open3d", trim=0.0)            # Poisson surface
    denoise(pcd, *, normals=None, iterations=15, k=15)                  # normal-guided denoising
    read_cloud(path), write_cloud(path, pcd)                            # ply pcd npz xyz xyzn las laz
    refine_tiles(inputs, out_dir, *, scheduler=None, n_workers=2, ...)  # tiled clouds on Dask, out of core
    split_cloud(path, out_dir, *, tile_points=250_000)                  #   (ocmg-o3d[dask])
    metrics, protocol, shapes, pcpnet                                   # benchmark building blocks

Importing the package does no work and does not import Open3D or torch.
"""

from .eval import metrics, pcpnet, protocol, shapes
from .initializer import InitInfo, estimate_initial_normals, initial_normals
from .cloud_io import read_cloud, write_cloud
from .distributed import TileResult, TilesReport, refine_tiles, split_cloud
from .apps.denoising import denoise
from .apps.reconstruction import reconstruct
from .refine import NoModelError, refine_normals, refine_normals_array
from .viewpoint import Direction, OrientationWarning, read_viewpoint

__version__ = "0.1.0"

__all__ = [
    "initial_normals",
    "estimate_initial_normals",
    "InitInfo",
    "refine_normals",
    "refine_normals_array",
    "NoModelError",
    "Direction",
    "OrientationWarning",
    "read_viewpoint",
    "reconstruct",
    "denoise",
    "read_cloud",
    "write_cloud",
    "refine_tiles",
    "split_cloud",
    "TilesReport",
    "TileResult",
    "metrics",
    "protocol",
    "shapes",
    "pcpnet",
    "__version__",
]
