"""Networks as TensorDict modules: encoders, SAC actor/critic."""

from __future__ import annotations

from .encoders import ConvEncoder, FlatEncoder, MLPEncoder, PixelStateEncoder, mlp, random_shift
from .sac import ActorNet, CriticNet, make_encoder, make_sac_modules, obs_keys_for

__all__ = [
    "ActorNet",
    "ConvEncoder",
    "CriticNet",
    "FlatEncoder",
    "MLPEncoder",
    "PixelStateEncoder",
    "make_encoder",
    "make_sac_modules",
    "mlp",
    "obs_keys_for",
    "random_shift",
]
