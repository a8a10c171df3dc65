"""The GIL is released during Rust calls, thread settings are honoured, and the pool
works in forked children (PyTorch DataLoader workers)."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import lahnet_rs as lr

BIG = np.random.default_rng(1).uniform(size=(1_500_000, 3)).astype(np.float32)


def test_gil_is_released_during_partition():
    """A pure-Python thread keeps running while another thread is inside Rust."""
    ticks = 0
    done = threading.Event()

    def spin() -> None:
        nonlocal ticks
        while not done.is_set():
            ticks += 1

    with lr.num_threads(1):
        lr.partition(BIG, 128, scheme="paper")  # warm up
        t = time.perf_counter()
        lr.partition(BIG, 128, scheme="paper")
        solo = time.perf_counter() - t
        spinner = threading.Thread(target=spin)
        spinner.start()
        time.sleep(0.05)
        before = ticks
        worker = threading.Thread(target=lr.partition, args=(BIG, 128), kwargs={"scheme": "paper"})
        worker.start()
        worker.join()
        during = ticks - before
        done.set()
        spinner.join()
    # Holding the GIL would freeze the counter for the whole call.
    assert during > 1000, f"Python thread made {during} steps during a {solo:.2f} s call"


def test_set_num_threads_and_default():
    with lr.num_threads(3):
        assert lr.get_num_threads() == 3
    lr.set_num_threads(0)
    assert lr.get_num_threads() == (os.cpu_count() or 1) or "RAYON_NUM_THREADS" in os.environ


def test_rayon_num_threads_env_is_honoured():
    code = "import lahnet_rs as lr; print(lr.get_num_threads())"
    env = {**os.environ, "RAYON_NUM_THREADS": "3"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert out.stdout.strip() == "3"


def _child(queue) -> None:
    win = lr.partition(BIG[:200_000], 64)
    queue.put(int(win.order[:10].sum()))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork()")
def test_partition_in_forked_child_after_parallel_call_in_parent():
    with lr.num_threads(2):
        expect = int(lr.partition(BIG[:200_000], 64).order[:10].sum())  # the parent's pool is up
        ctx = mp.get_context("fork")
        queue = ctx.Queue()
        procs = [ctx.Process(target=_child, args=(queue,)) for _ in range(2)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(timeout=120)
        alive = [p for p in procs if p.is_alive()]
        for p in alive:
            p.kill()
        assert not alive, "a forked child hung in the Rust pool"
        assert [p.exitcode for p in procs] == [0, 0]
        assert [queue.get(timeout=5) for _ in procs] == [expect, expect]


class _Clouds:
    def __len__(self) -> int:
        return 4

    def __getitem__(self, i: int):
        pts = np.random.default_rng(i).uniform(size=(50_000, 3)).astype(np.float32)
        return lr.partition(lr.voxel_downsample(pts, 0.02), 64).index


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork()")
def test_torch_dataloader_workers():
    torch = pytest.importorskip("torch")
    lr.partition(BIG[:100_000], 64)  # parent pool running before the workers fork
    loader = torch.utils.data.DataLoader(
        _Clouds(), batch_size=None, num_workers=2, multiprocessing_context="fork", timeout=120
    )
    got = [np.asarray(x) for x in loader]
    assert [g.shape for g in got] == [_Clouds()[i].shape for i in range(4)]
