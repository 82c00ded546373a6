"""Intervention losses, data preparation, a tiny end-to-end training, and the offline metrics."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from uniintervene_trl.data.critic_targets import TargetConfig, prepare_intervention_data
from uniintervene_trl.data.labels import (
    MiningConfig,
    mine_trigger_labels,
    temporal_value_risk,
    value_history,
)
from uniintervene_trl.data.rollouts import _toy_episodes
from uniintervene_trl.metrics import (
    auroc,
    binary_scores,
    choose_online_score,
    q_loss,
    trigger_timing,
)
from uniintervene_trl.modules.intervention import (
    InterventionConfig,
    InterventionNet,
    make_intervention_module,
)
from uniintervene_trl.modules.value import ProxyValue
from uniintervene_trl.objectives.intervention import (
    InterventionLoss,
    InterventionLossConfig,
    normalized_mse,
)
from uniintervene_trl.objectives.losses import binary_focal_loss
from uniintervene_trl.trainers.intervention import (
    InterventionTrainConfig,
    evaluate_intervention,
    train_intervention,
)


# ------------------------------------------------------------------------------ losses
def test_normalized_mse_hand_cases():
    assert torch.allclose(normalized_mse(torch.tensor([[1.0, 0.0]]), torch.tensor([[-4.0, 0.0]])), torch.tensor([4.0]))
    a, b = torch.tensor([[3.0, 4.0]]), torch.tensor([[4.0, 3.0]])
    assert torch.allclose(normalized_mse(a, b), torch.tensor([2 - 2 * 24 / 25]))
    assert torch.allclose(normalized_mse(a, 7 * a), torch.zeros(1), atol=1e-6)  # scale-free


class _Fixed(torch.nn.Module):
    """A module whose outputs are set by hand (to check each loss term)."""

    def __init__(self, out: dict):
        super().__init__()
        self.out = out

    def forward(self, td):
        for k, v in self.out.items():
            td.set(k, v)
        return td


def test_each_loss_term_by_hand():
    out = {"future_latent": torch.tensor([[1.0, 0.0], [0.0, 2.0]]),
           "q_heads": torch.tensor([[0.5, 0.7], [0.0, 3.0]]), "value_aux": torch.tensor([[0.2], [0.4]]),
           "risk": torch.tensor([[0.1], [-0.1]]), "trigger_logit": torch.tensor([[2.0], [-1.0]])}
    batch = TensorDict({"target_latent": torch.tensor([[0.0, 1.0], [0.0, 1.0]]),
                        "q_target": torch.tensor([[0.5], [0.5]]), "value_target": torch.tensor([[0.2], [0.6]]),
                        "tvr_risk": torch.tensor([[0.1], [0.2]]), "trigger_label": torch.tensor([[1.0], [0.0]])}, [2])
    terms = InterventionLoss(_Fixed(out))(batch)
    assert terms["loss_future"].item() == pytest.approx((2.0 + 0.0) / 2)
    # q: sum over heads of smooth-L1 (beta 1): row 0: 0 + 0.5*0.04; row 1: 0.5*0.25 + (2.5 - 0.5)
    assert terms["loss_q"].item() == pytest.approx((0.02 + 0.125 + 2.0) / 2)
    assert terms["loss_value"].item() == pytest.approx((0 + 0.5 * 0.04) / 2)
    assert terms["loss_risk"].item() == pytest.approx((0 + 0.5 * 0.09) / 2)
    p = torch.sigmoid(torch.tensor([2.0, -1.0]))
    focal = torch.stack([0.75 * (1 - p[0]) ** 2 * -torch.log(p[0]), 0.25 * p[1] ** 2 * -torch.log(1 - p[1])])
    assert terms["loss_trigger"].item() == pytest.approx(focal.mean().item(), rel=1e-5)
    assert terms["loss_trigger"].item() == pytest.approx(
        binary_focal_loss(out["trigger_logit"], batch["trigger_label"]).item())
    total = sum(terms[k] for k in ("loss_future", "loss_q", "loss_value", "loss_risk", "loss_trigger"))
    assert terms["loss"].item() == pytest.approx(total.item())
    # weights and the risk scale are applied
    w = InterventionLoss(_Fixed(out), InterventionLossConfig(q_weight=0.0, risk_scale=2.0))(batch)
    assert w["loss_q"].item() == 0.0
    assert w["loss_risk"].item() == pytest.approx(F.smooth_l1_loss(out["risk"], 2 * batch["tvr_risk"]).item())


# ------------------------------------------------------------------------------ data prep
def test_prepare_with_proxy_value():
    eps, _ = _toy_episodes([15, 11], [True, False], obs_dim=5)
    torch.manual_seed(0)
    vnet = ProxyValue(5, hidden=(16,), latent_dim=8)
    td = prepare_intervention_data(eps, vnet, config=TargetConfig(history_normalization="raw"))
    running = prepare_intervention_data(eps, vnet)
    assert td.shape == (26,)
    ep0 = td[:15]
    with torch.no_grad():
        v = vnet.value(eps[0]["observation"])
        vn = vnet.value(eps[0]["next", "observation"])
        z = vnet.encoder(eps[0]["next", "observation"])
    assert torch.allclose(ep0["value_target"], v) and torch.allclose(ep0["q_target"], vn)
    assert torch.allclose(ep0["target_latent"], z)
    assert torch.allclose(ep0["value_history"], value_history(v[:, 0], 8))
    assert torch.allclose(ep0["tvr_risk"][:, 0], temporal_value_risk(v[:, 0]).float())
    # labels are mined on the causally (running) normalized value by default
    running_labels = mine_trigger_labels(v[:, 0], MiningConfig(scope="running"))[0]
    assert torch.equal(ep0["trigger_label"][:, 0] > 0, running_labels)
    episode = prepare_intervention_data(eps, vnet, config=TargetConfig(mining=MiningConfig()))[:15]
    assert torch.equal(episode["trigger_label"][:, 0] > 0, mine_trigger_labels(v[:, 0])[0])
    assert not td["target_latent"].requires_grad
    # the default history is normalized by the causal running min / max
    v0 = v[:, 0]
    t = 9
    lo, hi = v0[:t + 1].min(), v0[:t + 1].max()
    expect = (v0[t - 8:t + 1] - lo) / (hi - lo).clamp_min(0.1)
    assert torch.allclose(running[t]["value_history"], expect, atol=1e-6)
    assert torch.equal(running["tvr_risk"], td["tvr_risk"])
    # the next episode's history starts fresh (padded with its own V_0)
    assert torch.allclose(td[15]["value_history"], td[15]["value_target"].expand(9))
    assert torch.allclose(running[15]["value_history"], torch.zeros(9))


# ------------------------------------------------------------------------------ end to end
def _stall_episodes(n: int, seed: int = 0):
    """Synthetic episodes: progress rises, stalls at a random time for a random length, rises again.

    The observation holds the noisy progress and two distractors; the "proxy value" is the
    progress feature itself, so the mined labels mark the stalls.
    """
    rng = np.random.default_rng(seed)
    eps = []
    for _ in range(n):
        T = int(rng.integers(50, 70))
        rate = rng.uniform(0.015, 0.03)
        onset, length = int(rng.integers(12, 30)), int(rng.integers(10, 20))
        dp = np.full(T, rate)
        dp[onset:onset + length] = 0.0
        p = np.clip(np.cumsum(dp), 0, 1)
        obs = np.stack([p, rng.normal(size=T), rng.normal(size=T)], -1).astype(np.float32)
        nxt = np.concatenate([obs[1:], obs[-1:]], 0)
        pert = np.zeros((T, 1), dtype=np.int64)
        pert[onset:onset + length] = 1
        eps.append(TensorDict({
            "observation": torch.from_numpy(obs), "action": torch.zeros(T, 2),
            "next": {"observation": torch.from_numpy(nxt), "progress": torch.from_numpy(p[:, None]).float(),
                     "done": torch.zeros(T, 1, dtype=torch.bool)},
            "perturbation": torch.from_numpy(pert),
            "episode_id": torch.full((T, 1), len(eps), dtype=torch.int64),
        }, [T]))
    return eps


def test_tiny_training_beats_chance():
    torch.manual_seed(0)
    value_fn = lambda o: o[:, :1]  # noqa: E731
    target = torch.nn.Linear(3, 4)
    train = prepare_intervention_data(_stall_episodes(24, 0), value_fn, target)
    val = prepare_intervention_data(_stall_episodes(8, 1), value_fn, target)
    pos = float(val["trigger_label"].mean())
    assert 0.05 < pos < 0.5
    net = InterventionNet(InterventionConfig(state_dim=3, action_dim=2, hidden=(64,), latent_dim=4, head_hidden=32))
    hist = train_intervention(net, train, val, InterventionTrainConfig(epochs=25, batch_size=64, lr=2e-3))
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    m = evaluate_intervention(net, val)
    chance = 2 * pos / (1 + pos)  # F1 of always triggering
    best = max(m["scores"][k]["f1"] for k in ("risk", "trigger"))
    assert best > max(chance + 0.2, 0.6), m["scores"]
    assert m["scores"]["trigger"]["auroc"] > 0.8
    assert m["q_loss"] < 0.05
    assert m["chosen_score"] == choose_online_score({k: v["f1"] for k, v in m["scores"].items()})
    timing = m["scores"][m["chosen_score"]]["timing"]
    assert timing["events"] == 8 and timing["detected"] >= 6
    # the ablations run through the same loop and metrics
    for flag in ("future", "value", "tvr"):
        abl = InterventionNet(InterventionConfig(state_dim=3, action_dim=2, hidden=(32,), latent_dim=4,
                                                 head_hidden=16, **{flag: False}))
        h = train_intervention(abl, train, val, InterventionTrainConfig(epochs=3, batch_size=64, lr=2e-3))
        assert h[-1]["train_loss"] < h[0]["train_loss"]
        r = evaluate_intervention(abl, val)
        assert (r["q_loss"] != r["q_loss"]) == (flag == "value")  # nan without a Q head


def test_module_used_by_loss_is_the_tensordict_module():
    net = InterventionNet(InterventionConfig(state_dim=3, action_dim=2, hidden=(8,), latent_dim=4, head_hidden=4))
    loss = InterventionLoss(make_intervention_module(net))
    assert loss.module.module.net is net


# ------------------------------------------------------------------------------ metrics
def test_binary_scores_hand_case():
    s = np.array([0.9, 0.8, 0.4, 0.6, 0.1, 0.5])
    y = np.array([1, 0, 1, 1, 0, 0])
    r = binary_scores(s, y, 0.5)  # predicted: 0, 1, 3, 5 -> tp 2, fp 2, fn 1
    assert r["precision"] == pytest.approx(0.5) and r["recall"] == pytest.approx(2 / 3)
    assert r["f1"] == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    assert binary_scores([0.1], [1])["f1"] == 0.0


def _auroc_brute(s, y):
    pos, neg = s[y == 1], s[y == 0]
    total = sum(1.0 if a > b else 0.5 if a == b else 0.0 for a, b in itertools.product(pos, neg))
    return total / (len(pos) * len(neg))


def test_auroc_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(5, 40))
        s = np.round(rng.random(n), 1)  # many ties
        y = rng.random(n) < 0.4
        if y.all() or not y.any():
            continue
        assert auroc(s, y) == pytest.approx(_auroc_brute(s, y))
    assert auroc([0.2, 0.3], [1, 0]) == 0.0 and auroc([0.3, 0.2], [1, 0]) == 1.0
    assert np.isnan(auroc([0.1, 0.2], [1, 1]))


def test_q_loss_and_timing_hand_cases():
    assert q_loss(np.array([[0.0, 3.0]]), np.array([0.5])) == pytest.approx(0.125 + 2.0)
    fired = [np.array([0, 1, 0, 0, 0, 0, 1, 1, 0, 0], bool), np.zeros(6, bool)]
    stalled = [np.array([0, 0, 0, 1, 1, 1, 1, 0, 0, 0], bool), np.array([0, 1, 1, 0, 0, 0], bool)]
    r = trigger_timing(fired, stalled, grace=2)
    assert r["events"] == 2 and r["detected"] == 1 and r["mean_delay"] == 3.0
    # one trigger onset (step 1) on the 6 + 4 productive steps
    assert r["productive_steps"] == 10 and r["false_triggers_per_100"] == pytest.approx(10.0)
