"""Fused plain-PyTorch SAC losses: the critic ensemble vmapped over stacked parameters.

:class:`FusedSAC` computes the SAC losses of :class:`~uniintervene_trl.objectives.SACLearner`
without :class:`~torchrl.objectives.SACLoss` or any TensorDict: the actor's own network is
called on the batch tensors (so the parameters it trains are the actor module's, the very
ones a collector acts with), the critic ensemble is one ``vmap`` of
:func:`torch.func.functional_call` over parameters stacked along a leading ensemble
dimension (the layout of ``SACLoss.qvalue_network_params``), and the tanh-Gaussian sample
and log-probability are computed as TorchRL's :class:`~torchrl.modules.TanhNormal`
``rsample_and_log_prob`` does (:func:`tanh_normal_rsample`). The reparametrization noise
is an argument, so that the losses are a pure function of parameters, batch and noise
(which is what ``torch.compile`` wants, and what makes them comparable with ``SACLoss``).

With ``backup_entropy=True`` and ``actor_q_reduction="min"`` the losses are SACLoss's
(SAC v2, TD(0) target, ``loss_function="l2"``, ``delay_qvalue=True``); HIL-SERL's choices
(no entropy in the backup, the actor maximizes the ensemble mean) are the other settings.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torch.func import functional_call, vmap
from torch.nn import functional as F
from torchrl.modules import TanhNormal
from torchrl.modules.distributions.utils import safetanh_noeps

__all__ = ["FusedSAC", "actor_parts", "compile_loss", "mlp_plan", "stacked_critic_state", "tanh_normal_rsample"]

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_LOG2 = math.log(2.0)


def tanh_normal_rsample(
    loc: torch.Tensor,
    scale: torch.Tensor,
    noise: torch.Tensor,
    low: torch.Tensor | None = None,
    high: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparametrized tanh-Gaussian sample and its log-probability, as TorchRL computes them.

    Same operations as ``TanhNormal(loc, scale, low, high).rsample_and_log_prob()`` with
    ``noise`` as the standard-normal draw: ``x = loc + noise * scale``, ``a = safe_tanh(x)``
    (affinely mapped to ``[low, high]`` when those are not ``[-1, 1]``), and
    ``log p = sum(Normal(loc, scale).log_prob(x) - log|da/dx|)`` over the last dimension.

    Args:
        loc: Gaussian location ``[..., A]``.
        scale: Gaussian scale ``[..., A]``.
        noise: standard-normal noise ``[..., A]``.
        low: lower action bound (``None``: -1).
        high: upper action bound (``None``: 1).

    Returns:
        ``(action [..., A], log_prob [...])``.

    Examples:
        >>> loc, scale, noise = torch.zeros(3, 2), torch.ones(3, 2), torch.randn(3, 2)
        >>> a, lp = tanh_normal_rsample(loc, scale, noise)
        >>> ref = TanhNormal(loc, scale).log_prob(a)
        >>> a.shape, lp.shape, bool(torch.allclose(lp, ref, atol=1e-4))
        (torch.Size([3, 2]), torch.Size([3]), True)
    """
    pre = loc + noise * scale
    log_prob = (-((pre - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI).sum(-1)
    log_prob = log_prob - (2.0 * (_LOG2 - pre - F.softplus(-2.0 * pre))).sum(-1)
    action = safetanh_noeps(pre)
    if low is not None and high is not None:
        half = (high - low) / 2
        action = (high + low) / 2 + half * action
        log_prob = log_prob - half.abs().log().sum(-1)
    return action, log_prob


def actor_parts(actor: nn.Module) -> tuple[nn.Module, list, torch.Tensor | None, torch.Tensor | None]:
    """The ``(net, in_keys, low, high)`` of a tanh-Gaussian :class:`~torchrl.modules.ProbabilisticActor`.

    ``net(*obs)`` returns ``(loc, scale)``; ``low``/``high`` are ``None`` for ``[-1, 1]``.

    Raises:
        TypeError: the actor is not ``TensorDictModule(net) -> TanhNormal`` with
            ``tanh_loc=False`` (use ``impl="torchrl"`` for other actors).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from uniintervene_trl.modules import make_sac_modules
        >>> actor, _ = make_sac_modules(Bounded(-1.0, 1.0, (7,)), state_dim=4, hidden=(8,))
        >>> net, keys, low, high = actor_parts(actor)
        >>> keys, low is None, [t.shape for t in net(torch.zeros(2, 4))]
        (['observation'], True, [torch.Size([2, 7]), torch.Size([2, 7])])
    """
    seq = list(getattr(actor, "module", []))
    if len(seq) != 2 or not isinstance(seq[0], TensorDictModule):
        raise TypeError("the fused SAC needs a ProbabilisticActor(TensorDictModule(net), ...); "
                                  "use SACConfig(impl='torchrl') for other actors")
    body, prob = seq
    if getattr(prob, "distribution_class", None) is not TanhNormal:
        raise TypeError(f"the fused SAC needs a TanhNormal actor, got {prob.distribution_class}")
    kwargs = dict(getattr(prob, "distribution_kwargs", {}) or {})
    if kwargs.get("tanh_loc", False) or kwargs.get("event_dims", 1) != 1:
        raise TypeError("the fused SAC supports TanhNormal(tanh_loc=False, event_dims=1) only")
    if list(body.out_keys) != list(prob.in_keys):
        raise TypeError(f"actor net outputs {body.out_keys} but the distribution reads {prob.in_keys}")
    low, high = kwargs.get("low", -1.0), kwargs.get("high", 1.0)
    low, high = torch.as_tensor(low, dtype=torch.float32), torch.as_tensor(high, dtype=torch.float32)
    if bool((low == -1).all()) and bool((high == 1).all()):
        low = high = None
    return body.module, list(body.in_keys), low, high


def stacked_critic_state(critic_net: nn.Module, n: int) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Parameters and buffers of ``n`` critics stacked along a new leading dimension.

    Initialized as :class:`~torchrl.objectives.SACLoss` does (``convert_to_functional`` with
    ``expand_dim``): every stacked parameter is resampled uniformly between the min and max
    of the original one; buffers are copied.

    Examples:
        >>> params, buffers = stacked_critic_state(nn.Linear(3, 2), 2)
        >>> {k: tuple(v.shape) for k, v in params.items()}, buffers
        ({'weight': (2, 2, 3), 'bias': (2, 2)}, {})
    """
    params = {}
    for name, p in critic_net.named_parameters():
        p = p.detach()
        params[name] = p.expand(n, *p.shape).clone().uniform_(p.min().item(), p.max().item())
    buffers = {name: b.detach().expand(n, *b.shape).clone() for name, b in critic_net.named_buffers()}
    return params, buffers


def mlp_plan(critic_net: nn.Module) -> list[tuple] | None:
    """How to run a critic as explicitly batched ops, or ``None`` (then it is vmapped).

    Supported: a :class:`~uniintervene_trl.modules.CriticNet` whose encoder has no parameters
    (e.g. :class:`~uniintervene_trl.modules.encoders.FlatEncoder`) and whose head is a
    ``Sequential`` of ``Linear``, ``LayerNorm`` (over the last dimension) and stateless
    activations. On CPU that batched form is ~1.3x faster than ``vmap`` eagerly and ~3x once
    compiled (inductor handles the vmapped layout badly).

    Examples:
        >>> from uniintervene_trl.modules.sac import CriticNet
        >>> from uniintervene_trl.modules.encoders import FlatEncoder
        >>> [step[0] for step in mlp_plan(CriticNet(FlatEncoder(3), 2, (8,)))]
        ['linear', 'layer_norm', 'fn', 'linear']
    """
    from ..modules.sac import CriticNet

    if not isinstance(critic_net, CriticNet) or not isinstance(critic_net.head, nn.Sequential):
        return None
    if any(True for _ in critic_net.encoder.parameters()):
        return None  # (an encoder's buffers, e.g. FlatEncoder's fixed scaling, are constants of every member)
    plan: list[tuple] = []
    for i, m in enumerate(critic_net.head):
        name = f"head.{i}"
        if isinstance(m, nn.Linear):
            plan.append(("linear", name, m.bias is not None))
        elif isinstance(m, nn.LayerNorm) and len(m.normalized_shape) == 1:
            plan.append(("layer_norm", name, m.normalized_shape, m.eps, m.weight is not None, m.bias is not None))
        elif not any(True for _ in m.parameters()) and not any(True for _ in m.buffers()):
            plan.append(("fn", m))
        else:
            return None
    return plan


try:  # AOTAutograd's plain partitioner, as an inductor custom partitioner (picklable: module level)
    from functorch.compile import default_partition
    from torch._inductor.custom_graph_pass import CustomPartitionerFn
except ImportError:  # older torch: compile_loss uses the stock partitioner
    CustomPartitionerFn = None
else:

    class SaveForwardIntermediates(CustomPartitionerFn):
        """Partition the joint graph as AOTAutograd's ``default_partition`` (no rematerialization)."""

        def __call__(self, gm, joint_inputs, **kwargs):
            kwargs.pop("compiler", None)
            kwargs.pop("static_lifetime_input_indices", None)
            return default_partition(gm, joint_inputs, **kwargs)

        def uuid(self):
            return "uniintervene_trl.default_partition.v1"


def compile_loss(fn: Callable) -> Callable:
    """``torch.compile(fn)`` with AOTAutograd's plain partitioner (save what the forward made).

    The default min-cut partitioner saves ReLU masks as ``bool`` tensors for the backward;
    on this project's CPUs inductor's vectorized bool stores are slow (~1.7 ms for a
    ``[2, 256, 256]`` mask, 20x the ReLU itself), which made the compiled SAC update slower
    than eager (15 ms vs 12 ms forward + backward). Saving the forward's own float
    intermediates instead gives 8 ms.

    Examples:
        >>> f = compile_loss(lambda x: x.relu().sum())
        >>> callable(f)
        True
    """
    if CustomPartitionerFn is None:
        return torch.compile(fn)
    return torch.compile(fn, options={"custom_partitioner_fn": SaveForwardIntermediates()})


def _nested(named: dict[str, torch.Tensor], as_buffers: bool) -> nn.Module:
    """A module tree holding ``named`` tensors under their dotted names (state-dict friendly)."""
    root = nn.Module()
    for name, t in named.items():
        *path, leaf = name.split(".")
        m = root
        for part in path:
            if part not in m._modules:
                m.add_module(part, nn.Module())
            m = m._modules[part]
        if as_buffers:
            m.register_buffer(leaf, t)
        else:
            m.register_parameter(leaf, nn.Parameter(t))
    return root


class FusedSAC(nn.Module):
    """The SAC losses as one plain-PyTorch function of the batch tensors and the noise.

    Holds the stacked critic ensemble (``qvalue``), its Polyak target (``target_qvalue``,
    buffers), ``log_alpha`` and ``target_entropy``. The actor network is referenced, not
    registered (its owner registers it), and the critic network is kept only as a
    parameter-free template on the ``meta`` device.

    Args:
        actor: tanh-Gaussian :class:`~torchrl.modules.ProbabilisticActor`.
        critic: Q-value :class:`~tensordict.nn.TensorDictModule` over ``(obs..., "action")``.
        num_qvalue_nets: ensemble size.
        alpha_init: initial temperature.
        target_entropy: temperature target.
        backup_entropy: subtract ``alpha * log_prob`` of the next action in the critic target.
        actor_q_reduction: how the actor reduces the ensemble's Q (``"min"``: SACLoss,
            ``"mean"``: HIL-SERL).
        bc_weight: weight of the behaviour-cloning term of the actor loss (:meth:`losses`,
            ``bc_mask``); 0: none.
        bc_action: the policy's action the term regresses on the human's: ``"mode"``
            (``tanh(loc)``, TD3+BC) or ``"sample"`` (the reparametrized sample of the actor loss,
            so the term also shrinks the policy's noise on the human's states).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from uniintervene_trl.modules import make_sac_modules
        >>> actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (2,)), state_dim=3, hidden=(8,))
        >>> core = FusedSAC(actor, critic, target_entropy=-1.0)
        >>> obs = {"observation": torch.randn(5, 3)}
        >>> out = core.losses(obs, {"observation": torch.randn(5, 3)}, torch.zeros(5, 2), torch.ones(5),
        ...                   torch.ones(5), 0.97, torch.randn(5, 2), torch.randn(5, 2))
        >>> [tuple(t.shape) for t in out]
        [(), (), (), (), ()]
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: TensorDictModule,
        *,
        num_qvalue_nets: int = 2,
        alpha_init: float = 1.0,
        target_entropy: float = 0.0,
        backup_entropy: bool = False,
        actor_q_reduction: Literal["mean", "min"] = "mean",
        bc_weight: float = 0.0,
        bc_action: Literal["mode", "sample"] = "mode",
    ):
        super().__init__()
        net, self.actor_keys, low, high = actor_parts(actor)
        object.__setattr__(self, "actor_net", net)  # registered by the owner (the collector's parameters)
        keys = list(critic.in_keys)
        if "action" not in keys:
            raise ValueError(f"the critic must read 'action', its in_keys are {keys}")
        self.critic_keys = keys
        self.obs_keys = sorted({*self.actor_keys, *(k for k in keys if k != "action")}, key=str)
        params, buffers = stacked_critic_state(critic.module, num_qvalue_nets)
        self.qvalue = _nested(params, as_buffers=False)
        self.qvalue_buffers = _nested(buffers, as_buffers=True)
        self.target_qvalue = _nested({k: v.clone() for k, v in params.items()}, as_buffers=True)
        object.__setattr__(self, "critic_net", copy.deepcopy(critic.module).to("meta"))
        self.plan = mlp_plan(critic.module) if list(critic.in_keys)[-1] == "action" else None
        self.log_alpha = nn.Parameter(torch.tensor(math.log(alpha_init)))
        self.register_buffer("target_entropy", torch.tensor(float(target_entropy)))
        self.register_buffer("low", low, persistent=False)
        self.register_buffer("high", high, persistent=False)
        self.backup_entropy = bool(backup_entropy)
        if actor_q_reduction not in ("mean", "min"):
            raise ValueError(f"actor_q_reduction must be 'mean' or 'min', got {actor_q_reduction!r}")
        self.actor_q_reduction = actor_q_reduction
        if bc_weight < 0:
            raise ValueError(f"bc_weight must be >= 0, got {bc_weight}")
        self.bc_weight = float(bc_weight)
        if bc_action not in ("mode", "sample"):
            raise ValueError(f"bc_action must be 'mode' or 'sample', got {bc_action!r}")
        self.bc_action = bc_action

    # ------------------------------------------------------------------ pieces
    def critic_state(self, target: bool = False) -> dict[str, torch.Tensor]:
        """Stacked (``[N, ...]``) critic parameters (or target parameters) plus buffers, by name."""
        src = self.target_qvalue.named_buffers() if target else self.qvalue.named_parameters()
        return {**dict(src), **dict(self.qvalue_buffers.named_buffers())}

    def q(self, state: dict[str, torch.Tensor], obs: dict[str, torch.Tensor], action: torch.Tensor) -> torch.Tensor:
        """Q-values ``[N, B]`` of every ensemble member (the batch is shared by all members)."""
        inputs = [action if k == "action" else obs[k] for k in self.critic_keys]
        if self.plan is not None:
            return self._q_batched(state, inputs)

        def member(s, *x):
            return functional_call(self.critic_net, s, x)

        return vmap(member, in_dims=(0, *([None] * len(inputs))))(state, *inputs).squeeze(-1)

    def _q_batched(self, state: dict[str, torch.Tensor], inputs: list[torch.Tensor]) -> torch.Tensor:
        *obs, action = inputs
        if obs:  # the encoder has no parameters; its buffers (fixed scaling) are the same in every member
            enc = {k.removeprefix("encoder."): v[0] for k, v in state.items() if k.startswith("encoder.")}
            h = torch.cat([functional_call(self.critic_net.encoder, enc, tuple(obs)), action], -1)
        else:
            h = action
        n = next(iter(state.values())).shape[0]
        h = h.expand(n, *h.shape)  # the batch is shared by the members
        for step in self.plan:
            if step[0] == "linear":
                h = torch.bmm(h, state[step[1] + ".weight"].transpose(1, 2))
                if step[2]:  # a separate add fuses into the next kernel (baddbmm first copies the bias)
                    h = h + state[step[1] + ".bias"].unsqueeze(1)
            elif step[0] == "layer_norm":
                h = F.layer_norm(h, step[2], eps=step[3])
                if step[4]:
                    h = h * state[step[1] + ".weight"].unsqueeze(1)
                if step[5]:
                    h = h + state[step[1] + ".bias"].unsqueeze(1)
            else:
                h = step[1](h)
        return h.squeeze(-1)

    def policy(self, obs: dict[str, torch.Tensor], noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparametrized action and log-prob of the actor at ``obs``."""
        loc, scale = self.actor_net(*(obs[k] for k in self.actor_keys))
        return tanh_normal_rsample(loc, scale, noise, self.low, self.high)

    def target(self, next_obs, reward, not_terminated, discount, noise_next, alpha,
               subset: torch.Tensor | None = None) -> torch.Tensor:
        """TD target ``r + discount * (1 - terminated) * min_{i in subset} Q'_i(s', a')`` (``[B]``, no grad).

        ``subset`` (member indices, ``[k]``) is RLPD's random subset of the target ensemble whose
        min is taken (``num_min_qs``; HIL-SERL ``critic_subsample_size``); ``None``: all members.
        """
        with torch.no_grad():
            next_action, next_log_prob = self.policy(next_obs, noise_next)
            next_q = self.q(self.critic_state(target=True), next_obs, next_action)
            if subset is not None:
                next_q = next_q.index_select(0, subset)
            if self.backup_entropy:
                next_q = next_q - alpha * next_log_prob
            next_value = next_q.min(0)[0]
            return reward + discount * not_terminated * next_value

    # ------------------------------------------------------------------ losses
    def critic_loss(self, obs, next_obs, action, reward, not_terminated, discount, noise_next,
                    subset: torch.Tensor | None = None) -> torch.Tensor:
        """The critic loss ``sum_i mean_b (Q_i(s, a) - y)^2`` alone (a critic-only update).

        Args as :meth:`losses` (without ``noise``).
        """
        alpha = self.log_alpha.detach().exp()
        y = self.target(next_obs, reward, not_terminated, discount, noise_next, alpha, subset)
        q = self.q(self.critic_state(), obs, action)
        return (q - y).pow(2).sum(0).mean()

    def losses(
        self,
        obs: dict[str, torch.Tensor],
        next_obs: dict[str, torch.Tensor],
        action: torch.Tensor,
        reward: torch.Tensor,
        not_terminated: torch.Tensor,
        discount: float | torch.Tensor,
        noise_next: torch.Tensor,
        noise: torch.Tensor,
        subset: torch.Tensor | None = None,
        bc_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Critic, actor and temperature losses of one batch (differentiable), plus alpha and entropy.

        Args:
            obs: observation tensors by key, ``[B, ...]``.
            next_obs: next-observation tensors by key.
            action: actions taken ``[B, A]``.
            reward: rewards ``[B]``.
            not_terminated: ``1 - terminated`` as floats ``[B]``.
            discount: bootstrap discount, a float or ``[B]`` (``gamma ** steps_to_next_obs``).
            noise_next: standard-normal noise for the next action ``[B, A]``.
            noise: standard-normal noise for the actor's action ``[B, A]``.
            subset: the target members whose min backs up (:meth:`target`; ``None``: all).
            bc_mask: ``[B]`` floats, 1 for the transitions whose action the actor also imitates
                (the human's: demos and takeovers). With ``bc_weight > 0`` the actor loss adds
                ``bc_weight * sum_b m_b ||mode(pi(s_b)) - a_b||^2 / max(sum_b m_b, 1)``, the
                policy's mode ``tanh(loc)`` regressed on the human's action (TD3+BC, Fujimoto &
                Gu 2021, without its Q normalization; ConRFT adds such a term to its actor).
                With ``bc_action="sample"`` the reparametrized sample ``a_pi`` of the actor loss
                takes the mode's place: ``E||a_pi - a||^2`` is the mode's squared error plus the
                policy's variance there, so the term also narrows the noise the policy explores
                with where the human acted. ``None``: no term.

        Returns:
            ``(loss_qvalue, loss_actor, loss_alpha, alpha, entropy)``; the three losses have
            disjoint parameters (critic / actor / log_alpha), so one backward of their sum
            gives each its own gradient.
        """
        alpha = self.log_alpha.detach().exp()
        y = self.target(next_obs, reward, not_terminated, discount, noise_next, alpha, subset)
        state = self.critic_state()
        loss_q = (self.q(state, obs, action) - y).pow(2).sum(0).mean()
        loc, scale = self.actor_net(*(obs[k] for k in self.actor_keys))
        a_pi, log_prob = tanh_normal_rsample(loc, scale, noise, self.low, self.high)
        q_pi = self.q({k: v.detach() for k, v in state.items()}, obs, a_pi)
        q_pi = q_pi.min(0)[0] if self.actor_q_reduction == "min" else q_pi.mean(0)
        loss_actor = (alpha * log_prob - q_pi).mean()
        if bc_mask is not None and self.bc_weight > 0:
            if self.bc_action == "sample":
                imitated = a_pi
            else:
                imitated = tanh_normal_rsample(loc, scale, torch.zeros_like(noise), self.low, self.high)[0]
            bc = ((imitated - action).pow(2).sum(-1) * bc_mask).sum() / bc_mask.sum().clamp_min(1.0)
            loss_actor = loss_actor + self.bc_weight * bc
        log_prob = log_prob.detach()
        loss_alpha = (-self.log_alpha * (log_prob + self.target_entropy)).mean()
        return loss_q, loss_actor, loss_alpha, alpha, -log_prob.mean()

    @torch.no_grad()
    def update_target(self, tau: float) -> None:
        """Polyak step ``target <- (1 - tau) * target + tau * online``."""
        torch._foreach_lerp_(list(self.target_qvalue.buffers()), list(self.qvalue.parameters()), tau)

    def critic_parameters(self) -> Sequence[nn.Parameter]:
        """The stacked critic parameters (what the critic optimizer steps)."""
        return list(self.qvalue.parameters())
