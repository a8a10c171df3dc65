"""The fixed split of the real development scene (``shared/data/real/3dmatch-dev``).

All 60 fragments of 3DMatch's ``7-scenes-redkitchen``: **dev-train** = fragments 0-29 (may be
trained on), **dev-val** = fragments 30-59 (validation and model selection only). A pair
belongs to a split when both its fragments do; pairs with one end in each are in neither.

:func:`guard_training` is the one gate every training list passes: a dev-val fragment of the
dev scene can never enter training, whatever folder or flag brought it.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

DEV_SCENE = "7-scenes-redkitchen"
SPLITS: dict[str, range] = {"dev-train": range(0, 30), "dev-val": range(30, 60)}
_BIN = re.compile(r"cloud_bin_(\d+)\.")


def split_fragments(name: str) -> range:
    """The fragment ids of split ``name`` (``dev-train`` or ``dev-val``)."""
    try:
        return SPLITS[name]
    except KeyError:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {name!r}") from None


def dev_paths(shared: str | os.PathLike[str] | None = None) -> tuple[Path, Path]:
    """``(data_root, benchmarks_dir)`` of the dev scene under ``shared`` (default
    ``$LAHNET_SHARED`` or ``../shared`` of the working directory)."""
    root = Path(shared or os.environ.get("LAHNET_SHARED", "../shared")) / "data" / "real"
    data, gt = root / "3dmatch-dev", root / "benchmarks"
    if not (data / DEV_SCENE).is_dir():
        raise ValueError(f"the dev scene is not at {data / DEV_SCENE}")
    return data, gt


def fragment_id(path: str | os.PathLike[str]) -> int | None:
    """``k`` of a ``cloud_bin_<k>.<ext>`` file name, else None."""
    m = _BIN.match(Path(path).name)
    return int(m.group(1)) if m else None


def is_dev_val(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a dev-val fragment of the dev scene (a ``cloud_bin_<k>`` file with
    30 <= k < 60 in a folder named for the scene, ``<prefix>_<scene>`` included)."""
    p = Path(path)
    k = fragment_id(p)
    in_scene = p.parent.name == DEV_SCENE or p.parent.name.endswith("_" + DEV_SCENE)
    return in_scene and k is not None and k in SPLITS["dev-val"]


def guard_training(paths: Iterable[str | os.PathLike[str]]) -> None:
    """Raises ValueError if any training file is a dev-val fragment."""
    bad = sorted({str(p) for p in paths if is_dev_val(p)})
    if bad:
        raise ValueError(
            f"{len(bad)} training file(s) are dev-val fragments (redkitchen 30-59, validation "
            f"only), e.g. {bad[0]}; train on the dev-train split (fragments 0-29)"
        )
