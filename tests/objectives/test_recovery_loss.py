"""Tests of the recovery loss (Eq. 8) and of train_recovery_policy on a toy goal-reaching task."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict

from uniintervene_trl._keys import INSTRUCTION_EMBEDDING_KEY, RECOVERY_TOKENS_KEY
from uniintervene_trl.modules import (
    RecoveryPolicy,
    RecoveryPolicyConfig,
    pad_token_sequences,
    strip_token_sequences,
    teacher_forcing_inputs,
)
from uniintervene_trl.objectives import RecoveryLoss
from uniintervene_trl.trainers.recovery import evaluate_recovery_policy, train_recovery_policy

torch.set_num_threads(1)

V, L = 16, 8
OBS, GOBS, GSTATE, INSTR = 5, 8, 3, 4


def _config(**kw) -> RecoveryPolicyConfig:
    base = dict(obs_dim=OBS, goal_obs_dim=GOBS, goal_state_dim=GSTATE, instruction_dim=INSTR, vocab_size=V,
                max_len=L, width=64, heads=4, ff_dim=128, context_hidden=(64,))
    base.update(kw)
    return RecoveryPolicyConfig(**base)


def _toy(n: int, seed: int) -> TensorDict:
    """The target sequence is a deterministic function of the goal: class c = argmax(goal obs),
    tokens ``(c + 3 k) % V`` for ``k < 1 + c % 4``; the observation and goal state are noise."""
    g = torch.Generator().manual_seed(seed)
    c = torch.randint(0, GOBS, (n,), generator=g)
    goal_obs = F.one_hot(c, GOBS).float() * 2 + 0.1 * torch.randn(n, GOBS, generator=g)
    seqs = [[(int(ci) + 3 * k) % V for k in range(1 + int(ci) % 4)] for ci in c]
    tokens, truncated = pad_token_sequences(seqs, V, max_len=L)
    assert not truncated.any()
    return TensorDict({
        "observation": torch.randn(n, OBS, generator=g),
        "recovery_goal": {"observation": goal_obs, "state": torch.randn(n, GSTATE, generator=g)},
        INSTRUCTION_EMBEDDING_KEY: torch.ones(n, INSTR),
        RECOVERY_TOKENS_KEY: tokens,
    }, [n])


class ToyTokenizer:
    """Stand-in tokenizer of the toy task: a sequence of 1-4 tokens is a chunk filled with sum / 10."""

    vocab_size = V

    def decode(self, seqs):
        out = np.stack([np.full((8, 7), sum(s) / 10) for s in seqs]) if seqs else np.zeros((0, 8, 7))
        return out, np.array([1 <= len(s) <= 4 for s in seqs], dtype=bool)


def test_loss_is_masked_token_cross_entropy():
    torch.manual_seed(0)
    pi = RecoveryPolicy(_config())
    td = _toy(12, 0)
    loss = RecoveryLoss(pi)
    out = loss(td)
    tokens = td[RECOVERY_TOKENS_KEY]
    logits = pi(td["observation"], td["recovery_goal", "observation"], td["recovery_goal", "state"],
                td[INSTRUCTION_EMBEDDING_KEY], teacher_forcing_inputs(tokens, V))
    expected = F.cross_entropy(logits.reshape(-1, V + 3), tokens.reshape(-1), ignore_index=V)  # PAD = V
    torch.testing.assert_close(out["loss_recovery"], expected)
    assert out["loss_recovery"].requires_grad and not out["token_accuracy"].requires_grad
    pred = pi.mask_logits(logits).argmax(-1)
    mask = tokens != V
    torch.testing.assert_close(out["token_accuracy"], ((pred == tokens) & mask).sum() / mask.sum())
    assert 0 <= float(out["sequence_accuracy"]) <= 1
    out["loss_recovery"].backward()
    assert pi.head.weight.grad is not None
    assert loss.in_keys == ["observation", ("recovery_goal", "observation"), ("recovery_goal", "state"),
                            INSTRUCTION_EMBEDDING_KEY, RECOVERY_TOKENS_KEY]


def test_label_smoothing_and_no_sequence_accuracy():
    torch.manual_seed(0)
    pi = RecoveryPolicy(_config())
    td = _toy(12, 0)
    plain = RecoveryLoss(pi)(td)["loss_recovery"]
    smoothed = RecoveryLoss(pi, label_smoothing=0.2, sequence_accuracy=False)
    out = smoothed(td)
    assert not torch.allclose(out["loss_recovery"], plain)
    assert "sequence_accuracy" not in out.keys() and smoothed.out_keys == ["loss_recovery", "token_accuracy"]
    with pytest.raises(ValueError):
        RecoveryLoss(pi, label_smoothing=1.0)


def test_set_keys_renames_what_the_loss_reads():
    torch.manual_seed(0)
    loss = RecoveryLoss(RecoveryPolicy(_config()))
    td = _toy(6, 1)
    reference = loss(td)["loss_recovery"]
    loss.set_keys(observation="obs", goal_observation=("memory", "o_g"), goal_state=("memory", "s_g"),
                  instruction="lang", tokens="targets")
    assert loss.in_keys == ["obs", ("memory", "o_g"), ("memory", "s_g"), "lang", "targets"]
    renamed = TensorDict({"obs": td["observation"], "memory": {"o_g": td["recovery_goal", "observation"],
                                                               "s_g": td["recovery_goal", "state"]},
                          "lang": td[INSTRUCTION_EMBEDDING_KEY], "targets": td[RECOVERY_TOKENS_KEY]}, [6])
    torch.testing.assert_close(loss(renamed)["loss_recovery"], reference)
    with pytest.raises(KeyError):
        loss(td)
    loss.set_keys(tokens=None)  # back to the default
    assert loss.tensor_keys.tokens == RECOVERY_TOKENS_KEY
    with pytest.raises(ValueError):
        loss.set_keys(action="a")


def test_no_goal_loss_reads_no_goal_keys():
    torch.manual_seed(0)
    loss = RecoveryLoss(RecoveryPolicy(_config(goal=False, instruction_dim=0)))
    td = _toy(6, 2).exclude("recovery_goal", INSTRUCTION_EMBEDDING_KEY)
    assert loss.in_keys == ["observation", RECOVERY_TOKENS_KEY]
    assert torch.isfinite(loss(td)["loss_recovery"])


def test_toy_training_reaches_the_goal_tokens():
    train, val = _toy(200, 0), _toy(100, 1)
    policy, history = train_recovery_policy(train, val, _config(), epochs=25, batch_size=50, lr=3e-3,
                                            weight_decay=0.0, seed=0, log_every=0)
    first, last = history[0], history[-1]
    assert len(history) == 25 and set(first) >= {"epoch", "train_loss", "train_token_accuracy", "val_loss",
                                                 "val_token_accuracy", "val_sequence_accuracy", "seconds"}
    assert last["train_loss"] < 0.1 * first["train_loss"], history
    assert min(h["val_loss"] for h in history) < 0.1 * first["val_loss"]
    assert max(h["val_token_accuracy"] for h in history) > 0.98 and last["train_token_accuracy"] > 0.95
    assert max(h["val_sequence_accuracy"] for h in history) > 0.95
    assert not policy.training
    torch.testing.assert_close(policy.goal_obs_loc, train["recovery_goal", "observation"].mean(0))
    # greedy decoding reproduces the targets of the training and the held-out examples
    for td in (train, val):
        tokens = policy.generate(td["observation"], td["recovery_goal", "observation"],
                                 td["recovery_goal", "state"], td[INSTRUCTION_EMBEDDING_KEY])
        exact = (tokens == td[RECOVERY_TOKENS_KEY]).all(-1).float().mean()
        assert exact > 0.95, float(exact)
        assert strip_token_sequences(tokens[:5], V) == strip_token_sequences(td[RECOVERY_TOKENS_KEY][:5], V)
    # the evaluation helper: teacher-forced and greedy metrics, chunk error against the raw chunks
    tok = ToyTokenizer()
    val.set("action_chunk", torch.as_tensor(tok.decode(strip_token_sequences(val[RECOVERY_TOKENS_KEY], V))[0],
                                            dtype=torch.float32))
    metrics = evaluate_recovery_policy(policy, tok, val, batch_size=32)
    assert metrics["examples"] == 100 and metrics["greedy_exact"] > 0.95 and metrics["valid_rate"] > 0.95
    assert metrics["chunk_rmse"] < 0.2 and metrics["token_accuracy"] > 0.95 and not policy.training
    assert np.isnan(evaluate_recovery_policy(policy, tok, val.exclude("action_chunk"))["chunk_rmse"])


def test_no_goal_ablation_cannot_solve_the_toy_task():
    train = _toy(200, 0)
    _, history = train_recovery_policy(train, _toy(100, 1), _config(goal=False), epochs=10, batch_size=50,
                                       lr=3e-3, seed=0, log_every=0)
    # the goal is the only signal of the first token (the rest follows from it under teacher forcing)
    assert max(h["val_sequence_accuracy"] for h in history) < 0.4


def test_train_with_renamed_keys_and_bad_tokens():
    td = _toy(40, 0)
    renamed = td.rename_key_(RECOVERY_TOKENS_KEY, "targets")
    policy, history = train_recovery_policy(renamed, None, _config(), epochs=1, batch_size=20,
                                            keys={"tokens": "targets"}, log_every=1)
    assert len(history) == 1 and history[0]["val_loss"] != history[0]["val_loss"]   # NaN without td_val
    bad = _toy(10, 0)
    bad[RECOVERY_TOKENS_KEY][0, 0] = V + 3
    with pytest.raises(ValueError, match="outside"):
        train_recovery_policy(bad, None, _config(), epochs=1)
