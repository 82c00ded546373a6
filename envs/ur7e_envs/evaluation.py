"""Run the scripted experts (or any policy) over seeds and summarize the episodes."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from .types import INTERVENER_KEY, Intervener

__all__ = ["EpisodeStats", "run_episode", "run_expert", "summarize"]


@dataclass
class EpisodeStats:
    """Outcome of one episode.

    Args:
        seed: reset seed.
        success: the episode ended in success.
        steps: number of steps taken.
        final_progress: privileged progress at the last step.
        max_stall: longest window (steps) in which progress rose by less than
            ``stall_delta`` (see :func:`run_episode`).
        max_drop: largest drop of progress below its running maximum.
        sim_error: the episode was truncated by a simulation error.
        interventions: operator takeover steps (0 without the operator wrapper).
        progress: the per-step progress curve.
    """

    seed: int
    success: bool
    steps: int
    final_progress: float
    max_stall: int
    max_drop: float
    sim_error: bool
    interventions: int
    progress: list[float]

    def as_dict(self) -> dict:
        return asdict(self)


def run_episode(
    env, seed: int, policy: Callable | None = None, *, stall_delta: float = 0.02
) -> EpisodeStats:
    """Roll out one episode of ``env`` (a Gymnasium env, possibly wrapped).

    Args:
        env: the environment.
        seed: reset seed.
        policy: ``obs -> action``; ``None`` runs ``env.unwrapped.expert_action()``.
        stall_delta: the progress rise that ends a stall window.
    """
    obs, info = env.reset(seed=seed)
    progress = [info["progress"]]
    success, sim_error, steps, interventions = False, False, 0, 0
    while True:
        action = env.unwrapped.expert_action() if policy is None else policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        progress.append(info["progress"])
        interventions += int(info.get(INTERVENER_KEY, Intervener.POLICY) == Intervener.HUMAN)
        success = success or bool(info["success"])
        sim_error = sim_error or bool(info.get("sim_error", False))
        if terminated or truncated:
            break
    p = np.asarray(progress)
    # longest stretch during which progress did not exceed its level at the start + delta
    max_stall, start = 0, 0
    for t in range(1, len(p)):
        if p[t] >= p[start] + stall_delta or p[t] >= 1.0:
            start = t
        elif not success or t < len(p) - 1:
            max_stall = max(max_stall, t - start)
    max_drop = float(np.max(np.maximum.accumulate(p) - p))
    return EpisodeStats(seed, success, steps, float(p[-1]), max_stall, max_drop, sim_error,
                        interventions, p.tolist())


def run_expert(task: str, seeds, *, obs_mode: str = "state", action_noise: float = 0.0,
               **env_kwargs) -> list[EpisodeStats]:
    """Run the task's scripted expert on each seed (Gymnasium id registered by ur7e_envs).

    Args:
        task: the task name.
        seeds: reset seeds, one episode each.
        obs_mode: observation mode.
        action_noise: standard deviation of Gaussian noise added to every expert action (the
            result clipped to the action bounds; the env's pose limits still apply), drawn from
            a generator seeded with the episode's seed: how much slack the task's success
            leaves a policy that is close to the expert but not exact. 0: the expert itself.
        **env_kwargs: passed to :func:`ur7e_envs.make`.
    """
    import ur7e_envs

    if action_noise < 0:
        raise ValueError(f"action_noise must be >= 0, got {action_noise}")
    env = ur7e_envs.make(task, obs_mode=obs_mode, **env_kwargs)
    low, high = env.action_space.low, env.action_space.high

    def noisy(rng):
        def policy(obs):
            a = env.unwrapped.expert_action()
            return np.clip(a + rng.normal(0.0, action_noise, size=a.shape), low, high).astype(a.dtype)
        return policy

    try:
        return [run_episode(env, int(s), noisy(np.random.default_rng(int(s))) if action_noise else None)
                for s in seeds]
    finally:
        env.close()


def summarize(episodes: list[EpisodeStats]) -> dict:
    """Success rate, mean steps (successful episodes), mean final progress, worst stall."""
    ok = [e for e in episodes if e.success]
    return {
        "episodes": len(episodes),
        "success_rate": len(ok) / max(len(episodes), 1),
        "mean_steps": float(np.mean([e.steps for e in ok])) if ok else float("nan"),
        "mean_final_progress": float(np.mean([e.final_progress for e in episodes])),
        "max_stall": max((e.max_stall for e in episodes), default=0),
        "max_drop": max((e.max_drop for e in episodes), default=0.0),
        "sim_errors": sum(e.sim_error for e in episodes),
        "failed_seeds": [e.seed for e in episodes if not e.success],
    }
