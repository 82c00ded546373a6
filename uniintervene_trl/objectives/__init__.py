"""Losses and learners."""

from __future__ import annotations

from .bc import BCConfig, train_bc
from .intervention import (
    INTERVENTION_TARGET_KEYS,
    InterventionLoss,
    InterventionLossConfig,
    InterventionTrainConfig,
    TargetConfig,
    evaluate_intervention,
    fit_normalization,
    normalized_mse,
    prepare_intervention_data,
    running_normalize_history,
    train_intervention,
    trigger_label_report,
)
from .losses import binary_focal_loss, reduce_loss
from .proxy_value import (
    CANDIDATES_KEY,
    ProxyValueLoss,
    ProxyValueLossConfig,
    ProxyValueTrainConfig,
    add_instruction_embedding,
    episode_values,
    make_value_batch,
    spearman,
    train_proxy_value,
    value_quality,
)
from .recovery import RecoveryLoss, evaluate_recovery_policy, train_recovery_policy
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
    "ProxyValueTrainConfig",
    "add_instruction_embedding",
    "episode_values",
    "make_value_batch",
    "spearman",
    "train_proxy_value",
    "value_quality",
    "INTERVENTION_TARGET_KEYS",
    "InterventionLoss",
    "InterventionLossConfig",
    "InterventionTrainConfig",
    "TargetConfig",
    "evaluate_intervention",
    "fit_normalization",
    "normalized_mse",
    "prepare_intervention_data",
    "running_normalize_history",
    "train_intervention",
    "trigger_label_report",
    "RecoveryLoss",
    "evaluate_recovery_policy",
    "train_recovery_policy",
]
