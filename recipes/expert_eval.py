"""Measure a task's scripted expert over many seeds.

    python recipes/expert_eval.py --task PickEggplant --seeds 100
    python recipes/expert_eval.py --task WipeWhiteboard --seeds 50 --action-noise 0 0.1 0.2 0.3

``--action-noise`` runs the expert with Gaussian noise of each standard deviation on its actions
(clipped to the action bounds, the pose limits still on): how much slack the success rule leaves
a policy near the expert.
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
    p.add_argument("--action-noise", type=float, nargs="+", default=[0.0],
                   help="std of Gaussian noise on the expert's actions, one summary per value (default 0)")
    p.add_argument("--out", default=None, help="write the summaries as JSON here")
    args = p.parse_args()
    results = {}
    seeds = range(args.seed_offset, args.seed_offset + args.seeds)
    for task in args.task:
        for noise in args.action_noise:
            summary = summarize(run_expert(task, seeds, action_noise=noise))
            key = task if noise == 0 and len(args.action_noise) == 1 else f"{task}@noise={noise:g}"
            results[key] = {**summary, "action_noise": noise}
            print(key, json.dumps(results[key]))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
