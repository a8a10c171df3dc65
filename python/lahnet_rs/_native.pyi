# Type stubs of the PyO3 binding (rust/lahnet-py). Private: use the lahnet_rs API.
from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str
DEFAULT_SCHEME: str

class LahnetError(RuntimeError):
    """An internal error of lahnet (a caught Rust panic): a bug, please report it."""

def voxel_downsample(
    points_arr: npt.NDArray[np.float32], voxel_size: float
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64], npt.NDArray[np.int32]]: ...
def partition(
    points_arr: npt.NDArray[np.float32],
    window_size: int,
    bins: int,
    rounds: int,
    scheme: str,
    seed: int,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]: ...
def lsh_projections(bins: int, rounds: int, seed: int) -> npt.NDArray[np.float32]: ...
def random_frame(seed: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
def schemes() -> list[str]: ...
def lzf_decompress(data: bytes, size: int) -> bytes: ...
def set_num_threads(n: int) -> None: ...
def get_num_threads() -> int: ...
def _panic_for_test() -> None: ...
def mutual_matches(
    feat_src: npt.NDArray[np.float32], feat_tgt: npt.NDArray[np.float32], mutual: bool
) -> npt.NDArray[np.int64]: ...
def top_k_matches(
    feat_src: npt.NDArray[np.float32], feat_tgt: npt.NDArray[np.float32], k: int
) -> npt.NDArray[np.int64]: ...
def knn(
    pts: npt.NDArray[np.float32], queries: npt.NDArray[np.float32], k: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]: ...
def planar_normals(
    pts: npt.NDArray[np.float32], k: int, flatness: float
) -> npt.NDArray[np.float64]: ...
def radius_pairs(
    src: npt.NDArray[np.float32],
    tgt: npt.NDArray[np.float32],
    r: float,
    transform_arr: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.int64]: ...
def overlap_ratio(
    src: npt.NDArray[np.float32],
    tgt: npt.NDArray[np.float32],
    transform_arr: npt.NDArray[np.float64],
    r: float,
) -> float: ...
def ransac(
    src: npt.NDArray[np.float32],
    tgt: npt.NDArray[np.float32],
    correspondences: npt.NDArray[np.int64],
    distance: float,
    max_iterations: int,
    confidence: float,
    seed: int,
    edge_ratio: float,
    refine_rounds: int,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], float, float, int, bool]: ...
def sc2(
    src: npt.NDArray[np.float32],
    tgt: npt.NDArray[np.float32],
    correspondences: npt.NDArray[np.int64],
    distance: float,
    compat_distance: float,
    nms_radius: float,
    seed_ratio: float,
    k1: int,
    k2: int,
    power_iterations: int,
    refine_rounds: int,
    weighted_refit: bool,
    alternatives: int,
    sample: int,
    sample_inliers: int,
) -> tuple[
    tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], float, float, int, bool],
    npt.NDArray[np.int64],
    list[list[int]],
    int | None,
    list[tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], float, float, int, bool]],
    bool,
]: ...
def geometry_plan(
    coords_arr: npt.NDArray[np.int32],
    levels: int,
    conv1_kernel: int,
    conv1_map: bool,
    windows: list[tuple[int, int]],
    scheme: str,
    bins: int,
    rounds: int,
    seed: int,
) -> dict[str, Any]: ...
def cat_kernel_maps(
    inputs: list[npt.NDArray[np.int64]],
    outputs: list[npt.NDArray[np.int64]],
    ptrs: list[npt.NDArray[np.int64]],
    in_off: list[int],
    out_off: list[int],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.int64]]: ...

class ConvMap:
    """A kernel map owned by the Rust sparse convolution (pairs by output and by input)."""

    @property
    def n_in(self) -> int: ...
    @property
    def n_out(self) -> int: ...
    @property
    def volume(self) -> int: ...

def conv_map(
    input: npt.NDArray[np.int64],
    output: npt.NDArray[np.int64],
    ptr: npt.NDArray[np.int64],
    n_in: int,
    n_out: int,
) -> ConvMap: ...
def conv_apply(
    x: npt.NDArray[np.floating[Any]],
    w: npt.NDArray[np.floating[Any]],
    map: ConvMap,
    by_input: bool = False,
) -> npt.NDArray[np.floating[Any]]: ...
def conv_weight_grad(
    x: npt.NDArray[np.floating[Any]],
    g: npt.NDArray[np.floating[Any]],
    map: ConvMap,
    transposed: bool = False,
) -> npt.NDArray[np.floating[Any]]: ...
def occupancy_conv(
    bits: npt.NDArray[np.uint64], w: npt.NDArray[np.floating[Any]]
) -> npt.NDArray[np.floating[Any]]: ...
def occupancy_grad(
    bits: npt.NDArray[np.uint64], g: npt.NDArray[np.floating[Any]], volume: int
) -> npt.NDArray[np.floating[Any]]: ...
def icp(
    src: npt.NDArray[np.float32],
    tgt: npt.NDArray[np.float32],
    init: npt.NDArray[np.float64],
    max_distance: float,
    max_iterations: int,
    tolerance: float,
) -> tuple[npt.NDArray[np.float64], float, float, int]: ...
def raycast(
    shapes: npt.NDArray[np.float64],
    origin: npt.NDArray[np.float64],
    dirs: npt.NDArray[np.float32],
    t_min: float,
    t_max: float,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]: ...
