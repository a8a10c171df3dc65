"""A tqdm progress bar when wanted and installed, else one that does nothing."""

from __future__ import annotations

import sys
from typing import Any


class _Null:
    def __init__(self, **_: Any) -> None: ...
    def update(self, _: int) -> None: ...
    def set_postfix(self, **_: Any) -> None: ...
    def close(self) -> None: ...


def progress_bar(enabled: bool, **kw: Any) -> Any:
    if enabled:
        try:
            from tqdm import tqdm

            return tqdm(file=sys.stderr, dynamic_ncols=True, **kw)
        except ImportError:
            pass
    return _Null()
