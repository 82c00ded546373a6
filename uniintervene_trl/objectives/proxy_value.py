"""Training objective, trainer and quality metrics of the proxy value function (Eq. vf_proxy).

``L = 1.0 L_TD + 0.3 L_label + 1.0 L_mono + 0.05 L_CQL`` (Appendix "Proxy Value Function",
Eqs. vf_proxy, vf_td, vf_label, vf_mono, vf_cql), with a warm-up during which only the label
regression and the monotonic hinge are active. :class:`ProxyValueLoss` is a TorchRL
``LossModule`` over the value's TensorDict module (reads a TensorDict, returns a TensorDict
whose ``loss_*`` entries sum to the objective; keys configurable with ``set_keys``). The
optional target copy is a plain module updated by the trainer (no functional parameters).

Documented choices where the paper is silent:

* **TD bootstrap**: ``sg[r + gamma (1 - d) V(o_{t+1})]`` with ``V = min(V1, V2)`` of the
  online network under ``no_grad`` (the paper's stop-gradient); an optional Polyak target
  copy (:attr:`ProxyValueTrainConfig.target_tau`) is available but off by default. ``r`` is the sparse
  terminal reward ``("next", "reward")`` and ``d`` the termination flag
  ``("next", "terminated")`` (a time-limit truncation bootstraps).
* **CQL candidates** ``N(o_t)``: ``n_candidates = 8`` states drawn uniformly from failed
  training trajectories per ``o_t``, plus ``o_t`` itself (``cql_include_self``), which keeps
  the term non-negative (``logsumexp >= V(o_t)``) and bounded below, as the data action is
  inside CQL(H)'s log-sum-exp over actions. The term acts on ``V = min(V1, V2)`` as written.
* **Monotonic hinge** on every transition of a successful episode, ``(o_t, o_{t+1})`` with
  gradients through both values.
* **Epochs**: ``ceil(#train transitions / batch_size)`` balanced batches; early stopping on
  the full (non-warm-up) loss of a fixed balanced validation batch, counted after warm-up,
  restoring the best weights.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.objectives import LossModule

from ..modules.value import (
    INSTRUCTION_KEY,
    InstructionEmbedding,
    ProxyValue,
    make_proxy_value_module,
    value_in_keys,
)

if TYPE_CHECKING:
    from ..data.rollouts import RolloutDataset

__all__ = [
    "CANDIDATES_KEY",
    "ProxyValueLossConfig",
    "ProxyValueLoss",
    "ProxyValueTrainConfig",
    "add_instruction_embedding",
    "make_value_batch",
    "train_proxy_value",
    "spearman",
    "episode_values",
    "value_quality",
]

logger = logging.getLogger(__name__)

#: sub-TensorDict (batch ``[B, N]``) holding the CQL candidate states of each row
CANDIDATES_KEY: NestedKey = "cql_candidates"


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


class ProxyValueLoss(LossModule):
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
        self._in_keys: list[NestedKey] | None = None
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
        self._in_keys = None

    def _set_in_keys(self) -> None:
        tk, obs = self.tensor_keys, self.value_keys
        cand = [(*_as_tuple(tk.candidates), *_as_tuple(k)) for k in obs if k != tk.instruction]
        keys = [*obs, *[("next", *_as_tuple(k)) for k in obs if k != tk.instruction], tk.label, tk.success,
                ("next", *_as_tuple(tk.reward)), ("next", *_as_tuple(tk.terminated)), *cand]
        if self.config.failure_reward is not None:
            keys.append(("next", *_as_tuple(tk.done)))
        self._in_keys = list(dict.fromkeys(k[0] if isinstance(k, tuple) and len(k) == 1 else k for k in keys))

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys a batch needs (the CQL candidates are optional)."""
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values: list[NestedKey]) -> None:
        self._in_keys = values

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


@dataclass
class ProxyValueTrainConfig:
    """Recipe of :func:`train_proxy_value` (Table "Proxy value function configuration").

    Args:
        loss: loss weights and constants.
        hidden: encoder MLP widths.
        latent_dim: encoder latent dimension.
        value_output: ``"linear"`` or ``"sigmoid"`` value heads (:class:`ProxyValue`).
        instruction_dim: instruction-embedding dimension (0: unconditioned; else
            :class:`InstructionEmbedding` of each episode's task instruction).
        max_epochs: epoch cap.
        warmup_epochs: epochs with only the label and hinge terms (5).
        patience: early-stopping patience in epochs, counted after warm-up (6).
        batch_size: balanced batch size (half successes, half failures).
        success_fraction: share of successful transitions per batch (0.5).
        n_candidates: CQL candidates per state, from failed trajectories (8).
        steps_per_epoch: gradient steps per epoch (``None``: ``ceil(#train / batch_size)``).
        val_size: size of the fixed balanced validation batch of the early stopping.
        lr: AdamW learning rate (from scratch; the paper's 1e-4 head rate is for a
            pretrained backbone).
        weight_decay: AdamW weight decay.
        grad_clip: gradient-norm clip (``None``: off).
        target_tau: Polyak rate of an optional target copy for the TD bootstrap (``None``:
            bootstrap from the online net under stop-gradient, as in Eq. vf_td).
        normalize_obs: standardize the state vector with train-split statistics.
        seed: initialization and sampling seed.
        time_limit_s: wall-clock budget (``None``: none).
    """

    loss: ProxyValueLossConfig = field(default_factory=ProxyValueLossConfig)
    hidden: Sequence[int] = (256, 256)
    latent_dim: int = 128
    value_output: Literal["linear", "sigmoid"] = "sigmoid"
    instruction_dim: int = 0
    max_epochs: int = 60
    warmup_epochs: int = 5
    patience: int = 6
    batch_size: int = 256
    success_fraction: float = 0.5
    n_candidates: int = 8
    steps_per_epoch: int | None = None
    val_size: int = 2048
    lr: float = 3e-4
    weight_decay: float = 1e-4
    grad_clip: float | None = 10.0
    target_tau: float | None = None
    normalize_obs: bool = True
    seed: int = 0
    time_limit_s: float | None = None

    def to_dict(self) -> dict:
        """JSON-serializable form."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d


def add_instruction_embedding(td: TensorDictBase, dataset: RolloutDataset,
                              embedding: InstructionEmbedding) -> TensorDictBase:
    """Write :data:`INSTRUCTION_KEY` from each row's ``task_id`` and the dataset's instructions (in place)."""
    table = embedding([dataset.instructions.get(t, t) for t in dataset.tasks])
    idx = td.get("task_id").reshape(td.batch_size)
    td.set(INSTRUCTION_KEY, table[idx])
    return td


def make_value_batch(dataset: RolloutDataset, batch_size: int, split: str = "train", *, n_candidates: int = 8,
                     success_fraction: float = 0.5, in_keys: Sequence[NestedKey] = ("observation",),
                     embedding: InstructionEmbedding | None = None,
                     generator: torch.Generator | None = None) -> TensorDictBase:
    """A balanced batch of transitions plus :data:`CANDIDATES_KEY` (``n_candidates`` failed states per row).

    Examples:
        >>> from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
        >>> ds = RolloutDataset.from_episodes(*_toy_episodes([5, 6], [True, False]), SplitConfig(fractions=(1, 0, 0)))
        >>> b = make_value_batch(ds, 4, n_candidates=3)
        >>> b[CANDIDATES_KEY]["observation"].shape, int(b["success"].sum())
        (torch.Size([4, 3, 3]), 2)
    """
    batch = dataset.sample_balanced(batch_size, split, generator=generator, success_fraction=success_fraction)
    obs_keys = [k for k in in_keys if k != INSTRUCTION_KEY]
    if n_candidates > 0:
        try:
            cand = dataset.sample(batch_size * n_candidates, split, success=False, generator=generator)
        except ValueError:  # no failed episodes in this split: no CQL term
            cand = None
        if cand is not None:
            batch.set(CANDIDATES_KEY, cand.select(*obs_keys).reshape(batch_size, n_candidates))
    if embedding is not None:
        add_instruction_embedding(batch, dataset, embedding)
    return batch


def _state_stats(dataset: RolloutDataset) -> tuple[torch.Tensor, torch.Tensor]:
    obs = dataset.split("train").get("observation").float()
    obs = obs.reshape(-1, obs.shape[-1])
    return obs.mean(0), obs.std(0)


def train_proxy_value(dataset: RolloutDataset, config: ProxyValueTrainConfig | None = None, *,
                      obs_mode: str = "state", image_size: int = 128) -> tuple[ProxyValue, list[dict]]:
    """Train a :class:`ProxyValue` on a rollout dataset (Appendix "Proxy Value Function").

    Balanced success / failure batches with CQL candidates from failed trajectories, AdamW,
    ``warmup_epochs`` of label + hinge only, then the full Eq. (vf_proxy); early stopping on
    the validation loss with ``patience`` (best weights restored).

    Args:
        dataset: the rollouts (its ``train`` and, if not empty, ``val`` splits are used;
            without validation episodes the training loss drives early stopping).
        config: the recipe.
        obs_mode: observation mode of the episodes.
        image_size: camera resolution (pixel modes).

    Returns:
        ``(net in eval mode, history)``, one dict per epoch (mean ``term_*`` of train and
        validation, ``val_loss``, ``warmup``, ``seconds``).

    Examples:
        >>> from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
        >>> ds = RolloutDataset.from_episodes(*_toy_episodes([8, 8, 8, 8], [True, False, True, False]),
        ...                                   SplitConfig(method="permutation", fractions=(0.5, 0.5, 0)))
        >>> net, hist = train_proxy_value(ds, ProxyValueTrainConfig(hidden=(16,), latent_dim=8, max_epochs=3,
        ...                                               warmup_epochs=1, batch_size=16))
        >>> len(hist), hist[0]["warmup"], hist[-1]["warmup"]
        (3, True, False)
    """
    cfg = config or ProxyValueTrainConfig()
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    train = dataset.split("train")
    state_dim = int(train.get("observation").shape[-1])
    net = ProxyValue(state_dim, obs_mode=obs_mode, hidden=cfg.hidden, latent_dim=cfg.latent_dim,
                     instruction_dim=cfg.instruction_dim, image_size=image_size, output=cfg.value_output)
    if cfg.normalize_obs:
        net.encoder.set_normalization(*_state_stats(dataset))
    in_keys = value_in_keys(obs_mode, instruction=cfg.instruction_dim > 0)
    embedding = InstructionEmbedding(cfg.instruction_dim) if cfg.instruction_dim else None
    target = None
    if cfg.target_tau is not None:
        target = copy.deepcopy(net).requires_grad_(False)
    loss_fn = ProxyValueLoss(net, cfg.loss, in_keys=in_keys, target_net=target)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.steps_per_epoch or max(1, math.ceil(train.shape[0] / cfg.batch_size))
    batch_kw = dict(n_candidates=cfg.n_candidates, success_fraction=cfg.success_fraction, in_keys=in_keys,
                    embedding=embedding)
    has_val = len(dataset.episode_ids("val")) > 0
    val_gen = torch.Generator().manual_seed(cfg.seed + 1)
    val_batch = make_value_batch(dataset, cfg.val_size, "val" if has_val else "train", generator=val_gen, **batch_kw)
    history: list[dict] = []
    best, best_state, bad = math.inf, None, 0
    t0 = time.perf_counter()
    for epoch in range(cfg.max_epochs):
        warmup = epoch < cfg.warmup_epochs
        net.train()
        sums: dict[str, float] = {}
        for _ in range(steps):
            batch = make_value_batch(dataset, cfg.batch_size, "train", generator=gen, **batch_kw)
            out = loss_fn(batch, warmup=warmup)
            opt.zero_grad(set_to_none=True)
            out["loss"].backward()
            if cfg.grad_clip is not None:
                nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
            opt.step()
            if target is not None:
                with torch.no_grad():
                    for p, tp in zip(net.parameters(), target.parameters()):
                        tp.lerp_(p, cfg.target_tau)
            for k in ("loss", "term_td", "term_label", "term_mono", "term_cql"):
                sums[k] = sums.get(k, 0.0) + float(out[k].detach())
        net.eval()
        with torch.no_grad():
            vout = loss_fn(val_batch, warmup=False)
        rec: dict[str, Any] = {"epoch": epoch, "warmup": warmup, **{f"train_{k}": s / steps for k, s in sums.items()},
                               "val_loss": float(vout["loss"]),
                               **{f"val_{k}": float(vout[k]) for k in ("term_td", "term_label", "term_mono", "term_cql")},
                               "seconds": time.perf_counter() - t0}
        history.append(rec)
        logger.info("epoch %d%s train %.4f val %.4f", epoch, " (warm-up)" if warmup else "", rec["train_loss"],
                    rec["val_loss"])
        if not warmup:
            if rec["val_loss"] < best - 1e-6:
                best, bad = rec["val_loss"], 0
                best_state = copy.deepcopy(net.state_dict())
            else:
                bad += 1
                if bad >= cfg.patience:
                    logger.info("early stop at epoch %d (best val %.4f)", epoch, best)
                    break
        if cfg.time_limit_s is not None and rec["seconds"] > cfg.time_limit_s:
            logger.info("time limit reached at epoch %d", epoch)
            break
    if best_state is not None:
        net.load_state_dict(best_state)
    return net.eval(), history


def spearman(x: np.ndarray | Sequence[float], y: np.ndarray | Sequence[float]) -> float:
    """Spearman rank correlation (average ranks for ties; ``nan`` if either side is constant).

    Examples:
        >>> spearman([1, 2, 3, 4], [10, 20, 25, 100]), spearman([1, 2, 3], [3, 2, 1])
        (1.0, -1.0)
    """
    from scipy.stats import rankdata

    x, y = np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"shapes differ: {x.shape} vs {y.shape}")
    rx, ry = rankdata(x) - (x.size + 1) / 2, rankdata(y) - (y.size + 1) / 2
    den = math.sqrt(float((rx ** 2).sum() * (ry ** 2).sum()))
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


@torch.no_grad()
def episode_values(net: ProxyValue, dataset: RolloutDataset, split: str = "val", *,
                   in_keys: Sequence[NestedKey] | None = None) -> list[dict]:
    """Per episode of a split: ``success``, ``values`` ``V(o_t)``, ``heads`` ``[T, 2]``,
    ``next_values`` ``V(o_{t+1})`` and the true ``progress`` of ``o_{t+1}`` (numpy arrays).

    The value runs as its TensorDict module (:func:`~uniintervene_trl.modules.value.make_proxy_value_module`).

    Args:
        net: the proxy value.
        dataset: the rollouts.
        split: which split's episodes.
        in_keys: the value's observation keys (default: those of ``net.hparams``).

    Examples:
        >>> from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
        >>> ds = RolloutDataset.from_episodes(*_toy_episodes([5, 6], [True, False]), SplitConfig(fractions=(0, 1, 0)))
        >>> eps = episode_values(ProxyValue(3, hidden=(8,), latent_dim=4), ds)
        >>> len(eps), eps[0]["values"].shape, eps[0]["heads"].shape
        (2, (5,), (5, 2))
    """
    hp = net.hparams
    instr = hp["instruction_dim"] > 0
    embedding = InstructionEmbedding(hp["instruction_dim"]) if instr else None
    module = make_proxy_value_module(net, in_keys or None)
    keys = list(module.in_keys)
    net.eval()
    out = []
    for i in dataset.episode_ids(split):  # type: ignore[arg-type]
        ep = dataset._episodes[i].to_tensordict()
        if embedding is not None:
            add_instruction_embedding(ep, dataset, embedding)
        cur = module(ep.select(*keys))
        nxt = TensorDict({}, ep.batch_size)
        for k in keys:  # o_{t+1}; what "next" lacks (the instruction) is the step's own
            nk = ("next", *_as_tuple(k))
            nxt.set(k, ep.get(nk) if nk in ep.keys(include_nested=True) else ep.get(k))
        out.append({"episode_id": i, "success": bool(dataset.metas[i]["success"]),
                    "values": cur.get("value").squeeze(-1).numpy(),
                    "heads": cur.get("value_heads").numpy(),
                    "next_values": module(nxt).get("value").squeeze(-1).numpy(),
                    "progress": ep.get(("next", "progress")).reshape(-1).float().numpy()})
    return out


def value_quality(episodes: Sequence[dict]) -> dict[str, float]:
    """Quality report of Appendix "Value Function Quality" from :func:`episode_values`.

    ``mean_value_success`` / ``mean_value_failure`` (mean ``V(o_t)`` over the steps of
    successful / failed episodes, each episode weighted by its length), ``separation`` (their
    difference), ``head_disagreement`` (mean ``|V1 - V2|``), ``spearman_progress`` (rank
    correlation of ``V(o_{t+1})`` with the true progress of ``o_{t+1}``, pooled over all steps),
    ``spearman_progress_success`` (the same on successful episodes only),
    ``spearman_per_episode`` (mean within-episode correlation), ``final_value_success`` /
    ``final_value_failure`` (mean last-step value) and ``final_separation`` (their difference),
    and the oracle reference ``progress_separation``: the same success - failure difference of
    the TRUE progress (mean over steps). A value perfectly aligned with progress has about that
    separation, so when failed episodes stall mid-task (as the perturbed rollouts do) a high
    ``separation`` and a high ``spearman_progress`` pull against each other.

    Examples:
        >>> eps = [{"success": True, "values": np.array([0.0, 0.5, 1.0]), "heads": np.zeros((3, 2)),
        ...         "next_values": np.array([0.5, 1.0, 1.0]), "progress": np.array([0.3, 0.6, 1.0])},
        ...        {"success": False, "values": np.zeros(3), "heads": np.zeros((3, 2)),
        ...         "next_values": np.zeros(3), "progress": np.array([0.1, 0.2, 0.2])}]
        >>> q = value_quality(eps)
        >>> q["separation"], round(q["progress_separation"], 3)
        (0.5, 0.467)
    """
    def cat(key: str, which: bool | None) -> np.ndarray:
        arrs = [e[key] for e in episodes if which is None or e["success"] == which]
        return np.concatenate(arrs) if arrs else np.zeros(0)

    def mean(a: np.ndarray) -> float:
        return float(a.mean()) if a.size else float("nan")

    vs, vf = cat("values", True), cat("values", False)
    heads = np.concatenate([e["heads"] for e in episodes]) if episodes else np.zeros((0, 2))
    per_ep = [spearman(e["next_values"], e["progress"]) for e in episodes if len(e["progress"]) > 2]
    per_ep = [r for r in per_ep if not math.isnan(r)]
    out = {
        "episodes_success": sum(e["success"] for e in episodes),
        "episodes_failure": sum(not e["success"] for e in episodes),
        "mean_value_success": mean(vs), "mean_value_failure": mean(vf), "separation": mean(vs) - mean(vf),
        "head_disagreement": mean(np.abs(heads[:, 0] - heads[:, 1])),
        "spearman_progress": spearman(cat("next_values", None), cat("progress", None)),
        "spearman_progress_success": spearman(cat("next_values", True), cat("progress", True)) if vs.size else float("nan"),
        "spearman_per_episode": float(np.mean(per_ep)) if per_ep else float("nan"),
        "final_value_success": mean(np.array([e["values"][-1] for e in episodes if e["success"]])),
        "final_value_failure": mean(np.array([e["values"][-1] for e in episodes if not e["success"]])),
        "progress_separation": mean(cat("progress", True)) - mean(cat("progress", False)),
    }
    out["final_separation"] = out["final_value_success"] - out["final_value_failure"]
    return out
