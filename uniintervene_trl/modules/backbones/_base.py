"""The encoder interface and the two small from-scratch encoders behind it.

An *encoder* is an ``nn.Module`` with

* ``in_keys``: the observation keys it reads, in ``forward`` order (cameras first, then the
  state vector ``observation``; :func:`~uniintervene_trl._keys.obs_keys`);
* ``out_features``: the width ``D`` of the latent it returns;
* ``forward(*inputs) -> [B, D]``: one tensor per key of ``in_keys``.

:class:`MLPBackbone` and :class:`CNNBackbone` wrap the existing
:class:`~uniintervene_trl.modules.encoders.MLPEncoder` and
:class:`~uniintervene_trl.modules.encoders.PixelStateEncoder` without changing them: built
from the same seed they hold the same parameters and return bit-identical outputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey
from torch import nn

from ..._keys import NUM_CAMERAS, PIXEL_KEYS, obs_keys
from ..encoders import MLPEncoder, PixelStateEncoder

__all__ = ["Encoder", "MLPBackbone", "CNNBackbone", "FrozenEncoder", "pixel_in_keys"]


class Encoder(nn.Module):
    """Base class of the registry's encoders: declares ``in_keys`` and ``out_features``.

    Subclasses set both in ``__init__`` and implement ``forward(*inputs) -> [B, D]``.

    Examples:
        >>> enc = MLPBackbone(4, out_features=8)
        >>> isinstance(enc, Encoder), enc.in_keys, enc.out_features
        (True, ['observation'], 8)
    """

    in_keys: list[NestedKey]
    out_features: int

    @property
    def num_inputs(self) -> int:
        """Number of tensors ``forward`` takes (``len(in_keys)``)."""
        return len(self.in_keys)

    def _check(self, inputs: Sequence[torch.Tensor]) -> None:
        if len(inputs) != self.num_inputs:
            raise ValueError(f"{type(self).__name__} reads {self.in_keys} ({self.num_inputs} tensors), "
                             f"got {len(inputs)}")


def pixel_in_keys(num_cameras: int = NUM_CAMERAS, state: bool = True) -> list[NestedKey]:
    """The keys of a pixel encoder: the first ``num_cameras`` cameras, then ``observation``.

    Examples:
        >>> pixel_in_keys(2), pixel_in_keys(1, state=False)
        (['pixels_scene', 'pixels_wrist', 'observation'], ['pixels_scene'])
    """
    if not 1 <= num_cameras <= len(PIXEL_KEYS):
        raise ValueError(f"num_cameras must be in 1..{len(PIXEL_KEYS)}, got {num_cameras}")
    keys: list[NestedKey] = list(PIXEL_KEYS[:num_cameras])
    return keys + (obs_keys("state") if state else [])


class MLPBackbone(Encoder):
    """``"mlp"``: the LayerNorm MLP state encoder (:class:`~uniintervene_trl.modules.encoders.MLPEncoder`).

    Args:
        state_dim: state dimension (``observation``).
        hidden: hidden widths.
        out_features: latent width.

    Examples:
        >>> from uniintervene_trl.modules.encoders import MLPEncoder
        >>> _ = torch.manual_seed(0); a = MLPBackbone(5, out_features=8)
        >>> _ = torch.manual_seed(0); b = MLPEncoder(5, out_features=8)
        >>> x = torch.randn(3, 5)
        >>> bool(torch.equal(a(x), b(x))), a(x).shape
        (True, torch.Size([3, 8]))
    """

    def __init__(self, state_dim: int, hidden: Sequence[int] = (256,), out_features: int = 256):
        super().__init__()
        self.net = MLPEncoder(state_dim, hidden, out_features)
        self.in_keys = obs_keys("state")
        self.out_features = out_features

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        self._check(inputs)
        return self.net(inputs[0])


class CNNBackbone(Encoder):
    """``"cnn"``: one small CNN per camera plus a proprio MLP
    (:class:`~uniintervene_trl.modules.encoders.PixelStateEncoder`).

    Args:
        num_cameras: cameras read (``pixels_scene`` then ``pixels_wrist``).
        state_dim: proprio dimension (0: cameras only).
        image_size: camera resolution.
        camera_features: features per camera.
        state_features: features of the proprio MLP.

    Examples:
        >>> _ = torch.manual_seed(0); a = CNNBackbone(2, 6, image_size=32, camera_features=8, state_features=8)
        >>> _ = torch.manual_seed(0); b = PixelStateEncoder(2, 6, image_size=32, camera_features=8, state_features=8)
        >>> x = (torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32), torch.randn(2, 6))
        >>> bool(torch.equal(a(*x), b(*x))), a.out_features, a.in_keys
        (True, 24, ['pixels_scene', 'pixels_wrist', 'observation'])
    """

    def __init__(self, num_cameras: int = NUM_CAMERAS, state_dim: int = 20, image_size: int = 128,
                 camera_features: int = 64, state_features: int = 64):
        super().__init__()
        self.net = PixelStateEncoder(num_cameras, state_dim, image_size=image_size,
                                     camera_features=camera_features, state_features=state_features)
        self.in_keys = pixel_in_keys(num_cameras, state=state_dim > 0)
        self.out_features = self.net.out_features

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        self._check(inputs)
        return self.net(*inputs)


class FrozenEncoder(Encoder):
    """A frozen view of another encoder (the future head's target): no gradients, eval mode.

    The wrapped module is shared, not copied; its parameters are not part of this module's
    ``parameters()`` (so an optimizer over a model holding the target never sees them).

    Args:
        encoder: a module with ``out_features`` (``in_keys`` optional, default ``observation``).

    Examples:
        >>> src = MLPBackbone(3, out_features=4)
        >>> tgt = FrozenEncoder(src)
        >>> z = tgt(torch.randn(2, 3))
        >>> z.shape, z.requires_grad, len(list(tgt.parameters()))
        (torch.Size([2, 4]), False, 0)
    """

    def __init__(self, encoder: nn.Module):
        super().__init__()
        self.__dict__["_target"] = encoder  # not registered: stays out of parameters() / state_dict()
        self.in_keys = list(getattr(encoder, "in_keys", obs_keys("state")))
        self.out_features = int(encoder.out_features)

    @property
    def target(self) -> nn.Module:
        """The wrapped encoder."""
        return self.__dict__["_target"]

    @torch.no_grad()
    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        was_training = self.target.training
        self.target.eval()
        try:
            return self.target(*inputs)
        finally:
            self.target.train(was_training)
