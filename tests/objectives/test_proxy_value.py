"""Tests of the proxy-value objective (Eq. vf_proxy), its trainer and quality metrics."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch
from scipy.stats import spearmanr
from tensordict import TensorDict
from torch import nn

from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig
from uniintervene_trl.data.value_batches import CANDIDATES_KEY, make_value_batch
from uniintervene_trl.metrics import episode_values, spearman, value_quality
from uniintervene_trl.modules import ProxyValue
from uniintervene_trl.objectives import ProxyValueLoss, ProxyValueLossConfig
from uniintervene_trl.trainers.value import ProxyValueTrainConfig, train_proxy_value

# loss terms carry gradients; the tests read them as floats
pytestmark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad")


class HeadsAreInputs(nn.Module):
    """Stub value: V1 = obs[..., 0], V2 = obs[..., 1] (hand-computable losses)."""

    hparams = {"obs_mode": "state", "instruction_dim": 0}

    def __init__(self):
        super().__init__()
        self.scale = nn.Parameter(torch.ones(()))

    def forward(self, obs):
        return self.scale * obs[..., :1], self.scale * obs[..., 1:2]

    def value(self, obs):
        return torch.minimum(*self(obs))


def _batch(obs, next_obs, reward, terminated, success, nttg, candidates=None, done=None):
    n = len(obs)
    col = lambda x, dt=torch.float32: torch.tensor(x, dtype=dt).reshape(n, 1)  # noqa: E731
    td = TensorDict({
        "observation": torch.tensor(obs, dtype=torch.float32), "nttg": col(nttg),
        "success": col(success, torch.bool),
        "next": {"observation": torch.tensor(next_obs, dtype=torch.float32), "reward": col(reward),
                 "terminated": col(terminated, torch.bool),
                 "done": col(done if done is not None else terminated, torch.bool)},
    }, [n])
    if candidates is not None:
        td[CANDIDATES_KEY] = TensorDict({"observation": torch.tensor(candidates, dtype=torch.float32)}, [n, len(candidates[0])])
    return td


def test_td_target_with_and_without_done():
    loss = ProxyValueLoss(HeadsAreInputs())
    td = _batch([[0.2, 0.4], [0.2, 0.4]], [[0.5, 0.6], [0.5, 0.6]], [0.0, 1.0], [False, True],
                [True, True], [0.0, 0.0])
    target = loss.td_target(td)
    # done = 0: r + 0.99 * min(0.5, 0.6); done = 1: r only
    assert torch.allclose(target, torch.tensor([[0.99 * 0.5], [1.0]]))
    out = loss(td)
    # both heads against the stop-gradient target, Smooth-L1 beta = 1 (0.5 d^2 for |d| < 1)
    expected = np.mean([0.5 * (0.2 - 0.495) ** 2, 0.5 * (0.2 - 1.0) ** 2]) \
        + np.mean([0.5 * (0.4 - 0.495) ** 2, 0.5 * (0.4 - 1.0) ** 2])
    assert float(out["term_td"]) == pytest.approx(expected, rel=1e-5)
    # the target carries no gradient
    assert not target.requires_grad


def test_td_smooth_l1_linear_regime():
    loss = ProxyValueLoss(HeadsAreInputs())
    td = _batch([[3.0, 3.0]], [[0.0, 0.0]], [0.0], [True], [False], [0.0])
    assert float(loss(td)["term_td"]) == pytest.approx(2 * (3.0 - 0.5))


def test_label_and_hinge_only_on_successes():
    loss = ProxyValueLoss(HeadsAreInputs(), ProxyValueLossConfig(label_on_failures=False))
    # rows: success with a drop 0.7 -> 0.5, success rising 0.2 -> 0.9, failure with a drop (ignored)
    td = _batch([[0.7, 0.8], [0.2, 0.3], [0.9, 0.9]], [[0.5, 0.5], [0.9, 1.0], [0.0, 0.0]],
                [0, 0, 0], [False] * 3, [True, True, False], [0.5, 0.5, 0.0])
    out = loss(td)
    assert float(out["term_mono"]) == pytest.approx((0.2 + 0.0) / 2)
    assert float(out["term_label"]) == pytest.approx((0.5 * 0.2 ** 2 + 0.5 * 0.3 ** 2) / 2)
    assert float(out["loss_label"]) == pytest.approx(0.3 * float(out["term_label"]))
    on_fail = ProxyValueLoss(HeadsAreInputs())(td)  # the default: failures regress onto v_t = 0
    assert float(on_fail["term_label"]) == pytest.approx((0.5 * 0.2 ** 2 + 0.5 * 0.3 ** 2 + 0.5 * 0.9 ** 2) / 3)


def test_cql_hand_computed_and_sign():
    loss = ProxyValueLoss(HeadsAreInputs())
    zeros = [[[0.0, 0.0], [0.0, 0.0]]]
    td = _batch([[0.0, 0.0]], [[0.0, 0.0]], [0], [False], [True], [0.0], candidates=zeros)
    # candidates {o_t} U N(o_t): logsumexp(0, 0, 0) - 0
    assert float(loss(td)["term_cql"]) == pytest.approx(math.log(3))
    no_self = ProxyValueLoss(HeadsAreInputs(), ProxyValueLossConfig(cql_include_self=False))
    assert float(no_self(td)["term_cql"]) == pytest.approx(math.log(2))
    # raising the failed candidates' values raises the loss; raising V(o_t) lowers it
    values = []
    for c in (-1.0, 0.0, 1.0, 2.0):
        td[CANDIDATES_KEY, "observation"] = torch.full((1, 2, 2), c)
        values.append(float(loss(td)["term_cql"]))
    assert values == sorted(values) and values[-1] > values[0]
    td[CANDIDATES_KEY, "observation"] = torch.zeros(1, 2, 2)
    td["observation"] = torch.ones(1, 2)
    assert float(loss(td)["term_cql"]) < math.log(3)
    assert float(loss(td)["loss_cql"]) == pytest.approx(0.05 * float(loss(td)["term_cql"]))


def test_warmup_disables_td_and_cql():
    net = HeadsAreInputs()
    loss = ProxyValueLoss(net)
    td = _batch([[0.7, 0.8], [0.9, 0.9]], [[0.5, 0.5], [0.0, 0.0]], [0, 1], [False, True], [True, False],
                [0.5, 0.0], candidates=[[[1.0, 1.0]], [[2.0, 2.0]]])
    full, warm = loss(td), loss(td, warmup=True)
    assert float(full["loss_td"]) > 0 and float(full["loss_cql"]) != 0
    assert float(warm["loss_td"]) == 0 and float(warm["loss_cql"]) == 0
    assert float(warm["loss"]) == pytest.approx(float(warm["loss_label"] + warm["loss_mono"]))
    assert float(full["loss"]) == pytest.approx(sum(float(full[k]) for k in
                                                     ("loss_td", "loss_label", "loss_mono", "loss_cql")))


def test_failure_reward_makes_failed_end_terminal():
    loss = ProxyValueLoss(HeadsAreInputs(), ProxyValueLossConfig(failure_reward=-1.0))
    # last step of a failed episode (truncated: done but not terminated), then a mid-episode step
    td = _batch([[0.0, 0.0], [0.0, 0.0]], [[0.5, 0.5], [0.5, 0.5]], [0, 0], [False, False], [False, False],
                [0, 0], done=[True, False])
    assert torch.allclose(loss.td_target(td), torch.tensor([[-1.0], [0.99 * 0.5]]))
    plain = ProxyValueLoss(HeadsAreInputs())
    assert torch.allclose(plain.td_target(td), torch.tensor([[0.99 * 0.5], [0.99 * 0.5]]))


def test_loss_gradients_reach_both_heads():
    torch.manual_seed(0)
    net = ProxyValue(2, hidden=(8,), latent_dim=4)
    td = _batch([[0.1, 0.2]] * 4, [[0.3, 0.1]] * 4, [0, 0, 1, 0], [False, False, True, False],
                [True, True, False, False], [0.1, 0.2, 0.0, 0.0], candidates=[[[0.0, 1.0]] * 3] * 4)
    ProxyValueLoss(net)(td)["loss"].backward()
    for head in net.heads:
        assert head[-1].weight.grad is not None and head[-1].weight.grad.abs().sum() > 0


def test_spearman_matches_scipy():
    rng = np.random.default_rng(0)
    x = rng.normal(size=50)
    y = x + rng.normal(size=50)
    y[:5] = y[0]  # ties
    assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))


def _synthetic_dataset(n_eps: int = 24, T: int = 20, seed: int = 0) -> RolloutDataset:
    """Successes move the 'object' to 1; failures stall at 0.3 with a dropped-object flag."""
    rng = np.random.default_rng(seed)
    eps, metas = [], []
    for i in range(n_eps):
        ok = i % 2 == 0
        p = np.linspace(0.0, 1.0, T + 1) if ok else np.minimum(np.linspace(0.0, 1.0, T + 1), 0.3)
        flag = np.zeros(T + 1) if ok else (p >= 0.3).astype(float)
        obs = np.stack([p, flag, rng.normal(scale=0.05, size=T + 1)], -1).astype(np.float32)
        o = torch.from_numpy(obs)
        last = torch.zeros(T, 1, dtype=torch.bool)
        last[-1] = True
        succ = last & ok
        eps.append(TensorDict({
            "observation": o[:-1], "action": torch.zeros(T, 7), "policy_action": torch.zeros(T, 7),
            "intervener": torch.zeros(T, 1, dtype=torch.int64),
            "next": {"observation": o[1:], "reward": succ.float(), "done": last, "terminated": succ,
                     "truncated": last & (not ok), "success": succ,
                     "progress": torch.from_numpy(p[1:, None].astype(np.float32))},
        }, [T]))
        metas.append({"episode": i, "seed": i, "task": "Synthetic", "instruction": "move it", "success": ok})
    return RolloutDataset.from_episodes(eps, metas, SplitConfig(method="permutation", fractions=(0.75, 0.25, 0.0)))


def test_make_value_batch_balanced_with_candidates():
    ds = _synthetic_dataset()
    b = make_value_batch(ds, 32, n_candidates=4, generator=torch.Generator().manual_seed(0))
    assert int(b["success"].sum()) == 16
    assert b[CANDIDATES_KEY, "observation"].shape == (32, 4, 3)
    # candidates come from failed trajectories only (their dropped flag or the pre-stall ramp)
    assert float(b[CANDIDATES_KEY, "observation"][..., 0].max()) <= 0.3 + 1e-6


def test_end_to_end_training_separates_success_from_failure():
    ds = _synthetic_dataset()
    t0 = time.perf_counter()
    cfg = ProxyValueTrainConfig(hidden=(32, 32), latent_dim=16, max_epochs=25, warmup_epochs=3, batch_size=64,
                                steps_per_epoch=20, val_size=256, lr=3e-3)
    net, hist = train_proxy_value(ds, cfg)
    assert time.perf_counter() - t0 < 25
    assert [h["warmup"] for h in hist[:3]] == [True] * 3 and not hist[3]["warmup"]
    q = value_quality(episode_values(net, ds, "val"))
    assert q["episodes_success"] > 0 and q["episodes_failure"] > 0
    assert q["separation"] > 0.2, q
    assert q["spearman_progress_success"] > 0.8, q
    assert q["head_disagreement"] < 0.1, q
