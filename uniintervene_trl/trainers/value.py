"""Training of the proxy value function (Appendix "Proxy Value Function", Table "Proxy value function configuration").

:func:`train_proxy_value` minimizes :class:`~uniintervene_trl.objectives.proxy_value.ProxyValueLoss`
over balanced success / failure batches with CQL candidates
(:func:`~uniintervene_trl.data.value_batches.make_value_batch`), AdamW, a warm-up of label +
hinge only, then the full Eq. (vf_proxy); :class:`ProxyValueTrainConfig` is its recipe.

Documented choices where the paper is silent (the loss's are in
:mod:`~uniintervene_trl.objectives.proxy_value`):

* **TD bootstrap**: from the online network under ``no_grad`` by default; an optional Polyak
  target copy (:attr:`ProxyValueTrainConfig.target_tau`), a plain module updated here.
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

import torch
from torch import nn

from ..data.value_batches import make_value_batch
from ..modules.value import InstructionEmbedding, ProxyValue, value_in_keys
from ..objectives.proxy_value import ProxyValueLoss, ProxyValueLossConfig

if TYPE_CHECKING:
    from ..data.rollouts import RolloutDataset

__all__ = ["ProxyValueTrainConfig", "train_proxy_value"]

logger = logging.getLogger(__name__)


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


def _state_stats(dataset: RolloutDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of the train split's state vectors (the value's input standardization)."""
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
