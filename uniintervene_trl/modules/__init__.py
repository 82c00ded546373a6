"""Networks as TensorDict modules: encoders, SAC actor/critic, the proxy value, the intervention module, the recovery policy."""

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
from .recovery_actor import RecoveryActor
from .recovery_policy import (
    RecoveryPolicy,
    RecoveryPolicyConfig,
    load_recovery_policy,
    recovery_in_keys,
    save_recovery_policy,
)
from .recovery_tokens import (
    pad_token_sequences,
    recovery_vocab_size,
    special_token_ids,
    strip_token_sequences,
    teacher_forcing_inputs,
    tokenize_chunks,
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
    "RecoveryActor",
    "RecoveryPolicy",
    "RecoveryPolicyConfig",
    "load_recovery_policy",
    "pad_token_sequences",
    "recovery_in_keys",
    "recovery_vocab_size",
    "save_recovery_policy",
    "special_token_ids",
    "strip_token_sequences",
    "teacher_forcing_inputs",
    "tokenize_chunks",
]
