"""Thread count of the Rust core (its own rayon pool, rebuilt after ``fork``)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

from . import _native
from ._validate import integer

_requested = 0  # what set_num_threads was last given (0 = default)
# Oversubscription beyond a few threads per CPU only slows every call (4096 threads on two
# cores made each call take 30 s), so more is refused.
MAX_THREADS = max(64, 4 * (os.cpu_count() or 1))


def set_num_threads(n: int) -> None:
    """Threads used by later calls; 0 restores the default (``RAYON_NUM_THREADS`` if set,
    else one per CPU)."""
    global _requested
    _requested = integer(n, "num_threads", minimum=0, maximum=MAX_THREADS)
    _native.set_num_threads(_requested)


def get_num_threads() -> int:
    """Threads the core's calls currently run on."""
    return _native.get_num_threads()


@contextlib.contextmanager
def num_threads(n: int) -> Iterator[None]:
    """Run the enclosed calls on ``n`` threads, then restore the previous setting.

    The setting is process-wide, so this is not meant for use from several threads at once.
    """
    previous = _requested
    set_num_threads(n)
    try:
        yield
    finally:
        set_num_threads(previous)
