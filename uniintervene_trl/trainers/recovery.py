"""Behaviour cloning of the recovery policy ``pi_rec`` (Eq. 8) and its held-out evaluation.

:func:`train_recovery_policy` is the CleanRL-style loop: AdamW over shuffled minibatches,
standardization statistics from the training set, one history row per epoch, the best
validation epoch kept. :func:`evaluate_recovery_policy` reports the teacher-forced loss and
accuracies of :class:`~uniintervene_trl.objectives.recovery.RecoveryLoss` and the quality of
the greedy decodes.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase

from ..modules.recovery_actor import RecoveryActor
from ..modules.recovery_config import RecoveryPolicyConfig
from ..modules.recovery_policy import RecoveryPolicy
from ..objectives.recovery import RecoveryLoss

__all__ = ["evaluate_recovery_policy", "train_recovery_policy"]

logger = logging.getLogger(__name__)


def _iterate(td: TensorDictBase, batch_size: int, generator: torch.Generator | None = None):
    """Minibatches of ``td`` (shuffled with ``generator``, in order without)."""
    n = td.shape[0]
    order = torch.randperm(n, generator=generator) if generator is not None else torch.arange(n)
    for start in range(0, n, batch_size):
        yield td[order[start:start + batch_size]]


def _weight(loss_fn: RecoveryLoss, batch: TensorDictBase) -> int:
    """How much a batch's mean loss counts: its target tokens (FAST), or its rows (continuous heads)."""
    if loss_fn.policy.config.continuous:
        return batch.shape[0]
    return int((batch[loss_fn.tensor_keys.tokens] != loss_fn.policy.pad_id).sum())


@torch.no_grad()
def _evaluate(loss_fn: RecoveryLoss, td: TensorDictBase, batch_size: int, seed: int = 0) -> dict[str, float]:
    """Mean loss / accuracies over ``td``, weighted by target tokens (accuracy of rows by rows).

    A continuous head's loss is weighted by rows; the flow head's noise and timesteps come from a
    generator seeded with ``seed``, so the same weights give the same validation loss.
    """
    loss_fn.policy.eval()
    if loss_fn.policy.config.continuous:
        generator, loss_fn.generator = loss_fn.generator, torch.Generator().manual_seed(seed)
        try:
            total, rows = 0.0, 0
            for batch in _iterate(td, batch_size):
                total += float(loss_fn(batch)["loss_recovery"]) * batch.shape[0]
                rows += batch.shape[0]
        finally:
            loss_fn.generator = generator
        return {"loss": total / max(rows, 1), "token_accuracy": math.nan, "sequence_accuracy": math.nan}
    pad = loss_fn.policy.pad_id
    sums = {"loss": 0.0, "token_accuracy": 0.0, "sequence_accuracy": 0.0}
    tokens_seen, rows_seen = 0, 0
    for batch in _iterate(td, batch_size):
        out = loss_fn(batch)
        n_tok = int((batch[loss_fn.tensor_keys.tokens] != pad).sum())
        sums["loss"] += float(out["loss_recovery"]) * n_tok
        sums["token_accuracy"] += float(out["token_accuracy"]) * n_tok
        if "sequence_accuracy" in out.keys():
            sums["sequence_accuracy"] += float(out["sequence_accuracy"]) * batch.shape[0]
        tokens_seen += n_tok
        rows_seen += batch.shape[0]
    return {"loss": sums["loss"] / max(tokens_seen, 1),
            "token_accuracy": sums["token_accuracy"] / max(tokens_seen, 1),
            "sequence_accuracy": sums["sequence_accuracy"] / max(rows_seen, 1)}


@torch.no_grad()
def evaluate_recovery_policy(policy: RecoveryPolicy, tokenizer: Any, td: TensorDictBase, *, batch_size: int = 256,
                             keys: Mapping[str, NestedKey] | None = None,
                             chunk_key: NestedKey | None = "action_chunk", constrained: bool = True,
                             seed: int = 0) -> dict[str, float]:
    """Teacher-forced and greedy-decoding quality of ``pi_rec`` on examples ``td`` (batch ``[N]``).

    Args:
        policy: the recovery policy.
        tokenizer: the fitted tokenizer (decodes the greedy tokens, see :class:`RecoveryActor`;
            ``None`` for a continuous head).
        td: examples with the :class:`RecoveryLoss` keys (default names or ``keys``).
        batch_size: evaluation minibatch size.
        keys: :meth:`RecoveryLoss.set_keys` arguments.
        chunk_key: the raw target chunks ``[N, H, D]``, if ``td`` has them (for ``chunk_rmse``).
        constrained: decode with the tokenizer's coefficient budget, as :class:`RecoveryActor`
            does by default (valid by construction); ``False``: plain greedy decoding.
        seed: seed of the flow head's noise.

    Returns:
        ``loss``, ``token_accuracy``, ``sequence_accuracy`` (teacher-forced, Eq. 8; ``nan``
        for a continuous head), ``greedy_exact`` (fraction of greedy token rows equal to the
        target rows; ``nan`` for a continuous head), ``valid_rate`` (fraction of chunks that
        are well-formed), ``unconstrained_valid_rate`` (FAST: the same without the budget),
        ``chunk_rmse`` (RMSE of the chunks against ``chunk_key`` over the finite rows; ``nan``
        without ``chunk_key`` in ``td``) and ``examples``.
    """
    loss_fn = RecoveryLoss(policy)
    if keys:
        loss_fn.set_keys(**keys)
    tk = loss_fn.tensor_keys
    continuous = policy.config.continuous
    if continuous:
        chunk_key = tk.chunk if chunk_key is None else chunk_key
    has_chunks = chunk_key is not None and chunk_key in td.keys(True)
    td = td.select(*loss_fn.in_keys, *([chunk_key] if has_chunks and chunk_key not in loss_fn.in_keys else []))
    was_training = policy.training
    metrics: dict[str, float] = dict(_evaluate(loss_fn, td, batch_size, seed))
    actor = RecoveryActor(policy, tokenizer, constrained=constrained)
    plain = None if continuous or actor.budget is None else RecoveryActor(policy, tokenizer, constrained=False)
    exact = valid = plain_valid = sq_err = 0.0
    n_err = 0
    generator = torch.Generator().manual_seed(seed)
    for batch in _iterate(td, batch_size):
        inputs = loss_fn.policy_inputs(batch)
        if continuous:
            chunk = policy.predict_chunk(*inputs, generator=generator).float()
            ok = torch.isfinite(chunk).flatten(1).all(-1)
        else:
            tokens = policy.generate(*inputs, budget=actor.budget)
            exact += float((tokens == batch[tk.tokens]).all(-1).sum())
            chunk, ok = actor.decode_tokens(tokens)
            if plain is not None:
                plain_valid += float(plain.decode_tokens(policy.generate(*inputs))[1].sum())
        valid += float(ok.sum())
        if has_chunks:
            err = (chunk - batch[chunk_key].to(chunk.dtype)).pow(2)
            finite = torch.isfinite(err).flatten(1).all(-1)
            sq_err += float(err[finite].sum())
            n_err += int(err[finite].numel())
    n = max(td.shape[0], 1)
    metrics.update(greedy_exact=math.nan if continuous else exact / n, valid_rate=valid / n,
                   unconstrained_valid_rate=plain_valid / n if plain is not None else valid / n,
                   chunk_rmse=math.sqrt(sq_err / n_err) if n_err else math.nan, examples=float(td.shape[0]))
    policy.train(was_training)
    return metrics


def train_recovery_policy(td_train: TensorDictBase, td_val: TensorDictBase | None,
                          policy_config: RecoveryPolicyConfig, *, epochs: int = 30, batch_size: int = 64,
                          lr: float = 1e-4, weight_decay: float = 0.01, seed: int = 0, log_every: int = 1,
                          label_smoothing: float = 0.0, grad_clip: float | None = 1.0,
                          keys: Mapping[str, NestedKey] | None = None, keep_best: bool = True,
                          device: str | torch.device = "cpu") -> tuple[RecoveryPolicy, list[dict]]:
    """Behaviour-clone ``pi_rec`` on (observation, goal, instruction, tokens) examples (Eq. 8).

    With a continuous head (``policy_config.head`` ``"l1"`` / ``"flow"``) the examples hold the
    raw target chunks (``action_chunk``) instead of tokens, the action standardization is fitted
    on them too, and losses are averaged over rows. Examples carrying ``sample_weight``
    (:class:`RecoveryLoss`'s ``weight`` key) are weighted by it in training and validation.

    AdamW (paper: head LR 1e-4, 30 epochs) over shuffled minibatches of ``td_train``; the
    observation / goal standardizations are the per-dimension mean / std of ``td_train``.
    With ``td_val`` and ``keep_best``, the weights of the epoch with the lowest validation
    loss are restored at the end.

    Args:
        td_train: examples, batch shape ``[N]``, holding the keys of :class:`RecoveryLoss`
            (default names or ``keys``); the tokens are target rows ``[N, L]``.
        td_val: validation examples (same keys) or ``None``.
        policy_config: the architecture (its ``vocab_size`` must match the token rows).
        epochs: passes over ``td_train``.
        batch_size: minibatch size.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay (0.01, PyTorch's default).
        seed: seed of the initialization and the shuffling.
        log_every: log a line every ``log_every`` epochs (0: never).
        label_smoothing: of the cross-entropy (:class:`RecoveryLoss`).
        grad_clip: max gradient norm (``None``: no clipping).
        keys: :meth:`RecoveryLoss.set_keys` arguments, e.g. ``{"tokens": "targets"}``.
        keep_best: restore the best-validation weights (with ``td_val``).
        device: training device.

    Returns:
        ``(policy in eval mode on device, history)``; one history dict per epoch with
        ``epoch``, ``train_loss``, ``train_token_accuracy``, ``val_loss``,
        ``val_token_accuracy``, ``val_sequence_accuracy`` (``nan`` without ``td_val``) and
        ``seconds``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from uniintervene_trl.modules.recovery_tokens import pad_token_sequences
        >>> tokens, _ = pad_token_sequences([[i % 5, 1] for i in range(32)], vocab_size=5, max_len=4)
        >>> td = TensorDict({"observation": torch.randn(32, 3), "recovery_tokens": tokens}, [32])
        >>> cfg = RecoveryPolicyConfig(obs_dim=3, goal=False, vocab_size=5, max_len=4, width=16, ff_dim=32,
        ...                            context_hidden=(16,))
        >>> policy, history = train_recovery_policy(td, None, cfg, epochs=2, batch_size=16, log_every=0)
        >>> len(history), sorted(history[0])[:3]
        (2, ['epoch', 'seconds', 'train_loss'])
    """
    if td_train.batch_dims != 1:
        raise ValueError(f"td_train must have one batch dimension, got {td_train.batch_size}")
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    policy = RecoveryPolicy(policy_config).to(device)
    loss_fn = RecoveryLoss(policy, label_smoothing=label_smoothing)
    if keys:
        loss_fn.set_keys(**keys)
    tk = loss_fn.tensor_keys

    def prepare(td: TensorDictBase) -> TensorDictBase:
        weighted = tk.weight in td.keys(True)
        td = td.select(*loss_fn.in_keys, *([tk.weight] if weighted else [])).to(device)
        if policy_config.continuous:
            chunk = td[tk.chunk]
            h, d = policy_config.horizon, policy_config.action_dim
            if chunk.ndim != 3 or tuple(chunk.shape[1:]) != (h, d) or not bool(torch.isfinite(chunk).all()):
                raise ValueError(f"target chunks ({tk.chunk!r}) must be finite [N, {h}, {d}], got "
                                 f"{tuple(chunk.shape)}")
            return td
        tokens = td[tk.tokens]
        if tokens.dtype != torch.long or tokens.ndim != 2 or tokens.shape[-1] > policy_config.max_len:
            raise ValueError(f"tokens must be int64 [N, L<= {policy_config.max_len}], got {tokens.dtype} "
                             f"{tuple(tokens.shape)}")
        if bool((tokens < 0).any()) or bool((tokens >= policy.num_classes).any()):
            raise ValueError(f"token ids outside [0, {policy.num_classes}): were the rows padded with "
                             f"vocab_size={policy_config.vocab_size}?")
        return td

    train = prepare(td_train)
    val = prepare(td_val) if td_val is not None else None
    policy.fit_normalization(train[tk.observation],
                             train[tk.goal_observation] if policy_config.goal else None,
                             train[tk.goal_state] if policy_config.goal else None,
                             actions=train[tk.chunk] if policy_config.continuous else None)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=lr, weight_decay=weight_decay)
    history: list[dict] = []
    best_loss, best_state = math.inf, None
    t0 = time.perf_counter()
    for epoch in range(epochs):
        policy.train()
        loss_sum, acc_sum, tok_sum = 0.0, 0.0, 0
        for batch in _iterate(train, batch_size, gen):
            out = loss_fn(batch)
            optimizer.zero_grad(set_to_none=True)
            out["loss_recovery"].backward()
            if grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(policy.parameters(), grad_clip)
            optimizer.step()
            n_tok = _weight(loss_fn, batch)
            loss_sum += float(out["loss_recovery"].detach()) * n_tok
            acc_sum += float(out["token_accuracy"]) * n_tok if "token_accuracy" in out.keys() else math.nan
            tok_sum += n_tok
        row: dict[str, float] = {"epoch": epoch, "train_loss": loss_sum / max(tok_sum, 1),
                                 "train_token_accuracy": acc_sum / max(tok_sum, 1)}
        if val is not None:
            metrics = _evaluate(loss_fn, val, max(batch_size, 256))
            row.update(val_loss=metrics["loss"], val_token_accuracy=metrics["token_accuracy"],
                       val_sequence_accuracy=metrics["sequence_accuracy"])
            if keep_best and metrics["loss"] < best_loss:
                best_loss, best_state = metrics["loss"], copy.deepcopy(policy.state_dict())
        else:
            row.update(val_loss=math.nan, val_token_accuracy=math.nan, val_sequence_accuracy=math.nan)
        row["seconds"] = time.perf_counter() - t0
        history.append(row)
        if log_every and (epoch + 1) % log_every == 0:
            logger.info("recovery epoch %d: train loss %.4f acc %.3f | val loss %.4f acc %.3f seq %.3f",
                        epoch, row["train_loss"], row["train_token_accuracy"], row["val_loss"],
                        row["val_token_accuracy"], row["val_sequence_accuracy"])
    if best_state is not None:
        policy.load_state_dict(best_state)
    return policy.eval(), history
