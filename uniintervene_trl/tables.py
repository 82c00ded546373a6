"""README tables generated from run records (``docs/results/runs.json``, :mod:`uniintervene_trl.results`).

* :func:`format_table1_runs`: the paper's Table 1 layout, ours / paper per task; SR is the
  mean over seeds of the final evaluation SR, IR is pooled over the seeds (human steps / all
  steps: a ratio of sums, :func:`~uniintervene_trl.metrics.intervention_rate`).
* :func:`format_agentic_table`: the agentic runs (UniIntervene, its ablations, FA-RL) beside
  HIL-SERL: SR alone / with the module, IR and its ratio, triggers, online recovery rate;
* :func:`format_table2`: the paper's Table 2 (ablations on PickEggplant + RAMInsertion);
* :func:`format_seed_table`: the per-seed details of one method (SR, IR by thirds of
  training, training success, best progress of failed evaluation episodes, wall-clock).

``recipes/make_table.py`` selects the records (latest per method, task and seed; filters)
and writes these tables between the README's marker comments.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .metrics.protocol import METHOD_NAMES, PAPER_TABLE1, TASK_ORDER, _table1
from .results import latest_runs

__all__ = ["METHOD_ORDER", "PAPER_RETRIEVAL", "aggregate_records", "format_table1_runs", "format_seed_table",
           "settings_note", "format_recovery_tables", "recovery_target_met", "format_screening_table",
           "run_levers", "format_lever_seeds_table", "format_collection_table", "format_variant_runs_table", "SCREENING_SEEDS", "PAPER_TABLE2_ONLINE", "TABLE2_ROWS", "TABLE2_TASKS",
           "critic_variant_metrics", "format_agentic_diagnosis", "format_agentic_table", "format_table2"]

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


def format_table1_runs(runs: Sequence[Mapping], methods: Sequence[str] | None = None) -> str:
    """Markdown Table 1 from run records: SR / IR per task and average, ours / paper.

    Every record given counts (select the latest per seed first,
    :func:`~uniintervene_trl.results.select_runs`). An SR marked ``*`` comes from fewer than
    the protocol's 3 seeds.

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
    return _table1(aggs, methods)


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


#: paper table "Retrieval audit": queries, mean top-1 cosine, lift (Insertion pools RAM and Tube)
PAPER_RETRIEVAL: dict[str, tuple[int, float, float]] = {
    "PickEggplant": (5580, 0.992, 0.563),
    "TubeInsertion": (14950, 0.992, 0.452),
    "RAMInsertion": (14950, 0.992, 0.452),
    "WipeWhiteboard": (5529, 0.993, 0.365),
    "FoldTowel": (2360, 0.957, 0.339),
}


#: issue 22's screening seeds: the seed of each task that failed at the defaults
SCREENING_SEEDS = {"PickEggplant": 2, "TubeInsertion": 0, "RAMInsertion": 1, "WipeWhiteboard": 0, "FoldTowel": 0}
#: config keys of a run record that are bookkeeping, not levers
_NOT_LEVERS = ("demo_path", "eval_every", "checkpoint_every", "progress_bar")


def run_levers(record: Mapping) -> str:
    """The non-default settings of a run record in words (``"defaults"`` when there are none).

    Examples:
        >>> run_levers({"config": {"demo_path": "d", "utd": 2.0, "sac": {"num_qvalue_nets": 10, "num_min_qs": 2}}})
        'utd 2.0, sac.num_qvalue_nets 10, sac.num_min_qs 2'
        >>> run_levers({"config": {"eval_every": 10000}})
        'defaults'
    """
    parts = []
    for k, v in (record.get("config") or {}).items():
        if k in _NOT_LEVERS:
            continue
        if isinstance(v, Mapping):
            parts += [f"{k}.{kk} {vv}" for kk, vv in v.items()]
        else:
            parts.append(f"{k} {v}")
    return ", ".join(parts) or "defaults"


def format_screening_table(runs: Sequence[Mapping], method: str = "hil_serl",
                           seeds: Mapping[str, int] = SCREENING_SEEDS) -> str:
    """The lever screening on the failing seeds: one row per run of ``method`` on a task's screening seed.

    Each row: the levers (:func:`run_levers`), evaluation SR at each evaluation, final SR, IR and its
    thirds, wall-clock and commit; the rows at the defaults are the baseline of their task.

    Examples:
        >>> runs = [{"method": "hil_serl", "task": "PickEggplant", "seed": 2, "sr": 0.1, "ir": 0.4,
        ...          "ir_thirds": [0.5, 0.4, 0.3], "wall_clock_s": 900, "commit": "abc", "config": {},
        ...          "evals": [{"env_step": 10000, "sr": 0.0}]}]
        >>> format_screening_table(runs).splitlines()[2]
        '| PickEggplant | 2 | defaults | 0 | 10 | 40.0 | 50 / 40 / 30 | 15 | abc |'
    """
    rows = [r for r in runs if r.get("method") == method and seeds.get(r.get("task")) == r.get("seed")]
    rows.sort(key=lambda r: (TASK_ORDER.index(r["task"]) if r["task"] in TASK_ORDER else 99,
                             run_levers(r) != "defaults", str(r.get("date", ""))))
    out = ["| Task | seed | levers | eval SR by 10k steps (%) | final SR (%) | IR (%) | IR thirds (%) | "
           "wall-clock (min) | commit |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        evals = " / ".join(f"{100 * e['sr']:.0f}" for e in r.get("evals", [])) or "–"
        thirds = " / ".join(f"{100 * x:.0f}" for x in r.get("ir_thirds", [])) or "–"
        out.append(f"| {r['task']} | {r['seed']} | {run_levers(r)} | {evals} | {100 * r['sr']:.0f} | "
                   f"{100 * r['ir']:.1f} | {thirds} | {r.get('wall_clock_s', 0) / 60:.0f} | {r.get('commit', '–')} |")
    return "\n".join(out)


def format_variant_runs_table(variants: Sequence[Mapping], runs: Sequence[Mapping], baseline: str = "hil_serl") -> str:
    """Agentic runs of a variant (another recovery artifact, an operator variant) beside the protocol's rows.

    One row per variant run (its non-default settings in words, :func:`run_levers`), then the
    latest protocol record of the same method, task and seed from ``runs`` and of the baseline
    (HIL-SERL) on that seed: SR, IR, IR / IR(baseline, same seed), triggers per episode and the
    online recovery rate. The variants are kept in their own results file so they never replace
    the protocol's rows.

    Examples:
        >>> base = {"method": "hil_serl", "task": "PickEggplant", "seed": 0, "sr": 0.9, "ir": 0.4, "config": {}}
        >>> var = {"method": "uniintervene", "task": "PickEggplant", "seed": 0, "sr": 0.8, "ir": 0.3,
        ...        "config": {"operator": {"pause_during_agentic": True}}, "recovery_rate": 0.5,
        ...        "triggers_per_episode": 1.0, "commit": "abc"}
        >>> print("\\n".join(format_variant_runs_table([var], [base]).splitlines()[2:]))
        | PickEggplant | 0 | HIL-SERL: protocol | 90 | 40.0 | 1.00 | -- | -- | -- |
        | PickEggplant | 0 | HIL-SERL + UniIntervene: operator.pause_during_agentic True | 80 | 30.0 | 0.75 | 1.00 | 0.50 | abc |
    """
    latest = {(r["method"], r["task"], r["seed"]): r for r in latest_runs(runs)}
    out = ["| Task | seed | run | SR (%) | IR (%) | IR / IR(HIL-SERL, same seed) | triggers / episode | "
           "online recovery rate | commit |", "|---|---|---|---|---|---|---|---|---|"]

    def row(r: Mapping, label: str, base: Mapping | None) -> str:
        ratio = r["ir"] / base["ir"] if base and base.get("ir") and r.get("ir") is not None else None
        trig, rec = r.get("triggers_per_episode"), r.get("recovery_rate")
        return "| " + " | ".join([
            r["task"], str(r["seed"]), label, _pct(r.get("sr")), _pct(r.get("ir"), ".1f"),
            "--" if ratio is None else f"{ratio:.2f}", "--" if trig is None else f"{trig:.2f}",
            "--" if rec is None else f"{rec:.2f}", str(r.get("commit") or "--")]) + " |"

    def order(r: Mapping) -> tuple:
        return TASK_ORDER.index(r["task"]) if r["task"] in TASK_ORDER else 99, r["seed"], r["method"]

    shown: set = set()
    for v in sorted(variants, key=order):
        base = latest.get((baseline, v["task"], v["seed"]))
        for ref in (base, latest.get((v["method"], v["task"], v["seed"]))):
            if ref is not None and (ref["method"], ref["task"], ref["seed"]) not in shown:
                shown.add((ref["method"], ref["task"], ref["seed"]))
                out.append(row(ref, f"{METHOD_NAMES.get(ref['method'], ref['method'])}: protocol", base))
        out.append(row(v, f"{METHOD_NAMES.get(v['method'], v['method'])}: {run_levers(v)}", base))
    return "\n".join(out)


def format_lever_seeds_table(runs: Sequence[Mapping], method: str = "hil_serl", min_seeds: int = 2) -> str:
    """A lever against the defaults on the same seeds: per task, SR per seed and mean, IR pooled.

    Rows are the (task, lever) pairs run on at least ``min_seeds`` seeds; the defaults are the
    latest default record of each of those seeds. IR is pooled over the seeds (human steps over
    env steps), as Table 1 pools it.

    Examples:
        >>> def run(seed, sr, levers):
        ...     return {"method": "hil_serl", "task": "PickEggplant", "seed": seed, "sr": sr, "steps": 100,
        ...             "human_steps": 40, "ir": 0.4, "config": levers, "date": str(seed)}
        >>> runs = [run(0, 0.5, {}), run(1, 0.1, {}), run(0, 0.9, {"utd": 2.0}), run(1, 0.7, {"utd": 2.0})]
        >>> format_lever_seeds_table(runs).splitlines()[2]
        '| PickEggplant | utd 2.0 | 0, 1 | 50 / 10 (30) | 90 / 70 (80) | 40.0 | 40.0 |'
    """
    mine = [r for r in runs if r.get("method") == method]
    defaults: dict[tuple, Mapping] = {}
    levers: dict[tuple, dict[int, Mapping]] = {}
    for r in sorted(mine, key=lambda r: str(r.get("date", ""))):  # the latest record wins
        lever = run_levers(r)
        if lever == "defaults":
            defaults[(r["task"], r["seed"])] = r
        else:
            levers.setdefault((r["task"], lever), {})[r["seed"]] = r

    def pooled(rs) -> str:
        steps = sum(r.get("steps") or 0 for r in rs)
        human = sum(r.get("human_steps") or 0 for r in rs)
        return f"{100 * human / steps:.1f}" if steps else "–"

    out = ["| Task | lever | seeds | defaults SR (%), mean | lever SR (%), mean | defaults IR (%) | lever IR (%) |",
           "|---|---|---|---|---|---|---|"]
    keys = sorted(levers, key=lambda k: (TASK_ORDER.index(k[0]) if k[0] in TASK_ORDER else 99, k[1]))
    for task, lever in keys:
        seeds = sorted(s for s in levers[(task, lever)] if (task, s) in defaults)
        if len(seeds) < min_seeds:
            continue
        base = [defaults[(task, s)] for s in seeds]
        new = [levers[(task, lever)][s] for s in seeds]

        def srs(rs) -> str:
            return " / ".join(f"{100 * r['sr']:.0f}" for r in rs) + f" ({100 * float(np.mean([r['sr'] for r in rs])):.0f})"

        out.append(f"| {task} | {lever} | {', '.join(map(str, seeds))} | {srs(base)} | {srs(new)} | {pooled(base)} | "
                   f"{pooled(new)} |")
    return "\n".join(out)


def format_collection_table(runs: Sequence[Mapping], method: str = "hil_serl") -> str:
    """Sync vs async vs ray collection side by side: one row per (task, collection) of ``method``.

    Each row: the workers, the seeds and their final SR, the mean SR, IR pooled over the seeds
    (human steps over env steps), the achieved UTD (learner steps per env step), the mean
    wall-clock, and the speed against the task's sync row (sync wall-clock / this one). A
    record without a ``collection`` field collected in turns ("sync", the only path before it).

    Examples:
        >>> def run(seed, collection, wall):
        ...     return {"method": "hil_serl", "task": "PickEggplant", "seed": seed, "sr": 0.9, "ir": 0.4,
        ...             "steps": 100, "human_steps": 40, "wall_clock_s": wall, "collection": collection,
        ...             "achieved_utd": 1.0, "config": {}, "commit": "abc"}
        >>> print(format_collection_table([run(0, "sync", 600), run(0, "async", 400)]).splitlines()[3])
        | PickEggplant | async | 2 | 0 | 90 | 90 | 40.0 | 1.00 | 6.7 | 1.50 | abc |
    """
    groups: dict[tuple[str, str], list[Mapping]] = {}
    for r in runs:
        if r.get("method") == method:
            groups.setdefault((r["task"], r.get("collection", "sync")), []).append(r)
    order = {"sync": 0, "async": 1, "ray": 2}
    keys = sorted(groups, key=lambda k: (TASK_ORDER.index(k[0]) if k[0] in TASK_ORDER else 99, order.get(k[1], 9)))
    out = ["| Task | collection | workers | seeds | SR per seed (%) | mean SR (%) | IR pooled (%) | achieved UTD | "
           "wall-clock (min) | speed vs sync | commit |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for task, coll in keys:
        rs = sorted(groups[(task, coll)], key=lambda r: r["seed"])
        wall = float(np.mean([r["wall_clock_s"] for r in rs]))
        sync = groups.get((task, "sync"))
        speed = f"{np.mean([r['wall_clock_s'] for r in sync]) / wall:.2f}" if sync else "–"
        workers = {r.get("config", {}).get("num_workers", 2 if coll != "sync" else 1) for r in rs}
        utd = [r["achieved_utd"] for r in rs if r.get("achieved_utd") is not None]
        ir = (sum(r["human_steps"] for r in rs) / max(sum(r["steps"] for r in rs), 1)
              if all(r.get("human_steps") is not None for r in rs) else float(np.mean([r["ir"] for r in rs])))
        seeds = " ".join(str(r["seed"]) for r in rs)
        srs = " / ".join(f"{100 * r['sr']:.0f}" for r in rs)
        utd_s = f"{np.mean(utd):.2f}" if utd else "–"
        commits = ", ".join(sorted({str(r.get("commit")) for r in rs}))
        out.append(f"| {task} | {coll} | {'/'.join(map(str, sorted(workers)))} | {seeds} | {srs} | "
                   f"{100 * np.mean([r['sr'] for r in rs]):.0f} | {100 * ir:.1f} | {utd_s} | {wall / 60:.1f} | "
                   f"{speed} | {commits} |")
    return "\n".join(out)


def _f(x, fmt: str = ".3f") -> str:
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, fmt)


def format_recovery_tables(records: Sequence[Mapping]) -> str:
    """The recovery tables of ``docs/results/recovery.json``: memory, retrieval audit, FAST / pi_rec, recovery rate.

    Examples:
        >>> print(format_recovery_tables([{"task": "PickEggplant", "candidates": 10, "items": 5, "bins": 10,
        ...     "quota": 12, "span": 8, "delta": 0.4}]).splitlines()[2])
        | PickEggplant | 10 / 11,879 | 5 / 120 | 10 x 12 | 8 | 0.40 |
    """
    recs = sorted(records, key=lambda r: TASK_ORDER.index(r["task"]) if r["task"] in TASK_ORDER else 99)
    if any("variant" in r for r in recs):  # a sweep of training variants on the same memories
        return "\n".join(_sweep_table(recs))
    memory = [r for r in recs if "candidates" in r]  # the memory recipe's fields (shared by a task's heads)
    memory = [r for i, r in enumerate(memory) if r["task"] not in {m["task"] for m in memory[:i]}]
    policy = [r for r in recs if "recovery_rate" in r]  # the recovery recipe's fields
    out: list[str] = []
    if memory:
        out += _memory_tables(memory)
    if policy:
        out += ([""] if out else []) + _policy_table(policy)
    return "\n".join(out)


def _memory_tables(recs: Sequence[Mapping]) -> list[str]:
    from .recovery.mining import PAPER_MEMORY

    out = ["| Task | candidates (ours / paper) | items (ours / paper) | bins x quota | L | delta |",
           "|---|---|---|---|---|---|"]
    for r in recs:
        pm = PAPER_MEMORY.get(r["task"], {})
        out.append(f"| {r['task']} | {r.get('candidates', 0):,} / {pm.get('candidates', 0):,} | "
                   f"{r.get('items', 0)} / {pm.get('items', '–')} | {r.get('bins', '–')} x {r.get('quota', '–')} | "
                   f"{r.get('span', '–')} | {_f(r.get('delta'), '.2f')} |")
    out += ["", "| Task | queries (all steps) | top-1 | lift | trigger-label queries | top-1 | lift | "
                "centered top-1 / lift | paper queries / top-1 / lift |", "|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        c = r.get("centered", {})
        pq = PAPER_RETRIEVAL.get(r["task"])
        paper = f"{pq[0]:,} / {pq[1]:.3f} / {pq[2]:.3f}" if pq else "–"
        out.append(f"| {r['task']} | {r.get('queries', 0):,} | {_f(r.get('top1'))} | {_f(r.get('lift'))} | "
                   f"{r.get('trigger_queries', 0):,} | {_f(r.get('trigger_top1'))} | {_f(r.get('trigger_lift'))} | "
                   f"{_f(c.get('top1'))} / {_f(c.get('lift'))} | {paper} |")
    return out


#: issue 21's offline target: recovery rate >= this share of the expert's, and >= the logged continuation + margin
RECOVERY_TARGET_EXPERT_SHARE, RECOVERY_TARGET_LOGGED_MARGIN = 0.75, 0.15


def recovery_target_met(record: Mapping) -> bool | None:
    """Whether a recovery record meets the offline target (``None`` when a rate is missing).

    Examples:
        >>> recovery_target_met({"recovery_rate": 0.7, "expert_rate": 0.8, "baselines": {"logged": 0.3}})
        True
        >>> recovery_target_met({"recovery_rate": 0.5, "expert_rate": 0.8, "baselines": {"logged": 0.3}})
        False
    """
    rate, expert = record.get("recovery_rate"), record.get("expert_rate")
    logged = (record.get("baselines") or {}).get("logged")
    if rate is None or expert is None or logged is None:
        return None
    return rate >= RECOVERY_TARGET_EXPERT_SHARE * expert and rate >= logged + RECOVERY_TARGET_LOGGED_MARGIN


def _sweep_table(recs: Sequence[Mapping]) -> list[str]:
    """One row per (variant, task): the rates with and without the memory goal against logged and expert."""
    out = ["| variant | Task | head | segments (train) | chunk RMSE (raw) | recovery rate (goal) | / expert | "
           "w/o goal | / expert | logged | expert (privileged) | target met (goal / w/o goal) |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        b = r.get("baselines", {})
        rate, expert, no_goal = r.get("recovery_rate"), r.get("expert_rate"), b.get("no_goal")

        def share(x, expert=expert):
            return f"{x / expert:.2f}" if x is not None and expert else "–"

        met = recovery_target_met(r)
        met_ng = recovery_target_met({**r, "recovery_rate": no_goal})
        flag = {None: "–", True: "yes", False: "no"}
        out.append(f"| {r['variant']} | {r['task']} | {r.get('head', 'fast')} | {r.get('segments_train', '–')} | "
                   f"{_f(r.get('chunk_rmse_raw'))} | **{_f(rate, '.2f')}** | {share(rate)} | {_f(no_goal, '.2f')} | "
                   f"{share(no_goal)} | {_f(b.get('logged'), '.2f')} | {_f(expert, '.2f')} | "
                   f"{flag[met]} / {flag[met_ng]} |")
    return out


def _policy_table(recs: Sequence[Mapping]) -> list[str]:
    heads = {"fast": 0, "l1": 1, "flow": 2}
    recs = sorted(recs, key=lambda r: (TASK_ORDER.index(r["task"]) if r["task"] in TASK_ORDER else 99,
                                       heads.get(r.get("head", "fast"), 9)))
    out = ["| Task | head | FAST RMSE (norm.) | tokens / chunk | pi_rec token acc. | chunk RMSE (raw) | "
           "valid decodes | recovery rate | / expert | zero | logged | w/o goal | expert (privileged) | states | "
           "target met |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in recs:
        b = r.get("baselines", {})
        rate, expert = r.get("recovery_rate"), r.get("expert_rate")
        share = f"{rate / expert:.2f}" if rate is not None and expert else "–"
        met = recovery_target_met(r)
        out.append(f"| {r['task']} | {r.get('head', 'fast')} | {_f(r.get('tokenizer_rmse'), '.4f')} | "
                   f"{_f(r.get('tokens_per_chunk'), '.1f')} | {_f(r.get('token_accuracy'))} | "
                   f"{_f(r.get('chunk_rmse_raw'))} | {_f(r.get('valid_rate'), '.2f')} | "
                   f"**{_f(rate, '.2f')}** | {share} | {_f(b.get('zero'), '.2f')} | {_f(b.get('logged'), '.2f')} | "
                   f"{_f(b.get('no_goal'), '.2f')} | {_f(expert, '.2f')} | {r.get('recovery_states', '–')} | "
                   f"{'–' if met is None else 'yes' if met else 'no'} |")
    return out


# ------------------------------------------------------------------ online agentic methods (issue 13)
#: Table 2 of the paper, online columns (two-task means, PickEggplant + RAMInsertion): variant -> (SR %, IR %)
PAPER_TABLE2_ONLINE: dict[str, tuple[float, float]] = {
    "future": (90, 15.8), "value": (85, 18.7), "tvr": (85, 16.9), "memory_goal": (85, 16.1), "full": (95, 11.1)}
#: Table 2 rows: (label, method, critic variant whose offline Q-loss / F1 the row shows)
TABLE2_ROWS: tuple[tuple[str, str, str, str], ...] = (
    ("w/o Future", "uniintervene_no_future", "future", "future"),
    ("w/o Value", "uniintervene_no_value", "value", "value"),
    ("w/o TVR", "uniintervene_no_tvr", "tvr", "tvr"),
    ("w/o Memory Goal", "uniintervene_no_memory_goal", "full", "memory_goal"),
    ("Full", "uniintervene", "full", "full"),
)
#: the Table 2 tasks
TABLE2_TASKS = ("PickEggplant", "RAMInsertion")


def _pct(x, fmt: str = ".0f") -> str:
    return "--" if x is None else format(100 * x, fmt)


def format_agentic_table(runs: Sequence[Mapping], baseline: str = "hil_serl") -> str:
    """Markdown table of the agentic runs per task beside the baseline: SR alone / with the module, IR, its ratio.

    Columns: seeds, SR of the policy alone, SR with the agentic module on (deployment), IR
    (pooled over seeds), IR / IR(baseline) of the same task, share of steps the recovery ran,
    triggers (chunks) per training episode, and the online recovery rate (chunks after which
    no human took over within 20 steps).

    Examples:
        >>> runs = [{"method": "hil_serl", "task": "PickEggplant", "seed": 0, "sr": 1.0, "ir": 0.4, "steps": 100},
        ...         {"method": "uniintervene", "task": "PickEggplant", "seed": 0, "sr": 1.0, "ir": 0.2, "steps": 100,
        ...          "sr_agentic": 0.9, "agentic_steps": 10, "agentic_chunks": 2, "recovery_rate": 0.5,
        ...          "triggers_per_episode": 1.0}]
        >>> format_agentic_table(runs).splitlines()[3]
        '| PickEggplant | HIL-SERL + UniIntervene | 1* | 100 | 90 | 20.0 | 0.50 | 10.0 | 1.00 | 0.50 |'
    """
    grouped = _group(runs)
    methods = [m for m in _ordered(grouped, METHOD_ORDER) if m != "bc"]
    head = ("| Task | method | seeds | SR (%) | SR with module (%) | IR (%) | IR / IR(HIL-SERL) | agentic steps (%) "
            "| triggers / episode | online recovery rate |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for task in _ordered({t for m in grouped.values() for t in m}, TASK_ORDER):
        base = aggregate_records(grouped.get(baseline, {}).get(task, []))
        for m in methods:
            rs = grouped.get(m, {}).get(task, [])
            if not rs:
                continue
            agg = aggregate_records(rs)
            ratio = agg["ir"] / base["ir"] if base.get("ir") and agg.get("ir") is not None else None
            steps = float(np.sum([r["steps"] for r in rs]))
            agentic = [r for r in rs if r.get("agentic_steps") is not None]
            chunks = sum(r.get("agentic_chunks") or 0 for r in agentic)
            recovered = sum((r.get("recovery_rate") or 0) * (r.get("agentic_chunks") or 0) for r in agentic)
            srs_on = [r["sr_agentic"] for r in rs if r.get("sr_agentic") is not None]
            lines.append("| " + " | ".join([
                task, METHOD_NAMES.get(m, m), f"{agg['seeds']}{'' if agg['seeds'] >= 3 else '*'}", _pct(agg["sr"]),
                _pct(float(np.mean(srs_on))) if srs_on else "--", _pct(agg.get("ir"), ".1f"),
                "--" if ratio is None else f"{ratio:.2f}",
                _pct(sum(r["agentic_steps"] for r in agentic) / steps, ".1f") if agentic else "--",
                f"{np.mean([r.get('triggers_per_episode') or 0 for r in agentic]):.2f}" if agentic else "--",
                f"{recovered / chunks:.2f}" if chunks else "--",
            ]) + " |")
    lines += ["", "SR: 20 held-out episodes after training, the policy alone / with the agentic module on "
                  "(\"at deployment\"); IR: human steps / all steps over the training runs (agentic steps count "
                  "only in the denominator); * fewer than the protocol's 3 seeds."]
    return "\n".join(lines)


def critic_variant_metrics(intervention_root: str, tasks: Sequence[str] = TABLE2_TASKS) -> dict:
    """Validation Q-loss and Int. F1 (chosen score, tau 0.5) of each critic variant, per task.

    Reads ``<intervention_root>/<task>/metrics.json`` (``recipes/train_intervention.py
    --ablation all``); ``recipes/make_table.py --export-critic`` writes the result to
    ``docs/results/critic_variants.json`` so Table 2 is generated from ``docs/results/``.
    """
    import json
    import os

    out: dict = {}
    for task in tasks:
        path = os.path.join(intervention_root, task, "metrics.json")
        if not os.path.isfile(path):
            continue
        with open(path) as f:
            variants = json.load(f).get("variants", {})
        out[task] = {name: {"q_loss": v["val"].get("q_loss"), "f1": v["val"]["scores"][v["chosen_score"]]["f1"],
                            "score": v["chosen_score"]}
                     for name, v in variants.items() if v.get("val")}
    return out


def format_table2(runs: Sequence[Mapping], critic: Mapping, tasks: Sequence[str] = TABLE2_TASKS) -> str:
    """Markdown Table 2 (ablations): Q-loss, Int. F1, SR, IR as two-task means, ours / paper.

    Q-loss and Int. F1 are the critic variant's offline validation numbers (``critic``, from
    :func:`critic_variant_metrics`; "w/o Memory Goal" shares the full critic); SR and IR
    come from the online runs of the row's method (SR: mean over tasks of the seed mean; IR:
    mean over tasks of the pooled IR). The table uses the tasks of ``tasks`` that every row
    with runs has online runs of (all of ``tasks`` when there are none: a cell then averages
    the tasks that have it); the count of tasks and runs behind each row is its last column.

    Examples:
        >>> critic = {"PickEggplant": {"full": {"q_loss": 0.004, "f1": 0.9}}}
        >>> runs = [{"method": "uniintervene", "task": "PickEggplant", "seed": 0, "sr": 1.0, "ir": 0.1, "steps": 10}]
        >>> format_table2(runs, critic).splitlines()[-3]
        '| Full | 0.0040 / 0.004 | 0.900 / 0.882 | 100 / 95 | 10.0 / 11.1 | 1 task(s), 1 run(s) |'
    """
    from .metrics.critic_table import PAPER_TABLE2

    grouped = _group(runs)
    # the tasks every row with runs has online runs of (a row averaged over other tasks would not compare)
    present = [m for _, m, _, _ in TABLE2_ROWS if grouped.get(m)]
    common = [t for t in tasks if present and all(grouped[m].get(t) for m in present)]
    tasks = common or list(tasks)
    head = "| Variant | Q-loss (ours / paper) | Int. F1 (ours / paper) | SR (%) | IR (%) | behind the online cells |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for label, method, variant, paper_key in TABLE2_ROWS:
        q = [critic[t][variant]["q_loss"] for t in tasks if variant in critic.get(t, {})
             and critic[t][variant].get("q_loss") is not None]
        f1 = [critic[t][variant]["f1"] for t in tasks if variant in critic.get(t, {})]
        aggs = [aggregate_records(grouped.get(method, {}).get(t, [])) for t in tasks]
        aggs = [a for a in aggs if a]
        p_q, p_f1 = PAPER_TABLE2.get(variant, (None, None))
        p_sr, p_ir = PAPER_TABLE2_ONLINE[paper_key]
        sr = _pct(float(np.mean([a["sr"] for a in aggs]))) if aggs else "--"
        irs = [a["ir"] for a in aggs if a.get("ir") is not None]
        ir = _pct(float(np.mean(irs)), ".1f") if irs else "--"
        lines.append("| " + " | ".join([
            label,
            f"{_f(float(np.mean(q)) if q else None, '.4f')} / {_f(p_q)}",
            f"{_f(float(np.mean(f1)) if f1 else None)} / {_f(p_f1)}",
            f"{sr} / {p_sr:.0f}", f"{ir} / {p_ir:.1f}",
            f"{len(aggs)} task(s), {sum(a['seeds'] for a in aggs)} run(s)",
        ]) + " |")
    lines += ["", f"Tasks: {' + '.join(tasks)} (the paper's: PickEggplant + RAMInsertion); Q-loss and Int. F1: the critic variant's "
                  "validation Eq. 4 loss and trigger F1 at tau 0.5 (offline, the same for w/o Memory Goal and Full); "
                  "SR / IR: the online runs."]
    return "\n".join(lines)


def format_agentic_diagnosis(rows: Sequence[Mapping]) -> str:
    """Markdown table of ``recipes/diagnose_agentic.py``: where the human steps come from, per method and task.

    Examples:
        >>> row = {"method": "uniintervene", "task": "PickEggplant", "seeds": 1, "steps": 100, "human_steps": 40,
        ...        "takeovers": 4, "after_recovery": 3, "without_recovery": 1, "human_after_recovery": 30,
        ...        "agentic_runs": 5, "aborted": 2, "followed": 1, "held": 2, "unneeded": 1}
        >>> format_agentic_diagnosis([row]).splitlines()[2]
        '| PickEggplant | HIL-SERL + UniIntervene | 1 | 40.0 | 4 | 3 (75%) | 1 | 5 | 2 | 1 | 2 | 1 | -- | -- | -- |'

    A row's ``variant`` (``diagnose_agentic.py --variant``) follows its method's name; the trigger
    delay columns (issue 21 item 4) show ``--`` for rows diagnosed before they existed.
    """
    head = ("| Task | method | seeds | IR (%) | takeovers | after an agentic run | with none before | agentic runs "
            "| aborted by the human | takeover within 20 steps | held | began while progress rose "
            "| memory top-1 held / followed | trigger delay (median steps) | stalls a takeover ended first |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    order = {m: i for i, m in enumerate(METHOD_ORDER)}
    for r in sorted(rows, key=lambda r: (TASK_ORDER.index(r["task"]) if r["task"] in TASK_ORDER else 99,
                                         order.get(r["method"], 99), r["method"], r.get("variant", ""))):
        t = max(r["takeovers"], 1)
        sim = (f"{_f(r.get('similarity_held'))} / {_f(r.get('similarity_followed'))}"
               if r.get("similarity_runs") else "--")
        delay = r.get("trigger_delay_median")
        stalls = r.get("stalls_triggered")
        name = METHOD_NAMES.get(r["method"], r["method"]) + (f" ({r['variant']})" if r.get("variant") else "")
        lines.append("| " + " | ".join([
            r["task"], name, str(r["seeds"]),
            f"{100 * r['human_steps'] / max(r['steps'], 1):.1f}", str(r["takeovers"]),
            f"{r['after_recovery']} ({100 * r['after_recovery'] / t:.0f}%)", str(r["without_recovery"]),
            str(r["agentic_runs"]), str(r["aborted"]), str(r["followed"]), str(r["held"]), str(r["unneeded"]), sim,
            "--" if delay is None else f"{delay:.0f}",
            "--" if stalls is None else f"{r['stalls_missed']} of {stalls + r['stalls_missed']}",
        ]) + " |")
    lines += ["", "Counts over the training episodes of every seed. A takeover is a run of human steps; \"after an "
                  "agentic run\": one ended within 20 steps before it. An agentic run is a stretch of consecutive "
                  "recovery steps (back-to-back chunks form one); \"began while progress rose\": the privileged "
                  "progress rose >= 0.04 over the 8 steps before it."]
    return "\n".join(lines)
