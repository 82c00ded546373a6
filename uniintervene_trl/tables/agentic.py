"""Agentic tables: UniIntervene / FA-RL / ablations beside HIL-SERL, Table 2, the diagnosis, variant runs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..metrics.protocol import METHOD_NAMES, TASK_ORDER
from ..results import latest_runs
from .hil_serl import run_levers
from .protocol import METHOD_ORDER, _group, _ordered, aggregate_records, method_label, sac_settings
from .recovery import _f

__all__ = ["PAPER_TABLE2_ONLINE", "TABLE2_ROWS", "TABLE2_TASKS", "format_agentic_table", "format_table2", "format_agentic_diagnosis", "format_variant_runs_table", "format_variant_summary_table", "format_variant_table2",
           "critic_variant_metrics"]


def format_variant_runs_table(variants: Sequence[Mapping], runs: Sequence[Mapping], baseline: str = "hil_serl") -> str:
    """Agentic runs of a variant (another recovery artifact, an operator variant) beside the protocol's rows.

    One row per variant run (its non-default settings in words, :func:`run_levers`), then the
    latest protocol record of the same method, task and seed from ``runs`` and of the baseline
    (HIL-SERL) on that seed: SR (the policy alone), IR, IR / IR(baseline, same seed and SAC
    settings: each row against the baseline run at its own settings, ``--`` where there is none),
    the final SR with the agentic intervention on, triggers per episode and the online recovery rate. The variants are kept in their own results file so they never replace
    the protocol's rows.

    Examples:
        >>> base = {"method": "hil_serl", "task": "PickEggplant", "seed": 0, "sr": 0.9, "ir": 0.4, "config": {}}
        >>> var = {"method": "uniintervene", "task": "PickEggplant", "seed": 0, "sr": 0.8, "ir": 0.3,
        ...        "config": {"operator": {"pause_during_agentic": True}}, "recovery_rate": 0.5,
        ...        "triggers_per_episode": 1.0, "commit": "abc"}
        >>> print("\\n".join(format_variant_runs_table([var], [base]).splitlines()[2:]))
        | PickEggplant | 0 | HIL-SERL: protocol | 90 | 40.0 | 1.00 | -- | -- | -- | -- |
        | PickEggplant | 0 | HIL-SERL + UniIntervene: operator.pause_during_agentic True | 80 | 30.0 | 0.75 | -- | 1.00 | 0.50 | abc |
    """
    latest = {(r["method"], r["task"], r["seed"]): r for r in latest_runs(runs)}
    same = {(r["method"], r["task"], r["seed"], sac_settings(r)): r for r in runs}  # the last one wins
    out = ["| Task | seed | run | SR (%) | IR (%) | IR / IR(HIL-SERL, same seed and SAC settings) | SR with the agent on (%) "
           "| triggers / episode | online recovery rate | commit |", "|---|---|---|---|---|---|---|---|---|---|"]

    def row(r: Mapping, label: str, base: Mapping | None) -> str:
        ratio = r["ir"] / base["ir"] if base and base.get("ir") and r.get("ir") is not None else None
        trig, rec = r.get("triggers_per_episode"), r.get("recovery_rate")
        return "| " + " | ".join([
            r["task"], str(r["seed"]), label, _pct(r.get("sr")), _pct(r.get("ir"), ".1f"),
            "--" if ratio is None else f"{ratio:.2f}", _pct(r.get("sr_agentic")), "--" if trig is None else f"{trig:.2f}",
            "--" if rec is None else f"{rec:.2f}", str(r.get("commit") or "--")]) + " |"

    def order(r: Mapping) -> tuple:
        return TASK_ORDER.index(r["task"]) if r["task"] in TASK_ORDER else 99, r["seed"], r["method"]

    shown: set = set()
    for v in sorted(variants, key=order):
        base = same.get((baseline, v["task"], v["seed"], sac_settings(v)))
        proto = latest.get((v["method"], v["task"], v["seed"]))
        for ref in (base, proto):
            if ref is not None and id(ref) not in shown:
                shown.add(id(ref))  # a protocol row's ratio is against the baseline at ITS SAC settings
                own = same.get((baseline, ref["task"], ref["seed"], sac_settings(ref)))
                out.append(row(ref, f"{method_label(ref['method'], [ref])}: protocol", own))
        out.append(row(v, f"{METHOD_NAMES.get(v['method'], v['method'])}: {run_levers(v)}", base))
    return "\n".join(out)


def format_variant_summary_table(variants: Sequence[Mapping], runs: Sequence[Mapping], baseline: str = "hil_serl",
                                 ir_target: float = 0.6) -> str:
    """The variant runs pooled over seeds: one row per method, task and settings, against the baseline's same seeds.

    Per row: the seeds, SR of the policy alone and with the agent on, the baseline's SR, IR and the baseline's
    IR (per seed, ``a / b / c``, and the mean in brackets; the baseline run of each seed at the row's SAC
    settings, as :func:`format_variant_runs_table` pairs them), the ratio of the mean IRs over the seeds
    that have a baseline run, the share of
    agentic steps, the online recovery rate (chunks no takeover followed) and whether the issue's target
    holds: IR <= ``ir_target`` x the baseline's and SR >= the baseline's (policy alone / with the agent on).

    Examples:
        >>> base = [{"method": "hil_serl", "task": "PickEggplant", "seed": s, "sr": 0.9, "ir": 0.3, "config": {}}
        ...         for s in (0, 1)]
        >>> var = [{"method": "uniintervene", "task": "PickEggplant", "seed": s, "sr": 0.8 + 0.1 * s, "ir": 0.15,
        ...         "sr_agentic": 1.0, "agentic_steps": 30, "steps": 100, "recovery_rate": 0.5,
        ...         "config": {"agentic": {"hold_chunks": 4}}} for s in (0, 1)]
        >>> print(format_variant_summary_table(var, base).splitlines()[-1])
        | PickEggplant | HIL-SERL + UniIntervene: agentic.hold_chunks 4 | 0 / 1 | 80 / 90 (85) | 100 / 100 (100) | 90 / 90 (90) | 15.0 / 15.0 (15.0) | 30.0 / 30.0 (30.0) | 0.50 | 30 | 0.50 | no / yes |
    """
    same = {(r["method"], r["task"], r["seed"], sac_settings(r)): r for r in runs}  # the last one wins
    groups: dict[tuple, list[Mapping]] = {}
    for v in variants:
        groups.setdefault((v["method"], v["task"], run_levers(v)), []).append(v)

    def seeds(xs: Sequence, fmt: str) -> str:
        known = [x for x in xs if x is not None]
        if not known:
            return "--"
        cells = " / ".join("--" if x is None else format(100 * x, fmt) for x in xs)
        return cells if len(xs) == 1 else f"{cells} ({format(100 * float(np.mean(known)), fmt)})"

    def mean(xs: Sequence) -> float | None:
        known = [x for x in xs if x is not None]
        return float(np.mean(known)) if known else None

    out = ["| Task | run | seeds | SR alone (%) | SR with the agent on (%) | HIL-SERL SR, same seeds (%) | IR (%) "
           "| HIL-SERL IR, same seeds (%) | IR / HIL-SERL (means) | agentic steps (%) | online recovery rate "
           f"| target (IR <= {ir_target} x, SR >=): policy alone / agent on |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]

    def order(key: tuple) -> tuple:
        method, task, levers = key
        return TASK_ORDER.index(task) if task in TASK_ORDER else 99, method, levers

    for key in sorted(groups, key=order):
        method, task, levers = key
        rs = sorted(groups[key], key=lambda r: r["seed"])  # one seed may hold several runs: each is a column
        bases = [same.get((baseline, task, r["seed"], sac_settings(r))) for r in rs]
        b_sr, b_ir = [b and b.get("sr") for b in bases], [b and b.get("ir") for b in bases]
        paired = [(r.get("ir"), b) for r, b in zip(rs, b_ir) if b is not None]  # the ratio over paired seeds only
        ir, base_ir = mean([a for a, _ in paired]), mean([b for _, b in paired])
        ratio = ir / base_ir if ir is not None and base_ir else None
        share = mean([r["agentic_steps"] / r["steps"] if r.get("steps") and r.get("agentic_steps") is not None
                      else None for r in rs])
        rec = mean([r.get("recovery_rate") for r in rs])
        met = []
        for sr in (mean([r.get("sr") for r in rs]), mean([r.get("sr_agentic") for r in rs])):
            b = mean(b_sr)
            met.append("--" if None in (sr, b, ratio) else ("yes" if ratio <= ir_target and sr >= b - 1e-9 else "no"))
        out.append("| " + " | ".join([
            task, f"{METHOD_NAMES.get(method, method)}: {levers}", " / ".join(str(r["seed"]) for r in rs),
            seeds([r.get("sr") for r in rs], ".0f"), seeds([r.get("sr_agentic") for r in rs], ".0f"),
            seeds(b_sr, ".0f"), seeds([r.get("ir") for r in rs], ".1f"), seeds(b_ir, ".1f"),
            "--" if ratio is None else f"{ratio:.2f}", "--" if share is None else f"{100 * share:.0f}",
            "--" if rec is None else f"{rec:.2f}", " / ".join(met)]) + " |")
    return "\n".join(out)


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


def _paired_baseline(rs: Sequence[Mapping], pool: Sequence[Mapping], baseline: str) -> list[Mapping]:
    """The latest ``baseline`` record per seed of ``rs``' task that ran the same SAC settings (:func:`sac_settings`)."""
    settings = {sac_settings(r) for r in rs}
    if len(settings) != 1:
        return []
    want, task = settings.pop(), rs[0]["task"]
    return latest_runs([r for r in pool if r["method"] == baseline and r["task"] == task and sac_settings(r) == want])


def format_agentic_table(runs: Sequence[Mapping], baseline: str = "hil_serl",
                         baselines: Sequence[Mapping] | None = None) -> str:
    """Markdown table of the agentic runs per task beside the baseline: SR alone / with the module, IR, its ratio.

    Columns: seeds, SR of the policy alone, SR with the agentic module on (deployment), IR
    (pooled over seeds), IR / IR(baseline) of the same task at the same SAC settings (the latest
    baseline record per seed of ``baselines``, default ``runs``, whose ``sac.*`` settings equal
    the row's: a row run before a SAC default changed is compared with the baseline run then),
    share of steps the recovery ran, triggers (chunks) per training episode, and the online
    recovery rate (chunks after which no human took over within 20 steps). A row whose runs
    share non-default settings names them (:func:`~uniintervene_trl.tables.method_label`).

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
    pool = runs if baselines is None else baselines
    head = ("| Task | method | seeds | SR (%) | SR with module (%) | IR (%) | IR / IR(HIL-SERL, same SAC settings) "
            "| agentic steps (%) "
            "| triggers / episode | online recovery rate |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for task in _ordered({t for m in grouped.values() for t in m}, TASK_ORDER):
        for m in methods:
            rs = grouped.get(m, {}).get(task, [])
            if not rs:
                continue
            agg = aggregate_records(rs)
            base = aggregate_records(_paired_baseline(rs, pool, baseline))
            ratio = agg["ir"] / base["ir"] if base.get("ir") and agg.get("ir") is not None else None
            steps = float(np.sum([r["steps"] for r in rs]))
            agentic = [r for r in rs if r.get("agentic_steps") is not None]
            chunks = sum(r.get("agentic_chunks") or 0 for r in agentic)
            recovered = sum((r.get("recovery_rate") or 0) * (r.get("agentic_chunks") or 0) for r in agentic)
            srs_on = [r["sr_agentic"] for r in rs if r.get("sr_agentic") is not None]
            lines.append("| " + " | ".join([
                task, method_label(m, rs), f"{agg['seeds']}{'' if agg['seeds'] >= 3 else '*'}", _pct(agg["sr"]),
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
    from ..metrics.critic_table import PAPER_TABLE2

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


def format_variant_table2(variants: Sequence[Mapping], critic: Mapping, tasks: Sequence[str] = TABLE2_TASKS) -> str:
    """Table 2 of the variant runs: per settings, the ablations beside the Full rows run at the same settings.

    The variant runs (``docs/results/online_variants.json``) are grouped by their non-default settings
    (:func:`~uniintervene_trl.tables.hil_serl.run_levers`, the method aside); every group holding a run of
    a Table 2 ablation (``uniintervene_no_*``) gets a :func:`format_table2` of its runs, headed by the
    settings, so an ablation is only ever compared with the Full runs of its own trigger, hold and SAC
    settings. Groups without an ablation run get no table.

    Examples:
        >>> critic = {"RAMInsertion": {"full": {"q_loss": 0.006, "f1": 0.91}, "tvr": {"q_loss": 0.006, "f1": 0.6}}}
        >>> runs = [{"method": m, "task": "RAMInsertion", "seed": 0, "sr": 0.5, "ir": 0.2, "steps": 10,
        ...          "config": {"agentic": {"hold_chunks": 4}}} for m in ("uniintervene", "uniintervene_no_tvr")]
        >>> text = format_variant_table2(runs, critic)
        >>> text.splitlines()[0]
        'Settings: agentic.hold_chunks 4.'
        >>> [line.split(" | ")[3] for line in text.splitlines() if line.startswith(("| w/o TVR", "| Full"))]
        ['50 / 85', '50 / 95']
    """
    ablations = {method for _, method, _, _ in TABLE2_ROWS if method != "uniintervene"}
    groups: dict[str, list[Mapping]] = {}
    for v in variants:
        groups.setdefault(run_levers(v), []).append(v)
    blocks = [f"Settings: {levers}.\n\n" + format_table2(rs, critic, tasks)
              for levers, rs in groups.items() if any(r["method"] in ablations for r in rs)]
    return "\n\n".join(blocks) if blocks else "No ablation run among the variant runs yet."


def _reason_shares(r: Mapping) -> str:
    """``stagnation / regression / other`` shares (%) of a diagnosis row's human steps, ``--`` without them."""
    if r.get("human_steps_stagnation") is None:
        return "--"
    steps = {k: r.get(f"human_steps_{k}", 0) for k in ("stagnation", "regression", "unsafe", "unmatched")}
    n = max(sum(steps.values()), 1)
    other = steps["unsafe"] + steps["unmatched"]
    agentic = r.get("human_steps_regression_agentic")
    fall = "" if agentic is None else f" ({100 * agentic / n:.0f})"
    return (f"{100 * steps['stagnation'] / n:.0f} / {100 * steps['regression'] / n:.0f}{fall} / "
            f"{100 * other / n:.0f}")


def format_agentic_diagnosis(rows: Sequence[Mapping]) -> str:
    """Markdown table of ``recipes/diagnose_agentic.py``: where the human steps come from, per method and task.

    Examples:
        >>> row = {"method": "uniintervene", "task": "PickEggplant", "seeds": 1, "steps": 100, "human_steps": 40,
        ...        "takeovers": 4, "after_recovery": 3, "without_recovery": 1, "human_after_recovery": 30,
        ...        "agentic_runs": 5, "aborted": 2, "followed": 1, "held": 2, "unneeded": 1}
        >>> format_agentic_diagnosis([row]).splitlines()[2]
        '| PickEggplant | HIL-SERL + UniIntervene | 1 | 40.0 | -- | 4 | 3 (75%) | 1 | 5 | 2 | 1 | 2 | 1 | -- | -- | -- | -- |'
        >>> format_agentic_diagnosis([{**row, "agentic_steps": 20}]).splitlines()[2].split(" | ")[4]
        '40 / 20 / 40'
        >>> reasons = {"human_steps_stagnation": 10, "human_steps_regression": 28, "human_steps_unsafe": 0,
        ...            "human_steps_unmatched": 2, "human_steps_regression_agentic": 8}
        >>> format_agentic_diagnosis([{**row, **reasons}]).splitlines()[2].split(" | ")[-1]
        '25 / 70 (20) / 5 |'

    A row's ``variant`` (``diagnose_agentic.py --variant``) follows its method's name; the step
    shares (who acted: the policy, the agentic recovery, the human) and the trigger delay columns
    (issue 21 item 4) and the takeover reasons (:func:`~uniintervene_trl.metrics.takeover_reasons`)
    show ``--`` for rows diagnosed before they existed.
    """
    head = ("| Task | method | seeds | IR (%) | steps: policy / agentic / human (%) | takeovers | after an agentic run "
            "| with none before | agentic runs "
            "| aborted by the human | takeover within 20 steps | held | began while progress rose "
            "| memory top-1 held / followed | trigger delay (median steps) | stalls a takeover ended first "
            "| human steps by the operator's reason: stagnation / regression (an agentic step in the fall) / other (%) |")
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
        n, agentic = max(r["steps"], 1), r.get("agentic_steps")
        shares = ("--" if agentic is None else
                  f"{100 * (n - agentic - r['human_steps']) / n:.0f} / {100 * agentic / n:.0f} / {100 * r['human_steps'] / n:.0f}")
        lines.append("| " + " | ".join([
            r["task"], name, str(r["seeds"]),
            f"{100 * r['human_steps'] / n:.1f}", shares, str(r["takeovers"]),
            f"{r['after_recovery']} ({100 * r['after_recovery'] / t:.0f}%)", str(r["without_recovery"]),
            str(r["agentic_runs"]), str(r["aborted"]), str(r["followed"]), str(r["held"]), str(r["unneeded"]), sim,
            "--" if delay is None else f"{delay:.0f}",
            "--" if stalls is None else f"{r['stalls_missed']} of {stalls + r['stalls_missed']}",
            _reason_shares(r),
        ]) + " |")
    lines += ["", "Counts over the training episodes of every seed. A takeover is a run of human steps; \"after an "
                  "agentic run\": one ended within 20 steps before it. An agentic run is a stretch of consecutive "
                  "recovery steps (back-to-back chunks form one); \"began while progress rose\": the privileged "
                  "progress rose >= 0.04 over the 8 steps before it. The operator's reason: its logic replayed on the logged "
                  "progress (stagnation: no rise of 0.04 above the clock's reference for its patience, so a chunk "
                  "that only restores lost progress does not reset it; regression: 0.15 below the episode's best, in brackets those in whose fall from the best an agentic step ran; "
                  "other: a takeover the replay did not take, e.g. an unsafe step)."]
    return "\n".join(lines)
