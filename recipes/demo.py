"""Demo: each task's scripted expert on a few seeds, with a rerun recording and snapshots.

Prints a table (task, success rate, mean steps, mean final progress), writes
``outputs/demo/demo.rrd`` (both cameras, the TCP path in 3D, progress over time) and
``outputs/demo/<Task>.png`` (scene and wrist camera at reset, mid-episode and at the end).

    python recipes/demo.py --seeds 3 --out outputs/demo
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import numpy as np  # noqa: E402
import ur7e_envs  # noqa: E402
from PIL import Image  # noqa: E402
from tqdm import tqdm  # noqa: E402

from uniintervene_trl.viz import EpisodeRecorder  # noqa: E402


def run_task(task: str, seeds, recorder: EpisodeRecorder, out_dir: str, image_size: int) -> dict:
    env = ur7e_envs.make(task, obs_mode="state", image_size=image_size)
    base = env.unwrapped
    results, snapshots = [], []
    for seed in seeds:
        _, info = env.reset(seed=seed)
        prefix = f"{task}/seed_{seed}"
        step, done = 0, False
        while True:
            cams = base.render_cameras()
            if seed == seeds[0]:
                snapshots.append(np.concatenate([cams["pixels_scene"], cams["pixels_wrist"]], axis=1))
            recorder.log_step(prefix, step, images={"scene": cams["pixels_scene"], "wrist": cams["pixels_wrist"]},
                              tcp_pos=base.controller.tcp_pos, scalars={"progress": info["progress"]})
            if done:
                break
            _, _, terminated, truncated, info = env.step(base.expert_action())
            step += 1
            done = terminated or truncated
        recorder.end_episode(prefix)
        results.append((bool(info["success"]), step, float(info["progress"])))
    env.close()
    if snapshots:
        rows = [snapshots[0], snapshots[len(snapshots) // 2], snapshots[-1]]
        Image.fromarray(np.concatenate(rows, axis=0)).save(os.path.join(out_dir, f"{task}.png"))
    ok = [r for r in results if r[0]]
    return {
        "success_rate": len(ok) / len(results),
        "mean_steps": float(np.mean([r[1] for r in ok])) if ok else float("nan"),
        "mean_progress": float(np.mean([r[2] for r in results])),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=list(ur7e_envs.TASKS))
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--out", default="outputs/demo")
    args = p.parse_args()
    os.makedirs(args.out, exist_ok=True)
    recorder = EpisodeRecorder(os.path.join(args.out, "demo.rrd"), application_id="uniintervene_demo")
    rows = {}
    for task in tqdm(args.task, desc="tasks"):
        rows[task] = run_task(task, list(range(args.seeds)), recorder, args.out, args.image_size)
    recorder.close()
    print(f"\n{'task':<16}{'success':>9}{'mean steps':>12}{'mean progress':>15}")
    for task, r in rows.items():
        print(f"{task:<16}{r['success_rate']:>9.0%}{r['mean_steps']:>12.1f}{r['mean_progress']:>15.2f}")
    print(f"\nrecording: {os.path.join(args.out, 'demo.rrd')}  (open with: rerun {os.path.join(args.out, 'demo.rrd')})")
    print(f"snapshots: {os.path.join(args.out, '<Task>.png')}")


if __name__ == "__main__":
    main()
