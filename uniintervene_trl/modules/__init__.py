"""Networks as TensorDict modules: encoders, SAC actor/critic."""

from __future__ import annotations

from .encoders import ConvEncoder, FlatEncoder, MLPEncoder, PixelStateEncoder, mlp, random_shift
from .intervention import (
    INTERVENTION_OUT_KEYS,
    InterventionConfig,
    InterventionNet,
    default_in_keys,
    load_intervention,
    make_intervention_module,
    save_intervention,
)
from .sac import ActorNet, CriticNet, make_encoder, make_sac_modules, obs_keys_for
from .value import (
    INSTRUCTION_KEY,
    InstructionEmbedding,
    ProxyValue,
    ValueEncoder,
    load_proxy_value,
    make_proxy_value_module,
    save_proxy_value,
    value_in_keys,
)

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
    "INSTRUCTION_KEY",
    "InstructionEmbedding",
    "ProxyValue",
    "ValueEncoder",
    "load_proxy_value",
    "make_proxy_value_module",
    "save_proxy_value",
    "value_in_keys",
    "INTERVENTION_OUT_KEYS",
    "InterventionConfig",
    "InterventionNet",
    "default_in_keys",
    "load_intervention",
    "make_intervention_module",
    "save_intervention",
]
