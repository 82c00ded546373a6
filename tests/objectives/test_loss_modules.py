"""ProxyValueLoss and InterventionLoss as TorchRL LossModules: keys through set_keys, same numbers."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import LossModule

from uniintervene_trl.data.critic_targets import prepare_intervention_data
from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
from uniintervene_trl.metrics.value import episode_values
from uniintervene_trl.modules.intervention import (
    InterventionConfig,
    InterventionNet,
    make_intervention_module,
)
from uniintervene_trl.modules.value import ProxyValue, make_proxy_value_module
from uniintervene_trl.objectives.intervention import InterventionLoss
from uniintervene_trl.objectives.proxy_value import ProxyValueLoss, ProxyValueLossConfig
from uniintervene_trl.trainers.intervention import (
    InterventionTrainConfig,
    evaluate_intervention,
    train_intervention,
)

B, N = 6, 3


def _value_batch(instruction: bool = True) -> TensorDict:
    g = torch.Generator().manual_seed(3)
    td = TensorDict({
        "observation": torch.randn(B, 5, generator=g), "nttg": torch.rand(B, 1, generator=g),
        "success": torch.tensor([[True], [True], [True], [False], [False], [False]]),
        "next": {"observation": torch.randn(B, 5, generator=g),
                 "reward": torch.tensor([[0.0], [0.0], [1.0], [0.0], [0.0], [0.0]]),
                 "terminated": torch.tensor([[False], [False], [True], [False], [False], [False]]),
                 "done": torch.tensor([[False], [False], [True], [False], [False], [True]])},
    }, [B])
    if instruction:
        td["instruction_embedding"] = torch.randn(B, 4, generator=g)
    td["cql_candidates"] = TensorDict({"observation": torch.randn(B, N, 5, generator=g)}, [B, N])
    return td


def _same(a: TensorDict, b: TensorDict) -> None:
    assert sorted(a.keys()) == sorted(b.keys())
    for k in a.keys():
        assert torch.equal(a[k].detach(), b[k].detach()), k


def _net() -> ProxyValue:
    torch.manual_seed(0)
    return ProxyValue(5, hidden=(16,), latent_dim=8, instruction_dim=4, output="sigmoid")


def test_losses_are_loss_modules_with_accepted_keys():
    for cls in (ProxyValueLoss, InterventionLoss):
        assert issubclass(cls, LossModule) and cls.default_keys is cls._AcceptedKeys
    loss = ProxyValueLoss(_net())
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(nonsense="x")


@pytest.mark.parametrize("config", [ProxyValueLossConfig(), ProxyValueLossConfig(failure_reward=-1.0)])
def test_proxy_value_loss_set_keys_reads_the_renamed_entries(config):
    net, td = _net(), _value_batch()
    ref = ProxyValueLoss(net, config)(td)
    renamed = td.clone()
    for old, new in [("nttg", "label"), ("success", "ok"), ("instruction_embedding", "lang"),
                     ("cql_candidates", "negatives"), (("next", "reward"), ("next", "r")),
                     (("next", "terminated"), ("next", "term")), (("next", "done"), ("next", "end"))]:
        renamed.rename_key_(old, new)
    loss = ProxyValueLoss(net, config)
    loss.set_keys(label="label", success="ok", instruction="lang", candidates="negatives", reward="r",
                  terminated="term", done="end", value=("v", "min"), value_heads=("v", "heads"))
    assert loss.value_keys == ["observation", "lang"] and "label" in loss.in_keys
    _same(loss(renamed), ref)
    with pytest.raises(KeyError):
        loss(td)


def test_proxy_value_loss_over_the_tensordict_module_is_the_same():
    net, td = _net(), _value_batch()
    ref = ProxyValueLoss(net)
    over_module = ProxyValueLoss(make_proxy_value_module(net))
    assert over_module.net is net and ref.net is net
    _same(over_module(td), ref(td))
    _same(over_module(td, warmup=True), ref(td, warmup=True))
    # a target copy equal to the online net bootstraps the same target
    target = ProxyValueLoss(net, target_net=copy.deepcopy(net))
    assert torch.equal(target.td_target(td), ref.td_target(td))


def test_proxy_value_loss_gradients_match_the_positional_net():
    net, td = _net(), _value_batch()
    ProxyValueLoss(net)(td)["loss"].backward()
    grads = [p.grad.clone() for p in net.parameters()]
    net.zero_grad()
    v1, v2 = net(td["observation"], td["instruction_embedding"])
    assert torch.equal(torch.minimum(v1, v2), make_proxy_value_module(net)(td.clone())["value"])
    assert all(g.abs().sum() > 0 for g in grads[-2:])


def _prepared():
    eps, _ = _toy_episodes([12, 10, 9], [True, False, True], obs_dim=5)
    torch.manual_seed(0)
    vnet = ProxyValue(5, hidden=(16,), latent_dim=8)
    return eps, vnet


def test_prepare_scores_through_the_tensordict_module_exactly():
    eps, vnet = _prepared()
    via_net = prepare_intervention_data(eps, vnet)
    via_module = prepare_intervention_data(eps, make_proxy_value_module(vnet))
    positional = prepare_intervention_data(eps, lambda *o: vnet.value(*o), vnet.encoder)
    for other in (via_module, positional):
        _same(via_net, other)


def test_intervention_keys_are_honoured_by_train_and_evaluate():
    eps, vnet = _prepared()
    data = prepare_intervention_data(eps, vnet)
    cfg = InterventionConfig(state_dim=5, hidden=(16,), latent_dim=8, head_hidden=8)
    renamed = data.clone()
    keys = {}
    for field, old in [("trigger_label", "trigger_label"), ("q_target", "q_target"), ("risk_target", "tvr_risk"),
                       ("target_latent", "target_latent"), ("value_target", "value_target")]:
        renamed.rename_key_(old, f"my_{old}")
        keys[field] = f"my_{old}"
    keys.update(score=("critic", "score"), risk=("critic", "risk"))
    train_cfg = InterventionTrainConfig(epochs=2, batch_size=8)
    torch.manual_seed(1)
    a = InterventionNet(cfg)
    b = copy.deepcopy(a)
    ha = train_intervention(a, data, data, train_cfg)
    hb = train_intervention(b, renamed, renamed, train_cfg, keys=keys)
    assert [{k: v for k, v in h.items() if k != "time"} for h in ha] == \
        [{k: v for k, v in h.items() if k != "time"} for h in hb]
    ra, rb = evaluate_intervention(a, data), evaluate_intervention(b, renamed, keys=keys)
    assert ra["losses"] == rb["losses"] and ra["q_loss"] == rb["q_loss"]
    assert ra["scores"]["trigger"]["f1"] == rb["scores"]["trigger"]["f1"]
    loss = InterventionLoss.from_net(b, keys=keys)
    assert ("critic", "score") in loss.module.out_keys and "my_trigger_label" in loss.in_keys
    _same(loss(renamed[:8]), InterventionLoss(make_intervention_module(a))(data[:8]))


def test_episode_values_through_the_module_match_the_positional_net():
    ds = RolloutDataset.from_episodes(*_toy_episodes([6, 7], [True, False], obs_dim=5), SplitConfig(fractions=(0, 1, 0)))
    torch.manual_seed(0)
    net = ProxyValue(5, hidden=(16,), latent_dim=8)
    for rec, ep in zip(episode_values(net, ds, "val"), ds.episodes("val")):
        with torch.no_grad():
            v1, v2 = net(ep["observation"])
            nxt = net.value(ep["next", "observation"])
        assert torch.equal(torch.from_numpy(rec["values"]), torch.minimum(v1, v2).squeeze(-1))
        assert torch.equal(torch.from_numpy(rec["next_values"]), nxt.squeeze(-1))
