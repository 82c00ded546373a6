"""The continuous chunk heads of the recovery policy (``head="l1"`` / ``"flow"``): overfit, actor, loss, artifacts."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl._keys import RECOVERY_CHUNK_KEY, RECOVERY_CHUNK_VALID_KEY, RECOVERY_TOKENS_KEY
from uniintervene_trl.modules.recovery import (
    FlowMatchingHead,
    RecoveryActor,
    RecoveryPolicy,
    RecoveryPolicyConfig,
    load_recovery_policy,
    save_recovery_policy,
    sinusoidal_time_embedding,
)
from uniintervene_trl.objectives.recovery import RecoveryLoss
from uniintervene_trl.trainers.recovery import evaluate_recovery_policy, train_recovery_policy

torch.set_num_threads(1)


def _data(n: int = 8, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, 5, generator=g)
    goal = torch.randn(n, 5, generator=g)
    chunk = torch.tanh(torch.cat([obs, goal], -1) @ torch.randn(10, 56, generator=g)).reshape(n, 8, 7)
    return TensorDict({"observation": obs, ("recovery_goal", "observation"): goal,
                       ("recovery_goal", "state"): goal[:, :3], "action_chunk": chunk * 0.5 + 0.2}, [n])


def _config(head: str, **kw) -> RecoveryPolicyConfig:
    return RecoveryPolicyConfig(obs_dim=5, goal_obs_dim=5, goal_state_dim=3, head=head, width=32,
                                context_hidden=(32,), head_hidden=(64, 64), **kw)


@pytest.mark.parametrize("head,epochs", [("l1", 150), ("flow", 300)])
def test_each_head_overfits_a_tiny_dataset(head, epochs):
    td = _data()
    policy, history = train_recovery_policy(td, td, _config(head), epochs=epochs, batch_size=8, lr=3e-3, log_every=0)
    assert history[-1]["train_loss"] < 0.1 * history[0]["train_loss"]
    metrics = evaluate_recovery_policy(policy, None, td)
    std = float(td["action_chunk"].std())
    assert metrics["chunk_rmse"] < 0.1 * std, metrics           # measured: l1 0.02 x std, flow 0.03 x std
    assert metrics["valid_rate"] == 1.0 and metrics["examples"] == 8.0
    # the chunk comes back in raw action units (the normalization is undone)
    chunk = policy.predict_chunk(*policy.read_inputs(td), generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(chunk.mean(), td["action_chunk"].mean(), atol=0.05, rtol=0.0)


def test_goal_changes_the_chunk():
    td = _data()
    policy, _ = train_recovery_policy(td, None, _config("l1"), epochs=100, batch_size=8, lr=3e-3, log_every=0)
    moved = td.clone()
    moved["recovery_goal", "observation"] = moved["recovery_goal", "observation"].flip(0)
    a, b = policy.predict_chunk(*policy.read_inputs(td)), policy.predict_chunk(*policy.read_inputs(moved))
    assert (a - b).abs().mean() > 0.05


@pytest.mark.parametrize("head", ["l1", "flow"])
def test_actor_writes_the_same_chunk_keys_without_tokens(head):
    policy = RecoveryPolicy(_config(head)).eval()
    actor = RecoveryActor(policy)
    assert actor.out_keys == [RECOVERY_CHUNK_KEY, RECOVERY_CHUNK_VALID_KEY]
    for batch in [(), (3,)]:
        td = actor(_data(3)[0] if batch == () else _data(3))
        assert td[RECOVERY_CHUNK_KEY].shape == (*batch, 8, 7) and td[RECOVERY_CHUNK_KEY].dtype == torch.float32
        assert td[RECOVERY_CHUNK_VALID_KEY].shape == (*batch, 1) and bool(td[RECOVERY_CHUNK_VALID_KEY].all())
        assert RECOVERY_TOKENS_KEY not in td.keys()
    with pytest.raises(ValueError, match="no token logits"):
        RecoveryActor(policy, write_logits=True)
    with pytest.raises(RuntimeError, match="token decoding"):
        policy.generate(torch.zeros(1, 5), torch.zeros(1, 5), torch.zeros(1, 3))


def test_fast_actor_needs_its_tokenizer():
    cfg = RecoveryPolicyConfig(obs_dim=5, goal=False, vocab_size=8, width=16, ff_dim=32, context_hidden=(16,))
    with pytest.raises(ValueError, match="needs its tokenizer"):
        RecoveryActor(RecoveryPolicy(cfg))
    with pytest.raises(RuntimeError, match="continuous head"):
        RecoveryPolicy(cfg).predict_chunk(torch.zeros(1, 5))


@pytest.mark.parametrize("head", ["l1", "flow"])
def test_recovery_loss_reads_the_chunk_key_and_set_keys(head):
    policy = RecoveryPolicy(_config(head))
    loss = RecoveryLoss(policy)
    assert loss.in_keys[-1] == "action_chunk" and loss.out_keys == ["loss_recovery"]
    td = _data(4)
    out = loss(td)
    assert sorted(out.keys()) == ["loss_recovery"] and out["loss_recovery"].requires_grad
    loss.set_keys(chunk="target_chunk")
    renamed = td.clone()
    renamed["target_chunk"] = renamed.pop("action_chunk")
    assert loss.in_keys[-1] == "target_chunk"
    loss.generator, ref = torch.Generator().manual_seed(0), None
    ref = loss(renamed)["loss_recovery"]
    loss.generator = torch.Generator().manual_seed(0)
    torch.testing.assert_close(loss(renamed)["loss_recovery"], ref)
    with pytest.raises(ValueError, match=r"\[\.\.\., 8, 7\]"):
        policy.chunk_loss(*policy.read_inputs(td), torch.zeros(4, 4, 7))


@pytest.mark.parametrize("head", ["l1", "flow"])
def test_continuous_artifact_round_trip(head, tmp_path):
    td = _data()
    policy, _ = train_recovery_policy(td, None, _config(head, flow_steps=4), epochs=2, batch_size=8, log_every=0)
    loaded, meta = load_recovery_policy(save_recovery_policy(policy, tmp_path / "p", {"task": "Reach"}))
    assert loaded.config == policy.config and meta["model"]["head"] == head
    inputs = policy.read_inputs(td)
    torch.testing.assert_close(loaded.predict_chunk(*inputs, generator=torch.Generator().manual_seed(3)),
                               policy.predict_chunk(*inputs, generator=torch.Generator().manual_seed(3)))
    torch.testing.assert_close(loaded.action_loc, policy.action_loc)


def test_config_keeps_older_artifacts_format_and_checks_the_head():
    fast = RecoveryPolicyConfig(obs_dim=5, goal=False)
    assert not {"head", "horizon", "head_hidden", "flow_steps", "flow_prediction"} & set(fast.to_dict())
    flow = RecoveryPolicyConfig(obs_dim=5, goal=False, head="flow", flow_steps=5, flow_prediction="velocity")
    assert RecoveryPolicyConfig(**flow.to_dict()) == flow and flow.continuous and not fast.continuous
    with pytest.raises(ValueError, match="unknown recovery head"):
        RecoveryPolicyConfig(obs_dim=5, goal=False, head="diffusion")
    with pytest.raises(ValueError, match="prediction"):
        RecoveryPolicy(RecoveryPolicyConfig(obs_dim=5, goal=False, head="flow", flow_prediction="noise"))


def test_flow_head_integrates_its_velocity_field():
    """With a known velocity field the Euler sampler lands where the field points."""
    head = FlowMatchingHead(4, horizon=2, action_dim=3, hidden=(8,), steps=10, prediction="velocity")
    target = torch.full((1, 2, 3), 0.7)

    class Exact(torch.nn.Module):     # u = x_t - a on x_t = t e + (1 - t) a: the straight path to a
        def forward(self, feats):
            x = feats[:, 4:10]
            return x - target.flatten(1)

    head.net = Exact()
    x = head.sample(torch.zeros(1, 4), generator=torch.Generator().manual_seed(0))
    # dx/dt = x - a from t = 1 to 0 contracts towards a by a factor prod(1 - 0.1) = 0.35
    noise = torch.randn((1, 2, 3), generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(x, target + 0.9 ** 10 * (noise - target))
    times = head.sample_time(10000, torch.device("cpu"), torch.Generator().manual_seed(0))
    assert 0.001 <= float(times.min()) and float(times.max()) <= 1.0
    assert abs(float(times.mean()) - (0.999 * 0.6 + 0.001)) < 0.01          # Beta(1.5, 1) has mean 0.6
    assert sinusoidal_time_embedding(torch.tensor([0.5]), 8).shape == (1, 8)


@pytest.mark.parametrize("head", ["fast", "l1", "flow"])
def test_sample_weights_weight_the_rows(head):
    """A zero weight drops a row; the weighted loss is the weighted mean of the per-row losses."""
    from uniintervene_trl.modules.recovery_tokens import pad_token_sequences

    td = _data(4)
    if head == "fast":
        policy = RecoveryPolicy(RecoveryPolicyConfig(obs_dim=5, goal_obs_dim=5, goal_state_dim=3, vocab_size=10,
                                                     max_len=6, width=16, ff_dim=32, context_hidden=(16,)))
        td["recovery_tokens"], _ = pad_token_sequences([[1, 2], [3], [4, 5, 6], [7]], vocab_size=10, max_len=6)
    else:
        policy = RecoveryPolicy(_config(head))
    loss = RecoveryLoss(policy)

    def run(batch):
        loss.generator = torch.Generator().manual_seed(0)
        return loss(batch)["loss_recovery"]

    weighted = td.clone()
    weighted["sample_weight"] = torch.tensor([[1.0], [0.0], [0.0], [0.0]])
    if head == "flow":   # the noise of a 4-row batch differs from a 1-row one: compare with its own row 0
        ctx = policy.encode_context(*policy.read_inputs(td))
        rows = policy.chunk_head.loss(ctx, policy.normalize_actions(td["action_chunk"]), torch.Generator().manual_seed(0))
        torch.testing.assert_close(run(weighted), rows[0])
    else:
        torch.testing.assert_close(run(weighted), run(td[:1]))
    uniform = td.clone()
    uniform["sample_weight"] = torch.full((4, 1), 3.0)
    torch.testing.assert_close(run(uniform), run(td))
