"""Policies that drive the scripted expert, and the episode collection built on them (demos, perturbed rollouts).

Layering: ``collectors`` builds on :mod:`uniintervene_trl.envs`, :mod:`uniintervene_trl.data`
(episode logs, tagging) and :mod:`uniintervene_trl.modules`; ``data`` never imports it.

* :mod:`~uniintervene_trl.collectors.policies`: :class:`ExpertPolicy`,
  :class:`PerturbedExpertPolicy` and its :class:`PerturbationConfig`;
* :mod:`~uniintervene_trl.collectors.demos`: :func:`collect_demos` (successful expert
  episodes, tagged as human);
* :mod:`~uniintervene_trl.collectors.rollouts`: :func:`collect_rollouts` (the perturbed
  expert's successes and failures for the value critic), :class:`RolloutConfig`,
  :func:`sample_plan`;
* :mod:`~uniintervene_trl.collectors.workers`: the HIL trainer's collectors
  (:func:`make_training_collector` for the sync / async / Ray paths, :class:`WorkerTag`,
  :func:`collector_worker_deaths`), on the weight push of
  :mod:`~uniintervene_trl.collectors.weight_sync` (:class:`CollectorWorkerDied`).
"""

from __future__ import annotations

from ..data.rollouts import PERTURBATION_KEY, PERTURBATIONS
from .demos import collect_demos
from .policies import (
    ExpertPolicy,
    JamStyle,
    PerturbationConfig,
    PerturbationKind,
    PerturbedExpertPolicy,
)
from .rollouts import (
    EPISODE_MODES,
    ROLLOUT_SOURCE,
    EpisodeMode,
    RolloutConfig,
    collect_rollouts,
    sample_plan,
)
from .weight_sync import CollectorWorkerDied
from .workers import WORKER_KEY, WorkerTag, collector_worker_deaths, make_training_collector

__all__ = [
    "CollectorWorkerDied",
    "EPISODE_MODES",
    "EpisodeMode",
    "ExpertPolicy",
    "JamStyle",
    "PERTURBATIONS",
    "PERTURBATION_KEY",
    "PerturbationConfig",
    "PerturbationKind",
    "PerturbedExpertPolicy",
    "ROLLOUT_SOURCE",
    "RolloutConfig",
    "WORKER_KEY",
    "WorkerTag",
    "collector_worker_deaths",
    "collect_demos",
    "collect_rollouts",
    "make_training_collector",
    "sample_plan",
]
