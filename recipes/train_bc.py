"""Behaviour-cloning baseline (the paper's pi0.5-SFT row) on the 20 demos, then evaluation.

    python recipes/collect_demos.py --task PickEggplant
    python recipes/train_bc.py --task PickEggplant --demos runs/demos --out runs/bc

Writes ``<out>/<task>/seed_<s>/results.json`` with the SR over 20 held-out episodes, and appends
each run's record to ``--results`` (default ``docs/results/runs.json``, relative to the working
directory; ``--results ''``: none). A BC record's ``steps`` are its gradient steps
(``"steps_unit": "gradient_steps"``); its IR, IR by thirds and training success are null.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
import ur7e_envs  # noqa: E402

from uniintervene_trl.data import load_demo_dataset  # noqa: E402
from uniintervene_trl.envs import make_env  # noqa: E402
from uniintervene_trl.modules import make_sac_modules, obs_keys_for  # noqa: E402
from uniintervene_trl.objectives import BCConfig, train_bc  # noqa: E402
from uniintervene_trl.results import DEFAULT_RESULTS, append_run, git_commit, run_record  # noqa: E402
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
    p.add_argument("--results", default=DEFAULT_RESULTS,
                   help="JSON list each run appends its record to ('' for none; default %(default)s)")
    args = p.parse_args()
    # the recipe's own settings join BCConfig's in the record's config (defaults: this parser's)
    defaults = {**dataclasses.asdict(BCConfig()), "obs_mode": p.get_default("obs_mode"),
                "eval_episodes": p.get_default("eval_episodes"), "demos": p.get_default("demos")}
    torch.set_num_threads(1)
    for task in args.task:
        demos = load_demo_dataset(os.path.join(args.demos, task), obs_keys_for(args.obs_mode))
        env = make_env(task, args.obs_mode)
        spec, dim = env.action_spec, env.observation_spec["observation"].shape[-1]
        env.close()
        for seed in args.seeds:
            commit, start = git_commit(), time.perf_counter()
            torch.manual_seed(seed)
            actor, _ = make_sac_modules(spec, dim, args.obs_mode)
            cfg = BCConfig(steps=args.steps, seed=seed)
            curve = train_bc(actor, demos, cfg)
            res = evaluate_policy(actor, task, args.obs_mode, args.eval_episodes)
            wall = time.perf_counter() - start
            out = os.path.join(args.out, task, f"seed_{seed}")
            os.makedirs(out, exist_ok=True)
            torch.save(actor.state_dict(), os.path.join(out, "actor.pt"))
            summary = {"task": task, "method": "bc", "seed": seed, "final_eval": res, "ir": None,
                       "bc_loss": curve, "demo_transitions": int(demos.shape[0])}
            with open(os.path.join(out, "results.json"), "w") as f:
                json.dump(summary, f, indent=2)
            print(f"{task} seed {seed}: SR {res['success_rate']:.0%}  (final BC loss {curve[-1]:.3f})")
            if args.results:
                config = {**dataclasses.asdict(cfg), "obs_mode": args.obs_mode, "eval_episodes": args.eval_episodes,
                          "demos": args.demos}
                record = run_record(summary, config=config, default_config=defaults, wall_clock_s=wall,
                                    commit=commit, steps=cfg.steps, steps_unit="gradient_steps", run_dir=out,
                                    demo_transitions=int(demos.shape[0]), final_bc_loss=float(curve[-1]))
                n = append_run(args.results, record)
                print(f"appended run {n} to {args.results}")


if __name__ == "__main__":
    main()
