"""Encoders: DrQ random shift (written without torchvision) and the SAC pixel encoder."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from uniintervene_trl.modules.encoders import PixelStateEncoder, random_shift


def test_random_shift_is_a_crop_of_the_replicate_padded_image():
    pad, n = 2, 64
    x = torch.randn(n, 3, 6, 6)
    out = random_shift(x, pad, generator=torch.Generator().manual_seed(0))
    padded = F.pad(x, (pad,) * 4, mode="replicate")
    offsets = []
    for i in range(n):
        hits = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                if torch.equal(out[i], padded[i, :, dy:dy + 6, dx:dx + 6])]
        assert hits, f"image {i} is not a {2 * pad + 1}x{2 * pad + 1}-offset crop"
        offsets.append(hits[0])
    # independent offsets per image, covering the extremes of the range
    assert len(set(offsets)) > 10
    assert {dy for dy, _ in offsets} == set(range(2 * pad + 1))


def test_random_shift_keeps_leading_dims_and_pad_zero_is_identity():
    x = torch.rand(2, 5, 3, 8, 8)  # [B, T, C, H, W]
    assert random_shift(x, 3).shape == x.shape
    assert random_shift(x, 0) is x


def test_pixel_state_encoder_reads_every_input():
    enc = PixelStateEncoder(2, 4, image_size=32, camera_features=8, state_features=8)
    a, b, s = torch.rand(3, 3, 32, 32), torch.rand(3, 3, 32, 32), torch.rand(3, 4)
    base = enc(a, b, s)
    for changed in (enc(a + 1, b, s), enc(a, b + 1, s), enc(a, b, s + 1)):
        assert not torch.allclose(changed, base)
