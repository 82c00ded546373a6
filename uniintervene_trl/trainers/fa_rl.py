"""Training of the FA-RL baseline: the failure predictor and the chunk regressor (paper Appendix "Baseline Implementation Details").

Data (:func:`build_fa_rl_data`), from a :class:`~uniintervene_trl.data.RolloutDataset` (generated
rollouts and / or HIL-SERL training logs) labelled by
:func:`~uniintervene_trl.data.failure_events.label_failure_events` (sim replay):

* **predictor rows**: every step of every labelled episode: ``observation`` ``o_t``,
  ``previous_observation`` ``o_{t-1}`` (``o_0`` at ``t = 0``, as online), ``value_history``
  (the frozen proxy value's ``V_{t-K..t}``, left-padded with ``V_0`` and normalized by the
  causal running min / max exactly as online: built by
  :func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data`, i.e.
  :func:`~uniintervene_trl.data.targets.running_normalize_history`) and ``failure_label``
  (a failure event starts within the next ``horizon = 40`` steps);
* **recovery rows**: ``o_t`` and the chunk of the next ``H = 8`` executed actions (clipped to
  ``[-1, 1]``; ``chunk_mask`` drops the steps past the episode's end) at the steps that are
  either inside a failure look-ahead window (label positive, or the failure flag holding) or
  a human takeover (``intervener == 2`` in HIL-SERL logs: the operator's corrective actions)
  **and** from which the episode recovers: the privileged progress rises by at least
  ``recovery_rise = 0.2`` above ``progress(o_t)`` within ``horizon`` steps. With fewer than
  ``min_recovery_rows`` such training rows (a task whose logs have almost no failure events),
  every step with such a rise is used instead (recorded as ``recovery_fallback``).

The split is the dataset's episode-level 80/10/10 split (:class:`~uniintervene_trl.data.SplitConfig`).
:func:`train_fa_rl` trains both networks with Adam on random minibatches, keeps the
weights with the best validation loss, and reports per split the Int. F1 / precision / recall
of ``score >= 0.5`` against the labels (:func:`~uniintervene_trl.metrics.binary_scores`),
the label positive rate, and the regressor's Huber loss and RMSE.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from .._keys import OBSERVATION_KEY, RECOVERY_CHUNK_KEY
from ..data.critic_targets import TargetConfig, prepare_intervention_data
from ..data.failure_events import FAILURE_LABEL_KEY, FAILURE_LOOKAHEAD, FailureEvents
from ..data.rollouts import RolloutDataset
from ..metrics import binary_scores
from ..modules.fa_rl import PREVIOUS_OBSERVATION_KEY, ChunkRegressor, FailurePredictor
from ..modules.intervention import VALUE_HISTORY_KEY
from ..objectives.fa_rl import ChunkRegressionLoss, FailurePredictionLoss

logger = logging.getLogger(__name__)

__all__ = ["FARLConfig", "FARLResult", "build_fa_rl_data", "evaluate_fa_rl", "train_fa_rl"]

_SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class FARLConfig:
    """Hyperparameters of the FA-RL baseline.

    Args:
        horizon: the failure look-ahead of the labels and the recovery window (paper: 40).
        recovery_rise: the progress rise that counts as a recovery (paper's "recovery bonus": 0.2).
        history_len: ``K`` of the value window (``K + 1`` values; online 8).
        chunk_size: ``H`` (paper: 8).
        value_dim: the value window's projection (paper: 32).
        predictor_hidden, recovery_hidden: the MLPs' hidden sizes.
        predictor_steps, recovery_steps: gradient steps.
        batch_size: minibatch size.
        lr, weight_decay: AdamW.
        pos_weight: BCE ``pos_weight``: ``"balanced"`` (negatives / positives of the training
            split), a number, or ``None`` (1).
        huber_delta: the Huber threshold.
        human_recovery: human takeover steps (``intervener == 2``) are recovery candidates.
        min_recovery_rows: fall back to every recovering step below this many training rows.
        eval_every: validation (and best-weights selection) period in steps.
        threshold: the trigger threshold of the reported scores (paper: 0.5).
        seed: the seed of initialization and minibatches.
    """

    horizon: int = FAILURE_LOOKAHEAD
    recovery_rise: float = 0.2
    history_len: int = 8
    chunk_size: int = 8
    value_dim: int = 32
    predictor_hidden: tuple[int, ...] = (256, 256)
    recovery_hidden: tuple[int, ...] = (256, 256)
    predictor_steps: int = 3000
    recovery_steps: int = 3000
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    pos_weight: str | float | None = "balanced"
    huber_delta: float = 1.0
    human_recovery: bool = True
    min_recovery_rows: int = 64
    eval_every: int = 50
    threshold: float = 0.5
    seed: int = 0


@dataclass
class FARLResult:
    """What :func:`train_fa_rl` returns: the trained networks (eval mode) and the metrics."""

    predictor: FailurePredictor
    recovery: ChunkRegressor
    metrics: dict[str, Any] = field(default_factory=dict)


def _progress_of_obs(ep: TensorDictBase) -> np.ndarray:
    """``progress(o_t)`` per step: the logged progress after ``a_{t-1}`` (the first one at ``t = 0``)."""
    p = ep.get(("next", "progress")).reshape(-1).float().numpy()
    return np.concatenate([p[:1], p[:-1]])


def _recovers(ep: TensorDictBase, horizon: int, rise: float) -> np.ndarray:
    nxt = ep.get(("next", "progress")).reshape(-1).float().numpy()
    now = _progress_of_obs(ep)
    T = nxt.shape[0]
    best = np.array([nxt[t:min(T, t + horizon)].max() for t in range(T)])
    success = ep.get(("next", "success")).reshape(-1).numpy().astype(bool)
    won = np.array([success[t:min(T, t + horizon)].any() for t in range(T)])
    return (best - now >= rise) | won


def _chunks(actions: torch.Tensor, steps: np.ndarray, H: int) -> tuple[torch.Tensor, torch.Tensor]:
    T = actions.shape[0]
    idx = torch.as_tensor(steps, dtype=torch.long)[:, None] + torch.arange(H)[None]
    mask = idx < T
    chunk = actions[idx.clamp_max(T - 1)].clamp(-1.0, 1.0)
    return chunk, mask


def build_fa_rl_data(dataset: RolloutDataset, events: FailureEvents, value_net: nn.Module | None,
                     config: FARLConfig | None = None) -> dict[str, dict[str, Any]]:
    """The predictor and recovery rows of each split (see the module docstring).

    Args:
        dataset: the logged episodes (one task, state mode, no instruction conditioning).
        events: their replayed failure flags and labels (skipped episodes are left out).
        value_net: the frozen proxy value (``None``: zero value windows, an ablation / tests).
        config: the hyperparameters.

    Returns:
        per split, ``{"predictor": TensorDict | None, "recovery": TensorDict | None,
        "recovery_fallback": bool}``.
    """
    cfg = config or FARLConfig()
    if value_net is not None and getattr(value_net, "hparams", {}).get("instruction_dim", 0):
        raise ValueError("FA-RL's value window supports proxy values without instruction conditioning only")
    out: dict[str, dict[str, Any]] = {}
    for split in _SPLITS:
        ids = [i for i in dataset.episode_ids(split) if i in events.labels]
        eps = [dataset._episodes[i].to_tensordict() for i in ids]
        pred_rows, rec_rows, fallback_rows = [], [], []
        if eps:
            if value_net is not None:
                prepared = prepare_intervention_data(eps, value_net, obs_keys=(OBSERVATION_KEY,),
                                                     config=TargetConfig(history_len=cfg.history_len))
                hist = prepared.get(VALUE_HISTORY_KEY).split([int(e.shape[0]) for e in eps], 0)
            else:
                hist = [torch.zeros(int(e.shape[0]), cfg.history_len + 1) for e in eps]
        for i, ep, h in zip(ids, eps, hist if eps else []):
            T = int(ep.shape[0])
            obs = ep.get(OBSERVATION_KEY).float()
            label = torch.as_tensor(events.labels[i]).reshape(T, 1)
            failure = np.asarray(events.failure[i], dtype=bool)
            pred_rows.append(TensorDict({
                OBSERVATION_KEY: obs, PREVIOUS_OBSERVATION_KEY: torch.cat([obs[:1], obs[:-1]], 0),
                VALUE_HISTORY_KEY: h.float(), FAILURE_LABEL_KEY: label}, [T]))
            recovers = _recovers(ep, cfg.horizon, cfg.recovery_rise)
            window = events.labels[i] | np.concatenate([[False], failure[:-1]])  # o_t in a failure
            if cfg.human_recovery and "intervener" in ep.keys():
                window = window | (ep.get("intervener").reshape(-1).numpy() == 2)
            actions = ep.get("action").float()
            for rows, sel in ((rec_rows, window & recovers), (fallback_rows, recovers)):
                steps = np.flatnonzero(sel)
                if steps.size:
                    chunk, mask = _chunks(actions, steps, cfg.chunk_size)
                    rows.append(TensorDict({OBSERVATION_KEY: obs[steps], RECOVERY_CHUNK_KEY: chunk,
                                            "chunk_mask": mask}, [steps.size]))
        rec = torch.cat(rec_rows, 0) if rec_rows else None
        out[split] = {"predictor": torch.cat(pred_rows, 0) if pred_rows else None, "recovery": rec,
                      "fallback": torch.cat(fallback_rows, 0) if fallback_rows else None}
    n_train = 0 if out["train"]["recovery"] is None else out["train"]["recovery"].shape[0]
    use_fallback = n_train < cfg.min_recovery_rows and out["train"]["fallback"] is not None
    if use_fallback:
        logger.warning("only %d recovery rows in the failure windows; using every recovering step", n_train)
    for split in _SPLITS:
        fb = out[split].pop("fallback")
        if use_fallback:
            out[split]["recovery"] = fb
        out[split]["recovery_fallback"] = use_fallback
    return out


@torch.no_grad()
def evaluate_fa_rl(predictor: FailurePredictor, recovery: ChunkRegressor, data: Mapping[str, Any],
                   config: FARLConfig | None = None) -> dict[str, float]:
    """Int. F1 / precision / recall of ``score >= threshold``, positive rates, and the regressor's Huber / RMSE on one split."""
    cfg = config or FARLConfig()
    out: dict[str, float] = {}
    p, r = data.get("predictor"), data.get("recovery")
    if p is not None and p.shape[0]:
        was = predictor.training
        predictor.eval()
        logits = torch.cat([predictor(b[OBSERVATION_KEY], b[PREVIOUS_OBSERVATION_KEY], b[VALUE_HISTORY_KEY])
                            for b in p.split(8192)], 0)
        predictor.train(was)
        score = torch.sigmoid(logits).reshape(-1).numpy()
        y = p.get(FAILURE_LABEL_KEY).reshape(-1).numpy().astype(bool)
        s = binary_scores(score, y, cfg.threshold)
        bce = float(nn.functional.binary_cross_entropy_with_logits(logits.reshape(-1), torch.as_tensor(y).float()))
        out.update({"f1": s["f1"], "precision": s["precision"], "recall": s["recall"], "bce": bce,
                    "steps": int(y.size), "positive_rate": float(y.mean()),
                    "predicted_rate": float((score >= cfg.threshold).mean())})
    if r is not None and r.shape[0]:
        was = recovery.training
        recovery.eval()
        loss = ChunkRegressionLoss(recovery, delta=cfg.huber_delta)(r)
        recovery.train(was)
        out.update({"huber": float(loss["loss_chunk"]), "rmse": float(loss["rmse"]),
                    "recovery_rows": int(r.shape[0])})
    return out


def _fit(loss_fn: nn.Module, net: nn.Module, train: TensorDictBase, val: TensorDictBase | None, steps: int,
         cfg: FARLConfig, key: str, g: torch.Generator) -> dict[str, Any]:
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    best, best_loss, curve = None, float("inf"), []
    n = train.shape[0]
    for step in range(1, steps + 1):
        idx = torch.randint(0, n, (min(cfg.batch_size, n),), generator=g)
        loss = loss_fn(train[idx])[key]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % cfg.eval_every == 0 or step == steps:
            with torch.no_grad():
                net.eval()
                ref = val if val is not None and val.shape[0] else train
                v = float(torch.stack([loss_fn(b)[key] * b.shape[0] for b in ref.split(8192)]).sum() / ref.shape[0])
                net.train()
            curve.append({"step": step, "train": float(loss.detach()), "val": v})
            if v < best_loss:
                best_loss, best = v, copy.deepcopy(net.state_dict())
    if best is not None:
        net.load_state_dict(best)
    return {"curve": curve, "best_val": best_loss}


def train_fa_rl(data: Mapping[str, Mapping[str, Any]], config: FARLConfig | None = None) -> FARLResult:
    """Train the failure predictor and the chunk regressor on :func:`build_fa_rl_data`'s rows.

    Args:
        data: per split, the predictor and recovery rows.
        config: the hyperparameters.

    Returns:
        the trained networks (eval mode, best-validation weights) and ``metrics``: per split
        (``train`` / ``val`` / ``test``) the :func:`evaluate_fa_rl` numbers, the loss curves,
        ``pos_weight``, ``recovery_fallback`` and the training seconds.

    Examples:
        >>> from tensordict import TensorDict
        >>> n = 64
        >>> o = torch.randn(n, 3)
        >>> pred = TensorDict({"observation": o, "previous_observation": o, "value_history": torch.zeros(n, 9),
        ...                    "failure_label": (o[:, :1] > 0)}, [n])
        >>> rec = TensorDict({"observation": o, "recovery_chunk": torch.zeros(n, 8, 7)}, [n])
        >>> split = {"predictor": pred, "recovery": rec, "recovery_fallback": False}
        >>> cfg = FARLConfig(predictor_hidden=(16,), recovery_hidden=(16,), predictor_steps=50, recovery_steps=20)
        >>> res = train_fa_rl({"train": split, "val": split, "test": split}, cfg)
        >>> res.metrics["val"]["f1"] > 0.8
        True
    """
    cfg = config or FARLConfig()
    torch.manual_seed(cfg.seed)
    g = torch.Generator().manual_seed(cfg.seed)
    train = data["train"]
    ptrain, rtrain = train.get("predictor"), train.get("recovery")
    if ptrain is None or not ptrain.shape[0]:
        raise ValueError("no training rows for the failure predictor (no labelled training episodes)")
    obs_dim = ptrain.get(OBSERVATION_KEY).shape[-1]
    action_dim = 7 if rtrain is None else rtrain.get(RECOVERY_CHUNK_KEY).shape[-1]
    predictor = FailurePredictor(obs_dim, cfg.history_len, cfg.value_dim, cfg.predictor_hidden)
    recovery = ChunkRegressor(obs_dim, cfg.chunk_size, action_dim, cfg.recovery_hidden)
    predictor.fit_normalization(ptrain.get(OBSERVATION_KEY))
    recovery.fit_normalization(ptrain.get(OBSERVATION_KEY) if rtrain is None else rtrain.get(OBSERVATION_KEY))
    y = ptrain.get(FAILURE_LABEL_KEY).reshape(-1).float()
    pos = float(y.sum())
    if cfg.pos_weight == "balanced":
        pos_weight = float((y.numel() - pos) / pos) if pos else None
    elif isinstance(cfg.pos_weight, str):
        raise ValueError(f"pos_weight must be 'balanced', a number or None, got {cfg.pos_weight!r}")
    else:
        pos_weight = cfg.pos_weight
    metrics: dict[str, Any] = {"config": asdict(cfg), "pos_weight": pos_weight,
                               "recovery_fallback": bool(train.get("recovery_fallback", False))}
    t0 = time.perf_counter()
    pval = data.get("val", {}).get("predictor")
    metrics["predictor_fit"] = _fit(FailurePredictionLoss(predictor, pos_weight=pos_weight), predictor,
                                    ptrain, pval, cfg.predictor_steps, cfg, "loss_failure", g)
    metrics["predictor_seconds"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    if rtrain is not None and rtrain.shape[0]:
        metrics["recovery_fit"] = _fit(ChunkRegressionLoss(recovery, delta=cfg.huber_delta), recovery,
                                       rtrain, data.get("val", {}).get("recovery"), cfg.recovery_steps, cfg,
                                       "loss_chunk", g)
    else:
        logger.warning("no recovery rows: the chunk regressor stays untrained")
    metrics["recovery_seconds"] = time.perf_counter() - t1
    metrics["train_seconds"] = time.perf_counter() - t0
    predictor.eval()
    recovery.eval()
    for split in _SPLITS:
        if split in data:
            metrics[split] = evaluate_fa_rl(predictor, recovery, data[split], cfg)
    return FARLResult(predictor, recovery, metrics)
