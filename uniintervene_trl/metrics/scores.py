"""Offline scores of the critics: F1 / precision / recall, AUROC, the Q-loss, trigger timing, rank correlation.

Table 2's offline columns and the trigger timing only simulation can measure (issue 4);
:func:`spearman` is the rank correlation of the value-quality report. numpy only (scipy for
:func:`spearman`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["auroc", "binary_scores", "choose_online_score", "q_loss", "spearman", "trigger_timing"]


def binary_scores(scores, labels, tau: float = 0.5) -> dict[str, float]:
    """Precision, recall and F1 of ``scores >= tau`` against binary labels (intervention F1).

    Returns ``{"precision", "recall", "f1", "positives", "predicted"}``.

    An empty denominator gives 0 (no predicted positives: precision 0).

    Args:
        scores: probabilities (any shape; flattened).
        labels: 0/1 labels, same number of entries.
        tau: the trigger threshold ``tau_int`` (Eq. 5: 0.5).

    Examples:
        >>> s = binary_scores([0.9, 0.6, 0.2, 0.7], [1, 0, 0, 1])
        >>> round(s["precision"], 3), s["recall"], round(s["f1"], 3)
        (0.667, 1.0, 0.8)
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ")
    pred = s >= tau
    tp = int((pred & y).sum())
    precision = tp / int(pred.sum()) if pred.any() else 0.0
    recall = tp / int(y.sum()) if y.any() else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "positives": int(y.sum()),
            "predicted": int(pred.sum())}


def auroc(scores, labels) -> float:
    """Area under the ROC curve (the Mann-Whitney U statistic, ties counted 1/2).

    ``AUROC = P(s_pos > s_neg) + 0.5 P(s_pos = s_neg)`` from the average ranks of the scores
    (no sklearn). ``nan`` when a class is absent.

    Examples:
        >>> auroc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
        0.75
        >>> auroc([0.5, 0.5], [0, 1])
        0.5
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ")
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(s, kind="mergesort")
    sorted_s = s[order]
    ranks = np.empty(s.size, dtype=np.float64)
    # average rank (1-based) of each group of tied scores
    uniq, start, counts = np.unique(sorted_s, return_index=True, return_counts=True)
    avg = start + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    u = ranks[y].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def q_loss(q_heads, q_target, beta: float = 1.0) -> float:
    """The validation Q-loss of Eq. (4): ``sum_k rho_beta(q_k - q*)``, averaged over steps.

    Args:
        q_heads: ``[N, 2]`` twin head predictions.
        q_target: ``[N]`` or ``[N, 1]`` targets ``q*_t = V(o_{t+1})``.
        beta: the Smooth-L1 transition point (1.0, as in training).

    Examples:
        >>> round(q_loss(np.array([[0.5, 0.7]]), np.array([0.5])), 6)
        0.02
    """
    q = np.asarray(q_heads, dtype=np.float64)
    t = np.asarray(q_target, dtype=np.float64).reshape(q.shape[0], 1)
    d = np.abs(q - t)
    rho = np.where(d < beta, 0.5 * d**2 / beta, d - 0.5 * beta)
    return float(rho.sum(-1).mean())


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` of the runs of True in a 1-D bool array."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    edges = np.flatnonzero(m[1:] != m[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2])]


def trigger_timing(fired: Sequence, stalled: Sequence, productive: Sequence | None = None,
                   *, grace: int = 20) -> dict:
    """Trigger timing on stagnation episodes and false triggers on productive steps.

    For every stall event (a run of ``stalled`` steps, e.g. an injected ``perturbation`` or
    :func:`~uniintervene_trl.data.labels.stagnation_ground_truth`), the delay is the number
    of steps from its onset to the first fired step in ``[onset, end + grace)``; an event with
    none is missed. A false trigger is a trigger onset (a fired step whose predecessor did not
    fire) on a productive step; the rate is per 100 productive steps.

    Args:
        fired: per episode, ``[T]`` bool triggers (``score >= tau``).
        stalled: per episode, ``[T]`` bool stall mask.
        productive: per episode, ``[T]`` bool productive steps (default: not ``stalled``).
        grace: steps after a stall's end during which a trigger still counts for it (the
            value trend lags the stall by up to the TVR window).

    Returns:
        ``{"events", "detected", "detection_rate", "mean_delay", "median_delay",
        "false_triggers_per_100", "productive_steps"}`` (delays ``nan`` without detections).

    Examples:
        >>> fired = [np.array([0, 0, 0, 1, 1, 0, 1, 0], bool)]
        >>> stalled = [np.array([0, 1, 1, 1, 1, 0, 0, 0], bool)]
        >>> r = trigger_timing(fired, stalled)
        >>> r["detected"], r["mean_delay"], r["false_triggers_per_100"]
        (1, 2.0, 25.0)
    """
    if len(fired) != len(stalled) or (productive is not None and len(productive) != len(fired)):
        raise ValueError("fired, stalled (and productive) need one entry per episode")
    delays, events, n_prod, n_false = [], 0, 0, 0
    for i, (f, s) in enumerate(zip(fired, stalled)):
        f = np.asarray(f).reshape(-1).astype(bool)
        s = np.asarray(s).reshape(-1).astype(bool)
        p = ~s if productive is None else np.asarray(productive[i]).reshape(-1).astype(bool)
        if not f.shape == s.shape == p.shape:
            raise ValueError(f"episode {i}: fired {f.shape}, stalled {s.shape}, productive {p.shape} differ")
        for a, b in _segments(s):
            events += 1
            hit = np.flatnonzero(f[a:min(b + grace, f.size)])
            if hit.size:
                delays.append(int(hit[0]))
        onsets = f & ~np.concatenate([[False], f[:-1]])
        n_prod += int(p.sum())
        n_false += int((onsets & p).sum())
    d = np.asarray(delays, dtype=np.float64)
    return {
        "events": events,
        "detected": len(delays),
        "detection_rate": len(delays) / events if events else float("nan"),
        "mean_delay": float(d.mean()) if d.size else float("nan"),
        "median_delay": float(np.median(d)) if d.size else float("nan"),
        "false_triggers_per_100": 100.0 * n_false / n_prod if n_prod else float("nan"),
        "productive_steps": n_prod,
    }


def choose_online_score(f1_by_score: dict[str, float], default: str = "risk") -> str:
    """The online score with the best validation F1 (ties, or all-nan, keep ``default``: Eq. 5's ``sigmoid(R_hat)``).

    Examples:
        >>> choose_online_score({"risk": 0.81, "trigger": 0.88})
        'trigger'
        >>> choose_online_score({"risk": 0.8, "trigger": 0.8})
        'risk'
    """
    best, best_f1 = default, f1_by_score.get(default, float("-inf"))
    best_f1 = float("-inf") if best_f1 != best_f1 else best_f1
    for name, f1 in f1_by_score.items():
        if f1 == f1 and f1 > best_f1:
            best, best_f1 = name, f1
    return best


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
