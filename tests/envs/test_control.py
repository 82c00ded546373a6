"""Cartesian impedance control: action validation, clamping, force cap, tracking."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from ur7e_envs.control import CartesianController, ControlConfig, validate_action  # noqa: E402
from ur7e_envs.robot import ImpedanceGains, build_model_xml, solve_ik  # noqa: E402

DOWN = np.diag([1.0, -1.0, -1.0])


def _make(config: ControlConfig | None = None, start=(0.45, 0.0, 0.25)):
    config = config or ControlConfig()
    m = mujoco.MjModel.from_xml_string(build_model_xml(gains=config.gains))
    d = mujoco.MjData(m)
    solve_ik(m, d, np.array(start), DOWN)
    mujoco.mj_forward(m, d)
    c = CartesianController(m, d, config)
    c.reset_target()
    return m, d, c


def _step(m, d, c, a, n=1):
    for _ in range(n):
        c.apply(a)
        mujoco.mj_step(m, d, nstep=c.config.substeps)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_naming_dimensions(bad):
    a = np.zeros(7)
    a[2] = bad
    a[6] = bad
    with pytest.raises(ValueError, match=r"2 \(dz\).*6 \(gripper\)"):
        validate_action(a)


def test_wrong_shape_raises():
    with pytest.raises(ValueError, match="7 entries"):
        validate_action(np.zeros(6))


def test_out_of_range_values_are_clipped():
    m, d, c = _make()
    p0 = c.target_pos
    c.apply([5.0, 0, 0, 0, 0, 0, 3.0])
    m2, d2, c2 = _make()
    c2.apply([1.0, 0, 0, 0, 0, 0, 1.0])
    np.testing.assert_allclose(c.target_pos, c2.target_pos)
    assert c.target_pos[0] - p0[0] == pytest.approx(0.02)
    assert d.ctrl[c.grip_act] == pytest.approx(d2.ctrl[c2.grip_act])


def test_target_stays_near_tcp_and_tracks():
    m, d, c = _make()
    _step(m, d, c, [1, 0, 0, 0, 0, 0, -1], n=10)
    assert np.linalg.norm(c.target_pos - c.tcp_pos) <= c.config.max_pos_error + 1e-9
    assert c.tcp_pos[0] > 0.45 + 0.08  # moved about 1 cm per step
    _step(m, d, c, np.zeros(7) - np.eye(7)[6], n=10)
    assert np.linalg.norm(c.target_pos - c.tcp_pos) < 1e-3  # static tracking, sub-mm


def test_tcp_never_leaves_workspace_box():
    """The target never leaves the box; the TCP only by the impedance's tracking overshoot.

    Under adversarial bang-bang actions (full speed into random corners, reversing every
    0.3 s, random rotations) the measured overshoot is below 12 mm; in normal motion it is
    about 1 mm (the tracking error).
    """
    cfg = ControlConfig(workspace_high=(0.7, 0.35, 0.4))
    m, d, c = _make(cfg)
    rng = np.random.default_rng(0)
    low, high = np.array(cfg.workspace_low), np.array(cfg.workspace_high)
    tol = 0.012
    for t in range(200):
        # drive hard towards random corners, with random rotations
        a = np.concatenate([np.sign(rng.uniform(-1, 1, 3)), rng.uniform(-1, 1, 3), [1.0]])
        _step(m, d, c, a, n=3)
        assert np.all(c.target_pos >= low - 1e-12) and np.all(c.target_pos <= high + 1e-12)
        assert np.all(c.tcp_pos >= low - tol) and np.all(c.tcp_pos <= high + tol), (t, c.tcp_pos)


def test_contact_force_is_capped_by_stiffness_times_max_error():
    """Pressing into the table: force = K * (depth of the target), at most K * max_pos_error."""
    gains = ImpedanceGains(stiffness=800.0, damping=80.0, force_cap=30.0)
    cfg = ControlConfig(gains=gains, workspace_low=(0.25, -0.35, -0.05))
    m, d, c = _make(cfg, start=(0.45, 0.0, 0.03))
    _step(m, d, c, [0, 0, -1, 0, 0, 0, 1], n=30)
    table = m.geom("table").id
    f, total = np.zeros(6), 0.0
    for i in range(d.ncon):
        con = d.contact[i]
        if con.efc_address >= 0 and table in (con.geom1, con.geom2):
            mujoco.mj_contactForce(m, d, i, f)
            total += f[0]
    assert total == pytest.approx(800.0 * cfg.max_pos_error, rel=0.1)
    # a lower force cap caps it further
    gains = ImpedanceGains(stiffness=800.0, damping=80.0, force_cap=8.0)
    cfg = ControlConfig(gains=gains, workspace_low=(0.25, -0.35, -0.05))
    m, d, c = _make(cfg, start=(0.45, 0.0, 0.03))
    _step(m, d, c, [0, 0, -1, 0, 0, 0, 1], n=30)
    total = 0.0
    for i in range(d.ncon):
        con = d.contact[i]
        if con.efc_address >= 0 and table in (con.geom1, con.geom2):
            mujoco.mj_contactForce(m, d, i, f)
            total += f[0]
    assert total == pytest.approx(8.0, rel=0.1)


def test_rotation_delta_and_clamp():
    m, d, c = _make()
    c.apply([0, 0, 0, 0, 0, 1, -1])
    # target turned 0.1 rad about world z
    q = c.target_quat
    assert 2 * np.arccos(abs(q @ c.tcp_quat)) == pytest.approx(0.1, abs=1e-6)
    for _ in range(10):
        c.apply([0, 0, 0, 0, 0, 1, -1])  # without stepping: the clamp binds
    assert 2 * np.arccos(min(1.0, abs(c.target_quat @ c.tcp_quat))) == pytest.approx(
        c.config.max_rot_error, abs=1e-6)


def test_expert_helper_action_points_to_goal():
    m, d, c = _make()
    a = c.delta_action_to(c.tcp_pos + np.array([0.01, -0.5, 0]), DOWN, 1.0)
    assert a[0] == pytest.approx(0.5) and a[1] == -1.0 and a[6] == 1.0
    np.testing.assert_allclose(a[3:6], 0.0, atol=1e-4)
