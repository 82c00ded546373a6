"""Training loops: the HIL-SERL trainer (configuration, method registry, evaluation, checkpoints) and the critics' trainers.

* :mod:`~uniintervene_trl.trainers.hil`: :class:`HILTrainer` (collection, replay, SAC updates);
* :mod:`~uniintervene_trl.trainers.config`: :class:`HILConfig`, :data:`METHODS`,
  :func:`register_method`;
* :mod:`~uniintervene_trl.trainers.fa_rl`: :func:`train_fa_rl`, :class:`FARLConfig` (the FA-RL
  baseline's failure predictor and chunk regressor);
* :mod:`~uniintervene_trl.trainers.methods`: :class:`AgenticConfig` and the agentic methods
  (``uniintervene``, its ablations, ``fa_rl``) registered in :data:`METHODS`;
* :mod:`~uniintervene_trl.trainers.evaluation`: :func:`evaluate_policy`, :func:`rendered_rollout`;
* :mod:`~uniintervene_trl.trainers.checkpoints`: :class:`CheckpointError`, :class:`RunFolderError`, :func:`load_actor`,
  ``load_learner``;
* :mod:`~uniintervene_trl.trainers.value`: :func:`train_proxy_value`, :class:`ProxyValueTrainConfig`
  (the proxy value function);
* :mod:`~uniintervene_trl.trainers.intervention`: :func:`train_intervention`,
  :class:`InterventionTrainConfig`, :func:`fit_normalization`, :func:`evaluate_intervention`
  (the intervention module);
* :mod:`~uniintervene_trl.trainers.recovery`: :func:`train_recovery_policy`,
  :func:`evaluate_recovery_policy` (the recovery policy);
* :mod:`~uniintervene_trl.trainers.grid`: :func:`run_grid`, :class:`GridRun`, :func:`grid_runs`
  (the protocol grid as Ray tasks; ``ray`` is imported only by ``run_grid``).
"""

from __future__ import annotations

from .checkpoints import CheckpointError, RunFolderError, load_actor
from .config import METHODS, HILConfig, MethodSpec, register_method
from .evaluation import evaluate_policy, rendered_rollout
from .fa_rl import FARLConfig, train_fa_rl
from .grid import GridResult, GridRun, grid_runs, run_grid
from .hil import HILTrainer
from .intervention import (
    InterventionTrainConfig,
    evaluate_intervention,
    fit_normalization,
    train_intervention,
)
from .methods import AGENTIC_METHODS, AgenticConfig, agentic_config_for, build_agentic_intervention
from .recovery import evaluate_recovery_policy, train_recovery_policy
from .value import ProxyValueTrainConfig, train_proxy_value

__all__ = ["FARLConfig", "train_fa_rl", "GridResult", "GridRun", "grid_runs", "run_grid", "AGENTIC_METHODS", "AgenticConfig", "agentic_config_for", "build_agentic_intervention", "METHODS", "CheckpointError", "RunFolderError", "HILConfig", "HILTrainer", "MethodSpec", "evaluate_policy", "rendered_rollout",
           "load_actor", "register_method", "InterventionTrainConfig", "evaluate_intervention", "fit_normalization",
           "train_intervention", "ProxyValueTrainConfig", "train_proxy_value", "evaluate_recovery_policy",
           "train_recovery_policy"]
