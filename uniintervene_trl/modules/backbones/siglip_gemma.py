"""``"siglip_gemma"``: a frozen SigLIP vision tower, an MLP projector and Gemma-3 with LoRA.

The paper's proxy value stitches a frozen SigLIP tower (SO400M/14 @ 384), an MLP projector
and Gemma-3-270M. :class:`SiglipGemmaEncoder` builds the same chain from ``transformers``
configs: each camera goes through ``SiglipVisionModel`` (frozen; its patch tokens), the
trainable projector (``Linear -> GELU -> Linear``) maps them to Gemma's width, the tokens of
all cameras form one ``inputs_embeds`` sequence for ``Gemma3TextModel`` (LoRA r = 16,
alpha = 32 on ``q/k/v/o_proj``), and the **mean of Gemma's last hidden states over the
sequence** (float32), concatenated with the state vector, goes through one linear
projection to ``out_features``.

Weights come from local folders only (``vision_path``: a SigLIP checkpoint;
``text_path``: a Gemma-3 checkpoint), else random weights from ``vision_config`` /
``text_config`` (defaults: :func:`siglip_so400m_config`, :func:`gemma3_270m_config`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from ..._keys import NUM_CAMERAS
from ._base import Encoder, pixel_in_keys
from ._hf import (
    add_lora,
    as_config,
    check_local_path,
    freeze,
    masked_mean,
    require,
    resolve_dtype,
    to_unit_range,
)

__all__ = ["SiglipGemmaEncoder", "siglip_so400m_config", "gemma3_270m_config", "tiny_siglip_config",
           "tiny_gemma3_config"]

_WHAT = "the SigLIP + Gemma-3 encoder"


def siglip_so400m_config() -> Any:
    """``SiglipVisionConfig`` of SigLIP-SO400M/14 @ 384 (hidden 1152, 27 layers, MLP 4304; ~428 M)."""
    tr = require("transformers", _WHAT)
    return tr.SiglipVisionConfig(hidden_size=1152, intermediate_size=4304, num_hidden_layers=27,
                                 num_attention_heads=16, image_size=384, patch_size=14)


def gemma3_270m_config() -> Any:
    """``Gemma3TextConfig`` of Gemma-3-270M (hidden 640, 18 layers, 4 heads / 1 KV, head_dim 256,
    vocab 262144; ~268 M)."""
    tr = require("transformers", _WHAT)
    return tr.Gemma3TextConfig(vocab_size=262144, hidden_size=640, intermediate_size=2048, num_hidden_layers=18,
                               num_attention_heads=4, num_key_value_heads=1, head_dim=256,
                               max_position_embeddings=32768, sliding_window=512, query_pre_attn_scalar=256)


def tiny_siglip_config(hidden: int = 32, layers: int = 2, image_size: int = 32) -> Any:
    """A tiny random ``SiglipVisionConfig`` for offline tests."""
    tr = require("transformers", _WHAT)
    return tr.SiglipVisionConfig(hidden_size=hidden, intermediate_size=2 * hidden, num_hidden_layers=layers,
                                 num_attention_heads=2, image_size=image_size, patch_size=16)


def tiny_gemma3_config(hidden: int = 64, layers: int = 2) -> Any:
    """A tiny random ``Gemma3TextConfig`` for offline tests."""
    tr = require("transformers", _WHAT)
    return tr.Gemma3TextConfig(vocab_size=256, hidden_size=hidden, intermediate_size=2 * hidden,
                               num_hidden_layers=layers, num_attention_heads=2, num_key_value_heads=1,
                               head_dim=32, max_position_embeddings=512, sliding_window=64,
                               query_pre_attn_scalar=32)


class SiglipGemmaEncoder(Encoder):
    """SigLIP (frozen) -> MLP projector -> Gemma-3 (+ LoRA) -> mean pool (+ state) -> ``[B, out_features]``.

    Args:
        num_cameras: cameras read (``pixels_scene`` then ``pixels_wrist``).
        state_dim: state-vector dimension (0: cameras only).
        out_features: latent width ``D``.
        vision_path: local SigLIP checkpoint folder (``None``: random ``vision_config``).
        text_path: local Gemma-3 checkpoint folder (``None``: random ``text_config``).
        vision_config: ``SiglipVisionConfig`` or its dict (default :func:`siglip_so400m_config`).
        text_config: ``Gemma3TextConfig`` or its dict (default :func:`gemma3_270m_config`).
        lora: LoRA on Gemma's attention projections; ``False`` freezes Gemma as well.
        lora_r: LoRA rank (16).
        lora_alpha: LoRA alpha (32).
        lora_dropout: LoRA dropout.
        dtype: backbone dtype (``"auto"``: bfloat16 on a supporting CUDA device, else float32).
        device: where the backbone will run (for ``dtype="auto"``).
        image_mean: per-channel normalization mean (SigLIP: 0.5).
        image_std: per-channel normalization std (SigLIP: 0.5).

    Examples:
        >>> from uniintervene_trl.modules.backbones import make_encoder
        >>> from uniintervene_trl.modules.backbones.siglip_gemma import tiny_siglip_config, tiny_gemma3_config
        >>> enc = make_encoder("siglip_gemma", state_dim=4, out_features=8, vision_config=tiny_siglip_config(),
        ...                    text_config=tiny_gemma3_config())  # doctest: +SKIP
        >>> enc(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32), torch.zeros(2, 4)).shape  # doctest: +SKIP
        torch.Size([2, 8])
    """

    def __init__(self, num_cameras: int = NUM_CAMERAS, state_dim: int = 20, out_features: int = 256, *,
                 vision_path: str | None = None, text_path: str | None = None, vision_config: Any = None,
                 text_config: Any = None, lora: bool = True, lora_r: int = 16, lora_alpha: int = 32,
                 lora_dropout: float = 0.0, dtype: str | torch.dtype | None = "auto",
                 device: str | torch.device | None = None, image_mean: Sequence[float] = (0.5, 0.5, 0.5),
                 image_std: Sequence[float] = (0.5, 0.5, 0.5)):
        super().__init__()
        tr = require("transformers", _WHAT)
        self.dtype = resolve_dtype(dtype, device)
        if vision_path is not None:
            vision = tr.SiglipVisionModel.from_pretrained(check_local_path(vision_path, "SigLIP"), dtype=self.dtype,
                                                          local_files_only=True)
        else:
            vcfg = as_config(vision_config, tr.SiglipVisionConfig) if vision_config is not None else siglip_so400m_config()
            vision = tr.SiglipVisionModel(vcfg).to(self.dtype)
        if text_path is not None:
            lm = tr.Gemma3ForCausalLM.from_pretrained(check_local_path(text_path, "Gemma-3"), dtype=self.dtype,
                                                      local_files_only=True)
            text = lm.model
            del lm
        else:
            tcfg = as_config(text_config, tr.Gemma3TextConfig) if text_config is not None else gemma3_270m_config()
            text = tr.Gemma3TextModel(tcfg).to(self.dtype)
        self.vision = freeze(vision)
        self.text = freeze(text)
        if lora:
            add_lora(self.text, r=lora_r, alpha=lora_alpha, dropout=lora_dropout)
            self.text.to(self.dtype)
        v_hidden, t_hidden = int(vision.config.hidden_size), int(text.config.hidden_size)
        self.image_size = int(vision.config.image_size)
        self.projector = nn.Sequential(nn.Linear(v_hidden, t_hidden), nn.GELU(), nn.Linear(t_hidden, t_hidden))
        self.register_buffer("image_mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)
        self.proj = nn.Linear(t_hidden + state_dim, out_features)
        self.num_cameras, self.state_dim = num_cameras, state_dim
        self.in_keys = pixel_in_keys(num_cameras, state=state_dim > 0)
        self.out_features = out_features

    def image_tokens(self, images: Sequence[torch.Tensor]) -> torch.Tensor:
        """Projected SigLIP patch tokens of all cameras, ``[B, n_cam * P, gemma_hidden]`` (float32)."""
        x = torch.stack([to_unit_range(im) for im in images], 1)
        b, n = x.shape[:2]
        x = x.flatten(0, 1)
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False,
                              antialias=True)
        x = (x - self.image_mean) / self.image_std
        with torch.no_grad():  # the tower is frozen
            tokens = self.vision(pixel_values=x.to(self.dtype)).last_hidden_state
        tokens = self.projector(tokens.float())  # [B * n, P, t_hidden]
        return tokens.reshape(b, n * tokens.shape[1], -1)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        self._check(inputs)
        embeds = self.image_tokens(inputs[: self.num_cameras]).to(self.dtype)
        out = self.text(inputs_embeds=embeds, use_cache=False)
        pooled = masked_mean(out.last_hidden_state).float()
        feats = [pooled] + ([inputs[self.num_cameras].float()] if self.state_dim else [])
        return self.proj(torch.cat(feats, -1))
