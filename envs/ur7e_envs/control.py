"""10 Hz Cartesian delta control through MuJoCo-native impedance.

A 7-D action in ``[-1, 1]^7`` moves a mocap *target* that six site actuators pull the TCP
towards (``F = K e - D v``, capped per axis, see :class:`~ur7e_envs.robot.ImpedanceGains`):

* ``a[0:3]``: delta position, ``pos_scale`` metres per step at ``|a| = 1`` (world frame);
* ``a[3:6]``: delta rotation as an axis-angle vector, ``rot_scale`` radians per step
  (world frame, applied on the left of the target orientation);
* ``a[6]``: gripper button (HIL-SERL convention): ``> 0.5`` closes (grip force capped),
  ``< -0.5`` opens fully (85 mm), anything in between holds the last command, so a zero
  action keeps a grasp.

The target accumulates deltas but is clamped to the task's *pose limits* (HIL-SERL's
``ABS_POSE_LIMIT_LOW/HIGH``): the workspace box, an optional box around the episode's anchor
position, and optional roll / pitch / yaw limits around the anchor orientation (by default the
anchor is the reset TCP pose; a task may anchor at its goal, as HIL-SERL's RAM insertion bounds
the pose around the target). Then it is clamped to within
``max_pos_error`` / ``max_rot_error`` of the current TCP pose, so the pull, hence the contact
force, is bounded by ``K * max_pos_error`` and by the actuator force cap; both are part of
each task's definition. Values outside ``[-1, 1]`` are clipped; NaN or inf raise
``ValueError`` naming the offending dimensions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from .robot import FINGER_TRAVEL, GRIPPER_STROKE, ImpedanceGains
from .rotations import euler_zyx, mat_from_euler_zyx, quat_to_mat, rotation_angle_between

# the rotation helpers live in :mod:`ur7e_envs.rotations` (re-exported here for older imports)
__all__ = ["ACTION_DIM", "ACTION_NAMES", "GRIPPER_THRESHOLD", "ACTIVE_ROT_LIMIT", "ControlConfig", "CartesianController",
           "validate_action", "rotation_angle_between", "quat_to_mat", "euler_zyx", "mat_from_euler_zyx"]

ACTION_DIM = 7
ACTION_NAMES = ("dx", "dy", "dz", "rx", "ry", "rz", "gripper")
#: |a[6]| above this opens / closes the gripper; below, the last command is held
GRIPPER_THRESHOLD = 0.5
#: a rotation limit at or below this [rad] marks a dimension the task does not use (a few degrees
#: of slack for contact, not a degree of freedom; HIL-SERL's RAM pitch limit is 0.1 rad)
ACTIVE_ROT_LIMIT = 0.1


@dataclass(frozen=True)
class ControlConfig:
    """Per-task control parameters (part of the task's definition).

    Args:
        pos_scale: metres of target motion per step at ``|a| = 1``.
        rot_scale: radians of target rotation per step at ``|a| = 1``.
        workspace_low: lower corner of the TCP workspace box (world frame) [m].
        workspace_high: upper corner of the TCP workspace box [m].
        max_pos_error: the target stays within this distance of the TCP [m].
        max_rot_error: the target orientation stays within this angle of the TCP's [rad].
        anchor_box: ``(low, high)`` offsets [m] (world axes) of the target position from the
            episode's anchor position, or ``None`` (only the workspace box).
        rot_limits: ``(roll, pitch, yaw)`` [rad]: the target orientation relative to the anchor
            orientation, as intrinsic z-y'-x'' angles in the tool frame (yaw about the tool
            axis, roll / pitch tilt it), stays within these; ``None``: unlimited.
        gains: impedance gains and force caps.
        timestep: physics step [s].
        substeps: physics steps per control step (10 Hz: ``substeps * timestep = 0.1``).
    """

    pos_scale: float = 0.02
    rot_scale: float = 0.1
    workspace_low: tuple[float, float, float] = (0.25, -0.35, 0.0)
    workspace_high: tuple[float, float, float] = (0.75, 0.35, 0.45)
    max_pos_error: float = 0.02
    max_rot_error: float = 0.25
    anchor_box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    rot_limits: tuple[float, float, float] | None = None
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    timestep: float = 0.002
    substeps: int = 50

    def __post_init__(self):
        if self.rot_limits is not None and (len(self.rot_limits) != 3 or min(self.rot_limits) < 0):
            raise ValueError(f"ControlConfig.rot_limits must be 3 non-negative angles, got {self.rot_limits}")
        if self.anchor_box is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in self.anchor_box)
            if lo.shape != (3,) or hi.shape != (3,) or (lo > hi).any():
                raise ValueError(f"ControlConfig.anchor_box must be (low[3], high[3]) with low <= high, "
                                 f"got {self.anchor_box}")
        if (np.asarray(self.workspace_low) > np.asarray(self.workspace_high)).any():
            raise ValueError("ControlConfig.workspace_low must be <= workspace_high")

    @property
    def control_dt(self) -> float:
        return self.timestep * self.substeps

    @property
    def active_rotation_dims(self) -> tuple[int, ...]:
        """Action indices (3, 4, 5) of the rotations the limits leave free (> ``ACTIVE_ROT_LIMIT``)."""
        if self.rot_limits is None:
            return (3, 4, 5)
        return tuple(3 + i for i, lim in enumerate(self.rot_limits) if lim > ACTIVE_ROT_LIMIT)


def validate_action(action) -> np.ndarray:
    """Return a float64 copy of ``action`` clipped to ``[-1, 1]``.

    Raises:
        ValueError: wrong shape, or NaN/inf entries (the message names the dimensions).

    Examples:
        >>> validate_action([2, 0, 0, 0, 0, 0, -1]).tolist()
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0]
    """
    a = np.array(action, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have {ACTION_DIM} entries, got shape {np.shape(action)}")
    bad = ~np.isfinite(a)
    if bad.any():
        dims = ", ".join(f"{i} ({ACTION_NAMES[i]})" for i in np.flatnonzero(bad))
        raise ValueError(f"action has non-finite values in dimension(s) {dims}: {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


class CartesianController:
    """Maps 7-D delta actions onto the mocap target and gripper actuator of a UR7e model.

    Args:
        model: compiled model from :func:`~ur7e_envs.robot.build_model_xml`.
        data: its data.
        config: the task's control parameters.

    Examples:
        >>> import mujoco
        >>> from ur7e_envs.robot import build_model_xml, solve_ik
        >>> m = mujoco.MjModel.from_xml_string(build_model_xml()); d = mujoco.MjData(m)
        >>> _ = solve_ik(m, d, np.array([0.45, 0.0, 0.25]), np.diag([1.0, -1.0, -1.0]))
        >>> mujoco.mj_forward(m, d)
        >>> c = CartesianController(m, d, ControlConfig()); c.reset_target()
        >>> _ = c.apply([1, 0, 0, 0, 0, 0, -1])
        >>> round(float(c.target_pos[0] - c.tcp_pos[0]), 3)
        0.02
    """

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, config: ControlConfig):
        self.model, self.data, self.config = model, data, config
        self.tcp_id = model.site("tcp").id
        self.mocap_id = model.body("target").mocapid[0]
        self.grip_act = model.actuator("gripper").id
        self.imp_acts = np.array([model.actuator(f"imp_{c}").id for c in "xyzabc"])
        self.finger_qadr = np.array(
            [model.joint("finger_left").qposadr[0], model.joint("finger_right").qposadr[0]]
        )
        self.low = np.asarray(config.workspace_low, dtype=np.float64)
        self.high = np.asarray(config.workspace_high, dtype=np.float64)
        self._tmp_q = np.zeros(4)
        self._tmp_q2 = np.zeros(4)
        self.anchor_pos = np.zeros(3)
        self.anchor_mat = np.eye(3)
        self._rot_limits = None if config.rot_limits is None else np.asarray(config.rot_limits, dtype=np.float64)

    # ------------------------------------------------------------------ state
    @property
    def tcp_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.tcp_id].copy()

    @property
    def tcp_mat(self) -> np.ndarray:
        return self.data.site_xmat[self.tcp_id].reshape(3, 3).copy()

    @property
    def tcp_quat(self) -> np.ndarray:
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, self.data.site_xmat[self.tcp_id])
        return q

    @property
    def target_pos(self) -> np.ndarray:
        return self.data.mocap_pos[self.mocap_id].copy()

    @property
    def target_quat(self) -> np.ndarray:
        return self.data.mocap_quat[self.mocap_id].copy()

    @property
    def gripper_width(self) -> float:
        """Distance between the pads [m] (0.085 open, 0 closed)."""
        return float(GRIPPER_STROKE - self.data.qpos[self.finger_qadr].sum())

    def tcp_velocity(self) -> np.ndarray:
        """World-frame ``[linear(3), angular(3)]`` TCP velocity."""
        res = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.tcp_id, res, 0)
        return np.concatenate([res[3:], res[:3]])

    # ---------------------------------------------------------------- control
    def reset_target(self, gripper: float = -1.0) -> None:
        """Put the target on the TCP (no pull) and set the gripper (``> 0`` closed)."""
        self.data.mocap_pos[self.mocap_id] = self.tcp_pos
        self.data.mocap_quat[self.mocap_id] = self.tcp_quat
        self.data.ctrl[self.imp_acts] = 0.0
        self.data.ctrl[self.grip_act] = FINGER_TRAVEL if gripper > 0 else 0.0
        self.set_anchor(self.tcp_pos, self.tcp_mat)

    def get_state(self) -> dict[str, np.ndarray]:
        """The controller's own state (copies): the pose-limit anchor.

        Everything else that decides its future lives in the MuJoCo data and is part of the
        physics state: the target pose is the mocap body (``mocap_pos`` / ``mocap_quat``), the
        held gripper command is the gripper actuator's ``ctrl``, and the TCP velocity is read
        from the simulation (no filter, no previous values).

        Examples:
            >>> import mujoco
            >>> from ur7e_envs.robot import build_model_xml
            >>> m = mujoco.MjModel.from_xml_string(build_model_xml()); d = mujoco.MjData(m)
            >>> c = CartesianController(m, d, ControlConfig())
            >>> c.set_anchor([0.5, 0.0, 0.2], np.eye(3)); s = c.get_state()
            >>> c.set_anchor([0.0, 0.0, 0.0], np.eye(3)); c.set_state(s)
            >>> c.anchor_pos.tolist()
            [0.5, 0.0, 0.2]
        """
        return {"anchor_pos": self.anchor_pos.copy(), "anchor_mat": self.anchor_mat.copy()}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore a :meth:`get_state` result (copied, so the state can be restored again)."""
        self.set_anchor(state["anchor_pos"], state["anchor_mat"])

    def set_anchor(self, pos: np.ndarray, mat: np.ndarray) -> None:
        """Set the pose the anchor box and rotation limits are measured from (reset sets the TCP pose)."""
        self.anchor_pos = np.array(pos, dtype=np.float64).reshape(3)
        self.anchor_mat = np.array(mat, dtype=np.float64).reshape(3, 3)

    def clamp_position(self, pos: np.ndarray) -> np.ndarray:
        """``pos`` clipped to the workspace box and the anchor box."""
        pos = np.clip(pos, self.low, self.high)
        if self.config.anchor_box is not None:
            lo, hi = self.config.anchor_box
            pos = np.clip(pos, self.anchor_pos + lo, self.anchor_pos + hi)
        return pos

    def clamp_quat(self, q: np.ndarray) -> np.ndarray:
        """Orientation quaternion ``q`` with its roll / pitch / yaw from the anchor clipped to the limits."""
        if self._rot_limits is None:
            return q
        rpy = euler_zyx(self.anchor_mat.T @ quat_to_mat(q))
        clipped = np.clip(rpy, -self._rot_limits, self._rot_limits)
        if np.array_equal(clipped, rpy):
            return q
        out = np.zeros(4)
        mujoco.mju_mat2Quat(out, (self.anchor_mat @ mat_from_euler_zyx(clipped)).reshape(9))
        return out

    def apply(self, action) -> np.ndarray:
        """Validate and apply one action; returns the clipped action."""
        a = validate_action(action)
        cfg = self.config
        tcp = self.data.site_xpos[self.tcp_id]
        # translation: accumulate, then clamp to the pose limits and to a ball around the tcp
        pos = self.clamp_position(self.data.mocap_pos[self.mocap_id] + cfg.pos_scale * a[:3])
        err = pos - tcp
        n = np.linalg.norm(err)
        if n > cfg.max_pos_error:
            pos = tcp + err * (cfg.max_pos_error / n)
        self.data.mocap_pos[self.mocap_id] = self.clamp_position(pos)
        # rotation: world-frame axis-angle on the left, then clamp the angle to the tcp
        dq = np.zeros(4)
        mujoco.mju_axisAngle2Quat(dq, a[3:6] / (np.linalg.norm(a[3:6]) + 1e-12),
                                  cfg.rot_scale * np.linalg.norm(a[3:6]))
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, dq, self.data.mocap_quat[self.mocap_id])
        mujoco.mju_normalize4(q)
        q = self.clamp_quat(q)
        tq = self.tcp_quat
        mujoco.mju_negQuat(self._tmp_q, tq)
        mujoco.mju_mulQuat(self._tmp_q2, q, self._tmp_q)  # rotation from tcp to target
        vel = np.zeros(3)
        mujoco.mju_quat2Vel(vel, self._tmp_q2, 1.0)
        ang = np.linalg.norm(vel)
        if ang > cfg.max_rot_error:
            mujoco.mju_axisAngle2Quat(self._tmp_q, vel / ang, cfg.max_rot_error)
            mujoco.mju_mulQuat(q, self._tmp_q, tq)
        self.data.mocap_quat[self.mocap_id] = q
        if a[6] > GRIPPER_THRESHOLD:
            self.data.ctrl[self.grip_act] = FINGER_TRAVEL
        elif a[6] < -GRIPPER_THRESHOLD:
            self.data.ctrl[self.grip_act] = 0.0
        return a

    @property
    def gripper_command_closed(self) -> bool:
        """Whether the gripper is currently commanded closed."""
        return bool(self.data.ctrl[self.grip_act] > 0.5 * FINGER_TRAVEL)

    def delta_action_to(
        self, pos: np.ndarray, mat: np.ndarray | None = None, gripper: float = -1.0,
        *, from_target: bool = True,
    ) -> np.ndarray:
        """The action that moves the target towards ``pos`` (and ``mat``), clipped to one step.

        Used by the scripted experts: ``a = clip((goal - target) / pos_scale, -1, 1)``.

        Args:
            pos: desired TCP position.
            mat: desired TCP rotation matrix (``None`` keeps the orientation).
            gripper: gripper command in ``[-1, 1]``.
            from_target: measure the error from the current target (default) or the TCP.
        """
        cfg = self.config
        ref = self.data.mocap_pos[self.mocap_id] if from_target else self.tcp_pos
        a = np.zeros(ACTION_DIM)
        a[:3] = np.clip((np.asarray(pos) - ref) / cfg.pos_scale, -1.0, 1.0)
        if mat is not None:
            cur = self.data.mocap_quat[self.mocap_id] if from_target else self.tcp_quat
            qd = np.zeros(4)
            mujoco.mju_mat2Quat(qd, np.asarray(mat, dtype=np.float64).reshape(9))
            mujoco.mju_negQuat(self._tmp_q, cur)
            mujoco.mju_mulQuat(self._tmp_q2, qd, self._tmp_q)
            vel = np.zeros(3)
            mujoco.mju_quat2Vel(vel, self._tmp_q2, 1.0)
            a[3:6] = np.clip(vel / cfg.rot_scale, -1.0, 1.0)
        a[6] = gripper
        return a
