"""Binary focal loss of the trigger head against its formula."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from uniintervene_trl.objectives import binary_focal_loss, reduce_loss


def focal_reference(x: torch.Tensor, y: torch.Tensor, alpha, gamma: float) -> torch.Tensor:
    """Direct re-implementation (the torchvision ``sigmoid_focal_loss`` formulation)."""
    p = torch.sigmoid(x)
    ce = F.binary_cross_entropy_with_logits(x, y, reduction="none")
    p_t = p * y + (1 - p) * (1 - y)
    loss = ce * (1 - p_t) ** gamma
    if alpha is not None:
        loss = (alpha * y + (1 - alpha) * (1 - y)) * loss
    return loss


def test_focal_by_hand():
    # positive, logit 1: p = sigmoid(1); loss = 0.75 (1 - p)^2 (-log p)
    p = 1 / (1 + math.exp(-1.0))
    pos = 0.75 * (1 - p) ** 2 * -math.log(p)
    # negative, logit 0.5: p = sigmoid(0.5); loss = 0.25 p^2 (-log(1 - p))
    q = 1 / (1 + math.exp(-0.5))
    neg = 0.25 * q**2 * -math.log(1 - q)
    x = torch.tensor([1.0, 0.5], dtype=torch.float64)
    y = torch.tensor([1.0, 0.0], dtype=torch.float64)
    got = binary_focal_loss(x, y, reduction="none")
    assert got.tolist() == pytest.approx([pos, neg], rel=1e-12)
    assert float(binary_focal_loss(x, y)) == pytest.approx((pos + neg) / 2, rel=1e-12)
    assert float(binary_focal_loss(x, y, reduction="sum")) == pytest.approx(pos + neg, rel=1e-12)


def test_alpha_weights_positives():
    # same margin, opposite classes: the ratio is alpha / (1 - alpha) = 3
    x = torch.tensor([-0.7, 0.7])
    y = torch.tensor([1.0, 0.0])
    pos, neg = binary_focal_loss(x, y, reduction="none")
    assert float(pos / neg) == pytest.approx(3.0, rel=1e-5)
    pos, neg = binary_focal_loss(x, y, alpha=None, reduction="none")
    assert float(pos / neg) == pytest.approx(1.0, rel=1e-5)


@pytest.mark.parametrize("alpha,gamma", [(0.75, 2.0), (0.25, 2.0), (None, 1.5), (0.5, 0.0), (0.9, 3.0)])
def test_focal_matches_reference_random(alpha, gamma):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(64, 5, generator=g, dtype=torch.float64) * 3
    hard = (torch.rand(64, 5, generator=g) < 0.2).double()
    soft = torch.rand(64, 5, generator=g, dtype=torch.float64)
    for y in (hard, soft):
        ref = focal_reference(x, y, alpha, gamma)
        assert torch.allclose(binary_focal_loss(x, y, alpha, gamma, "none"), ref, atol=1e-12)
        assert torch.allclose(binary_focal_loss(x, y, alpha, gamma), ref.mean(), atol=1e-12)
    # bool targets are accepted
    assert torch.allclose(binary_focal_loss(x, hard.bool(), alpha, gamma), focal_reference(x, hard, alpha, gamma).mean())


def test_focal_special_cases_and_gradients():
    x = torch.randn(32)
    y = (torch.rand(32) < 0.3).float()
    # gamma = 0 and no alpha: plain BCE
    assert torch.allclose(binary_focal_loss(x, y, alpha=None, gamma=0.0),
                          F.binary_cross_entropy_with_logits(x, y))
    # focusing: never above the alpha-weighted BCE
    assert (binary_focal_loss(x, y, gamma=2.0, reduction="none")
            <= binary_focal_loss(x, y, gamma=0.0, reduction="none") + 1e-7).all()
    # confident logits: finite loss and gradients, easy examples ~0, hard ones large
    big = torch.tensor([80.0, -80.0, 80.0, -80.0], requires_grad=True)
    t = torch.tensor([1.0, 0.0, 0.0, 1.0])
    loss = binary_focal_loss(big, t, reduction="none")
    assert torch.isfinite(loss).all()
    assert loss[0] == 0 and loss[1] == 0
    assert loss.detach()[2:].tolist() == pytest.approx([0.25 * 80.0, 0.75 * 80.0])
    loss.sum().backward()
    assert torch.isfinite(big.grad).all()
    with pytest.raises(ValueError):
        reduce_loss(loss, "avg")  # type: ignore[arg-type]
