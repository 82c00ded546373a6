"""Synchronous, asynchronous and Ray collection of a HIL-SERL run, side by side in one process.

    python bench/collection.py                   # 5k PickEggplant steps each, UTD 1
    python bench/collection.py --steps 2000 --json

``sync``: the default trainer (collection and learning take turns in this process).
``async``: ``HILConfig.collection="async"`` with ``--workers`` env processes (TorchRL's
``MultiAsyncCollector``) stepping while the learner updates here. ``ray``: the same with
``--workers`` Ray actors (``RayCollector`` on a local 2-CPU Ray cluster; its start is not timed).
All at the same UTD and env-step budget; each reports env steps/s, learner updates/s,
wall-clock and the achieved UTD. The last line is one JSON object (``sync_wall_s``,
``async_wall_s``, ``ray_wall_s``, ``async_speedup`` = sync / async wall-clock,
``ray_speedup``, ``utd``).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")


def run(task: str, steps: int, utd: float, collection: str, workers: int, demos: str | None) -> dict:
    from uniintervene_trl.trainers import HILConfig, HILTrainer

    cfg = HILConfig(task=task, total_steps=steps, utd=utd, collection=collection, num_workers=workers,
                    checkpoint_every=0, eval_episodes=1, progress_bar=False, log_every_episode=False,
                    demo_path=os.path.join(demos, task) if demos else None)
    with tempfile.TemporaryDirectory() as d:
        trainer = HILTrainer(cfg, os.path.join(d, "run"))
        _ = trainer.collector  # workers (and a Ray cluster) started before the clock
        start = time.perf_counter()
        while trainer.env_steps < steps:  # the training loop without the final evaluation
            n = sum(ep.shape[0] for ep in trainer.collect_episodes())
            trainer.learn(int(round(utd * n)))
            if collection != "sync":
                trainer.collector.update_policy_weights_()
        wall = time.perf_counter() - start
        trainer.close()
        return {"collection": collection, "workers": workers, "wall_s": wall, "env_steps": trainer.env_steps,
                "env_steps_per_s": trainer.env_steps / wall, "updates_per_s": trainer.learner.num_updates / wall,
                "achieved_utd": trainer.learner.num_updates / trainer.env_steps}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="PickEggplant")
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument("--utd", type=float, default=1.0)
    p.add_argument("--workers", type=int, default=2, help="env processes of the async run")
    p.add_argument("--demos", default="runs/demos", help="demo folder ('' for none; missing: none)")
    p.add_argument("--json", action="store_true", help="only the JSON line")
    args = p.parse_args()
    demos = args.demos if args.demos and os.path.isdir(os.path.join(args.demos, args.task)) else None
    import torch

    torch.set_num_threads(1)
    rows = [run(args.task, args.steps, args.utd, "sync", 1, demos),
            run(args.task, args.steps, args.utd, "async", args.workers, demos),
            run(args.task, args.steps, args.utd, "ray", args.workers, demos)]
    if not args.json:
        print(f"{args.task}, {args.steps} env steps, UTD {args.utd}, demos: {demos or 'none'}")
        for r in rows:
            print(f"  {r['collection']:5s} x{r['workers']}: {r['wall_s']:6.1f} s  {r['env_steps_per_s']:6.1f} env steps/s  "
                  f"{r['updates_per_s']:6.1f} updates/s  achieved UTD {r['achieved_utd']:.2f}")
    sync, asyn, ray = rows
    print(json.dumps({"task": args.task, "steps": args.steps, "utd": args.utd, "workers": args.workers,
                      "sync_wall_s": round(sync["wall_s"], 2), "async_wall_s": round(asyn["wall_s"], 2),
                      "ray_wall_s": round(ray["wall_s"], 2), "async_speedup": round(sync["wall_s"] / asyn["wall_s"], 3),
                      "ray_speedup": round(sync["wall_s"] / ray["wall_s"], 3),
                      "sync_env_steps_per_s": round(sync["env_steps_per_s"], 1),
                      "async_env_steps_per_s": round(asyn["env_steps_per_s"], 1),
                      "sync_updates_per_s": round(sync["updates_per_s"], 1),
                      "async_updates_per_s": round(asyn["updates_per_s"], 1),
                      "sync_achieved_utd": round(sync["achieved_utd"], 3),
                      "async_achieved_utd": round(asyn["achieved_utd"], 3),
                      "ray_env_steps_per_s": round(ray["env_steps_per_s"], 1),
                      "ray_updates_per_s": round(ray["updates_per_s"], 1),
                      "ray_achieved_utd": round(ray["achieved_utd"], 3)}))


if __name__ == "__main__":
    main()
