"""Sparse convolution against dense torch conv3d / conv_transpose3d on a small grid, for
both implementations (the Rust CPU kernel and the torch gather-matmul-scatter path)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from lahnet_rs.model import collate_plans, geometry_plan, sparse_conv
from lahnet_rs.model import sparse as sparse_mod
from lahnet_rs.model.sparse import occupancy_conv

D = 8


@pytest.fixture(autouse=True, params=["rust", "torch"])
def backend(request, monkeypatch):
    monkeypatch.setattr(sparse_mod, "BACKEND", request.param)
    return request.param


def occupied(rng: np.random.Generator, p: float = 0.3) -> np.ndarray:
    grid = rng.random((D, D, D)) < p
    coords = np.argwhere(grid).astype(np.int32)
    return coords[rng.permutation(len(coords))]  # not sorted: level 0 keeps input order


def dense(coords: np.ndarray, feats: torch.Tensor, side: int) -> torch.Tensor:
    out = feats.new_zeros(1, feats.shape[1], side, side, side)
    c = torch.from_numpy(coords.astype(np.int64))
    out[0, :, c[:, 0], c[:, 1], c[:, 2]] = feats.T
    return out


def at(grid: torch.Tensor, coords: np.ndarray) -> torch.Tensor:
    c = torch.from_numpy(coords.astype(np.int64))
    return grid[0, :, c[:, 0], c[:, 1], c[:, 2]].T


def sparse_weight(w: torch.Tensor) -> torch.Tensor:
    """Dense (C_out, C_in, k, k, k) conv3d weight as (K, C_in, C_out)."""
    return w.permute(2, 3, 4, 1, 0).reshape(-1, w.shape[1], w.shape[0])


def check_grads(out_s, out_d, inputs_s, inputs_d, rng):
    r = torch.from_numpy(rng.standard_normal(out_s.shape))
    gs = torch.autograd.grad((out_s * r).sum(), inputs_s)
    gd = torch.autograd.grad((out_d * r).sum(), inputs_d)
    return gs, gd


@pytest.mark.parametrize("k", [1, 3, 5, 7])
def test_stride1_matches_conv3d(k: int) -> None:
    rng = np.random.default_rng(k)
    coords = occupied(rng)
    plan = geometry_plan(coords, levels=2, conv1_kernel=k, windows=(), conv1_map=True)
    cin, cout = 3, 4
    x = torch.from_numpy(rng.standard_normal((len(coords), cin))).requires_grad_()
    w = torch.from_numpy(rng.standard_normal((cout, cin, k, k, k))).requires_grad_()
    ws = sparse_weight(w)
    out_s = sparse_conv(x, ws, plan.conv1)
    xd = dense(coords, x, D)
    out_d = at(F.conv3d(xd, w, padding=k // 2), coords)
    torch.testing.assert_close(out_s, out_d, rtol=1e-12, atol=1e-12)
    (gx, gw), (gxd, gwd) = check_grads(out_s, out_d, (x, w), (x, w), rng)
    torch.testing.assert_close(gx, gxd, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gw, gwd, rtol=1e-12, atol=1e-12)


def test_strided_matches_conv3d_stride2() -> None:
    rng = np.random.default_rng(10)
    coords = occupied(rng)
    plan = geometry_plan(coords, levels=2, conv1_kernel=3, windows=())
    coarse = plan.coords[1]
    x = torch.from_numpy(rng.standard_normal((len(coords), 2))).requires_grad_()
    w = torch.from_numpy(rng.standard_normal((5, 2, 3, 3, 3))).requires_grad_()
    out_s = sparse_conv(x, sparse_weight(w), plan.down[0])
    out_d = at(F.conv3d(dense(coords, x, D), w, stride=2, padding=1), coarse)
    torch.testing.assert_close(out_s, out_d, rtol=1e-12, atol=1e-12)
    (gx, gw), (gxd, gwd) = check_grads(out_s, out_d, (x, w), (x, w), rng)
    torch.testing.assert_close(gx, gxd, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gw, gwd, rtol=1e-12, atol=1e-12)


def test_transposed_matches_conv_transpose3d() -> None:
    rng = np.random.default_rng(11)
    coords = occupied(rng)
    plan = geometry_plan(coords, levels=2, conv1_kernel=3, windows=())
    coarse = plan.coords[1]
    x = torch.from_numpy(rng.standard_normal((len(coarse), 3))).requires_grad_()
    wt = torch.from_numpy(rng.standard_normal((3, 2, 3, 3, 3))).requires_grad_()  # (C_in, C_out)
    ws = wt.permute(2, 3, 4, 0, 1).reshape(27, 3, 2)
    out_s = sparse_conv(x, ws, plan.down[0], transpose=True)
    full = F.conv_transpose3d(dense(coarse, x, D // 2), wt, stride=2, padding=1, output_padding=1)
    out_d = at(full, coords)
    torch.testing.assert_close(out_s, out_d, rtol=1e-12, atol=1e-12)
    (gx, gw), (gxd, gwd) = check_grads(out_s, out_d, (x, wt), (x, wt), rng)
    torch.testing.assert_close(gx, gxd, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gw, gwd, rtol=1e-12, atol=1e-12)


def test_gradcheck() -> None:
    rng = np.random.default_rng(12)
    coords = occupied(rng, 0.2)
    plan = geometry_plan(coords, levels=2, conv1_kernel=3, windows=())
    x = torch.from_numpy(rng.standard_normal((len(coords), 2))).requires_grad_()
    w = torch.from_numpy(rng.standard_normal((27, 2, 3))).requires_grad_()
    assert torch.autograd.gradcheck(lambda a, b: sparse_conv(a, b, plan.sub3[0]), (x, w))
    assert torch.autograd.gradcheck(lambda a, b: sparse_conv(a, b, plan.down[0]), (x, w))


def test_batched_maps_equal_per_cloud_maps() -> None:
    rng = np.random.default_rng(13)
    clouds = [occupied(rng), occupied(rng, 0.5)]
    plans = [
        geometry_plan(c, levels=3, conv1_kernel=5, windows=((1, 16),), conv1_map=True)
        for c in clouds
    ]
    batch = collate_plans(plans)
    w = torch.from_numpy(rng.standard_normal((125, 2, 3)))
    w3 = torch.from_numpy(rng.standard_normal((27, 2, 3)))
    x = [torch.from_numpy(rng.standard_normal((len(c), 2))) for c in clouds]
    out = batch.split(sparse_conv(torch.cat(x), w, batch.conv1))
    down = batch.split(sparse_conv(torch.cat(x), w3, batch.down[0]), level=1)
    for b, p in enumerate(plans):
        single = collate_plans([p])
        torch.testing.assert_close(out[b], sparse_conv(x[b], w, single.conv1))
        torch.testing.assert_close(down[b], sparse_conv(x[b], w3, single.down[0]))
    win = batch.windows[(1, 16)]
    assert win.ptr[-1] == win.index.shape[0]
    assert win.index.max().item() == batch.ptr[1][-1] - 1
    assert (win.cloud[win.ptr[1] :] == 1).all()


def test_bad_input() -> None:
    rng = np.random.default_rng(14)
    coords = occupied(rng)
    plan = geometry_plan(coords, levels=2, conv1_kernel=3, windows=())
    with pytest.raises(ValueError, match="rows"):
        sparse_conv(torch.zeros(3, 2), torch.zeros(27, 2, 2), plan.sub3[0])
    with pytest.raises(ValueError, match="unique"):
        geometry_plan(np.zeros((4, 3), np.int32))
    with pytest.raises(ValueError, match="empty"):
        geometry_plan(np.zeros((0, 3), np.int32))
    with pytest.raises(TypeError, match="integers"):
        geometry_plan(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="odd"):
        geometry_plan(coords, conv1_kernel=4)
    with pytest.raises(ValueError, match="level"):
        geometry_plan(coords, levels=2, windows=((2, 16),))


def test_backends_agree_on_a_real_sized_cloud(backend) -> None:
    """float32, every map kind of a 4-level plan, forward and both gradients."""
    rng = np.random.default_rng(15)
    coords = np.unique(rng.integers(0, 40, (6000, 3)).astype(np.int32), axis=0)
    plan = collate_plans(
        [geometry_plan(coords, levels=3, conv1_kernel=7, windows=(), conv1_map=True)]
    )
    cases = [
        (plan.conv1, 1, 16, False),
        (plan.sub3[0], 16, 32, False),
        (plan.down[0], 16, 32, False),
        (plan.down[1], 64, 32, True),
    ]
    for kmap, cin, cout, tr in cases:
        n = kmap.n_out if tr else kmap.n_in
        x = torch.from_numpy(rng.standard_normal((n, cin)).astype(np.float32))
        w = torch.from_numpy(rng.standard_normal((kmap.volume, cin, cout)).astype(np.float32))
        res = {}
        for b in ("torch", "rust"):
            sparse_mod.BACKEND = b
            xx, ww = x.clone().requires_grad_(), w.clone().requires_grad_()
            out = sparse_conv(xx, ww, kmap, transpose=tr)
            out.square().sum().backward()
            res[b] = (out.detach(), xx.grad, ww.grad)
        # float32 sums of thousands of terms: an element's rounding error scales with the
        # tensor's magnitude (weight gradients reach 1e4 here), not with the element's own.
        for a, b in zip(res["torch"], res["rust"], strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5 * float(a.abs().max()))


def test_rust_backend_refuses_what_it_cannot_run(backend) -> None:
    if backend != "rust":
        pytest.skip("the forced Rust backend only")
    coords = occupied(np.random.default_rng(16))
    plan = geometry_plan(coords, levels=2, conv1_kernel=3, windows=())
    x = torch.zeros(len(coords), 2, dtype=torch.float16)
    with pytest.raises(ValueError, match="float32/float64"):
        sparse_conv(x, torch.zeros(27, 2, 2, dtype=torch.float16), plan.sub3[0])


@pytest.mark.parametrize("k", [1, 3, 5, 7])
def test_occupancy_conv_equals_the_conv_of_ones(k: int) -> None:
    """The network's first layer: the mask path equals the pair-map conv of a constant
    input, forward and weight gradient, batched over two clouds (float64)."""
    rng = np.random.default_rng(20 + k)
    clouds = [occupied(rng), occupied(rng, 0.5)]
    plans = [geometry_plan(c, levels=2, conv1_kernel=k, windows=(), conv1_map=True) for c in clouds]
    batch = collate_plans(plans)
    w = torch.from_numpy(rng.standard_normal((k**3, 2, 5))).requires_grad_()
    ones = torch.ones(batch.conv1.n_in, 2, dtype=torch.float64)
    want = sparse_conv(ones, w, batch.conv1)
    got = occupancy_conv(w, batch.occupancy)
    torch.testing.assert_close(got, want, rtol=1e-12, atol=1e-12)
    r = torch.from_numpy(rng.standard_normal(want.shape))
    (gw_want,) = torch.autograd.grad((want * r).sum(), w)
    (gw_got,) = torch.autograd.grad((got * r).sum(), w)
    torch.testing.assert_close(gw_got, gw_want, rtol=1e-12, atol=1e-12)
    # the plan's mask equals the map's occupancy, bit for bit
    dense = batch.occupancy.dense(torch.float64)
    occ = torch.zeros(batch.conv1.n_out, k**3, dtype=torch.float64)
    kk = torch.repeat_interleave(torch.arange(k**3), torch.tensor(np.diff(batch.conv1.ptr)))
    occ[batch.conv1.output, kk] = 1
    assert torch.equal(dense, occ)
