"""Training loops: the HIL-SERL trainer, its configuration and method registry, evaluation, checkpoints.

* :mod:`~uniintervene_trl.trainers.hil`: :class:`HILTrainer` (collection, replay, SAC updates);
* :mod:`~uniintervene_trl.trainers.config`: :class:`HILConfig`, :data:`METHODS`,
  :func:`register_method`;
* :mod:`~uniintervene_trl.trainers.evaluation`: :func:`evaluate_policy`;
* :mod:`~uniintervene_trl.trainers.checkpoints`: :class:`CheckpointError`, :func:`load_actor`,
  ``load_learner``.
"""

from __future__ import annotations

from .checkpoints import CheckpointError, load_actor
from .config import METHODS, HILConfig, MethodSpec, register_method
from .evaluation import evaluate_policy
from .hil import HILTrainer

__all__ = ["METHODS", "CheckpointError", "HILConfig", "HILTrainer", "MethodSpec", "evaluate_policy",
           "load_actor", "register_method"]
