"""HIL-SERL experiment tables: the lever screening on the failing seeds, levers on more seeds, collection paths."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..metrics.protocol import TASK_ORDER

__all__ = ["SCREENING_SEEDS", "run_levers", "format_screening_table", "format_lever_seeds_table", "format_collection_table",
           "format_expert_noise_table", "format_policy_modes_table"]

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


def format_lever_seeds_table(runs: Sequence[Mapping], method: str = "hil_serl", min_seeds: int = 2) -> str:
    """A lever against the defaults on the same seeds: per task, SR per seed and mean, IR pooled, wall-clock.

    Rows are the (task, lever) pairs run on at least ``min_seeds`` seeds; the defaults are the
    latest default record of each of those seeds. IR is pooled over the seeds (human steps over
    env steps), as Table 1 pools it; wall-clock is the mean minutes per run (each run's own
    conditions: how busy the machine was is not in the record).

    Examples:
        >>> def run(seed, sr, levers):
        ...     return {"method": "hil_serl", "task": "PickEggplant", "seed": seed, "sr": sr, "steps": 100,
        ...             "human_steps": 40, "ir": 0.4, "config": levers, "date": str(seed), "wall_clock_s": 600.0}
        >>> runs = [run(0, 0.5, {}), run(1, 0.1, {}), run(0, 0.9, {"utd": 2.0}), run(1, 0.7, {"utd": 2.0})]
        >>> format_lever_seeds_table(runs).splitlines()[2]
        '| PickEggplant | utd 2.0 | 0, 1 | 50 / 10 (30) | 90 / 70 (80) | 40.0 | 40.0 | 10 / 10 |'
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

    def minutes(rs) -> str:
        walls = [r["wall_clock_s"] for r in rs if r.get("wall_clock_s")]
        return f"{float(np.mean(walls)) / 60:.0f}" if walls else "–"

    out = ["| Task | lever | seeds | defaults SR (%), mean | lever SR (%), mean | defaults IR (%) | lever IR (%) | "
           "wall-clock (min per run, defaults / lever) |",
           "|---|---|---|---|---|---|---|---|"]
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
                   f"{pooled(new)} | {minutes(base)} / {minutes(new)} |")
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


def format_expert_noise_table(summaries: Mapping[str, Mapping]) -> str:
    """The scripted expert's success under Gaussian action noise: one row per task, one column per std.

    ``summaries`` is ``recipes/expert_eval.py --action-noise ... --out FILE``'s output (keys
    ``"<task>@noise=<std>"``, values with ``success_rate``, ``mean_steps``, ``action_noise``).
    Each cell: success rate (%) and, in brackets, the mean steps of the successful episodes.

    Examples:
        >>> s = {"RAMInsertion@noise=0": {"success_rate": 1.0, "mean_steps": 12.1, "action_noise": 0.0, "episodes": 20},
        ...      "RAMInsertion@noise=0.3": {"success_rate": 0.35, "mean_steps": 38.1, "action_noise": 0.3, "episodes": 20}}
        >>> print(format_expert_noise_table(s).splitlines()[2])
        | RAMInsertion | 20 | 100 (12) | 35 (38) |
    """
    rows: dict[str, dict[float, Mapping]] = {}
    for key, summary in summaries.items():
        rows.setdefault(key.split("@")[0], {})[float(summary["action_noise"])] = summary
    stds = sorted({std for r in rows.values() for std in r})
    out = ["| Task | seeds | " + " | ".join(f"noise std {std:g}" for std in stds) + " |",
           "|---|---|" + "---|" * len(stds)]
    for task in sorted(rows, key=lambda t: TASK_ORDER.index(t) if t in TASK_ORDER else 99):
        cells = []
        for std in stds:
            r = rows[task].get(std)
            if r is None:
                cells.append("–")
                continue
            steps = r.get("mean_steps")
            steps = f" ({steps:.0f})" if steps is not None and steps == steps else ""  # NaN: no success
            cells.append(f"{100 * r['success_rate']:.0f}{steps}")
        episodes = {r.get("episodes") for r in rows[task].values()}
        out.append(f"| {task} | {'/'.join(str(e) for e in sorted(episodes, key=str))} | " + " | ".join(cells) + " |")
    return "\n".join(out)


def format_policy_modes_table(diagnoses: Sequence[Mapping]) -> str:
    """The evaluated policy (its mode) against the one the operator watches in training (its samples), per run.

    ``diagnoses`` is ``recipes/diagnose_run.py --rollouts N --json FILE``'s output: per run
    ``task``, ``seed``, ``config`` (its non-default settings), ``sr_mode`` / ``sr_sampled`` and
    ``length_mode`` / ``length_sampled`` on held-out seeds without the operator,
    ``policy_scale`` (the pre-tanh scale per active dimension on the demo states) and
    ``ranking`` (the critic's preference for the expert's action). Rows in task order, then
    settings, then seed.

    Examples:
        >>> d = [{"task": "RAMInsertion", "seed": 1, "config": {}, "sr_mode": 1.0, "sr_sampled": 0.3,
        ...       "length_mode": 16.9, "length_sampled": 89.9, "policy_scale": [0.23, 0.23, 0.44, 0.15], "ranking": 0.68}]
        >>> print(format_policy_modes_table(d).splitlines()[2])
        | RAMInsertion | 1 | defaults | 100 | 30 | 17 | 90 | 0.26 | 68 |
    """
    rows = sorted(diagnoses, key=lambda d: (TASK_ORDER.index(d["task"]) if d["task"] in TASK_ORDER else 99,
                                            run_levers(d), d["seed"]))
    out = ["| Task | seed | settings | SR, mode (%) | SR, sampled (%) | steps, mode | steps, sampled | "
           "policy scale (mean over active dims) | critic ranks the expert's action first (%) |",
           "|---|---|---|---|---|---|---|---|---|"]
    for d in rows:
        out.append(f"| {d['task']} | {d['seed']} | {run_levers(d)} | {100 * d['sr_mode']:.0f} | "
                   f"{100 * d['sr_sampled']:.0f} | {d['length_mode']:.0f} | {d['length_sampled']:.0f} | "
                   f"{float(np.mean(d['policy_scale'])):.2f} | {100 * d['ranking']:.0f} |")
    return "\n".join(out)
