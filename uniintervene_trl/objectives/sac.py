"""SAC learner with HIL-SERL's update schedule (critic-to-actor ratio) on TorchRL's SACLoss.

:class:`SACLearner` owns a :class:`torchrl.objectives.SACLoss` (twin critic, SAC v2: no
separate value net), its three Adam optimizers and a :class:`~torchrl.objectives.SoftUpdate`
of the target critic. One :meth:`SACLearner.update` is one HIL-SERL learner step:
``cta_ratio - 1`` critic-only updates, then one critic + actor + temperature update, each on
a fresh batch. The number of learner steps per env step (UTD) is the trainer's business.

Defaults are HIL-SERL's (``examples/experiments/config.py``, ``utils/launcher.py``):
discount 0.97, batch 256, lr 3e-4 everywhere, initial temperature 1e-2, tau 0.005,
``cta_ratio`` 2. Deviation: TorchRL's SAC v2 target includes the entropy bonus
(HIL-SERL sets ``backup_entropy=False``); with temperature 1e-2 the difference is small.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import SACLoss, SoftUpdate

from ..modules.encoders import random_shift

__all__ = ["SACConfig", "SACLearner"]


@dataclass
class SACConfig:
    """Hyper-parameters of the SAC learner (HIL-SERL defaults).

    Args:
        gamma: discount.
        lr: learning rate of actor, critic and temperature.
        alpha_init: initial temperature.
        tau: target-critic Polyak rate.
        batch_size: batch size of each update.
        cta_ratio: critic updates per actor update (HIL-SERL ``cta_ratio``).
        num_qvalue_nets: critic ensemble size (twin critic).
        grad_clip: max gradient norm (``None``: no clipping).
        image_shift: DrQ random-shift pad for pixel keys (0 disables).
    """

    gamma: float = 0.97
    lr: float = 3e-4
    alpha_init: float = 1e-2
    tau: float = 0.005
    batch_size: int = 256
    cta_ratio: int = 2
    num_qvalue_nets: int = 2
    grad_clip: float | None = None
    image_shift: int = 4

    def __post_init__(self):
        if self.cta_ratio < 1:
            raise ValueError(f"cta_ratio must be >= 1, got {self.cta_ratio}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")


class SACLearner(nn.Module):
    """SACLoss + optimizers + target updates, stepping with a critic-to-actor ratio.

    Args:
        actor: tanh-Gaussian actor (e.g. from :func:`~uniintervene_trl.modules.make_sac_modules`).
        critic: Q-value operator (duplicated into ``num_qvalue_nets`` critics).
        config: hyper-parameters.
        pixel_keys: observation keys augmented with DrQ random shift (root and ``"next"``).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> from uniintervene_trl.modules import make_sac_modules
        >>> actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (7,)), state_dim=4, hidden=(32, 32))
        >>> learner = SACLearner(actor, critic, SACConfig(batch_size=8))
        >>> batch = lambda n: TensorDict({"observation": torch.randn(n, 4), "action": torch.rand(n, 7) * 2 - 1,
        ...     "next": {"observation": torch.randn(n, 4), "reward": torch.zeros(n, 1),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
        >>> metrics = learner.update(batch)
        >>> sorted(metrics)[:3]
        ['alpha', 'entropy', 'loss_actor']
    """

    def __init__(self, actor, critic, config: SACConfig | None = None, pixel_keys: tuple[str, ...] = ()):
        super().__init__()
        self.config = cfg = config or SACConfig()
        self.actor = actor
        self.loss = SACLoss(
            actor,
            critic,
            num_qvalue_nets=cfg.num_qvalue_nets,
            loss_function="l2",
            alpha_init=cfg.alpha_init,
            delay_qvalue=True,
        )
        self.loss.make_value_estimator(gamma=cfg.gamma)
        _ = self.loss.target_entropy  # materialize the lazy buffer so that state dicts always match
        self.target_updater = SoftUpdate(self.loss, tau=cfg.tau)
        self.optim_actor = torch.optim.Adam(self.loss.actor_network_params.flatten_keys().values(), lr=cfg.lr)
        self.optim_critic = torch.optim.Adam(self.loss.qvalue_network_params.flatten_keys().values(), lr=cfg.lr)
        self.optim_alpha = torch.optim.Adam([self.loss.log_alpha], lr=cfg.lr)
        self.pixel_keys = tuple(pixel_keys)
        self.num_updates = 0

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"actor": self.optim_actor, "critic": self.optim_critic, "alpha": self.optim_alpha}

    def _augment(self, batch: TensorDictBase) -> TensorDictBase:
        if self.config.image_shift and self.pixel_keys:
            for key in self.pixel_keys:
                for k in (key, ("next", key)):
                    if k in batch.keys(True, True):
                        batch.set(k, random_shift(batch.get(k), self.config.image_shift))
        return batch

    def _step(self, optim: torch.optim.Optimizer, loss: torch.Tensor) -> None:
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if self.config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_([p for g in optim.param_groups for p in g["params"]],
                                           self.config.grad_clip)
        optim.step()

    def critic_update(self, batch: TensorDictBase) -> torch.Tensor:
        """One critic-only update on ``batch``; returns the critic loss."""
        loss_q, _ = self.loss.qvalue_v2_loss(self._augment(batch))
        loss_q = loss_q.mean()
        self._step(self.optim_critic, loss_q)
        self.target_updater.step()
        return loss_q.detach()

    def update(self, sample: Callable[[int], TensorDictBase]) -> dict[str, float]:
        """One learner step: ``cta_ratio - 1`` critic updates, then a full update.

        Args:
            sample: ``batch_size -> batch`` (e.g. ``replay_buffer.sample``).

        Returns:
            Scalar metrics of the full update.
        """
        cfg = self.config
        for _ in range(cfg.cta_ratio - 1):
            self.critic_update(sample(cfg.batch_size))
        batch = self._augment(sample(cfg.batch_size))
        out = self.loss(batch)
        # critic, actor and temperature have disjoint parameters: one backward, three steps
        for opt in (self.optim_critic, self.optim_actor, self.optim_alpha):
            opt.zero_grad(set_to_none=True)
        (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
        if cfg.grad_clip is not None:
            for opt in (self.optim_critic, self.optim_actor):
                torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]], cfg.grad_clip)
        for opt in (self.optim_critic, self.optim_actor, self.optim_alpha):
            opt.step()
        self.target_updater.step()
        self.num_updates += 1
        return {k: float(v.detach()) for k, v in out.items()}
