"""Contract every UR7e task must keep (all ids, all observation modes)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from ur7e_envs.base import OBS_MODES, PROPRIO_DIM  # noqa: E402

ALL_TASKS = (*ur7e_envs.TASKS, "Reach")


@pytest.mark.parametrize("obs_mode", OBS_MODES)
@pytest.mark.parametrize("task", ALL_TASKS)
def test_gymnasium_check_env(task, obs_mode):
    env = ur7e_envs.make(task, obs_mode=obs_mode, image_size=32)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    if obs_mode != "state":
        assert obs["pixels_scene"].shape == (32, 32, 3) and obs["pixels_wrist"].dtype == np.uint8
        assert obs["pixels_scene"].std() > 1.0  # not a blank frame
    if obs_mode == "pixels":
        assert obs["state"].shape == (PROPRIO_DIM,)
    else:
        assert obs["state"].shape == (PROPRIO_DIM + env.unwrapped.task_feature_dim,)
    env.close()


@pytest.mark.parametrize("task", ["PickEggplant", "TubeInsertion", "WipeWhiteboard"])
def test_orientation_features_are_continuous_and_orthonormal(task):
    # the TCP orientation enters as two rotation-matrix columns: a tool pointing down
    # (w ~ 0) made the former w >= 0 quaternion flip sign every few steps
    env = ur7e_envs.make(task)
    obs, _ = env.reset(seed=3)
    feats = [obs["state"][3:9]]
    for _ in range(25):
        obs, *_ = env.step(env.unwrapped.expert_action())
        feats.append(obs["state"][3:9])
    r = np.stack(feats).reshape(-1, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(r, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose((r[:, 0] * r[:, 1]).sum(-1), 0.0, atol=1e-5)
    np.testing.assert_allclose(r[-1].T, env.unwrapped.controller.tcp_mat[:, :2], atol=1e-6)
    assert np.abs(np.diff(r, axis=0)).max() < 0.25  # <= 0.1 rad per step: no jumps
    env.close()


@pytest.mark.parametrize("task", ALL_TASKS)
def test_registration_info_and_horizon(task):
    env = ur7e_envs.make(task)
    spec = gym.spec(ur7e_envs.env_id(task))
    assert spec.max_episode_steps == env.unwrapped.horizon
    _, info = env.reset(seed=0)
    for key in ("success", "progress", "sim_error", "unsafe", "instruction"):
        assert key in info
    assert isinstance(info["instruction"], str) and info["instruction"]
    assert 0.0 <= info["progress"] <= 1.0 and not info["success"]
    _, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert reward in (0.0, 1.0) and terminated == info["success"]


@pytest.mark.parametrize("task", ALL_TASKS)
def test_same_seed_same_trajectory_and_reset_randomization(task):
    def rollout(seed, n=8):
        env = ur7e_envs.make(task, obs_mode="state+pixels", image_size=32)
        rng = np.random.default_rng(123)
        obs, _ = env.reset(seed=seed)
        out = [obs["state"].copy(), obs["pixels_scene"].copy()]
        for _ in range(n):
            obs, *_ = env.step(rng.uniform(-1, 1, 7))
            out += [obs["state"].copy(), obs["pixels_scene"].copy()]
        env.close()
        return out

    a, b, c = rollout(3), rollout(3), rollout(4)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])  # the reset is randomized


@pytest.mark.parametrize("task", ALL_TASKS)
def test_non_finite_action_raises(task):
    env = ur7e_envs.make(task)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"3 \(rx\)"):
        env.step(np.array([0, 0, 0, np.nan, 0, 0, 0]))


@pytest.mark.parametrize("task", ALL_TASKS)
def test_simulation_error_truncates_without_nan(task):
    env = ur7e_envs.make(task)
    obs0, _ = env.reset(seed=0)
    obs1, *_ = env.step(np.zeros(7))
    env.unwrapped.data.qvel[:] = np.nan  # a blown-up simulation
    obs, reward, terminated, truncated, info = env.step(np.zeros(7))
    assert truncated and not terminated and info["sim_error"] and reward == 0.0
    assert np.isfinite(obs["state"]).all()
    np.testing.assert_array_equal(obs["state"], obs1["state"])  # the last valid observation
    obs, info = env.reset(seed=1)  # recovers on reset
    assert np.isfinite(obs["state"]).all() and not info["sim_error"]


def test_upgrade_quaternion_state_matches_the_env():
    from ur7e_envs.base import upgrade_quaternion_state

    env = ur7e_envs.make("TubeInsertion")
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        obs, *_ = env.step(env.unwrapped.expert_action())
    c = env.unwrapped.controller
    q = c.tcp_quat
    for sign in (1.0, -1.0):  # either canonical sign of the former layout
        old = np.concatenate([obs["state"][:3], sign * q, obs["state"][9:]])
        np.testing.assert_allclose(upgrade_quaternion_state(old[None])[0], obs["state"], atol=1e-6)
    with pytest.raises(ValueError, match="former-layout"):
        upgrade_quaternion_state(np.zeros(5))
    env.close()
