"""Losses, data preparation and training of the intervention module (Sec. 3.2-3.3).

``L = w_fut L_fut + w_q L_Q + w_v L_value + w_risk L_risk + w_trig L_trigger`` (all weights
1.0, Appendix Table "intervention module architecture and training settings"):

* ``L_fut`` (Eq. 3): L2-normalized MSE between ``z_hat_{t+1}`` and a FROZEN target encoder
  applied to ``o_{t+1}`` (default: the frozen proxy value's encoder; pluggable), i.e.
  ``|| z_hat/|z_hat| - z/|z| ||^2 = 2 - 2 cos`` per step;
* ``L_Q`` (Eq. 4): ``sum_k rho_beta(q_k - q*_t)`` with ``q*_t = V(o_{t+1})`` of the frozen
  proxy value;
* ``L_value``: ``rho_beta(V_aux(h_t) - V(o_t))`` (the auxiliary current-value head);
* ``L_risk`` (Eq. 6): ``rho_beta(R_hat_t - R_t)``, ``R_t`` of Eq. (5) on the per-episode
  min-max normalized proxy value (:func:`uniintervene_trl.data.labels.temporal_value_risk`);
* ``L_trigger``: the binary focal loss (alpha 0.75, gamma 2) against the mined labels
  (:func:`uniintervene_trl.data.labels.mine_trigger_labels` on the normalized value).

All targets are computed once by :func:`prepare_intervention_data` under ``no_grad`` from a
frozen :class:`~uniintervene_trl.modules.value.ProxyValue`, so training batches are plain
TensorDicts. :func:`train_intervention` runs AdamW over them and keeps the weights of the best
validation loss.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.objectives import LossModule

from .._keys import INTERVENER_KEY, OBSERVATION_KEY
from ..data import PERTURBATION_KEY
from ..data.labels import (
    DEFAULT_MIN_RANGE,
    MiningConfig,
    add_trigger_targets,
    label_agreement,
    label_statistics,
    running_minmax,
    stagnation_ground_truth,
)
from ..metrics import auroc, binary_scores, choose_online_score, q_loss, trigger_timing
from ..modules.intervention import INTERVENTION_OUT_KEYS, InterventionNet, make_intervention_module
from ..modules.value import ProxyValue, make_proxy_value_module
from .losses import binary_focal_loss

__all__ = [
    "INTERVENTION_TARGET_KEYS",
    "InterventionLoss",
    "InterventionLossConfig",
    "InterventionTrainConfig",
    "TargetConfig",
    "evaluate_intervention",
    "fit_normalization",
    "normalized_mse",
    "prepare_intervention_data",
    "running_normalize_history",
    "train_intervention",
    "trigger_label_report",
]

logger = logging.getLogger(__name__)

#: the target entries written by :func:`prepare_intervention_data`, by role
INTERVENTION_TARGET_KEYS: dict[str, NestedKey] = {
    "latent": "target_latent",
    "q": "q_target",
    "value": "value_target",
    "risk": "tvr_risk",
    "label": "trigger_label",
    "history": "value_history",
}


def normalized_mse(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Per-sample L2-normalized squared distance ``|| p/|p| - t/|t| ||^2`` (``= 2 - 2 cos``), ``[...]``.

    The future loss of Eq. (3): it measures directional agreement in latent space, not
    magnitude (Appendix "Latent Future Prediction").

    Examples:
        >>> normalized_mse(torch.tensor([[2.0, 0.0]]), torch.tensor([[0.0, 3.0]]))
        tensor([2.])
        >>> normalized_mse(torch.tensor([[1.0, 1.0]]), torch.tensor([[5.0, 5.0]])).abs().item() < 1e-6
        True
    """
    return (F.normalize(pred, dim=-1, eps=eps) - F.normalize(target, dim=-1, eps=eps)).pow(2).sum(-1)


@dataclass(frozen=True)
class InterventionLossConfig:
    """Weights and shapes of the intervention losses (all weights 1.0 as in the paper).

    Args:
        future_weight: weight of ``L_fut`` (Eq. 3).
        q_weight: weight of ``L_Q`` (Eq. 4).
        value_weight: weight of the auxiliary current-value loss.
        risk_weight: weight of ``L_risk`` (Eq. 6).
        trigger_weight: weight of the trigger focal loss.
        beta: Smooth-L1 transition ``rho_beta`` of the Q, value and risk losses (the paper
            leaves it open; 1.0, PyTorch's default, so the value-scale errors are quadratic).
        risk_scale: ``R_t`` is regressed as ``risk_scale * R_t`` (1.0: the paper's target;
            the sign, which is all ``sigmoid(R_hat) >= 0.5`` reads, is unchanged by it).
        focal_alpha: focal-loss weight of the positives (0.75).
        focal_gamma: focal-loss focusing exponent (2.0).

    Examples:
        >>> InterventionLossConfig().focal_alpha
        0.75
    """

    future_weight: float = 1.0
    q_weight: float = 1.0
    value_weight: float = 1.0
    risk_weight: float = 1.0
    trigger_weight: float = 1.0
    beta: float = 1.0
    risk_scale: float = 1.0
    focal_alpha: float = 0.75
    focal_gamma: float = 2.0


class InterventionLoss(LossModule):
    """The summed intervention loss over a batch of prepared steps (a TorchRL ``LossModule``).

    Runs the intervention TensorDict module on (a shallow copy of) the batch and returns a
    TensorDict with each weighted term (``loss_future``, ``loss_q``, ``loss_value``,
    ``loss_risk``, ``loss_trigger``; the terms of heads an ablation removed are absent) and
    their sum ``loss``.

    The keys it reads (the module's outputs and the targets of
    :func:`prepare_intervention_data`) are configurable with :meth:`set_keys` (see
    :class:`_AcceptedKeys`); a module built with other output keys needs the matching
    ``set_keys`` (:meth:`module_out_keys` gives the ``out_keys`` argument of
    :func:`~uniintervene_trl.modules.intervention.make_intervention_module` for the
    configured keys).

    Args:
        intervention_network: the intervention TensorDictModule (:func:`make_intervention_module`).
        config: the weights (:class:`InterventionLossConfig`).

    Examples:
        >>> from uniintervene_trl.modules.intervention import InterventionConfig
        >>> net = InterventionNet(InterventionConfig(state_dim=4, hidden=(16,), latent_dim=8, head_hidden=8))
        >>> td = TensorDict({"observation": torch.randn(5, 4), "action": torch.randn(5, 7),
        ...     "value_history": torch.rand(5, 9), "target_latent": torch.randn(5, 8), "q_target": torch.rand(5, 1),
        ...     "value_target": torch.rand(5, 1), "tvr_risk": torch.randn(5, 1),
        ...     "trigger_label": torch.ones(5, 1)}, [5])
        >>> loss = InterventionLoss(make_intervention_module(net))
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss', 'loss_future', 'loss_q', 'loss_risk', 'loss_trigger', 'loss_value']
        >>> loss.set_keys(trigger_label="mined_label")
        >>> "mined_label" in loss.in_keys
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            future (NestedKey): the predicted future latent ``z_hat_{t+1}`` (module output).
                Defaults to ``"future_latent"``.
            q_heads (NestedKey): the twin Q heads ``(q1, q2)`` (module output). Defaults to ``"q_heads"``.
            value_aux (NestedKey): the auxiliary current-value head (module output). Defaults to
                ``"value_aux"``.
            risk (NestedKey): the raw risk ``R_hat`` (module output). Defaults to ``"risk"``.
            trigger_logit (NestedKey): the trigger logit (module output). Defaults to ``"trigger_logit"``.
            trigger_score (NestedKey): the trigger probability (module output). Defaults to
                ``"trigger_score"``.
            score (NestedKey): the online score ``s_int`` (module output). Defaults to
                ``"intervention_score"``.
            target_latent (NestedKey): the frozen target encoder on ``o_{t+1}``. Defaults to
                ``"target_latent"``.
            q_target (NestedKey): ``q*_t = V(o_{t+1})``. Defaults to ``"q_target"``.
            value_target (NestedKey): ``V(o_t)``. Defaults to ``"value_target"``.
            risk_target (NestedKey): ``R_t`` of Eq. (5). Defaults to ``"tvr_risk"``.
            trigger_label (NestedKey): the mined trigger label. Defaults to ``"trigger_label"``.
        """

        future: NestedKey = INTERVENTION_OUT_KEYS["future"]
        q_heads: NestedKey = INTERVENTION_OUT_KEYS["q_heads"]
        value_aux: NestedKey = INTERVENTION_OUT_KEYS["value_aux"]
        risk: NestedKey = INTERVENTION_OUT_KEYS["risk"]
        trigger_logit: NestedKey = INTERVENTION_OUT_KEYS["trigger_logit"]
        trigger_score: NestedKey = INTERVENTION_OUT_KEYS["trigger_score"]
        score: NestedKey = INTERVENTION_OUT_KEYS["score"]
        target_latent: NestedKey = INTERVENTION_TARGET_KEYS["latent"]
        q_target: NestedKey = INTERVENTION_TARGET_KEYS["q"]
        value_target: NestedKey = INTERVENTION_TARGET_KEYS["value"]
        risk_target: NestedKey = INTERVENTION_TARGET_KEYS["risk"]
        trigger_label: NestedKey = INTERVENTION_TARGET_KEYS["label"]

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    #: module output roles (:data:`INTERVENTION_OUT_KEYS`) that are tensor keys of the loss
    _OUTPUT_ROLES = ("future", "q_heads", "value_aux", "risk", "trigger_logit", "trigger_score", "score")

    def __init__(self, intervention_network: TensorDictModuleBase, config: InterventionLossConfig | None = None):
        super().__init__()
        self.intervention_network = intervention_network
        self.config = config or InterventionLossConfig()
        self._in_keys: list[NestedKey] | None = None
        self._out_keys: list[str] | None = None

    @classmethod
    def from_net(cls, net: InterventionNet, config: InterventionLossConfig | None = None, *,
                 keys: Mapping[str, NestedKey] | None = None,
                 in_keys: Sequence[NestedKey] | None = None) -> InterventionLoss:
        """The loss over :func:`make_intervention_module` of ``net``, with the module's outputs
        written where the loss reads them.

        Args:
            net: the network.
            config: the weights.
            keys: :meth:`set_keys` arguments (module outputs and targets).
            in_keys: the module's inputs (default
                :func:`~uniintervene_trl.modules.intervention.default_in_keys`).

        Examples:
            >>> from uniintervene_trl.modules.intervention import InterventionConfig
            >>> net = InterventionNet(InterventionConfig(state_dim=2, hidden=(8,), latent_dim=4, head_hidden=4))
            >>> loss = InterventionLoss.from_net(net, keys={"score": ("critic", "score")})
            >>> ("critic", "score") in loss.module.out_keys
            True
        """
        loss = cls(make_intervention_module(net, in_keys), config)
        if keys:
            loss.set_keys(**keys)
            loss.intervention_network = make_intervention_module(net, in_keys, loss.module_out_keys())
        return loss

    @property
    def module(self) -> TensorDictModuleBase:
        """The intervention TensorDict module (alias of :attr:`intervention_network`)."""
        return self.intervention_network

    def module_out_keys(self) -> dict[str, NestedKey]:
        """The module's output keys by role under the configured keys (``out_keys`` of
        :func:`~uniintervene_trl.modules.intervention.make_intervention_module`)."""
        return {**INTERVENTION_OUT_KEYS, **{r: getattr(self.tensor_keys, r) for r in self._OUTPUT_ROLES}}

    def _forward_value_estimator_keys(self, **kwargs: Any) -> None:
        # no value estimator: only the keys read change
        self._in_keys = None

    def _set_in_keys(self) -> None:
        tk = self.tensor_keys
        targets = [tk.target_latent, tk.q_target, tk.value_target, tk.risk_target, tk.trigger_label]
        self._in_keys = list(dict.fromkeys([*getattr(self.intervention_network, "in_keys", []), *targets]))

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys a batch needs: the module's inputs and the targets."""
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values: list[NestedKey]) -> None:
        self._in_keys = values

    @property
    def out_keys(self) -> list[str]:
        """The entries :meth:`forward` may return (the ablated heads' terms are left out)."""
        if self._out_keys is None:
            self._out_keys = ["loss", "loss_future", "loss_q", "loss_value", "loss_risk", "loss_trigger"]
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values: list[str]) -> None:
        self._out_keys = values

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Run the module on a shallow copy of ``tensordict`` and return :meth:`loss_terms`."""
        return self.loss_terms(self.intervention_network(tensordict.clone(False)))

    def loss_terms(self, td: TensorDictBase) -> TensorDict:
        """The loss of a batch the module has already run on (its outputs and the targets)."""
        c, tk = self.config, self.tensor_keys
        terms: dict[str, torch.Tensor] = {}
        keys = td.keys(True, True)
        if tk.future in keys:
            terms["loss_future"] = c.future_weight * normalized_mse(td[tk.future], td[tk.target_latent]).mean()
        if tk.q_heads in keys:
            qs = td[tk.q_heads]
            target = td[tk.q_target].expand_as(qs)
            terms["loss_q"] = c.q_weight * F.smooth_l1_loss(qs, target, beta=c.beta, reduction="none").sum(-1).mean()
            terms["loss_value"] = c.value_weight * F.smooth_l1_loss(td[tk.value_aux], td[tk.value_target], beta=c.beta)
        terms["loss_risk"] = c.risk_weight * F.smooth_l1_loss(td[tk.risk], c.risk_scale * td[tk.risk_target],
                                                              beta=c.beta)
        terms["loss_trigger"] = c.trigger_weight * binary_focal_loss(
            td[tk.trigger_logit], td[tk.trigger_label], alpha=c.focal_alpha, gamma=c.focal_gamma)
        out = TensorDict(terms, [])
        out["loss"] = sum(terms.values())
        return out


# ------------------------------------------------------------------------------ data prep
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
            the proxy value's ``encoder``.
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
    was_training = [m.training for m in (value_net, target_encoder) if isinstance(m, nn.Module)]
    for m in (value_net, target_encoder):
        if isinstance(m, nn.Module):
            m.eval()
    out = []
    try:
        for ep in episodes:
            T = int(ep.shape[0])
            obs = [ep.get(k) for k in obs_keys]
            nxt = [ep.get(("next", k) if isinstance(k, str) else ("next", *k), None) for k in obs_keys]
            nxt = [n if n is not None else o for n, o in zip(nxt, obs)]
            v = _batched(value_fn, obs, cfg.batch_size).reshape(T, 1)
            td = TensorDict({k: ep.get(k) for k in obs_keys}, [T])
            td.set("action", ep.get(cfg.action_key).float())
            td.set(INTERVENTION_TARGET_KEYS["value"], v)
            td.set(INTERVENTION_TARGET_KEYS["q"], _batched(value_fn, nxt, cfg.batch_size).reshape(T, 1))
            td.set(INTERVENTION_TARGET_KEYS["latent"], _batched(target_encoder, nxt, cfg.batch_size).reshape(T, -1))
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


def running_normalize_history(history: torch.Tensor, values: torch.Tensor,
                              min_range: float = DEFAULT_MIN_RANGE) -> torch.Tensor:
    """Min-max normalize each window ``V_{t-K..t}`` by the running min / max of ``V_0..V_t`` (causal).

    ``(V - min_{s<=t} V_s) / max(max_{s<=t} V_s - min_{s<=t} V_s, min_range)``: the online
    stand-in of the per-episode normalization of the labels (which needs the whole episode).

    Args:
        history: ``[T, K + 1]`` windows of one episode.
        values: ``[T]`` the episode's values.
        min_range: the guard of :func:`~uniintervene_trl.data.labels.minmax_normalize`.

    Examples:
        >>> v = torch.tensor([0.2, 0.4, 0.3])
        >>> running_normalize_history(torch.stack([v, v, v]), v)[1]
        tensor([0.0000, 1.0000, 0.5000])
    """
    lo, span = running_minmax(values, min_range)
    return (history - lo[:, None]) / span[:, None]


def fit_normalization(net: InterventionNet, data: TensorDictBase, key: NestedKey = "observation") -> None:
    """Set ``net``'s state standardization to the mean / std of ``data[key]`` (training split).

    Examples:
        >>> from uniintervene_trl.modules.intervention import InterventionConfig
        >>> net = InterventionNet(InterventionConfig(state_dim=1, hidden=(4,), latent_dim=2, head_hidden=2))
        >>> fit_normalization(net, TensorDict({"observation": torch.tensor([[1.0], [3.0]])}, [2]))
        >>> net.obs_loc.item()
        2.0
    """
    x = data.get(key).float().reshape(-1, net.config.state_dim)
    net.set_normalization(x.mean(0), x.std(0, unbiased=False))


# ------------------------------------------------------------------------------ training
@dataclass(frozen=True)
class InterventionTrainConfig:
    """AdamW training of the intervention module.

    Args:
        epochs: passes over the training steps (the paper's 30).
        batch_size: steps per update (the paper: 12-100 with a VLM; a small MLP takes more).
        lr: AdamW learning rate (one rate: the backbone is a small from-scratch MLP, not
            the paper's LoRA VLM with its 2e-5 backbone / 1e-4 head rates).
        weight_decay: AdamW weight decay.
        grad_clip: global gradient-norm clip (``0``: none).
        seed: shuffling and initialization seed.
        eval_every: epochs between validation passes.
        select_by: which validation pass's weights are kept: ``"loss"`` (the lowest total
            validation loss) or ``"f1"`` (the highest F1 at ``select_tau`` of the online
            score the net is configured with, ``InterventionConfig.score``; ties: lower loss).
            The summed loss is dominated by the regression heads and the trigger's focal
            term swings from epoch to epoch, so the loss minimum is a poor trigger; report
            test-split metrics next to validation ones when selecting on F1.
        select_tau: the threshold of ``select_by="f1"`` (the online ``tau_int``).
    """

    epochs: int = 30
    batch_size: int = 256
    lr: float = 3e-4
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    seed: int = 0
    eval_every: int = 1
    select_by: Literal["loss", "f1"] = "f1"
    select_tau: float = 0.5

    def __post_init__(self):
        if self.select_by not in ("loss", "f1"):
            raise ValueError(f"InterventionTrainConfig.select_by must be 'loss' or 'f1', got {self.select_by!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        return asdict(self)


def _state_key(net: InterventionNet, in_keys: Sequence[NestedKey] | None) -> NestedKey:
    """The state-vector key among the module's inputs (the last observation key)."""
    return OBSERVATION_KEY if in_keys is None else list(in_keys)[net.num_obs_inputs - 1]


@torch.no_grad()
def _val_pass(loss_fn: InterventionLoss, data: TensorDictBase, batch_size: int,
              tau: float | None = None) -> dict[str, float]:
    """Mean validation loss terms and, with ``tau``, the F1 of the online score: one forward pass."""
    sums: dict[str, float] = {}
    scores = []
    n = data.shape[0]
    for i in range(0, n, batch_size):
        td = loss_fn.module(data[i:i + batch_size].clone(False))
        for k, v in loss_fn.loss_terms(td).items():
            sums[k] = sums.get(k, 0.0) + float(v) * td.shape[0]
        scores.append(td[loss_fn.tensor_keys.score])
    out = {k: v / n for k, v in sums.items()}
    if tau is not None:
        s = torch.cat(scores).reshape(-1).numpy()
        labels = data[loss_fn.tensor_keys.trigger_label].reshape(-1).numpy() > 0.5
        out["f1"] = float(binary_scores(s, labels, tau)["f1"])
    return out


def train_intervention(
    net: InterventionNet,
    train: TensorDictBase,
    val: TensorDictBase | None = None,
    config: InterventionTrainConfig | None = None,
    loss_config: InterventionLossConfig | None = None,
    *,
    fit_stats: bool = True,
    keys: Mapping[str, NestedKey] | None = None,
    in_keys: Sequence[NestedKey] | None = None,
) -> list[dict[str, float]]:
    """Train the intervention module on prepared steps with AdamW (in place).

    Args:
        net: the network (its state normalization is fit on ``train`` when ``fit_stats``).
        train: prepared training steps (:func:`prepare_intervention_data`).
        val: prepared validation steps; when given, the weights of the best validation pass
            (:attr:`InterventionTrainConfig.select_by`) are restored at the end.
        config: the optimization settings.
        loss_config: the loss weights.
        fit_stats: fit the observation standardization on ``train`` first.
        keys: :meth:`InterventionLoss.set_keys` arguments (where the targets are read and the
            module's outputs written).
        in_keys: the module's inputs (default
            :func:`~uniintervene_trl.modules.intervention.default_in_keys`; the state vector
            is the last observation key).

    Returns:
        the history: one dict per epoch (``epoch``, ``train_loss``, ``val_*`` terms, ``time``).

    Examples:
        >>> from uniintervene_trl.data.rollouts import _toy_episodes
        >>> from uniintervene_trl.modules.intervention import InterventionConfig
        >>> data = prepare_intervention_data(_toy_episodes([12, 10], [True, False])[0],
        ...                                  lambda o: o[:, :1] / 12, lambda o: o)
        >>> net = InterventionNet(InterventionConfig(state_dim=3, hidden=(16,), latent_dim=3, head_hidden=8))
        >>> hist = train_intervention(net, data, data, InterventionTrainConfig(epochs=2, batch_size=8))
        >>> len(hist), hist[-1]["val_loss"] > 0
        (2, True)
    """
    cfg = config or InterventionTrainConfig()
    torch.manual_seed(cfg.seed)
    if fit_stats:
        fit_normalization(net, train, _state_key(net, in_keys))
    loss_fn = InterventionLoss.from_net(net, loss_config, keys=keys, in_keys=in_keys)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    g = torch.Generator().manual_seed(cfg.seed)
    n = train.shape[0]
    history: list[dict[str, float]] = []
    best, best_state = (-math.inf, math.inf), None
    t0 = time.perf_counter()
    for epoch in range(cfg.epochs):
        net.train()
        perm = torch.randperm(n, generator=g)
        total, seen = 0.0, 0
        for i in range(0, n, cfg.batch_size):
            batch = train[perm[i:i + cfg.batch_size]]
            loss = loss_fn(batch)["loss"]
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip:
                nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
            opt.step()
            total += float(loss.detach()) * batch.shape[0]
            seen += batch.shape[0]
        rec: dict[str, float] = {"epoch": epoch + 1, "train_loss": total / max(seen, 1)}
        if val is not None and ((epoch + 1) % cfg.eval_every == 0 or epoch + 1 == cfg.epochs):
            net.eval()
            tau = cfg.select_tau if cfg.select_by == "f1" else None
            rec.update({f"val_{k}": v for k, v in _val_pass(loss_fn, val, 4 * cfg.batch_size, tau).items()})
            if cfg.select_by == "f1":
                key = (rec["val_f1"], -rec["val_loss"])
            else:
                key = (-rec["val_loss"], 0.0)
            if key > best:
                best, best_state = key, copy.deepcopy(net.state_dict())
        rec["time"] = time.perf_counter() - t0
        history.append(rec)
        logger.info("epoch %d: %s", epoch + 1, {k: round(v, 5) for k, v in rec.items()})
    if best_state is not None:
        net.load_state_dict(best_state)
    net.eval()
    return history


def _episode_slices(data: TensorDictBase) -> list[np.ndarray]:
    """Row indices of each episode of prepared steps (consecutive ``episode_id`` runs; one episode without it)."""
    n = data.shape[0]
    ep = data["episode_id"].reshape(-1).numpy() if "episode_id" in data.keys() else np.zeros(n, dtype=np.int64)
    return np.split(np.arange(n), np.flatnonzero(np.diff(ep)) + 1)


def _true_stagnation(episode: TensorDictBase, window: int, min_rise: float) -> np.ndarray:
    """:func:`~uniintervene_trl.data.labels.stagnation_ground_truth` of one prepared episode (all False without progress)."""
    if "progress" not in episode.keys():
        return np.zeros(episode.shape[0], dtype=bool)
    keys = episode.keys()
    return stagnation_ground_truth(
        episode["progress"].reshape(-1).numpy(),
        episode[INTERVENER_KEY].reshape(-1).numpy() if INTERVENER_KEY in keys else None,
        window, min_rise, done=episode["done"].reshape(-1).numpy() if "done" in keys else None)


def trigger_label_report(data: TensorDictBase, *, stagnation_window: int = 8,
                         stagnation_min_rise: float = 0.02) -> dict[str, Any]:
    """Mined-label statistics of prepared steps and their agreement with the true stagnation.

    The truth (simulation only) is :func:`~uniintervene_trl.data.labels.stagnation_ground_truth`:
    privileged progress rising less than ``stagnation_min_rise`` over ``stagnation_window``
    steps, or a human takeover.

    Returns:
        ``{"statistics"`` (:func:`~uniintervene_trl.data.labels.label_statistics`),
        ``"true_stagnation_rate"``, ``"agreement"`` and ``"agreement_tol2"`` (precision,
        recall, F1 step-wise and with a 2-step tolerance)``}``.

    Examples:
        >>> from uniintervene_trl.data.rollouts import _toy_episodes
        >>> data = prepare_intervention_data(_toy_episodes([12, 10], [True, False])[0],
        ...                                  lambda o: o[:, :1] / 12, lambda o: o)
        >>> sorted(trigger_label_report(data))
        ['agreement', 'agreement_tol2', 'statistics', 'true_stagnation_rate']
    """
    splits = _episode_slices(data)
    rules = data["trigger_rule"].reshape(-1).numpy()
    rules = [rules[i] for i in splits]
    mined = [r != 0 for r in rules]
    truth = [_true_stagnation(data[torch.as_tensor(i)], stagnation_window, stagnation_min_rise) for i in splits]
    return {"statistics": label_statistics(rules), "true_stagnation_rate": float(np.concatenate(truth).mean()),
            "agreement": label_agreement(mined, truth)._asdict(),
            "agreement_tol2": label_agreement(mined, truth, tolerance=2)._asdict()}


@torch.no_grad()
def evaluate_intervention(
    net: InterventionNet,
    data: TensorDictBase,
    *,
    tau: float = 0.5,
    loss_config: InterventionLossConfig | None = None,
    stagnation_window: int = 8,
    stagnation_min_rise: float = 0.02,
    grace: int = 20,
    batch_size: int = 4096,
    keys: Mapping[str, NestedKey] | None = None,
    in_keys: Sequence[NestedKey] | None = None,
) -> dict[str, Any]:
    """Offline metrics of a trained module on prepared steps (Table 2's offline columns and more).

    Both candidate online scores are evaluated: ``"risk"`` = ``sigmoid(R_hat)`` and
    ``"trigger"`` = the trigger head's probability; for each: F1 / precision / recall at
    ``tau`` against the mined labels, AUROC, and the trigger timing
    (:func:`~uniintervene_trl.metrics.trigger_timing`) with stall events from the injected
    ``perturbation`` key when present (else from
    :func:`~uniintervene_trl.data.labels.stagnation_ground_truth`) and productive steps =
    neither perturbed, nor truly stagnating, nor human-controlled. Also the validation
    Q-loss (Eq. 4, ``nan`` without a Q head) and the loss terms. ``chosen_score`` is the
    score with the better F1 (:func:`~uniintervene_trl.metrics.choose_online_score`).

    Args:
        net: the trained network.
        data: prepared steps (:func:`prepare_intervention_data`; episodes in order).
        tau: the online threshold ``tau_int``.
        loss_config: the loss weights of the reported terms (and the ``beta`` of the Q-loss).
        stagnation_window: window of the true stagnation (without ``perturbation``).
        stagnation_min_rise: minimal progress rise of the true stagnation.
        grace: trigger-timing grace steps.
        batch_size: inference batch.
        keys: :meth:`InterventionLoss.set_keys` arguments: where the targets (labels, ``q*``)
            are read and the module's outputs written.
        in_keys: the module's inputs (default
            :func:`~uniintervene_trl.modules.intervention.default_in_keys`).

    Examples:
        >>> from uniintervene_trl.data.rollouts import _toy_episodes
        >>> from uniintervene_trl.modules.intervention import InterventionConfig
        >>> data = prepare_intervention_data(_toy_episodes([12, 10], [True, False])[0],
        ...                                  lambda o: o[:, :1] / 12, lambda o: o)
        >>> net = InterventionNet(InterventionConfig(state_dim=3, hidden=(16,), latent_dim=3, head_hidden=8))
        >>> m = evaluate_intervention(net, data)
        >>> sorted(m["scores"]), m["chosen_score"] in ("risk", "trigger")
        (['risk', 'trigger'], True)
        >>> renamed = data.clone(False).rename_key_("trigger_label", "label")
        >>> r = evaluate_intervention(net, renamed, keys={"trigger_label": "label"})
        >>> r["losses"] == m["losses"], r["scores"]["risk"]["f1"] == m["scores"]["risk"]["f1"]
        (True, True)
    """
    net.eval()
    loss_fn = InterventionLoss.from_net(net, loss_config, keys=keys, in_keys=in_keys)
    module, tk = loss_fn.module, loss_fn.tensor_keys
    n = data.shape[0]
    outs = [module(data[i:i + batch_size].clone(False)) for i in range(0, n, batch_size)]
    pred = torch.cat(outs, 0)
    labels = data[tk.trigger_label].reshape(-1).numpy() > 0.5
    beta = loss_fn.config.beta
    result: dict[str, Any] = {
        "steps": n, "positive_rate": float(labels.mean()) if n else float("nan"),
        "losses": {k: float(v) for k, v in loss_fn.loss_terms(pred).items()},
        "q_loss": q_loss(pred[tk.q_heads].numpy(), data[tk.q_target].numpy(), beta)
        if tk.q_heads in pred.keys(True, True) else float("nan"),
    }
    candidates = {"risk": torch.sigmoid(pred[tk.risk]).reshape(-1).numpy(),
                  "trigger": pred[tk.trigger_score].reshape(-1).numpy()}
    splits = _episode_slices(data)
    stalled, productive = [], []
    for idx in splits:
        sub = data[torch.as_tensor(idx)]
        truth = _true_stagnation(sub, stagnation_window, stagnation_min_rise)
        if PERTURBATION_KEY in sub.keys():
            pert = sub[PERTURBATION_KEY].reshape(-1).numpy() != 0
            stalled.append(pert)
            productive.append(~pert & ~truth)
        else:
            stalled.append(truth)
            productive.append(~truth)
    scores = {}
    for name, s in candidates.items():
        r = binary_scores(s, labels, tau)
        r["auroc"] = auroc(s, labels)
        r["timing"] = trigger_timing([s[idx] >= tau for idx in splits], stalled, productive, grace=grace)
        scores[name] = r
    result["scores"] = scores
    result["chosen_score"] = choose_online_score({k: v["f1"] for k, v in scores.items()})
    return result
