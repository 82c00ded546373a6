"""The UR7e model: kinematics from the DH table, masses, limits, gripper, cameras."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from ur7e_envs.robot import (  # noqa: E402
    ARM_BODIES,
    GRIPPER_STROKE,
    JOINT_NAMES,
    LINK_MASSES,
    TCP_OFFSET,
    build_model_xml,
    dh_forward_kinematics,
    solve_ik,
)


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_string(build_model_xml())


def _dh_matrix(a, d, alpha, theta):
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                     [0, sa, ca, d], [0, 0, 0, 1.0]])


def test_forward_kinematics_matches_dh_equations(model):
    """MuJoCo's flange pose equals the analytic DH chain (independent re-derivation here)."""
    data = mujoco.MjData(model)
    a = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
    d = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
    alpha = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
    rng = np.random.default_rng(0)
    flange = model.body("flange").id
    qadr = [model.joint(n).qposadr[0] for n in JOINT_NAMES]
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, 6)
        data.qpos[qadr] = q
        mujoco.mj_kinematics(model, data)
        T = np.diag([-1.0, -1.0, 1.0, 1.0])  # world = base turned by pi about z
        for i in range(6):
            T = T @ _dh_matrix(a[i], d[i], alpha[i], q[i])
        np.testing.assert_allclose(data.xpos[flange], T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.xmat[flange].reshape(3, 3), T[:3, :3], atol=1e-12)
        p, R = dh_forward_kinematics(q)
        np.testing.assert_allclose(p, T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-12)


def test_reach_matches_ur5e_datasheet():
    # zero configuration: arm stretched, flange at |a2| + |a3| + d6... horizontal reach 0.85 m
    p, _ = dh_forward_kinematics(np.zeros(6))
    assert np.hypot(p[0], p[1]) == pytest.approx(np.hypot(0.425 + 0.3922, 0.1333 + 0.0996), abs=1e-6)


def test_masses_limits_and_gravcomp(model):
    for body, mass in zip(ARM_BODIES, LINK_MASSES):
        assert model.body(body).mass[0] == pytest.approx(mass)
    elbow = model.joint("elbow")
    assert elbow.range[1] == pytest.approx(np.pi)
    assert model.joint("shoulder_pan").range[1] == pytest.approx(2 * np.pi)
    moving = [i for i in range(1, model.nbody) if model.body_mocapid[i] < 0]
    assert all(model.body_gravcomp[i] == 1.0 for i in moving)


def test_gripper_stroke_and_tcp(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    left, right = model.geom("pad_left").id, model.geom("pad_right").id
    gap = np.linalg.norm(data.geom_xpos[left] - data.geom_xpos[right]) - 2 * model.geom_size[left][1]
    assert gap == pytest.approx(GRIPPER_STROKE, abs=1e-6)
    tcp = data.site_xpos[model.site("tcp").id]
    flange = data.xpos[model.body("flange").id]
    assert np.linalg.norm(tcp - flange) == pytest.approx(TCP_OFFSET, abs=1e-9)
    for cam in ("scene_cam", "wrist_cam"):
        assert model.camera(cam).id >= 0


def test_ik_reaches_pose(model):
    data = mujoco.MjData(model)
    target = np.array([0.5, 0.1, 0.2])
    R = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    solve_ik(model, data, target, R)
    mujoco.mj_kinematics(model, data)
    sid = model.site("tcp").id
    np.testing.assert_allclose(data.site_xpos[sid], target, atol=1e-5)
    np.testing.assert_allclose(data.site_xmat[sid].reshape(3, 3), R, atol=1e-4)


def test_gripper_closes_under_grip_force(model):
    data = mujoco.MjData(model)
    solve_ik(model, data, np.array([0.45, 0, 0.25]), np.diag([1.0, -1.0, -1.0]))
    mujoco.mj_forward(model, data)
    data.ctrl[model.actuator("gripper").id] = model.actuator("gripper").ctrlrange[1]
    data.mocap_pos[0] = data.site_xpos[model.site("tcp").id]
    mujoco.mju_mat2Quat(data.mocap_quat[0], data.site_xmat[model.site("tcp").id])
    mujoco.mj_step(model, data, nstep=250)
    width = GRIPPER_STROKE - data.qpos[model.joint("finger_left").qposadr[0]] - data.qpos[
        model.joint("finger_right").qposadr[0]]
    assert width < 0.005
