"""``"qwen3_vl"``: Qwen3-VL (vision tower + Qwen3 language model) with LoRA on the language layers.

The paper's value, intervention module and recovery head share a Qwen3-VL-2B backbone with
LoRA (r = 16, alpha = 32). :class:`Qwen3VLEncoder` builds it from a ``transformers`` config:

* ``pretrained_path`` (a local folder with ``config.json`` + safetensors, e.g. a copy of
  ``Qwen/Qwen3-VL-2B-Instruct``): ``from_pretrained(path, local_files_only=True)``; a missing
  folder raises ``FileNotFoundError`` naming it. Nothing is ever downloaded.
* otherwise ``config`` (a ``Qwen3VLConfig`` or its dict; default :func:`qwen3_vl_2b_config`)
  with random weights (tests use :func:`tiny_qwen3_vl_config`).

Inputs (``in_keys``): the cameras ``[B, 3, H, W]`` (float in ``[0, 1]`` or ``uint8``), then
the state vector ``observation [B, S]``. Each camera is resized to ``resolution``,
normalized with the Qwen3-VL mean / std (0.5, 0.5) and cut into the processor's patch layout
(the same frame twice for the temporal patch), so no image processor (and no torchvision) is
needed. The token sequence of one sample is, per camera, ``<vision_start> <image>*n
<vision_end>``, then the optional fixed ``prompt_ids``; ``mm_token_type_ids`` marks the
image tokens (Qwen3-VL's M-RoPE needs it).

Pooling: the **mean of the last hidden states over all tokens** of the sequence (image and
prompt tokens alike), cast to float32; the state vector is concatenated to it and one linear
layer projects ``[pool, state]`` to ``out_features``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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

__all__ = ["Qwen3VLEncoder", "qwen3_vl_2b_config", "tiny_qwen3_vl_config", "patchify"]

_WHAT = "the Qwen3-VL encoder"


def qwen3_vl_2b_config() -> Any:
    """The ``Qwen3VLConfig`` of Qwen3-VL-2B-Instruct (``transformers.Qwen3VLConfig()`` is the 4B).

    Sizes from the public ``config.json`` of ``Qwen/Qwen3-VL-2B-Instruct``: text hidden 2048,
    28 layers, 16 heads / 8 KV heads, head_dim 128, MLP 6144, vocab 151936, tied embeddings;
    vision depth 24, hidden 1024, MLP 4096, 16 heads, patch 16, merge 2, deepstack [5, 11, 17].
    About 2.13 B parameters.
    """
    tr = require("transformers", _WHAT)
    return tr.Qwen3VLConfig(
        text_config=dict(
            vocab_size=151936, hidden_size=2048, intermediate_size=6144, num_hidden_layers=28,
            num_attention_heads=16, num_key_value_heads=8, head_dim=128, max_position_embeddings=262144,
            rms_norm_eps=1e-6, tie_word_embeddings=True,
            rope_parameters={"rope_type": "default", "rope_theta": 5_000_000.0, "mrope_section": [24, 20, 20],
                             "mrope_interleaved": True}),
        vision_config=dict(
            depth=24, hidden_size=1024, intermediate_size=4096, num_heads=16, patch_size=16,
            spatial_merge_size=2, temporal_patch_size=2, out_hidden_size=2048, num_position_embeddings=2304,
            deepstack_visual_indexes=[5, 11, 17]),
        tie_word_embeddings=True,
    )


def tiny_qwen3_vl_config(hidden: int = 64, layers: int = 2) -> Any:
    """A tiny random Qwen3-VL config for offline tests (a couple of layers, hidden 32-64).

    Examples:
        >>> cfg = tiny_qwen3_vl_config()  # doctest: +SKIP
        >>> cfg.text_config.hidden_size, cfg.vision_config.depth  # doctest: +SKIP
        (64, 2)
    """
    tr = require("transformers", _WHAT)
    return tr.Qwen3VLConfig(
        text_config=dict(
            vocab_size=256, hidden_size=hidden, intermediate_size=2 * hidden, num_hidden_layers=layers,
            num_attention_heads=4, num_key_value_heads=2, head_dim=hidden // 4, max_position_embeddings=512,
            rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": [4, 2, 2],
                             "mrope_interleaved": True}),
        vision_config=dict(
            depth=2, hidden_size=32, intermediate_size=64, num_heads=2, patch_size=16, spatial_merge_size=2,
            temporal_patch_size=2, out_hidden_size=hidden, num_position_embeddings=64,
            deepstack_visual_indexes=[0, 1]),
        image_token_id=250, video_token_id=251, vision_start_token_id=252, vision_end_token_id=253,
    )


def patchify(images: torch.Tensor, patch: int = 16, merge: int = 2, temporal: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """Cut images into Qwen-VL's flattened patch layout: ``(pixel_values, image_grid_thw)``.

    Mirrors ``Qwen2VLImageProcessor``: each image is repeated ``temporal`` times (one temporal
    patch), patches are ordered by merge window, and each row holds ``C * temporal * patch**2``
    values.

    Args:
        images: ``[N, C, H, W]`` normalized images (``H``, ``W`` multiples of ``patch * merge``).
        patch: patch size.
        merge: spatial merge size.
        temporal: temporal patch size.

    Returns:
        ``pixel_values [N * H/patch * W/patch, C * temporal * patch**2]`` and
        ``image_grid_thw [N, 3]`` (``[1, H/patch, W/patch]`` per image).

    Examples:
        >>> pv, thw = patchify(torch.zeros(3, 3, 64, 32))
        >>> tuple(pv.shape), thw.tolist()
        ((24, 1536), [[1, 4, 2], [1, 4, 2], [1, 4, 2]])
    """
    n, c, h, w = images.shape
    if h % (patch * merge) or w % (patch * merge):
        raise ValueError(f"image size {h}x{w} is not a multiple of patch * merge = {patch * merge}")
    gh, gw = h // patch, w // patch
    x = images.unsqueeze(1).expand(n, temporal, c, h, w)
    x = x.reshape(n, 1, temporal, c, gh // merge, merge, patch, gw // merge, merge, patch)
    x = x.permute(0, 1, 4, 7, 5, 8, 3, 2, 6, 9)
    pixel_values = x.reshape(n * gh * gw, c * temporal * patch * patch)
    thw = torch.tensor([1, gh, gw], dtype=torch.long, device=images.device).expand(n, 3).clone()
    return pixel_values, thw


class Qwen3VLEncoder(Encoder):
    """Qwen3-VL backbone (+ LoRA) mapping cameras and the state vector to a ``[B, out_features]`` latent.

    Args:
        num_cameras: cameras read (``pixels_scene`` then ``pixels_wrist``).
        state_dim: state-vector dimension (``observation``; 0: cameras only).
        out_features: latent width ``D``.
        pretrained_path: local folder of a Qwen3-VL checkpoint (``None``: random weights from
            ``config``).
        config: ``Qwen3VLConfig`` or its dict, used when ``pretrained_path`` is ``None``
            (default: :func:`qwen3_vl_2b_config`).
        resolution: cameras are resized to ``resolution x resolution`` (a multiple of
            ``patch_size * spatial_merge_size`` = 32 for Qwen3-VL).
        lora: LoRA on the language layers (only the adapters train); ``False`` freezes the
            whole backbone (only the projection trains).
        lora_r: LoRA rank (16).
        lora_alpha: LoRA alpha (32).
        lora_dropout: LoRA dropout.
        lora_targets: the language-layer projections LoRA wraps.
        dtype: backbone dtype; ``"auto"``: bfloat16 on a CUDA device that supports it, float32
            on CPU (:func:`~uniintervene_trl.modules.backbones._hf.resolve_dtype`).
        device: where the backbone will run (for ``dtype="auto"``; the module is built on CPU).
        prompt_ids: fixed text token ids appended after the image tokens (e.g. a tokenized
            instruction; none by default).
        image_mean: per-channel normalization mean.
        image_std: per-channel normalization std.

    Examples:
        >>> from uniintervene_trl.modules.backbones import make_encoder
        >>> from uniintervene_trl.modules.backbones.qwen3_vl import tiny_qwen3_vl_config
        >>> enc = make_encoder("qwen3_vl", state_dim=4, out_features=8, resolution=32,
        ...                    config=tiny_qwen3_vl_config())  # doctest: +SKIP
        >>> enc(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32), torch.zeros(2, 4)).shape  # doctest: +SKIP
        torch.Size([2, 8])
    """

    def __init__(self, num_cameras: int = NUM_CAMERAS, state_dim: int = 20, out_features: int = 256, *,
                 pretrained_path: str | None = None, config: Any = None, resolution: int = 256,
                 lora: bool = True, lora_r: int = 16, lora_alpha: int = 32, lora_dropout: float = 0.0,
                 lora_targets: Sequence[str] = ("q_proj", "k_proj", "v_proj", "o_proj"),
                 dtype: str | torch.dtype | None = "auto", device: str | torch.device | None = None,
                 prompt_ids: Sequence[int] = (), image_mean: Sequence[float] = (0.5, 0.5, 0.5),
                 image_std: Sequence[float] = (0.5, 0.5, 0.5)):
        super().__init__()
        tr = require("transformers", _WHAT)
        self.dtype = resolve_dtype(dtype, device)
        if pretrained_path is not None:
            path = check_local_path(pretrained_path, "Qwen3-VL")
            full = tr.Qwen3VLForConditionalGeneration.from_pretrained(path, dtype=self.dtype, local_files_only=True)
            model = full.model
            del full
        else:
            model = tr.Qwen3VLModel(as_config(config, tr.Qwen3VLConfig) if config is not None else qwen3_vl_2b_config())
            model = model.to(self.dtype)
        freeze(model)
        if lora:
            add_lora(model.language_model, r=lora_r, alpha=lora_alpha, dropout=lora_dropout, targets=lora_targets)
            model.language_model.to(self.dtype)
        self.model = model
        cfg = model.config
        vc = cfg.vision_config
        self.patch, self.merge, self.temporal = int(vc.patch_size), int(vc.spatial_merge_size), int(vc.temporal_patch_size)
        if resolution % (self.patch * self.merge):
            raise ValueError(f"resolution {resolution} is not a multiple of {self.patch * self.merge}")
        self.resolution = resolution
        self.num_cameras, self.state_dim = num_cameras, state_dim
        self.tokens_per_image = (resolution // self.patch) ** 2 // self.merge ** 2
        self._ids = (int(cfg.image_token_id), int(cfg.vision_start_token_id), int(cfg.vision_end_token_id))
        self.register_buffer("prompt_ids", torch.tensor(list(prompt_ids), dtype=torch.long), persistent=False)
        self.register_buffer("image_mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)
        hidden = int(cfg.text_config.hidden_size)
        self.proj = nn.Linear(hidden + state_dim, out_features)
        self.in_keys = pixel_in_keys(num_cameras, state=state_dim > 0)
        self.out_features = out_features

    def sequence(self, batch: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """``(input_ids, mm_token_type_ids)``, each ``[batch, L]``, of the fixed token layout."""
        image, start, end = self._ids
        one = [start] + [image] * self.tokens_per_image + [end]
        ids = torch.tensor(one * self.num_cameras, dtype=torch.long, device=device)
        ids = torch.cat([ids, self.prompt_ids.to(device)])
        types = (ids == image).long()
        return ids.expand(batch, -1), types.expand(batch, -1)

    def preprocess(self, images: Sequence[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(pixel_values, image_grid_thw)`` of the cameras, sample-major (``b0c0, b0c1, b1c0, ...``)."""
        x = torch.stack([to_unit_range(im) for im in images], 1)  # [B, n_cam, 3, H, W]
        b = x.shape[0]
        x = x.flatten(0, 1)
        if x.shape[-2:] != (self.resolution, self.resolution):
            x = F.interpolate(x, size=(self.resolution, self.resolution), mode="bilinear", align_corners=False,
                              antialias=True)
        x = (x - self.image_mean) / self.image_std
        pv, thw = patchify(x, self.patch, self.merge, self.temporal)
        assert thw.shape[0] == b * self.num_cameras
        return pv.to(self.dtype), thw

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        self._check(inputs)
        images = inputs[: self.num_cameras]
        b = images[0].shape[0]
        pixel_values, thw = self.preprocess(images)
        ids, types = self.sequence(b, pixel_values.device)
        out = self.model(input_ids=ids, attention_mask=torch.ones_like(ids), pixel_values=pixel_values,
                         image_grid_thw=thw, mm_token_type_ids=types, use_cache=False)
        pooled = masked_mean(out.last_hidden_state).float()
        feats = [pooled] + ([inputs[self.num_cameras].float()] if self.state_dim else [])
        return self.proj(torch.cat(feats, -1))

    def trainable_summary(self) -> Mapping[str, int]:
        """Parameter counts: ``total``, ``trainable``, ``backbone``, ``lora``.

        Examples:
            >>> enc = Qwen3VLEncoder(config=tiny_qwen3_vl_config(), resolution=32)  # doctest: +SKIP
            >>> enc.trainable_summary()["lora"] > 0  # doctest: +SKIP
            True
        """
        return _summary(self)


def _summary(module: nn.Module) -> dict[str, int]:
    total = sum(p.numel() for p in module.parameters())
    train = sum(p.numel() for p in module.parameters() if p.requires_grad)
    lora = sum(p.numel() for n, p in module.named_parameters() if "lora_" in n)
    backbone = sum(p.numel() for n, p in module.named_parameters() if n.startswith("model.") and "lora_" not in n)
    return {"total": total, "trainable": train, "backbone": backbone, "lora": lora}
