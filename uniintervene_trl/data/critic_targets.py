"""Per-step targets of the intervention module, computed once from a frozen proxy value (Sec. 3.2-3.3).

:func:`prepare_intervention_data` scores episodes with the frozen
:class:`~uniintervene_trl.modules.value.ProxyValue` under ``no_grad`` and writes, per step,
the entries :data:`INTERVENTION_TARGET_KEYS` names: ``V(o_t)``, ``q*_t = V(o_{t+1})``, the
value window (causally normalized, :func:`~uniintervene_trl.data.targets.running_normalize_history`),
``R_t`` of Eq. (5), the mined trigger labels and the frozen target encoder's latent of
``o_{t+1}``; :class:`TargetConfig` holds the windows, thresholds and keys. The result is a
plain TensorDict that :class:`~uniintervene_trl.objectives.intervention.InterventionLoss`
trains on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from ..modules.value import ProxyValue, make_proxy_value_module
from .mining import MiningConfig, add_trigger_targets
from .targets import running_normalize_history

__all__ = ["INTERVENTION_TARGET_KEYS", "TargetConfig", "prepare_intervention_data"]

#: the target entries written by :func:`prepare_intervention_data`, by role
INTERVENTION_TARGET_KEYS: dict[str, NestedKey] = {
    "latent": "target_latent",
    "q": "q_target",
    "value": "value_target",
    "risk": "tvr_risk",
    "label": "trigger_label",
    "history": "value_history",
}


@dataclass(frozen=True)
class TargetConfig:
    """How :func:`prepare_intervention_data` builds the targets.

    Args:
        history_len: ``K``, the TVR window and value-history length (Eq. 5, Eq. 6: 8; the
            windows hold ``K + 1`` values, so it must equal the module's
            :attr:`~uniintervene_trl.modules.intervention.InterventionConfig.history_len`).
        eps: expected progress rate of Eq. (5) (0.005).
        gamma_r: trend discount of Eq. (5) (0.9).
        mining: the trigger-label mining thresholds. The default mines on the RUNNING
            min-max normalized value (``MiningConfig(scope="running")``), not the paper's
            whole-episode normalization: the online module cannot know an episode's final
            range, and with whole-episode labels the decline / plateau targets depend on
            the future (measured on PickEggplant, 400 generated episodes: validation F1 of
            the full module 0.65 with whole-episode labels against 0.92 with running ones;
            see the README).
        action_key: the action the backbone reads (the EXECUTED ``action``: the one that
            produced ``o_{t+1}``, which ``q*`` and the future latent describe).
        history_normalization: how ``value_history`` is fed: ``"running"`` (default)
            min-max normalizes the window by the CAUSAL running min / max of the episode's
            value up to ``t`` (guard ``mining.min_range``), so the encoder sees the scale the
            mining rules and ``R_t`` use (they normalize by the whole episode, which is not
            available online; online, keep the running min / max of ``V`` since the episode
            start); ``"raw"``: the proxy values as they are.
        batch_size: inference batch of the frozen networks.
    """

    history_len: int = 8
    eps: float = 0.005
    gamma_r: float = 0.9
    mining: MiningConfig = field(default_factory=lambda: MiningConfig(scope="running"))
    action_key: NestedKey = "action"
    history_normalization: Literal["running", "raw"] = "running"
    batch_size: int = 4096


#: per-step entries of the episodes carried into the prepared data (when present)
_CARRY = ("intervener", "perturbation", "episode_id", "t", "T", "success", "nttg", "task_id")


def _value_fn(value_net: nn.Module | Callable[..., torch.Tensor],
              obs_keys: Sequence[NestedKey]) -> Callable[..., torch.Tensor]:
    """``(*obs) -> V`` of a proxy value, through its TensorDict module when it has one."""
    if isinstance(value_net, ProxyValue):
        module: TensorDictModuleBase = make_proxy_value_module(value_net, obs_keys)
    elif isinstance(value_net, TensorDictModuleBase):
        module = value_net
    else:
        return value_net.value if hasattr(value_net, "value") else value_net
    value_key = module.out_keys[0]

    def fn(*obs: torch.Tensor) -> torch.Tensor:
        td = TensorDict({}, obs[0].shape[:1])
        for k, x in zip(obs_keys, obs):
            td.set(k, x)
        return module(td).get(value_key)

    return fn


def _next_obs(ep: TensorDictBase, keys: Sequence[NestedKey]) -> list[torch.Tensor]:
    """``o_{t+1}`` under ``"next"`` for each key (a key missing there is taken from the current step)."""
    nxt = [ep.get(("next", k) if isinstance(k, str) else ("next", *k), None) for k in keys]
    return [n if n is not None else ep.get(k) for n, k in zip(nxt, keys)]


def _batched(fn: Callable[..., torch.Tensor], inputs: Sequence[torch.Tensor], batch_size: int) -> torch.Tensor:
    n = inputs[0].shape[0]
    return torch.cat([fn(*(x[i:i + batch_size].float() for x in inputs)) for i in range(0, n, batch_size)], 0)


@torch.no_grad()
def prepare_intervention_data(
    episodes: Sequence[TensorDictBase],
    value_net: nn.Module | Callable[..., torch.Tensor],
    target_encoder: nn.Module | Callable[..., torch.Tensor] | None = None,
    *,
    obs_keys: Sequence[NestedKey] = ("observation",),
    config: TargetConfig | None = None,
) -> TensorDict:
    """Score episodes with the frozen proxy value and build every per-step target.

    Per step: ``value_target = V(o_t)``, ``q_target = q*_t = V(o_{t+1})``, the window
    ``value_history = V_{t-K..t}`` (causally normalized, see
    :attr:`TargetConfig.history_normalization`), ``tvr_risk = R_t`` (Eq. 5 on the per-episode min-max
    normalized V), the mined ``trigger_label`` / ``trigger_rule``, and ``target_latent`` =
    the frozen target encoder on ``o_{t+1}``; plus the observation keys, the action, the
    privileged ``progress`` / ``done`` (for the offline metrics only) and the episode
    bookkeeping keys. All under ``no_grad``.

    Args:
        episodes: ``[T]`` episode TensorDicts (the :class:`~uniintervene_trl.data.RolloutDataset`
            schema).
        value_net: the frozen proxy value: a :class:`~uniintervene_trl.modules.value.ProxyValue`
            (run as its TensorDict module, :func:`~uniintervene_trl.modules.value.make_proxy_value_module`,
            over ``obs_keys``), such a TensorDict module itself (its first output is ``V``), or
            any callable ``(*obs) -> [N, 1]``.
        target_encoder: the frozen future target encoder ``(*obs) -> [N, D]``; default
            the proxy value's ``encoder``. One with an ``in_keys`` attribute (the registry's,
            :func:`~uniintervene_trl.modules.backbones.make_target_encoder`: e.g. ``"vjepa2"``
            reads the cameras only) reads those keys of ``o_{t+1}``; any other reads
            ``obs_keys``.
        obs_keys: the observation keys both frozen networks read, in order (e.g.
            :func:`~uniintervene_trl.modules.value.value_in_keys`); the next observation is
            read under ``"next"`` (a key missing there, like an instruction embedding, is
            taken from the current step).
        config: windows, thresholds and keys (:class:`TargetConfig`).

    Returns:
        one flat TensorDict of all steps (episodes concatenated in order).

    Examples:
        >>> from uniintervene_trl.data.rollouts import _toy_episodes
        >>> eps, _ = _toy_episodes([12, 10], [True, False])
        >>> td = prepare_intervention_data(eps, lambda o: o[:, :1] / 12, lambda o: o)
        >>> td.shape, td["value_history"].shape, td["target_latent"].shape
        (torch.Size([22]), torch.Size([22, 9]), torch.Size([22, 3]))
    """
    cfg = config or TargetConfig()
    value_fn = _value_fn(value_net, obs_keys)
    if target_encoder is None:
        inner = value_net.module.net if isinstance(value_net, TensorDictModuleBase) else value_net
        if not hasattr(inner, "encoder"):
            raise ValueError("target_encoder is required when value_net has no .encoder")
        target_encoder = inner.encoder
    target_keys = list(getattr(target_encoder, "in_keys", None) or obs_keys)
    was_training = [m.training for m in (value_net, target_encoder) if isinstance(m, nn.Module)]
    for m in (value_net, target_encoder):
        if isinstance(m, nn.Module):
            m.eval()
    out = []
    try:
        for ep in episodes:
            T = int(ep.shape[0])
            obs = [ep.get(k) for k in obs_keys]
            nxt = _next_obs(ep, obs_keys)
            missing = [k for k in target_keys if k not in ep.keys(True)]
            if missing:
                raise KeyError(f"the target encoder reads {target_keys}; the episodes lack {missing} "
                               "(a camera target such as 'vjepa2' needs pixel rollouts)")
            target_nxt = nxt if target_keys == list(obs_keys) else _next_obs(ep, target_keys)
            v = _batched(value_fn, obs, cfg.batch_size).reshape(T, 1)
            td = TensorDict({k: ep.get(k) for k in obs_keys}, [T])
            td.set("action", ep.get(cfg.action_key).float())
            td.set(INTERVENTION_TARGET_KEYS["value"], v)
            td.set(INTERVENTION_TARGET_KEYS["q"], _batched(value_fn, nxt, cfg.batch_size).reshape(T, 1))
            td.set(INTERVENTION_TARGET_KEYS["latent"], _batched(target_encoder, target_nxt, cfg.batch_size).reshape(T, -1))
            td.set("value", v)
            add_trigger_targets(td, "value", K=cfg.history_len, eps=cfg.eps, gamma_r=cfg.gamma_r, mining=cfg.mining)
            del td["value"]
            if cfg.history_normalization == "running":
                td.set(INTERVENTION_TARGET_KEYS["history"],
                       running_normalize_history(td.get(INTERVENTION_TARGET_KEYS["history"]), v[:, 0],
                                                 cfg.mining.min_range))
            elif cfg.history_normalization != "raw":
                raise ValueError(f"unknown history_normalization {cfg.history_normalization!r}")
            for k in _CARRY:
                if k in ep.keys():
                    td.set(k, ep.get(k))
            for k in ("progress", "done"):
                if ("next", k) in ep.keys(True):
                    td.set(k, ep.get(("next", k)))
            out.append(td)
    finally:
        mods = [m for m in (value_net, target_encoder) if isinstance(m, nn.Module)]
        for m, tr in zip(mods, was_training):
            m.train(tr)
    return torch.cat(out, 0)
