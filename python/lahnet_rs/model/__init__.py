"""The LAHNet descriptor network: sparse convolutions, geometry plans, transformers."""

from .attention import GroupTransformer, InteractionTransformer
from .backbone import ResUNet
from .lahnet import LAHNet, LAHNetConfig, extract_features, load_model
from .plan import BatchPlan, GeometryPlan, KernelMap, collate_plans, geometry_plan
from .sparse import SparseConv, sparse_conv

__all__ = [
    "BatchPlan",
    "GeometryPlan",
    "GroupTransformer",
    "InteractionTransformer",
    "KernelMap",
    "LAHNet",
    "LAHNetConfig",
    "ResUNet",
    "SparseConv",
    "collate_plans",
    "extract_features",
    "geometry_plan",
    "load_model",
    "sparse_conv",
]
