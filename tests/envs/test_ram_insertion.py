"""Tests of the RAMInsertion task: scene, reset, force-capped near miss, latch, flags, expert."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.base import (
    PROPRIO_DIM,  # noqa: E402
    top_down_mat,  # noqa: E402
)
from ur7e_envs.evaluation import run_episode  # noqa: E402
from ur7e_envs.tasks.ram_insertion import (  # noqa: E402
    FORCE_CAP,
    FORCE_LIMIT,
    LATCH_TRAVEL,
    MODULE_HALF,
    PRESS_CAP,
    WALL_TOP,
    RAMInsertionEnv,
)

FLAGS = ("latched", "near_miss", "misaligned", "module_dropped", "plunger_travel", "contact_force")


@pytest.fixture(scope="module")
def env():
    e = ur7e_envs.make("RAMInsertion")
    yield e
    e.close()


@pytest.fixture(scope="module")
def release_env():
    """RAMInsertion whose gripper can let go of the module (the default keeps it closed)."""
    e = ur7e_envs.make("RAMInsertion", allow_release=True)
    yield e
    e.close()


def _step(env, action):
    return env.step(np.asarray(action, dtype=np.float64))


def _weak_expert(env, steps=40, z_floor=-0.45):
    """The expert with its downward push limited to ``z_floor`` (normal force cap)."""
    u = env.unwrapped
    info = {}
    for _ in range(steps):
        a = u.expert_action()
        a[2] = max(a[2], z_floor)
        _, _, term, trunc, info = _step(env, a)
        assert not (term or trunc)
    return info


def _expert(env, limit=60):
    u = env.unwrapped
    info, n = {}, 0
    while n < limit:
        _, _, term, trunc, info = _step(env, u.expert_action())
        n += 1
        if term or trunc:
            break
    return info, n


def test_registry_spaces_and_info(env):
    u = env.unwrapped
    assert isinstance(u, RAMInsertionEnv)
    assert env.spec.max_episode_steps == u.horizon == ur7e_envs.TASK_CLASSES["RAMInsertion"][1]
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (PROPRIO_DIM + u.task_feature_dim,)
    assert env.observation_space.contains(obs)
    assert info["instruction"] == u.instruction and "RAM" in u.instruction
    for key in FLAGS:
        assert key in info
    assert isinstance(info["plunger_travel"], float) and isinstance(info["near_miss"], bool)
    assert 0.0 <= info["progress"] < 0.2 and not info["success"] and not info["unsafe"]
    assert u.eq_is_active("grasp") and not u.eq_is_active("seat")
    # the module hangs in the closed hand, 5 cm above the slot, within +-2 cm of it (HIL-SERL's reset)
    g = u._geometry()
    assert g["bottom"][2] - WALL_TOP == pytest.approx(0.05, abs=2e-3)
    assert math.hypot(*g["bottom"][:2]) <= 0.02 * math.sqrt(2) + 2e-3
    assert u.controller.gripper_width == pytest.approx(2 * MODULE_HALF[1], abs=2e-4)


def test_reset_randomization_and_determinism(env):
    u = env.unwrapped
    states, slots = [], []
    for seed in (0, 1, 0):
        obs, _ = env.reset(seed=seed)
        states.append(obs["state"].copy())
        slots.append((u.data.xpos[u._slot_bid].copy(), u._slot_yaw))
    np.testing.assert_array_equal(states[0], states[2])
    assert slots[0][1] == slots[2][1]
    assert np.linalg.norm(slots[0][0] - slots[1][0]) > 1e-3
    assert not np.allclose(states[0], states[1])
    # same seed, same actions -> same trajectory
    trajs = []
    for _ in range(2):
        env.reset(seed=3)
        rng = np.random.default_rng(0)
        for _ in range(5):
            a = rng.uniform(-1, 1, 7)
            a[6] = 1.0
            obs, *_ = _step(env, a)
        trajs.append(obs["state"])
    np.testing.assert_array_equal(trajs[0], trajs[1])


@pytest.mark.parametrize("seed", range(5))
def test_expert_succeeds_with_rising_progress(env, seed):
    ep = run_episode(env, seed)
    assert ep.success and not ep.sim_error
    assert ep.steps < 40
    assert ep.max_stall < 20 and ep.max_drop <= 0.1
    assert ep.progress[-1] == 1.0 and ep.progress[0] < 0.2


def test_zero_action_stalls(env):
    _, info = env.reset(seed=4)
    p0 = info["progress"]
    for _ in range(30):
        _, _, term, trunc, info = _step(env, np.zeros(7))
        assert not (term or trunc)
    assert abs(info["progress"] - p0) < 0.01
    assert not info["module_dropped"] and env.unwrapped.eq_is_active("grasp")  # 0 keeps the grip


def test_normal_force_gives_near_miss_then_expert_latches(env):
    u = env.unwrapped
    env.reset(seed=1)
    info = _weak_expert(env)
    assert info["near_miss"] and not info["latched"] and not info["success"]
    assert 0.5 < info["plunger_travel"] < LATCH_TRAVEL * 1000 - 0.2
    assert info["contact_force"] < FORCE_CAP + 3.0
    p = info["progress"]
    for _ in range(10):  # the weak push stays stuck: progress stalls
        a = u.expert_action()
        a[2] = max(a[2], -0.45)
        _, _, _, _, info = _step(env, a)
    assert info["near_miss"] and abs(info["progress"] - p) < 0.01
    latch_before = u.model.geom_pos[u._latch_geoms["p"][0]].copy()
    info, n = _expert(env, limit=10)
    assert info["success"] and info["latched"] and not info["near_miss"] and n <= 5
    assert info["plunger_travel"] >= LATCH_TRAVEL * 1000
    assert info["progress"] == 1.0 and not info["unsafe"]
    assert u.eq_is_active("seat") and not u.eq_is_active("grasp")
    assert u.model.actuator_forcerange[u._imp_z][1] == pytest.approx(PRESS_CAP)
    assert not np.allclose(u.model.geom_pos[u._latch_geoms["p"][0]], latch_before)  # latch closed
    env.reset(seed=1)  # reset opens the latches again
    np.testing.assert_allclose(u.model.geom_pos[u._latch_geoms["p"][0]], latch_before)


def test_misaligned_module_is_blocked_and_expert_recovers(env):
    u = env.unwrapped
    c = u.controller
    env.reset(seed=0)
    mat = top_down_mat(u._slot_yaw + math.radians(4.0))  # 4 deg yaw error
    for _ in range(30):
        p_s, r_s = u._slot_frame()
        r_m = u.data.xmat[u._ram_bid].reshape(3, 3)
        bottom = u.data.xpos[u._ram_bid] - r_m[:, 2] * MODULE_HALF[2]
        goal = p_s + r_s @ np.array([0.0, 0.0, WALL_TOP + 0.004]) + (c.tcp_pos - bottom)
        _, _, _, _, info = _step(env, c.delta_action_to(goal, mat, 1.0))
    assert not info["misaligned"]
    ps = []
    for _ in range(8):
        a = c.delta_action_to(c.target_pos, mat, 1.0)
        a[2] = -0.45
        _, _, _, _, info = _step(env, a)
        ps.append(info["progress"])
    assert info["misaligned"] and not info["near_miss"] and not info["latched"]
    assert max(ps[2:]) - ps[2] < 0.02  # jammed: no progress
    info, n = _expert(env, limit=40)
    assert info["success"]


def test_module_dropped_and_allow_release(env):
    # default (the env training uses, HIL-SERL's GripperCloseEnv): the hand stays closed
    env.reset(seed=2)
    assert not env.unwrapped.allow_release and not env.unwrapped.uses_gripper
    for _ in range(5):
        _, _, _, _, info = _step(env, [0, 0, 0, 0, 0, 0, -1.0])
    assert not info["module_dropped"] and env.unwrapped.eq_is_active("grasp")
    e = RAMInsertionEnv(allow_release=True)
    try:
        e.reset(seed=2)
        for _ in range(5):
            _, _, _, _, info = e.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert info["module_dropped"] and not e.eq_is_active("grasp")
    finally:
        e.close()


def test_unsafe_when_twisting_an_inserted_module(env):
    env.reset(seed=1)
    info = _weak_expert(env, steps=30)
    assert info["near_miss"] and not info["unsafe"]
    for _ in range(8):
        _, _, _, trunc, info = _step(env, [0, 0, 0, 0, 0, 1.0, 1.0])  # yaw: roll is limited to 0.01 rad
        assert not trunc
        if info["unsafe"]:
            break
    assert info["unsafe"] and info["contact_force"] > FORCE_LIMIT


def test_expert_regrasps_a_released_module(release_env):
    env = release_env
    env.reset(seed=3)
    info = _weak_expert(env, steps=30)
    assert info["near_miss"]
    for _ in range(3):
        _, _, _, _, info = _step(env, [0, 0, 0, 0, 0, 0, -1.0])
    assert not env.unwrapped.eq_is_active("grasp") and not info["module_dropped"]
    info, n = _expert(env, limit=30)
    assert info["success"]


@pytest.mark.parametrize("mode", ["zero", "random"])
def test_expert_takeover_mid_episode(env, mode):
    rng = np.random.default_rng(7)
    for seed in (5, 6):
        env.reset(seed=seed)
        for _ in range(int(rng.integers(20, 41))):
            a = np.zeros(7)  # a zero gripper command keeps the grip
            if mode == "random":
                a = rng.uniform(-1, 1, 7)
                a[6] = rng.uniform(0.0, 1.0)  # random motion that does not let go
            _step(env, a)
        info, n = _expert(env, limit=60)
        assert info["success"], (mode, seed)
