"""Measure operator-assisted episodes: a policy acts, the simulated operator takes over.

For each task and seed it runs one episode of ``OperatorWrapper(task env)`` with the chosen
policy (the scripted expert, zero actions, or actions uniform in ``[-1, 1]^7`` seeded by the
episode seed) and reports success rate, IR (operator steps / all steps), mean steps and,
for failed episodes, how they ended (the task's flags at the last step, the operator phase,
the number of takeovers and the step of the first unsafe step)::

    python recipes/operator_eval.py --policy random --seeds 20
    python recipes/operator_eval.py --task WipeWhiteboard FoldTowel --policy random expert zero --seeds 20 --verbose
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.operator import HUMAN, OperatorConfig, OperatorPhase, OperatorWrapper  # noqa: E402

POLICIES = ("expert", "zero", "random")
#: info keys kept in the record of a failed episode (whichever the task reports)
_FLAG_KEYS = (
    "unsafe", "sim_error", "failure", "over_force", "max_force", "cleared_fraction", "eraser_held",
    "towel_dragged", "flat_error", "corner_error", "mirror_error", "grasped", "module_dropped",
    "latched", "near_miss", "misaligned",
)


def run_operator_episode(env: OperatorWrapper, seed: int, policy: str) -> dict:
    """One operator-assisted episode; returns its record (success, steps, IR, how it ended)."""
    rng = np.random.default_rng([int(seed), 7919])
    _, info = env.reset(seed=int(seed))
    steps = human = 0
    first_unsafe = None
    terminated = truncated = False
    reasons: list[str] = []
    while not (terminated or truncated):
        if policy == "expert":
            action = env.unwrapped.expert_action()
        elif policy == "zero":
            action = np.zeros(7)
        else:
            action = rng.uniform(-1.0, 1.0, 7)
        was_intervening = env.operator.intervening
        _, _, terminated, truncated, info = env.step(action)
        steps += 1
        human += int(info["intervener"] == HUMAN)
        if env.operator.intervening and not was_intervening:
            reasons.append(env.operator.reason)
        if info.get("unsafe") and first_unsafe is None:
            first_unsafe = steps
    record = {
        "seed": int(seed),
        "success": bool(info["success"]),
        "steps": steps,
        "human_steps": human,
        "takeovers": int(info["operator_takeovers"]),
        "takeover_reasons": reasons,
        "final_progress": round(float(info["progress"]), 3),
        "terminated": bool(terminated),
        "operator_phase": OperatorPhase(int(info["operator_phase"])).name,
        "first_unsafe_step": first_unsafe,
    }
    record.update({k: (round(float(v), 4) if isinstance(v, float) else v) for k, v in info.items()
                   if k in _FLAG_KEYS})
    return record


def summarize_operator(records: list[dict]) -> dict:
    """Success rate, IR (operator steps over all steps), mean steps, failed seeds."""
    steps = sum(r["steps"] for r in records)
    return {
        "episodes": len(records),
        "success_rate": float(np.mean([r["success"] for r in records])),
        "ir": sum(r["human_steps"] for r in records) / max(steps, 1),
        "mean_steps": float(np.mean([r["steps"] for r in records])),
        "failed_seeds": [r["seed"] for r in records if not r["success"]],
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=ur7e_envs.TASKS, nargs="+", default=list(ur7e_envs.TASKS))
    p.add_argument("--policy", choices=POLICIES, nargs="+", default=["random"])
    p.add_argument("--seeds", type=int, default=20, help="number of seeds (offset .. offset + N - 1)")
    p.add_argument("--seed-offset", type=int, default=0)
    p.add_argument("--env-kwargs", default="{}", help="task constructor arguments as JSON")
    p.add_argument("--operator", default="{}", help="OperatorConfig overrides as JSON (default: the defaults)")
    p.add_argument("--verbose", action="store_true", help="print the record of every failed episode")
    p.add_argument("--out", default=None, help="write summaries and records as JSON here")
    args = p.parse_args()
    kwargs = json.loads(args.env_kwargs)
    config = OperatorConfig(**json.loads(args.operator))
    results: dict = {}
    for task in args.task:
        env = OperatorWrapper(ur7e_envs.make(task, **kwargs), config)
        try:
            for policy in args.policy:
                seeds = range(args.seed_offset, args.seed_offset + args.seeds)
                records = [run_operator_episode(env, s, policy) for s in seeds]
                summary = summarize_operator(records)
                results[f"{task}/{policy}"] = {"summary": summary, "records": records}
                print(task, policy, json.dumps(summary), flush=True)
                if args.verbose:
                    for r in records:
                        if not r["success"]:
                            print("   ", json.dumps(r), flush=True)
        finally:
            env.close()
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
