"""Observation encoders: a LayerNorm MLP for state vectors and a small CNN for pixels.

No pretrained weights can be downloaded here, so the defaults are small from-scratch
networks (HIL-SERL uses a pretrained ResNet-10; DrQ-style random-shift augmentation is
what makes a from-scratch CNN work, see :func:`random_shift`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["mlp", "FlatEncoder", "MLPEncoder", "ConvEncoder", "PixelStateEncoder", "random_shift"]


def mlp(in_features: int, hidden: Sequence[int], out_features: int | None, *, layer_norm: bool = True,
        activation: type[nn.Module] = nn.ReLU, final_activation: bool = False) -> nn.Sequential:
    """``Linear -> [LayerNorm] -> activation`` blocks, then an optional output layer.

    Examples:
        >>> mlp(4, (8, 8), 2)(torch.zeros(3, 4)).shape
        torch.Size([3, 2])
    """
    layers: list[nn.Module] = []
    d = in_features
    for h in hidden:
        layers.append(nn.Linear(d, h))
        if layer_norm:
            layers.append(nn.LayerNorm(h))
        layers.append(activation())
        d = h
    if out_features is not None:
        layers.append(nn.Linear(d, out_features))
        if final_activation:
            layers.append(activation())
    return nn.Sequential(*layers)


class FlatEncoder(nn.Module):
    """Passes a state vector through unchanged (HIL-SERL's state-based SAC: heads read the
    state directly), optionally with a fixed affine scaling ``(x - loc) / scale``.

    Args:
        in_features: state dimension.
        loc: fixed per-dimension offset (``None``: no scaling). Kept as a buffer (saved with
            the network, never trained).
        scale: fixed per-dimension scale (positive), with ``loc``.

    Examples:
        >>> FlatEncoder(20)(torch.zeros(5, 20)).shape
        torch.Size([5, 20])
        >>> FlatEncoder(2, loc=torch.tensor([1.0, 0.0]), scale=torch.tensor([2.0, 0.5]))(torch.ones(1, 2))
        tensor([[0., 2.]])
    """

    def __init__(self, in_features: int, loc: torch.Tensor | None = None, scale: torch.Tensor | None = None):
        super().__init__()
        self.out_features = in_features
        if (loc is None) != (scale is None):
            raise ValueError("FlatEncoder: give both loc and scale, or neither")
        if loc is not None:
            loc, scale = torch.as_tensor(loc, dtype=torch.float32), torch.as_tensor(scale, dtype=torch.float32)
            if loc.shape != (in_features,) or scale.shape != (in_features,):
                raise ValueError(f"FlatEncoder: loc and scale must have shape ({in_features},), "
                                 f"got {tuple(loc.shape)} and {tuple(scale.shape)}")
            if not (scale > 0).all():
                raise ValueError("FlatEncoder: scale must be positive")
            self.register_buffer("loc", loc.clone())
            self.register_buffer("scale", scale.clone())
        self.scaled = loc is not None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.loc) / self.scale if self.scaled else x


class MLPEncoder(nn.Module):
    """State-vector encoder: LayerNorm MLP (the default for ``obs_mode="state"``).

    Args:
        in_features: state dimension.
        hidden: hidden widths.
        out_features: feature dimension.

    Examples:
        >>> MLPEncoder(20, out_features=32)(torch.zeros(5, 20)).shape
        torch.Size([5, 32])
    """

    def __init__(self, in_features: int, hidden: Sequence[int] = (256,), out_features: int = 256):
        super().__init__()
        self.out_features = out_features
        self.net = mlp(in_features, hidden, out_features, final_activation=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class ConvEncoder(nn.Module):
    """Small DrQ-style CNN for one camera: 4 conv layers (first with stride 2), then a
    LayerNorm-tanh projection.

    Args:
        in_channels: image channels (3).
        image_size: square image resolution.
        channels: conv widths.
        out_features: feature dimension.

    Examples:
        >>> ConvEncoder(3, 32, out_features=16)(torch.zeros(2, 3, 32, 32)).shape
        torch.Size([2, 16])
    """

    def __init__(self, in_channels: int = 3, image_size: int = 128, channels: Sequence[int] = (32, 32, 32, 32),
                 out_features: int = 64):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for i, ch in enumerate(channels):
            layers += [nn.Conv2d(c, ch, 3, stride=2 if i == 0 else 1), nn.ReLU()]
            c = ch
        self.conv = nn.Sequential(*layers)
        with torch.no_grad():
            n = self.conv(torch.zeros(1, in_channels, image_size, image_size)).numel()
        self.proj = nn.Sequential(nn.Linear(n, out_features), nn.LayerNorm(out_features), nn.Tanh())
        self.out_features = out_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch = x.shape[:-3]
        h = self.conv(x.reshape(-1, *x.shape[-3:]))
        return self.proj(h.flatten(1)).reshape(*batch, -1)


class PixelStateEncoder(nn.Module):
    """Encodes several cameras (one CNN each) and a proprio vector into one feature vector.

    Args:
        num_cameras: number of image inputs (given first, then the state vector).
        state_dim: proprio dimension (0 for none).
        image_size: camera resolution.
        camera_features: features per camera.
        state_features: features of the proprio MLP.

    Examples:
        >>> enc = PixelStateEncoder(2, 20, image_size=32, camera_features=8, state_features=8)
        >>> enc(torch.zeros(4, 3, 32, 32), torch.zeros(4, 3, 32, 32), torch.zeros(4, 20)).shape
        torch.Size([4, 24])
    """

    def __init__(self, num_cameras: int = 2, state_dim: int = 20, image_size: int = 128,
                 camera_features: int = 64, state_features: int = 64):
        super().__init__()
        self.cameras = nn.ModuleList(
            ConvEncoder(3, image_size, out_features=camera_features) for _ in range(num_cameras)
        )
        self.state = MLPEncoder(state_dim, (state_features,), state_features) if state_dim else None
        self.out_features = num_cameras * camera_features + (state_features if state_dim else 0)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        n = len(self.cameras)
        feats = [enc(x) for enc, x in zip(self.cameras, inputs[:n])]
        if self.state is not None:
            feats.append(self.state(inputs[n]))
        return torch.cat(feats, -1)


def random_shift(x: torch.Tensor, pad: int = 4, generator: torch.Generator | None = None) -> torch.Tensor:
    """DrQ random-shift augmentation: replicate-pad by ``pad`` and crop back at a random
    integer offset, independently per image (written here: no torchvision).

    Args:
        x: images ``[..., C, H, W]``.
        pad: maximum shift in pixels.
        generator: optional RNG.

    Examples:
        >>> x = torch.arange(16.).reshape(1, 1, 4, 4)
        >>> random_shift(x, pad=0).equal(x)
        True
        >>> random_shift(x, pad=2).shape
        torch.Size([1, 1, 4, 4])
    """
    if pad == 0:
        return x
    batch = x.shape[:-3]
    c, h, w = x.shape[-3:]
    flat = x.reshape(-1, c, h, w)
    n = flat.shape[0]
    padded = F.pad(flat, (pad, pad, pad, pad), mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (n,), generator=generator, device=x.device)
    dy = torch.randint(0, 2 * pad + 1, (n,), generator=generator, device=x.device)
    rows = (torch.arange(h, device=x.device)[None, :] + dy[:, None])  # [n, h]
    cols = (torch.arange(w, device=x.device)[None, :] + dx[:, None])  # [n, w]
    idx_n = torch.arange(n, device=x.device)[:, None, None]
    out = padded.permute(0, 2, 3, 1)[idx_n, rows[:, :, None], cols[:, None, :]]  # [n, h, w, c]
    return out.permute(0, 3, 1, 2).reshape(*batch, c, h, w)
