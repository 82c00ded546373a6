"""SAC learner with HIL-SERL's update schedule (critic-to-actor ratio) and SAC switches.

:class:`SACLearner` owns a twin critic (SAC v2: no separate value net), its Polyak target,
the learnable temperature, three Adam optimizers (actor / critic / temperature) and one of
two implementations of the losses:

- ``impl="fused"`` (default): :class:`~uniintervene_trl.objectives.sac_fused.FusedSAC`, one
  plain-PyTorch function of the batch tensors (critic ensemble vmapped over stacked
  parameters, fused Adam, foreach Polyak update, optionally ``torch.compile``-d).
- ``impl="torchrl"``: :class:`torchrl.objectives.SACLoss` + :class:`~torchrl.objectives.SoftUpdate`
  (the reference; it only computes SACLoss's variant: ``backup_entropy=True``,
  ``actor_q_reduction="min"``).

One :meth:`SACLearner.update` is one HIL-SERL learner step: ``cta_ratio - 1`` critic-only
updates, then one critic + actor + temperature update, each on a fresh batch. The number
of learner steps per env step (UTD) is the trainer's business.

Defaults are HIL-SERL's (``examples/experiments/config.py``, ``serl_launcher/utils/launcher.py``,
``serl_launcher/agents/continuous/sac.py`` at rail-berkeley/hil-serl 5d02aed): discount
0.97, batch 256, lr 3e-4 everywhere, initial temperature 1e-2, tau 0.005, ``cta_ratio`` 2,
target entropy ``-action_dim / 2``, no entropy backup, actor on the ensemble mean, critic
target on the ensemble min. The temperature loss is SACLoss's
``-log_alpha * (log_prob + target_entropy)`` (HIL-SERL uses a softplus Lagrange multiplier).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import SACLoss, SoftUpdate

from .._keys import INTERVENER_KEY, Intervener
from ..modules.encoders import random_shift
from .sac_fused import FusedSAC, compile_loss

__all__ = ["SACConfig", "SACLearner"]

logger = logging.getLogger(__name__)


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
        num_qvalue_nets: critic ensemble size (twin critic; RLPD: 10).
        num_min_qs: how many target members, drawn at random per update, the critic target
            takes the min over (RLPD ``num_min_qs = 2``; HIL-SERL ``critic_subsample_size``);
            ``None``: all of them (SACLoss, HIL-SERL's default). The fused learner only.
        grad_clip: max gradient norm of the critic and of the actor (``None``: no clipping).
        image_shift: DrQ random-shift pad for pixel keys (0 disables).
        target_entropy: temperature target; ``None``: ``-0.5 * active_action_dim``, as
            HIL-SERL's ``target_entropy = -actions.shape[-1] / 2``
            (``serl_launcher/agents/continuous/sac.py`` l.415).
        backup_entropy: subtract ``alpha * log_prob(a')`` from the next-state value in the
            critic target, SACLoss's ``r + discount * (1 - terminated) * (min Q' - alpha * log_prob)``
            (SACLoss always does: ``True``). HIL-SERL: ``backup_entropy=False``
            (``utils/launcher.py``); when on, HIL-SERL subtracts the entropy term outside the
            discount and mask (``sac.py`` l.185-187), which is not reproduced here.
        actor_q_reduction: how the actor loss reduces the critic ensemble. HIL-SERL's
            actor maximizes ``predicted_qs.mean(axis=0)`` (``sac.py`` l.224): ``"mean"``;
            SACLoss uses the min: ``"min"``. The critic target always uses the min over the
            ensemble, as both do (HIL-SERL ``target_next_qs.min(axis=0)``, ``sac.py`` l.176,
            after an optional random ``critic_subsample_size`` subset, ``None`` in HIL-SERL).
        bc_weight: weight of a behaviour-cloning term of the actor loss on the batch's
            human-tagged transitions (``intervener == 2``: demos and takeovers), the policy's
            mode regressed on the human's action (:meth:`FusedSAC.losses`, TD3+BC). 1.0: the
            adopted default (issue 22, 3 seeds at 30k steps; 0.5 against plain SAC: mean SR Pick
            68 -> 100, Tube 33 -> 70, RAM 23 -> 78, Wipe 0 -> 20, Fold 2 -> 100 %; 1.0 against
            0.5: Tube 70 -> 90, RAM 78 -> 88, Wipe 20 -> 80 %, Pick and Fold at 100 on the seeds
            run; the "defaults and why" table of ``docs/hil_serl.md``); 0: plain SAC (HIL-SERL,
            the paper; batches without an ``intervener`` tag need it). The fused learner only.
        bc_action: what the BC term regresses on the human's action: the policy's mode
            (``"mode"``, TD3+BC) or its reparametrized sample (``"sample"``: the mode's error
            plus the policy's variance, so the term also narrows the exploration noise where the
            human acted; issue 22: WipeWhiteboard's sampled policy keeps a pre-tanh scale of
            about 1 on its active dimensions and fails where its mode succeeds).
        bc_agentic: the BC term also imitates the agentic recovery's transitions (``intervener ==
            1``), not only the human's. With an intervention that holds control (issue 21) the agent
            acts on up to half the steps and the policy alone never learns them (RAMInsertion: SR
            35 % alone, 95 % with the agent on).
        n_step: return horizon of the stored transitions (see
            :func:`~uniintervene_trl.data.nstep_transitions`). The learner bootstraps with
            ``gamma ** steps_to_next_obs`` when batches carry ``"steps_to_next_obs"`` (else
            ``gamma``); with ``n_step > 1`` batches must carry it.
        impl: ``"fused"`` (plain PyTorch, the default) or ``"torchrl"`` (SACLoss).
        compile: ``torch.compile`` the fused loss (falls back to eager, with a warning, if
            compilation fails).

    Examples:
        >>> SACConfig().target_entropy is None, SACConfig(n_step=3).n_step
        (True, 3)
        >>> SACConfig(impl="torchrl")
        Traceback (most recent call last):
        ...
        ValueError: impl='torchrl' runs TorchRL's SACLoss, which backs up the entropy, takes the ensemble min in the actor loss and has no behaviour-cloning term: set backup_entropy=True, actor_q_reduction='min' and bc_weight=0, or use impl='fused'
    """

    gamma: float = 0.97
    lr: float = 3e-4
    alpha_init: float = 1e-2
    tau: float = 0.005
    batch_size: int = 256
    cta_ratio: int = 2
    num_qvalue_nets: int = 2
    num_min_qs: int | None = None
    grad_clip: float | None = None
    image_shift: int = 4
    target_entropy: float | None = None
    backup_entropy: bool = False
    actor_q_reduction: Literal["mean", "min"] = "mean"
    bc_weight: float = 1.0
    bc_action: Literal["mode", "sample"] = "mode"
    bc_agentic: bool = False
    n_step: int = 1
    impl: Literal["fused", "torchrl"] = "fused"
    compile: bool = True

    def __post_init__(self):
        if self.cta_ratio < 1:
            raise ValueError(f"cta_ratio must be >= 1, got {self.cta_ratio}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if self.lr <= 0 or self.alpha_init <= 0:
            raise ValueError(f"lr and alpha_init must be > 0, got {self.lr} and {self.alpha_init}")
        if self.batch_size < 1 or self.num_qvalue_nets < 1:
            raise ValueError(f"batch_size and num_qvalue_nets must be >= 1, got {self.batch_size} "
                             f"and {self.num_qvalue_nets}")
        if self.num_min_qs is not None and not 1 <= self.num_min_qs <= self.num_qvalue_nets:
            raise ValueError(f"num_min_qs must be in [1, num_qvalue_nets={self.num_qvalue_nets}], got {self.num_min_qs}")
        if self.grad_clip is not None and self.grad_clip <= 0:
            raise ValueError(f"grad_clip must be None or > 0, got {self.grad_clip}")
        if self.image_shift < 0:
            raise ValueError(f"image_shift must be >= 0, got {self.image_shift}")
        if self.n_step < 1:
            raise ValueError(f"n_step must be >= 1, got {self.n_step}")
        if self.actor_q_reduction not in ("mean", "min"):
            raise ValueError(f"actor_q_reduction must be 'mean' or 'min', got {self.actor_q_reduction!r}")
        if self.impl not in ("fused", "torchrl"):
            raise ValueError(f"impl must be 'fused' or 'torchrl', got {self.impl!r}")
        if self.bc_weight < 0:
            raise ValueError(f"bc_weight must be >= 0, got {self.bc_weight}")
        if self.bc_action not in ("mode", "sample"):
            raise ValueError(f"bc_action must be 'mode' or 'sample', got {self.bc_action!r}")
        if self.impl == "torchrl" and not (self.backup_entropy and self.actor_q_reduction == "min"
                                           and not self.bc_weight):
            raise ValueError("impl='torchrl' runs TorchRL's SACLoss, which backs up the entropy, takes the "
                             "ensemble min in the actor loss and has no behaviour-cloning term: set "
                             "backup_entropy=True, actor_q_reduction='min' and bc_weight=0, or use impl='fused'")
        if self.impl == "torchrl" and self.num_min_qs not in (None, self.num_qvalue_nets):
            raise ValueError("impl='torchrl' (SACLoss) takes the min over the whole target ensemble: num_min_qs "
                             "needs impl='fused'")


def _action_dim(actor: nn.Module) -> int | None:
    spec = getattr(actor, "spec", None)
    try:
        return int(spec["action"].shape[-1])
    except (KeyError, TypeError, AttributeError, IndexError):
        return None


class _Adam(torch.optim.Adam):
    """Adam whose ``load_state_dict`` keeps its own ``fused`` / ``foreach`` choice.

    (A checkpoint written by the other implementation carries its flags in the param groups.)
    """

    def load_state_dict(self, state_dict: dict) -> None:
        flags = [{k: g.get(k) for k in ("fused", "foreach")} for g in self.param_groups]
        super().load_state_dict(state_dict)
        for g, f in zip(self.param_groups, flags):
            g.update(f)


def _adam(params: list[torch.Tensor], lr: float, fused: bool) -> torch.optim.Adam:
    if fused:
        try:
            return _Adam(params, lr=lr, fused=True)
        except (RuntimeError, ValueError) as e:  # device / dtype without a fused kernel
            logger.info("fused Adam unavailable (%s); using foreach Adam", e)
        return _Adam(params, lr=lr, foreach=True)
    return _Adam(params, lr=lr)


class SACLearner(nn.Module):
    """Twin-critic SAC with a critic-to-actor ratio, Polyak targets and DrQ on pixel keys.

    Args:
        actor: tanh-Gaussian actor (e.g. from :func:`~uniintervene_trl.modules.make_sac_modules`).
            Its parameters are the ones trained (a collector acting with it stays in sync).
        critic: Q-value operator; the learner keeps ``num_qvalue_nets`` re-initialized
            copies stacked (the module passed in is only a template and is never trained).
        config: hyper-parameters.
        pixel_keys: observation keys augmented with DrQ random shift (root and ``"next"``).
        active_action_dim: action dimensions the policy really controls (default target
            entropy ``-active_action_dim / 2``); ``None``: the actor's action-spec dimension.
        device: where the learner computes; the networks (actor included) are moved there
            and every batch is moved there.

    Examples:
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> from uniintervene_trl.modules import make_sac_modules
        >>> actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (7,)), state_dim=4, hidden=(32, 32))
        >>> learner = SACLearner(actor, critic, SACConfig(batch_size=8, compile=False))
        >>> batch = lambda n: TensorDict({"observation": torch.randn(n, 4), "action": torch.rand(n, 7) * 2 - 1,
        ...     "intervener": torch.full((n, 1), 2),  # human rows: the BC term (bc_weight 1.0) imitates them
        ...     "next": {"observation": torch.randn(n, 4), "reward": torch.zeros(n, 1),
        ...              "done": torch.zeros(n, 1, dtype=torch.bool),
        ...              "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])
        >>> metrics = learner.update(batch)
        >>> sorted(metrics), learner.target_entropy
        (['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue'], -3.5)
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        config: SACConfig | None = None,
        pixel_keys: tuple[str, ...] = (),
        *,
        active_action_dim: int | None = None,
        device: str | torch.device = "cpu",
    ):
        super().__init__()
        self.config = cfg = config or SACConfig()
        self.device = torch.device(device)
        self.actor = actor
        action_dim = _action_dim(actor)
        if active_action_dim is None:
            if action_dim is None:
                raise ValueError("the actor has no action spec: pass active_action_dim")
            active_action_dim = action_dim
        elif active_action_dim < 1 or (action_dim is not None and active_action_dim > action_dim):
            raise ValueError(f"active_action_dim must be in [1, {action_dim}], got {active_action_dim}")
        self.active_action_dim = int(active_action_dim)
        target_entropy = cfg.target_entropy if cfg.target_entropy is not None else -0.5 * self.active_action_dim
        if cfg.impl == "torchrl":
            self.loss = SACLoss(actor, critic, num_qvalue_nets=cfg.num_qvalue_nets, loss_function="l2",
                                alpha_init=cfg.alpha_init, delay_qvalue=True, target_entropy=target_entropy)
            self.loss.make_value_estimator(gamma=cfg.gamma)
            _ = self.loss.target_entropy  # materialize the lazy buffer so that state dicts always match
            self.target_updater = SoftUpdate(self.loss, tau=cfg.tau)
            self.to(self.device)
            self.optim_actor = _adam(list(self.loss.actor_network_params.flatten_keys().values()), cfg.lr, False)
            self.optim_critic = _adam(list(self.loss.qvalue_network_params.flatten_keys().values()), cfg.lr, False)
            self.optim_alpha = _adam([self.loss.log_alpha], cfg.lr, False)
        else:
            self.fused = FusedSAC(actor, critic, num_qvalue_nets=cfg.num_qvalue_nets, alpha_init=cfg.alpha_init,
                                  target_entropy=target_entropy, backup_entropy=cfg.backup_entropy,
                                  actor_q_reduction=cfg.actor_q_reduction, bc_weight=cfg.bc_weight,
                                  bc_action=cfg.bc_action)
            self.to(self.device)
            self.optim_actor = _adam(list(self.actor.parameters()), cfg.lr, True)
            self.optim_critic = _adam(self.fused.critic_parameters(), cfg.lr, True)
            self.optim_alpha = _adam([self.fused.log_alpha], cfg.lr, True)
            self._compiled: dict[str, Callable] = {}
            if cfg.compile:
                try:
                    self._compiled = {"critic": compile_loss(self.fused.critic_loss),
                                      "full": compile_loss(self.fused.losses)}
                except Exception as e:  # noqa: BLE001 - any failure means: run eagerly
                    logger.warning("torch.compile unavailable for the fused SAC (%s: %s); running eagerly",
                                   type(e).__name__, e)
        self.pixel_keys = tuple(pixel_keys)
        self.num_updates = 0

    # ----------------------------------------------------------------- accessors
    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        """The actor, critic and temperature optimizers (their state dicts go into checkpoints)."""
        return {"actor": self.optim_actor, "critic": self.optim_critic, "alpha": self.optim_alpha}

    @property
    def log_alpha(self) -> nn.Parameter:
        """The learnable log-temperature."""
        return self.loss.log_alpha if self.config.impl == "torchrl" else self.fused.log_alpha

    @property
    def target_entropy(self) -> float:
        """The temperature's entropy target."""
        te = self.loss.target_entropy if self.config.impl == "torchrl" else self.fused.target_entropy
        return float(te)

    def critic_params(self, target: bool = False) -> dict[str, torch.Tensor]:
        """The live stacked ``[num_qvalue_nets, ...]`` critic parameters (or target ones) by name."""
        if self.config.impl == "torchrl":
            src = self.loss.target_qvalue_network_params if target else self.loss.qvalue_network_params
            return {k.removeprefix("module."): v for k, v in src.flatten_keys().items()}
        return dict(self.fused.target_qvalue.named_buffers() if target else self.fused.qvalue.named_parameters())

    @torch.no_grad()
    def q_values(self, obs: dict[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        """Q-values ``[num_qvalue_nets, B]`` of every critic member for ``(obs, action)``.

        Args:
            obs: observation tensors by key (the critic's in_keys other than ``"action"``).
            action: ``[B, action_dim]``.
        """
        dev = self.device
        obs = {k: v.to(dev) for k, v in obs.items()}
        action = action.to(dev)
        if self.config.impl == "fused":
            return self.fused.q(self.fused.critic_state(), obs, action)
        from tensordict import TensorDict

        td = TensorDict({**obs, "action": action}, batch_size=action.shape[:-1])
        net, params = self.loss.qvalue_network, self.loss.qvalue_network_params
        out = []
        for i in range(self.config.num_qvalue_nets):
            with params[i].to_module(net):
                out.append(net(td.clone())["state_action_value"].squeeze(-1))
        return torch.stack(out)

    # ------------------------------------------------------------------- batches
    def _augment(self, batch: TensorDictBase) -> TensorDictBase:
        if self.config.image_shift and self.pixel_keys:
            for key in self.pixel_keys:
                for k in (key, ("next", key)):
                    if k in batch.keys(True, True):
                        batch.set(k, random_shift(batch.get(k), self.config.image_shift))
        return batch

    def _steps(self, batch: TensorDictBase) -> torch.Tensor | None:
        steps = batch.get("steps_to_next_obs", None)  # TorchRL's MultiStep key (root), read by TD0 too
        if steps is None and self.config.n_step > 1:
            raise KeyError(f"n_step={self.config.n_step} but the batch has no 'steps_to_next_obs': store "
                           "n-step transitions (uniintervene_trl.data.nstep_transitions)")
        return steps

    def _tensors(self, batch: TensorDictBase) -> tuple:
        """The fused losses' inputs (minus the noise), on the learner's device, DrQ applied."""
        dev, core = self.device, self.fused

        def get(key):
            return batch.get(key).to(dev, non_blocking=True)

        obs = {k: get(k) for k in core.obs_keys}
        next_obs = {k: get(("next", k)) for k in core.obs_keys}
        if self.config.image_shift:
            for k in self.pixel_keys:
                if k in obs:
                    obs[k] = random_shift(obs[k], self.config.image_shift)
                    next_obs[k] = random_shift(next_obs[k], self.config.image_shift)
        action = get("action")
        reward = get(("next", "reward")).reshape(action.shape[:-1]).to(action.dtype)
        term = batch.get(("next", "terminated"), None)
        term = batch.get(("next", "done")) if term is None else term
        not_terminated = (~term.to(dev, non_blocking=True).bool()).reshape(reward.shape).to(reward.dtype)
        steps = self._steps(batch)
        discount = self.config.gamma if steps is None else \
            self.config.gamma ** steps.to(dev, non_blocking=True).reshape(reward.shape).to(reward.dtype)
        return obs, next_obs, action, reward, not_terminated, discount

    def _bc_mask(self, batch: TensorDictBase) -> torch.Tensor | None:
        """``[B]`` floats, 1 where the human acted (demos, takeovers; with ``bc_agentic`` the agentic recovery
        too); ``None`` without a BC term."""
        if not self.config.bc_weight:
            return None
        tag = batch.get(INTERVENER_KEY, None)
        if tag is None:
            raise KeyError(f"bc_weight={self.config.bc_weight} but the batch has no {INTERVENER_KEY!r} tag: "
                           "the BC term imitates the human-tagged transitions (SACConfig(bc_weight=0): plain SAC)")
        tag = tag.to(self.device, non_blocking=True)
        tag = tag.reshape(tag.shape[0], -1)[:, 0]
        imitated = tag == Intervener.HUMAN
        if self.config.bc_agentic:
            imitated = imitated | (tag == Intervener.AGENT)
        return imitated.float()

    def _noise(self, action: torch.Tensor) -> torch.Tensor:
        return torch.randn(action.shape, device=action.device, dtype=action.dtype)

    def _subset(self) -> torch.Tensor | None:
        """RLPD's random target subset of ``num_min_qs`` members (``None``: the whole ensemble)."""
        k, n = self.config.num_min_qs, self.config.num_qvalue_nets
        if k is None or k >= n:
            return None
        return torch.randperm(n, device=self.device)[:k]

    # -------------------------------------------------------------------- losses
    def losses(self, batch: TensorDictBase) -> dict[str, torch.Tensor]:
        """The differentiable losses of one batch (no augmentation, no step), as SACLoss names them.

        The fused implementation draws the next-action noise, then the actor's noise, from
        the global RNG: the order SACLoss draws them in, so that equal seeds give equal losses.
        """
        if self.config.impl == "torchrl":
            self._steps(batch)
            return dict(self.loss(batch.to(self.device)).items())
        t = self._tensors(batch)
        out = self.fused.losses(*t, self._noise(t[2]), self._noise(t[2]), self._subset(), self._bc_mask(batch))
        return dict(zip(("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"), out))

    def _forward_backward(self, which: str, *args) -> tuple | torch.Tensor:
        fn = self._compiled.get(which)
        if fn is not None:
            try:
                out = fn(*args)
                (out if which == "critic" else out[0] + out[1] + out[2]).backward()
                return out
            except Exception as e:  # noqa: BLE001 - a compile failure of any kind: go eager for good
                logger.warning("torch.compile of the fused SAC failed (%s: %s); running eagerly",
                               type(e).__name__, str(e).splitlines()[0] if str(e) else "")
                self._compiled = {}
                for opt in self.optimizers().values():
                    opt.zero_grad(set_to_none=True)
        out = (self.fused.critic_loss if which == "critic" else self.fused.losses)(*args)
        (out if which == "critic" else out[0] + out[1] + out[2]).backward()
        return out

    def _clip(self, *optims: torch.optim.Optimizer) -> None:
        if self.config.grad_clip is not None:
            for opt in optims:
                torch.nn.utils.clip_grad_norm_([p for g in opt.param_groups for p in g["params"]],
                                               self.config.grad_clip, foreach=True)

    # ------------------------------------------------------------------- updates
    def critic_update(self, batch: TensorDictBase) -> torch.Tensor:
        """One critic-only update on ``batch`` (then a Polyak step); returns the critic loss."""
        if self.config.impl == "torchrl":
            self._steps(batch)
            loss_q, _ = self.loss.qvalue_v2_loss(self._augment(batch.to(self.device)))
            loss_q = loss_q.mean()
            self.optim_critic.zero_grad(set_to_none=True)
            loss_q.backward()
            self._clip(self.optim_critic)
            self.optim_critic.step()
            self.target_updater.step()
            return loss_q.detach()
        t = self._tensors(batch)
        self.optim_critic.zero_grad(set_to_none=True)
        loss_q = self._forward_backward("critic", *t, self._noise(t[2]), self._subset())
        self._clip(self.optim_critic)
        self.optim_critic.step()
        self.fused.update_target(self.config.tau)
        return loss_q.detach()

    def update(self, sample: Callable[[int], TensorDictBase]) -> dict[str, float]:
        """One learner step: ``cta_ratio - 1`` critic updates, then a full update.

        Args:
            sample: ``batch_size -> batch`` (e.g. ``replay_buffer.sample``).

        Returns:
            Scalar metrics of the full update: ``loss_qvalue``, ``loss_actor``,
            ``loss_alpha``, ``alpha``, ``entropy``.
        """
        cfg = self.config
        for _ in range(cfg.cta_ratio - 1):
            self.critic_update(sample(cfg.batch_size))
        batch = sample(cfg.batch_size)
        optims = (self.optim_critic, self.optim_actor, self.optim_alpha)
        # critic, actor and temperature have disjoint parameters: one backward, three steps
        for opt in optims:
            opt.zero_grad(set_to_none=True)
        if cfg.impl == "torchrl":
            self._steps(batch)
            out = self.loss(self._augment(batch.to(self.device)))
            (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
            metrics = {k: v.detach() for k, v in out.items()}
        else:
            t = self._tensors(batch)
            out = self._forward_backward("full", *t, self._noise(t[2]), self._noise(t[2]), self._subset(),
                                         self._bc_mask(batch))
            metrics = dict(zip(("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"), out))
        self._clip(self.optim_critic, self.optim_actor)
        for opt in optims:
            opt.step()
        if cfg.impl == "torchrl":
            self.target_updater.step()
        else:
            self.fused.update_target(cfg.tau)
        self.num_updates += 1
        values = torch.stack([v.detach().float().reshape(()) for v in metrics.values()]).tolist()
        return dict(zip(metrics, values))

    # -------------------------------------------------------------- checkpoints
    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        """Load a state dict of either implementation's layout (``loss.*`` or ``fused.*``).

        The critic / target / temperature tensors have the same shapes in both layouts and
        the optimizers list their parameters in the same order, so checkpoints (optimizer
        states included) move between ``impl="torchrl"`` and ``impl="fused"``.
        """
        return super().load_state_dict(self._convert_layout(dict(state_dict)), strict=strict, assign=assign)

    def _convert_layout(self, sd: dict) -> dict:
        own = super().state_dict()
        if self.config.impl == "fused" and any(k.startswith("loss.") for k in sd):
            out = {k: v for k, v in sd.items() if not k.startswith("loss.")}
            pairs = (("loss.qvalue_network_params.module.", "fused.qvalue."),
                     ("loss.target_qvalue_network_params.module.", "fused.target_qvalue."))
            for k, v in sd.items():
                for src, dst in pairs:
                    if k.startswith(src):
                        name = dst + k[len(src):]
                        buf = "fused.qvalue_buffers." + k[len(src):]
                        out[name if name in own else buf] = v
            out.update({"fused.log_alpha": sd["loss.log_alpha"], "fused.target_entropy": sd["loss._target_entropy"]})
            return out
        if self.config.impl == "torchrl" and any(k.startswith("fused.") for k in sd):
            out = {k: v for k, v in own.items() if k.startswith("loss.")}  # alpha_init, gamma, ...
            out.update({k: v for k, v in sd.items() if not k.startswith("fused.")})
            for k, v in sd.items():
                for src, dsts in (("fused.qvalue.", ("loss.qvalue_network_params.module.",)),
                                  ("fused.qvalue_buffers.", ("loss.qvalue_network_params.module.",
                                                             "loss.target_qvalue_network_params.module.")),
                                  ("fused.target_qvalue.", ("loss.target_qvalue_network_params.module.",))):
                    if k.startswith(src):
                        for dst in dsts:
                            out[dst + k[len(src):]] = v
                if k.startswith("actor."):
                    out["loss.actor_network_params." + k[len("actor."):]] = v
            out.update({"loss.log_alpha": sd["fused.log_alpha"], "loss._target_entropy": sd["fused.target_entropy"]})
            return out
        return sd
