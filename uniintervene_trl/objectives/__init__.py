"""Losses and learners: the critics' objectives, BC, SAC, the recovery policy's loss.

* :mod:`~uniintervene_trl.objectives.proxy_value`: :class:`ProxyValueLoss` (Eq. vf_proxy);
* :mod:`~uniintervene_trl.objectives.intervention`: :class:`InterventionLoss` (Eqs. 3-6);
* :mod:`~uniintervene_trl.objectives.losses`: :func:`binary_focal_loss`, :func:`reduce_loss`;
* :mod:`~uniintervene_trl.objectives.sac`, :mod:`~uniintervene_trl.objectives.sac_fused`:
  :class:`SACLearner`, :class:`FusedSAC`;
* :mod:`~uniintervene_trl.objectives.bc`, :mod:`~uniintervene_trl.objectives.recovery`.

The critics' data preparation, training loops and metrics that used to live here are in
:mod:`uniintervene_trl.data`, :mod:`uniintervene_trl.trainers` and
:mod:`uniintervene_trl.metrics`; their names stay importable from here (resolved on first
access, so importing the losses does not import the trainers).
"""

from __future__ import annotations

from .._utils import moved_names
from .bc import BCConfig, train_bc
from .fa_rl import ChunkRegressionLoss, FailurePredictionLoss
from .intervention import _MOVED as _intervention_moved
from .intervention import (
    INTERVENTION_TARGET_KEYS,
    InterventionLoss,
    InterventionLossConfig,
    normalized_mse,
)
from .losses import binary_focal_loss, reduce_loss
from .proxy_value import _MOVED as _proxy_value_moved
from .proxy_value import (
    CANDIDATES_KEY,
    ProxyValueLoss,
    ProxyValueLossConfig,
)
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
    "CANDIDATES_KEY",
    "ProxyValueLoss",
    "ProxyValueLossConfig",
    "INTERVENTION_TARGET_KEYS",
    "InterventionLoss",
    "InterventionLossConfig",
    "normalized_mse",
    "RecoveryLoss",
    "ChunkRegressionLoss",
    "FailurePredictionLoss",
]

# moved to data / trainers / metrics; importable from here for older code
__getattr__ = moved_names(__name__, {**_intervention_moved, **_proxy_value_moved,
                                     "evaluate_recovery_policy": "uniintervene_trl.trainers.recovery",
                                     "train_recovery_policy": "uniintervene_trl.trainers.recovery"})
