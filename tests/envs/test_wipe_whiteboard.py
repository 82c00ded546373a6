"""Tests of the WipeWhiteboard task: scene, reset, clearing rule, flags, progress, expert."""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.base import PROPRIO_DIM  # noqa: E402
from ur7e_envs.evaluation import run_episode  # noqa: E402
from ur7e_envs.tasks.wipe_whiteboard import (  # noqa: E402
    BOARD_X,
    ERASER_HALF,
    F_MAX,
    F_MIN,
    WipeWhiteboardEnv,
)


@pytest.fixture(scope="module")
def env():
    e = ur7e_envs.make("WipeWhiteboard")
    yield e
    e.close()


@pytest.fixture(scope="module")
def release_env():
    """An env whose eraser can be dropped, with a box and rotations that reach the table."""
    control = dataclasses.replace(WipeWhiteboardEnv.default_control, workspace_low=(0.20, -0.40, 0.0),
                                  workspace_high=(0.72, 0.40, 0.45), rot_limits=None)
    e = ur7e_envs.make("WipeWhiteboard", allow_release=True, control=control)
    yield e
    e.close()


def _step_until(env, policy, cond, limit=100):
    info = {}
    for _ in range(limit):
        _, _, term, trunc, info = env.step(policy())
        if cond(info) or term or trunc:
            break
    return info


def _place_eraser_on_board(u: WipeWhiteboardEnv, marker: int, gap: float = 0.0) -> np.ndarray:
    """Free the eraser and put its felt face flat on the board, centred on a marker."""
    u.deactivate_eq("eraser_grasp")
    target = u._marker_world()[marker]
    # local z (the felt face) along +x, long axis along y
    rot = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, rot.reshape(9))
    pos = np.array([BOARD_X - ERASER_HALF[2] - gap, target[1], target[2]])
    u.set_free_body_pose("eraser", pos, q)
    mujoco.mj_forward(u.model, u.data)
    return target


def _apply_force(u: WipeWhiteboardEnv, force: float) -> None:
    """Run the end-of-step bookkeeping as if the period-averaged normal force was ``force``."""
    u._f_acc = force * u.control.substeps
    u._after_physics()
    u._status = u._evaluate()


def test_registry_and_spaces(env):
    u = env.unwrapped
    assert isinstance(u, WipeWhiteboardEnv)
    assert env.spec.max_episode_steps == u.horizon == ur7e_envs.TASK_CLASSES["WipeWhiteboard"][1]
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (PROPRIO_DIM + u.task_feature_dim,)
    assert env.observation_space.contains(obs)
    assert u.instruction and info["instruction"] == u.instruction
    for key in ("cleared_fraction", "mean_normal_force", "max_force", "in_band", "over_force",
                "lost_contact", "eraser_held", "marker_distance"):
        assert key in info
    assert info["eraser_held"] and info["cleared_fraction"] == 0.0
    assert 0.0 <= info["progress"] < 0.1 and not info["success"]


def test_reset_randomization(env):
    u = env.unwrapped

    def snapshot(seed):
        obs, _ = env.reset(seed=seed)
        return obs["state"].copy(), u.data.qpos.copy(), u._region_c.copy()

    a, b, c = snapshot(3), snapshot(3), snapshot(4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[2], c[2]) and not np.allclose(a[1], c[1])
    # the eraser starts in the hand, its felt face towards the board
    tcp, rtcp = u.controller.tcp_pos, u.controller.tcp_mat
    assert rtcp[0, 2] > 0.95
    rel = rtcp.T @ (u.data.xpos[u._eraser_body] - tcp)
    np.testing.assert_allclose(rel, [0, 0, 0.010], atol=1e-3)
    # markers cleared in an episode are visible again after a reset
    u._cleared[:5] = True
    u.model.geom_rgba[u._marker_gids[:5], 3] = 0.0
    env.reset(seed=5)
    assert not u._cleared.any() and np.all(u.model.geom_rgba[u._marker_gids, 3] == 1.0)


def test_expert_succeeds(env):
    for seed in (0, 1, 2, 7):
        ep = run_episode(env, seed)
        u = env.unwrapped
        assert ep.success, (seed, ep.final_progress)
        assert not ep.sim_error
        assert ep.steps <= 0.45 * u.horizon
        assert ep.max_stall < 20 and ep.max_drop <= 0.1
        assert u._max_force <= F_MAX
        assert np.all(np.diff(ep.progress) >= -1e-9)  # progress never decreases


def test_expert_presses_in_band(env):
    env.reset(seed=11)
    u = env.unwrapped
    forces = []
    for _ in range(60):
        _, _, term, trunc, info = env.step(u.expert_action())
        if info["cleared_fraction"] > 0.05:
            forces.append(info["mean_normal_force"])
            assert info["in_band"] and not info["over_force"] and not info["lost_contact"]
        if term or trunc:
            break
    assert info["success"]
    assert 6.0 < np.median(forces) < 14.0  # K * 12 mm ~ 9.6 N


def test_zero_action_stalls(env):
    _, info0 = env.reset(seed=2)
    info = info0
    for _ in range(40):
        _, _, _, _, info = env.step(np.zeros(7))
    assert info["eraser_held"]  # a zero action holds the gripper closed
    assert info["cleared_fraction"] == 0.0
    assert info["progress"] - info0["progress"] < 0.02


def test_pressing_in_place_stalls(env):
    env.reset(seed=4)
    u = env.unwrapped
    info = _step_until(env, u.expert_action, lambda i: i["mean_normal_force"] >= F_MIN)
    assert info["mean_normal_force"] >= F_MIN
    p0 = info["progress"]
    for _ in range(25):
        _, _, _, _, info = env.step(np.zeros(7))  # stuck: keeps pressing on one spot
    assert info["mean_normal_force"] >= F_MIN and not info["lost_contact"]
    assert info["progress"] - p0 < 0.02


def test_clearing_rule_constructed(env):
    env.reset(seed=0)
    u = env.unwrapped
    m0 = 3 * 10 + 4  # a marker inside the grid
    _place_eraser_on_board(u, m0)
    _apply_force(u, F_MIN - 0.5)  # touching, too light
    assert not u._cleared.any()
    _apply_force(u, F_MIN + 2.0)
    cleared = np.flatnonzero(u._cleared)
    assert m0 in cleared
    # only markers under the 50 x 24 mm face: long side along y, short along z
    duv = np.abs(u._marker_uv[cleared] - u._marker_uv[m0])
    assert np.all(duv[:, 0] < ERASER_HALF[0]) and np.all(duv[:, 1] < ERASER_HALF[1])
    assert np.all(u.model.geom_rgba[u._marker_gids[cleared], 3] == 0.0)
    assert np.all(u.model.geom_rgba[u._marker_gids[~u._cleared], 3] == 1.0)
    # a face 5 mm off the board clears nothing, whatever the force reads
    n = int(u._cleared.sum())
    _place_eraser_on_board(u, 0, gap=0.005)
    _apply_force(u, 10.0)
    assert int(u._cleared.sum()) == n


def test_success_and_over_force_constructed(env):
    env.reset(seed=0)
    u = env.unwrapped
    _place_eraser_on_board(u, 0)
    u._cleared[:] = True
    u._cleared[:3] = False  # 67 / 70 = 95.7 %
    _apply_force(u, 8.0)
    assert u.status.success and u.status.flags["in_band"] and not u.status.unsafe
    env.reset(seed=0)
    _place_eraser_on_board(u, 0)
    _apply_force(u, F_MAX + 3.0)
    s = u.status
    assert s.unsafe and s.flags["over_force"] and not s.flags["in_band"]
    assert s.flags["max_force"] == pytest.approx(F_MAX + 3.0)
    assert not u._cleared.any() and s.flags["over_force_steps"] == 1  # pressing too hard clears nothing
    u._cleared[:] = True
    _apply_force(u, 8.0)  # one step above F_MAX does not doom the episode: wiped is wiped
    assert u.status.success and not u.status.unsafe
    assert u.status.flags["max_force"] > F_MAX and u.status.flags["over_force_steps"] == 1


def test_gripper_stays_closed_on_the_eraser_by_default(env):
    env.reset(seed=0)
    u = env.unwrapped
    assert not u.allow_release and not u.uses_gripper
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
        assert info["eraser_held"]
    assert u.controller.gripper_command_closed


def test_lost_contact_flag(env):
    env.reset(seed=0)
    u = env.unwrapped
    _place_eraser_on_board(u, 0)
    _apply_force(u, 0.0)
    assert not u.status.flags["lost_contact"]  # never had contact
    _apply_force(u, 6.0)
    for _ in range(3):
        assert not u.status.flags["lost_contact"]
        _apply_force(u, 1.0)
    assert u.status.flags["lost_contact"]
    _apply_force(u, 6.0)
    assert not u.status.flags["lost_contact"]


def test_pushing_too_hard_is_unsafe(env):
    env.reset(seed=1)
    u = env.unwrapped
    _step_until(env, u.expert_action, lambda i: i["mean_normal_force"] >= F_MIN)
    push = np.array([1.0, 0, 0, 0, 0, 0, 1.0])
    info = _step_until(env, lambda: push, lambda i: i["over_force"], limit=8)
    assert info["over_force"] and info["unsafe"] and info["max_force"] > F_MAX
    assert not info["sim_error"]


def test_release_and_regrasp_after_drop(release_env):
    env = release_env
    env.reset(seed=3)
    u = env.unwrapped
    assert u.uses_gripper
    _step_until(env, u.expert_action, lambda i: i["cleared_fraction"] > 0.2)
    info = _step_until(env, lambda: np.array([0, 0, 0, 0, 0, 0, -1.0]), lambda i: False, limit=3)
    assert not info["eraser_held"]
    p_drop = info["progress"]
    info = _step_until(env, u.expert_action, lambda i: i["success"], limit=u.horizon)
    assert info["success"] and info["progress"] >= p_drop


def test_takeover_after_random_actions(env):
    u = env.unwrapped
    for seed in (0, 5):
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(30):
            env.step(rng.uniform(-1.0, 1.0, 7))
        info = _step_until(env, u.expert_action, lambda i: i["success"], limit=u.horizon - 30)
        assert info["success"] and not info["sim_error"], seed


def test_eraser_against_the_board_is_dragged_off_and_regrasped(release_env):
    env = release_env
    env.reset(seed=0)
    u = env.unwrapped
    env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))  # let go
    u.set_free_body_pose("eraser", [BOARD_X - ERASER_HALF[0] - 0.001, 0.02, ERASER_HALF[2] + 5e-4])
    mujoco.mj_forward(u.model, u.data)
    info = _step_until(env, u.expert_action, lambda i: i["success"], limit=u.horizon - 1)
    assert info["success"] and info["eraser_held"]


def test_a_noisy_expert_is_reproducible_and_still_wipes():
    """run_expert(action_noise=): seeded per episode, differs from the expert, success still reachable."""
    from ur7e_envs.evaluation import run_expert

    clean = run_expert("WipeWhiteboard", [0])[0]
    noisy = run_expert("WipeWhiteboard", [0], action_noise=0.3)
    assert noisy[0].progress == run_expert("WipeWhiteboard", [0], action_noise=0.3)[0].progress
    assert noisy[0].progress != clean.progress and noisy[0].success
    with pytest.raises(ValueError, match="action_noise"):
        run_expert("WipeWhiteboard", [0], action_noise=-0.1)
