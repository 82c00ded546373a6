"""EpisodeSeeding: episode k of a run is a pure function of (run seed, k), with strides for workers."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.wrappers import EpisodeSeeding, episode_seed  # noqa: E402


def _first_states(env, n):
    return [env.reset()[0]["state"].copy() for _ in range(n)]


def test_strided_workers_cover_the_single_env_episodes():
    single = _first_states(EpisodeSeeding(ur7e_envs.make("Reach"), base_seed=3), 4)
    w0 = EpisodeSeeding(ur7e_envs.make("Reach"), base_seed=3, start_episode=0, stride=2)
    w1 = EpisodeSeeding(ur7e_envs.make("Reach"), base_seed=3, start_episode=1, stride=2)
    a, b = _first_states(w0, 2), _first_states(w1, 2)
    for got, want in zip([a[0], b[0], a[1], b[1]], single):
        np.testing.assert_array_equal(got, want)
    assert w0.episode == 4 and w1.episode == 5
    # and the reset info names the seed actually used
    env = EpisodeSeeding(ur7e_envs.make("Reach"), base_seed=3, start_episode=5, stride=2)
    assert env.reset(seed=123)[1]["episode_seed"] == episode_seed(3, 5)


def test_stride_must_be_positive():
    with pytest.raises(ValueError, match="stride"):
        EpisodeSeeding(ur7e_envs.make("Reach"), stride=0)
