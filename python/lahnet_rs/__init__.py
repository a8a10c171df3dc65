"""lahnet_rs: point-cloud registration with learned LAHNet descriptors.

The geometry (voxel grid, LSH windows) runs in a Rust core with the GIL released; the
public API is this package.
"""

from . import data
from ._native import LahnetError, __version__
from .geometry import (
    DEFAULT_SCHEME,
    SCHEMES,
    lsh_projections,
    partition,
    random_frame,
    voxel_downsample,
    voxelize,
)
from .io import read_points
from .threads import get_num_threads, num_threads, set_num_threads
from .windows import Windows, window_rms_radius

__all__ = [
    "DEFAULT_SCHEME",
    "SCHEMES",
    "LahnetError",
    "Windows",
    "__version__",
    "data",
    "get_num_threads",
    "lsh_projections",
    "num_threads",
    "partition",
    "random_frame",
    "read_points",
    "set_num_threads",
    "voxel_downsample",
    "voxelize",
    "window_rms_radius",
]
