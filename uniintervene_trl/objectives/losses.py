"""Loss functions shared by the critics: the binary focal loss of the trigger head.

Written here because torchvision (whose ``sigmoid_focal_loss`` this matches) is not a
dependency.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

__all__ = ["binary_focal_loss", "reduce_loss"]


def reduce_loss(loss: torch.Tensor, reduction: Literal["none", "mean", "sum"]) -> torch.Tensor:
    """Apply a ``"none"`` / ``"mean"`` / ``"sum"`` reduction to an element-wise loss.

    Examples:
        >>> reduce_loss(torch.tensor([1.0, 3.0]), "mean")
        tensor(2.)
    """
    if reduction == "none":
        return loss
    if reduction == "mean":
        return loss.mean()
    if reduction == "sum":
        return loss.sum()
    raise ValueError(f"reduction must be 'none', 'mean' or 'sum', got {reduction!r}")


def binary_focal_loss(
    logits: torch.Tensor,
    targets: torch.Tensor,
    alpha: float | None = 0.75,
    gamma: float = 2.0,
    reduction: Literal["none", "mean", "sum"] = "mean",
) -> torch.Tensor:
    """Binary focal loss on logits (Lin et al. 2017), the trigger-head loss (Appendix "Temporal Value-Risk Trigger").

    ``loss = alpha_t (1 - p_t)^gamma BCE(logits, targets)`` with ``p = sigmoid(logits)``,
    ``p_t = p y + (1 - p)(1 - y)`` and ``alpha_t = alpha y + (1 - alpha)(1 - y)``: with the
    paper's ``alpha = 0.75`` the (rare) positive trigger labels are up-weighted and
    ``gamma = 2`` down-weights easy examples. Soft targets in ``[0, 1]`` follow the same
    formula. ``1 - p_t`` is computed from ``sigmoid(+-logits)`` (no cancellation for
    confident predictions).

    Args:
        logits: raw scores, any shape.
        targets: labels in ``[0, 1]``, broadcastable to ``logits``.
        alpha: weight of the positives (negatives get ``1 - alpha``); ``None``: no weighting.
        gamma: focusing exponent (``0`` gives the (alpha-weighted) BCE).
        reduction: ``"none"``, ``"mean"`` or ``"sum"``.

    Examples:
        >>> x, y = torch.tensor([2.0, -1.0]), torch.tensor([1.0, 0.0])
        >>> binary_focal_loss(x, y, reduction="none")
        tensor([0.0014, 0.0057])
        >>> torch.allclose(binary_focal_loss(x, y, alpha=None, gamma=0.0),
        ...                torch.nn.functional.binary_cross_entropy_with_logits(x, y))
        True
    """
    targets = targets.to(logits.dtype)
    ce = F.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    one_minus_pt = torch.sigmoid(logits) * (1 - targets) + torch.sigmoid(-logits) * targets
    loss = ce * one_minus_pt.pow(gamma) if gamma != 0 else ce
    if alpha is not None:
        loss = (alpha * targets + (1 - alpha) * (1 - targets)) * loss
    return reduce_loss(loss, reduction)
