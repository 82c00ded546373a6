"""Training and evaluation of the intervention module (Sec. 3.2-3.3) on prepared steps.

:func:`train_intervention` runs AdamW over the steps of
:func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data`, minimizing
:class:`~uniintervene_trl.objectives.intervention.InterventionLoss`, and keeps the weights of
the best validation pass (:class:`InterventionTrainConfig`); :func:`evaluate_intervention`
reports the loss terms next to the offline metrics of
:func:`~uniintervene_trl.metrics.intervention.intervention_metrics`.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import torch
from tensordict import NestedKey, TensorDictBase
from torch import nn

from .._keys import OBSERVATION_KEY
from ..metrics.intervention import SCORE_KEYS, intervention_metrics
from ..metrics.scores import binary_scores
from ..modules.intervention import InterventionNet
from ..objectives.intervention import InterventionLoss, InterventionLossConfig

__all__ = ["InterventionTrainConfig", "evaluate_intervention", "fit_normalization", "train_intervention"]

logger = logging.getLogger(__name__)


def fit_normalization(net: InterventionNet, data: TensorDictBase, key: NestedKey = "observation") -> None:
    """Set ``net``'s state standardization to the mean / std of ``data[key]`` (training split).

    Examples:
        >>> from tensordict import TensorDict
        >>> from uniintervene_trl.modules.intervention import InterventionConfig
        >>> net = InterventionNet(InterventionConfig(state_dim=1, hidden=(4,), latent_dim=2, head_hidden=2))
        >>> fit_normalization(net, TensorDict({"observation": torch.tensor([[1.0], [3.0]])}, [2]))
        >>> net.obs_loc.item()
        2.0
    """
    x = data.get(key).float().reshape(-1, net.config.state_dim)
    net.set_normalization(x.mean(0), x.std(0, unbiased=False))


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
        train: prepared training steps
            (:func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data`).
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
        >>> from uniintervene_trl.data.critic_targets import prepare_intervention_data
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

    Runs the module over ``data`` and reports the loss terms (``losses``) next to
    :func:`~uniintervene_trl.metrics.intervention.intervention_metrics` of its outputs. Both
    candidate online scores are evaluated: ``"risk"`` = ``sigmoid(R_hat)`` and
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
        data: prepared steps (:func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data`;
            episodes in order).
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
        >>> from uniintervene_trl.data.critic_targets import prepare_intervention_data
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
    metrics = intervention_metrics(pred, data, tau=tau, beta=loss_fn.config.beta,
                                   stagnation_window=stagnation_window, stagnation_min_rise=stagnation_min_rise,
                                   grace=grace, keys={r: getattr(tk, r) for r in SCORE_KEYS})
    losses = {k: float(v) for k, v in loss_fn.loss_terms(pred).items()}
    return {"steps": metrics.pop("steps"), "positive_rate": metrics.pop("positive_rate"), "losses": losses, **metrics}
