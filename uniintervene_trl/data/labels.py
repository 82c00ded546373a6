"""Offline targets of the intervention module: NTTG progress, temporal value-risk, trigger labels.

* :func:`nttg_labels`: the normalized time-to-go progress label ``v_t = t / (T - 1)`` of a
  successful episode, ``0`` on a failure (Appendix "Progress Labeling").
* :func:`minmax_normalize`, :func:`temporal_value_risk`, :func:`value_history`: the
  temporal value-risk ``R_t`` of Eq. (5) on the per-episode min-max normalized value, and
  the value window ``V_{t-K..t}`` read by the value-history encoder (Eq. 6).
* :func:`mine_trigger_labels`: the three mining rules of Appendix "Temporal Value-Risk
  Trigger" (decline, plateau, abrupt drop), thresholds in :class:`MiningConfig`;
  :func:`label_statistics` summarizes the mined labels.
* :func:`stagnation_ground_truth` and :func:`label_agreement`: what only simulation gives,
  the true stagnation steps (privileged progress stalls, or the operator takes over), and
  the precision/recall of the mined labels against them.

Conventions. Time is the last dimension of every value array (an episode log stores
``[T, 1]`` columns: pass ``values[..., 0]``). Functions accept ``numpy`` arrays or torch
tensors and return the same kind. Steps before the episode start are padded with ``V_0``
(so ``Delta V = 0`` there). The value history is computed on the values as given: at
deployment the per-episode normalization (which needs the whole episode) is unavailable, so
feed the encoder the raw value and regress the normalized-value ``R_t``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple, TypeVar

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase

from .replay import HUMAN

__all__ = [
    "LabelAgreement",
    "MiningConfig",
    "MiningRule",
    "add_trigger_targets",
    "label_agreement",
    "label_statistics",
    "mine_trigger_labels",
    "minmax_normalize",
    "nttg_labels",
    "running_minmax",
    "stagnation_ground_truth",
    "temporal_value_risk",
    "value_history",
]

Array = TypeVar("Array", np.ndarray, torch.Tensor)

#: default ``min_range`` of :func:`minmax_normalize` (see there)
DEFAULT_MIN_RANGE = 0.1


def _check_time_last(values, name: str = "values") -> None:
    if values.ndim == 0:
        raise ValueError(f"{name} must have a time dimension, got a scalar")
    if values.ndim >= 2 and values.shape[-1] == 1:
        raise ValueError(
            f"{name} has shape {tuple(values.shape)}: time is the LAST dimension; "
            "pass values[..., 0] for an episode-log column [T, 1]"
        )


def _as_1d_numpy(values, name: str) -> np.ndarray:
    arr = values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
    if arr.ndim == 2 and arr.shape[-1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one episode, shape [T] or [T, 1]; got {arr.shape}")
    return arr


def _like(result: np.ndarray, template) -> np.ndarray | torch.Tensor:
    """``result`` as the array kind of ``template`` (torch tensors keep their device)."""
    if isinstance(template, torch.Tensor):
        return torch.as_tensor(result, device=template.device)
    return result


def nttg_labels(length: int, success: bool, *, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The NTTG progress labels of one episode (Appendix "Progress Labeling").

    ``v_t = t / (T - 1)`` on a successful episode (0 at the start, 1 at completion), ``0``
    throughout a failed one. A successful single-step episode gets ``[1.0]``.

    Args:
        length: the episode length ``T`` (number of transitions).
        success: whether the episode succeeded.
        dtype: dtype of the labels.

    Returns:
        a ``[T]`` tensor.

    Examples:
        >>> nttg_labels(5, True)
        tensor([0.0000, 0.2500, 0.5000, 0.7500, 1.0000])
        >>> nttg_labels(3, False)
        tensor([0., 0., 0.])
    """
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    if not success:
        return torch.zeros(length, dtype=dtype)
    if length == 1:
        return torch.ones(1, dtype=dtype)
    return torch.arange(length, dtype=dtype) / (length - 1)


def minmax_normalize(values: Array, min_range: float = DEFAULT_MIN_RANGE) -> Array:
    """Per-episode min-max normalization along the last (time) dimension.

    ``(V - min V) / max(max V - min V, min_range)``. The guard ``min_range`` keeps a nearly
    flat episode (a failure whose value never moved) near 0 instead of blowing its noise
    up to ``[0, 1]``; an exactly flat episode maps to zeros. Episodes whose value range
    exceeds ``min_range`` get the plain min-max normalization of the paper.

    Args:
        values: ``[..., T]`` values (numpy or torch), one episode per row.
        min_range: the smallest range divided by (must be > 0).

    Examples:
        >>> minmax_normalize(np.array([0.2, 0.4, 0.6]))
        array([0. , 0.5, 1. ])
        >>> minmax_normalize(torch.tensor([0.3, 0.32, 0.31]))
        tensor([0.0000, 0.2000, 0.1000])
    """
    if min_range <= 0:
        raise ValueError(f"min_range must be > 0, got {min_range}")
    _check_time_last(values)
    if isinstance(values, torch.Tensor):
        vmin = values.amin(-1, keepdim=True)
        span = (values.amax(-1, keepdim=True) - vmin).clamp_min(min_range)
        return (values - vmin) / span
    values = np.asarray(values)
    vmin = values.min(-1, keepdims=True)
    span = np.maximum(values.max(-1, keepdims=True) - vmin, min_range)
    return (values - vmin) / span


def running_minmax(values: Array, min_range: float = DEFAULT_MIN_RANGE) -> tuple[Array, Array]:
    """The causal normalization range of one episode: ``(min_{s<=t} V_s, max(max_{s<=t} V_s - min, min_range))``.

    ``(V - lo_t) / span_t`` is the online stand-in of :func:`minmax_normalize` (which needs the
    whole episode): the mining rules with ``MiningConfig(scope="running")`` and the value
    history fed to the intervention module both use it.

    Args:
        values: ``[T]`` values of one episode (numpy or torch).
        min_range: the smallest span (must be > 0).

    Examples:
        >>> lo, span = running_minmax(np.array([0.2, 0.4, 0.3]))
        >>> lo.tolist(), span.round(2).tolist()
        ([0.2, 0.2, 0.2], [0.1, 0.2, 0.2])
    """
    if min_range <= 0:
        raise ValueError(f"min_range must be > 0, got {min_range}")
    if isinstance(values, torch.Tensor):
        lo = torch.cummin(values, 0).values
        return lo, (torch.cummax(values, 0).values - lo).clamp_min(min_range)
    lo = np.minimum.accumulate(values)
    return lo, np.maximum(np.maximum.accumulate(values) - lo, min_range)


def temporal_value_risk(
    values: Array,
    K: int = 8,
    eps: float = 0.005,
    gamma_r: float = 0.9,
    *,
    normalize: bool = True,
    min_range: float = DEFAULT_MIN_RANGE,
) -> Array:
    """The temporal value-risk ``R_t`` of Eq. (5).

    ``R_t = (1 - V_t) * sum_{i=0}^{K-1} gamma_r^i (eps - dV_{t-i})`` with
    ``dV_i = V_i - V_{i-1}``, on the per-episode min-max normalized value (Appendix
    "Temporal Value-Risk Trigger"). Before the episode start the value is padded with
    ``V_0``, so ``dV_i = 0`` for ``i <= 0`` and those terms contribute the bare shortfall
    ``eps``: ``R_0 = (1 - V_0) eps (1 - gamma_r^K) / (1 - gamma_r)``.

    Scale: a steady rise of ``dV`` per step gives ``R_t ~ (1 - V_t)(eps - dV) * 5.70``
    (``sum gamma_r^i`` at K=8); a full stall ``0.0285 (1 - V_t)``. ``R_t > 0`` exactly when
    the discounted mean increment is below ``eps``, so ``sigmoid(R_t) >= 0.5``
    (``tau_int = 0.5``) is the sign of ``R_t``.

    Args:
        values: ``[..., T]`` values (numpy or torch), one episode per row.
        K: window length (number of one-step changes summed).
        eps: expected progress rate per step.
        gamma_r: trend discount of older changes.
        normalize: apply :func:`minmax_normalize` first (the paper's setting); ``False``
            uses the values as given.
        min_range: the guard of :func:`minmax_normalize`.

    Returns:
        ``R_t``, same shape and kind as ``values``.

    Examples:
        >>> v = np.array([0.0, 0.5, 0.5, 0.5, 0.8])
        >>> temporal_value_risk(v, K=2, eps=0.1, gamma_r=0.5, normalize=False).round(3)
        array([ 0.15 , -0.175, -0.05 ,  0.075, -0.03 ])
        >>> temporal_value_risk(torch.tensor([[0.0, 0.5, 0.5, 0.5, 0.8]]), K=2, eps=0.1, gamma_r=0.5).shape
        torch.Size([1, 5])
    """
    if K < 1:
        raise ValueError(f"K must be >= 1, got {K}")
    _check_time_last(values)
    v = minmax_normalize(values, min_range) if normalize else values
    if isinstance(v, torch.Tensor):
        dv = torch.diff(v, dim=-1, prepend=v[..., :1])
        short = torch.nn.functional.pad(eps - dv, (K - 1, 0), value=eps)
        win = short.unfold(-1, K, 1)  # [..., T, K]; the last entry is i = 0
        w = gamma_r ** torch.arange(K - 1, -1, -1, dtype=v.dtype, device=v.device)
        return (1 - v) * (win * w).sum(-1)
    v = np.asarray(v)
    dv = np.diff(v, axis=-1, prepend=v[..., :1])
    pad = [(0, 0)] * (v.ndim - 1) + [(K - 1, 0)]
    short = np.pad(eps - dv, pad, constant_values=eps)
    win = np.lib.stride_tricks.sliding_window_view(short, K, axis=-1)
    w = gamma_r ** np.arange(K - 1, -1, -1, dtype=v.dtype if v.dtype.kind == "f" else float)
    return (1 - v) * (win * w).sum(-1)


def value_history(values: Array, K: int = 8) -> Array:
    """The value windows ``[V_{t-K}, ..., V_t]`` of every step (input of the history encoder).

    Left-padded with ``V_0`` (the same convention as :func:`temporal_value_risk`).

    Args:
        values: ``[..., T]`` values (numpy or torch).
        K: history length; each window has ``K + 1`` values, the last is ``V_t``.

    Returns:
        ``[..., T, K + 1]`` windows, same kind as ``values``.

    Examples:
        >>> value_history(torch.tensor([1.0, 2.0, 3.0]), K=2)
        tensor([[1., 1., 1.],
                [1., 1., 2.],
                [1., 2., 3.]])
    """
    if K < 0:
        raise ValueError(f"K must be >= 0, got {K}")
    _check_time_last(values)
    if isinstance(values, torch.Tensor):
        first = values[..., :1].expand(*values.shape[:-1], K)
        return torch.cat([first, values], -1).unfold(-1, K + 1, 1)
    values = np.asarray(values)
    first = np.repeat(values[..., :1], K, axis=-1)
    padded = np.concatenate([first, values], -1)
    return np.lib.stride_tricks.sliding_window_view(padded, K + 1, axis=-1).copy()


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
    v = _as_1d_numpy(values, "values").astype(np.float64)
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
    return _like(rules != 0, values), _like(rules, values)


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
        _as_1d_numpy(e[1] if isinstance(e, tuple) else e, "rule_ids").astype(np.int64)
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


def stagnation_ground_truth(
    progress,
    intervener=None,
    window: int = 8,
    min_rise: float = 0.02,
    *,
    done=None,
    human: int = HUMAN,
):
    """True stagnation steps of one episode, from the privileged task progress.

    Step ``t`` is stagnating when progress rose less than ``min_rise`` over the last
    ``window`` steps (``p_t - p_{t-window} < min_rise``; not decidable, so ``False``, for
    ``t < window``) and the episode is not done at ``t``; every human takeover step
    (``intervener == human``) counts as well.

    Args:
        progress: ``[T]`` or ``[T, 1]`` privileged progress (episode log:
            ``("next", "progress")``).
        intervener: ``[T]`` or ``[T, 1]`` intervener ids (``None``: no takeovers).
        window: steps over which progress must rise.
        min_rise: the rise that counts as progress.
        done: ``[T]`` or ``[T, 1]`` done flags (``None``: never done).
        human: the intervener id of the human operator.

    Returns:
        ``[T]`` bool, of the kind of ``progress``.

    Examples:
        >>> p = np.concatenate([np.linspace(0, 0.5, 10), np.full(10, 0.5)])
        >>> stagnation_ground_truth(p, window=4).nonzero()[0].tolist()
        [13, 14, 15, 16, 17, 18, 19]
        >>> stagnation_ground_truth(p, np.eye(20, dtype=int)[2] * 2, window=4).nonzero()[0].tolist()
        [2, 13, 14, 15, 16, 17, 18, 19]
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    p = _as_1d_numpy(progress, "progress").astype(np.float64)
    truth = np.zeros(p.shape[0], dtype=bool)
    truth[window:] = p[window:] - p[:-window] < min_rise
    if done is not None:
        truth &= ~_as_1d_numpy(done, "done").astype(bool)
    if intervener is not None:
        truth |= _as_1d_numpy(intervener, "intervener") == human
    return _like(truth, progress)


class LabelAgreement(NamedTuple):
    """Precision, recall and F1 of mined labels against the true stagnation steps."""

    precision: float
    recall: float
    f1: float


def _dilate(x: np.ndarray, k: int) -> np.ndarray:
    if k <= 0:
        return x
    padded = np.pad(x, k)
    return np.lib.stride_tricks.sliding_window_view(padded, 2 * k + 1).any(-1)


def label_agreement(mined, truth, *, tolerance: int = 0) -> LabelAgreement:
    """Precision, recall and F1 of mined trigger labels against ground-truth stagnation.

    With ``tolerance = k`` a mined positive is correct when a true positive lies within
    ``k`` steps of it, and a true positive is recalled when a mined positive lies within
    ``k`` steps (``k = 0``: step-wise agreement). Counts are summed over episodes; an
    empty denominator gives 0.

    Args:
        mined: ``[T]`` bool labels of one episode, or a sequence of them.
        truth: the ground truth, same structure (:func:`stagnation_ground_truth`).
        tolerance: timing tolerance in steps (applied within each episode).

    Examples:
        >>> label_agreement(np.array([0, 1, 1, 1, 0]), np.array([0, 0, 1, 1, 1]))
        LabelAgreement(precision=0.6666666666666666, recall=0.6666666666666666, f1=0.6666666666666666)
        >>> label_agreement([np.array([0, 1, 0])], [np.array([0, 0, 1])], tolerance=1).f1
        1.0
    """
    if isinstance(mined, (list, tuple)) != isinstance(truth, (list, tuple)):
        raise TypeError("mined and truth must both be one episode or both sequences of episodes")
    if not isinstance(mined, (list, tuple)):
        mined, truth = [mined], [truth]
    if len(mined) != len(truth):
        raise ValueError(f"got {len(mined)} mined and {len(truth)} truth episodes")
    n_pred = n_true = hit_pred = hit_true = 0
    for m, g in zip(mined, truth):
        m = _as_1d_numpy(m, "mined").astype(bool)
        g = _as_1d_numpy(g, "truth").astype(bool)
        if m.shape != g.shape:
            raise ValueError(f"mined {m.shape} and truth {g.shape} differ in length")
        n_pred, n_true = n_pred + int(m.sum()), n_true + int(g.sum())
        hit_pred += int((m & _dilate(g, tolerance)).sum())
        hit_true += int((g & _dilate(m, tolerance)).sum())
    precision = hit_pred / n_pred if n_pred else 0.0
    recall = hit_true / n_true if n_true else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return LabelAgreement(precision, recall, f1)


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
