"""Losses and learners."""

from __future__ import annotations

from .bc import BCConfig, train_bc
from .losses import binary_focal_loss, reduce_loss
from .sac import SACConfig, SACLearner

__all__ = ["BCConfig", "SACConfig", "SACLearner", "binary_focal_loss", "reduce_loss", "train_bc"]
