"""The LAHNet network: gradients, invariances, determinism, ablations, persistence."""

from __future__ import annotations

import json
import math
import resource
from pathlib import Path

import numpy as np
import pytest
import torch

import lahnet_rs as lr
from lahnet_rs.model import (
    GroupTransformer,
    InteractionTransformer,
    LAHNet,
    collate_plans,
    extract_features,
    load_model,
)
from lahnet_rs.model.attention import cross_windows, gather_windows

VOXEL = 0.06  # coarse voxels keep the tests fast (~1-2k voxels per cloud)
# Random transformer branches, so that the transformers' effect is visible at initialisation.
SMALL = dict(gt_windows=(32, 16), it_window=8, zero_init_residual=False)


@pytest.fixture(scope="module")
def pair() -> tuple[np.ndarray, np.ndarray]:
    room = lr.data.synthetic_room(40_000, seed=5)
    rng = np.random.default_rng(0)
    c, s = math.cos(0.4), math.sin(0.4)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float32)
    a = room[room[:, 0] < 3.2]
    b = room[room[:, 0] > 1.5] @ rot.T + np.float32([0.3, -0.2, 0.1])
    return a[rng.permutation(len(a))], b


def voxels(points: np.ndarray, voxel: float = VOXEL) -> np.ndarray:
    return lr.voxelize(points, voxel)[0]


def model(init: int = 0, **cfg) -> LAHNet:
    torch.manual_seed(init)
    return LAHNet(**{**SMALL, **cfg})


def features(m: LAHNet, a: np.ndarray, b: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    with torch.no_grad():
        return m(m.plan(a), m.plan(b))


def test_every_parameter_gets_a_gradient(pair) -> None:
    m = model().train()
    a, b = (voxels(p) for p in pair)
    fp, fq = m(m.plan(a), m.plan(b))
    g = torch.Generator().manual_seed(1)
    loss = (fp * torch.randn(fp.shape, generator=g)).sum() + (
        fq * torch.randn(fq.shape, generator=g)
    ).sum()
    loss.backward()
    for name, p in m.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name


def test_zero_initialised_transformers_start_as_the_fcgf_backbone(pair) -> None:
    """The default initialisation: LAHNet's first forward is FCGF's exactly, and gradients
    reach the zeroed output layers, so attention is phased in by training."""
    a, b = (voxels(p) for p in pair)
    lahnet = model(3, zero_init_residual=True).train()
    fcgf = model(3, group_transformer=False, interaction_transformer=False).train()
    fp, fq = lahnet(lahnet.plan(a), lahnet.plan(b))
    gp, gq = fcgf(fcgf.plan(a), fcgf.plan(b))
    torch.testing.assert_close(fp, gp, rtol=0, atol=1e-6)
    torch.testing.assert_close(fq, gq, rtol=0, atol=1e-6)
    (fp[:, 0].sum() - fq[:, 1].sum()).backward()
    for block in [*lahnet.gt, lahnet.it]:
        assert block.attn.out.weight.grad.abs().sum() > 0
        assert block.ffn[-1].weight.grad.abs().sum() > 0


def test_output_rows_are_unit_norm_and_aligned(pair) -> None:
    m = model().eval()
    a, b = (voxels(p) for p in pair)
    fp, fq = features(m, a, b)
    assert fp.shape == (len(a), 32) and fq.shape == (len(b), 32)
    torch.testing.assert_close(fp.norm(dim=1), torch.ones(len(a)))
    torch.testing.assert_close(fq.norm(dim=1), torch.ones(len(b)))


def test_permuting_input_voxels_permutes_features(pair) -> None:
    m = model().eval()
    a, b = (voxels(p) for p in pair)
    perm = np.random.default_rng(3).permutation(len(a))
    fp, fq = features(m, a, b)
    fp2, fq2 = features(m, a[perm], b)
    torch.testing.assert_close(fp2, fp[perm], atol=2e-5, rtol=0)
    torch.testing.assert_close(fq2, fq, atol=2e-5, rtol=0)


def test_same_seed_same_output(pair) -> None:
    a, b = (voxels(p) for p in pair)
    f1 = features(model(7).eval(), a, b)
    f2 = features(model(7).eval(), a, b)
    assert torch.equal(f1[0], f2[0]) and torch.equal(f1[1], f2[1])
    # The config seed picks the cross windows: another seed, other windows, other output.
    m3 = model(7, seed=1).eval()
    assert not torch.allclose(features(m3, a, b)[0], f1[0])


def test_swapping_source_and_target_swaps_features(pair) -> None:
    m = model().eval()
    a, b = (voxels(p) for p in pair)
    fp, fq = features(m, a, b)
    gq, gp = features(m, b, a)
    torch.testing.assert_close(gp, fp, atol=2e-5, rtol=0)
    torch.testing.assert_close(gq, fq, atol=2e-5, rtol=0)


@pytest.mark.parametrize(
    "cfg",
    [
        dict(group_transformer=False, interaction_transformer=False),  # FCGF
        dict(group_transformer=True, interaction_transformer=False),
        dict(group_transformer=False, interaction_transformer=True),
        dict(cwn=0),
        dict(positional_encoding=False),
        dict(scheme="paper"),
    ],
)
def test_ablation_configurations_run(pair, cfg) -> None:
    m = model(**cfg).train()
    a, b = (voxels(p) for p in pair)
    fp, fq = m(m.plan(a), m.plan(b))
    (fp.sum() + fq.sum()).backward()
    assert fp.shape == (len(a), 32) and torch.isfinite(fp).all()
    assert (len(m.gt) > 0) == m.config.group_transformer
    assert (m.it is not None) == m.config.interaction_transformer


def test_fcgf_configuration_has_no_transformer_weights() -> None:
    fcgf = LAHNet(group_transformer=False, interaction_transformer=False)
    assert not any(k.startswith(("gt.", "it.")) for k in fcgf.state_dict())
    assert fcgf.config.window_specs == []


def test_batch_of_pairs_equals_pairs_one_by_one(pair) -> None:
    m = model(bn_momentum=0.05).eval()
    a, b = (voxels(p) for p in pair)
    c = voxels(pair[0][:20000], 0.08)
    d = voxels(pair[1][:20000], 0.08)
    fp, fq = m([m.plan(a), m.plan(c)], [m.plan(b), m.plan(d)])
    with torch.no_grad():
        one = m(m.plan(c), m.plan(d))
    torch.testing.assert_close(fp[1].detach(), one[0], atol=2e-5, rtol=0)
    torch.testing.assert_close(fq[1].detach(), one[1], atol=2e-5, rtol=0)


def test_save_load_roundtrip(tmp_path: Path, pair) -> None:
    m = model(3, cwn=1).eval()
    a, b = (voxels(p) for p in pair)
    path = m.save(tmp_path / "m")
    assert path.suffix == ".safetensors" and (tmp_path / "m.json").is_file()
    loaded = load_model(tmp_path / "m.safetensors")
    assert loaded.config == m.config and not loaded.training
    f1, f2 = features(m, a, b), features(loaded, a, b)
    assert torch.equal(f1[0], f2[0]) and torch.equal(f1[1], f2[1])


def test_load_rejects_bad_files(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not found"):
        load_model(tmp_path / "nothing")
    LAHNet(**SMALL).save(tmp_path / "m")
    (tmp_path / "m.safetensors").write_bytes(b"\x00garbage" * 10)
    with pytest.raises(ValueError, match="cannot read weights"):
        load_model(tmp_path / "m")
    LAHNet(**SMALL).save(tmp_path / "m")
    meta = json.loads((tmp_path / "m.json").read_text())
    meta["config"]["group_transformer"] = False  # weights now have unexpected keys
    (tmp_path / "m.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="does not match"):
        load_model(tmp_path / "m")
    (tmp_path / "m.json").write_text("{not json")
    with pytest.raises(ValueError, match="JSON"):
        load_model(tmp_path / "m")


def test_bad_config_and_calls(pair) -> None:
    with pytest.raises(ValueError, match="unknown"):
        LAHNet(nonsense=1)
    with pytest.raises(ValueError, match="length"):
        LAHNet(gt_levels=(1,))
    m = model()
    a = m.plan(voxels(pair[0]))
    with pytest.raises(ValueError, match="as many"):
        m([a, a], [a])
    with pytest.raises(ValueError, match="pairs"):
        m.forward_batch(collate_plans([a]))


def reference_group_attention(gt: GroupTransformer, x, plan, others) -> torch.Tensor:
    """The Group Transformer written window by window with explicit softmax."""
    windows = plan.windows[gt.key]
    out = x.clone()
    t_all = gt.norm1(gather_windows(x, windows))
    if gt.pe is not None:
        t_all = t_all + gt.pe(gt.positions(plan, windows))
    h, d = gt.attn.heads, gt.attn.head_dim
    for w in range(windows.index.shape[0]):
        valid = windows.index[w] >= 0
        ids = windows.index[w][valid]
        t = t_all[w][valid]
        keys = [t] + [t_all[o][windows.index[o] >= 0] for o in others[w].tolist() if o >= 0]
        kv = torch.cat(keys)
        q = gt.attn.q(t).view(-1, h, d)
        k, v = gt.attn.kv(kv).view(-1, 2, h, d).unbind(1)
        att = torch.softmax(torch.einsum("mhd,lhd->hml", q, k) / math.sqrt(d), dim=-1)
        o = torch.einsum("hml,lhd->mhd", att, v).reshape(len(ids), h * d)
        o = x[ids] + gt.attn.out(o)
        out[ids] = o + gt.ffn(gt.norm2(o))
    return out


def test_group_transformer_matches_window_by_window_reference(pair) -> None:
    torch.manual_seed(0)
    a = voxels(pair[0])
    gt = GroupTransformer(16, 2, 8, level=1, window=24, cwn=2)
    plan = collate_plans([lr.model.geometry_plan(a, windows=((1, 24),))])
    x = torch.randn(plan.ptr[1][-1], 16)
    got = gt(x, plan, 5)
    others = cross_windows(plan.windows[(1, 24)], 2, 5)
    assert (others >= 0).all() and (others != torch.arange(len(others))[:, None]).all()
    assert (others[:, 0] != others[:, 1]).all()
    with torch.no_grad():
        torch.testing.assert_close(
            got, reference_group_attention(gt, x, plan, others), atol=1e-5, rtol=1e-5
        )


def test_interaction_transformer_partners(pair) -> None:
    torch.manual_seed(0)
    pa, pb = (lr.model.geometry_plan(voxels(p), windows=((3, 8),)) for p in pair)
    plan = collate_plans([pa, pb])
    it = InteractionTransformer(16, 2, 8, level=3, window=8)
    x = torch.randn(plan.ptr[3][-1], 16)
    win = plan.windows[(3, 8)]
    g = gather_windows(x, win).masked_fill(~win.mask[..., None], -torch.inf).amax(1)
    partner = it.partners(g, win, [(0, 1)])
    p = win.ptr
    for i in range(p[0], p[1]):
        scores = [float(g[i] @ g[j]) for j in range(p[1], p[2])]
        assert partner[i] == p[1] + int(np.argmax(scores))
    for j in range(p[1], p[2]):
        scores = [float(g[i] @ g[j]) for i in range(p[0], p[1])]
        assert partner[j] == p[0] + int(np.argmax(scores))
    # Clouds of different sizes: every window of both clouds was updated.
    assert p[1] - p[0] != p[2] - p[1]
    with torch.no_grad():
        out = it(x, plan, [(0, 1)])
    assert (out - x).abs().sum(dim=1).gt(0).all()


def test_real_pair_forward_fits_in_memory(real_dir: Path) -> None:
    a = lr.read_points(real_dir / "cloud_bin_0.ply")
    b = lr.read_points(real_dir / "cloud_bin_1.ply")
    m = LAHNet().eval()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    sv, sf, tv, tf = extract_features(m, a, b, voxel_size=0.025)
    grown_gib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 2**20
    assert sf.shape == (len(sv), 32) and tf.shape == (len(tv), 32)
    assert 10_000 < len(sv) < 40_000
    np.testing.assert_allclose(np.linalg.norm(sf, axis=1), 1, atol=1e-5)
    assert grown_gib < 8, f"peak memory grew by {grown_gib:.1f} GiB"


class _Plans(torch.utils.data.Dataset):
    def __init__(self, clouds: list[np.ndarray]) -> None:
        self.clouds = clouds

    def __len__(self) -> int:
        return len(self.clouds)

    def __getitem__(self, i: int):
        return lr.geometry_plan(voxels(self.clouds[i]), windows=((1, 32), (3, 16), (3, 8)))


def test_plans_build_in_dataloader_workers(pair) -> None:
    clouds = [pair[0], pair[1], pair[0][::2], pair[1][::2]]
    loader = torch.utils.data.DataLoader(
        _Plans(clouds),
        batch_size=2,
        num_workers=2,
        collate_fn=list,
        multiprocessing_context="fork",
        timeout=120,
    )
    m = model().eval()
    for (a, b), i in zip(loader, (0, 2), strict=True):
        with torch.no_grad():
            fp, _ = m(a, b)
            ref, _ = m(m.plan(voxels(clouds[i])), m.plan(voxels(clouds[i + 1])))
        torch.testing.assert_close(fp, ref)


def test_folded_batch_norm_gives_the_same_features(pair) -> None:
    """Inference folds every batch norm into its convolution: same features to 1e-5, the
    copy rebuilt when the weights change, the original model untouched."""
    from lahnet_rs.model.fold import fold_batch_norm, inference_model

    m = model()
    a, b = (voxels(p) for p in pair)
    with torch.no_grad():  # some non-trivial running statistics
        m.train()
        m(m.plan(a), m.plan(b))
    m.eval()
    want = features(m, a, b)
    folded = fold_batch_norm(m)
    assert not any(isinstance(x, torch.nn.BatchNorm1d) for x in folded.backbone.modules())
    got = features(folded, a, b)
    for w, g in zip(want, got, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-5)
    cached = inference_model(m)
    assert inference_model(m) is cached
    with torch.no_grad():
        m.backbone.final.bias.add_(0.5)
    assert inference_model(m) is not cached
    assert any(isinstance(x, torch.nn.BatchNorm1d) for x in m.backbone.modules())
    assert "_folded" not in m.state_dict() and all("_folded" not in k for k in m.state_dict())


def test_convolution_only_inference_runs_torch_on_one_thread(pair, monkeypatch) -> None:
    """On the CPU's Rust kernels a convolution-only model infers with one torch thread (the
    thread count restored after, also on an error) and the same features as with torch's
    own count; models with transformers keep torch's setting."""
    import lahnet_rs.model.sparse as sparse
    from lahnet_rs.model.fold import inference_threads

    monkeypatch.setattr(sparse, "BACKEND", "auto")
    previous = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        fcgf = model(group_transformer=False, interaction_transformer=False).eval()
        seen = []
        with inference_threads(fcgf):
            seen.append(torch.get_num_threads())
        with inference_threads(model().eval()):  # GT + IT
            seen.append(torch.get_num_threads())
        with pytest.raises(RuntimeError), inference_threads(fcgf):
            raise RuntimeError("inside")
        assert seen == [1, 2] and torch.get_num_threads() == 2
        a, b = pair
        got = lr.extract_features(fcgf, a, b, voxel_size=0.08)
        monkeypatch.setattr(sparse, "BACKEND", "torch")  # now left on two threads
        assert torch.get_num_threads() == 2
        want = lr.extract_features(fcgf, a, b, voxel_size=0.08)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, atol=1e-5)
    finally:
        torch.set_num_threads(previous)
