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


def test_progress_shaping_telescopes_to_the_sparse_return_minus_the_start_potential():
    """Potential-based shaping: sum_t gamma^t r'_t = sum_t gamma^t r_t - Phi(s_0) on a whole episode."""
    from ur7e_envs.wrappers import ProgressShapedReward

    gamma, weight = 0.9, 2.0
    env = ProgressShapedReward(ur7e_envs.make("Reach"), gamma=gamma, weight=weight)
    _, info = env.reset(seed=3)
    phi0 = weight * info["progress"]
    shaped, sparse, t, done = 0.0, 0.0, 0, False
    while not done:
        _, r, terminated, truncated, info = env.step(env.unwrapped.expert_action())
        shaped += gamma**t * r
        sparse += gamma**t * float(info["success"])
        t += 1
        done = terminated or truncated
    assert terminated and shaped == pytest.approx(sparse - phi0, abs=1e-9)
    with pytest.raises(ValueError, match="gamma"):
        ProgressShapedReward(ur7e_envs.make("Reach"), gamma=0.0)
