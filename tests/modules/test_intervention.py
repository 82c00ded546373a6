"""Intervention module: outputs, ablation switches, the detached value path, artifacts."""

from __future__ import annotations

import json
import os

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.modules.intervention import (
    InterventionConfig,
    InterventionNet,
    default_in_keys,
    load_intervention,
    make_intervention_module,
    save_intervention,
)
from uniintervene_trl.objectives.intervention import InterventionLoss

SMALL = dict(state_dim=6, action_dim=3, hidden=(32, 32), latent_dim=8, head_hidden=16)


def _batch(n: int = 5, state_dim: int = 6, action_dim: int = 3, latent: int = 8) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    return TensorDict({
        "observation": torch.randn(n, state_dim, generator=g), "action": torch.randn(n, action_dim, generator=g),
        "value_history": torch.rand(n, 9, generator=g), "target_latent": torch.randn(n, latent, generator=g),
        "q_target": torch.rand(n, 1, generator=g), "value_target": torch.rand(n, 1, generator=g),
        "tvr_risk": 0.05 * torch.randn(n, 1, generator=g), "trigger_label": (torch.rand(n, 1, generator=g) > 0.5).float(),
    }, [n])


def test_full_outputs_and_shapes():
    net = InterventionNet(InterventionConfig(**SMALL))
    td = make_intervention_module(net)(_batch())
    assert td["future_latent"].shape == (5, 8)
    assert td["q_heads"].shape == (5, 2)
    assert torch.equal(td["q_future"], td["q_heads"].amin(-1, keepdim=True))
    for k in ("value_aux", "risk", "trigger_logit", "trigger_score", "intervention_score"):
        assert td[k].shape == (5, 1)
    assert torch.allclose(td["trigger_score"], torch.sigmoid(td["trigger_logit"]))
    assert torch.equal(td["intervention_score"], td["trigger_score"])  # default score="trigger"
    # future head: two layers, 4x the hidden width
    linears = [m for m in net.future_head if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(32, 128), (128, 8)]


def test_risk_score_and_configurable_keys():
    net = InterventionNet(InterventionConfig(**SMALL, score="risk"))
    mod = make_intervention_module(net, out_keys={"q": ("critic", "q"), "score": "s_int"})
    td = mod(_batch())
    assert ("critic", "q") in td.keys(True)
    assert torch.allclose(td["s_int"], torch.sigmoid(td["risk"]))
    td2 = TensorDict({"obs": torch.zeros(2, 6), "a": torch.zeros(2, 3), "hist": torch.zeros(2, 9)}, [2])
    make_intervention_module(net, in_keys=["obs", "a", "hist"], out_keys={"score": "s_int"})(td2)
    assert td2["s_int"].shape == (2, 1)


def test_history_length_checked():
    net = InterventionNet(InterventionConfig(**SMALL))
    with pytest.raises(ValueError, match="K \\+ 1"):
        net(torch.zeros(2, 6), torch.zeros(2, 3), torch.zeros(2, 5))


@pytest.mark.parametrize("flag", ["future", "value", "tvr"])
def test_ablation_switches(flag):
    full = InterventionNet(InterventionConfig(**SMALL))
    abl = InterventionNet(InterventionConfig(**SMALL, **{flag: False}))
    td = make_intervention_module(abl)(_batch())
    if flag == "future":
        assert abl.future_head is None and "future_latent" not in td.keys()
        # Q, risk and trigger read h_t (32) instead of z_hat (8)
        assert abl.q_heads[0][0].in_features == 32 and full.q_heads[0][0].in_features == 8
        assert abl.risk_head[0].in_features == 32 + 32
    if flag == "value":
        assert abl.q_heads is None and abl.value_head is None
        assert "q_future" not in td.keys() and "value_aux" not in td.keys()
        assert abl.trigger_head[0].in_features == full.trigger_head[0].in_features - 1
    if flag == "tvr":
        assert abl.history_encoder is None
        assert abl.risk_head[0].in_features == 8 + 1  # z_hat + V_t
        # only V_t (the last history entry) is read: earlier entries do not matter
        b = _batch()
        b2 = b.clone()
        b2["value_history"][:, :-1] = 0.0
        out1, out2 = make_intervention_module(abl)(b), make_intervention_module(abl)(b2)
        assert torch.equal(out1["risk"], out2["risk"])
    # the ablated module still trains
    loss_fn = InterventionLoss(make_intervention_module(abl))
    opt = torch.optim.Adam(abl.parameters(), lr=1e-2)
    batch = _batch(64)
    first = float(loss_fn(batch)["loss"].detach())
    for _ in range(40):
        loss = loss_fn(batch)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss_fn(batch)["loss"].detach()) < 0.7 * first


def test_trigger_loss_does_not_reach_value_path():
    net = InterventionNet(InterventionConfig(**SMALL))
    loss_fn = InterventionLoss(make_intervention_module(net))
    batch = _batch(16)
    terms = loss_fn(batch)
    net.zero_grad()
    terms["loss_trigger"].backward()
    # the Q head receives nothing from the trigger loss: the value input is detached
    for p in net.q_heads.parameters():
        assert p.grad is None or torch.count_nonzero(p.grad) == 0
    for p in net.value_head.parameters():
        assert p.grad is None or torch.count_nonzero(p.grad) == 0
    # the trigger head and the shared trunk do learn from it
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.trigger_head.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in net.backbone.parameters())
    # the gradient of the trigger logit w.r.t. the value input is zero on the value path, yet
    # the trigger does read the value: changing the Q head changes the logit
    with torch.no_grad():
        before = net(batch["observation"], batch["action"], batch["value_history"])["trigger_logit"]
        for q in net.q_heads:
            q[-1].bias.add_(1.0)
        after = net(batch["observation"], batch["action"], batch["value_history"])["trigger_logit"]
    assert not torch.allclose(before, after)
    # and the Q loss alone does reach the Q head
    net.zero_grad()
    loss_fn(batch)["loss_q"].backward()
    assert all(p.grad is not None for p in net.q_heads.parameters())


def test_pixel_mode_builds():
    cfg = InterventionConfig(state_dim=4, action_dim=2, obs_mode="pixels", hidden=(16,), latent_dim=8,
                             head_hidden=8, image_size=32)
    net = InterventionNet(cfg)
    assert default_in_keys(cfg) == ["pixels_scene", "pixels_wrist", "observation", "action", "value_history"]
    out = net(torch.zeros(2, 3, 32, 32), torch.zeros(2, 3, 32, 32), torch.zeros(2, 4), torch.zeros(2, 2),
              torch.zeros(2, 9))
    assert out["q"].shape == (2, 1)


def test_save_load_round_trip(tmp_path):
    net = InterventionNet(InterventionConfig(**SMALL, tvr=False, score="risk"))
    net.set_normalization(torch.arange(6.0), torch.full((6,), 2.0))
    path = save_intervention(net, str(tmp_path / "critic"), {"metrics": {"f1": 0.9}})
    assert sorted(os.listdir(path)) == ["config.json", "weights.pt"]
    loaded, extra = load_intervention(path)
    assert extra == {"metrics": {"f1": 0.9}}
    assert loaded.config == net.config
    b = _batch()
    net.eval()
    a = make_intervention_module(net)(b.clone())
    c = make_intervention_module(loaded)(b.clone())
    for k in ("q_future", "risk", "trigger_logit", "intervention_score"):
        assert torch.equal(a[k], c[k])
    assert torch.equal(loaded.obs_loc, net.obs_loc)
    # overwriting an existing artifact is atomic and leaves no temp folders
    save_intervention(net, path)
    assert sorted(os.listdir(tmp_path)) == ["critic"]


def test_corrupt_artifacts_raise(tmp_path):
    net = InterventionNet(InterventionConfig(**SMALL))
    path = save_intervention(net, str(tmp_path / "a"))
    with open(os.path.join(path, "weights.pt"), "wb") as f:
        f.write(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt.*weights.pt"):
        load_intervention(path)
    path = save_intervention(net, str(tmp_path / "b"))
    with open(os.path.join(path, "config.json"), "w") as f:
        f.write("{")
    with pytest.raises(ValueError, match="corrupt.*config.json"):
        load_intervention(path)
    path = save_intervention(net, str(tmp_path / "c"))
    meta = json.load(open(os.path.join(path, "config.json")))
    meta["config"]["hidden"] = [64]
    json.dump(meta, open(os.path.join(path, "config.json"), "w"))
    with pytest.raises(ValueError, match="do not match"):
        load_intervention(path)
    with pytest.raises(FileNotFoundError):
        load_intervention(str(tmp_path / "missing"))
