"""NTTG labels, temporal value-risk (Eq. 5), trigger-label mining, ground truth and agreement."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.data import (
    HUMAN,
    MiningConfig,
    MiningRule,
    add_trigger_targets,
    label_agreement,
    label_statistics,
    mine_trigger_labels,
    minmax_normalize,
    nttg_labels,
    stagnation_ground_truth,
    temporal_value_risk,
    value_history,
)


def tvr_loop(v: np.ndarray, K: int, eps: float, gamma_r: float) -> np.ndarray:
    """Eq. (5) written as a direct loop on one (already normalized) curve; V_{<0} := V_0."""
    T = len(v)

    def V(i: int) -> float:
        return float(v[max(i, 0)])

    out = np.zeros(T)
    for t in range(T):
        s = 0.0
        for i in range(K):
            dV = V(t - i) - V(t - i - 1)
            s += gamma_r**i * (eps - dV)
        out[t] = (1 - V(t)) * s
    return out


def minmax_loop(v: np.ndarray, min_range: float) -> np.ndarray:
    lo, hi = min(v), max(v)
    return np.array([(x - lo) / max(hi - lo, min_range) for x in v])


# ----------------------------------------------------------------------------- NTTG


def test_nttg_labels():
    assert torch.allclose(nttg_labels(5, True), torch.tensor([0.0, 0.25, 0.5, 0.75, 1.0]))
    assert torch.equal(nttg_labels(4, False), torch.zeros(4))
    assert torch.equal(nttg_labels(1, True), torch.ones(1))
    v = nttg_labels(100, True)
    assert v[0] == 0 and v[-1] == 1 and (v.diff() > 0).all()
    assert nttg_labels(3, True, dtype=torch.float64).dtype == torch.float64
    with pytest.raises(ValueError):
        nttg_labels(0, True)


# ----------------------------------------------------------------------------- normalization


def test_minmax_normalize():
    v = np.array([0.2, 0.7, 0.45])
    assert np.allclose(minmax_normalize(v), [0.0, 1.0, 0.5])
    # flat episode: zeros, no NaN
    assert np.array_equal(minmax_normalize(np.full(6, 0.3)), np.zeros(6))
    assert torch.equal(minmax_normalize(torch.full((6,), 0.3)), torch.zeros(6))
    # nearly flat: divided by min_range, not blown up to [0, 1]
    small = np.array([0.10, 0.12, 0.11])
    assert np.allclose(minmax_normalize(small, min_range=0.1), [0.0, 0.2, 0.1])
    assert np.allclose(minmax_normalize(small, min_range=1e-6), [0.0, 1.0, 0.5])
    # batched rows are normalized independently; torch == numpy == loop
    rng = np.random.default_rng(0)
    b = rng.uniform(size=(4, 30)) * rng.uniform(0.01, 1, size=(4, 1))
    expect = np.stack([minmax_loop(r, 0.1) for r in b])
    assert np.allclose(minmax_normalize(b), expect)
    assert np.allclose(minmax_normalize(torch.tensor(b)).numpy(), expect)
    with pytest.raises(ValueError):
        minmax_normalize(v, min_range=0.0)
    with pytest.raises(ValueError, match="LAST dimension"):
        minmax_normalize(v[:, None])


# ----------------------------------------------------------------------------- TVR (Eq. 5)


@pytest.mark.parametrize("K,eps,gamma_r", [(8, 0.005, 0.9), (3, 0.05, 0.5), (1, 0.0, 0.9), (12, 0.01, 0.99)])
def test_tvr_matches_direct_loop(K, eps, gamma_r):
    rng = np.random.default_rng(K)
    curves = np.cumsum(rng.normal(0.01, 0.05, size=(5, 40)), axis=-1)  # random walks
    norm = np.stack([minmax_loop(c, 0.1) for c in curves])
    expect = np.stack([tvr_loop(c, K, eps, gamma_r) for c in norm])
    got_np = temporal_value_risk(curves, K, eps, gamma_r)
    got_t = temporal_value_risk(torch.tensor(curves), K, eps, gamma_r)
    assert isinstance(got_np, np.ndarray) and isinstance(got_t, torch.Tensor)
    assert got_np.shape == got_t.shape == curves.shape
    assert np.allclose(got_np, expect, atol=1e-12)
    assert np.allclose(got_t.numpy(), expect, atol=1e-12)
    # float32 torch agrees too; a single episode gives the same row as the batch
    got_f32 = temporal_value_risk(torch.tensor(curves, dtype=torch.float32), K, eps, gamma_r)
    assert np.allclose(got_f32.numpy(), expect, atol=1e-5)
    assert np.allclose(temporal_value_risk(curves[2], K, eps, gamma_r), expect[2])
    # normalize=False: Eq. 5 on the raw values
    raw = np.clip(curves[0] / 5, 0, 1)
    assert np.allclose(temporal_value_risk(raw, K, eps, gamma_r, normalize=False),
                       tvr_loop(raw, K, eps, gamma_r))


def test_tvr_semantics():
    K, eps, g = 8, 0.005, 0.9
    geo = (1 - g**K) / (1 - g)
    # start of an episode: padded with V_0, every term is the bare shortfall eps
    flat = np.zeros(20)
    assert np.allclose(temporal_value_risk(flat), eps * geo)
    # steady fast rise -> negative risk; stall -> positive; at V = 1 -> 0
    rise = np.linspace(0, 1, 50)
    r = temporal_value_risk(rise)
    assert (r[K:-1] < 0).all() and r[-1] == 0
    stall = np.concatenate([np.linspace(0, 0.5, 20), np.full(20, 0.5), np.linspace(0.5, 1, 20)])
    r = temporal_value_risk(stall)
    assert np.allclose(r[20 + K:40], 0.5 * eps * geo)  # (1 - V) eps sum gamma^i
    assert r[30] > 0 > r[10]
    # sustained decline gives a larger risk than a stall at the same level
    decline = np.concatenate([np.linspace(0, 0.6, 20), np.linspace(0.6, 0.4, 20), np.linspace(0.4, 1, 20)])
    assert temporal_value_risk(decline)[35] > temporal_value_risk(stall)[35]
    with pytest.raises(ValueError, match="LAST dimension"):
        temporal_value_risk(torch.zeros(10, 1))


def test_value_history():
    rng = np.random.default_rng(1)
    v = rng.uniform(size=(3, 15))
    K = 4
    h = value_history(v, K)
    assert h.shape == (3, 15, K + 1)
    for b in range(3):
        for t in range(15):
            assert np.array_equal(h[b, t], [v[b, max(t - K + j, 0)] for j in range(K + 1)])
    ht = value_history(torch.tensor(v), K)
    assert isinstance(ht, torch.Tensor) and np.array_equal(ht.numpy(), h)
    assert np.array_equal(h[..., -1], v)
    assert value_history(torch.arange(3.0), 0).shape == (3, 1)


# ----------------------------------------------------------------------------- mining rules


def _rules(v, cfg=None) -> np.ndarray:
    labels, rules = mine_trigger_labels(np.asarray(v, dtype=float), cfg)
    assert np.array_equal(labels, rules != 0)
    return rules


@pytest.mark.parametrize("T", [10, 30, 100, 200])
def test_rising_success_curve_never_fires(T):
    assert not _rules(np.linspace(0, 1, T)).any()
    # a monotone but uneven rise (phases at 0.5x-1.5x the mean speed), or one with value
    # noise, does not fire while its slowest phase stays above plateau_amplitude / window
    # per step (T <= 100 here; at T = 200 a half-speed phase, 0.0025 per step, is below the
    # expected rate eps = 0.005 and may be labelled a plateau, by design)
    if T <= 100:
        t = np.linspace(0, 1, T)
        assert not _rules(t + 0.5 / (6 * np.pi) * np.sin(6 * np.pi * t)).any()
        rng = np.random.default_rng(T)
        for _ in range(10):
            assert not _rules(t + rng.normal(0, 0.01, T)).any()


def test_sustained_decline_fires():
    v = np.concatenate([np.linspace(0, 0.8, 30), np.linspace(0.8, 0.3, 25)])  # -0.02 per step
    r = _rules(v)
    dec = (r & MiningRule.DECLINE) != 0
    assert dec[40:].all()  # fires throughout the decline once the window is inside it
    assert not dec[:30].any()  # not before it starts
    # a gentle drift below decline_slope does not fire the decline rule
    slow = np.concatenate([np.linspace(0, 1, 30), np.linspace(1, 0.85, 30)])  # -0.005 per step
    assert not (_rules(slow) & MiningRule.DECLINE).any()


def test_long_low_plateau_fires():
    v = np.concatenate([np.linspace(0, 0.3, 15), np.full(30, 0.3), np.linspace(0.3, 1, 25)])
    r = _rules(v)
    plat = (r & MiningRule.PLATEAU) != 0
    cfg = MiningConfig()
    onset = 15 + int(np.ceil(cfg.plateau_frac * cfg.window))  # ~6 flat steps in the window
    assert plat[onset + 2:45].all()
    assert not plat[:15].any() and not plat[50:].any()
    # robust to i.i.d. value noise of std 0.005 (the stall is still found at most steps)
    rng = np.random.default_rng(0)
    noisy = ((_rules(v + rng.normal(0, 0.005, v.shape)) & MiningRule.PLATEAU) != 0)[onset + 2:45]
    assert noisy.mean() > 0.7
    # a failed episode that never moves (flat value): the whole episode after the window
    fail = np.full(40, 0.05)
    assert ((_rules(fail) & MiningRule.PLATEAU) != 0)[cfg.window:].all()
    assert not _rules(fail)[:cfg.window].any()  # incomplete window: never labelled


def test_plateau_near_completion_does_not_fire():
    v = np.concatenate([np.linspace(0, 0.95, 40), np.full(20, 0.95), [1.0]])
    assert not _rules(v).any()
    # ... unless the guard is lifted
    assert _rules(v, MiningConfig(plateau_max_value=1.01)).any()


def test_recovered_dip_does_not_fire():
    v = np.linspace(0, 1, 60)
    v[30:33] -= 0.35  # drops by 0.35 for three steps, then back on track
    assert not _rules(v).any()
    # a slower recovery that still regains 80 % within the horizon does not fire either
    w = np.linspace(0, 1, 60)
    w[30:38] = w[29] - 0.3 + np.linspace(0, 0.3, 8)
    assert not (_rules(w) & MiningRule.DROP).any()


def test_unrecovered_drop_marks_trough():
    v = np.concatenate([np.linspace(0, 0.7, 30), [0.45, 0.2], np.full(5, 0.22), np.linspace(0.22, 0.4, 10)])
    r = _rules(v)
    drop = np.flatnonzero((r & MiningRule.DROP) != 0)
    assert drop.tolist() == [31]  # the trough, only
    # the same drop recovering to the pre-drop level within the horizon: nothing
    ok = np.concatenate([np.linspace(0, 0.7, 30), [0.45, 0.2], np.linspace(0.3, 0.7, 5), np.linspace(0.7, 1, 10)])
    assert not (_rules(ok) & MiningRule.DROP).any()
    # a drop at the very end of a failed episode (no time left to recover) fires
    end = np.concatenate([np.linspace(0, 0.7, 30), [0.1]])
    assert (_rules(end)[-1] & MiningRule.DROP) != 0


RUNNING = MiningConfig(scope="running")


def test_running_scope_is_causal_and_matches_the_rules():
    stalled = np.concatenate([np.linspace(0, 0.3, 15), np.full(30, 0.3), np.linspace(0.3, 1, 25)])
    # causal: the label of step t depends only on V_0..V_t (decline and plateau rules; no drop here)
    full = _rules(stalled, RUNNING)
    assert all(_rules(stalled[:t + 1], RUNNING)[t] == full[t] for t in range(len(stalled)))
    # a steady rise never fires, a stall at a new running maximum does (the raw level bounds it)
    assert not _rules(np.linspace(0, 1, 60), RUNNING).any()
    plat = (full & MiningRule.PLATEAU) != 0
    assert plat[25:45].all() and not plat[:15].any() and not plat[50:].any()
    # ... unless the raw value is near completion
    assert not _rules(np.concatenate([np.linspace(0, 0.95, 40), np.full(20, 0.95)]), RUNNING).any()
    # a decline fires as with whole-episode normalization
    decline = np.concatenate([np.linspace(0, 0.8, 30), np.linspace(0.8, 0.3, 25)])
    assert ((_rules(decline, RUNNING) & MiningRule.DECLINE) != 0)[40:].all()
    with pytest.raises(ValueError, match="scope"):
        MiningConfig(scope="future")


def test_mining_input_kinds_and_config():
    v = np.concatenate([np.linspace(0, 0.3, 15), np.full(30, 0.3), np.linspace(0.3, 1, 25)])
    labels, rules = mine_trigger_labels(torch.tensor(v, dtype=torch.float32)[:, None])
    assert labels.dtype == torch.bool and rules.dtype == torch.int64 and labels.shape == (70,)
    assert np.array_equal(rules.numpy(), _rules(v))
    # normalization: the rules see the same curve at any scale/offset
    assert np.array_equal(_rules(0.2 + 0.5 * v), _rules(v))
    empty = mine_trigger_labels(np.zeros(0))
    assert empty[0].shape == (0,)
    with pytest.raises(ValueError):
        MiningConfig(window=1)
    with pytest.raises(ValueError):
        MiningConfig(plateau_frac=1.5)


def test_label_statistics():
    eps = [np.array([0, 1, 1, 0]), np.array([0, 2, 6, 0, 0, 0])]
    s = label_statistics(eps)
    assert s["episodes"] == 2 and s["steps"] == 10
    assert s["positive_rate"] == pytest.approx(0.4)
    assert s["decline_rate"] == pytest.approx(0.2)
    assert s["plateau_rate"] == pytest.approx(0.2)
    assert s["drop_rate"] == pytest.approx(0.1)
    assert s["episode_positive_rate"] == 1.0
    per = label_statistics([mine_trigger_labels(np.linspace(0, 1, 30)), eps[0], eps[1]],
                           tasks=["A", "A", "B"])
    assert set(per) == {"A", "B", "all"}
    assert per["A"]["episodes"] == 2 and per["A"]["episode_positive_rate"] == 0.5
    assert per["all"]["steps"] == 40
    assert label_statistics([])["positive_rate"] == 0.0


# ----------------------------------------------------------------------------- ground truth


def test_stagnation_ground_truth():
    p = np.concatenate([np.linspace(0, 0.4, 10), np.full(10, 0.4), np.linspace(0.45, 1.0, 5)])
    truth = stagnation_ground_truth(p, window=4, min_rise=0.02)
    # the rise over 4 steps drops below 0.02 once the window lies in the stall (t >= 13)
    assert np.flatnonzero(truth).tolist() == list(range(13, 20))
    # human takeover steps count; done steps are excluded
    inter = np.zeros((25, 1), dtype=np.int64)
    inter[21:23] = HUMAN
    inter[5] = 1  # agentic recovery is not a human takeover
    done = np.zeros(25, dtype=bool)
    done[19] = True
    truth = stagnation_ground_truth(p, inter, window=4, done=done)
    assert np.flatnonzero(truth).tolist() == [*range(13, 19), 21, 22]
    # torch in -> torch out; default window 8
    tt = stagnation_ground_truth(torch.tensor(p)[:, None])
    assert tt.dtype == torch.bool and np.flatnonzero(tt.numpy()).tolist() == list(range(17, 20))


def test_label_agreement_hand_case():
    mined = np.array([0, 1, 1, 1, 0, 0, 0, 1, 0, 0], dtype=bool)
    truth = np.array([0, 0, 1, 1, 1, 1, 0, 0, 0, 0], dtype=bool)
    p, r, f = label_agreement(mined, truth)
    assert p == pytest.approx(2 / 4) and r == pytest.approx(2 / 4) and f == pytest.approx(0.5)
    # tolerance 1: mined 1 (next to 2) counts, 7 does not; truth 4 (next to 3) recalled, 5 not
    p, r, f = label_agreement(mined, truth, tolerance=1)
    assert p == pytest.approx(3 / 4) and r == pytest.approx(3 / 4)
    # counts are pooled over episodes
    agg = label_agreement([mined, np.ones(3, bool)], [truth, np.zeros(3, bool)])
    assert agg.precision == pytest.approx(2 / 7) and agg.recall == pytest.approx(2 / 4)
    assert agg.f1 == pytest.approx(2 * (2 / 7) * 0.5 / (2 / 7 + 0.5))
    # empty denominators
    assert label_agreement(np.zeros(4, bool), np.zeros(4, bool)) == (0.0, 0.0, 0.0)
    assert label_agreement(truth, truth) == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError):
        label_agreement(np.zeros(3, bool), np.zeros(4, bool))
    with pytest.raises(TypeError):
        label_agreement([mined], truth)


def test_add_trigger_targets():
    v = torch.cat([torch.linspace(0, 0.3, 15), torch.full((20,), 0.3), torch.linspace(0.3, 1, 15)])
    td = add_trigger_targets(TensorDict({"value": v[:, None]}, [50]), K=8)
    assert torch.allclose(td["tvr_risk"][:, 0], temporal_value_risk(v))
    assert torch.equal(td["value_history"], value_history(v, 8))
    labels, rules = mine_trigger_labels(v)
    assert torch.equal(td["trigger_label"][:, 0], labels.float())
    assert torch.equal(td["trigger_rule"][:, 0], rules)
    assert td["trigger_label"].sum() > 0
    td2 = add_trigger_targets(TensorDict({("next", "progress"): v[:, None]}, [50]),
                              ("next", "progress"), out_keys={"risk": ("critic", "R")})
    assert torch.allclose(td2["critic", "R"], td["tvr_risk"])
