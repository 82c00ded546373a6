"""Evaluate a trained run's actor: SR over N held-out episodes, deterministic, no takeovers.

    python recipes/evaluate.py runs/hil_serl/PickEggplant/seed_0 --episodes 20

Read-only: the run folder is not modified.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from uniintervene_trl.trainers import CheckpointError, evaluate_policy, load_actor  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=20)
    args = p.parse_args()
    try:
        actor, cfg = load_actor(args.run_dir)
    except CheckpointError as e:
        raise SystemExit(str(e)) from None
    res = evaluate_policy(actor, cfg.task, cfg.obs_mode, args.episodes, image_size=cfg.image_size,
                          env_kwargs=cfg.env_kwargs)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
