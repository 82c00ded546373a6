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
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = ["METHOD_NAMES", "PAPER_TABLE1", "TASK_ORDER", "aggregate_runs", "format_table1", "intervention_rate",
           "load_results"]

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
#: display name of each method in the tables
METHOD_NAMES = {"bc": "BC (pi0.5-SFT row)", "hil_serl": "HIL-SERL", "fa_rl": "HIL-SERL + FA-RL",
                "uniintervene": "HIL-SERL + UniIntervene",
                "uniintervene_no_future": "UniIntervene w/o Future", "uniintervene_no_value": "UniIntervene w/o Value",
                "uniintervene_no_tvr": "UniIntervene w/o TVR",
                "uniintervene_no_memory_goal": "UniIntervene w/o Memory Goal",
                "uniintervene_expert_recovery": "UniIntervene trigger + expert chunks (privileged diagnostic)"}
#: the paper's task order (table columns)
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


def _table1(aggs: dict[str, dict[str, dict]], methods: Sequence[str], labels: Mapping[str, str] | None = None) -> str:
    """Markdown Table 1 from ``aggs[method][task]`` (:func:`aggregate_runs` / :func:`aggregate_records`).

    ``labels``: a row's name in place of :data:`METHOD_NAMES` (e.g. with the settings it ran).
    """
    labels = labels or {}
    head = "| Method | " + " | ".join(f"{t} SR (ours / paper) | {t} IR" for t in TASK_ORDER) + " | Avg SR (ours / paper) | Avg IR |"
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
        paper = [v for v in PAPER_TABLE1.get(m, {}).values()]
        p_sr = f"{np.mean([v[0] for v in paper]):.0f}" if paper else "--"
        p_ir = f"{np.mean([v[1] for v in paper]):.1f}" if paper and all(v[1] is not None for v in paper) else "--"
        avg_sr = (f"{100 * np.mean(srs):.0f}" if srs else "--") + f" / {p_sr}"
        avg_ir = (f"{100 * np.mean(irs):.1f}" if irs else "--") + f" / {p_ir}"
        lines.append(f"| {labels.get(m, METHOD_NAMES.get(m, m))} | " + " | ".join(cells) + f" | {avg_sr} | {avg_ir} |")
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
