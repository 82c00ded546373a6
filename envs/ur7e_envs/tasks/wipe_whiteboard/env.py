"""Wipe Whiteboard env: the scene, reset, physics hooks, marker clearing and evaluation."""

from __future__ import annotations

import math
from typing import ClassVar

import mujoco
import numpy as np

from ...base import HeldToolTaskEnv, TaskStatus, UR7eTaskEnv
from ...control import ControlConfig
from ...robot import FINGER_TRAVEL, GRIPPER_STROKE, ImpedanceGains, solve_ik
from ...rotations import axis_angle_mat, mat_to_quat
from .expert import WipeWhiteboardExpert
from .scene import (
    BOARD_X,
    CLEAR_GAP,
    ERASER_HALF,
    F_MAX,
    F_MIN,
    GRID_SHAPE,
    GRIP_WIDTH_RANGE,
    HOLD_OFFSET,
    LOST_CONTACT_STEPS,
    REGION_CY_RANGE,
    REGION_CZ_RANGE,
    REGION_SIZE,
    SUCCESS_FRACTION,
    WIPE_MAT,
    WIPE_Q_SEED,
    WRIST_2_RANGE,
    scene_parts,
)

__all__ = ["WipeWhiteboardEnv"]


class WipeWhiteboardEnv(WipeWhiteboardExpert, HeldToolTaskEnv):
    """Wipe the marked region of a vertical whiteboard with the held eraser.

    Scene: a whiteboard (front face ``x = 0.70``, y in [-0.34, 0.34], z in [0, 0.46]), a
    10 x 7 grid of markers over 15 x 10 cm, and a 50 x 24 x 24 mm eraser held in the
    closed gripper, its 50 x 24 mm felt face 22 mm past the TCP. Control: K = 800 N/m,
    30 N force cap, target within 4 cm of the TCP (so a policy can push past ``F_MAX``),
    pose limits in :attr:`default_control`; a task joint limit keeps
    wrist 2 in [-pi + 0.3, -0.3] (off its singularities, so random rotations cannot flip
    the wrist into a configuration that swings it into the board). The hand stays closed on
    the eraser (default); with ``allow_release=True`` opening the gripper (``a[6] < -0.5``)
    drops it and closing the pads around it (top-down) re-welds it in whatever pose it was
    grasped (regrasping from the table needs a ``control`` whose box reaches the table).

    Args:
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        image_size: camera resolution in pixel modes.
        render_mode: ``None`` or ``"rgb_array"``.
        control: override of :attr:`default_control`.
        allow_release: a gripper command ``< -0.5`` opens the hand and drops the eraser;
            ``False`` (default) keeps it clamped whatever the command.

    Reset ranges (``rng`` = the env's ``np_random``):

    * region centre: y ~ U(-0.08, 0.08), z ~ U(0.23, 0.29) (on the board plane);
    * TCP: tool pointing at the board (+x), tilted by a random rotation of U(0, 8) degrees
      about a random axis; x ~ U(0.50, 0.57) (eraser face 11-18 cm in front of the
      board), y = region y + U(-0.10, 0.10), z ~ U(0.19, 0.34);
    * the eraser is in the closed hand (weld active).

    Success: >= 95 % of the markers cleared. A marker clears while it lies inside the
    eraser face (within 3 mm of its plane) and the force averaged over the control period
    is in the band ``F_MIN`` = 3 N to ``F_MAX`` = 25 N. A step above ``F_MAX`` is unsafe
    and clears nothing (package docstring: it no longer fails the episode).

    Flags in ``info``: ``cleared_fraction``, ``mean_normal_force`` (this step, N),
    ``max_force`` (episode, N), ``in_band`` (F_MIN <= F <= F_MAX), ``over_force`` (this
    step above F_MAX; also ``unsafe``), ``over_force_steps`` (episode count),
    ``lost_contact`` (had contact, then < F_MIN for >= 3 steps while markers remain),
    ``eraser_held``, ``marker_distance`` (eraser face to the nearest remaining marker, m).

    Progress: ``0.1 * approach + 0.9 * cleared_fraction`` where ``approach`` (best so far
    in the episode) is ``0.6 * (1 - tanh(d / 8 cm)) + 0.4 * min(F / F_MIN, 1)`` with ``d``
    the face-to-nearest-remaining-marker distance, 0 while the eraser is not held. It
    never decreases.

    State features (16): region centre (x, y, z) and extents (y, z); eraser position
    relative to the region centre (3) and quaternion (4); bounding box of the remaining
    (visible) markers relative to the region centre (y min, y max, z min, z max; zeros when
    none remain).

    Expert (closed loop, phase from the state; its only memory is the sweep direction,
    re-derived from the remaining markers): if the eraser is not held, regrasp it top-down
    across its width (one lying against the board is first dragged 8 cm away with the
    closed, pitched fingertips); else orient the face that sticks out of the hand towards
    the board (long side horizontal), line up in front of the nearest end of an outer
    raster column, touch down gently, press to 12 mm behind the surface (~9.6 N) and sweep
    boustrophedon vertical strokes (~1 cm / step) over the bounding box of the *remaining*
    markers, re-planned every step.

    Examples:
        >>> env = WipeWhiteboardEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs["state"].shape, info["cleared_fraction"]
        ((38,), 0.0)
    """

    task_name: ClassVar[str] = "WipeWhiteboard"
    #: the discrete failure events whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ("over_force", "lost_contact")
    instruction: ClassVar[str] = "wipe the marked region off the whiteboard with the eraser"
    horizon: ClassVar[int] = 200
    scene_camera: ClassVar[tuple] = ((0.25, -0.75, 0.62), (0.6, 0.0, 0.2))
    #: pose limits: a 27 x 44 x 26 cm box in front of the board; roll / pitch / yaw +-0.1 rad
    #: around the untilted wiping orientation (the reset tilts up to 8 deg, the expert levels it)
    default_control: ClassVar[ControlConfig] = ControlConfig(
        workspace_low=(0.45, -0.22, 0.14),
        workspace_high=(0.72, 0.22, 0.40),
        rot_limits=(0.1, 0.1, 0.1),
        max_pos_error=0.04,
        gains=ImpedanceGains(stiffness=800.0, damping=70.0, force_cap=30.0),
    )
    task_feature_dim: ClassVar[int] = 16
    task_frame_features: ClassVar[tuple[int, int] | None] = (0, 3)  # the region centre
    #: snapshot: the marked region, the wiped markers, the start pose and the force / contact /
    #: sweep bookkeeping; model: the region's placement, the markers' colours (wiped ones are
    #: transparent) and the eraser weld
    _snapshot_attrs: ClassVar[tuple[str, ...]] = (
        "_region_c", "_cleared", "_start_pose", "_f_acc", "_force", "_max_force", "_over_steps",
        "_had_contact", "_low_steps", "_approach_best", "_sweep_dir",
    )
    _snapshot_model_fields: ClassVar[tuple[str, ...]] = (
        *UR7eTaskEnv._snapshot_model_fields, "body_pos", "geom_rgba",
    )
    needs_substep_hook: ClassVar[bool] = True

    # ------------------------------------------------------------------ scene
    def _scene_parts(self) -> dict[str, str]:
        return scene_parts()

    def _task_setup(self) -> None:
        m = self.model
        # task joint limit: keep wrist 2 off its singularities (0 and -pi) so that no action
        # sequence can flip the wrist into the configuration that swings it into the board
        j = m.joint("wrist_2").id
        m.jnt_limited[j] = 1
        m.jnt_range[j] = WRIST_2_RANGE
        self._wrist2_qadr = int(m.jnt_qposadr[j])
        nu, nv = GRID_SHAPE
        self._marks_body = m.body("marks").id
        self._marker_gids = np.array([m.geom(f"marker_{j}_{i}").id for j in range(nv) for i in range(nu)])
        us = np.linspace(-REGION_SIZE[0] / 2, REGION_SIZE[0] / 2, nu)
        vs = np.linspace(-REGION_SIZE[1] / 2, REGION_SIZE[1] / 2, nv)
        uu, vv = np.meshgrid(us, vs)
        #: marker centres relative to the region centre, in board coordinates (u = y, v = z)
        self._marker_uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
        for g, (u, v) in zip(self._marker_gids, self._marker_uv, strict=True):
            m.geom_pos[g] = (-0.0006, u, v)
        self._marker_rgba = m.geom_rgba[self._marker_gids].copy()
        self._eraser_body = m.body("eraser").id
        self._eraser_geom = m.geom("eraser").id
        self._board_geom = m.geom("board").id
        self._weld = "eraser_grasp"
        self._weld_id = m.equality(self._weld).id
        s = m.sensor("eraser_board")
        self._fn_adr = int(s.adr[0])  # world x component of the net force = normal force
        self._cleared = np.zeros(len(self._marker_gids), dtype=bool)
        self._region_c = np.array([BOARD_X, 0.0, 0.24])
        self._start_pose: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.eye(3))
        self._clear_contact_state()

    def _clear_contact_state(self) -> None:
        """Per-episode force / contact / sweep bookkeeping back to its start values."""
        self._f_acc = 0.0
        self._force = 0.0
        self._max_force = 0.0
        self._over_steps = 0
        self._had_contact = False
        self._low_steps = 0
        self._approach_best = 0.0
        self._sweep_dir = 0

    # ------------------------------------------------------------------ reset
    def _reset_task(self, rng: np.random.Generator):
        m = self.model
        cy = rng.uniform(*REGION_CY_RANGE)
        cz = rng.uniform(*REGION_CZ_RANGE)
        self._region_c = np.array([BOARD_X, cy, cz])
        m.body_pos[self._marks_body] = self._region_c
        self._cleared[:] = False
        m.geom_rgba[self._marker_gids] = self._marker_rgba
        self._clear_contact_state()
        pos = np.array([rng.uniform(0.50, 0.57), cy + rng.uniform(-0.10, 0.10), rng.uniform(0.19, 0.34)])
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        tilt = axis_angle_mat(axis, math.radians(rng.uniform(0.0, 8.0)))
        mat = tilt @ WIPE_MAT
        self._start_pose = (pos, mat)
        return pos, mat, 1.0

    def _pose_anchor(self) -> tuple[np.ndarray, np.ndarray]:
        return self._start_pose[0], WIPE_MAT

    def _after_arm_reset(self, rng: np.random.Generator) -> None:
        m, d = self.model, self.data
        pos, mat = self._start_pose
        # the base's IK starts from the top-down home pose; re-solve in the wiping family
        solve_ik(m, d, pos, mat, q_init=WIPE_Q_SEED, iters=100)
        d.qvel[:] = 0.0
        d.qpos[self.controller.finger_qadr] = (GRIPPER_STROKE - 2 * ERASER_HALF[1] - 0.0004) / 2
        mujoco.mj_kinematics(m, d)
        tcp = d.site_xpos[self.controller.tcp_id]
        rtcp = d.site_xmat[self.controller.tcp_id].reshape(3, 3)
        self.set_free_body_pose("eraser", tcp + rtcp @ HOLD_OFFSET, mat_to_quat(rtcp))
        mujoco.mj_forward(m, d)
        self.controller.reset_target(1.0)
        self.activate_weld(self._weld)

    # ---------------------------------------------------------------- physics
    def _before_physics(self, action: np.ndarray) -> None:
        self._f_acc = 0.0
        if not self.allow_release:  # the hand stays closed on the eraser
            self.data.ctrl[self.controller.grip_act] = FINGER_TRAVEL
        # opening the gripper lets go of the eraser
        elif not self.controller.gripper_command_closed and self.data.eq_active[self._weld_id]:
            self.data.eq_active[self._weld_id] = 0

    def _substep(self) -> None:
        self._f_acc += self.data.sensordata[self._fn_adr]

    def _after_physics(self) -> None:
        d = self.data
        self._force = abs(self._f_acc) / self.control.substeps
        self._max_force = max(self._max_force, self._force)
        if not d.eq_active[self._weld_id] and self._grasp_ready():
            self.activate_weld(self._weld)
        if self._force > F_MAX:  # pressing too hard: unsafe, and it smears instead of wiping
            self._over_steps += 1
        if self._force >= F_MIN:
            self._had_contact = True
            self._low_steps = 0
            if self._force <= F_MAX:
                self._clear_markers()
        else:
            self._low_steps += 1

    def _grasp_ready(self) -> bool:
        """The closed fingers hold the eraser between the pads (weld may engage)."""
        c = self.controller
        if not c.gripper_command_closed or not GRIP_WIDTH_RANGE[0] <= c.gripper_width <= GRIP_WIDTH_RANGE[1]:
            return False
        rel = c.tcp_mat.T @ (self.data.xpos[self._eraser_body] - c.tcp_pos)
        return bool(abs(rel[0]) < 0.03 and abs(rel[1]) < 0.008 and -0.03 < rel[2] < 0.02)

    # ---------------------------------------------------------------- markers
    def _board_face(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The eraser face looking into the board: centre, in-plane axes and half sizes."""
        r = self.data.xmat[self._eraser_body].reshape(3, 3)
        dots = r[0]  # local axes' x components (the board normal is -x)
        k = int(np.argmax(np.abs(dots)))
        s = 1.0 if dots[k] >= 0 else -1.0
        centre = self.data.xpos[self._eraser_body] + s * ERASER_HALF[k] * r[:, k]
        others = [i for i in range(3) if i != k]
        return centre, r[:, others].T, ERASER_HALF[others]

    def _marker_world(self) -> np.ndarray:
        c = self._region_c
        uv = self._marker_uv
        return np.stack([np.full(len(uv), BOARD_X - 0.0006), c[1] + uv[:, 0], c[2] + uv[:, 1]], axis=1)

    def _clear_markers(self) -> None:
        centre, axes, half = self._board_face()
        rel = self._marker_world() - centre
        inplane = rel @ axes.T
        inside = (np.abs(inplane[:, 0]) < half[0]) & (np.abs(inplane[:, 1]) < half[1])
        near = np.abs(rel[:, 0]) < CLEAR_GAP
        new = inside & near & ~self._cleared
        if new.any():
            self._cleared |= new
            self.model.geom_rgba[self._marker_gids[new], 3] = 0.0

    @property
    def cleared_fraction(self) -> float:
        """Fraction of the markers wiped off."""
        return float(self._cleared.mean())

    @property
    def eraser_held(self) -> bool:
        return bool(self.data.eq_active[self._weld_id])

    def _remaining_bbox(self) -> np.ndarray:
        rem = ~self._cleared
        if not rem.any():
            return np.zeros(4)
        uv = self._marker_uv[rem]
        return np.array([uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()])

    # ----------------------------------------------------------- observation
    def _task_features(self) -> np.ndarray:
        d = self.data
        q = d.xquat[self._eraser_body].copy()
        if q[0] < 0:
            q = -q
        return np.concatenate([
            self._region_c,
            REGION_SIZE,
            d.xpos[self._eraser_body] - self._region_c,
            q,
            self._remaining_bbox(),
        ])

    def _evaluate(self) -> TaskStatus:
        frac = self.cleared_fraction
        rem = ~self._cleared
        held = self.eraser_held
        centre = self._board_face()[0]
        if rem.any():
            dist = float(np.min(np.linalg.norm(self._marker_world()[rem] - centre, axis=1)))
        else:
            dist = 0.0
        f = self._force
        if held:
            approach = 0.6 * (1.0 - math.tanh(dist / 0.08)) + 0.4 * min(f / F_MIN, 1.0)
            self._approach_best = max(self._approach_best, approach)
        over = f > F_MAX
        lost = bool(self._had_contact and self._low_steps >= LOST_CONTACT_STEPS and rem.any())
        success = frac >= SUCCESS_FRACTION
        progress = 0.1 * self._approach_best + 0.9 * frac
        flags = {
            "cleared_fraction": frac,
            "mean_normal_force": float(f),
            "max_force": float(self._max_force),
            "in_band": bool(F_MIN <= f <= F_MAX),
            "over_force": bool(over),
            "over_force_steps": int(self._over_steps),
            "lost_contact": lost,
            "eraser_held": held,
            "marker_distance": dist,
        }
        return TaskStatus(success=bool(success), progress=float(progress), flags=flags, unsafe=bool(over))
