"""Regression targets of the critic and the intervention module: NTTG progress, value normalization, TVR risk, value history.

* :func:`nttg_labels`: the normalized time-to-go progress label ``v_t = t / (T - 1)`` of a
  successful episode, ``0`` on a failure (Appendix "Progress Labeling").
* :func:`minmax_normalize`, :func:`running_minmax`: the per-episode (offline) and running
  (causal) min-max normalization of a value curve, guarded by :data:`DEFAULT_MIN_RANGE`.
* :func:`temporal_value_risk`, :func:`value_history`: the temporal value-risk ``R_t`` of
  Eq. (5) on the normalized value, and the value window ``V_{t-K..t}`` read by the
  value-history encoder (Eq. 6); :func:`running_normalize_history` normalizes those windows
  causally (by :func:`running_minmax`), as the intervention module reads them online.

Conventions. Time is the last dimension of every value array (an episode log stores
``[T, 1]`` columns: pass ``values[..., 0]``). Functions accept ``numpy`` arrays or torch
tensors and return the same kind. Steps before the episode start are padded with ``V_0``
(so ``Delta V = 0`` there). The value history is computed on the values as given: at
deployment the per-episode normalization (which needs the whole episode) is unavailable, so
feed the encoder the raw value and regress the normalized-value ``R_t``.
"""

from __future__ import annotations

import numpy as np
import torch

from ._arrays import Array, check_time_last

__all__ = ["DEFAULT_MIN_RANGE", "minmax_normalize", "nttg_labels", "running_minmax", "running_normalize_history",
           "temporal_value_risk", "value_history"]

#: default ``min_range`` of :func:`minmax_normalize` (see there)
DEFAULT_MIN_RANGE = 0.1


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
    check_time_last(values)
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
    check_time_last(values)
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
    check_time_last(values)
    if isinstance(values, torch.Tensor):
        first = values[..., :1].expand(*values.shape[:-1], K)
        return torch.cat([first, values], -1).unfold(-1, K + 1, 1)
    values = np.asarray(values)
    first = np.repeat(values[..., :1], K, axis=-1)
    padded = np.concatenate([first, values], -1)
    return np.lib.stride_tricks.sliding_window_view(padded, K + 1, axis=-1).copy()


def running_normalize_history(history: torch.Tensor, values: torch.Tensor,
                              min_range: float = DEFAULT_MIN_RANGE) -> torch.Tensor:
    """Min-max normalize each window ``V_{t-K..t}`` by the running min / max of ``V_0..V_t`` (causal).

    ``(V - min_{s<=t} V_s) / max(max_{s<=t} V_s - min_{s<=t} V_s, min_range)``: the online
    stand-in of the per-episode normalization of the labels (which needs the whole episode).

    Args:
        history: ``[T, K + 1]`` windows of one episode.
        values: ``[T]`` the episode's values.
        min_range: the guard of :func:`minmax_normalize`.

    Examples:
        >>> v = torch.tensor([0.2, 0.4, 0.3])
        >>> running_normalize_history(torch.stack([v, v, v]), v)[1]
        tensor([0.0000, 1.0000, 0.5000])
    """
    lo, span = running_minmax(values, min_range)
    return (history - lo[:, None]) / span[:, None]
