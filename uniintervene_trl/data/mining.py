"""Trigger-label mining: the decline, plateau and abrupt-drop rules on a value curve, their statistics, and the per-episode targets.

* :func:`mine_trigger_labels`: the three mining rules of Appendix "Temporal Value-Risk
  Trigger" (decline, plateau, abrupt drop), thresholds in :class:`MiningConfig`, rule bits in
  :class:`MiningRule`; :func:`label_statistics` summarizes the mined labels.
* :func:`add_trigger_targets`: writes the TVR target, the value history and the mined labels
  of one episode into its TensorDict.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from tensordict import NestedKey, TensorDictBase

from ._arrays import as_1d_numpy, like
from .targets import DEFAULT_MIN_RANGE, running_minmax, temporal_value_risk, value_history

__all__ = ["MiningConfig", "MiningRule", "add_trigger_targets", "label_statistics", "mine_trigger_labels"]


class MiningRule(enum.IntFlag):
    """Bits of the rule ids returned by :func:`mine_trigger_labels` (0: no rule fired)."""

    DECLINE = 1
    PLATEAU = 2
    DROP = 4


@dataclass(frozen=True)
class MiningConfig:
    """Thresholds of the trigger-label mining rules (Appendix "Temporal Value-Risk Trigger").

    All values are in units of the per-episode min-max normalized value (``[0, 1]``) and
    of env steps. The decline and plateau rules look at the causal window
    ``V_{t-W..t}`` (``W = window`` one-step changes) and never label ``t < window``; the
    abrupt-drop rule looks ``recover_horizon`` steps ahead (offline labels).

    Defaults were chosen so that a steady rise never fires while it is faster than
    ``min(plateau_flat, plateau_amplitude / window) = 0.00375`` per step (below the
    expected rate ``eps = 0.005`` of Eq. 5; a linear rise over up to 267 steps, the task
    horizons are <= 200), a stall longer than about ``plateau_frac * window`` steps below
    ``plateau_max_value`` fires even under i.i.d. value noise of std ~0.005 (hence
    ``plateau_flat`` well above the noise-free need), a decline of more than
    ``decline_slope`` per step fires, and a dip that regains ``recover_frac`` of its depth
    within ``recover_horizon`` steps does not.

    Args:
        window: sliding window length ``W`` (number of one-step changes).
        decline_slope: the decline rule fires when the least-squares slope of the window
            (per step) is below ``-decline_slope`` ...
        decline_frac: ... and at least this fraction of the window's one-step changes is
            downward, ``dV < -decline_step``.
        decline_step: the smallest one-step decrease that counts as downward (so that
            simulator jitter on a flat value is not a decline).
        plateau_flat: a one-step change with ``|dV| < plateau_flat`` counts as flat.
        plateau_frac: the plateau rule fires when at least this fraction of the window's
            changes is flat ...
        plateau_amplitude: ... and the window amplitude ``max - min`` is below this ...
        plateau_max_value: ... and ``V_t`` is below this (a plateau near completion is the
            end of a successful episode, not stagnation).
        drop_threshold: the abrupt-drop rule considers step ``t`` a drop when ``V_t`` lies
            more than this below the maximum of the ``drop_span`` preceding values.
        drop_span: number of preceding steps a drop may take.
        recover_horizon: steps after the drop within which the value must recover.
        recover_frac: the drop counts as recovered when the value regains at least this
            fraction of its depth within ``recover_horizon`` steps (an episode end before
            that is no recovery). An unrecovered drop marks its trough (the minimum of
            ``V`` from the pre-drop peak to ``recover_horizon`` steps after the drop).
        normalize: mine on the per-episode min-max normalized value (the paper's setting).
        scope: the min-max range of that normalization: ``"episode"`` (the whole episode,
            the paper's offline labels) or ``"running"`` (the running min / max of
            ``V_0..V_t``: the causal normalization the online trigger can compute, so the
            decline and plateau labels become a function of what the module sees). A stall
            at a new running maximum normalizes to 1, so with ``"running"`` the
            ``plateau_max_value`` bound applies to the raw value (a ``[0, 1]`` progress
            value, e.g. the sigmoid proxy value).
        min_range: the guard of :func:`minmax_normalize`.

    Examples:
        >>> MiningConfig().window
        8
    """

    window: int = 8
    decline_slope: float = 0.01
    decline_frac: float = 0.6
    decline_step: float = 1e-3
    plateau_flat: float = 0.015
    plateau_frac: float = 0.75
    plateau_amplitude: float = 0.03
    plateau_max_value: float = 0.9
    drop_threshold: float = 0.2
    drop_span: int = 2
    recover_horizon: int = 10
    recover_frac: float = 0.8
    normalize: bool = True
    scope: Literal["episode", "running"] = "episode"
    min_range: float = DEFAULT_MIN_RANGE

    def __post_init__(self):
        if self.window < 2:
            raise ValueError(f"MiningConfig.window must be >= 2, got {self.window}")
        if self.drop_span < 1 or self.recover_horizon < 1:
            raise ValueError("MiningConfig.drop_span and recover_horizon must be >= 1")
        for name in ("decline_frac", "plateau_frac", "recover_frac"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MiningConfig.{name} must be in [0, 1], got {getattr(self, name)}")
        if self.scope not in ("episode", "running"):
            raise ValueError(f"MiningConfig.scope must be 'episode' or 'running', got {self.scope!r}")


def _mine(v: np.ndarray, cfg: MiningConfig, lo: np.ndarray, span: np.ndarray, level: np.ndarray) -> np.ndarray:
    """Rule bits of the raw curve ``v``; the window ending at ``t`` is normalized by ``(lo_t, span_t)``.

    ``level`` is what ``plateau_max_value`` bounds at each step.
    """
    T, W = v.shape[0], cfg.window
    rules = np.zeros(T, dtype=np.int64)
    dv = np.diff(v, prepend=v[:1])
    if T > W:
        lo_t, span_t = lo[W:, None], span[W:, None]
        win = (np.lib.stride_tricks.sliding_window_view(v, W + 1) - lo_t) / span_t  # row j: t = j + W
        dwin = np.lib.stride_tricks.sliding_window_view(dv[1:], W) / span_t  # dV_{t-W+1..t}
        x = np.arange(W + 1, dtype=float) - W / 2
        slope = (win * x).sum(-1) / (x**2).sum()
        decline = (slope < -cfg.decline_slope) & ((dwin < -cfg.decline_step).mean(-1) >= cfg.decline_frac)
        plateau = (
            ((np.abs(dwin) < cfg.plateau_flat).mean(-1) >= cfg.plateau_frac)
            & (win.max(-1) - win.min(-1) < cfg.plateau_amplitude)
            & (level[W:] < cfg.plateau_max_value)
        )
        rules[W:] |= np.where(decline, int(MiningRule.DECLINE), 0)
        rules[W:] |= np.where(plateau, int(MiningRule.PLATEAU), 0)
    H = cfg.recover_horizon
    for t in range(1, T):
        start = max(0, t - cfg.drop_span)
        peak = start + int(np.argmax(v[start:t]))  # the pre-drop level
        depth = v[peak] - v[t]
        if depth <= cfg.drop_threshold * span[t]:
            continue
        future = v[t + 1:t + 1 + H]
        if future.size and future.max() >= v[t] + cfg.recover_frac * depth:
            continue
        # the trough of the whole drop (searched from the peak on, so the consecutive drop
        # steps of one event mark the same trough)
        trough = peak + 1 + int(np.argmin(v[peak + 1:t + 1 + H]))
        rules[trough] |= int(MiningRule.DROP)
    return rules


def mine_trigger_labels(values, config: MiningConfig | None = None):
    """Mine the intervention points of one episode from its value curve.

    A step is an intervention point when any of the decline, plateau or abrupt-drop
    rules fires (Appendix "Temporal Value-Risk Trigger"; thresholds and windows in
    :class:`MiningConfig`).

    Args:
        values: the episode's value curve, ``[T]`` or ``[T, 1]`` (numpy or torch).
        config: the rule thresholds (default :class:`MiningConfig`).

    Returns:
        ``(labels, rule_ids)``: ``[T]`` bool labels and ``[T]`` int64 bit masks of the rules
        that fired (:class:`MiningRule`), of the kind of ``values``.

    Examples:
        >>> rising = np.linspace(0, 1, 40)
        >>> stalled = np.concatenate([np.linspace(0, 0.4, 20), np.full(20, 0.4), np.linspace(0.4, 1, 20)])
        >>> bool(mine_trigger_labels(rising)[0].any()), mine_trigger_labels(stalled)[0].nonzero()[0].tolist()
        (False, [26, 27, 28, 29, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40])
        >>> MiningRule(mine_trigger_labels(stalled)[1][30])
        <MiningRule.PLATEAU: 2>
    """
    cfg = config or MiningConfig()
    v = as_1d_numpy(values, "values").astype(np.float64)
    if v.size == 0:
        rules = np.zeros(0, dtype=np.int64)
    else:
        if not cfg.normalize:
            lo, span = np.zeros_like(v), np.ones_like(v)
        elif cfg.scope == "running":
            lo, span = running_minmax(v, cfg.min_range)
        else:
            lo = np.full_like(v, v.min())
            span = np.full_like(v, max(v.max() - v.min(), cfg.min_range))
        # a stall at a new running maximum normalizes to 1: there the bound applies to the raw value
        level = v if cfg.normalize and cfg.scope == "running" else (v - lo) / span
        rules = _mine(v, cfg, lo, span, level)
    return like(rules != 0, values), like(rules, values)


def label_statistics(episodes: Sequence, tasks: Sequence[str] | None = None) -> dict:
    """Summary of mined labels: positive rate overall and per rule.

    Args:
        episodes: per-episode rule ids (``[T]`` int bit masks of :class:`MiningRule`), or
            the ``(labels, rule_ids)`` pairs returned by :func:`mine_trigger_labels`.
        tasks: the task of each episode; with it the summary is per task plus ``"all"``.

    Returns:
        ``{"episodes", "steps", "positive_rate", "episode_positive_rate", "decline_rate",
        "plateau_rate", "drop_rate"}`` (rates per step, a step may count under several
        rules; ``episode_positive_rate``: fraction of episodes with a positive), or
        ``{task: summary, ..., "all": summary}`` when ``tasks`` is given.

    Examples:
        >>> stats = label_statistics([np.array([0, 2, 2, 0]), np.array([0, 0, 5, 0])])
        >>> stats["positive_rate"], stats["plateau_rate"], stats["drop_rate"], stats["episode_positive_rate"]
        (0.375, 0.25, 0.125, 1.0)
    """
    ids = [
        as_1d_numpy(e[1] if isinstance(e, tuple) else e, "rule_ids").astype(np.int64)
        for e in episodes
    ]
    if tasks is not None:
        if len(tasks) != len(ids):
            raise ValueError(f"got {len(tasks)} tasks for {len(ids)} episodes")
        out = {
            task: label_statistics([r for r, k in zip(ids, tasks) if k == task])
            for task in dict.fromkeys(tasks)
        }
        out["all"] = label_statistics(ids)
        return out
    steps = int(sum(r.size for r in ids))
    flat = np.concatenate(ids) if ids else np.zeros(0, dtype=np.int64)

    def rate(mask: np.ndarray) -> float:
        return float(mask.sum() / steps) if steps else 0.0

    stats = {
        "episodes": len(ids),
        "steps": steps,
        "positive_rate": rate(flat != 0),
        "episode_positive_rate": float(np.mean([r.any() for r in ids])) if ids else 0.0,
    }
    for rule in MiningRule:
        stats[f"{rule.name.lower()}_rate"] = rate((flat & int(rule)) != 0)
    return stats


def add_trigger_targets(
    episode: TensorDictBase,
    value_key: NestedKey = "value",
    *,
    K: int = 8,
    eps: float = 0.005,
    gamma_r: float = 0.9,
    mining: MiningConfig | None = None,
    out_keys: Mapping[str, NestedKey] | None = None,
) -> TensorDictBase:
    """Write the TVR target, value history and mined labels of one episode into it (in place).

    Args:
        episode: an episode TensorDict (batch size ``[T]``) holding ``value_key``
            (``[T]`` or ``[T, 1]``), e.g. the proxy value ``V(o_t, l)`` of every step.
        value_key: the value entry.
        K: TVR window and history length (Eq. 5, Eq. 6).
        eps: expected progress rate of Eq. (5).
        gamma_r: trend discount of Eq. (5).
        mining: the mining thresholds (default :class:`MiningConfig`); its ``normalize`` and
            ``min_range`` also apply to ``R_t``.
        out_keys: overrides of the written keys ``{"risk": "tvr_risk", "history":
            "value_history", "label": "trigger_label", "rule": "trigger_rule"}``; risk and
            label are ``[T, 1]`` (float, float 0/1), history ``[T, K + 1]`` (raw values),
            rule ``[T, 1]`` int64.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"value": torch.linspace(0, 1, 12)[:, None]}, [12])
        >>> td = add_trigger_targets(td)
        >>> td["tvr_risk"].shape, td["value_history"].shape, bool(td["trigger_label"].any())
        (torch.Size([12, 1]), torch.Size([12, 9]), False)
    """
    cfg = mining or MiningConfig()
    keys = {"risk": "tvr_risk", "history": "value_history", "label": "trigger_label",
            "rule": "trigger_rule", **(out_keys or {})}
    v = episode.get(value_key)
    if v.ndim == 2 and v.shape[-1] == 1:
        v = v[:, 0]
    if v.ndim != 1:
        raise ValueError(f"{value_key!r} must be [T] or [T, 1], got {tuple(v.shape)}")
    v = v.detach().float()
    risk = temporal_value_risk(v, K, eps, gamma_r, normalize=cfg.normalize, min_range=cfg.min_range)
    labels, rules = mine_trigger_labels(v, cfg)
    episode.set(keys["risk"], risk[:, None])
    episode.set(keys["history"], value_history(v, K))
    episode.set(keys["label"], labels[:, None].float())
    episode.set(keys["rule"], rules[:, None])
    return episode
