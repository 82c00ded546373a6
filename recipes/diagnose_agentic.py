"""Where the human steps of agentic training runs still come from (issue 13, item 6).

    python recipes/diagnose_agentic.py --runs runs --methods hil_serl uniintervene fa_rl \\
        --out docs/results/agentic_diagnosis.json

For every run folder ``<runs>/<method>/<task>/seed_<s>`` with an episode log, splits the
human takeovers into those right after an agentic run (within 20 steps: the recovery did not
hold, or the human aborted it) and those with no agentic run before them (the trigger did
not fire in time), and the agentic runs into aborted / followed by a takeover / held;
``unneeded`` runs began while the privileged progress was rising (the trigger fired on a
productive policy). Item 4 of issue 21: the trigger's delay after the operator's stagnation
clock starts (:func:`~uniintervene_trl.metrics.trigger_delays`; median and mean), the stalls a
takeover ended before any chunk, and the share of agentic runs cut inside the chunk. With ``--memory-similarity`` (UniIntervene methods) the recovery
memory's top-1 cosine at the start of each agentic run is compared between runs that held and
runs a takeover followed ("no memory item near the state"). Per (method, task) the counts are
summed over seeds; the JSON list is what ``recipes/make_table.py`` renders.
"""

from __future__ import annotations

import argparse
import glob
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from uniintervene_trl import Intervener  # noqa: E402
from uniintervene_trl.data.episodes import load_episodes  # noqa: E402
from uniintervene_trl.metrics import (  # noqa: E402
    TAKEOVER_REASONS,
    TASK_ORDER,
    takeover_reasons,
    takeover_sources,
    trigger_delays,
)
from uniintervene_trl.results import atomic_write_text  # noqa: E402


def _memory_similarity(task: str, root: str, episodes, who_key: str = "intervener") -> dict:
    """Mean top-1 cosine of the memory at the start of agentic runs that held vs were followed."""
    from uniintervene_trl.modules.value import load_proxy_value
    from uniintervene_trl.recovery import load_recovery_memory

    value, _ = load_proxy_value(os.path.join(root, "value", task, "value"))
    memory = load_recovery_memory(os.path.join(root, "memory", task, "memory"), value.encoder, task=task)
    held, followed = [], []
    for ep in episodes:
        who = ep[who_key].reshape(-1).numpy()
        starts = [i for i in range(len(who)) if who[i] == 1 and (i == 0 or who[i - 1] != 1)]
        if not starts:
            continue
        td = ep[torch.tensor(starts)].select("observation").clone()
        sim = memory.retrieve(td, write=False).get(("recovery_goal", "similarity")).reshape(-1).tolist()
        for s, c in zip(starts, sim):
            e = s
            while e < len(who) and who[e] == 1:
                e += 1
            (followed if (who[e:e + 20] == 2).any() else held).append(c)
    return {"similarity_held": float(np.mean(held)) if held else None,
            "similarity_followed": float(np.mean(followed)) if followed else None,
            "similarity_runs": len(held) + len(followed)}


def _run_operator(run_dir: str) -> dict | None:
    """The run's ``OperatorConfig`` overrides (its ``config.json``), ``None`` for the defaults."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f).get("operator") or None


def diagnose(run_dirs: list[str], horizon: int = 20) -> dict:
    """Summed :func:`~uniintervene_trl.metrics.takeover_sources` counts over the runs' episodes."""
    total: dict = {}
    episodes_all = []
    delays, missed = [], 0
    for run in run_dirs:
        operator = _run_operator(run)
        for ep in load_episodes(run):
            episodes_all.append(ep)
            who, progress = ep["intervener"].reshape(-1).tolist(), ep["next", "progress"].reshape(-1).tolist()
            c = takeover_sources(who, progress, horizon=horizon)
            for k, v in c.items():
                total[k] = total.get(k, 0) + v
            total["steps"] = total.get("steps", 0) + ep.shape[0]
            total["agentic_steps"] = total.get("agentic_steps", 0) + sum(w == int(Intervener.AGENT) for w in who)
            for k, v in takeover_reasons(who, progress, ep["next", "success"].reshape(-1).tolist(), operator).items():
                total[k] = total.get(k, 0) + v
            d = trigger_delays(who, progress)
            delays += d["delays"]
            missed += d["missed"]
    total["episodes"] = len(episodes_all)
    # item 4 of issue 21: the trigger's delay after the stagnation clock starts, stalls a takeover ended first,
    # and the share of agentic runs a takeover cut inside the chunk
    total["trigger_delay_median"] = float(np.median(delays)) if delays else None
    total["trigger_delay_mean"] = float(np.mean(delays)) if delays else None
    total["stalls_triggered"], total["stalls_missed"] = len(delays), missed
    total["cut_share"] = total["aborted"] / total["agentic_runs"] if total.get("agentic_runs") else None
    return total, episodes_all


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", default="runs")
    p.add_argument("--methods", nargs="+", default=["hil_serl", "uniintervene", "fa_rl"])
    p.add_argument("--tasks", nargs="+", default=list(TASK_ORDER))
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--memory-similarity", action="store_true")
    p.add_argument("--out", default=None, help="JSON list of the per (method, task) diagnoses")
    p.add_argument("--variant", default=None,
                   help="label the rows (e.g. 'operator pauses during chunks'); with --out, rows of the same method, "
                        "task and variant already in the file are replaced, the others kept")
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = []
    for method in args.methods:
        for task in args.tasks:
            dirs = sorted(d for d in glob.glob(os.path.join(args.runs, method, task, "seed_*"))
                          if os.path.exists(os.path.join(d, "results.json")))
            if not dirs:
                continue
            d, episodes = diagnose(dirs, args.horizon)
            row = {"method": method, "task": task, "seeds": len(dirs), **d}
            if args.variant:
                row["variant"] = args.variant
            if args.memory_similarity and method.startswith("uniintervene") and method != "uniintervene_no_memory_goal":
                row.update(_memory_similarity(task, args.runs, episodes))
            rows.append(row)
            reasons = ", ".join(f"{r} {d['human_steps_' + r]}" for r in TAKEOVER_REASONS)
            print(f"{method:28s} {task:15s} IR {d['human_steps'] / d['steps']:.3f}  takeovers {d['takeovers']} "
                  f"(after recovery {d['after_recovery']}, without {d['without_recovery']})  agentic runs "
                  f"{d['agentic_runs']}: aborted {d['aborted']}, followed {d['followed']}, held {d['held']}, "
                  f"unneeded {d['unneeded']}; trigger delay median {d['trigger_delay_median']} "
                  f"({d['stalls_triggered']} stalls, {d['stalls_missed']} ended by a takeover first), cut inside the "
                  f"chunk {d['cut_share'] if d['cut_share'] is None else round(d['cut_share'], 2)}; human steps by "
                  f"reason {reasons}"
                  + (f"  sim held / followed {row.get('similarity_held') or float('nan'):.3f} / "
                     f"{row.get('similarity_followed') or float('nan'):.3f}" if "similarity_runs" in row else ""))
    if args.out:
        if args.variant is not None and os.path.exists(args.out):
            with open(args.out) as f:
                old = json.load(f)
            new = {(r["method"], r["task"], r.get("variant")) for r in rows}
            rows = [r for r in old if (r["method"], r["task"], r.get("variant")) not in new] + rows
        atomic_write_text(args.out, json.dumps(rows, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
