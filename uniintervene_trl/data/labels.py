"""Offline targets of the intervention module: NTTG progress, temporal value-risk, trigger labels (one import for all).

* :func:`nttg_labels`: the normalized time-to-go progress label ``v_t = t / (T - 1)`` of a
  successful episode, ``0`` on a failure (Appendix "Progress Labeling").
* :func:`minmax_normalize`, :func:`temporal_value_risk`, :func:`value_history`: the
  temporal value-risk ``R_t`` of Eq. (5) on the per-episode min-max normalized value, and
  the value window ``V_{t-K..t}`` read by the value-history encoder (Eq. 6), normalized
  causally by :func:`running_normalize_history`.
* :func:`mine_trigger_labels`: the three mining rules of Appendix "Temporal Value-Risk
  Trigger" (decline, plateau, abrupt drop), thresholds in :class:`MiningConfig`;
  :func:`label_statistics` summarizes the mined labels.
* :func:`stagnation_ground_truth` and :func:`label_agreement`: what only simulation gives,
  the true stagnation steps (privileged progress stalls, or the operator takes over), and
  the precision/recall of the mined labels against them.

The names live in three modules: :mod:`~uniintervene_trl.data.targets` (NTTG labels,
normalization, TVR target, value history), :mod:`~uniintervene_trl.data.mining` (the mining
rules, their statistics, :func:`add_trigger_targets`) and :mod:`~uniintervene_trl.data.agreement`
(ground truth and label agreement); this module re-exports them.

Conventions (time on the last dimension, numpy or torch in and out, ``V_0`` padding): see
:mod:`~uniintervene_trl.data.targets`.
"""

from __future__ import annotations

from .agreement import LabelAgreement, label_agreement, stagnation_ground_truth
from .mining import (
    MiningConfig,
    MiningRule,
    add_trigger_targets,
    label_statistics,
    mine_trigger_labels,
)
from .targets import (
    DEFAULT_MIN_RANGE,
    minmax_normalize,
    nttg_labels,
    running_minmax,
    running_normalize_history,
    temporal_value_risk,
    value_history,
)

__all__ = [
    "DEFAULT_MIN_RANGE",
    "LabelAgreement",
    "MiningConfig",
    "MiningRule",
    "add_trigger_targets",
    "label_agreement",
    "label_statistics",
    "mine_trigger_labels",
    "minmax_normalize",
    "nttg_labels",
    "running_minmax",
    "running_normalize_history",
    "stagnation_ground_truth",
    "temporal_value_risk",
    "value_history",
]
