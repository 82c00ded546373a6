"""Protocol metrics: success rate (SR) and human intervention rate (IR) as in the paper.

* SR: percentage of successful episodes over 20 evaluation episodes after training
  (deterministic policy, no interventions).
* IR: total human intervention steps / total robot interaction steps, over the three
  training runs (seeds) of a task: a ratio of sums, not a mean of per-run ratios.
"""

from __future__ import annotations

import glob
import json
import os
from collections.abc import Sequence

import numpy as np

__all__ = ["PAPER_TABLE1", "intervention_rate", "aggregate_runs", "load_results", "format_table1"]

#: Table 1 of the paper: method -> task -> (SR %, IR % or None)
PAPER_TABLE1: dict[str, dict[str, tuple[float, float | None]]] = {
    "bc": {"PickEggplant": (95, None), "TubeInsertion": (30, None), "RAMInsertion": (10, None),
           "WipeWhiteboard": (65, None), "FoldTowel": (70, None)},
    "hil_serl": {"PickEggplant": (90, 28.7), "TubeInsertion": (60, 30.2), "RAMInsertion": (85, 32.3),
                 "WipeWhiteboard": (85, 30.5), "FoldTowel": (85, 49.8)},
    "fa_rl": {"PickEggplant": (85, 20.4), "TubeInsertion": (60, 22.1), "RAMInsertion": (75, 27.9),
              "WipeWhiteboard": (80, 21.9), "FoldTowel": (85, 30.9)},
    "uniintervene": {"PickEggplant": (95, 10.0), "TubeInsertion": (70, 15.8), "RAMInsertion": (95, 12.1),
                     "WipeWhiteboard": (90, 10.9), "FoldTowel": (90, 24.1)},
}
METHOD_NAMES = {"bc": "BC (pi0.5-SFT row)", "hil_serl": "HIL-SERL", "fa_rl": "HIL-SERL + FA-RL",
                "uniintervene": "HIL-SERL + UniIntervene"}
TASK_ORDER = ("PickEggplant", "TubeInsertion", "RAMInsertion", "WipeWhiteboard", "FoldTowel")


def intervention_rate(human_steps: Sequence[int], total_steps: Sequence[int]) -> float:
    """IR over several runs: ``sum(human) / sum(total)``.

    Examples:
        >>> intervention_rate([10, 30], [100, 100])
        0.2
    """
    total = float(np.sum(total_steps))
    if total <= 0:
        raise ValueError("IR needs at least one interaction step")
    return float(np.sum(human_steps)) / total


def load_results(root: str, method: str, task: str) -> list[dict]:
    """``results.json`` of every seed of ``<root>/<method>/<task>/seed_*``."""
    out = []
    for path in sorted(glob.glob(os.path.join(root, method, task, "seed_*", "results.json"))):
        with open(path) as f:
            out.append(json.load(f))
    return out


def aggregate_runs(results: list[dict]) -> dict:
    """SR (mean over seeds of the final evaluation SR) and IR (ratio of sums) of one task."""
    if not results:
        return {}
    sr = float(np.mean([r["final_eval"]["success_rate"] for r in results]))
    out = {"sr": sr, "seeds": len(results)}
    if all(r.get("human_steps") is not None for r in results):
        out["ir"] = intervention_rate([r["human_steps"] for r in results], [r["env_steps"] for r in results])
        out["env_steps"] = int(np.mean([r["env_steps"] for r in results]))
    return out


def _table1(aggs: dict[str, dict[str, dict]], methods: Sequence[str]) -> str:
    """Markdown Table 1 from ``aggs[method][task]`` (:func:`aggregate_runs` / :func:`aggregate_records`)."""
    head = "| Method | " + " | ".join(f"{t} SR (ours / paper) | {t} IR" for t in TASK_ORDER) + " | Avg SR | Avg IR |"
    lines = [head, "|" + "---|" * (2 * len(TASK_ORDER) + 3)]
    for m in methods:
        cells, srs, irs = [], [], []
        for t in TASK_ORDER:
            agg = aggs.get(m, {}).get(t) or {}
            p_sr, p_ir = PAPER_TABLE1.get(m, {}).get(t, (None, None))
            sr = f"{100 * agg['sr']:.0f}{'' if agg['seeds'] >= 3 else '*'}" if agg else "--"
            ir = f"{100 * agg['ir']:.1f}" if agg.get("ir") is not None else "--"
            cells.append(f"{sr} / {p_sr if p_sr is not None else '--'}")
            cells.append(f"{ir} / {p_ir if p_ir is not None else '--'}")
            if agg:
                srs.append(agg["sr"])
                if agg.get("ir") is not None:
                    irs.append(agg["ir"])
        avg_sr = f"{100 * np.mean(srs):.0f}" if srs else "--"
        avg_ir = f"{100 * np.mean(irs):.1f}" if irs else "--"
        lines.append(f"| {METHOD_NAMES.get(m, m)} | " + " | ".join(cells) + f" | {avg_sr} | {avg_ir} |")
    lines.append("")
    lines.append("SR: % of 20 held-out evaluation episodes (deterministic policy, no takeovers), mean over seeds; "
                 "IR: human steps / all steps over the training runs; * fewer than 3 seeds.")
    return "\n".join(lines)


def format_table1(root: str, methods: Sequence[str] = ("bc", "hil_serl", "fa_rl", "uniintervene")) -> str:
    """Markdown Table 1 (SR / IR per task and average) from run folders, ours beside the paper's numbers.

    Reads ``<root>/<method>/<task>/seed_*/results.json``; the README's table comes from
    ``docs/results/runs.json`` instead (:func:`~uniintervene_trl.tables.format_table1_runs`).
    An SR marked ``*`` comes from fewer than the protocol's 3 seeds.
    """
    aggs = {m: {t: aggregate_runs(load_results(root, m, t)) for t in TASK_ORDER} for m in methods}
    return _table1(aggs, methods)


# ------------------------------------------------------------------ offline critic metrics
# (Table 2's offline columns and the trigger timing only simulation can measure; issue 4)
__all__ += [
    "auroc",
    "binary_scores",
    "choose_online_score",
    "q_loss",
    "trigger_timing",
]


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


# ------------------------------------------------------------------------------ critic table
__all__ += ["PAPER_TABLE2", "format_critic_table"]

#: Table 2 of the paper (offline columns, PickEggplant + RAMInsertion): variant -> (Q-loss, F1)
PAPER_TABLE2: dict[str, tuple[float | None, float]] = {
    "full": (0.004, 0.882), "future": (0.005, 0.878), "value": (None, 0.845), "tvr": (0.004, 0.832)}


def _read_json(path: str) -> dict | None:
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def _mean_f1(runs: Sequence[dict], variant: str, split: str = "val") -> str:
    """F1 of the chosen score of ``variant`` over intervention metrics of several seeds: ``mean [+- std]``."""
    vals = [v[split]["scores"][v["chosen_score"]]["f1"]
            for v in (m.get("variants", {}).get(variant) for m in runs) if v and v.get(split)]
    if not vals:
        return "--"
    return f"{np.mean(vals):.3f}" if len(vals) == 1 else f"{np.mean(vals):.3f} +- {np.std(vals):.3f}"


def format_critic_table(value_root: str, intervention_root: str | Sequence[str],
                        tasks: Sequence[str] = TASK_ORDER) -> str:
    """Markdown table of the value-risk critic per task, from the recipes' JSON outputs.

    Reads ``<value_root>/<task>/quality.json`` (``recipes/train_value.py``) and
    ``<root>/<task>/metrics.json`` (``recipes/train_intervention.py --ablation all``) for each
    intervention root (one per training seed); tasks with neither are left out. Columns:
    mean value on successful / failed validation episodes and their difference (target
    >= 0.3) next to the same difference of the true progress (the separation of a value that
    equals progress, ``progress_separation``), Spearman rank correlation of V with the true
    progress over all validation steps and over successful episodes only (target >= 0.8), validation F1 at tau = 0.5 of the
    chosen online score for the full module and each ablation (target >= 0.85, full >=
    ablations; the paper's Table 2 is 0.882 / 0.878 / 0.845 / 0.832), the full module's test
    F1, AUROC, Q-loss, and the trigger timing on injected stalls (detection rate, median
    delay in steps, false triggers per 100 productive steps). With several roots the F1
    cells are means over the seeds that have the task (``+- std`` and ``n`` seeds), the
    other module columns come from the first root.
    """
    roots = [intervention_root] if isinstance(intervention_root, str) else list(intervention_root)
    head = ("| Task | V succ / fail | separation (true progress) | Spearman all / succ | F1 full / w/o future / w/o value / w/o TVR (val)"
            " | F1 full (test) | AUROC | Q-loss | detected, median delay, false / 100 |")
    rows = [head, "|" + "---|" * (head.count("|") - 1)]
    for task in tasks:
        q = _read_json(os.path.join(value_root, task, "quality.json"))
        runs = [m for m in (_read_json(os.path.join(r, task, "metrics.json")) for r in roots) if m is not None]
        if q is None and not runs:
            continue
        cells = [task]
        if q is not None:
            oracle = q.get("progress_separation")
            cells += [f"{q['mean_value_success']:.2f} / {q['mean_value_failure']:.2f}",
                      f"{q['separation']:.2f}" + (f" ({oracle:.2f})" if oracle is not None else ""),
                      f"{q['spearman_progress']:.2f} / {q['spearman_progress_success']:.2f}"]
        else:
            cells += ["--"] * 3
        cells.append(" / ".join(_mean_f1(runs, n) for n in ("full", "future", "value", "tvr")) + (
            f" (n={len(runs)})" if len(runs) > 1 else ""))
        cells.append(_mean_f1(runs, "full", "test"))
        full = runs[0].get("variants", {}).get("full") if runs else None
        if full and full.get("val"):
            s = full["val"]["scores"][full["chosen_score"]]
            t = s["timing"]
            cells += [f"{s['auroc']:.3f}", f"{full['val']['q_loss']:.4f}",
                      f"{t['detection_rate']:.0%}, {t['median_delay']:.0f}, {t['false_triggers_per_100']:.2f}"]
        else:
            cells += ["--"] * 3
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)
