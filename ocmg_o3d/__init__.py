"""ocmg_o3d: correctly oriented normals for Open3D point clouds.

Public surface::

    initial_normals(pcd, *, k=None, k_mst=None, seed=0)   # data-driven PCA + MST
    estimate_initial_normals(points, ...)                 # the same on (N, 3) arrays
    metrics, protocol, shapes, pcpnet                     # benchmark building blocks

Importing the package does no work and does not import Open3D.
"""

from . import metrics, pcpnet, protocol, shapes
from .initializer import InitInfo, estimate_initial_normals, initial_normals

__version__ = "0.1.0"

__all__ = [
    "initial_normals",
    "estimate_initial_normals",
    "InitInfo",
    "metrics",
    "protocol",
    "shapes",
    "pcpnet",
    "__version__",
]
