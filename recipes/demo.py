"""Demo: the whole UniIntervene pipeline at small scale on PickEggplant, with a recording of it at work.

    python recipes/demo.py                       # what `make demo` runs (~6 CPU minutes)
    python recipes/demo.py --experts --seeds 3   # the scripted experts of every task instead

Runs ``recipes/run_pipeline.py --scale small --seeds 0 --methods hil_serl uniintervene`` into
``--out`` (default ``outputs/demo``, its own artifact root, apart from ``runs/``; re-running
resumes / skips the finished stages), prints the HIL-SERL vs UniIntervene SR / IR table, then
re-runs one training episode of the trained UniIntervene policy in the sim (the simulated human
and the agentic intervention on, the run's next training-episode seed) and writes

* ``<out>/demo.rrd``: both cameras, the TCP path in 3D, the value, the intervention score, the
  intervener timeline (0 policy / 1 agentic / 2 human) and the retrieved goal's memory index
  (-1: none) on the ``step`` timeline (open with ``rerun <out>/demo.rrd``);
* ``<out>/value_trigger.png``: the value and the intervention score over that episode, the
  agentic chunks and the human steps shaded.

``--experts``: the former showcase, each task's scripted expert on ``--seeds`` seeds, with a
table (task, success rate, mean steps, mean final progress), ``<out>/demo.rrd`` and
``<out>/<Task>.png`` (scene and wrist camera at reset, mid-episode and at the end);
``--seeds`` implies it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import numpy as np  # noqa: E402
import ur7e_envs  # noqa: E402
from PIL import Image  # noqa: E402
from tqdm import tqdm  # noqa: E402

from uniintervene_trl.viz import EpisodeRecorder, plot_value_trigger  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
INTERVENERS = {0: "policy", 1: "agentic", 2: "human"}


# ------------------------------------------------------------------ the expert showcase (--experts)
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


def experts(args: argparse.Namespace) -> None:
    os.makedirs(args.out, exist_ok=True)
    recorder = EpisodeRecorder(os.path.join(args.out, "demo.rrd"), application_id="uniintervene_demo")
    rows = {}
    for task in tqdm(args.task or list(ur7e_envs.TASKS), desc="tasks"):
        rows[task] = run_task(task, list(range(args.seeds or 3)), recorder, args.out, args.image_size)
    recorder.close()
    print(f"\n{'task':<16}{'success':>9}{'mean steps':>12}{'mean progress':>15}")
    for task, r in rows.items():
        print(f"{task:<16}{r['success_rate']:>9.0%}{r['mean_steps']:>12.1f}{r['mean_progress']:>15.2f}")
    print(f"\nrecording: {os.path.join(args.out, 'demo.rrd')}  (open with: rerun {os.path.join(args.out, 'demo.rrd')})")
    print(f"snapshots: {os.path.join(args.out, '<Task>.png')}")


# ------------------------------------------------------------------ the pipeline demo (default)
def write_episode(frames: list[dict], out_dir: str, prefix: str, threshold: float = 0.5) -> tuple[str, str]:
    """Write one agentic episode to ``<out_dir>/demo.rrd`` and ``<out_dir>/value_trigger.png``.

    Args:
        frames: per step a dict with ``images`` (name -> HxWx3 uint8, may be empty), ``tcp``
            (xyz), ``value``, ``score`` (NaN: not scored), ``intervener`` (0 / 1 / 2),
            ``goal_index`` (-1: none) and ``progress``.
        out_dir: output folder.
        prefix: the rerun entity prefix (e.g. ``PickEggplant/uniintervene``).
        threshold: ``tau_int`` drawn in the PNG.

    Returns:
        ``(rrd path, png path)``.
    """
    os.makedirs(out_dir, exist_ok=True)
    rrd, png = os.path.join(out_dir, "demo.rrd"), os.path.join(out_dir, "value_trigger.png")
    recorder = EpisodeRecorder(rrd, application_id="uniintervene_demo")
    for step, fr in enumerate(frames):
        scalars = {"value": fr["value"], "intervener": fr["intervener"], "goal_index": fr["goal_index"],
                   "progress": fr["progress"]}
        if np.isfinite(fr["score"]):
            scalars["intervention_score"] = fr["score"]
        recorder.log_step(prefix, step, images=fr.get("images") or None, tcp_pos=fr["tcp"], scalars=scalars)
    recorder.end_episode(prefix)
    recorder.close()
    plot_value_trigger(np.array([f["value"] for f in frames]), np.array([f["score"] for f in frames]),
                       np.array([f["intervener"] for f in frames]), png, threshold=threshold,
                       title=f"{prefix}: value and intervention score (orange: agentic chunks, red: human)")
    return rrd, png


def replay_episode(run_dir: str, root: str, image_size: int = 128) -> tuple[list[dict], float]:
    """One training-like episode of the run's latest policy, agentic module and simulated human on.

    Returns the frames of :func:`write_episode` and the trigger threshold.
    """
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp
    from ur7e_envs.operator import OperatorConfig

    from uniintervene_trl._keys import GOAL_INDEX_KEY, INTERVENER_KEY
    from uniintervene_trl.envs import gym_env_of, make_env
    from uniintervene_trl.trainers import load_actor
    from uniintervene_trl.trainers.methods import agentic_config_for, build_agentic_intervention
    from uniintervene_trl.transforms.agentic import INTERVENTION_SCORE_KEY, VALUE_KEY

    actor, cfg = load_actor(run_dir)
    acfg = agentic_config_for(cfg.method, {**(cfg.agentic or {}), "root": root})
    agentic = build_agentic_intervention(cfg.task, acfg, cfg.obs_mode)
    with open(os.path.join(run_dir, "results.json")) as f:
        next_episode = json.load(f)["episodes"]
    env = make_env(cfg.task, cfg.obs_mode, image_size=cfg.image_size, operator=OperatorConfig(**cfg.operator),
                   episode_seeding=(cfg.seed, next_episode), transforms=[agentic], **cfg.env_kwargs)
    base = gym_env_of(env).unwrapped

    def frame(td, nxt) -> dict:
        cams = base.render_cameras()
        images = {k.removeprefix("pixels_"): v for k, v in cams.items()}

        def get(key, default):
            return float(nxt.get(key).reshape(-1)[0]) if key in nxt.keys(True, True) else default

        return {"images": images, "tcp": np.asarray(base.controller.tcp_pos, dtype=np.float32).copy(),
                "value": get(VALUE_KEY, float("nan")), "score": get(INTERVENTION_SCORE_KEY, float("nan")),
                "intervener": int(get(INTERVENER_KEY, 0)), "goal_index": int(get(GOAL_INDEX_KEY, -1)),
                "progress": get("progress", float("nan"))}

    frames = []
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = env.reset()
        frames.append(frame(td, td))
        for _ in tqdm(range(10_000), desc="replay episode", leave=False):
            td = env.step(actor(td))
            nxt = td.get("next")
            frames.append(frame(td, nxt))
            if bool(nxt.get("done").any()):
                break
            td = step_mdp(td)
    env.close()
    return frames, acfg.threshold


def pipeline(args: argparse.Namespace) -> None:
    task = (args.task or ["PickEggplant"])[0]
    cmd = [sys.executable, os.path.join(HERE, "run_pipeline.py"), "--task", task, "--seeds", "0",
           "--root", args.out, "--scale", args.scale, "--methods", "hil_serl", "uniintervene"]
    print("$", " ".join(cmd[1:]), flush=True)
    subprocess.run(cmd, check=True)
    run_dir = os.path.join(args.out, "uniintervene", task, "seed_0")
    frames, threshold = replay_episode(run_dir, args.out, args.image_size)
    rrd, png = write_episode(frames, args.out, f"{task}/uniintervene", threshold)
    who = np.array([f["intervener"] for f in frames[1:]])
    print(f"\nreplayed one UniIntervene training episode: {len(who)} steps, "
          + ", ".join(f"{INTERVENERS[k]} {int((who == k).sum())}" for k in INTERVENERS)
          + f", final progress {frames[-1]['progress']:.2f}")
    print(f"recording: {rrd}  (open with: rerun {rrd})")
    print(f"value / trigger plot: {png}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--experts", action="store_true", help="the scripted-expert showcase instead of the pipeline")
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=None,
                   help="pipeline: the task (default PickEggplant); --experts: the tasks (default all)")
    p.add_argument("--seeds", type=int, default=None, help="--experts: seeds per task (default 3; implies --experts)")
    p.add_argument("--scale", default="small", choices=["tiny", "small", "paper"],
                   help="pipeline scale (recipes/run_pipeline.py)")
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--out", default="outputs/demo")
    args = p.parse_args()
    if args.experts or args.seeds is not None:
        experts(args)
    else:
        pipeline(args)


if __name__ == "__main__":
    main()
