"""HIL training run(s): HIL-SERL (SAC + simulated human takeovers) and the method registry.

    python recipes/collect_demos.py --task PickEggplant
    python recipes/train_hil.py --task PickEggplant --method hil_serl --seeds 0 1 2 --steps 30000

Each run writes ``<out>/<method>/<task>/seed_<s>/``: ``config.json``, CSV logs, the episode log
(``episodes/``, the prior-rollouts dataset), ``checkpoints/latest`` and ``results.json``.
``--resume`` continues interrupted runs from their latest checkpoint.

``--num-workers N`` collects with a TorchRL ``MultiSyncCollector`` over N env processes
(``--worker-frames`` steps each per round, then the learner steps and a weight sync); the
default, 1, collects in this process and is exactly resumable.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import ur7e_envs  # noqa: E402

from uniintervene_trl.objectives import SACConfig  # noqa: E402
from uniintervene_trl.trainers import METHODS, HILConfig, HILTrainer  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=list(ur7e_envs.TASKS))
    p.add_argument("--method", default="hil_serl", choices=sorted(METHODS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--utd", type=float, default=1.0)
    p.add_argument("--cta-ratio", type=int, default=2)
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--demos", default="runs/demos", help="folder with one demo sub-folder per task ('' for none)")
    p.add_argument("--obs-mode", default="state", choices=["state", "pixels", "state+pixels"])
    p.add_argument("--eval-every", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--checkpoint-every", type=int, default=5000)
    p.add_argument("--out", default="runs")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--env-kwargs", default="{}", help='task constructor arguments as JSON, e.g. \'{"allow_release": false}\'')
    p.add_argument("--num-workers", type=int, default=1, help="collector processes (MultiSyncCollector if > 1)")
    p.add_argument("--worker-frames", type=int, default=HILConfig.worker_frames,
                   help="env steps per worker per collection round (--num-workers > 1)")
    args = p.parse_args()
    for task in args.task:
        for seed in args.seeds:
            demo = os.path.join(args.demos, task) if args.demos else None
            cfg = HILConfig(task=task, method=args.method, obs_mode=args.obs_mode, seed=seed, total_steps=args.steps,
                            utd=args.utd, demo_path=demo, eval_every=args.eval_every,
                            eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every,
                            sac=SACConfig(cta_ratio=args.cta_ratio, batch_size=args.batch_size),
                            env_kwargs=json.loads(args.env_kwargs), num_workers=args.num_workers,
                            worker_frames=args.worker_frames)
            run_dir = os.path.join(args.out, args.method, task, f"seed_{seed}")
            summary = HILTrainer(cfg, run_dir, resume=args.resume).train()
            print(f"{task} seed {seed}: SR {summary['final_eval']['success_rate']:.0%}  IR {summary['ir']:.1%}  "
                  f"IR by thirds {[round(x, 3) for x in summary['ir_thirds']]}")


if __name__ == "__main__":
    main()
