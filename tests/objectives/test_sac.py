"""SACLearner (both implementations): HIL-SERL's critic-to-actor schedule, Polyak targets, DrQ on pixel keys."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from uniintervene_trl.modules import make_sac_modules
from uniintervene_trl.objectives import SACConfig, SACLearner

SPEC = Bounded(-1.0, 1.0, (7,))
# plain SAC on untagged batches: bc_weight=0 (the default 1.0 imitates the human-tagged rows)
IMPLS = {"fused": {"compile": False, "bc_weight": 0.0},
         "torchrl": {"impl": "torchrl", "backup_entropy": True, "actor_q_reduction": "min", "bc_weight": 0.0}}


def _batch(n, state_dim=4, pixels=0):
    td = TensorDict({"observation": torch.randn(n, state_dim), "action": torch.rand(n, 7) * 2 - 1,
                     "next": {"observation": torch.randn(n, state_dim), "reward": torch.rand(n, 1),
                              "done": torch.zeros(n, 1, dtype=torch.bool),
                              "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
    if pixels:
        for cam in ("pixels_scene", "pixels_wrist"):
            td[cam] = torch.rand(n, 3, pixels, pixels)
            td["next", cam] = torch.rand(n, 3, pixels, pixels)
    return td


def _flat(params):
    return {k: v.detach().clone() for k, v in params.items()}


@pytest.mark.parametrize("impl", list(IMPLS))
@pytest.mark.parametrize("cta_ratio", [1, 2, 3])
def test_critic_to_actor_ratio(cta_ratio, impl):
    torch.manual_seed(0)
    learner = SACLearner(*make_sac_modules(SPEC, 4, hidden=(16, 16)),
                         SACConfig(batch_size=8, cta_ratio=cta_ratio, **IMPLS[impl]))
    calls = []
    learner.update(lambda n: calls.append(n) or _batch(n))
    learner.update(lambda n: calls.append(n) or _batch(n))
    assert calls == [8] * (2 * cta_ratio)  # a fresh batch for every critic update
    step = lambda opt: int(next(iter(opt.state.values()))["step"])  # noqa: E731
    assert step(learner.optim_critic) == 2 * cta_ratio
    assert step(learner.optim_actor) == step(learner.optim_alpha) == 2
    assert learner.num_updates == 2


@pytest.mark.parametrize("impl", list(IMPLS))
def test_target_critic_is_a_polyak_average(impl):
    torch.manual_seed(0)
    tau = 0.1
    learner = SACLearner(*make_sac_modules(SPEC, 4, hidden=(16, 16)),
                         SACConfig(batch_size=8, cta_ratio=1, tau=tau, **IMPLS[impl]))
    before = _flat(learner.critic_params(target=True))
    learner.update(_batch)
    online = _flat(learner.critic_params())
    after = _flat(learner.critic_params(target=True))
    for k in before:
        torch.testing.assert_close(after[k], (1 - tau) * before[k] + tau * online[k])
    assert any(not torch.equal(after[k], before[k]) for k in before)


def test_drq_shift_applies_to_pixel_keys_only():
    learner = SACLearner(*make_sac_modules(SPEC, 4, "pixels", hidden=(16, 16), image_size=32),
                         SACConfig(batch_size=4, image_shift=4, compile=False, bc_weight=0.0), pixel_keys=("pixels_scene", "pixels_wrist"))
    batch = _batch(16, pixels=32)
    ref = batch.clone()
    out = learner._augment(batch)
    assert torch.equal(out["observation"], ref["observation"])
    assert torch.equal(out["next", "observation"], ref["next", "observation"])
    for key in ("pixels_scene", "pixels_wrist", ("next", "pixels_scene")):
        assert not torch.equal(out[key], ref[key])


def test_fused_drq_shift_applies_to_pixel_keys_only():
    learner = SACLearner(*make_sac_modules(SPEC, 4, "pixels", hidden=(16, 16), image_size=32),
                         SACConfig(batch_size=4, image_shift=4, compile=False, bc_weight=0.0),
                         pixel_keys=("pixels_scene", "pixels_wrist"))
    batch = _batch(16, pixels=32)
    obs, next_obs, action, *_ = learner._tensors(batch)
    assert torch.equal(obs["observation"], batch["observation"]) and torch.equal(action, batch["action"])
    assert torch.equal(next_obs["observation"], batch["next", "observation"])
    for cam in ("pixels_scene", "pixels_wrist"):
        assert not torch.equal(obs[cam], batch[cam]) and not torch.equal(next_obs[cam], batch["next", cam])


@pytest.mark.parametrize("impl", list(IMPLS))
def test_tiny_pixel_sac_updates_every_network(impl):
    torch.manual_seed(0)
    actor, critic = make_sac_modules(SPEC, 4, "pixels", hidden=(16, 16), image_size=32)
    learner = SACLearner(actor, critic, SACConfig(batch_size=4, **IMPLS[impl]),
                         pixel_keys=("pixels_scene", "pixels_wrist"))
    if impl == "fused":
        assert learner.fused.plan is None  # CNN encoders: the critic ensemble is vmapped
    actor0, critic0 = _flat(dict(actor.named_parameters())), _flat(learner.critic_params())
    alpha0 = float(learner.log_alpha.detach())
    metrics = learner.update(lambda n: _batch(n, pixels=32))
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())
    actor1, critic1 = _flat(dict(actor.named_parameters())), _flat(learner.critic_params())
    conv = [k for k in critic1 if "cameras" in k]
    assert conv and any(not torch.equal(critic1[k], critic0[k]) for k in conv)  # the CNN learns too
    assert any(not torch.equal(actor1[k], actor0[k]) for k in actor1)
    assert float(learner.log_alpha.detach()) != alpha0
