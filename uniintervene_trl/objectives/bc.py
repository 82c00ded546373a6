"""Behaviour cloning on demonstrations (the paper's pi0.5-SFT row, with a small MLP policy).

Maximum likelihood of the demonstrated (executed) actions under the tanh-Gaussian actor,
through TorchRL's :class:`~torchrl.objectives.BCLoss`. Demonstrated actions are clipped to
``[-1 + eps, 1 - eps]`` (gripper commands are exactly +-1, where the tanh log-density is
infinite).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torchrl.objectives import BCLoss

__all__ = ["BCConfig", "train_bc"]


@dataclass
class BCConfig:
    """Behaviour-cloning hyper-parameters.

    Args:
        steps: gradient steps.
        batch_size: batch size.
        lr: Adam learning rate.
        weight_decay: AdamW weight decay.
        action_eps: demonstrated actions are clipped to ``[-1 + eps, 1 - eps]``.
        seed: sampling seed.
    """

    steps: int = 5_000
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-4
    action_eps: float = 1e-3
    seed: int = 0


def train_bc(actor, demos: TensorDictBase, config: BCConfig | None = None) -> list[float]:
    """Fit ``actor`` to the demo transitions; returns the loss curve (one value per 100 steps).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from uniintervene_trl.modules import make_sac_modules
        >>> actor, _ = make_sac_modules(Bounded(-1.0, 1.0, (7,)), state_dim=3, hidden=(32, 32))
        >>> obs = torch.randn(512, 3)
        >>> demos = TensorDict({"observation": obs, "action": torch.tanh(obs.sum(-1, keepdim=True)).expand(512, 7)}, [512])
        >>> curve = train_bc(actor, demos, BCConfig(steps=300, batch_size=64))
        >>> curve[-1] < curve[0]
        True
    """
    cfg = config or BCConfig()
    loss_fn = BCLoss(actor)
    opt = torch.optim.AdamW(loss_fn.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    data = demos.reshape(-1).clone()
    lim = 1.0 - cfg.action_eps
    data.set("action", data.get("action").clamp(-lim, lim))
    gen = torch.Generator().manual_seed(cfg.seed)
    curve, running = [], 0.0
    for step in range(cfg.steps):
        idx = torch.randint(0, data.shape[0], (cfg.batch_size,), generator=gen)
        loss = loss_fn(data[idx])["loss_bc"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        running += float(loss.detach())
        if (step + 1) % 100 == 0 or step + 1 == cfg.steps:
            curve.append(running / ((step % 100) + 1))
            running = 0.0
    return curve
