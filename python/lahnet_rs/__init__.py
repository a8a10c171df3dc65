"""lahnet_rs: point-cloud registration with learned LAHNet descriptors.

The geometry (voxel grid, LSH windows) runs in a Rust core with the GIL released; the
public API is this package. torch is optional: ``register``, ``extract_features`` and the
torch-free ``ConvNet`` run a convolution-only model on the CPU without it; the torch
network (``LAHNet``, ``load_model``) and training import it on first use.
"""

import importlib
from typing import Any

from . import freespace, gtlog, metrics, up, yaw
from ._native import LahnetError, __version__
from .correspond import (
    knn,
    mutual_matches,
    overlap_ratio,
    radius_pairs,
    top_k_matches,
    two_way_matches,
)
from .geometry import (
    DEFAULT_SCHEME,
    SCHEMES,
    lsh_projections,
    partition,
    planar_normals,
    random_frame,
    voxel_downsample,
    voxelize,
)
from .gtlog import read_gt_info, read_gt_log
from .io import read_points
from .pipeline import IcpResult, Registration, estimate, icp, register
from .ransac import RansacResult, Sc2Result, ransac, sc2
from .threads import get_num_threads, num_threads, set_num_threads
from .windows import Windows, window_rms_radius

__all__ = [
    "DEFAULT_SCHEME",
    "SCHEMES",
    "ConvNet",
    "IcpResult",
    "LAHNet",
    "LAHNetConfig",
    "LahnetError",
    "RansacResult",
    "Registration",
    "Sc2Result",
    "Windows",
    "__version__",
    "data",
    "estimate",
    "extract_features",
    "freespace",
    "geometry_plan",
    "get_num_threads",
    "gtlog",
    "icp",
    "knn",
    "load_model",
    "lsh_projections",
    "metrics",
    "model",
    "mutual_matches",
    "num_threads",
    "overlap_ratio",
    "partition",
    "planar_normals",
    "radius_pairs",
    "random_frame",
    "ransac",
    "read_gt_info",
    "read_gt_log",
    "read_points",
    "register",
    "sc2",
    "set_num_threads",
    "top_k_matches",
    "two_way_matches",
    "up",
    "voxel_downsample",
    "voxelize",
    "window_rms_radius",
    "yaw",
]

# Names resolved on first access (PEP 562): some of their modules import torch.
_LAZY = {
    "ConvNet": "model",
    "LAHNet": "model",
    "LAHNetConfig": "model",
    "extract_features": "model",
    "geometry_plan": "model",
    "load_model": "model",
}
_LAZY_MODULES = ("model", "data")


def __getattr__(name: str) -> Any:
    if name in _LAZY_MODULES:
        return importlib.import_module(f".{name}", __name__)
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'lahnet_rs' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY) | set(_LAZY_MODULES))
