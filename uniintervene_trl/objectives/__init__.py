"""Losses and learners: the critics' objectives, BC, SAC, the recovery policy's loss.

* :mod:`~uniintervene_trl.objectives.proxy_value`: :class:`ProxyValueLoss` (Eq. vf_proxy);
* :mod:`~uniintervene_trl.objectives.intervention`: :class:`InterventionLoss` (Eqs. 3-6);
* :mod:`~uniintervene_trl.objectives.losses`: :func:`binary_focal_loss`, :func:`reduce_loss`;
* :mod:`~uniintervene_trl.objectives.sac`, :mod:`~uniintervene_trl.objectives.sac_fused`:
  :class:`SACLearner`, :class:`FusedSAC`;
* :mod:`~uniintervene_trl.objectives.bc`, :mod:`~uniintervene_trl.objectives.recovery`.

The critics' data preparation, training loops and metrics that used to live here are in
:mod:`uniintervene_trl.data`, :mod:`uniintervene_trl.trainers` and
:mod:`uniintervene_trl.metrics`.
"""

from __future__ import annotations

from .bc import BCConfig, train_bc
from .fa_rl import ChunkRegressionLoss, FailurePredictionLoss
from .intervention import (
    InterventionLoss,
    InterventionLossConfig,
    normalized_mse,
)
from .losses import binary_focal_loss, reduce_loss
from .proxy_value import ProxyValueLoss, ProxyValueLossConfig
from .recovery import RecoveryLoss
from .sac import SACConfig, SACLearner
from .sac_fused import FusedSAC, tanh_normal_rsample

__all__ = [
    "BCConfig",
    "SACConfig",
    "SACLearner",
    "FusedSAC",
    "tanh_normal_rsample",
    "binary_focal_loss",
    "reduce_loss",
    "train_bc",
    "ProxyValueLoss",
    "ProxyValueLossConfig",
    "InterventionLoss",
    "InterventionLossConfig",
    "normalized_mse",
    "RecoveryLoss",
    "ChunkRegressionLoss",
    "FailurePredictionLoss",
]
