"""Training objective, trainer and quality metrics of the proxy value function (Eq. vf_proxy).

``L = 1.0 L_TD + 0.3 L_label + 1.0 L_mono + 0.05 L_CQL`` (Appendix "Proxy Value Function",
Eqs. vf_proxy, vf_td, vf_label, vf_mono, vf_cql), with a warm-up during which only the label
regression and the monotonic hinge are active. :class:`ProxyValueLoss` is a plain
``nn.Module`` in the spirit of a TorchRL ``LossModule`` (reads a TensorDict, returns a
TensorDict whose ``loss_*`` entries sum to the objective); it is not a ``LossModule`` subclass
because the optional target copy is a plain module and nothing here needs the functional
parameter machinery.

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
from torch import nn

from ..modules.value import INSTRUCTION_KEY, InstructionEmbedding, ProxyValue, value_in_keys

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


class ProxyValueLoss(nn.Module):
    """The proxy-value objective of Eq. (vf_proxy) on a TensorDict batch of transitions.

    Reads the value's ``in_keys`` at the root and under ``"next"`` (the instruction embedding,
    if missing under ``"next"``, is taken from the root), ``("next", "reward")``,
    ``("next", "terminated")``, ``nttg`` (the NTTG label ``v_t``), ``success`` (episode
    outcome) and, for the CQL term, :data:`CANDIDATES_KEY` (batch ``[B, N]``, the same
    in_keys). Returns a TensorDict with the weighted terms ``loss_td`` (Eq. vf_td, both
    heads), ``loss_label`` (Eq. vf_label), ``loss_mono`` (Eq. vf_mono), ``loss_cql``
    (Eq. vf_cql), their sum ``loss``, the unweighted ``term_*`` (detached, for logging) and
    ``td_target`` / ``value`` means. With ``warmup=True`` the TD and CQL terms are zero.

    Args:
        net: the :class:`ProxyValue`.
        config: weights and constants.
        in_keys: the value's input keys (default :func:`value_in_keys` of the net).
        target_net: optional target copy for the TD bootstrap (``None``: the online net under
            ``no_grad``).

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
    """

    def __init__(self, net: ProxyValue, config: ProxyValueLossConfig | None = None, *,
                 in_keys: Sequence[NestedKey] | None = None, target_net: ProxyValue | None = None):
        super().__init__()
        self.net = net
        self.config = config or ProxyValueLossConfig()
        if in_keys is None:
            hp = net.hparams
            in_keys = value_in_keys(hp["obs_mode"], instruction=hp["instruction_dim"] > 0)
        self.in_keys: list[NestedKey] = list(in_keys)
        self.target_net = target_net

    def _inputs(self, td: TensorDictBase, prefix: tuple = ()) -> list[torch.Tensor]:
        out = []
        for k in self.in_keys:
            key = (*prefix, *((k,) if isinstance(k, str) else k))
            if prefix and key not in td.keys(include_nested=True) and k == INSTRUCTION_KEY:
                key = k
            out.append(td.get(key))
        return out

    def td_target(self, td: TensorDictBase) -> torch.Tensor:
        """``sg[r + gamma (1 - d) V(o_{t+1})]`` of Eq. (vf_td), ``[B, 1]``."""
        net = self.target_net if self.target_net is not None else self.net
        with torch.no_grad():
            v_next = net.value(*self._inputs(td, ("next",)))
            r = td.get(("next", "reward")).to(v_next.dtype).reshape(v_next.shape)
            d = td.get(("next", "terminated")).to(v_next.dtype).reshape(v_next.shape)
            if self.config.failure_reward is not None:
                end = td.get(("next", "done")).reshape(v_next.shape).bool()
                end = end & ~td.get("success").reshape(v_next.shape).bool()
                r = torch.where(end, torch.full_like(r, self.config.failure_reward), r)
                d = torch.where(end, torch.ones_like(d), d)
            return r + self.config.gamma * (1.0 - d) * v_next

    def cql_term(self, td: TensorDictBase, v: torch.Tensor) -> torch.Tensor:
        """Eq. (vf_cql): ``E[logsumexp_{N(o_t)} V] - E[V(o_t)]`` given ``v = V(o_t)`` ``[B, 1]``."""
        cand = td.get(CANDIDATES_KEY)
        inputs = []
        for k in self.in_keys:
            if k == INSTRUCTION_KEY and k not in cand.keys():
                x = td.get(k)
                inputs.append(x.unsqueeze(1).expand(*cand.batch_size, x.shape[-1]))
            else:
                inputs.append(cand.get(k))
        vc = self.net.value(*inputs).squeeze(-1)  # [B, N]
        if self.config.cql_include_self:
            vc = torch.cat([v, vc], -1)
        return torch.logsumexp(vc, -1).mean() - v.mean()

    def forward(self, td: TensorDictBase, *, warmup: bool = False) -> TensorDictBase:
        cfg = self.config
        v1, v2 = self.net(*self._inputs(td))
        v = torch.minimum(v1, v2)
        success = td.get("success").reshape(v.shape).bool()
        label = td.get("nttg").to(v.dtype).reshape(v.shape)
        label_mask = torch.ones_like(success) if cfg.label_on_failures else success
        term_label = _masked_mean(F.smooth_l1_loss(v, label, beta=cfg.beta, reduction="none"), label_mask)
        v_next_online = self.net.value(*self._inputs(td, ("next",)))
        term_mono = _masked_mean(torch.relu(v - v_next_online), success)
        zero = v.new_zeros(())
        if warmup:
            term_td, term_cql, target = zero, zero, v.new_zeros(v.shape)
        else:
            target = self.td_target(td)
            term_td = (F.smooth_l1_loss(v1, target, beta=cfg.beta)
                       + F.smooth_l1_loss(v2, target, beta=cfg.beta))
            term_cql = self.cql_term(td, v) if cfg.cql_weight and CANDIDATES_KEY in td.keys() else zero
        losses = {"loss_td": cfg.td_weight * term_td, "loss_label": cfg.label_weight * term_label,
                  "loss_mono": cfg.mono_weight * term_mono, "loss_cql": cfg.cql_weight * term_cql}
        out = TensorDict({**losses, "loss": sum(losses.values()),
                          "term_td": term_td.detach(), "term_label": term_label.detach(),
                          "term_mono": term_mono.detach(), "term_cql": term_cql.detach(),
                          "td_target": target.mean().detach(), "value": v.mean().detach()}, [])
        return out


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
    """
    hp = net.hparams
    instr = hp["instruction_dim"] > 0
    in_keys = list(in_keys or value_in_keys(hp["obs_mode"], instruction=instr))
    embedding = InstructionEmbedding(hp["instruction_dim"]) if instr else None
    net.eval()
    out = []
    for i in dataset.episode_ids(split):  # type: ignore[arg-type]
        ep = dataset._episodes[i].to_tensordict()
        if embedding is not None:
            add_instruction_embedding(ep, dataset, embedding)
        obs = [ep.get(k) for k in in_keys]
        nxt = [ep.get(("next", k)) if ("next", k) in ep.keys(include_nested=True) else ep.get(k) for k in in_keys]
        v1, v2 = net(*obs)
        out.append({"episode_id": i, "success": bool(dataset.metas[i]["success"]),
                    "values": torch.minimum(v1, v2).squeeze(-1).numpy(),
                    "heads": torch.cat([v1, v2], -1).numpy(),
                    "next_values": net.value(*nxt).squeeze(-1).numpy(),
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
