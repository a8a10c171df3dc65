"""torch is an optional dependency: registering and describing with a convolution-only model
on the CPU runs without it (:mod:`lahnet_rs.model.engine`); the torch network, training,
transformers and GPUs need it (``pip install 'lahnet-rs[torch]'``)."""

from __future__ import annotations

import importlib
from types import ModuleType

HINT = "pip install 'lahnet-rs[torch]'"


def import_module(name: str, package: str, what: str) -> ModuleType:
    """``importlib.import_module``, with a missing torch reported as what needs it and how
    to install it."""
    try:
        return importlib.import_module(name, package)
    except ModuleNotFoundError as e:
        if e.name != "torch":
            raise
        raise ModuleNotFoundError(
            f"{what} needs PyTorch, which is not installed: {HINT} (registering with the "
            "bundled weights on the CPU does not)",
            name="torch",
        ) from None
