"""Behaviour-cloning baseline (the paper's pi0.5-SFT row) on the 20 demos, then evaluation.

    python recipes/collect_demos.py --task PickEggplant
    python recipes/train_bc.py --task PickEggplant --demos runs/demos --out runs/bc

Writes ``<out>/<task>/seed_<s>/results.json`` with the SR over 20 held-out episodes.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
import ur7e_envs  # noqa: E402

from uniintervene_trl.data import load_demo_dataset  # noqa: E402
from uniintervene_trl.envs import make_env  # noqa: E402
from uniintervene_trl.modules import make_sac_modules, obs_keys_for  # noqa: E402
from uniintervene_trl.objectives import BCConfig, train_bc  # noqa: E402
from uniintervene_trl.trainers import evaluate_policy  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=list(ur7e_envs.TASKS))
    p.add_argument("--demos", default="runs/demos")
    p.add_argument("--out", default="runs/bc")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--obs-mode", default="state")
    args = p.parse_args()
    torch.set_num_threads(1)
    for task in args.task:
        demos = load_demo_dataset(os.path.join(args.demos, task), obs_keys_for(args.obs_mode))
        env = make_env(task, args.obs_mode)
        spec, dim = env.action_spec, env.observation_spec["observation"].shape[-1]
        env.close()
        for seed in args.seeds:
            torch.manual_seed(seed)
            actor, _ = make_sac_modules(spec, dim, args.obs_mode)
            curve = train_bc(actor, demos, BCConfig(steps=args.steps, seed=seed))
            res = evaluate_policy(actor, task, args.obs_mode, args.eval_episodes)
            out = os.path.join(args.out, task, f"seed_{seed}")
            os.makedirs(out, exist_ok=True)
            torch.save(actor.state_dict(), os.path.join(out, "actor.pt"))
            summary = {"task": task, "method": "bc", "seed": seed, "final_eval": res, "ir": None,
                       "bc_loss": curve, "demo_transitions": int(demos.shape[0])}
            with open(os.path.join(out, "results.json"), "w") as f:
                json.dump(summary, f, indent=2)
            print(f"{task} seed {seed}: SR {res['success_rate']:.0%}  (final BC loss {curve[-1]:.3f})")


if __name__ == "__main__":
    main()
