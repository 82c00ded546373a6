"""The proxy value function's training objective (Eq. vf_proxy) as a TorchRL ``LossModule``.

``L = 1.0 L_TD + 0.3 L_label + 1.0 L_mono + 0.05 L_CQL`` (Appendix "Proxy Value Function",
Eqs. vf_proxy, vf_td, vf_label, vf_mono, vf_cql), with a warm-up during which only the label
regression and the monotonic hinge are active. :class:`ProxyValueLoss` is a TorchRL
``LossModule`` over the value's TensorDict module (reads a TensorDict, returns a TensorDict
whose ``loss_*`` entries sum to the objective; keys configurable with ``set_keys``). The
optional target copy is a plain module updated by the trainer (no functional parameters).

Documented choices where the paper is silent:

* **TD bootstrap**: ``sg[r + gamma (1 - d) V(o_{t+1})]`` with ``V = min(V1, V2)`` of the
  online network under ``no_grad`` (the paper's stop-gradient); an optional Polyak target
  copy (:attr:`~uniintervene_trl.trainers.value.ProxyValueTrainConfig.target_tau`) is
  available but off by default. ``r`` is the sparse terminal reward ``("next", "reward")``
  and ``d`` the termination flag ``("next", "terminated")`` (a time-limit truncation
  bootstraps).
* **CQL candidates** ``N(o_t)``: ``n_candidates = 8`` states drawn uniformly from failed
  training trajectories per ``o_t``, plus ``o_t`` itself (``cql_include_self``), which keeps
  the term non-negative (``logsumexp >= V(o_t)``) and bounded below, as the data action is
  inside CQL(H)'s log-sum-exp over actions. The term acts on ``V = min(V1, V2)`` as written.
* **Monotonic hinge** on every transition of a successful episode, ``(o_t, o_{t+1})`` with
  gradients through both values.

Where the rest went: the batches (``CANDIDATES_KEY``, ``make_value_batch``,
``add_instruction_embedding``) are in :mod:`uniintervene_trl.data.value_batches`, the training
loop (``ProxyValueTrainConfig``, ``train_proxy_value``, its epochs and early stopping) in
:mod:`uniintervene_trl.trainers.value`, the quality metrics (``spearman``,
``episode_values``, ``value_quality``) in :mod:`uniintervene_trl.metrics`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from ..data.value_batches import CANDIDATES_KEY
from ..modules.value import INSTRUCTION_KEY, make_proxy_value_module, value_in_keys
from ._keyed import KeyedLossModule

__all__ = [
    "ProxyValueLossConfig",
    "ProxyValueLoss",
]


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask.to(x.dtype)
    return (x * m).sum() / m.sum().clamp_min(1.0)


@dataclass(frozen=True)
class ProxyValueLossConfig:
    """Weights and constants of Eq. (vf_proxy).

    Args:
        td_weight: ``lambda_TD`` (1.0).
        label_weight: ``lambda_label`` (0.3).
        mono_weight: ``lambda_prog`` of the monotonic hinge (1.0).
        cql_weight: ``lambda_CQL`` (0.05).
        gamma: discount (0.99).
        beta: Smooth-L1 ``beta`` of the TD and label terms (1.0).
        cql_include_self: add ``o_t`` to its candidate set ``N(o_t)`` (see module docs).
        failure_reward: if not ``None``, the last transition of a failed episode (``("next",
            "done")`` on a row with ``success = False``) is terminal with this reward: the
            "large negative raw return" of failed episodes in Appendix "Progress Labeling".
            ``None``: failed episodes end in a time-limit truncation and bootstrap (Eq. vf_td
            with ``d = terminated`` literally).
        label_on_failures: also regress ``V`` onto the NTTG label ``v_t = 0`` on failed
            episodes (default; Appendix "Progress Labeling": "failed episodes receive
            ``v_t = 0`` throughout"; ``False``: Eq. vf_label literally, over ``D+`` only).
    """

    td_weight: float = 1.0
    label_weight: float = 0.3
    mono_weight: float = 1.0
    cql_weight: float = 0.05
    gamma: float = 0.99
    beta: float = 1.0
    cql_include_self: bool = True
    failure_reward: float | None = None
    label_on_failures: bool = True


class ProxyValueLoss(KeyedLossModule):
    """The proxy-value objective of Eq. (vf_proxy) on a TensorDict batch of transitions (a TorchRL ``LossModule``).

    The value is a TensorDict module (:func:`~uniintervene_trl.modules.value.make_proxy_value_module`)
    that reads the observation keys and writes ``V = min(V1, V2)`` and the twin heads. The loss
    runs it on the observations at the root, under ``"next"`` (the instruction embedding, if
    missing there, is taken from the root) and, for the CQL term, under
    :data:`CANDIDATES_KEY` (batch ``[B, N]``, the same observation keys; a missing
    instruction embedding is broadcast from the root). It also reads ``("next", "reward")``,
    ``("next", "terminated")`` (and ``("next", "done")`` with a ``failure_reward``), the NTTG
    label ``nttg`` and the episode outcome ``success``. All of these names are configurable
    with :meth:`set_keys` (see :class:`_AcceptedKeys`).

    Returns a TensorDict with the weighted terms ``loss_td`` (Eq. vf_td, both heads),
    ``loss_label`` (Eq. vf_label), ``loss_mono`` (Eq. vf_mono), ``loss_cql`` (Eq. vf_cql),
    their sum ``loss`` (back-propagate this one, or the ``loss_*`` terms, not both), the
    unweighted ``term_*`` (detached, for logging) and ``td_target`` / ``value`` means. With
    ``warmup=True`` the TD and CQL terms are zero.

    Args:
        value_network: the value: a :class:`~uniintervene_trl.modules.value.ProxyValue` (or
            any module ``(*obs) -> (V1, V2)``), wrapped with ``make_proxy_value_module`` under
            the configured ``value`` / ``value_heads`` keys, or a TensorDict module that reads
            the observation keys and writes those two keys.
        config: weights and constants.
        in_keys: the value's input keys when ``value_network`` is a plain module (default
            :func:`~uniintervene_trl.modules.value.value_in_keys` of its ``hparams``, with the
            configured ``instruction`` key).
        target_net: optional target copy for the TD bootstrap, of the same kind as
            ``value_network`` (``None``: the online value under ``no_grad``).

    Examples:
        >>> from uniintervene_trl.modules.value import ProxyValue
        >>> net = ProxyValue(3, hidden=(8,), latent_dim=4)
        >>> td = TensorDict({"observation": torch.randn(4, 3), "nttg": torch.rand(4, 1),
        ...                  "success": torch.tensor([[True], [True], [False], [False]]),
        ...                  "next": {"observation": torch.randn(4, 3), "reward": torch.zeros(4, 1),
        ...                           "terminated": torch.zeros(4, 1, dtype=torch.bool)},
        ...                  "cql_candidates": {"observation": torch.randn(4, 8, 3)}}, [4])
        >>> out = ProxyValueLoss(net)(td, warmup=True)
        >>> float(out["loss_td"]), float(out["loss_cql"])
        (0.0, 0.0)
        >>> loss = ProxyValueLoss(make_proxy_value_module(net))  # the same loss over the TensorDict module
        >>> loss.set_keys(label="progress_label")
        >>> loss.in_keys[:4]
        ['observation', ('next', 'observation'), 'progress_label', 'success']
        >>> float(loss(td.rename_key_("nttg", "progress_label"), warmup=True)["loss"]) == float(out["loss"])
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            value (NestedKey): where the value module writes ``V = min(V1, V2)``. Defaults to ``"value"``.
            value_heads (NestedKey): where it writes ``(V1, V2)`` ``[..., 2]``. Defaults to ``"value_heads"``.
            label (NestedKey): the NTTG progress label ``v_t``. Defaults to ``"nttg"``.
            success (NestedKey): the episode outcome of each row. Defaults to ``"success"``.
            reward (NestedKey): the sparse reward, read under ``"next"``. Defaults to ``"reward"``.
            done (NestedKey): the episode end, read under ``"next"``. Defaults to ``"done"``.
            terminated (NestedKey): the termination flag, read under ``"next"``. Defaults to ``"terminated"``.
            candidates (NestedKey): the sub-TensorDict ``[B, N]`` of CQL candidate states.
                Defaults to ``"cql_candidates"``.
            instruction (NestedKey): the instruction embedding (taken from the root where the
                next / candidate states lack it). Defaults to ``"instruction_embedding"``.
        """

        value: NestedKey = "value"
        value_heads: NestedKey = "value_heads"
        label: NestedKey = "nttg"
        success: NestedKey = "success"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        candidates: NestedKey = CANDIDATES_KEY
        instruction: NestedKey = INSTRUCTION_KEY

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, value_network: nn.Module, config: ProxyValueLossConfig | None = None, *,
                 in_keys: Sequence[NestedKey] | None = None, target_net: nn.Module | None = None):
        super().__init__()
        self.config = config or ProxyValueLossConfig()
        self._wrapped = not isinstance(value_network, TensorDictModuleBase)
        self._value_keys = list(in_keys) if in_keys is not None else None
        self._out_keys: list[str] | None = None
        if self._wrapped:
            self._wrap(value_network, target_net)
        else:
            self.value_network = value_network
            self.target_value_network = target_net

    def _wrap(self, net: nn.Module, target: nn.Module | None) -> None:
        """Wrap plain value nets as TensorDict modules under the configured keys."""
        tk = self.tensor_keys
        if self._value_keys is not None:
            keys = self._value_keys
        else:
            hp = net.hparams
            keys = value_in_keys(hp["obs_mode"]) + ([tk.instruction] if hp["instruction_dim"] > 0 else [])
        self.value_network = make_proxy_value_module(net, keys, tk.value, tk.value_heads)
        self.target_value_network = (make_proxy_value_module(target, keys, tk.value, tk.value_heads)
                                     if target is not None else None)

    @property
    def net(self) -> nn.Module:
        """The value network inside the TensorDict module (e.g. the :class:`ProxyValue`)."""
        return _unwrap(self.value_network)

    @property
    def target_net(self) -> nn.Module | None:
        """The target value network, if any."""
        return _unwrap(self.target_value_network) if self.target_value_network is not None else None

    @property
    def value_keys(self) -> list[NestedKey]:
        """The observation keys the value reads, in order."""
        return list(self.value_network.in_keys)

    def _forward_value_estimator_keys(self, **kwargs: Any) -> None:
        # no value estimator: the wrappers follow the keys, and the keys read change
        if self._wrapped:
            self._wrap(self.net, self.target_net)
        super()._forward_value_estimator_keys(**kwargs)

    def _set_in_keys(self) -> None:
        tk, obs = self.tensor_keys, self.value_keys
        cand = [(*_as_tuple(tk.candidates), *_as_tuple(k)) for k in obs if k != tk.instruction]
        keys = [*obs, *[("next", *_as_tuple(k)) for k in obs if k != tk.instruction], tk.label, tk.success,
                ("next", *_as_tuple(tk.reward)), ("next", *_as_tuple(tk.terminated)), *cand]
        if self.config.failure_reward is not None:
            keys.append(("next", *_as_tuple(tk.done)))
        self._in_keys = list(dict.fromkeys(k[0] if isinstance(k, tuple) and len(k) == 1 else k for k in keys))

    @property
    def out_keys(self) -> list[str]:
        """The entries :meth:`forward` returns."""
        if self._out_keys is None:
            self._out_keys = ["loss_td", "loss_label", "loss_mono", "loss_cql", "loss", "term_td", "term_label",
                              "term_mono", "term_cql", "td_target", "value"]
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values: list[str]) -> None:
        self._out_keys = values

    def _inputs(self, td: TensorDictBase, source: TensorDictBase) -> TensorDict:
        """The value's observation entries of ``source`` (a missing instruction embedding comes
        from the root ``td``, broadcast over ``source``'s extra batch dims)."""
        out = TensorDict({}, source.batch_size)
        instruction = self.tensor_keys.instruction
        for k in self.value_keys:
            x = source.get(k, None) if k == instruction else source.get(k)
            if x is None:
                x = td.get(k)
                if source.batch_dims > td.batch_dims:
                    x = x.unsqueeze(td.batch_dims).expand(*source.batch_size, x.shape[-1])
            out.set(k, x)
        return out

    def _value(self, module: TensorDictModuleBase, inputs: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        """``(V, heads)`` of the value module on prepared inputs."""
        out = module(inputs)
        return out.get(self.tensor_keys.value), out.get(self.tensor_keys.value_heads)

    def td_target(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``sg[r + gamma (1 - d) V(o_{t+1})]`` of Eq. (vf_td), ``[B, 1]``."""
        tk, cfg = self.tensor_keys, self.config
        module = self.target_value_network if self.target_value_network is not None else self.value_network
        with torch.no_grad():
            v_next, _ = self._value(module, self._inputs(tensordict, tensordict.get("next")))
            nxt = tensordict.get("next")
            r = nxt.get(tk.reward).to(v_next.dtype).reshape(v_next.shape)
            d = nxt.get(tk.terminated).to(v_next.dtype).reshape(v_next.shape)
            if cfg.failure_reward is not None:
                end = nxt.get(tk.done).reshape(v_next.shape).bool()
                end = end & ~tensordict.get(tk.success).reshape(v_next.shape).bool()
                r = torch.where(end, torch.full_like(r, cfg.failure_reward), r)
                d = torch.where(end, torch.ones_like(d), d)
            return r + cfg.gamma * (1.0 - d) * v_next

    def cql_term(self, tensordict: TensorDictBase, v: torch.Tensor) -> torch.Tensor:
        """Eq. (vf_cql): ``E[logsumexp_{N(o_t)} V] - E[V(o_t)]`` given ``v = V(o_t)`` ``[B, 1]``."""
        cand = tensordict.get(self.tensor_keys.candidates)
        vc, _ = self._value(self.value_network, self._inputs(tensordict, cand))
        vc = vc.squeeze(-1)  # [B, N]
        if self.config.cql_include_self:
            vc = torch.cat([v, vc], -1)
        return torch.logsumexp(vc, -1).mean() - v.mean()

    def forward(self, tensordict: TensorDictBase, *, warmup: bool = False) -> TensorDictBase:
        """The loss terms of a batch (see the class docstring)."""
        cfg, tk = self.config, self.tensor_keys
        v, heads = self._value(self.value_network, self._inputs(tensordict, tensordict))
        v1, v2 = heads[..., :1], heads[..., 1:]
        success = tensordict.get(tk.success).reshape(v.shape).bool()
        label = tensordict.get(tk.label).to(v.dtype).reshape(v.shape)
        label_mask = torch.ones_like(success) if cfg.label_on_failures else success
        term_label = _masked_mean(F.smooth_l1_loss(v, label, beta=cfg.beta, reduction="none"), label_mask)
        v_next_online, _ = self._value(self.value_network, self._inputs(tensordict, tensordict.get("next")))
        term_mono = _masked_mean(torch.relu(v - v_next_online), success)
        zero = v.new_zeros(())
        if warmup:
            term_td, term_cql, target = zero, zero, v.new_zeros(v.shape)
        else:
            target = self.td_target(tensordict)
            term_td = (F.smooth_l1_loss(v1, target, beta=cfg.beta)
                       + F.smooth_l1_loss(v2, target, beta=cfg.beta))
            has_cand = tk.candidates in tensordict.keys(True)
            term_cql = self.cql_term(tensordict, v) if cfg.cql_weight and has_cand else zero
        losses = {"loss_td": cfg.td_weight * term_td, "loss_label": cfg.label_weight * term_label,
                  "loss_mono": cfg.mono_weight * term_mono, "loss_cql": cfg.cql_weight * term_cql}
        return TensorDict({**losses, "loss": sum(losses.values()),
                           "term_td": term_td.detach(), "term_label": term_label.detach(),
                           "term_mono": term_mono.detach(), "term_cql": term_cql.detach(),
                           "td_target": target.mean().detach(), "value": v.mean().detach()}, [])


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _unwrap(module: nn.Module) -> nn.Module:
    """The net inside a :func:`make_proxy_value_module` wrapper (else the TensorDict module's module)."""
    inner = getattr(module, "module", module)
    return getattr(inner, "net", inner)
