"""Measure a task's scripted expert over many seeds.

    python recipes/expert_eval.py --task PickEggplant --seeds 100
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from ur7e_envs import TASKS  # noqa: E402
from ur7e_envs.evaluation import run_expert, summarize  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=TASKS, nargs="+", default=list(TASKS))
    p.add_argument("--seeds", type=int, default=100, help="number of seeds (0..N-1 + offset)")
    p.add_argument("--seed-offset", type=int, default=0)
    p.add_argument("--out", default=None, help="write the summaries as JSON here")
    args = p.parse_args()
    results = {}
    for task in args.task:
        eps = run_expert(task, range(args.seed_offset, args.seed_offset + args.seeds))
        results[task] = summarize(eps)
        print(task, json.dumps(results[task]))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
