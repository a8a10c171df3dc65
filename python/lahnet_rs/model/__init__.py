"""The LAHNet descriptor network: sparse convolutions, geometry plans, transformers."""

from .plan import BatchPlan, GeometryPlan, KernelMap, collate_plans, geometry_plan
from .sparse import SparseConv, sparse_conv

__all__ = [
    "BatchPlan",
    "GeometryPlan",
    "KernelMap",
    "SparseConv",
    "collate_plans",
    "geometry_plan",
    "sparse_conv",
]
