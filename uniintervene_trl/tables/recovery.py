"""Recovery tables: the memory audit, the offline sweep and the recovery policy (``docs/results/recovery.json``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..metrics.protocol import TASK_ORDER

__all__ = ["PAPER_RETRIEVAL", "format_recovery_tables", "recovery_target_met"]

#: paper table "Retrieval audit": queries, mean top-1 cosine, lift (Insertion pools RAM and Tube)
PAPER_RETRIEVAL: dict[str, tuple[int, float, float]] = {
    "PickEggplant": (5580, 0.992, 0.563),
    "TubeInsertion": (14950, 0.992, 0.452),
    "RAMInsertion": (14950, 0.992, 0.452),
    "WipeWhiteboard": (5529, 0.993, 0.365),
    "FoldTowel": (2360, 0.957, 0.339),
}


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
    from ..recovery.mining import PAPER_MEMORY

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
