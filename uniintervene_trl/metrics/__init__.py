"""Metrics: the paper's protocol (SR / IR, Table 1), the critics' offline scores, value quality, the critic table.

* :mod:`~uniintervene_trl.metrics.protocol`: :func:`intervention_rate`, :func:`aggregate_runs`,
  :func:`load_results`, :func:`format_table1`, :data:`PAPER_TABLE1`;
* :mod:`~uniintervene_trl.metrics.scores`: :func:`binary_scores`, :func:`auroc`,
  :func:`q_loss`, :func:`trigger_timing`, :func:`choose_online_score`, :func:`spearman`;
* :mod:`~uniintervene_trl.metrics.agentic`: :func:`chunk_outcomes` (online autonomous recovery), :func:`takeover_reasons`;
* :mod:`~uniintervene_trl.metrics.critic_table`: :func:`format_critic_table`, :data:`PAPER_TABLE2`;
* :mod:`~uniintervene_trl.metrics.value`: ``episode_values``, ``value_quality`` (the proxy
  value's quality report);
* :mod:`~uniintervene_trl.metrics.intervention`: ``intervention_metrics``,
  ``trigger_label_report`` (the intervention module's offline metrics).

The first four need numpy only and are imported here; the last two (torch, the networks)
are resolved on first access, so the light table code (:mod:`uniintervene_trl.tables`) does
not import torch.
"""

from __future__ import annotations

from .._utils import lazy_names
from .agentic import (
    TAKEOVER_REASONS,
    chunk_outcomes,
    takeover_reasons,
    takeover_sources,
    trigger_delays,
)
from .critic_table import PAPER_TABLE2, format_critic_table
from .protocol import (
    METHOD_NAMES,
    PAPER_TABLE1,
    TASK_ORDER,
    aggregate_runs,
    format_table1,
    intervention_rate,
    load_results,
)
from .scores import auroc, binary_scores, choose_online_score, q_loss, spearman, trigger_timing

__all__ = [
    "TAKEOVER_REASONS",
    "chunk_outcomes",
    "takeover_reasons",
    "takeover_sources",
    "trigger_delays",
    "METHOD_NAMES",
    "PAPER_TABLE1",
    "TASK_ORDER",
    "aggregate_runs",
    "format_table1",
    "intervention_rate",
    "load_results",
    "auroc",
    "binary_scores",
    "choose_online_score",
    "q_loss",
    "spearman",
    "trigger_timing",
    "PAPER_TABLE2",
    "format_critic_table",
]

# torch-backed metrics, imported on first access (see the module docstring)
__getattr__ = lazy_names(__name__, {
    "episode_values": "uniintervene_trl.metrics.value",
    "value_quality": "uniintervene_trl.metrics.value",
    "SCORE_KEYS": "uniintervene_trl.metrics.intervention",
    "intervention_metrics": "uniintervene_trl.metrics.intervention",
    "trigger_label_report": "uniintervene_trl.metrics.intervention",
})
