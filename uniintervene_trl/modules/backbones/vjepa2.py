"""``"vjepa2"``: a frozen V-JEPA2 video encoder as the future head's target encoder.

:class:`VJEPA2TargetEncoder` wraps ``transformers.VJEPA2Model`` (encoder only,
``skip_predictor=True``). Each camera ``[B, 3, H, W]`` becomes a one-frame clip
``[B, 1, 3, S, S]`` (V-JEPA2 repeats it to one tubelet), resized to the config's
``crop_size`` and normalized with the ImageNet mean / std (the video processor needs
torchvision, so this is done in torch). The target latent is the **mean of the encoder's last
hidden states over its tokens**, per camera, concatenated over cameras:
``out_features = num_cameras * hidden_size``. No parameter trains and no gradient flows.

Weights come from a local folder only (``pretrained_path``), else random weights from
``config`` (default ``VJEPA2Config()``, the ViT-L, ~326 M with its predictor).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch.nn import functional as F

from ..._keys import NUM_CAMERAS
from ._base import Encoder, pixel_in_keys
from ._hf import as_config, check_local_path, freeze, masked_mean, resolve_dtype, to_unit_range

__all__ = ["VJEPA2TargetEncoder", "tiny_vjepa2_config", "require_vjepa2"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def require_vjepa2() -> Any:
    """The ``transformers`` module if it has ``VJEPA2Model``, else a clear ``ImportError``."""
    try:
        import transformers
    except ImportError as e:
        raise ImportError("the V-JEPA2 target encoder needs 'transformers' (pip install 'uniintervene-trl[vlm]')") from e
    if not hasattr(transformers, "VJEPA2Model"):
        raise ImportError(f"the installed transformers {transformers.__version__} has no VJEPA2Model "
                          "(V-JEPA2 needs transformers >= 4.53; pip install 'uniintervene-trl[vlm]')")
    return transformers


def tiny_vjepa2_config(hidden: int = 64, layers: int = 2, crop_size: int = 32) -> Any:
    """A tiny random ``VJEPA2Config`` for offline tests."""
    tr = require_vjepa2()
    return tr.VJEPA2Config(hidden_size=hidden, num_hidden_layers=layers, num_attention_heads=4, crop_size=crop_size,
                           patch_size=16, tubelet_size=2, frames_per_clip=2, pred_hidden_size=32,
                           pred_num_hidden_layers=1, pred_num_attention_heads=2)


class VJEPA2TargetEncoder(Encoder):
    """Frozen V-JEPA2 encoder: cameras -> mean-pooled tokens per camera, concatenated.

    Args:
        num_cameras: cameras read (``pixels_scene`` then ``pixels_wrist``).
        pretrained_path: local V-JEPA2 checkpoint folder (``None``: random ``config``).
        config: ``VJEPA2Config`` or its dict (default ``VJEPA2Config()``).
        dtype: backbone dtype (``"auto"``: bfloat16 on a supporting CUDA device, else float32).
        device: where it will run (for ``dtype="auto"``).
        image_mean: normalization mean (ImageNet).
        image_std: normalization std (ImageNet).

    Examples:
        >>> from uniintervene_trl.modules.backbones import make_target_encoder
        >>> from uniintervene_trl.modules.backbones.vjepa2 import tiny_vjepa2_config
        >>> tgt = make_target_encoder("vjepa2", config=tiny_vjepa2_config())  # doctest: +SKIP
        >>> tgt(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)).shape  # doctest: +SKIP
        torch.Size([2, 128])
    """

    def __init__(self, num_cameras: int = NUM_CAMERAS, *, pretrained_path: str | None = None, config: Any = None,
                 dtype: str | torch.dtype | None = "auto", device: str | torch.device | None = None,
                 image_mean: Sequence[float] = _IMAGENET_MEAN, image_std: Sequence[float] = _IMAGENET_STD):
        super().__init__()
        tr = require_vjepa2()
        self.dtype = resolve_dtype(dtype, device)
        if pretrained_path is not None:
            model = tr.VJEPA2Model.from_pretrained(check_local_path(pretrained_path, "V-JEPA2"), dtype=self.dtype,
                                                   local_files_only=True)
        else:
            model = tr.VJEPA2Model(as_config(config, tr.VJEPA2Config)).to(self.dtype)
        self.model = freeze(model).eval()
        self.crop = int(model.config.crop_size)
        self.register_buffer("image_mean", torch.tensor(image_mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("image_std", torch.tensor(image_std).view(1, 3, 1, 1), persistent=False)
        self.num_cameras = num_cameras
        self.in_keys = pixel_in_keys(num_cameras, state=False)
        self.out_features = num_cameras * int(model.config.hidden_size)

    def train(self, mode: bool = True) -> VJEPA2TargetEncoder:
        """Keep the frozen model in eval mode whatever ``mode`` is."""
        super().train(mode)
        self.model.eval()
        return self

    @torch.no_grad()
    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        self._check(inputs)
        feats = []
        for im in inputs:
            x = to_unit_range(im)
            if x.shape[-2:] != (self.crop, self.crop):
                x = F.interpolate(x, size=(self.crop, self.crop), mode="bilinear", align_corners=False, antialias=True)
            x = ((x - self.image_mean) / self.image_std).to(self.dtype)
            out = self.model(pixel_values_videos=x.unsqueeze(1), skip_predictor=True)
            feats.append(masked_mean(out.last_hidden_state).float())
        return torch.cat(feats, -1)
