"""Table 1 and the per-seed table from run records (the paper's layout, ours / paper per task)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..metrics.protocol import METHOD_NAMES, PAPER_TABLE1, TASK_ORDER, _table1
from ..results import flatten_dict

__all__ = ["AGENTIC_ONLY_SAC_SETTINGS", "METHOD_ORDER", "aggregate_records", "sac_settings", "method_label", "format_table1_runs", "settings_note",
           "format_seed_table"]

#: the row order of Table 1 (other methods follow in name order)
METHOD_ORDER = tuple(PAPER_TABLE1)


def _ordered(names, order: Sequence[str]) -> list[str]:
    names = set(names)
    return [n for n in order if n in names] + sorted(names - set(order))


def aggregate_records(records: Sequence[Mapping]) -> dict:
    """SR (mean over the records) and pooled IR of the records of one method and task.

    The pooled IR is ``sum(human_steps) / sum(steps)``; a record without ``human_steps``
    counts ``ir * steps`` human steps. ``ir`` is ``None`` if any record has none (BC).

    Args:
        records: run records (one per seed).

    Returns:
        ``{"sr", "seeds", "ir", "steps"}`` (``steps``: mean), or ``{}`` without records.

    Examples:
        >>> agg = aggregate_records([{"sr": 0.5, "ir": 0.2, "steps": 100, "human_steps": 20},
        ...                          {"sr": 1.0, "ir": 0.5, "steps": 300}])
        >>> agg["sr"], agg["ir"], agg["seeds"]
        (0.75, 0.425, 2)
    """
    if not records:
        return {}
    out = {"sr": float(np.mean([r["sr"] for r in records])), "seeds": len(records), "ir": None,
           "steps": int(np.mean([r["steps"] for r in records]))}
    if all(r.get("ir") is not None for r in records):
        human = [r["human_steps"] if r.get("human_steps") is not None else r["ir"] * r["steps"] for r in records]
        total = float(np.sum([r["steps"] for r in records]))
        out["ir"] = float(np.sum(human)) / total if total > 0 else None
    return out


def _group(runs: Sequence[Mapping]) -> dict[str, dict[str, list[Mapping]]]:
    out: dict[str, dict[str, list[Mapping]]] = {}
    for r in runs:
        out.setdefault(r["method"], {}).setdefault(r["task"], []).append(r)
    return out


#: SAC settings that act on agentic transitions only: a baseline without an agent runs the same learner either way
AGENTIC_ONLY_SAC_SETTINGS: frozenset[str] = frozenset({"sac.bc_agentic"})


def sac_settings(record: Mapping) -> tuple:
    """The SAC learner's non-default settings of a record (``sac.*`` keys): what a baseline must share.

    Settings that only touch the agent's transitions (:data:`AGENTIC_ONLY_SAC_SETTINGS`) are left
    out: HIL-SERL has none, so it learns the same with or without them.

    Examples:
        >>> sac_settings({"config": {"sac.bc_weight": 0.0, "agentic.recovery": "r", "demo_path": "d"}})
        (('sac.bc_weight', 0.0),)
        >>> sac_settings({"config": {"sac.bc_agentic": True}})
        ()
    """
    flat = flatten_dict(record.get("config") or {})
    return tuple(sorted((k, v) for k, v in flat.items()
                        if k.startswith("sac.") and k not in AGENTIC_ONLY_SAC_SETTINGS))


def method_label(method: str, records: Sequence[Mapping]) -> str:
    """A table row's name: the method's, with the SAC settings (:func:`sac_settings`) its records share.

    The SAC settings are what a row must share with the baseline it is compared with; a row run
    before a SAC default changed names the old value.

    Examples:
        >>> method_label("uniintervene", [{"config": {"sac.bc_weight": 0.0, "utd": 2.0}}] * 2)
        'HIL-SERL + UniIntervene (sac.bc_weight 0.0)'
        >>> method_label("hil_serl", [{"config": {}}, {"config": {"sac.gamma": 0.9}}])
        'HIL-SERL (SAC settings differ between runs)'
    """
    name = METHOD_NAMES.get(method, method)
    settings = {sac_settings(r) for r in records}
    if not settings or settings == {()}:
        return name
    if len(settings) > 1:
        return f"{name} (SAC settings differ between runs)"
    return f"{name} ({', '.join(f'{k} {v}' for k, v in settings.pop())})"


def format_table1_runs(runs: Sequence[Mapping], methods: Sequence[str] | None = None) -> str:
    """Markdown Table 1 from run records: SR / IR per task and average, ours / paper.

    Every record given counts (select the latest per seed first,
    :func:`~uniintervene_trl.results.select_runs`). An SR marked ``*`` comes from fewer than
    the protocol's 3 seeds. A row whose runs share settings other than today's defaults says
    so in its name (:func:`method_label`, e.g. runs from before a default changed).

    Args:
        runs: run records.
        methods: the rows (default: the methods present, in the paper's order).

    Examples:
        >>> runs = [{"method": "hil_serl", "task": "PickEggplant", "seed": s, "sr": sr, "ir": ir, "steps": 100}
        ...         for s, sr, ir in ((0, 0.5, 0.3), (1, 1.0, 0.1))]
        >>> row = format_table1_runs(runs).splitlines()[2]
        >>> row.startswith("| HIL-SERL | 75* / 90 | 20.0 / 28.7 | -- / 60 |")
        True
    """
    grouped = _group(runs)
    methods = list(methods) if methods is not None else _ordered(grouped, METHOD_ORDER)
    aggs = {m: {t: aggregate_records(grouped.get(m, {}).get(t, [])) for t in TASK_ORDER} for m in methods}
    labels = {m: method_label(m, [r for rs in grouped.get(m, {}).values() for r in rs]) for m in methods}
    return _table1(aggs, methods, labels)


def _per_seed(values: Sequence, fmt) -> str:
    return " / ".join("--" if v is None else fmt(v) for v in values)


def settings_note(runs: Sequence[Mapping]) -> str:
    """One line naming the non-default settings shared by all ``runs`` and those that differ.

    Examples:
        >>> settings_note([{"config": {"utd": 2.0, "demo_path": "d/A"}}, {"config": {"utd": 2.0, "demo_path": "d/B"}}])
        'Non-default settings of all these runs: utd=2.0; differing between runs: demo_path.'
        >>> settings_note([{"config": {}}])
        'All these runs used the default settings.'
    """
    configs = [dict(r.get("config") or {}) for r in runs]
    keys = sorted(set().union(*configs)) if configs else []
    shared = [k for k in keys if all(k in c and c[k] == configs[0][k] for c in configs)]
    differing = [k for k in keys if k not in shared]
    if not shared and not differing:
        return "All these runs used the default settings."
    parts = []
    if shared:
        parts.append("Non-default settings of all these runs: " + ", ".join(f"{k}={configs[0][k]}" for k in shared))
    if differing:
        parts.append("differing between runs: " + ", ".join(differing))
    return "; ".join(parts) + "."


def format_seed_table(runs: Sequence[Mapping], method: str = "hil_serl", tasks: Sequence[str] = TASK_ORDER) -> str:
    """Markdown per-seed table of one method: one row per task, cells list the seeds in order.

    Columns: seeds, training steps (once if equal for every seed), final SR (%), IR by thirds
    of the training episodes (first-middle-last, %), training success (%), best progress of the
    failed evaluation episodes, wall-clock (min). Then a line with the runs' non-default settings
    (:func:`settings_note`). Tasks outside ``tasks`` follow in name order.

    Args:
        runs: run records (select the latest per seed first).
        method: the method of the table.
        tasks: the row order.

    Examples:
        >>> runs = [{"method": "hil_serl", "task": "RAMInsertion", "seed": s, "steps": 30000, "sr": sr,
        ...          "ir": 0.4, "ir_thirds": [0.5, 0.4, 0.3], "training_success": 0.9, "wall_clock_s": 1800.0,
        ...          "failed_max_progress": 0.25, "config": {}} for s, sr in ((0, 0.5), (1, 1.0))]
        >>> print(format_seed_table(runs).splitlines()[2])
        | RAMInsertion | 0 / 1 | 30000 | 50 / 100 | 50-40-30, 50-40-30 | 90 / 90 | 0.25 / 0.25 | 30 / 30 |
    """
    rows = [r for r in runs if r["method"] == method]
    by_task = _group(rows).get(method, {})
    head = ("| Task | seeds | steps | SR (%) | IR by thirds (first-middle-last, %) | training success (%) "
            "| best progress of failed eval episodes | wall-clock (min) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for task in _ordered(by_task, tasks):
        rs = sorted(by_task[task], key=lambda r: r["seed"])
        steps = [r["steps"] for r in rs]
        lines.append("| " + " | ".join([
            task,
            _per_seed([r["seed"] for r in rs], str),
            str(steps[0]) if len(set(steps)) == 1 else _per_seed(steps, str),
            _per_seed([r["sr"] for r in rs], lambda v: f"{100 * v:.0f}"),
            ", ".join("--" if r.get("ir_thirds") is None else "-".join(f"{100 * x:.0f}" for x in r["ir_thirds"])
                      for r in rs),
            _per_seed([r.get("training_success") for r in rs], lambda v: f"{100 * v:.0f}"),
            _per_seed([r.get("failed_max_progress") for r in rs], lambda v: f"{v:.2f}"),
            _per_seed([r.get("wall_clock_s") for r in rs], lambda v: f"{v / 60:.0f}"),
        ]) + " |")
    lines.append("")
    unit = {r.get("steps_unit", "env_steps") for r in rows}
    lines.append(f"{METHOD_NAMES.get(method, method)}, per seed; steps: {' / '.join(sorted(unit)) or 'env_steps'}; "
                 "IR by thirds: human steps / all steps in the first, middle and last third of the training "
                 "episodes. " + settings_note(rows))
    return "\n".join(lines)
