"""Per-task pose limits (HIL-SERL's ABS_POSE_LIMIT): box, anchor box and roll / pitch / yaw limits."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.control import (  # noqa: E402
    CartesianController,
    ControlConfig,
    euler_zyx,
    mat_from_euler_zyx,
    quat_to_mat,
)
from ur7e_envs.robot import build_model_xml, solve_ik  # noqa: E402

DOWN = np.diag([1.0, -1.0, -1.0])


def _controller(config: ControlConfig):
    m = mujoco.MjModel.from_xml_string(build_model_xml(gains=config.gains))
    d = mujoco.MjData(m)
    solve_ik(m, d, np.array([0.45, 0.0, 0.25]), DOWN)
    mujoco.mj_forward(m, d)
    c = CartesianController(m, d, config)
    c.reset_target()
    return m, d, c


def _target_rpy(c: CartesianController) -> np.ndarray:
    return euler_zyx(c.anchor_mat.T @ quat_to_mat(c.target_quat))


def test_euler_roundtrip():
    rng = np.random.default_rng(0)
    for _ in range(20):
        rpy = rng.uniform([-1, -1.2, -3], [1, 1.2, 3])
        np.testing.assert_allclose(euler_zyx(mat_from_euler_zyx(rpy)), rpy, atol=1e-9)


def test_rotation_limits_clamp_the_target_per_axis():
    cfg = ControlConfig(rot_limits=(0.05, 0.05, 0.6), max_rot_error=3.0)
    m, d, c = _controller(cfg)
    # tool frame x = world x, tool z = world -z for DOWN: roll about world x, yaw about world -z
    for axis, limit in ((0, 0.05), (2, 0.6)):
        c.reset_target()
        a = np.zeros(7)
        a[3 + axis] = 1.0
        for _ in range(15):
            c.apply(a)
        rpy = _target_rpy(c)
        assert abs(rpy[axis]) == pytest.approx(limit, abs=1e-6)
        assert np.abs(np.delete(rpy, axis)).max() < 1e-6


def test_anchor_box_bounds_the_target_around_the_anchor():
    cfg = ControlConfig(anchor_box=((-0.03, -0.02, -0.01), (0.03, 0.02, 0.05)), max_pos_error=1.0)
    m, d, c = _controller(cfg)
    c.set_anchor(c.tcp_pos + np.array([0.0, 0.0, -0.05]), DOWN)
    for a_xyz, want in (((1, 0, 0), 0.03), ((0, -1, 0), -0.02), ((0, 0, 1), 0.05), ((0, 0, -1), -0.01)):
        for _ in range(20):
            c.apply([*a_xyz, 0, 0, 0, 0])
        k = int(np.flatnonzero(a_xyz)[0])
        assert c.target_pos[k] - c.anchor_pos[k] == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("bad", [dict(rot_limits=(0.1, -0.1, 0.1)), dict(rot_limits=(0.1, 0.1)),
                                 dict(anchor_box=((0.1, 0, 0), (0.0, 0, 0))),
                                 dict(workspace_low=(1, 0, 0), workspace_high=(0, 1, 1))])
def test_invalid_limits_raise(bad):
    with pytest.raises(ValueError, match="ControlConfig"):
        ControlConfig(**bad)


EXPECTED_ACTIVE = {
    "PickEggplant": (0, 1, 2, 5, 6),
    "TubeInsertion": (0, 1, 2, 5),  # plug kept in hand (allow_release=False)
    "RAMInsertion": (0, 1, 2, 5),  # gripper kept closed (allow_release=False)
    "WipeWhiteboard": (0, 1, 2),
    "FoldTowel": (0, 1, 2, 6),
}


@pytest.mark.parametrize("task", ur7e_envs.TASKS)
def test_random_policy_stays_within_the_task_limits(task):
    env = ur7e_envs.make(task, **({"allow_release": False} if task == "RAMInsertion" else {}))
    u = env.unwrapped
    assert u.active_action_dims == EXPECTED_ACTIVE[task]
    cfg = u.control
    lim = np.asarray(cfg.rot_limits)
    rng = np.random.default_rng(0)
    env.reset(seed=3)
    c = u.controller
    for _ in range(40):
        _, _, term, trunc, _ = env.step(rng.uniform(-1, 1, 7))
        assert (np.abs(_target_rpy(c)) <= lim + 1e-6).all()
        assert (c.target_pos >= np.asarray(cfg.workspace_low) - 1e-9).all()
        assert (c.target_pos <= np.asarray(cfg.workspace_high) + 1e-9).all()
        if cfg.anchor_box is not None:
            lo, hi = (np.asarray(b) for b in cfg.anchor_box)
            assert (c.target_pos - c.anchor_pos >= lo - 1e-9).all()
            assert (c.target_pos - c.anchor_pos <= hi + 1e-9).all()
        # the TCP follows the target: its tilt from the anchor stays within a few degrees of the limits
        tilt = np.abs(euler_zyx(c.anchor_mat.T @ c.tcp_mat))[:2]
        assert (tilt <= lim[:2] + np.radians(4)).all()
        if term or trunc:
            break
    env.close()
