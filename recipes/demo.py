"""Demo: the whole UniIntervene pipeline at small scale on PickEggplant, with a recording of it at work.

    python recipes/demo.py                       # what `make demo` runs (~6 CPU minutes)
    python recipes/demo.py --experts --seeds 3   # the scripted experts of every task instead

Runs ``recipes/run_pipeline.py --scale small --seeds 0 --methods hil_serl uniintervene`` into
``--out`` (default ``outputs/demo``, its own artifact root, apart from ``runs/``; re-running
resumes / skips the finished stages), prints the HIL-SERL vs UniIntervene SR / IR table, then
re-runs one training episode of the trained UniIntervene policy in the sim (the simulated human
and the agentic intervention on; the first of the run's next training-episode seeds in which the
trigger fires and a recovery chunk runs, and it prints which and why) and writes

* ``<out>/demo.rrd`` and its blueprint ``<out>/demo.rbl``: the rerun views of
  ``uniintervene_trl.viz.EpisodeViews`` (both cameras, the TCP path with the workspace limits,
  the value / ``s_int`` / ``R_hat`` / risk, who acted as a state timeline, privileged progress, the
  retrieved goals and executed chunks; open with ``rerun <out>/demo.rrd``);
* ``<out>/demo_view.png``: a still of that view rendered headless from the recording;
* ``<out>/value_trigger.png``: the value and the intervention score over that episode, the
  agentic chunks and the human steps shaded.

``--replay RUN_DIR [--root runs]`` skips the pipeline and only replays and records one training
episode of an existing agentic run (e.g. ``runs/uniintervene/PickEggplant/seed_0``; the README's
still of the rerun view comes from there).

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

from uniintervene_trl.viz import (  # noqa: E402
    EpisodeRecorder,
    EpisodeViews,
    WorkspaceLimits,
    episode_frames,
    goal_images_of,
    plot_value_trigger,
)
from uniintervene_trl.viz.snapshot import render_snapshot  # noqa: E402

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
def write_episode(trajectory, cameras: dict, out_dir: str, prefix: str, *, task: str, threshold: float = 0.5,
                  memory=None, limits: WorkspaceLimits | None = None, goal_images=None) -> tuple[str, str, str]:
    """Write one agentic episode: ``demo.rrd`` (+ ``demo.rbl``), ``value_trigger.png`` and ``demo_view.png``.

    Args:
        trajectory: the ``[T]`` rollout (the agentic transform's keys in it).
        cameras: camera name -> ``[T+1, H, W, 3]`` frames (``uniintervene_trl.trainers.rendered_rollout``).
        out_dir: output folder.
        prefix: the rerun entity prefix (e.g. ``PickEggplant/uniintervene``).
        task: the task (its workspace limits are drawn).
        threshold: ``tau_int``.
        memory: the recovery memory the goal indices refer to.
        limits: the episode's workspace / pose limits (default: the task's, from a probe env).
        goal_images: renders the retrieved goals (``uniintervene_trl.viz.GoalImages``).

    Returns:
        ``(rrd path, value / trigger png, still of the rerun view png)``.
    """
    os.makedirs(out_dir, exist_ok=True)
    rrd = os.path.join(out_dir, "demo.rrd")
    png, still = os.path.join(out_dir, "value_trigger.png"), os.path.join(out_dir, "demo_view.png")
    frames = episode_frames(trajectory, cameras)
    views = EpisodeViews.for_task(rrd, task, application_id="uniintervene_demo", memory=memory,
                                  goal_images=goal_images, threshold=threshold)
    views.log_episode(prefix, frames, limits=limits)
    views.close()
    score = frames["intervention_score"]
    plot_value_trigger(frames["value"][:-1], score, frames["intervener"], png, threshold=threshold,
                       title=f"{prefix}: value and intervention score (orange: agentic chunks, red: human)")
    render_snapshot(rrd, still, episode=prefix)
    return rrd, png, still


def replay_episode(run_dir: str, root: str, image_size: int = 128, tries: int = 8):
    """One training-like episode of the run's latest policy, agentic module and simulated human on.

    The episode shows the agentic intervention at work: the run's next training-episode seeds
    are tried in turn (up to ``tries``, without rendering) and the first in which the trigger
    fires and a recovery chunk runs is replayed with the cameras; if none does, the first seed.

    Returns ``(trajectory, cameras, threshold, memory, limits, memory folder, why)`` for
    :func:`write_episode`; ``why`` says which episode was chosen and why.
    """
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    from ur7e_envs.operator import OperatorConfig

    from uniintervene_trl.envs import make_env
    from uniintervene_trl.trainers import load_actor, rendered_rollout
    from uniintervene_trl.trainers.methods import agentic_config_for, build_agentic_intervention

    actor, cfg = load_actor(run_dir)
    acfg = agentic_config_for(cfg.method, {**(cfg.agentic or {}), "root": root})
    agentic = build_agentic_intervention(cfg.task, acfg, cfg.obs_mode, seed=cfg.seed)
    with open(os.path.join(run_dir, "results.json")) as f:
        next_episode = json.load(f)["episodes"]

    def episode_env(index: int):
        return make_env(cfg.task, cfg.obs_mode, image_size=image_size, operator=OperatorConfig(**cfg.operator),
                        episode_seeding=(cfg.seed, index), transforms=[agentic], **cfg.env_kwargs)

    chosen, why = next_episode, f"no chunk ran in the run's next {tries} training episodes: episode {next_episode}"
    for index in range(next_episode, next_episode + tries):
        env = episode_env(index)
        torch.manual_seed(cfg.seed)  # the stochastic actor's draws: the same episode on every replay
        try:
            with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
                td = env.rollout(10_000, actor, break_when_any_done=True)
        finally:
            env.close()
        who = td["next", "intervener"].reshape(-1)
        if bool((who == 1).any()):
            step = int((who == 1).nonzero()[0])
            chosen = index
            why = (f"training episode {index}, the first of the run's next ones in which a chunk runs "
                   f"({index - next_episode} before it had none): the trigger fired at step {step}, "
                   f"{int((who == 1).sum())} agentic steps")
            break
    env = episode_env(chosen)
    torch.manual_seed(cfg.seed)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td, cameras = rendered_rollout(env, actor)
        limits = WorkspaceLimits.of_env(env)
    finally:
        env.close()
    return td, cameras, acfg.threshold, agentic.memory, limits, acfg.path("memory", cfg.task, cfg.seed), why


def pipeline(args: argparse.Namespace) -> None:
    if args.replay:  # an existing run: replay and record only
        run_dir, root = args.replay, args.root
        with open(os.path.join(run_dir, "config.json")) as f:
            task = json.load(f)["task"]
    else:
        task = (args.task or ["PickEggplant"])[0]
        cmd = [sys.executable, os.path.join(HERE, "run_pipeline.py"), "--task", task, "--seeds", "0",
               "--root", args.out, "--scale", args.scale, "--methods", "hil_serl", "uniintervene"]
        print("$", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=True)
        run_dir, root = os.path.join(args.out, "uniintervene", task, "seed_0"), args.out
    td, cameras, threshold, memory, limits, memory_dir, why = replay_episode(run_dir, root, args.image_size)
    rrd, png, still = write_episode(td, cameras, args.out, f"{task}/uniintervene", task=task, threshold=threshold,
                                    memory=memory, limits=limits, goal_images=goal_images_of(memory_dir, memory))
    who = td["next", "intervener"].reshape(-1).numpy()
    print(f"\nreplayed {why}")
    print(f"that episode: {len(who)} steps, "
          + ", ".join(f"{INTERVENERS[k]} {int((who == k).sum())}" for k in INTERVENERS)
          + f", final progress {float(td['next', 'progress'][-1]):.2f}")
    print(f"recording: {rrd}  (open with: rerun {rrd})")
    print(f"value / trigger plot: {png}")
    print(f"still of the rerun view: {still}")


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
    p.add_argument("--replay", default=None, metavar="RUN_DIR",
                   help="skip the pipeline: replay and record one training episode of this agentic run")
    p.add_argument("--root", default="runs", help="with --replay: the artifact root of its agentic components")
    args = p.parse_args()
    if args.experts or args.seeds is not None:
        experts(args)
    else:
        pipeline(args)


if __name__ == "__main__":
    main()
