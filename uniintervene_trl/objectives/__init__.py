"""Losses and learners."""

from __future__ import annotations

from .bc import BCConfig, train_bc
from .sac import SACConfig, SACLearner

__all__ = ["BCConfig", "SACConfig", "SACLearner", "train_bc"]
