"""Small Gymnasium wrappers shared by the TorchRL side."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

__all__ = ["EpisodeSeeding", "episode_seed"]


def episode_seed(base_seed: int, episode: int) -> int:
    """The reset seed of episode ``episode`` of a run seeded ``base_seed``."""
    return int(np.random.SeedSequence([int(base_seed), int(episode)]).generate_state(1)[0])


class EpisodeSeeding(gym.Wrapper):
    """Reset episode ``k`` with seed ``episode_seed(base_seed, k)``, whoever calls reset.

    Makes a training run's episodes a pure function of (run seed, episode index), so that a
    run resumed from a checkpoint taken between episodes replays exactly the episodes the
    uninterrupted run would have seen (``start_episode`` = episodes already completed).
    Seeds passed to ``reset`` are ignored.

    Args:
        env: the env to wrap.
        base_seed: the run's seed.
        start_episode: index of the first episode.

    Examples:
        >>> import ur7e_envs
        >>> env = EpisodeSeeding(ur7e_envs.make("Reach"), base_seed=0, start_episode=3)
        >>> o1, _ = env.reset(); o2, _ = EpisodeSeeding(ur7e_envs.make("Reach"), 0, 3).reset(seed=99)
        >>> bool((o1["state"] == o2["state"]).all()), env.episode
        (True, 4)
    """

    def __init__(self, env: gym.Env, base_seed: int = 0, start_episode: int = 0):
        super().__init__(env)
        self.base_seed = int(base_seed)
        self.episode = int(start_episode)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        s = episode_seed(self.base_seed, self.episode)
        self.episode += 1
        obs, info = self.env.reset(seed=s, options=options)
        info = dict(info)
        info["episode_seed"] = s
        return obs, info
