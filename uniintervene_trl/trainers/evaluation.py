"""Held-out evaluation of a policy: success rate and the failed episodes' progress, without takeovers."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .._keys import EVAL_SEED_BASE
from ..envs import gym_env_of, make_env

__all__ = ["evaluate_policy", "rendered_rollout"]


def evaluate_policy(actor, task: str, obs_mode: str = "state", episodes: int = 20, seed_offset: int = EVAL_SEED_BASE,
                    image_size: int = 128, deterministic: bool = True, env_kwargs: dict | None = None,
                    transforms: list | None = None, on_episode: Callable[..., Any] | None = None,
                    record_episodes: int = 0) -> dict[str, float]:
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

    Args:
        on_episode: called as ``on_episode(i, trajectory, cameras, env)`` after each of the first
            ``record_episodes`` episodes: ``trajectory`` the ``[T]`` rollout, ``cameras`` camera
            name -> ``[T+1, H, W, 3]`` frames of ``o_0 .. o_T`` rendered from the simulator
            (whatever the observation mode), ``env`` the env at the episode's last state; e.g.
            to write rerun views (:class:`~uniintervene_trl.viz.EpisodeViews`).
        record_episodes: how many episodes ``on_episode`` sees (and get rendered).
    """
    env = make_env(task, obs_mode, image_size=image_size, operator=False, transforms=transforms or [],
                   **(env_kwargs or {}))
    successes, lengths, best, final = [], [], [], []
    chunks, agent_steps = 0, 0
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    try:
        for i in range(episodes):
            env.set_seed(seed_offset + i)
            record = on_episode is not None and i < record_episodes
            with torch.no_grad(), set_exploration_type(exploration):
                if record:
                    td, cameras = rendered_rollout(env, actor)
                    on_episode(i, td, cameras, env)
                else:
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


def rendered_rollout(env, policy, max_steps: int = 10_000) -> tuple[Any, dict[str, np.ndarray]]:
    """One episode of ``env.rollout`` with both cameras rendered from the simulator at every state.

    Works in every observation mode (the frames are rendered beside the observations).

    Args:
        env: a task env (:func:`~uniintervene_trl.envs.make_env`), seeded as wanted.
        policy: the policy (a TensorDict module or callable).
        max_steps: step limit of the rollout.

    Returns:
        ``(trajectory, cameras)``: the ``[T]`` rollout and camera name (``scene``, ``wrist``) ->
        ``[T+1, H, W, 3]`` frames of ``o_0 .. o_T``.

    Examples:
        >>> env = make_env("RAMInsertion"); _ = env.set_seed(0)
        >>> td, cams = rendered_rollout(env, lambda td: td.set("action", env.action_spec.zero()), max_steps=3)
        >>> td.shape[0], sorted(cams), cams["scene"].shape[0]
        (3, ['scene', 'wrist'], 4)
        >>> env.close()
    """
    base = gym_env_of(env).unwrapped
    frames: list[dict[str, np.ndarray]] = []
    td = env.reset()
    frames.append(base.render_cameras())
    td = env.rollout(max_steps, policy, break_when_any_done=True, auto_reset=False, tensordict=td,
                     callback=lambda _env, _td: frames.append(base.render_cameras()))
    if len(frames) == td.shape[-1]:  # the rollout stops before its callback on its last step
        frames.append(base.render_cameras())
    if len(frames) != td.shape[-1] + 1:
        raise RuntimeError(f"rendered {len(frames)} frames for a {td.shape[-1]}-step rollout")
    names = frames[0].keys()
    return td, {k.removeprefix("pixels_"): np.stack([f[k] for f in frames]) for k in names}
