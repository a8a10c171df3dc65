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


def _manual_attention(a, q, kv, mask, scaled_cosine: bool):
    import math

    import torch.nn.functional as F

    w, m, _ = q.shape
    h, d = a.heads, a.head_dim
    qh = a.q(q).view(w, m, h, d).transpose(1, 2)
    k, v = a.kv(kv).view(w, kv.shape[1], 2, h, d).permute(2, 0, 3, 1, 4)
    if scaled_cosine:
        s = a.log_scale.exp().clamp(max=100.0)
        logits = s * (F.normalize(qh, dim=-1) @ F.normalize(k, dim=-1).transpose(-1, -2))
    else:
        logits = qh @ k.transpose(-1, -2) / math.sqrt(d)
    logits = logits.masked_fill(~mask[:, None, None, :], float("-inf"))
    return a.out((logits.softmax(-1) @ v).transpose(1, 2).reshape(w, m, h * d)), logits


def test_attention_logits_dot_is_the_paper_and_cosine_is_scaled_cosine():
    from lahnet_rs.model.attention import Attention

    torch.manual_seed(0)
    q, kv = torch.randn(3, 5, 16), torch.randn(3, 7, 16)
    mask = torch.ones(3, 7, dtype=torch.bool)
    mask[:, 5:] = False
    assert LAHNet().config.attention == "dot"
    dot = Attention(16, 2, 8)
    assert not hasattr(dot, "log_scale")
    torch.testing.assert_close(dot(q, kv, mask), _manual_attention(dot, q, kv, mask, False)[0])
    cos = Attention(16, 2, 8, "cosine")
    assert cos.log_scale.shape == (2, 1, 1)
    ref, logits = _manual_attention(cos, q, kv, mask, True)
    torch.testing.assert_close(cos(q, kv, mask), ref)
    top = logits.detach()[logits.isfinite()].abs().max()
    assert float(top) <= 10.0 + 1e-5  # the scale starts at 10
    with torch.no_grad():
        cos.log_scale.fill_(9.0)  # e^9 is capped at 100
    ref, logits = _manual_attention(cos, q, kv, mask, True)
    torch.testing.assert_close(cos(q, kv, mask), ref)
    assert float(logits.detach()[logits.isfinite()].abs().max()) <= 100.0 + 1e-3
    import pytest

    with pytest.raises(ValueError, match="attention"):
        LAHNet(attention="additive")


def test_cosine_attention_starts_sharper_than_dot():
    """At initialisation the dot-product logits are small and attention is near uniform;
    the scaled cosine starts lower in entropy (the reason for the switch)."""
    torch.manual_seed(0)
    a, b = pair()
    ent = {}
    for logits in ("dot", "cosine"):
        torch.manual_seed(1)
        m = LAHNet(gt_windows=(32, 16), it_window=8, it_partner="cosine", attention=logits).eval()
        probe = Probe(m)
        with probe, torch.no_grad():
            fp, fq = m(m.plan(a), m.plan(b))
        assert torch.isfinite(fp).all() and torch.isfinite(fq).all()
        s = probe.summary()
        ent[logits] = [s["gt0_entropy"], s["gt1_entropy"], s["it_entropy"]]
    assert all(c < d for c, d in zip(ent["cosine"], ent["dot"], strict=True)), ent
