"""Fused SAC: equal to TorchRL's SACLoss (losses and gradients), HIL-SERL switches against a
hand-written reference, n-step discount, target entropy, shared actor parameters, checkpoints."""

from __future__ import annotations

import copy
import io
import logging
import math

import pytest
import torch
from tensordict import TensorDict
from torch.func import functional_call
from torchrl.data import Bounded
from torchrl.modules import TanhNormal
from torchrl.objectives import SACLoss

from uniintervene_trl.modules import make_sac_modules
from uniintervene_trl.objectives import SACConfig, SACLearner

SPEC = Bounded(-1.0, 1.0, (7,))
SACLOSS_SETTINGS = dict(backup_entropy=True, actor_q_reduction="min", bc_weight=0.0)


def _batch(n, state_dim=4, steps=False, seed=None):
    g = torch.Generator().manual_seed(seed) if seed is not None else None
    term = torch.rand(n, 1, generator=g) < 0.3
    td = TensorDict({"observation": torch.randn(n, state_dim, generator=g),
                     "action": torch.rand(n, 7, generator=g) * 1.8 - 0.9,
                     "next": {"observation": torch.randn(n, state_dim, generator=g),
                              "reward": torch.randn(n, 1, generator=g),
                              "done": term | (torch.rand(n, 1, generator=g) < 0.1), "terminated": term}}, [n])
    if steps:
        td["steps_to_next_obs"] = torch.randint(1, 4, (n, 1), generator=g)
    return td


def _learner(seed=0, hidden=(32, 32), device="cpu", **cfg):
    torch.manual_seed(seed)
    actor, critic = make_sac_modules(SPEC, 4, hidden=hidden)
    cfg = {"batch_size": 64, "compile": False, "bc_weight": 0.0, **cfg}  # plain SAC unless a test asks
    return SACLearner(actor, critic, SACConfig(**cfg), device=device), actor, critic


def _grads(named):
    return {k: (p.grad.clone() if p.grad is not None else torch.zeros_like(p)) for k, p in named}


def _close(a, b, tol=1e-5, msg=""):
    torch.testing.assert_close(a, b, rtol=tol, atol=tol, msg=lambda m: f"{msg}: {m}")


@pytest.mark.parametrize("steps", [False, True])
def test_fused_losses_and_gradients_equal_torchrl_sacloss(steps):
    learner, actor, critic = _learner(alpha_init=0.2, n_step=3 if steps else 1, **SACLOSS_SETTINGS)
    ref_actor = copy.deepcopy(actor)
    loss = SACLoss(ref_actor, copy.deepcopy(critic), num_qvalue_nets=2, loss_function="l2", alpha_init=0.2,
                   delay_qvalue=True, target_entropy=learner.target_entropy)
    loss.make_value_estimator(gamma=learner.config.gamma)
    with torch.no_grad():  # same critic, target critic and temperature as the fused learner
        for name, p in loss.qvalue_network_params.flatten_keys().items():
            p.copy_(learner.critic_params()[name.removeprefix("module.")])
        for name, p in loss.target_qvalue_network_params.flatten_keys().items():
            p.copy_(learner.critic_params(target=True)[name.removeprefix("module.")])
        loss.log_alpha.copy_(learner.log_alpha)
    batch = _batch(64, steps=steps, seed=1)

    torch.manual_seed(123)  # both draw the next-action noise, then the actor's noise
    ref = loss(batch.clone())
    (ref["loss_qvalue"] + ref["loss_actor"] + ref["loss_alpha"]).backward()
    torch.manual_seed(123)
    out = learner.losses(batch.clone())
    (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()

    for key in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"):
        _close(out[key].detach(), ref[key].detach(), msg=key)
    ga, ra = _grads(actor.named_parameters()), _grads(ref_actor.named_parameters())
    assert ga.keys() == ra.keys() and any(g.abs().sum() > 0 for g in ga.values())
    for k in ga:
        _close(ga[k], ra[k], msg=k)
    rc = _grads((k.removeprefix("module."), p) for k, p in loss.qvalue_network_params.flatten_keys().items())
    gc = _grads(learner.fused.qvalue.named_parameters())
    assert gc.keys() == rc.keys()
    for k in gc:
        _close(gc[k], rc[k], msg=k)
    _close(learner.log_alpha.grad, loss.log_alpha.grad, msg="log_alpha")


def test_torchrl_impl_learner_loads_the_fused_layout_and_computes_the_same_losses():
    fused, actor, critic = _learner(**SACLOSS_SETTINGS)
    ref = SACLearner(copy.deepcopy(actor), copy.deepcopy(critic),
                     SACConfig(impl="torchrl", batch_size=64, **SACLOSS_SETTINGS))
    ref.load_state_dict(fused.state_dict())
    batch = _batch(64, seed=2)
    torch.manual_seed(7)
    a = fused.losses(batch.clone())
    torch.manual_seed(7)
    b = ref.losses(batch.clone())
    for k in a:
        _close(a[k].detach(), b[k].detach(), msg=k)


def _reference_losses(learner, actor, critic, batch, noise_next, noise):
    """HIL-SERL's SAC written out: min-of-ensemble target without entropy, mean-Q actor, n-step discount."""
    cfg, net = learner.config, copy.deepcopy(critic.module)
    params, target = learner.critic_params(), learner.critic_params(target=True)
    n = next(iter(params.values())).shape[0]

    def q(state, obs, act):
        return torch.stack([functional_call(net, {k: v[i] for k, v in state.items()}, (obs, act)).squeeze(-1)
                            for i in range(n)])

    def pi(obs, eps):
        loc, scale = actor.module[0].module(obs)
        a = torch.tanh(loc + eps * scale)
        return a, TanhNormal(loc, scale).log_prob(a)

    alpha = learner.log_alpha.detach().exp()
    with torch.no_grad():
        a2, _ = pi(batch["next", "observation"], noise_next)
        v = q(target, batch["next", "observation"], a2).min(0).values
        disc = cfg.gamma ** batch["steps_to_next_obs"].squeeze(-1).float()
        y = batch["next", "reward"].squeeze(-1) + disc * (~batch["next", "terminated"].squeeze(-1)) * v
    loss_q = ((q(params, batch["observation"], batch["action"]) - y) ** 2).sum(0).mean()
    a, logp = pi(batch["observation"], noise)
    q_pi = q({k: v.detach() for k, v in params.items()}, batch["observation"], a).mean(0)
    loss_actor = (alpha * logp - q_pi).mean()
    loss_alpha = (-learner.log_alpha * (logp.detach() + learner.target_entropy)).mean()
    return loss_q, loss_actor, loss_alpha


def test_hil_serl_settings_match_a_hand_written_reference():
    learner, actor, critic = _learner(alpha_init=0.5, n_step=3)  # defaults: no entropy backup, mean-Q actor
    assert not learner.config.backup_entropy and learner.config.actor_q_reduction == "mean"
    batch = _batch(64, steps=True, seed=3)
    noise_next, noise = torch.randn(64, 7), torch.randn(64, 7)
    out = learner.fused.losses(*learner._tensors(batch), noise_next, noise)
    ref = _reference_losses(learner, actor, critic, batch, noise_next, noise)
    for got, want, name in zip(out[:3], ref, ("loss_qvalue", "loss_actor", "loss_alpha")):
        _close(got, want, tol=1e-4, msg=name)
    params = list(actor.parameters())
    g_fused = torch.autograd.grad(out[1], params)
    g_ref = torch.autograd.grad(ref[1], params)
    for a, b in zip(g_fused, g_ref):
        _close(a, b, tol=1e-4, msg="actor grad")


def test_n_step_discount_and_entropy_backup():
    learner, *_ = _learner(n_step=3, alpha_init=0.5)
    batch = _batch(64, steps=True, seed=4)
    obs, next_obs, action, reward, not_term, discount, = learner._tensors(batch)
    torch.testing.assert_close(discount, 0.97 ** batch["steps_to_next_obs"].squeeze(-1).float())
    noise = torch.randn(64, 7)
    alpha = learner.log_alpha.detach().exp()
    y = learner.fused.target(next_obs, reward, not_term, discount, noise, alpha)
    learner.fused.backup_entropy = True
    y_ent = learner.fused.target(next_obs, reward, not_term, discount, noise, alpha)
    _, logp = learner.fused.policy(next_obs, noise)
    torch.testing.assert_close(y_ent, y - discount * not_term * alpha * logp)
    with pytest.raises(KeyError, match="steps_to_next_obs"):
        learner.update(lambda n: _batch(n))  # n_step=3 needs n-step transitions


def test_target_entropy_defaults_to_minus_half_the_active_action_dim():
    torch.manual_seed(0)
    actor, critic = make_sac_modules(SPEC, 4, hidden=(8,))
    for impl in ("fused", "torchrl"):
        cfg = dict(impl=impl, compile=False, **SACLOSS_SETTINGS)
        assert SACLearner(actor, critic, SACConfig(**cfg)).target_entropy == -3.5
        assert SACLearner(actor, critic, SACConfig(**cfg), active_action_dim=4).target_entropy == -2.0
        assert SACLearner(actor, critic, SACConfig(target_entropy=-1.25, **cfg)).target_entropy == -1.25
    with pytest.raises(ValueError, match="active_action_dim"):
        SACLearner(actor, critic, SACConfig(compile=False, bc_weight=0.0), active_action_dim=8)


def test_config_validation():
    for bad, match in (({"n_step": 0}, "n_step"), ({"actor_q_reduction": "max"}, "actor_q_reduction"),
                       ({"impl": "jax"}, "impl"), ({"impl": "torchrl"}, "backup_entropy=True"),
                       ({"tau": 0.0}, "tau"), ({"grad_clip": -1.0}, "grad_clip")):
        with pytest.raises(ValueError, match=match):
            SACConfig(**bad)


def test_update_trains_the_actor_modules_own_parameters():
    learner, actor, _ = _learner(batch_size=16, cta_ratio=2)
    params = list(actor.parameters())
    assert [p for g in learner.optim_actor.param_groups for p in g["params"]] == params  # the very objects
    before = [p.detach().clone() for p in params]
    obs = TensorDict({"observation": torch.randn(5, 4)}, [5])
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        act0 = actor(obs.clone())["action"]
    metrics = learner.update(lambda n: _batch(n))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        act1 = actor(obs.clone())["action"]
    assert set(metrics) >= {"loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"}
    assert all(not torch.equal(p, b) for p, b in zip(params, before))
    assert not torch.equal(act0, act1)
    step = lambda opt: int(next(iter(opt.state.values()))["step"])  # noqa: E731
    assert step(learner.optim_critic) == 2 and step(learner.optim_actor) == 1 == learner.num_updates


def _save(learner):
    buf = io.BytesIO()
    torch.save({"learner": learner.state_dict(),
                "optim": {k: o.state_dict() for k, o in learner.optimizers().items()}}, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def _restore(learner, state):
    learner.load_state_dict(state["learner"])
    for k, o in learner.optimizers().items():
        o.load_state_dict(state["optim"][k])


@pytest.mark.parametrize("impl", ["fused", "torchrl"])
def test_state_dict_and_optimizers_round_trip_to_an_identical_next_update(impl):
    cfg = dict(impl=impl, batch_size=16, grad_clip=1.0, **SACLOSS_SETTINGS)
    a, *_ = _learner(0, **cfg)
    batches = [_batch(16, seed=s) for s in range(6)]
    it = iter(batches)
    for _ in range(2):
        a.update(lambda n: next(it))
    state = _save(a)
    b, *_ = _learner(1, **cfg)  # other initial weights
    _restore(b, state)
    b.num_updates = a.num_updates
    torch.manual_seed(9)
    ma = a.update(lambda n: batches[4])
    torch.manual_seed(9)
    mb = b.update(lambda n: batches[4])
    assert ma == mb
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


def test_checkpoints_move_between_implementations():
    cfg = dict(batch_size=16, **SACLOSS_SETTINGS)
    t, *_ = _learner(0, impl="torchrl", **cfg)
    for s in range(2):
        t.update(lambda n, s=s: _batch(n, seed=s))
    f, *_ = _learner(1, **cfg)
    _restore(f, _save(t))
    assert f.optim_critic.param_groups[0]["fused"]  # keeps its own fused Adam
    for target in (False, True):
        for k, v in t.critic_params(target).items():
            assert torch.equal(f.critic_params(target)[k], v), k
    assert torch.equal(f.log_alpha, t.log_alpha)
    torch.manual_seed(3)
    mt = t.update(lambda n: _batch(n, seed=5))
    torch.manual_seed(3)
    mf = f.update(lambda n: _batch(n, seed=5))
    for k in mt:
        assert math.isclose(mt[k], mf[k], rel_tol=1e-4, abs_tol=1e-5), k
    for k, v in t.critic_params().items():
        _close(f.critic_params()[k], v, tol=1e-5, msg=k)
    back, *_ = _learner(2, impl="torchrl", **cfg)  # and back again
    _restore(back, _save(f))
    for k, v in f.critic_params().items():
        assert torch.equal(back.critic_params()[k], v), k


def test_batched_critic_equals_the_vmapped_critic():
    learner, *_ = _learner()
    assert learner.fused.plan is not None
    obs = {"observation": torch.randn(10, 4)}
    act = torch.rand(10, 7)
    state = learner.fused.critic_state()
    q_batched = learner.fused.q(state, obs, act)
    learner.fused.plan = None
    torch.testing.assert_close(learner.fused.q(state, obs, act), q_batched, rtol=1e-6, atol=1e-6)


def test_grad_clip_bounds_the_critic_and_actor_gradients():
    learner, *_ = _learner(batch_size=16, grad_clip=1e-3)
    learner.update(lambda n: _batch(n))
    for opt in (learner.optim_critic, learner.optim_actor):
        norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for g in opt.param_groups for p in g["params"]]))
        assert norm <= 1e-3 * (1 + 1e-4)


def test_device_argument_moves_networks_and_batches():
    learner, actor, _ = _learner(batch_size=8, device="cpu")
    assert learner.device == torch.device("cpu")
    assert all(p.device.type == "cpu" for p in learner.parameters())
    learner.update(lambda n: _batch(n))


def test_compiled_update_equals_eager_and_falls_back_when_compile_fails(caplog):
    eager, *_ = _learner(batch_size=16, hidden=(16, 16))
    comp, *_ = _learner(batch_size=16, hidden=(16, 16), compile=True)
    batch = _batch(16, seed=0)
    for _ in range(2):
        torch.manual_seed(1)
        me = eager.update(lambda n: batch)
        torch.manual_seed(1)
        mc = comp.update(lambda n: batch)
    assert comp._compiled, "torch.compile fell back to eager"
    for k in me:
        assert math.isclose(me[k], mc[k], rel_tol=1e-5, abs_tol=1e-5), k

    def broken(*args):
        raise RuntimeError("no compiler here")

    comp._compiled = {"critic": broken, "full": broken}
    _restore(eager, _save(comp))
    with caplog.at_level(logging.WARNING):
        torch.manual_seed(2)
        mc = comp.update(lambda n: batch)
    assert "running eagerly" in caplog.text and not comp._compiled
    torch.manual_seed(2)
    assert eager.update(lambda n: batch) == mc


def test_q_values_agree_between_implementations_and_with_the_critic_module():
    cfg = dict(batch_size=16, **SACLOSS_SETTINGS)
    t, *_ = _learner(0, impl="torchrl", **cfg)
    t.update(lambda n: _batch(n, seed=1))
    f, *_ = _learner(1, **cfg)
    _restore(f, _save(t))
    b = _batch(8, seed=2)
    qt = t.q_values({"observation": b["observation"]}, b["action"])
    qf = f.q_values({"observation": b["observation"]}, b["action"])
    assert qt.shape == (2, 8)
    _close(qf, qt, msg="q_values")
    # member 0 is the critic module evaluated with the first member's parameters
    net = t.loss.qvalue_network
    with t.loss.qvalue_network_params[0].to_module(net):
        q0 = net(b.select("observation", "action").clone())["state_action_value"].squeeze(-1)
    _close(qt[0], q0.detach(), msg="member 0")


def test_fixed_observation_scaling_runs_in_the_batched_critic():
    scaling = (torch.tensor([0.5, -1.0, 0.0, 2.0]), torch.tensor([2.0, 0.5, 1.0, 4.0]))
    torch.manual_seed(0)
    actor, critic = make_sac_modules(SPEC, 4, hidden=(32, 32), obs_scaling=scaling)
    f = SACLearner(actor, critic, SACConfig(batch_size=16, compile=False, bc_weight=0.0))
    assert f.fused.plan is not None  # batched matmuls, not vmap
    f.update(lambda n: _batch(n, seed=1))
    b = _batch(8, seed=2)
    q = f.q_values({"observation": b["observation"]}, b["action"])
    state = f.fused.critic_state()
    for i in range(2):  # each member is the critic module with its own parameters, on scaled inputs
        member = {k: v[i] for k, v in state.items()}
        ref = functional_call(critic.module, member, (b["observation"], b["action"])).squeeze(-1)
        _close(q[i], ref.detach(), msg=f"member {i}")
    scaled = (b["observation"] - scaling[0]) / scaling[1]
    member0 = {k: v[0] for k, v in state.items() if not k.startswith("encoder.")}
    plain = functional_call(critic.module.head, {k.removeprefix("head."): v for k, v in member0.items()},
                            (torch.cat([scaled, b["action"]], -1),)).squeeze(-1)
    _close(q[0], plain.detach(), msg="(x - loc) / scale")


def test_rlpd_subsampled_target_equals_a_hand_computation():
    """E = 10 critics, num_min_qs = 2: the target is the min over the drawn pair of target members only."""
    learner, actor, critic = _learner(num_qvalue_nets=10, num_min_qs=2, alpha_init=0.5)
    assert next(iter(learner.critic_params().values())).shape[0] == 10
    batch = _batch(32, seed=5)
    obs, next_obs, action, reward, not_term, discount = learner._tensors(batch)
    noise = torch.randn(32, 7)
    alpha = learner.log_alpha.detach().exp()
    net, target = copy.deepcopy(critic.module), learner.critic_params(target=True)
    a2, _ = learner.fused.policy(next_obs, noise)
    per_member = torch.stack([functional_call(net, {k: v[i] for k, v in target.items()},
                                              (next_obs["observation"], a2)).squeeze(-1) for i in range(10)])
    subset = torch.tensor([7, 2])
    y = learner.fused.target(next_obs, reward, not_term, discount, noise, alpha, subset)
    want = reward + discount * not_term * torch.minimum(per_member[7], per_member[2])
    _close(y, want, msg="subsampled target")
    # the whole ensemble's min is lower or equal everywhere, and differs somewhere
    y_all = learner.fused.target(next_obs, reward, not_term, discount, noise, alpha)
    assert bool((y_all <= y + 1e-6).all()) and not torch.allclose(y_all, y)
    # the learner draws a fresh pair of distinct members per update
    torch.manual_seed(0)
    draws = [learner._subset() for _ in range(20)]
    assert all(d.shape == (2,) and d[0] != d[1] and 0 <= int(d.min()) and int(d.max()) < 10 for d in draws)
    assert len({tuple(d.tolist()) for d in draws}) > 5
    metrics = learner.update(lambda n: _batch(n))
    assert math.isfinite(metrics["loss_qvalue"]) and math.isfinite(metrics["loss_actor"])


def test_rlpd_settings_are_validated():
    with pytest.raises(ValueError, match="num_min_qs"):
        SACConfig(num_qvalue_nets=2, num_min_qs=3)
    with pytest.raises(ValueError, match="needs impl='fused'"):
        SACConfig(num_qvalue_nets=10, num_min_qs=2, impl="torchrl", **SACLOSS_SETTINGS)
    learner, *_ = _learner(num_qvalue_nets=2, num_min_qs=2)   # all members: no subset drawn
    assert learner._subset() is None


def test_bc_term_adds_the_mode_regression_on_human_transitions_only():
    """bc_weight: actor loss + w * mean over human-tagged rows of ||tanh(loc) - a||^2; other rows do not count."""
    learner, actor, critic = _learner(bc_weight=2.5, alpha_init=0.5)
    plain, *_ = _learner(alpha_init=0.5)
    batch = _batch(32, seed=7)
    tag = torch.zeros(32, 1, dtype=torch.long)
    tag[:10] = 2  # human (demos, takeovers)
    tag[10:15] = 1  # agentic: not imitated
    batch["intervener"] = tag
    t = learner._tensors(batch)
    noise_next, noise = torch.randn(32, 7), torch.randn(32, 7)
    mask = learner._bc_mask(batch)
    assert mask.tolist() == [1.0] * 10 + [0.0] * 22
    with_bc = learner.fused.losses(*t, noise_next, noise, None, mask)[1]
    without = plain.fused.losses(*t, noise_next, noise)[1]  # same seed: same networks
    loc, _ = actor.module[0].module(t[0]["observation"])
    want = 2.5 * (torch.tanh(loc[:10]) - t[2][:10]).pow(2).sum(-1).mean()
    _close(with_bc - without, want, msg="bc term")
    assert plain._bc_mask(batch) is None  # bc_weight 0: no term, no tag needed
    assert SACConfig().bc_weight == 1.0  # the adopted default (issue 22, docs/hil_serl.md)
    with pytest.raises(KeyError, match="intervener"):
        learner._bc_mask(_batch(8))
    with pytest.raises(ValueError, match="bc_weight"):
        SACConfig(bc_weight=-1.0)
    with pytest.raises(ValueError, match="no behaviour-cloning term"):
        SACConfig(**{**SACLOSS_SETTINGS, "bc_weight": 1.0}, impl="torchrl")
    with pytest.raises(ValueError, match="bc_weight=0"):  # the default (1.0) must be switched off for SACLoss
        SACConfig(impl="torchrl", backup_entropy=True, actor_q_reduction="min")
    metrics = learner.update(lambda n: batch[:n])
    assert math.isfinite(metrics["loss_actor"])
    agentic, *_ = _learner(bc_weight=2.5, alpha_init=0.5, bc_agentic=True)  # the agent's rows imitated too
    assert agentic._bc_mask(batch).tolist() == [1.0] * 15 + [0.0] * 17


def test_bc_on_the_sample_regresses_the_reparametrized_action_and_narrows_the_scale():
    """bc_action='sample': the term is ||a_pi - a||^2 with the actor loss's own sample, so its gradient reaches the scale."""
    learner, actor, _ = _learner(bc_weight=2.5, bc_action="sample", alpha_init=0.5)
    plain, *_ = _learner(alpha_init=0.5)
    batch = _batch(32, seed=7)
    tag = torch.zeros(32, 1, dtype=torch.long)
    tag[:10] = 2
    batch["intervener"] = tag
    t = learner._tensors(batch)
    noise_next, noise = torch.randn(32, 7), torch.randn(32, 7)
    mask = learner._bc_mask(batch)
    with_bc = learner.fused.losses(*t, noise_next, noise, None, mask)[1]
    without = plain.fused.losses(*t, noise_next, noise)[1]
    loc, scale = actor.module[0].module(t[0]["observation"])
    sample = torch.tanh(loc + noise * scale)
    want = 2.5 * (sample[:10] - t[2][:10]).pow(2).sum(-1).mean()
    _close(with_bc - without, want, msg="bc term on the sample")
    # the term's gradient moves the scale only when it regresses the sample
    grads = {}
    for name in ("mode", "sample"):
        core, *_ = _learner(bc_weight=1.0, bc_action=name, alpha_init=0.5)
        core.fused.losses(*t, noise_next, noise, None, mask)[1].backward()
        plain_core, *_ = _learner(bc_weight=0.0, alpha_init=0.5)
        plain_core.fused.losses(*t, noise_next, noise)[1].backward()
        last = [p for p in core.fused.actor_net.parameters()][-1]
        ref = [p for p in plain_core.fused.actor_net.parameters()][-1]
        grads[name] = (last.grad - ref.grad)[7:]  # the scale half of the head's bias (loc 7, scale 7)
    assert float(grads["mode"].abs().max()) < 1e-6 < float(grads["sample"].abs().max())
    assert SACConfig().bc_action == "mode"
    with pytest.raises(ValueError, match="bc_action"):
        SACConfig(bc_action="nll")
