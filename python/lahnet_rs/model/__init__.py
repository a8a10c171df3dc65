"""The LAHNet descriptor network: sparse convolutions, geometry plans, transformers.

Names resolve on first access (PEP 562): the plan, the config and the CPU inference engine
(:mod:`.engine`) load without torch, the torch network on first use of one of its names.
"""

from __future__ import annotations

from typing import Any

from .._torch import import_module

_WHERE = {
    "BatchPlan": "plan",
    "GeometryPlan": "plan",
    "KernelMap": "plan",
    "collate_plans": "plan",
    "geometry_plan": "plan",
    "LAHNetConfig": "config",
    "ConvNet": "engine",
    "GroupTransformer": "attention",
    "InteractionTransformer": "attention",
    "ResUNet": "backbone",
    "LAHNet": "lahnet",
    "extract_features": "describe",
    "load_model": "lahnet",
    "SparseConv": "sparse",
    "sparse_conv": "sparse",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(f".{_WHERE[name]}", __name__, f"lahnet_rs.{name}"), name)
    raise AttributeError(f"module 'lahnet_rs.model' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
