"""Held-out evaluation of a policy: success rate and the failed episodes' progress, without takeovers."""

from __future__ import annotations

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .._keys import EVAL_SEED_BASE
from ..envs import make_env

__all__ = ["evaluate_policy"]


def evaluate_policy(actor, task: str, obs_mode: str = "state", episodes: int = 20, seed_offset: int = EVAL_SEED_BASE,
                    image_size: int = 128, deterministic: bool = True, env_kwargs: dict | None = None,
                    transforms: list | None = None) -> dict[str, float]:
    """Success rate of a policy over ``episodes`` held-out seeds, without any takeover.

    Seeds ``seed_offset + i`` (default :data:`~uniintervene_trl._keys.EVAL_SEED_BASE`) are never
    used for training (training seeds are hashed from the run seed and episode index). The actor acts deterministically (its mode) by default.

    Returns:
        ``success_rate``, ``mean_length``, ``episodes``, and the privileged task progress of the
        failed episodes (``failed_max_progress``: mean of each episode's best progress;
        ``failed_final_progress``: mean progress at the last step; ``None`` if none failed), which
        tells a near miss from a policy that never starts the task. With ``transforms`` (e.g.
        an :class:`~uniintervene_trl.transforms.AgenticIntervention`, the policy "at
        deployment") also ``agentic_chunks`` (chunks per episode) and ``agentic_steps`` (share
        of steps the recovery ran).
    """
    env = make_env(task, obs_mode, image_size=image_size, operator=False, transforms=transforms or [],
                   **(env_kwargs or {}))
    successes, lengths, best, final = [], [], [], []
    chunks, agent_steps = 0, 0
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    try:
        for i in range(episodes):
            env.set_seed(seed_offset + i)
            with torch.no_grad(), set_exploration_type(exploration):
                td = env.rollout(10_000, actor, break_when_any_done=True)
            successes.append(bool(td["next", "success"].any()))
            lengths.append(td.shape[-1])
            if ("next", "agentic_fired") in td.keys(True, True):
                chunks += int(td["next", "agentic_fired"].sum())
                agent_steps += int((td["next", "intervener"] == 1).sum())
            progress = td["next", "progress"].reshape(-1)
            if not successes[-1]:
                best.append(float(progress.max()))
                final.append(float(progress[-1]))
    finally:
        env.close()
    res = {"success_rate": float(np.mean(successes)), "mean_length": float(np.mean(lengths)),
           "episodes": episodes,
           "failed_max_progress": float(np.mean(best)) if best else None,
           "failed_final_progress": float(np.mean(final)) if final else None}
    if transforms:
        res["agentic_chunks"] = chunks / episodes
        res["agentic_steps"] = agent_steps / max(sum(lengths), 1)
    return res
