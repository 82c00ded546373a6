"""Agreement of mined trigger labels with the simulator's ground truth: true stagnation steps, precision / recall / F1.

Only simulation gives the truth: :func:`stagnation_ground_truth` marks the steps where the
privileged task progress stalls or the operator takes over; :func:`label_agreement` scores
the mined labels (:func:`~uniintervene_trl.data.mining.mine_trigger_labels`) against it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._arrays import as_1d_numpy, like
from .replay import HUMAN

__all__ = ["LabelAgreement", "label_agreement", "stagnation_ground_truth"]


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
    p = as_1d_numpy(progress, "progress").astype(np.float64)
    truth = np.zeros(p.shape[0], dtype=bool)
    truth[window:] = p[window:] - p[:-window] < min_rise
    if done is not None:
        truth &= ~as_1d_numpy(done, "done").astype(bool)
    if intervener is not None:
        truth |= as_1d_numpy(intervener, "intervener") == human
    return like(truth, progress)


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
        m = as_1d_numpy(m, "mined").astype(bool)
        g = as_1d_numpy(g, "truth").astype(bool)
        if m.shape != g.shape:
            raise ValueError(f"mined {m.shape} and truth {g.shape} differ in length")
        n_pred, n_true = n_pred + int(m.sum()), n_true + int(g.sum())
        hit_pred += int((m & _dilate(g, tolerance)).sum())
        hit_true += int((g & _dilate(m, tolerance)).sum())
    precision = hit_pred / n_pred if n_pred else 0.0
    recall = hit_true / n_true if n_true else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return LabelAgreement(precision, recall, f1)
