"""Offline metrics of the intervention module on prepared steps: trigger-label quality and the online scores.

* :func:`trigger_label_report`: statistics of the mined trigger labels and their agreement
  with the true stagnation (simulation only).
* :func:`intervention_metrics`: F1 / precision / recall, AUROC and trigger timing of both
  candidate online scores, the Q-loss (Eq. 4) and the chosen score, from the module's
  predictions (:func:`~uniintervene_trl.trainers.intervention.evaluate_intervention` runs the
  module and adds the loss terms).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase

from .._keys import INTERVENER_KEY
from ..data.agreement import label_agreement, stagnation_ground_truth
from ..data.critic_targets import INTERVENTION_TARGET_KEYS
from ..data.mining import label_statistics
from ..data.rollouts import PERTURBATION_KEY
from ..modules.intervention import INTERVENTION_OUT_KEYS
from .scores import auroc, binary_scores, choose_online_score, q_loss, trigger_timing

__all__ = ["SCORE_KEYS", "intervention_metrics", "trigger_label_report"]

#: where :func:`intervention_metrics` reads the targets and the module's outputs, by the role
#: names of :class:`~uniintervene_trl.objectives.intervention.InterventionLoss`'s ``set_keys``
SCORE_KEYS: dict[str, NestedKey] = {
    "trigger_label": INTERVENTION_TARGET_KEYS["label"],
    "q_target": INTERVENTION_TARGET_KEYS["q"],
    "q_heads": INTERVENTION_OUT_KEYS["q_heads"],
    "risk": INTERVENTION_OUT_KEYS["risk"],
    "trigger_score": INTERVENTION_OUT_KEYS["trigger_score"],
}


def _episode_slices(data: TensorDictBase) -> list[np.ndarray]:
    """Row indices of each episode of prepared steps (consecutive ``episode_id`` runs; one episode without it)."""
    n = data.shape[0]
    ep = data["episode_id"].reshape(-1).numpy() if "episode_id" in data.keys() else np.zeros(n, dtype=np.int64)
    return np.split(np.arange(n), np.flatnonzero(np.diff(ep)) + 1)


def _true_stagnation(episode: TensorDictBase, window: int, min_rise: float) -> np.ndarray:
    """:func:`~uniintervene_trl.data.labels.stagnation_ground_truth` of one prepared episode (all False without progress)."""
    if "progress" not in episode.keys():
        return np.zeros(episode.shape[0], dtype=bool)
    keys = episode.keys()
    return stagnation_ground_truth(
        episode["progress"].reshape(-1).numpy(),
        episode[INTERVENER_KEY].reshape(-1).numpy() if INTERVENER_KEY in keys else None,
        window, min_rise, done=episode["done"].reshape(-1).numpy() if "done" in keys else None)


def trigger_label_report(data: TensorDictBase, *, stagnation_window: int = 8,
                         stagnation_min_rise: float = 0.02) -> dict[str, Any]:
    """Mined-label statistics of prepared steps and their agreement with the true stagnation.

    The truth (simulation only) is :func:`~uniintervene_trl.data.labels.stagnation_ground_truth`:
    privileged progress rising less than ``stagnation_min_rise`` over ``stagnation_window``
    steps, or a human takeover.

    Returns:
        ``{"statistics"`` (:func:`~uniintervene_trl.data.labels.label_statistics`),
        ``"true_stagnation_rate"``, ``"agreement"`` and ``"agreement_tol2"`` (precision,
        recall, F1 step-wise and with a 2-step tolerance)``}``.

    Examples:
        >>> from uniintervene_trl.data.critic_targets import prepare_intervention_data
        >>> from uniintervene_trl.data.rollouts import _toy_episodes
        >>> data = prepare_intervention_data(_toy_episodes([12, 10], [True, False])[0],
        ...                                  lambda o: o[:, :1] / 12, lambda o: o)
        >>> sorted(trigger_label_report(data))
        ['agreement', 'agreement_tol2', 'statistics', 'true_stagnation_rate']
    """
    splits = _episode_slices(data)
    rules = data["trigger_rule"].reshape(-1).numpy()
    rules = [rules[i] for i in splits]
    mined = [r != 0 for r in rules]
    truth = [_true_stagnation(data[torch.as_tensor(i)], stagnation_window, stagnation_min_rise) for i in splits]
    return {"statistics": label_statistics(rules), "true_stagnation_rate": float(np.concatenate(truth).mean()),
            "agreement": label_agreement(mined, truth)._asdict(),
            "agreement_tol2": label_agreement(mined, truth, tolerance=2)._asdict()}


def intervention_metrics(
    pred: TensorDictBase,
    data: TensorDictBase,
    *,
    tau: float = 0.5,
    beta: float = 1.0,
    stagnation_window: int = 8,
    stagnation_min_rise: float = 0.02,
    grace: int = 20,
    keys: Mapping[str, NestedKey] | None = None,
) -> dict[str, Any]:
    """Offline metrics of the module's predictions on prepared steps (Table 2's offline columns and more).

    Both candidate online scores are evaluated: ``"risk"`` = ``sigmoid(R_hat)`` and
    ``"trigger"`` = the trigger head's probability; for each: F1 / precision / recall at
    ``tau`` against the mined labels, AUROC, and the trigger timing
    (:func:`~uniintervene_trl.metrics.trigger_timing`) with stall events from the injected
    ``perturbation`` key when present (else from
    :func:`~uniintervene_trl.data.labels.stagnation_ground_truth`) and productive steps =
    neither perturbed, nor truly stagnating, nor human-controlled. Also the Q-loss (Eq. 4,
    ``nan`` without a Q head). ``chosen_score`` is the score with the better F1
    (:func:`~uniintervene_trl.metrics.choose_online_score`).

    Args:
        pred: the module's outputs on every step of ``data``, in order.
        data: prepared steps (:func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data`;
            episodes in order).
        tau: the online threshold ``tau_int``.
        beta: the Smooth-L1 transition of the Q-loss.
        stagnation_window: window of the true stagnation (without ``perturbation``).
        stagnation_min_rise: minimal progress rise of the true stagnation.
        grace: trigger-timing grace steps.
        keys: where the targets and outputs are, by role (:data:`SCORE_KEYS`, the names of
            :meth:`~uniintervene_trl.objectives.intervention.InterventionLoss.set_keys`).

    Returns:
        ``{"steps", "positive_rate", "q_loss", "scores": {"risk", "trigger"}, "chosen_score"}``.

    Examples:
        >>> from tensordict import TensorDict
        >>> pred = TensorDict({"risk": torch.tensor([[2.0], [-2.0]]), "trigger_score": torch.tensor([[0.9], [0.1]])}, [2])
        >>> data = TensorDict({"trigger_label": torch.tensor([[1.0], [0.0]])}, [2])
        >>> m = intervention_metrics(pred, data)
        >>> m["scores"]["risk"]["f1"], m["chosen_score"], m["q_loss"]
        (1.0, 'risk', nan)
    """
    unknown = set(keys or {}) - set(SCORE_KEYS)
    if unknown:
        raise ValueError(f"unknown score keys {sorted(unknown)}; expected some of {sorted(SCORE_KEYS)}")
    key = {**SCORE_KEYS, **(keys or {})}
    n = data.shape[0]
    labels = data[key["trigger_label"]].reshape(-1).numpy() > 0.5
    result: dict[str, Any] = {
        "steps": n, "positive_rate": float(labels.mean()) if n else float("nan"),
        "q_loss": q_loss(pred[key["q_heads"]].numpy(), data[key["q_target"]].numpy(), beta)
        if key["q_heads"] in pred.keys(True, True) else float("nan"),
    }
    candidates = {"risk": torch.sigmoid(pred[key["risk"]]).reshape(-1).numpy(),
                  "trigger": pred[key["trigger_score"]].reshape(-1).numpy()}
    splits = _episode_slices(data)
    stalled, productive = [], []
    for idx in splits:
        sub = data[torch.as_tensor(idx)]
        truth = _true_stagnation(sub, stagnation_window, stagnation_min_rise)
        if PERTURBATION_KEY in sub.keys():
            pert = sub[PERTURBATION_KEY].reshape(-1).numpy() != 0
            stalled.append(pert)
            productive.append(~pert & ~truth)
        else:
            stalled.append(truth)
            productive.append(~truth)
    scores = {}
    for name, s in candidates.items():
        r = binary_scores(s, labels, tau)
        r["auroc"] = auroc(s, labels)
        r["timing"] = trigger_timing([s[idx] >= tau for idx in splits], stalled, productive, grace=grace)
        scores[name] = r
    result["scores"] = scores
    result["chosen_score"] = choose_online_score({k: v["f1"] for k, v in scores.items()})
    return result
