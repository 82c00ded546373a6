"""Continuous chunk heads of the recovery policy, beside FAST: an L1 chunk regression and flow matching.

Both read the recovery policy's context vector (``o_t``, goal, instruction through the context
MLP of :class:`~uniintervene_trl.modules.recovery_policy.RecoveryPolicy`) and produce a whole
``H x D`` chunk in normalized action units at once, so no decode can be ill-formed:

* :class:`ChunkRegressionHead` (``head="l1"``): a LayerNorm MLP regresses the ``H * D``
  normalized actions directly under an L1 loss, as ACT does (Zhao et al. 2023, "Learning
  Fine-Grained Bimanual Manipulation with Low-Cost Hardware": an L1 reconstruction of the
  action chunk, which they found better than L2 for precise manipulation).
* :class:`FlowMatchingHead` (``head="flow"``): a conditional flow-matching action expert, as
  pi0 / pi0.5 decode actions (Black et al. 2024, "pi0: A Vision-Language-Action Flow Model for
  General Robot Control", Sec. IV; openpi's ``pi0.py``): with noise ``e ~ N(0, I)`` and a
  timestep ``t``, ``x_t = t e + (1 - t) a``, the network predicts the velocity ``u = e - a`` under
  an MSE loss; ``t`` is drawn as ``s * Beta(alpha, beta) + (1 - s)`` with ``alpha = 1.5,
  beta = 1, s = 0.999`` (pi0's distribution, weighted towards the noisy end); at inference
  ``steps`` forward-Euler steps integrate from ``t = 1`` (noise) to ``t = 0`` (pi0: 10). The
  velocity network is an MLP over ``[context, x_t, sinusoidal(t)]`` (pi0's action expert is
  a Transformer over the backbone's tokens; for state-mode sim the MLP is our substitution).
  ``prediction="velocity"`` is pi0's parameterization (the MLP outputs ``u``).
  ``prediction="sample"`` (our default) has the MLP output the clean chunk ``a_hat`` under an
  MSE loss and integrates the same ODE with ``u = (x_t - a_hat) / max(t, 0.05)`` (the
  x-prediction of Li & He 2025, "Back to Basics: Let Denoising Generative Models Denoise"):
  a small MLP cannot easily carry the 56-d noise through to its output, which ``u`` needs at
  ``t`` near 1. Measured on 8 random 8 x 7 chunks (MLP 64 x 64, Adam 3e-3): chunk RMSE 0.83 /
  0.51 after 300 / 1500 steps with velocity prediction, 0.020 / 0.007 with sample prediction
  (target std 0.64).

Examples:
    >>> head = ChunkRegressionHead(16, horizon=8, action_dim=7, hidden=(32,))
    >>> ctx, target = torch.zeros(4, 16), torch.zeros(4, 8, 7)
    >>> head.loss(ctx, target).shape, head.sample(ctx).shape
    (torch.Size([4]), torch.Size([4, 8, 7]))
    >>> flow = FlowMatchingHead(16, horizon=8, action_dim=7, hidden=(32,), steps=4)
    >>> flow.loss(ctx, target).shape, flow.sample(ctx, generator=torch.Generator().manual_seed(0)).shape
    (torch.Size([4]), torch.Size([4, 8, 7]))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from .encoders import mlp

__all__ = ["ChunkRegressionHead", "FlowMatchingHead", "FlowPrediction", "sinusoidal_time_embedding"]

#: what the flow head's network outputs: the clean chunk (x-prediction) or the velocity (pi0)
FlowPrediction = Literal["sample", "velocity"]


def sinusoidal_time_embedding(t: torch.Tensor, dim: int, max_period: float = 100.0) -> torch.Tensor:
    """``[sin(w_k t), cos(w_k t)]`` features ``[..., dim]`` of timesteps ``t`` ``[...]`` in ``[0, 1]``.

    Frequencies are geometric from 1 to ``max_period`` (pi0 embeds its flow timestep the same way).

    Examples:
        >>> sinusoidal_time_embedding(torch.tensor([0.0, 1.0]), 4).shape
        torch.Size([2, 4])
    """
    if dim < 2 or dim % 2:
        raise ValueError(f"dim must be a positive even number, got {dim}")
    freqs = torch.exp(torch.linspace(0.0, math.log(max_period), dim // 2, device=t.device, dtype=t.dtype))
    angles = t.unsqueeze(-1) * freqs * (2 * math.pi)
    return torch.cat([angles.sin(), angles.cos()], -1)


class ChunkRegressionHead(nn.Module):
    """Direct ``H x D`` chunk regression with an L1 loss (``head="l1"``, ACT's loss).

    Args:
        width: the context vector's size.
        horizon: chunk length ``H``.
        action_dim: action dimension ``D``.
        hidden: hidden widths of the LayerNorm MLP.
    """

    def __init__(self, width: int, horizon: int, action_dim: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.horizon, self.action_dim = int(horizon), int(action_dim)
        self.net = mlp(width, tuple(hidden), self.horizon * self.action_dim)

    def forward(self, ctx: torch.Tensor) -> torch.Tensor:
        """Normalized chunks ``[N, H, D]`` of contexts ``[N, width]``."""
        return self.net(ctx).reshape(*ctx.shape[:-1], self.horizon, self.action_dim)

    def loss(self, ctx: torch.Tensor, target: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Per-row mean L1 distance ``[N]`` to the normalized target chunks ``[N, H, D]`` (``generator`` unused)."""
        return F.l1_loss(self(ctx), target, reduction="none").flatten(1).mean(-1)

    def sample(self, ctx: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The regressed chunk (deterministic; ``generator`` unused)."""
        return self(ctx)


class FlowMatchingHead(nn.Module):
    """Conditional flow matching over the normalized chunk (``head="flow"``, pi0's action decoding).

    Args:
        width: the context vector's size.
        horizon: chunk length ``H``.
        action_dim: action dimension ``D``.
        hidden: hidden widths of the velocity MLP.
        steps: forward-Euler integration steps at inference (pi0: 10).
        time_alpha: ``alpha`` of the timestep's Beta distribution (pi0: 1.5).
        time_beta: ``beta`` of the timestep's Beta distribution (pi0: 1).
        time_dim: size of the sinusoidal timestep embedding.
        time_scale: ``s`` in ``t = s * Beta + (1 - s)``, which keeps ``t`` off 0 (pi0: 0.999).
        prediction: what the MLP outputs: ``"sample"`` (the clean chunk, x-prediction) or
            ``"velocity"`` (pi0's ``u``).
    """

    #: the floor of ``t`` in ``u = (x_t - a_hat) / t`` of sample prediction
    min_time_divisor = 0.05

    def __init__(self, width: int, horizon: int, action_dim: int, hidden: Sequence[int] = (256, 256), *,
                 steps: int = 10, time_alpha: float = 1.5, time_beta: float = 1.0, time_dim: int = 32,
                 time_scale: float = 0.999, prediction: FlowPrediction = "sample"):
        super().__init__()
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        if prediction not in ("sample", "velocity"):
            raise ValueError(f"prediction must be 'sample' or 'velocity', got {prediction!r}")
        self.prediction = prediction
        if not (time_alpha > 0 and time_beta > 0 and 0 < time_scale <= 1):
            raise ValueError(f"invalid timestep distribution: Beta({time_alpha}, {time_beta}), scale {time_scale}")
        self.horizon, self.action_dim = int(horizon), int(action_dim)
        self.steps, self.time_dim, self.time_scale = int(steps), int(time_dim), float(time_scale)
        self.time_alpha, self.time_beta = float(time_alpha), float(time_beta)
        size = self.horizon * self.action_dim
        self.net = mlp(width + size + self.time_dim, tuple(hidden), size)

    def _output(self, ctx: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The MLP's output ``[N, H, D]``: the clean chunk or the velocity (:attr:`prediction`)."""
        feats = torch.cat([ctx, x_t.flatten(-2), sinusoidal_time_embedding(t, self.time_dim)], -1)
        return self.net(feats).reshape(x_t.shape)

    def velocity(self, ctx: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Predicted velocity ``[N, H, D]`` at noisy chunks ``x_t`` ``[N, H, D]`` and timesteps ``t`` ``[N]``."""
        out = self._output(ctx, x_t, t)
        if self.prediction == "velocity":
            return out
        return (x_t - out) / t.clamp_min(self.min_time_divisor).view(-1, *([1] * (x_t.ndim - 1)))

    def sample_time(self, n: int, device: torch.device, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` training timesteps ``s * Beta(alpha, beta) + (1 - s)``.

        With ``beta = 1`` (pi0's) by the inverse CDF ``u ** (1 / alpha)`` of a uniform draw (uses
        ``generator``); otherwise with ``torch.distributions.Beta`` (the global generator).
        """
        if self.time_beta == 1.0:
            x = torch.rand(n, generator=generator, device=device) ** (1.0 / self.time_alpha)
        else:
            x = torch.distributions.Beta(torch.tensor(self.time_alpha, device=device),
                                         torch.tensor(self.time_beta, device=device)).sample((n,))
        return self.time_scale * x + (1.0 - self.time_scale)

    def loss(self, ctx: torch.Tensor, target: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """Per-row flow-matching MSE ``[N]`` on normalized target chunks ``a`` ``[N, H, D]``.

        ``|u(x_t, t) - (e - a)|^2`` with velocity prediction, ``|a_hat(x_t, t) - a|^2`` with sample
        prediction.
        """
        n = target.shape[0]
        t = self.sample_time(n, target.device, generator).to(target.dtype)
        noise = torch.randn(target.shape, generator=generator, device=target.device, dtype=target.dtype)
        tt = t.view(n, 1, 1)
        x_t = tt * noise + (1.0 - tt) * target
        out = self._output(ctx, x_t, t)
        goal = noise - target if self.prediction == "velocity" else target
        return F.mse_loss(out, goal, reduction="none").flatten(1).mean(-1)

    def sample(self, ctx: torch.Tensor, generator: torch.Generator | None = None, steps: int | None = None
               ) -> torch.Tensor:
        """Integrate ``dx/dt = v`` from noise at ``t = 1`` to a chunk at ``t = 0`` (forward Euler)."""
        steps = self.steps if steps is None else int(steps)
        n = ctx.shape[0]
        x = torch.randn((n, self.horizon, self.action_dim), generator=generator, device=ctx.device, dtype=ctx.dtype)
        dt = 1.0 / steps
        for k in range(steps):
            t = torch.full((n,), 1.0 - k * dt, device=ctx.device, dtype=ctx.dtype)
            x = x - dt * self.velocity(ctx, x, t)
        return x
