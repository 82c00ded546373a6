"""Tests of the PickEggplant task: scene, reset, success / failure flags, progress, expert."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.base import PROPRIO_DIM  # noqa: E402
from ur7e_envs.evaluation import run_episode  # noqa: E402
from ur7e_envs.tasks.pick_eggplant import (  # noqa: E402
    DISPLACEMENT_LIMIT,
    DISTRACTOR_POOL,
    LIFT_SUCCESS,
    MAX_DISTRACTORS,
    PickEggplantEnv,
)


@pytest.fixture(scope="module")
def env():
    e = ur7e_envs.make("PickEggplant")
    yield e
    e.close()


def _expert_until(env, cond, limit=80):
    u = env.unwrapped
    info = {}
    for _ in range(limit):
        _, _, term, trunc, info = env.step(u.expert_action())
        if cond(info) or term or trunc:
            break
    return info


def test_registry_and_spaces(env):
    u = env.unwrapped
    assert isinstance(u, PickEggplantEnv)
    assert env.spec.max_episode_steps == u.horizon == ur7e_envs.TASK_CLASSES["PickEggplant"][1]
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (PROPRIO_DIM + u.task_feature_dim,)
    assert env.observation_space.contains(obs)
    assert u.instruction and info["instruction"] == u.instruction
    for key in (
        "grasped",
        "lift",
        "distractor_displaced",
        "eggplant_dropped",
        "max_distractor_displacement",
    ):
        assert key in info
    assert 0.0 <= info["progress"] <= 1.0 and not info["success"]


def test_reset_randomization(env):
    u = env.unwrapped

    def snapshot(seed):
        obs, _ = env.reset(seed=seed)
        return obs["state"].copy(), u.data.qpos.copy(), u._active.copy()

    a, b, c = snapshot(3), snapshot(3), snapshot(4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    assert not np.allclose(a[0], c[0])
    counts = set()
    for seed in range(12):
        env.reset(seed=seed)
        n = len(u._active)
        counts.add(n)
        egg = u.eggplant_pos
        assert 0.35 < egg[0] < 0.61 and abs(egg[1]) < 0.19
        pos = u.distractor_positions
        # no overlaps: every distractor clear of the eggplant centre and of the others
        for i, k in enumerate(u._active):
            assert np.linalg.norm(pos[i, :2] - egg[:2]) > DISTRACTOR_POOL[k].radius + 0.08
            for j in range(i):
                gap = np.linalg.norm(pos[i, :2] - pos[j, :2])
                assert gap > DISTRACTOR_POOL[k].radius + DISTRACTOR_POOL[u._active[j]].radius
        # the unused pool members are parked: invisible and non-colliding
        parked = np.setdiff1d(np.arange(len(DISTRACTOR_POOL)), u._active)
        geoms = u._dis_geoms[parked]
        assert np.all(u.model.geom_contype[geoms] == 0) and np.all(u.model.geom_rgba[geoms, 3] == 0)
        # features: the distractor mask marks the used slots
        feat = u._task_features()
        mask = feat[5 : 5 + 4 * MAX_DISTRACTORS].reshape(MAX_DISTRACTORS, 4)[:, 3]
        np.testing.assert_array_equal(mask, [1.0] * n + [0.0] * (MAX_DISTRACTORS - n))
    assert counts == {3, 4}


def test_expert_succeeds_and_progress_rises(env):
    for seed in range(4):
        st = run_episode(env, seed)
        assert st.success, f"seed {seed}"
        assert not st.sim_error
        assert st.max_stall < 20
        assert st.max_drop <= 0.1
        assert st.steps < env.unwrapped.horizon
        p = np.asarray(st.progress)
        assert p[-1] > 0.95 and p[0] < 0.05


def test_zero_action_stalls(env):
    _, info = env.reset(seed=1)
    p0 = info["progress"]
    for _ in range(25):
        _, _, _, _, info = env.step(np.zeros(7))
    assert abs(info["progress"] - p0) < 1e-3
    assert not info["success"]


def test_success_criterion_and_displacement_flag(env):
    u = env.unwrapped
    env.reset(seed=2)
    info = _expert_until(env, lambda i: i["success"])
    assert info["success"] and info["grasped"] and info["lift"] >= LIFT_SUCCESS
    assert not info["distractor_displaced"] and not info["unsafe"]
    # the same state with a distractor knocked 3 cm away is a failure (and unsafe)
    k = u._active[0]
    pos = u.distractor_positions[0] + np.array([0.03, 0.0, 0.0])
    u.set_free_body_pose(f"distractor{k}", pos)
    mujoco.mj_forward(u.model, u.data)
    st = u._evaluate()
    assert not st.success and st.unsafe
    assert st.flags["distractor_displaced"]
    assert st.flags["max_distractor_displacement"] > DISPLACEMENT_LIMIT


def test_grasp_without_lift_is_not_success(env):
    u = env.unwrapped
    env.reset(seed=5)
    info = _expert_until(env, lambda i: i["grasped"])
    assert info["grasped"] and not info["success"]
    assert info["lift"] < LIFT_SUCCESS
    assert 0.45 < info["progress"] < 0.7
    # open the hand: no longer grasped, progress falls back to the approach term
    c = u.controller
    _, _, _, _, info = env.step(c.delta_action_to(c.tcp_pos, None, -1.0))
    for _ in range(3):
        _, _, _, _, info = env.step(c.delta_action_to(c.tcp_pos, None, -1.0))
    assert not info["grasped"] and info["progress"] < 0.35
    assert not info["eggplant_dropped"]  # it never left the table


def test_drop_flag_and_recovery(env):
    u = env.unwrapped
    env.reset(seed=6)
    info = _expert_until(env, lambda i: i["lift"] > 0.05)
    assert info["grasped"] and not info["eggplant_dropped"]
    c = u.controller
    for _ in range(8):
        _, _, _, _, info = env.step(c.delta_action_to(c.tcp_pos, None, -1.0))
    assert info["eggplant_dropped"] and not info["grasped"]
    # the expert takes over from there and picks it again
    info = _expert_until(env, lambda i: i["success"], limit=80)
    assert info["success"] and not info["eggplant_dropped"]


def test_expert_takeover_after_random_actions(env):
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-1, 1, 7)
        a[2] = rng.uniform(-1.0, 0.2)  # drift down into the clutter
        env.step(a)
    info = _expert_until(env, lambda i: i["success"], limit=70)
    assert info["success"]


def test_expert_replans_for_pushed_eggplant(env):
    """Eggplant pushed next to a distractor: the grasp is shifted / turned to clear it."""
    u = env.unwrapped
    env.reset(seed=0)
    k, q = u._active[0], u.distractor_positions[0]
    ang = 0.7
    e = q[:2] + (DISTRACTOR_POOL[k].radius + 0.022 + 0.01) * np.array(
        [math.cos(ang), math.sin(ang)]
    )
    yaw = ang + math.pi / 2
    u.set_free_body_pose(
        "eggplant", [e[0], e[1], 0.022], [math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]
    )
    mujoco.mj_forward(u.model, u.data)
    axis = u.eggplant_axis[:2]
    offset, dyaw = u._grasp_plan(u.eggplant_pos, axis / np.linalg.norm(axis))
    assert (offset, dyaw) != (0.0, 0.0)
    info = _expert_until(env, lambda i: i["success"], limit=90)
    assert info["success"] and info["max_distractor_displacement"] < DISPLACEMENT_LIMIT
