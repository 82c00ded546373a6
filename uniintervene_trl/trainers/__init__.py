"""Training loops."""

from __future__ import annotations

from .hil import (
           METHODS,
           CheckpointError,
           HILConfig,
           HILTrainer,
           MethodSpec,
           evaluate_policy,
           load_actor,
           register_method,
)

__all__ = ["METHODS", "CheckpointError", "HILConfig", "HILTrainer", "MethodSpec", "evaluate_policy",
           "load_actor", "register_method"]
