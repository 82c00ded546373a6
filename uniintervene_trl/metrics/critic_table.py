"""The critic table: value quality and intervention-module metrics per task, from the recipes' JSON outputs."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence

import numpy as np

from .protocol import TASK_ORDER

__all__ = ["PAPER_TABLE2", "format_critic_table"]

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
