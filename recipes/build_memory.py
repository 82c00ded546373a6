"""Build a task's recovery memory from V-scored prior rollouts, with its retrieval audit.

    python recipes/build_memory.py --task PickEggplant --rollouts runs/rollouts/PickEggplant \\
        --value runs/value/PickEggplant/value --out runs/memory/PickEggplant

Scores the train-split episodes of the rollouts with the frozen proxy value, mines the candidate
recovery segments (``L``, ``delta`` from the paper per task; ``--delta`` / ``--span`` override
and are recorded), balances ``bins x quota`` items into the memory and saves (``<out>/``):

* ``memory/`` and ``memory_centered/``: the memory with plain and mean-centered keys;
* ``segments_train/``, ``segments_val/``: the recovery policy's BC data, every candidate of the
  train / validation episodes (``recipes/train_recovery.py`` reads them);
* ``audit.json``: candidate counts, bins, and the retrieval audit (queries, top-1, lift) on all
  steps and on the mined trigger-label steps, both key variants.

The memory fields of the task's record in ``docs/results/recovery.json`` are updated.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from uniintervene_trl.data import RolloutDataset  # noqa: E402
from uniintervene_trl.modules.value import load_proxy_value  # noqa: E402
from uniintervene_trl.recovery import (  # noqa: E402
    PAPER_MEMORY,
    build_recovery_memory,
    memory_config_for,
    mine_recovery_segments,
    recovery_segments,
    retrieval_audit,
    score_episodes,
)
from uniintervene_trl.results import DEFAULT_RECOVERY_RESULTS, upsert_recovery_result  # noqa: E402

logger = logging.getLogger("build_memory")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--rollouts", nargs="+", required=True, help="run folders (collect_rollouts / HIL-SERL logs)")
    p.add_argument("--value", required=True, help="proxy-value artifact (recipes/train_value.py)")
    p.add_argument("--out", required=True)
    p.add_argument("--span", type=int, default=None, help="L (default: the paper's for the task)")
    p.add_argument("--delta", type=float, default=None, help="value rise (default: the paper's for the task)")
    p.add_argument("--start-min", type=float, default=None)
    p.add_argument("--goal-min", type=float, default=None)
    p.add_argument("--cap", type=int, default=None, help="items per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default=DEFAULT_RECOVERY_RESULTS, help="recovery results file ('' to skip)")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()

    overrides = {k: v for k, v in {"span": args.span, "delta": args.delta, "start_min": args.start_min,
                                   "goal_min": args.goal_min, "per_episode_cap": args.cap}.items() if v is not None}
    config = memory_config_for(args.task, seed=args.seed, **overrides)
    ds = RolloutDataset(args.rollouts)
    if args.task not in ds.tasks:
        raise SystemExit(f"the rollouts hold tasks {ds.tasks}, not {args.task!r}")
    net, value_cfg = load_proxy_value(args.value)
    instruction = ds.instructions.get(args.task, "")
    train = score_episodes(net, ds, "train")
    val = score_episodes(net, ds, "val")
    os.makedirs(args.out, exist_ok=True)

    audit: dict = {"task": args.task, "config": config.to_dict(), "overrides": overrides,
                   "rollouts": [os.path.normpath(r) for r in args.rollouts], "value": os.path.normpath(args.value),
                   "train_episodes": len(train), "val_episodes": len(val),
                   "train_steps": int(sum(e.length for e in train)), "paper": PAPER_MEMORY.get(args.task)}
    cand = None
    for center in (False, True):
        memory, cand = build_recovery_memory(train, net, config, task=args.task, instruction=instruction,
                                             center=center, candidates=cand)
        name = "memory_centered" if center else "memory"
        memory.save(os.path.join(args.out, name))
        audit[name] = {"items": len(memory), "bins": np.bincount(memory.entries["bin"].numpy(),
                                                                 minlength=config.bins).tolist(),
                       "audit_train": retrieval_audit(memory, train), "audit_val": retrieval_audit(memory, val)}
    audit["candidates"] = len(cand)
    audit["candidate_episodes"] = len(set(cand.episode.tolist()))
    # the counts at other deltas, beside (never instead of) the paper's: how much short sim episodes rise
    audit["candidates_by_delta"] = {str(d): len(mine_recovery_segments([e.values for e in train],
                                                                       memory_config_for(args.task, delta=d)))
                                    for d in (0.2, 0.3, 0.4, 0.5)}
    seg_train = recovery_segments(train, cand)
    seg_val = recovery_segments(val, mine_recovery_segments([e.values for e in val], config))
    for name, seg in (("segments_train", seg_train), ("segments_val", seg_val)):
        seg.memmap(os.path.join(args.out, name))
    audit["segments"] = {"train": seg_train.shape[0], "val": seg_val.shape[0]}
    audit["seconds"] = time.perf_counter() - t0
    with open(os.path.join(args.out, "audit.json"), "w") as f:
        json.dump(audit, f, indent=1)

    plain, centered = audit["memory"], audit["memory_centered"]
    print(f"{args.task}: {len(cand)} candidates ({audit['candidate_episodes']} of {len(train)} episodes; paper "
          f"{(audit['paper'] or {}).get('candidates')}), {plain['items']} items, {seg_train.shape[0]} / "
          f"{seg_val.shape[0]} train / val segments, {audit['seconds']:.0f} s")
    for name, a in (("plain", plain), ("centered", centered)):
        tr = a["audit_train"]
        print(f"  {name:<9} top-1 all {tr['all']['top1']:.3f} lift {tr['all']['lift']:.3f} | trigger steps "
              f"({tr['trigger']['queries']}) top-1 {tr['trigger']['top1']:.3f} lift {tr['trigger']['lift']:.3f}")
    if args.results:
        tr = plain["audit_train"]
        upsert_recovery_result(args.results, args.task, {
            "candidates": len(cand), "items": plain["items"], "bins": config.bins, "quota": config.quota,
            "span": config.span, "delta": config.delta, "memory_overrides": overrides,
            "queries": tr["all"]["queries"], "top1": tr["all"]["top1"], "lift": tr["all"]["lift"],
            "trigger_queries": tr["trigger"]["queries"], "trigger_top1": tr["trigger"]["top1"],
            "trigger_lift": tr["trigger"]["lift"],
            "centered": {"top1": centered["audit_train"]["all"]["top1"], "lift": centered["audit_train"]["all"]["lift"],
                         "trigger_top1": centered["audit_train"]["trigger"]["top1"],
                         "trigger_lift": centered["audit_train"]["trigger"]["lift"]},
            "rollouts": audit["rollouts"], "train_episodes": len(train),
        })


if __name__ == "__main__":
    main()
