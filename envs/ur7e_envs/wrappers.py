"""Small Gymnasium wrappers shared by the TorchRL side."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

__all__ = ["EpisodeSeeding", "ProgressShapedReward", "episode_seed"]


def episode_seed(base_seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of a run seeded ``base_seed``."""
    return int(np.random.SeedSequence([int(base_seed), int(episode)]).generate_state(1)[0])


class EpisodeSeeding(gym.Wrapper):
    """Reset episode ``k`` with seed ``episode_seed(base_seed, k)``, whoever calls reset.

    Makes a training run's episodes a pure function of (run seed, episode index), so that a
    run resumed from a checkpoint taken between episodes replays exactly the episodes the
    uninterrupted run would have seen (``start_episode`` = episodes already completed).
    Seeds passed to ``reset`` are ignored.

    With ``stride > 1`` the env runs every ``stride``-th episode index (``start_episode``,
    ``start_episode + stride``, ...): ``stride`` collector workers started at ``0 ..
    stride - 1`` share one run's episode indices without repeating a seed.

    Args:
        env: the env to wrap.
        base_seed: the run's seed.
        start_episode: index of the first episode.
        stride: step between the episode indices this env runs (>= 1).

    Examples:
        >>> import ur7e_envs
        >>> env = EpisodeSeeding(ur7e_envs.make("Reach"), base_seed=0, start_episode=3)
        >>> o1, _ = env.reset(); o2, _ = EpisodeSeeding(ur7e_envs.make("Reach"), 0, 3).reset(seed=99)
        >>> bool((o1["state"] == o2["state"]).all()), env.episode
        (True, 4)
    """

    def __init__(self, env: gym.Env, base_seed: int = 0, start_episode: int = 0, stride: int = 1):
        super().__init__(env)
        if int(stride) < 1:
            raise ValueError(f"EpisodeSeeding stride must be >= 1, got {stride}")
        self.base_seed = int(base_seed)
        self.episode = int(start_episode)
        self.stride = int(stride)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        s = episode_seed(self.base_seed, self.episode)
        self.episode += self.stride
        obs, info = self.env.reset(seed=s, options=options)
        info = dict(info)
        info["episode_seed"] = s
        return obs, info


class ProgressShapedReward(gym.Wrapper):
    """Add potential-based shaping with the task's privileged progress to the sparse reward (a diagnostic).

    ``r' = r + gamma * Phi(s') - Phi(s)`` with ``Phi(s) = weight * progress(s)`` and ``Phi = 0`` at a
    terminal state (Ng, Harada & Russell 1999): the optimal policy of the shaped task is the
    sparse task's, while every step that raises progress is rewarded at once. Progress is
    privileged (the operator's and the evaluation's signal, not an observation), so this is a
    diagnostic of whether a task's sparse, long-horizon reward is what stops a learner, not the
    paper's reward (a success classifier).

    Args:
        env: the env to wrap (its ``info["progress"]`` is read at reset and every step).
        gamma: the learner's discount.
        weight: the potential's scale (``Phi = weight * progress``).

    Examples:
        >>> import ur7e_envs
        >>> env = ProgressShapedReward(ur7e_envs.make("Reach"), gamma=0.97, weight=1.0)
        >>> _ = env.reset(seed=0)
        >>> _, r, *_ = env.step(env.unwrapped.expert_action())
        >>> r > 0  # the expert's first step raises progress
        True
    """

    def __init__(self, env: gym.Env, gamma: float, weight: float = 1.0):
        super().__init__(env)
        if not 0 < gamma <= 1:
            raise ValueError(f"ProgressShapedReward gamma must be in (0, 1], got {gamma}")
        self.gamma, self.weight = float(gamma), float(weight)
        self._phi = 0.0

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._phi = self.weight * float(info["progress"])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi = 0.0 if terminated else self.weight * float(info["progress"])
        reward = float(reward) + self.gamma * phi - self._phi
        self._phi = phi
        return obs, reward, terminated, truncated, info
