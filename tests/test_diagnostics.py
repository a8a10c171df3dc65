"""Trainer diagnostics (issue: transformers must earn their place): feature collapse
measures, window sizes, transformer updates, attention entropy and partner statistics."""

from __future__ import annotations

import math

import numpy as np
import torch

import lahnet_rs as lr
from lahnet_rs.model import LAHNet
from lahnet_rs.model.diagnostics import (
    Probe,
    diagnostic_columns,
    feature_stats,
    window_stats,
)

VOXEL = 0.06


def pair():
    room = lr.data.synthetic_room(40_000, seed=5)
    a, b = room[room[:, 0] < 3.2], room[room[:, 0] > 1.5]
    return lr.voxelize(a, VOXEL)[0], lr.voxelize(b, VOXEL)[0]


def test_feature_stats_tell_collapse_from_spread():
    rng = np.random.default_rng(0)
    spread = rng.standard_normal((3000, 32))
    spread /= np.linalg.norm(spread, axis=1, keepdims=True)
    s = feature_stats(spread)
    assert s["erank"] > 25 and abs(s["cos"]) < 0.05
    hub = np.tile(spread[:1], (3000, 1)) + 1e-3 * spread
    h = feature_stats(hub)
    assert h["cos"] > 0.99 and h["erank"] < s["erank"]
    one = feature_stats(np.ones((100, 32)))
    assert math.isclose(one["erank"], 1.0) and math.isclose(one["cos"], 1.0)


def test_probe_records_every_block_and_partners():
    torch.manual_seed(0)
    m = LAHNet(gt_windows=(32, 16), it_window=8, zero_init_residual=False).eval()
    a, b = pair()
    pa, pb = m.plan(a), m.plan(b)
    probe = Probe(m)
    probe.set_truth(np.eye(4), VOXEL)
    with torch.no_grad(), probe:
        m(pa, pb)
    s = probe.summary()
    for name in ("gt0", "gt1", "it"):
        assert s[f"{name}_update"] > 0, name
        assert 0 < s[f"{name}_entropy"] <= 1 + 1e-6, name
    assert 0 < s["it_top_share"] <= 1 and 0 < s["it_distinct"] <= 1
    assert 0 <= s["it_acc"] <= 1
    # hooks are gone after the block: a later forward records nothing
    n = len(probe.values["gt0_update"])
    with torch.no_grad():
        m(pa, pb)
    assert len(probe.values["gt0_update"]) == n
    assert all(blk.attn.record is None for blk in m.gt)
    w = window_stats(pa, VOXEL)
    assert set(w) == {f"win{lv}_{k}_{x}" for lv, k in m.config.window_specs for x in ("n", "diam")}
    assert all(v > 0 for v in w.values())
    cols = diagnostic_columns(m)
    assert "val_it_acc" in cols and "val_gt1_entropy" in cols


def test_zero_initialised_blocks_update_nothing():
    torch.manual_seed(0)
    m = LAHNet(gt_windows=(32, 16), it_window=8).eval()
    a, b = pair()
    with torch.no_grad(), Probe(m) as probe:
        m(m.plan(a), m.plan(b))
    s = probe.summary()
    assert s["gt0_update"] == 0 and s["it_update"] == 0


def test_partner_rules_switch_and_default_is_the_paper():
    from lahnet_rs.model.attention import partner_scores

    g = torch.rand(6, 8)
    h = torch.rand(5, 8)
    torch.testing.assert_close(partner_scores(g, h, "argmax"), g @ h.T)
    assert LAHNet().config.it_partner == "argmax"
    # a hub: one large-norm window wins every argmax row, not every cosine row
    h[0] = 50 * torch.ones(8)
    assert (partner_scores(g, h, "argmax").argmax(1) == 0).all()
    ds = partner_scores(g, h, "dual_softmax")
    assert ds.shape == (6, 5) and bool((ds >= 0).all())
    torch.manual_seed(0)
    a, b = pair()
    for rule in ("cosine", "dual_softmax"):
        m = LAHNet(gt_windows=(32, 16), it_window=8, it_partner=rule).eval()
        assert m.it.partner == rule
        with torch.no_grad():
            fp, fq = m(m.plan(a), m.plan(b))
        assert torch.isfinite(fp).all() and torch.isfinite(fq).all()
    import pytest

    with pytest.raises(ValueError, match="it_partner"):
        LAHNet(it_partner="nearest")
