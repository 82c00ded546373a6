"""One encoder interface, the paper's backbones behind it.

:func:`make_encoder` builds an observation encoder by name; every encoder declares the
observation keys it reads (``in_keys``, cameras first, then ``observation``), exposes
``out_features`` and maps those tensors to a latent ``[B, D]``:

========================  ==================================================================
``"mlp"``                 LayerNorm MLP on the state vector (:class:`MLPBackbone`)
``"cnn"``                 one small CNN per camera + proprio MLP (:class:`CNNBackbone`)
``"qwen3_vl"``            Qwen3-VL (-2B) + LoRA r16 / alpha 32 on the language layers
``"siglip_gemma"``        frozen SigLIP tower + MLP projector + Gemma-3 (-270M) + LoRA
========================  ==================================================================

:func:`make_target_encoder` builds the future head's frozen target encoder:
``"proxy_value"`` (the proxy value's own encoder, frozen) or ``"vjepa2"`` (V-JEPA2).

``"mlp"`` / ``"cnn"`` need only torch. The ``transformers`` backbones need the ``[vlm]``
extra (``pip install 'uniintervene-trl[vlm]'``) and import it only when built, so importing
this package never imports ``transformers``. Their weights load from local folders only
(``from_pretrained(path, local_files_only=True)``; a missing folder raises
``FileNotFoundError`` naming it, nothing is downloaded); without a path they are built with
random weights from a config (tests pass tiny ones). Pooling is the mean of the last hidden
states over the token sequence; the state vector is concatenated to the pooled feature and
one linear layer projects both to ``out_features``. See ``docs/backbones.md``.

Examples:
    >>> sorted(ENCODERS), sorted(TARGET_ENCODERS)
    (['cnn', 'mlp', 'qwen3_vl', 'siglip_gemma'], ['proxy_value', 'vjepa2'])
    >>> enc = make_encoder("mlp", state_dim=5, out_features=8)
    >>> enc.in_keys, enc(torch.zeros(2, 5)).shape
    (['observation'], torch.Size([2, 8]))
    >>> make_obs_encoder("cnn", "pixels", state_dim=5, image_size=32).in_keys
    ['pixels_scene', 'pixels_wrist', 'observation']
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from typing import Any

import torch  # noqa: F401 (used by the doctests)
from torch import nn

from ..._keys import NUM_CAMERAS, OBS_MODES, ObsMode
from ._base import CNNBackbone, Encoder, FrozenEncoder, MLPBackbone, pixel_in_keys

__all__ = [
    "ENCODERS",
    "TARGET_ENCODERS",
    "CNNBackbone",
    "Encoder",
    "FrozenEncoder",
    "MLPBackbone",
    "encoder_kwargs_to_json",
    "make_encoder",
    "make_obs_encoder",
    "make_target_encoder",
    "pixel_in_keys",
]


def _qwen3_vl(**kw: Any) -> nn.Module:
    from .qwen3_vl import Qwen3VLEncoder

    return Qwen3VLEncoder(**kw)


def _siglip_gemma(**kw: Any) -> nn.Module:
    from .siglip_gemma import SiglipGemmaEncoder

    return SiglipGemmaEncoder(**kw)


def _vjepa2(**kw: Any) -> nn.Module:
    from .vjepa2 import VJEPA2TargetEncoder

    return VJEPA2TargetEncoder(**kw)


def _proxy_value(value: nn.Module | None = None, encoder: nn.Module | None = None) -> nn.Module:
    if (value is None) == (encoder is None):
        raise ValueError("make_target_encoder('proxy_value') needs exactly one of value= (a ProxyValue) or encoder=")
    if value is not None:
        from ..value import value_in_keys

        frozen = FrozenEncoder(value.encoder)
        hp = getattr(value, "hparams", {})
        frozen.in_keys = value_in_keys(hp.get("obs_mode", "state"), instruction=hp.get("instruction_dim", 0) > 0)
        return frozen
    return FrozenEncoder(encoder)


#: encoder name -> builder (``make_encoder``)
ENCODERS: dict[str, Callable[..., nn.Module]] = {
    "mlp": MLPBackbone,
    "cnn": CNNBackbone,
    "qwen3_vl": _qwen3_vl,
    "siglip_gemma": _siglip_gemma,
}

#: target-encoder name -> builder (``make_target_encoder``)
TARGET_ENCODERS: dict[str, Callable[..., nn.Module]] = {
    "proxy_value": _proxy_value,
    "vjepa2": _vjepa2,
}


def make_encoder(name: str, **kw: Any) -> nn.Module:
    """Build the observation encoder ``name`` (a key of :data:`ENCODERS`) with its keyword arguments.

    Args:
        name: ``"mlp"``, ``"cnn"``, ``"qwen3_vl"`` or ``"siglip_gemma"``.
        **kw: the encoder's constructor arguments (:class:`MLPBackbone`, :class:`CNNBackbone`,
            :class:`~.qwen3_vl.Qwen3VLEncoder`, :class:`~.siglip_gemma.SiglipGemmaEncoder`).

    Raises:
        ValueError: unknown name.
        ImportError: a ``transformers`` backbone without the ``[vlm]`` extra.
        FileNotFoundError: a weights path that is not a local folder.

    Examples:
        >>> make_encoder("cnn", num_cameras=1, state_dim=0, image_size=32, camera_features=8).out_features
        8
        >>> make_encoder("resnet")
        Traceback (most recent call last):
        ...
        ValueError: unknown encoder 'resnet'; choose one of ['mlp', 'cnn', 'qwen3_vl', 'siglip_gemma']
    """
    if name not in ENCODERS:
        raise ValueError(f"unknown encoder {name!r}; choose one of {list(ENCODERS)}")
    return ENCODERS[name](**kw)


def make_target_encoder(name: str, **kw: Any) -> nn.Module:
    """Build the future head's frozen target encoder ``name`` (a key of :data:`TARGET_ENCODERS`).

    Args:
        name: ``"proxy_value"`` (pass ``value=`` a :class:`~uniintervene_trl.modules.value.ProxyValue`,
            or ``encoder=`` any encoder: a frozen, shared view of it) or ``"vjepa2"``
            (:class:`~.vjepa2.VJEPA2TargetEncoder` arguments).
        **kw: the builder's arguments.

    Examples:
        >>> from uniintervene_trl.modules.value import ProxyValue
        >>> tgt = make_target_encoder("proxy_value", value=ProxyValue(5, hidden=(16,), latent_dim=8))
        >>> tgt.in_keys, tgt.out_features, tgt(torch.zeros(2, 5)).requires_grad
        (['observation'], 8, False)
    """
    if name not in TARGET_ENCODERS:
        raise ValueError(f"unknown target encoder {name!r}; choose one of {list(TARGET_ENCODERS)}")
    return TARGET_ENCODERS[name](**kw)


def make_obs_encoder(name: str, obs_mode: ObsMode, state_dim: int, out_features: int = 256,
                     image_size: int = 128, **kw: Any) -> nn.Module:
    """Build encoder ``name`` for an observation mode (what the value / intervention module call).

    ``"mlp"`` reads the state vector only; the other encoders read both cameras and the state
    vector and need a pixel mode. ``out_features`` goes to ``"mlp"`` and the ``transformers``
    backbones (``"cnn"``'s width is ``2 * camera_features + state_features``); ``image_size``
    to ``"cnn"``. ``kw`` override the rest.

    Examples:
        >>> make_obs_encoder("mlp", "state", 5, out_features=8).out_features
        8
        >>> make_obs_encoder("qwen3_vl", "state", 5)
        Traceback (most recent call last):
        ...
        ValueError: encoder 'qwen3_vl' reads cameras: use obs_mode 'pixels' or 'state+pixels', not 'state'
    """
    if obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs_mode {obs_mode!r}")
    if name == "mlp":
        return make_encoder("mlp", **{"state_dim": state_dim, "out_features": out_features, **kw})
    if name not in ENCODERS:
        raise ValueError(f"unknown encoder {name!r}; choose one of {list(ENCODERS)}")
    if obs_mode == "state":
        raise ValueError(f"encoder {name!r} reads cameras: use obs_mode 'pixels' or 'state+pixels', not 'state'")
    base: dict[str, Any] = {"num_cameras": NUM_CAMERAS, "state_dim": state_dim}
    if name == "cnn":
        base["image_size"] = image_size
    else:
        base["out_features"] = out_features
    return make_encoder(name, **{**base, **kw})


def encoder_kwargs_to_json(kw: Mapping[str, Any] | None) -> dict[str, Any]:
    """A JSON copy of encoder arguments (configs become dicts, dtypes their names, tuples lists).

    Raises:
        TypeError: a value that has no JSON form.

    Examples:
        >>> encoder_kwargs_to_json({"dtype": torch.bfloat16, "lora_r": 16, "prompt_ids": (1, 2)})
        {'dtype': 'bfloat16', 'lora_r': 16, 'prompt_ids': [1, 2]}
    """
    out: dict[str, Any] = {}
    for k, v in dict(kw or {}).items():
        if hasattr(v, "to_dict") and callable(v.to_dict):
            v = v.to_dict()
        elif isinstance(v, torch.dtype):
            v = str(v).removeprefix("torch.")
        out[k] = v
    return json.loads(json.dumps(out))  # plain JSON types (tuples become lists), as after a save / load
