"""Wipe Whiteboard: wipe a marked region off a vertical whiteboard with a held eraser.

The paper's contact-rich task (appendix "Task Suite"): "The arm holds an eraser and must
wipe a marked region on a vertical whiteboard while maintaining contact force." Modelled
after notes/mujoco.md section 5:

* a whiteboard standing on the table in front of the robot, its front face the plane
  ``x = BOARD_X`` (normal ``-x``, facing the robot); the arm wipes with the tool pointing
  horizontally along ``+x``;
* the eraser: a 50 x 24 x 24 mm felt bar held across its width by the closed gripper
  (weld equality). By default the hand stays closed on it whatever the gripper command
  (``allow_release=False``, HIL-SERL's ``GripperCloseEnv``: the tool is held for the whole
  episode, and the pose limits keep the TCP >= 14 cm above the table, where a dropped eraser
  lies out of reach); with ``allow_release=True`` opening the gripper drops it;
* the marked region: a grid of visual-only marker geoms (``contype 0``) on the board.
  A marker clears while its centre lies inside the eraser face touching the board (within
  ``CLEAR_GAP`` of the face plane) *and* the eraser-board normal force averaged over the
  control period is in the band ``[F_MIN, F_MAX]``; cleared markers turn transparent.

Over-force: a control step whose averaged normal force exceeds ``F_MAX`` is a safety
violation (``info["unsafe"]``, ``over_force``; counted in ``over_force_steps``) and clears
nothing, but does not fail the episode: the simulated operator takes over at once (after its
reaction delay) and the wipe can still be completed. Earlier, success required that *no*
step of the episode exceeded ``F_MAX``, so a single early over-force step silently doomed the
whole 200-step episode (eraser clamped, uniform-random policy with the operator: 9 of 20 episodes
wiped 100% of the region and still failed).

The eraser-board force comes from a MuJoCo ``contact`` sensor (computed in C) summed over
the physics substeps, because box-on-box contacts flicker while sliding (notes section 5):
only the period average is meaningful.
"""

from __future__ import annotations

import logging
import math
from typing import ClassVar

import mujoco
import numpy as np

from ..base import TaskStatus, UR7eTaskEnv, top_down_mat
from ..control import ControlConfig, rotation_angle_between
from ..robot import FINGER_TRAVEL, GRIPPER_STROKE, ImpedanceGains, solve_ik

__all__ = [
    "BOARD_X",
    "ERASER_HALF",
    "F_MIN",
    "F_MAX",
    "GRID_SHAPE",
    "REGION_SIZE",
    "WipeWhiteboardEnv",
]

logger = logging.getLogger(__name__)

#: x of the board's front face [m] (the face looks along -x, towards the robot)
BOARD_X = 0.70
#: half width (along y) and height of the board [m]
BOARD_HALF_W, BOARD_H = 0.34, 0.46
#: eraser half extents: long axis (x), grip width (y), depth (z) [m]
ERASER_HALF = np.array([0.025, 0.012, 0.012])
#: markers: columns along world y, rows along world z
GRID_SHAPE = (10, 7)
#: size of the marked region (y extent, z extent) [m], marker centres span it
REGION_SIZE = (0.15, 0.10)
#: half size of the square marker dots [m] (boxes: cylinders cost ~10 ms per frame on llvmpipe)
MARKER_HALF = 0.0055
#: ranges of the marked region's centre (y, z) [m]; low enough rows would put the arm's
#: wrist (which hangs ~10 cm below a horizontal tool) on the table
REGION_CY_RANGE = (-0.08, 0.08)
REGION_CZ_RANGE = (0.23, 0.29)
#: period-averaged normal force band [N]: markers clear at >= F_MIN, > F_MAX is unsafe
F_MIN, F_MAX = 3.0, 25.0
#: a marker clears within this distance of the eraser face plane [m]
CLEAR_GAP = 0.003
SUCCESS_FRACTION = 0.95
#: consecutive steps below F_MIN (after contact) that count as lost contact
LOST_CONTACT_STEPS = 3
#: eraser centre in the tool frame when held nominally: 10 mm past the TCP, so its face
#: sticks out 22 mm past the TCP, ~6 mm past the fingertips
HOLD_OFFSET = np.array([0.0, 0.0, 0.010])
#: the weld engages when the fingers close to a pad gap in this range around the eraser [m]
GRIP_WIDTH_RANGE = (0.015, 0.036)
#: a dropped eraser closer to the board than this (centre x) is first dragged away from it:
#: the gripper needs room for a top-down regrasp
DRAG_X = 0.62

# joint seed of the "tool horizontal, pointing +x" configuration family reached from the
# top-down home pose by pitching the wrist up (elbow up, wrist behind and below the tool):
# well conditioned over the board, and top-down grasps keep the wrist towards the base
# (wrist 1 and wrist 3 are taken mid-range, so random rotations don't wind them to a limit)
_WIPE_Q_SEED = np.array([-0.436, -0.958, 2.423, 1.677, -1.134, 0.0])
# tool rotation for wiping with the nominal grasp: tool x = -y (eraser long axis
# horizontal, so a dropped eraser lands on a long side), tool y = -z (fingers close
# vertically), tool z = +x (into the board)
_WIPE_MAT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

#: task-specific software limit of the wrist_2 joint [rad] (UR e-series safety joint limits)
WRIST_2_RANGE = (-math.pi + 0.3, -0.3)

# expert parameters
_PRESS = 0.012  # target this far behind the surface: K * 12 mm ~ 9.6 N
_SWEEP = 0.0105  # in-contact target speed [m / step]
_STANDOFF = 0.03  # face gap while lining up in front of a row [m]
_ROW_MARGIN = 0.007  # columns keep markers this far inside the face's long half
_OVERSHOOT = 0.006  # sweep past the last marker of a row [m]
_TOUCH_LEAD = 0.008  # near the board the target leads the tcp by at most this [m]


def _rot_mat_from_axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis, angle)
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, q)
    return m.reshape(3, 3)


class WipeWhiteboardEnv(UR7eTaskEnv):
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
    and clears nothing (module docstring: it no longer fails the episode).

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
    _snapshot_config_attrs: ClassVar[tuple[str, ...]] = ("allow_release",)
    needs_substep_hook: ClassVar[bool] = True

    def __init__(
        self,
        obs_mode: str = "state",
        image_size: int = 128,
        render_mode: str | None = None,
        control: ControlConfig | None = None,
        *,
        allow_release: bool = False,
    ):
        #: a gripper command < 0 drops the eraser (default False: the hand stays closed on it
        #: whatever the command, as HIL-SERL's ``GripperCloseEnv``)
        self.allow_release = bool(allow_release)
        super().__init__(obs_mode=obs_mode, image_size=image_size, render_mode=render_mode, control=control)

    @property
    def uses_gripper(self) -> bool:  # type: ignore[override]
        """The gripper matters only if opening it drops the eraser (``allow_release``)."""
        return self.allow_release

    # ------------------------------------------------------------------ scene
    def _scene_parts(self) -> dict[str, str]:
        nu, nv = GRID_SHAPE
        markers = []
        for j in range(nv):
            for i in range(nu):
                markers.append(
                    f'<geom name="marker_{j}_{i}" type="box" size="0.0004 {MARKER_HALF} {MARKER_HALF}" '
                    f'pos="-0.0006 0 0" rgba="0.1 0.2 0.75 1" '
                    f'contype="0" conaffinity="0" group="1"/>'
                )
        bw, bh = BOARD_HALF_W, BOARD_H
        worldbody = f"""
<body name="board" pos="{BOARD_X + 0.01} 0 {bh / 2}">
  <geom name="board" type="box" size="0.01 {bw} {bh / 2}" rgba="0.96 0.96 0.95 1"
        friction="0.3 0.005 0.0001" solref="0.005 1" contype="1" conaffinity="7"/>
  <geom name="board_frame_top" type="box" pos="0 0 {bh / 2}" size="0.014 {bw + 0.012} 0.008"
        rgba="0.6 0.62 0.65 1" contype="0" conaffinity="0"/>
  <geom name="board_frame_l" type="box" pos="0 {-bw - 0.006} 0" size="0.014 0.006 {bh / 2}"
        rgba="0.6 0.62 0.65 1" contype="0" conaffinity="0"/>
  <geom name="board_frame_r" type="box" pos="0 {bw + 0.006} 0" size="0.014 0.006 {bh / 2}"
        rgba="0.6 0.62 0.65 1" contype="0" conaffinity="0"/>
</body>
<body name="marks" pos="{BOARD_X} 0 0.24">
  {"".join(markers)}
</body>
<body name="eraser" pos="0.45 0.3 0.3">
  <freejoint name="eraser"/>
  <inertial pos="0 0 0" mass="0.05" diaginertia="1.2e-5 1.2e-5 5e-6"/>
  <geom name="eraser" type="box" size="{ERASER_HALF[0]} {ERASER_HALF[1]} {ERASER_HALF[2]}"
        rgba="0.15 0.3 0.65 1" friction="0.3 0.005 0.0001" solref="0.005 1" contype="4" conaffinity="5"/>
  <geom name="eraser_felt" type="box" pos="0 0 {ERASER_HALF[2] - 0.0015}"
        size="{ERASER_HALF[0] + 0.0003} {ERASER_HALF[1] + 0.0003} 0.0018"
        rgba="0.35 0.35 0.37 1" contype="0" conaffinity="0"/>
</body>"""
        return {
            "worldbody": worldbody,
            "equality": '<weld name="eraser_grasp" body1="gripper" body2="eraser" active="false" '
            'solref="0.004 1" solimp="0.99 0.999 0.0005"/>',
            "sensors": '<contact name="eraser_board" geom1="eraser" geom2="board" data="force" reduce="netforce"/>',
        }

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
        tilt = _rot_mat_from_axis_angle(axis, math.radians(rng.uniform(0.0, 8.0)))
        mat = tilt @ _WIPE_MAT
        self._start_pose = (pos, mat)
        return pos, mat, 1.0

    def _pose_anchor(self) -> tuple[np.ndarray, np.ndarray]:
        return self._start_pose[0], _WIPE_MAT

    def _after_arm_reset(self, rng: np.random.Generator) -> None:
        m, d = self.model, self.data
        pos, mat = self._start_pose
        # the base's IK starts from the top-down home pose; re-solve in the wiping family
        solve_ik(m, d, pos, mat, q_init=_WIPE_Q_SEED, iters=100)
        d.qvel[:] = 0.0
        d.qpos[self.controller.finger_qadr] = (GRIPPER_STROKE - 2 * ERASER_HALF[1] - 0.0004) / 2
        mujoco.mj_kinematics(m, d)
        tcp = d.site_xpos[self.controller.tcp_id]
        rtcp = d.site_xmat[self.controller.tcp_id].reshape(3, 3)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, rtcp.reshape(9))
        self.set_free_body_pose("eraser", tcp + rtcp @ HOLD_OFFSET, q)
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

    # ----------------------------------------------------------------- expert
    def expert_action(self) -> np.ndarray:
        """Closed-loop scripted wiping (regrasps a dropped eraser first)."""
        if not self.eraser_held:
            return self._expert_regrasp()
        return self._expert_wipe()

    def _held_face(self) -> tuple[int, float]:
        """Local eraser axis (and sign) of the face that sticks out along the tool axis."""
        c = self.controller
        r_rel = c.tcp_mat.T @ self.data.xmat[self._eraser_body].reshape(3, 3)
        dots = r_rel[2]
        k = int(np.argmax(np.abs(dots)))
        return k, (1.0 if dots[k] >= 0 else -1.0)

    def _expert_wipe(self) -> np.ndarray:
        c, d = self.controller, self.data
        r_tcp, p_tcp = c.tcp_mat, c.tcp_pos
        r_e = d.xmat[self._eraser_body].reshape(3, 3)
        p_e = d.xpos[self._eraser_body]
        r_rel = r_tcp.T @ r_e
        k, s = self._held_face()
        others = [i for i in range(3) if i != k]
        # the face's longer in-plane axis goes horizontal: strokes are vertical (along z),
        # stroke columns are stacked along the board's horizontal axis (world y)
        long_ax, short_ax = (others if ERASER_HALF[others[0]] >= ERASER_HALF[others[1]] else others[::-1])
        half_long, half_short = ERASER_HALF[long_ax], ERASER_HALF[short_ax]
        cols = np.zeros((3, 3))
        cols[:, k] = s * np.array([1.0, 0.0, 0.0])
        sy = 1.0 if r_e[1, long_ax] >= 0 else -1.0
        cols[:, long_ax] = sy * np.array([0.0, 1.0, 0.0])
        j = short_ax
        cols[:, j] = np.cross(cols[:, (j + 1) % 3], cols[:, (j + 2) % 3])
        r_tcp_des = cols @ r_rel.T
        face_tcp = r_rel @ (s * ERASER_HALF[k] * np.eye(3)[k]) + r_tcp.T @ (p_e - p_tcp)
        off_des = r_tcp_des @ face_tcp  # tcp -> face centre at the desired orientation
        face = p_tcp + r_tcp @ face_tcp
        rot_err = rotation_angle_between(r_tcp, r_tcp_des)
        q_w2 = d.qpos[self._wrist2_qadr]
        if rot_err > 0.4 and min(q_w2 - WRIST_2_RANGE[0], WRIST_2_RANGE[1] - q_w2) < 0.1:
            # the direct rotation runs into the wrist limit: go through tool-down first
            yaw = math.atan2(r_tcp[1, 0], r_tcp[0, 0])
            goal = np.array([min(p_tcp[0], BOARD_X - 0.1), p_tcp[1], max(p_tcp[2], 0.15)])
            return c.delta_action_to(goal, top_down_mat(yaw), 1.0)
        cy, cz = self._region_c[1], self._region_c[2]
        fu, fv = face[1] - cy, face[2] - cz
        gap = BOARD_X - face[0]
        if not (~self._cleared).any():  # done: hold still against the board
            return c.delta_action_to(c.target_pos, r_tcp_des, 1.0)
        target = c.target_pos
        if gap < 0.006 and rot_err < 0.15:
            # in contact: sweep the raster at a moderate speed, pressing into the board
            gu, gv = self._sweep_goal(fu, fv, half_long, half_short)
            goal = np.array([0.0, cy + gu, cz + gv]) - off_des
            step = goal - target
            step[0] = 0.0
            n = np.linalg.norm(step)
            if n > _SWEEP:
                step *= _SWEEP / n
            want = target + step
            want[0] = BOARD_X + _PRESS - off_des[0]
            return c.delta_action_to(want, r_tcp_des, 1.0)
        # free space: line up in front of the nearest end of an outer column, then go in
        eu, ev = self._entry_point(fu, fv, half_long, half_short)
        err = math.hypot(fu - eu, fv - ev)
        if err < 0.012 and rot_err < 0.1:
            x_face = BOARD_X + _PRESS
        elif rot_err > 0.3:
            x_face = BOARD_X - 0.08
        else:
            x_face = BOARD_X - _STANDOFF
        goal = np.array([x_face, cy + eu, cz + ev]) - off_des
        if gap < 0.03 and err > 0.02:  # don't drag the face across the board in free mode
            goal[0] = min(goal[0], p_tcp[0] - 0.01)
        if p_tcp[2] < 0.10 and rot_err > 0.3:  # near the table: lift before turning
            goal = np.array([min(p_tcp[0], BOARD_X - 0.1), p_tcp[1], 0.2])
        if gap < 0.04:  # touch down gently: keep the target close ahead of the tcp
            goal[0] = min(goal[0], p_tcp[0] + _TOUCH_LEAD)
        return c.delta_action_to(goal, r_tcp_des, 1.0)

    # The raster planner works in board coordinates (u = y, v = z) relative to the region
    # centre: stroke columns at u positions, strokes along v, over the remaining markers.
    def _columns(self, half_long: float) -> np.ndarray:
        """Column positions (u) covering the bounding box of the remaining markers."""
        bb = self._remaining_bbox()
        u0, u1 = bb[0], bb[1]
        h = half_long - min(_ROW_MARGIN, 0.3 * half_long)
        span = u1 - u0
        if span <= 2 * h:
            return np.array([(u0 + u1) / 2])
        n = int(math.ceil((span - 2 * h) / (2 * h))) + 1
        return np.linspace(u0 + h, u1 - h, n)

    def _band(self, u_col: float, half_long: float) -> np.ndarray:
        rem = ~self._cleared
        return rem & (np.abs(self._marker_uv[:, 0] - u_col) < half_long - 0.003)

    def _column_u(self, u_col: float, band: np.ndarray, half_long: float) -> float:
        """Keep every marker of the column's band inside the face (adapts to leftovers)."""
        us = self._marker_uv[band, 0]
        h = half_long - min(_ROW_MARGIN, 0.3 * half_long)
        lo, hi = us.max() - h, us.min() + h
        return float(np.clip(u_col, lo, hi)) if lo <= hi else float((us.max() + us.min()) / 2)

    def _entry_point(self, fu: float, fv: float, half_long: float, half_short: float) -> tuple[float, float]:
        cols = self._columns(half_long)
        best, best_d = (0.0, 0.0), np.inf
        for u_col in (cols[0], cols[-1]):
            band = self._band(u_col, half_long)
            if not band.any():
                continue
            vs = self._marker_uv[band, 1]
            u = self._column_u(u_col, band, half_long)
            for v in (vs.min() - half_short * 0.5, vs.max() + half_short * 0.5):
                dd = math.hypot(u - fu, v - fv)
                if dd < best_d:
                    best, best_d = (u, v), dd
        return best

    def _sweep_goal(self, fu: float, fv: float, half_long: float, half_short: float) -> tuple[float, float]:
        cols = self._columns(half_long)
        # the nearest column that still has markers in its band
        for i in np.argsort(np.abs(cols - fu)):
            band = self._band(cols[i], half_long)
            if band.any():
                break
        u_goal = self._column_u(cols[i], band, half_long)
        vs = self._marker_uv[band, 1]
        if abs(fu - u_goal) > 0.008:  # change columns first (staying in contact)
            self._sweep_dir = 0
            return u_goal, float(np.clip(fv, vs.min(), vs.max()))
        ahead = (vs - fv) * self._sweep_dir > -half_short * 0.8
        if self._sweep_dir == 0 or not ahead.any():
            self._sweep_dir = 1 if (fv - vs.min()) <= (vs.max() - fv) else -1
        v_goal = vs.max() + _OVERSHOOT if self._sweep_dir > 0 else vs.min() - _OVERSHOOT
        return u_goal, float(v_goal)

    def _expert_regrasp(self) -> np.ndarray:
        """Top-down grasp of the eraser wherever it lies, across a 24 mm side."""
        c, d = self.controller, self.data
        r_e = d.xmat[self._eraser_body].reshape(3, 3)
        p_e = d.xpos[self._eraser_body].copy()
        p_tcp, r_tcp = c.tcp_pos, c.tcp_mat
        top = p_e[2] + float(np.abs(r_e[2]) @ ERASER_HALF)
        if p_e[0] > DRAG_X and top < 0.06:
            return self._expert_drag(p_e, top)
        # grip across the width: tool x along the long axis (standing on end: along a side)
        ax = r_e[:, 0] if abs(r_e[2, 0]) < 0.7 else r_e[:, 1]
        yaw = math.atan2(ax[1], ax[0])
        cur_yaw = math.atan2(r_tcp[1, 0], r_tcp[0, 0])
        if abs((yaw + math.pi - cur_yaw + math.pi) % (2 * math.pi) - math.pi) < abs(
            (yaw - cur_yaw + math.pi) % (2 * math.pi) - math.pi
        ):
            yaw += math.pi
        r_g = top_down_mat(yaw)
        bottom = 2 * p_e[2] - top
        grasp_z = max(bottom + 0.022, 0.018)
        hover_z = max(grasp_z + 0.07, 0.10)
        rot_err = rotation_angle_between(r_tcp, r_g)
        exy = float(np.linalg.norm(p_tcp[:2] - p_e[:2]))
        closing = c.gripper_command_closed
        open_enough = c.gripper_width > 0.06
        aligned = exy < 0.008 and rot_err < 0.12
        grasp = np.array([p_e[0], p_e[1], grasp_z])
        settled = abs(p_tcp[2] - grasp_z) < 0.003 and np.linalg.norm(c.tcp_velocity()[:3]) < 0.02
        if aligned and (closing or (open_enough and settled)):
            if closing and c.gripper_width < 2 * ERASER_HALF[1] - 0.008:
                return c.delta_action_to(p_tcp + [0, 0, 0.03], r_g, -1.0)  # missed: reopen
            return c.delta_action_to(grasp, r_g, 1.0)
        if aligned and open_enough:
            a = c.delta_action_to(grasp, r_g, -1.0)
            if p_tcp[2] < grasp_z + 0.04:  # slow final descent: no overshoot into the grasp
                a[2] = max(a[2], -0.3)
            return a
        goal = np.array([p_e[0], p_e[1], hover_z])
        if p_tcp[2] < hover_z - 0.02 and (exy > 0.02 or not open_enough):
            # low and off target, or fingers still closed: rise first (closed fingers resting
            # on the eraser cannot open against friction)
            goal = np.array([p_tcp[0], p_tcp[1], hover_z])
        if p_tcp[0] > BOARD_X - 0.12 and rot_err > 0.5:  # turn away from the board first
            goal[0] = min(goal[0], BOARD_X - 0.12)
        return c.delta_action_to(goal, r_g, -1.0)

    def _expert_drag(self, p_e: np.ndarray, top: float) -> np.ndarray:
        """Drag an eraser lying against the board away from it with the closed fingertips.

        The tool is pitched 35 degrees towards the board so the gripper body stays clear of
        it; the pads press ~5 N on the eraser's top (their friction beats the table's).
        """
        c = self.controller
        p = math.radians(35.0)
        cp, sp = math.cos(p), math.sin(p)
        r_d = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]]) @ top_down_mat(0.0)
        tip_off = 0.016 * r_d[:, 2] - 0.010 * r_d[:, 0]  # tcp -> lowest fingertip corner
        p_tcp = c.tcp_pos
        tip = p_tcp + tip_off
        rot_err = rotation_angle_between(c.tcp_mat, r_d)
        if not c.gripper_command_closed or c.gripper_width > 0.01 or rot_err > 0.15:
            # close the (empty) hand and line up above the eraser, well clear of it
            goal_tip = np.array([min(p_e[0], BOARD_X - 0.03), p_e[1], max(top + 0.05, tip[2])])
            if math.hypot(*(tip[:2] - goal_tip[:2])) > 0.03:
                goal_tip[2] = max(top + 0.06, 0.1)
            return c.delta_action_to(goal_tip - tip_off, r_d, 1.0)
        exy = math.hypot(tip[0] - p_e[0], tip[1] - p_e[1])
        if exy > 0.015 and tip[2] < top + 0.015:  # slipped off (or rolled it): lift, retry
            return c.delta_action_to(np.array([tip[0], tip[1], top + 0.03]) - tip_off, r_d, 1.0)
        if tip[2] > top + 0.004:
            goal_tip = np.array([p_e[0], p_e[1], top - 0.006 if exy < 0.008 else top + 0.03])
            a = c.delta_action_to(goal_tip - tip_off, r_d, 1.0)
            a[2] = max(a[2], -0.4)
            return a
        # pressing on the top: pull towards the robot, a centimetre per step
        goal = np.array([c.target_pos[0] - 0.01, p_e[1], top - 0.006]) - tip_off
        goal[0] = min(goal[0], p_e[0] - 0.02 - tip_off[0])
        goal[1] = p_e[1] - tip_off[1]
        return c.delta_action_to(goal, r_d, 1.0)
