"""Env throughput per task and observation mode, side by side with the bare physics loop.

For each task and obs mode: env steps/s of ``gym.make(...).step`` driven by the scripted
expert (the expert's own compute is excluded from the timing), and the steps/s of the bare
physics loop of the same model (``mj_step`` with the same substeps, nothing else), measured
in the same run. The bare loop replays the expert episode's recorded mocap targets and
controls from the same initial state, so it integrates the same motions and contacts.
``ratio`` = env time per step / bare time per step (the wrapper overhead; target <= 1.3 in
state mode).

Targets on one core: rigid tasks >= 250 steps/s in state mode and >= 100 with two 128 px
cameras; FoldTowel >= 60 in state mode.

    python bench/env_throughput.py --steps 300
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import mujoco  # noqa: E402
import ur7e_envs  # noqa: E402

TARGETS = {"state": 250.0, "pixels": 100.0, "state+pixels": 100.0}
TOWEL_TARGET = {"state": 60.0}


def env_rate(task: str, obs_mode: str, steps: int, image_size: int) -> tuple[float, list]:
    """Env steps/s; also returns the per-step inputs of the physics (mocap targets, controls,
    active grasp/latch constraints and their anchors, force caps) of the episodes."""
    env = ur7e_envs.make(task, obs_mode=obs_mode, image_size=image_size)
    base = env.unwrapped
    env.reset(seed=0)
    seed, elapsed, record = 0, 0.0, []
    for _ in range(steps):
        a = base.expert_action()
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(a)
        elapsed += time.perf_counter() - t0
        d, m = base.data, base.model
        record.append((seed, d.mocap_pos.copy(), d.mocap_quat.copy(), d.ctrl.copy(), d.eq_active.copy(),
                       m.eq_data.copy(), m.actuator_forcerange.copy()))
        if term or trunc:
            seed += 1
            env.reset(seed=seed)
    env.close()
    return steps / elapsed, record


def bare_rate(task: str, record: list) -> float:
    """mj_step only, replaying the recorded physics inputs from the same resets."""
    env = ur7e_envs.make(task, obs_mode="state")
    base = env.unwrapped
    m, d = base.model, base.data
    n = base.control.substeps
    elapsed, current = 0.0, None
    for seed, mpos, mquat, ctrl, eq_active, eq_data, forcerange in record:
        if seed != current:
            env.reset(seed=seed)
            current = seed
        d.mocap_pos[:] = mpos
        d.mocap_quat[:] = mquat
        d.ctrl[:] = ctrl
        d.eq_active[:] = eq_active
        m.eq_data[:] = eq_data
        m.actuator_forcerange[:] = forcerange
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, nstep=n)
        elapsed += time.perf_counter() - t0
    env.close()
    return len(record) / elapsed


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=list(ur7e_envs.TASKS))
    p.add_argument("--mode", nargs="+", default=["state", "pixels", "state+pixels"])
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--json", default=None, help="also write the rows as JSON here")
    args = p.parse_args()
    rows = []
    print(f"{'task':<16}{'mode':<14}{'env steps/s':>12}{'bare steps/s':>14}{'ratio':>8}{'target':>8}  ok")
    for task in args.task:
        bare = None
        for mode in args.mode:
            rate, record = env_rate(task, mode, args.steps, args.image_size)
            if bare is None:  # measured right after the first mode, on its episodes
                bare = bare_rate(task, record)
            target = (TOWEL_TARGET if task == "FoldTowel" else TARGETS).get(mode)
            ok = "-" if target is None else ("yes" if rate >= target else "NO")
            rows.append({"task": task, "mode": mode, "env_steps_per_s": rate, "bare_steps_per_s": bare,
                         "ratio": bare / rate, "target": target})
            tgt = f"{target:.0f}" if target else "-"
            print(f"{task:<16}{mode:<14}{rate:>12.0f}{bare:>14.0f}{bare / rate:>8.2f}{tgt:>8}  {ok}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)


if __name__ == "__main__":
    main()
