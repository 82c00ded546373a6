"""Static figures (matplotlib, headless): learning curves and the value / trigger plot of one episode."""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_learning_curves", "plot_value_trigger"]


def _moving_average(x: np.ndarray, k: int) -> np.ndarray:
    return np.convolve(x, np.ones(k) / k, mode="valid")


def plot_learning_curves(run_dirs: list[str], out_png: str, window: int = 10) -> str:
    """Learning curves of HIL runs: training success, IR and evaluation SR vs env steps.

    Reads each run's episode index (``episodes/index.jsonl``) and ``results.json``.

    Args:
        run_dirs: run folders (one line per run).
        out_png: output PNG path.
        window: moving-average window (episodes).
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for run in run_dirs:
        index = os.path.join(run, "episodes", "index.jsonl")
        if not os.path.isfile(index):
            raise FileNotFoundError(f"{run!r} has no episode log ({index})")
        with open(index) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        steps = np.array([r["env_step"] for r in rows])
        succ = np.array([float(r["success"]) for r in rows])
        ir = np.array([r["human_steps"] / max(r["length"], 1) for r in rows])
        k = max(1, min(window, len(rows)))
        label = os.path.relpath(run)
        axes[0].plot(steps[k - 1:], _moving_average(succ, k), label=label)
        axes[1].plot(steps[k - 1:], _moving_average(ir, k), label=label)
        res = os.path.join(run, "results.json")
        if os.path.isfile(res):
            with open(res) as f:
                evals = json.load(f).get("evals", [])
            if evals:
                axes[2].plot([e["env_step"] for e in evals], [e["success_rate"] for e in evals], "o-", label=label)
    for ax, title in zip(axes, ("training success (with takeovers)", "human intervention rate",
                                "evaluation SR (no takeovers)")):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


def plot_value_trigger(
    value: np.ndarray,
    score: np.ndarray,
    intervener: np.ndarray,
    out_png: str,
    *,
    threshold: float | None = 0.5,
    title: str = "",
) -> str:
    """The value and the intervention score over one episode, agentic chunks and human steps shaded.

    Args:
        value: ``V(o_t)`` per step ``[T]``.
        score: the intervention score ``s_int`` per step ``[T]`` (NaN where not scored).
        intervener: who acted per step ``[T]``: 0 policy, 1 agentic, 2 human.
        out_png: output PNG path.
        threshold: ``tau_int`` drawn as a dashed line (``None``: none).
        title: figure title.

    Examples:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     path = plot_value_trigger(np.linspace(0, 1, 20), np.full(20, 0.3), np.r_[np.zeros(10), np.ones(8), [2, 2]],
        ...                               f"{d}/v.png")
        ...     os.path.getsize(path) > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    value, score = np.asarray(value, dtype=float), np.asarray(score, dtype=float)
    who = np.asarray(intervener).astype(int).reshape(-1)
    t = np.arange(len(value))
    fig, ax = plt.subplots(figsize=(10, 3.5))
    shades = {1: ("tab:orange", "agentic chunk"), 2: ("tab:red", "human")}
    for kind, (color, label) in shades.items():
        first = True
        for start, stop in _runs(who == kind):
            ax.axvspan(start - 0.5, stop - 0.5, color=color, alpha=0.2, lw=0, label=label if first else None)
            first = False
    ax.plot(t, value, color="tab:blue", label="value V(o_t)")
    ax.plot(t, score, ".-", color="tab:green", ms=3, label="intervention score")
    if threshold is not None:
        ax.axhline(threshold, color="tab:green", ls="--", lw=0.8, label="threshold")
    ax.set_xlabel("step")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", ncol=3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of ``True`` in ``mask``."""
    edges = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))
