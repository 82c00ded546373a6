"""Shared helpers of the ``transformers`` backbones: lazy imports, dtypes, local loading, LoRA, pooling.

Nothing here imports ``transformers`` or ``peft`` at module import time: the helpers import
them when called, so ``uniintervene_trl`` works (and its tests run) without the ``[vlm]``
extra.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import torch
from torch import nn

__all__ = [
    "LANGUAGE_LORA_TARGETS",
    "require",
    "resolve_dtype",
    "check_local_path",
    "as_config",
    "config_to_dict",
    "add_lora",
    "freeze",
    "masked_mean",
    "to_unit_range",
]

#: the attention projections LoRA wraps in the language layers (Qwen3 and Gemma-3 names)
LANGUAGE_LORA_TARGETS: tuple[str, ...] = ("q_proj", "k_proj", "v_proj", "o_proj")


def require(module: str, what: str) -> ModuleType:
    """Import ``module`` or raise an ``ImportError`` that names the ``[vlm]`` extra.

    Examples:
        >>> require("math", "a test").sqrt(4.0)
        2.0
        >>> require("no_such_module_xyz", "the Qwen3-VL encoder")
        Traceback (most recent call last):
        ...
        ImportError: the Qwen3-VL encoder needs 'no_such_module_xyz' (pip install 'uniintervene-trl[vlm]')
    """
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"{what} needs {module!r} (pip install 'uniintervene-trl[vlm]')") from e


def resolve_dtype(dtype: str | torch.dtype | None = "auto", device: str | torch.device | None = None) -> torch.dtype:
    """The backbone dtype: ``"auto"`` is bfloat16 on a CUDA device that supports it, else float32.

    Args:
        dtype: ``"auto"``, ``None`` (same as ``"auto"``), a ``torch.dtype`` or its name
            (``"bfloat16"``, ``"float32"``, ...).
        device: the device the backbone will run on (default: CUDA if available, else CPU).

    Examples:
        >>> resolve_dtype("auto", "cpu"), resolve_dtype("bfloat16", "cpu")
        (torch.float32, torch.bfloat16)
    """
    if isinstance(dtype, torch.dtype):
        return dtype
    if dtype not in (None, "auto"):
        out = getattr(torch, str(dtype), None)
        if not isinstance(out, torch.dtype):
            raise ValueError(f"unknown dtype {dtype!r}")
        return out
    dev = torch.device(device if device is not None else ("cuda" if torch.cuda.is_available() else "cpu"))
    if dev.type == "cuda" and torch.cuda.is_available() and torch.cuda.is_bf16_supported():
        return torch.bfloat16
    return torch.float32


def check_local_path(path: str | os.PathLike, what: str) -> str:
    """Return ``path`` as a string if it is an existing local folder, else raise ``FileNotFoundError``.

    No download ever happens: a hub id (``"Qwen/Qwen3-VL-2B-Instruct"``) that is not a local
    folder fails the same way.

    Examples:
        >>> check_local_path("/nonexistent/qwen3-vl", "Qwen3-VL")
        Traceback (most recent call last):
        ...
        FileNotFoundError: Qwen3-VL weights not found at local path '/nonexistent/qwen3-vl' (weights load from a local folder only; no download happens)
    """
    p = Path(path).expanduser()
    if not p.is_dir():
        raise FileNotFoundError(f"{what} weights not found at local path {str(path)!r} "
                                f"(weights load from a local folder only; no download happens)")
    return str(p)


def as_config(config: Any, config_cls: type, defaults: Mapping[str, Any] | None = None) -> Any:
    """A ``transformers`` config from a config object, a dict (``to_dict()`` form) or ``None``.

    ``None`` builds ``config_cls(**defaults)``.
    """
    if config is None:
        return config_cls(**dict(defaults or {}))
    if isinstance(config, Mapping):
        return config_cls.from_dict(dict(config))
    return config


def config_to_dict(config: Any) -> dict[str, Any] | None:
    """The JSON form of a config (``None`` stays ``None``; dicts pass through)."""
    if config is None or isinstance(config, Mapping):
        return None if config is None else dict(config)
    return config.to_dict()


def freeze(module: nn.Module) -> nn.Module:
    """Set ``requires_grad=False`` on every parameter of ``module`` and return it.

    Examples:
        >>> any(p.requires_grad for p in freeze(nn.Linear(2, 2)).parameters())
        False
    """
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def add_lora(module: nn.Module, r: int = 16, alpha: int = 32, dropout: float = 0.0,
             targets: Sequence[str] = LANGUAGE_LORA_TARGETS) -> nn.Module:
    """Inject LoRA adapters (``peft``) into ``module``'s ``targets`` in place; only they train.

    ``module`` is the *language* model only (Qwen3-VL's ``language_model``, the Gemma-3 text
    model), so the vision towers never get adapters. Every base parameter of ``module`` is
    frozen; the adapter weights (``lora_A`` / ``lora_B``) are the trainable ones.

    Args:
        module: the language model.
        r: LoRA rank (16).
        alpha: LoRA scaling numerator (32, i.e. scale ``alpha / r = 2``).
        dropout: LoRA dropout.
        targets: the ``nn.Linear`` names to wrap.

    Returns:
        ``module`` (modified in place).
    """
    peft = require("peft", "LoRA")
    cfg = peft.LoraConfig(r=r, lora_alpha=alpha, lora_dropout=dropout, target_modules=list(targets), bias="none")
    module = peft.inject_adapter_in_model(cfg, module)
    for name, p in module.named_parameters():
        p.requires_grad_("lora_" in name)
    return module


def masked_mean(hidden: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over the sequence axis of ``hidden [B, L, H]`` (only where ``mask [B, L]`` is 1).

    Examples:
        >>> h = torch.tensor([[[1.0], [3.0], [5.0]]])
        >>> masked_mean(h).tolist(), masked_mean(h, torch.tensor([[1, 1, 0]])).tolist()
        ([[3.0]], [[2.0]])
    """
    if mask is None:
        return hidden.mean(1)
    m = mask.to(hidden.dtype).unsqueeze(-1)
    return (hidden * m).sum(1) / m.sum(1).clamp_min(1.0)


def to_unit_range(image: torch.Tensor) -> torch.Tensor:
    """Images as float in ``[0, 1]``: ``uint8`` is divided by 255, floats pass through.

    Examples:
        >>> to_unit_range(torch.tensor([0, 255], dtype=torch.uint8)).tolist()
        [0.0, 1.0]
    """
    return image.float() / 255.0 if image.dtype == torch.uint8 else image.float()
