"""Demonstrations: record the scripted expert's successful episodes, stored like online data.

The paper uses 20 teleoperated demonstrations per task; here the scripted expert plays the
teleoperator (:class:`~uniintervene_trl.collectors.policies.ExpertPolicy`). Demo transitions
have the same keys as online transitions (:mod:`uniintervene_trl.data.episodes` schema) with
``intervener = 2`` (human), and are written as an episode log (``<out_dir>/episodes/...``), so
:func:`~uniintervene_trl.data.demos.load_demo_dataset` and
:func:`~uniintervene_trl.data.episodes.load_episodes` both read them.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase

from .._keys import DEMO_SEED_BASE, INTERVENER_KEY
from ..data.episodes import EpisodeLog
from ..data.replay import HUMAN, tag_transitions
from .policies import ExpertPolicy

__all__ = ["collect_demos"]


def collect_demos(
    task: str,
    num_demos: int = 20,
    out_dir: str | None = None,
    *,
    obs_mode: str = "state",
    image_size: int = 128,
    seed: int = DEMO_SEED_BASE,
    max_attempts: int | None = None,
    obs_keys: Sequence[NestedKey] = ("observation",),
) -> list[TensorDictBase]:
    """Record ``num_demos`` successful expert episodes (failed attempts are skipped).

    Args:
        task: task name.
        num_demos: number of successful demos.
        out_dir: write them as an episode log here (``None``: only return them).
        obs_mode: observation mode.
        image_size: camera resolution.
        seed: reset seed of the first attempt (attempt ``i`` uses ``seed + i``; default
            :data:`~uniintervene_trl._keys.DEMO_SEED_BASE`, disjoint from the evaluation seeds
            ``EVAL_SEED_BASE + i`` and from the training seeds, which are hashed).
        max_attempts: give up after this many attempts (default ``3 * num_demos``).
        obs_keys: observation keys to store.
    """
    from ..envs import make_env, task_instruction

    env = make_env(task, obs_mode, image_size=image_size)
    policy = ExpertPolicy(env)
    log = EpisodeLog(out_dir, obs_keys) if out_dir else None
    demos: list[TensorDictBase] = []
    attempts = max_attempts or 3 * num_demos
    try:
        for i in range(attempts):
            if len(demos) >= num_demos:
                break
            env.set_seed(seed + i)
            with torch.no_grad():
                td = env.rollout(10_000, policy, break_when_any_done=True)
            if not bool(td["next", "success"].any()):
                continue
            td = tag_transitions(td)
            td.set(INTERVENER_KEY, torch.full_like(td[INTERVENER_KEY], HUMAN))
            if log is not None:
                log.append(td, {"episode": len(demos), "seed": seed + i, "task": task, "obs_mode": obs_mode,
                                "instruction": task_instruction(task), "success": True, "demo": True,
                                "human_steps": int(td.shape[0]), "agent_steps": 0})
            demos.append(td)
    finally:
        env.close()
    if len(demos) < num_demos:
        raise RuntimeError(f"only {len(demos)} of {num_demos} demos succeeded in {attempts} attempts")
    return demos
