"""Tube Insertion: insert the rigid plug at the end of a flexible tube into a chamfered port.

The scene (primitive geoms only):

* a **port** standing on the table: a round hole for the 5 mm-radius plug with 0.75 mm radial
  clearance to the flats of the 16-sided hole (0.86 mm to its corners), 20 mm deep, built
  from 16 straight wall boxes, 16 tilted 45 degree boxes forming a 3 mm entry chamfer, 16
  top-ring boxes and a floor (MuJoCo primitives are convex, so a hole has to be walls;
  notes/mujoco.md section 4). Mating geoms: friction 0.3, solref 0.005;
* a **clamp** on the table holding one end of the **tube**, a chain of ``N_LINKS`` = 10
  ball-jointed capsules (4.5 cm each, touching only the table). The tube is a shape-holding
  hose: besides a small bending stiffness and damping its joints have stiff dry friction
  (``frictionloss`` 0.3 N m at the clamp down to 0.05 N m at the plug), so a released plug
  stays where it was let go (it creeps < 0.5 mm in 3 s) instead of dropping onto the table,
  and can be re-grasped;
* the **plug** at the free end of the tube: a grip block (22 x 22 x 24 mm, square section so
  either face pair can be gripped), a barb on its ``-x`` face where the tube attaches and a
  5 mm-radius capsule peg whose tip is 46 mm below the TCP. It is held by a weld equality
  (gripper -> plug) switched on when the closed fingers are around the block and off when
  the gripper command is negative.

Plug frame (``plug`` body): origin at the block centre; ``-x`` towards the barb, ``y``
across the gripped faces, ``z`` along the peg towards its tip. In the initial grasp it
coincides with the TCP frame.

Randomization at reset (uniform):

* port centre ``x in [0.42, 0.56]``, ``y in [-0.10, 0.06]`` m, port yaw in ``[-15, 15]`` deg
  (the hole is round, so yaw only turns the 16-gon and the port's appearance);
* clamp at ``port + (U(-0.05, 0.05), U(0.20, 0.26))`` m;
* plug (= TCP) position: horizontal offset 8-15 cm from the port axis in a random
  direction (rejection-sampled to the workspace, the reach of the tube and >= 12 cm from the
  clamp), peg tip 5-10 cm above the port top; tool tilt 0-6 deg about a random horizontal
  axis. The tube starts as a circular arc of its length from the clamp to the barb, bulging
  sideways (away from the port) in a plane tilted down towards the table by a random
  40-90% (as far as the table allows); the tool yaw turns the barb to meet the arc,
  +- 20 deg.

Success: the plug tip at least 90% of the port depth (18 mm) below the port top, with the
lateral error below ``SUCCESS_LATERAL`` = 1 mm (the clearance at the hole's corners plus
contact softness). The lateral error is measured on the peg axis at the centre of its
rounded tip (inside the hole it is bounded by the clearance whatever the tilt). Holding the
plug is not required.

Progress (privileged, notes section 7): ``0.4 * (1 - tanh(20 d)) + 0.2 * (1 - angle / 30
deg) + 0.4 * depth / 18 mm``, where ``d`` is the distance of the plug tip to the port mouth
(lateral error and height above the port top, so it rises during free-space motion),
``angle`` the tilt of the plug axis from the port axis and ``depth`` the insertion depth
(counted only with the tip inside the chamfer or hole). While the plug is not held it is
``0.5 * that + 0.1 * (1 - tanh(10 g))`` with ``g`` the distance of the TCP to the grasp
pose, so dropping the plug is a regression and re-grasping it shows progress.

Failure / stage flags in ``info``: ``plug_held``, ``jammed`` (plug pressed on the port, not
descending, and either off the hole, i.e. on the rim / chamfer / top with the lateral error
above the clearance, or wedged in it tilted by more than 2 deg), ``plug_dropped`` (not held
and not inserted), ``tube_buckled`` (two adjacent tube links bent by more than 100 deg),
``insertion_depth`` [m], ``lateral_error`` [m], ``axis_angle`` [rad], ``contact_force`` [N]
(normal force of the plug and gripper on the port, clamp and table) and ``unsafe``
(``contact_force`` above ``UNSAFE_FORCE`` = 30 N: the 20 N cap plus a margin).

Control (notes section 8): dt 2 ms, 50 substeps, implicitfast, elliptic cones, impratio 10;
Cartesian impedance K = 1000 N/m with a 20 N force cap. Two task-level guards keep the arm
out of states no Cartesian expert can recover from (the base controller has no null-space
posture control): the target's tool axis is kept within 45 deg of straight down, and the
elbow joint is limited to ``[0.25, pi]`` rad (elbow up).
"""

from __future__ import annotations

import logging
import math
from typing import Any, ClassVar

import mujoco
import numpy as np

from ..base import TaskStatus, UR7eTaskEnv, top_down_mat
from ..control import GRIPPER_THRESHOLD, ControlConfig
from ..robot import FINGER_TRAVEL, GRIPPER_STROKE, ImpedanceGains

__all__ = ["TubeInsertionEnv", "spiral_offset", "spiral_next_theta"]

logger = logging.getLogger(__name__)

# ----------------------------------------------------------------- geometry [m]
PLUG_RADIUS = 0.005
CLEARANCE = 0.00075  # radial, to the flats of the 16-gon
N_SIDES = 16
HOLE_RADIUS = PLUG_RADIUS + CLEARANCE  # inscribed radius of the hole
HOLE_CORNER = HOLE_RADIUS / math.cos(math.pi / N_SIDES)
CHAMFER = 0.003
PORT_DEPTH = 0.020  # floor to top, chamfer included
FLOOR_H = 0.006
PORT_TOP = FLOOR_H + PORT_DEPTH  # top plane above the table
WALL_T = 0.008
PORT_OUTER = HOLE_RADIUS + WALL_T
DEPTH_GOAL = 0.9 * PORT_DEPTH
SUCCESS_LATERAL = 0.001

BLOCK_HALF = (0.011, 0.011, 0.012)  # square section: either face pair can be gripped
PEG_TOP = 0.014  # capsule segment start (plug frame z)
PLUG_TIP = 0.046  # tip of the peg along plug z
BARB = (-0.022, 0.0, -0.004)  # tube attachment point in the plug frame (-x side)

N_LINKS = 10
LINK_LEN = 0.045
TUBE_RADIUS = 0.004
TUBE_LEN = N_LINKS * LINK_LEN
CLAMP_EXIT = np.array([0.0, -0.02, 0.045])  # tube root in the clamp frame

# ---------------------------------------------------------------- mechanics
TUBE_STIFFNESS = 0.01  # N m / rad per ball joint
TUBE_DAMPING = 0.02  # N m s / rad
TUBE_ARMATURE = 2e-4  # kg m^2 (keeps the light chain stable at dt 2 ms)
TUBE_FRICTION = (0.30, 0.05)  # frictionloss at the clamp and at the plug joint [N m]
#: a stiff dry-friction constraint: a released plug creeps < 0.5 mm in 3 s (default: 40-90 mm)
_TUBE_FRICTION_SOL = 'solreffriction="0.005 1" solimpfriction="0.9999 0.99999 0.001"'
FORCE_CAP = 20.0
MAX_TILT = math.radians(45.0)  # tool axis from straight down (target clamp)
ELBOW_MIN = 0.25  # rad, elbow joint lower limit (elbow-up configurations only)
ELBOW_MARGIN = 0.12  # rad: the expert first moves the arm away from an elbow limit
REGRASP_MAX_PITCH = math.radians(35.0)  # tool turned about the closing axis at a re-grasp (< MAX_TILT)
UNSAFE_FORCE = 30.0
SPIRAL_PITCH = 0.5 * CLEARANCE
SPIRAL_MAX_R = 0.003
JAM_TILT = math.radians(2.0)  # a plug pressed into the hole at a larger tilt wedges
BUCKLE_BEND = math.radians(100.0)  # tube kink angle between adjacent links
MATE = 'friction="0.3 0.005 0.0001" solref="0.005 1" solimp="0.95 0.99 0.0005"'

_FIXTURE = 'contype="4" conaffinity="5"'
_VISUAL = 'contype="0" conaffinity="0"'
_TUBE = 'contype="8" conaffinity="1"'  # tube touches only the table


def _yaw_mat(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _mat2quat(r: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).reshape(9))
    return q


def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation matrix taking unit vector ``a`` onto unit vector ``b``."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    s = float(np.linalg.norm(v))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # half turn about any axis perpendicular to a
        p = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        k = np.cross(a, p)
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = v / s
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def _angle(r: np.ndarray) -> float:
    return float(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))))


def _quat_fmt(q) -> str:
    return " ".join(f"{v:.9f}" for v in q)


def _port_geoms() -> str:
    """MJCF geoms of the port (frame: port axis on the table, z up)."""
    s = (f'<geom name="port_floor" type="box" pos="0 0 {FLOOR_H / 2}" '
         f'size="{PORT_OUTER + 0.003:.5f} {PORT_OUTER + 0.003:.5f} {FLOOR_H / 2}" material="port" {_FIXTURE} {MATE}/>')
    lo_h = PORT_DEPTH - CHAMFER
    w_lo = (HOLE_RADIUS + WALL_T) * math.tan(math.pi / N_SIDES) * 1.02
    up_t = WALL_T - CHAMFER
    ch_t = 0.002  # chamfer box half thickness
    ch_s = CHAMFER * math.sqrt(2.0) / 2.0  # half length along the slope
    w_ch = (HOLE_RADIUS + CHAMFER + 2 * ch_t) * math.tan(math.pi / N_SIDES) * 1.05
    for k in range(N_SIDES):
        th = 2.0 * math.pi * (k + 0.5) / N_SIDES
        c, sn = math.cos(th), math.sin(th)
        qz = np.array([math.cos(th / 2), 0.0, 0.0, math.sin(th / 2)])
        r = HOLE_RADIUS + WALL_T / 2
        s += (f'<geom name="port_wall{k}" type="box" pos="{r * c:.6f} {r * sn:.6f} {FLOOR_H + lo_h / 2:.6f}" '
              f'quat="{_quat_fmt(qz)}" size="{WALL_T / 2:.6f} {w_lo:.6f} {lo_h / 2:.6f}" material="port" {_FIXTURE} {MATE}/>')
        r = HOLE_RADIUS + CHAMFER + up_t / 2
        s += (f'<geom name="port_ring{k}" type="box" pos="{r * c:.6f} {r * sn:.6f} {PORT_TOP - CHAMFER / 2:.6f}" '
              f'quat="{_quat_fmt(qz)}" size="{up_t / 2:.6f} {w_lo:.6f} {CHAMFER / 2:.6f}" material="port" {_FIXTURE} {MATE}/>')
        # chamfer: inner face through (R, top - c) and (R + c, top), material outside/below
        n_in = np.array([c, sn, -1.0]) / math.sqrt(2.0)
        mid = np.array([(HOLE_RADIUS + CHAMFER / 2) * c, (HOLE_RADIUS + CHAMFER / 2) * sn, PORT_TOP - CHAMFER / 2])
        ctr = mid + ch_t * n_in
        qy = np.array([math.cos(math.pi / 8), 0.0, math.sin(math.pi / 8), 0.0])
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, qz, qy)
        s += (f'<geom name="port_chamfer{k}" type="box" pos="{ctr[0]:.6f} {ctr[1]:.6f} {ctr[2]:.6f}" '
              f'quat="{_quat_fmt(q)}" size="{ch_t:.6f} {w_ch:.6f} {ch_s:.6f}" material="port_chamfer" {_FIXTURE} {MATE}/>')
    s += f'<site name="port_top" pos="0 0 {PORT_TOP}" size="0.002" group="4"/>'
    return s


def _tube_xml() -> str:
    """Nested tube links (ball joints) ending in the plug body."""
    n = N_LINKS
    fl0, fl1 = TUBE_FRICTION
    s = ""
    for i in range(n):
        pos = _vec_fmt(CLAMP_EXIT) if i == 0 else f"{LINK_LEN} 0 0"
        frac = i / max(n - 1, 1)
        fl = fl0 + (fl1 - fl0) * frac
        s += (f'<body name="tube{i}" pos="{pos}">'
              f'<joint name="tube{i}" type="ball" stiffness="{TUBE_STIFFNESS}" damping="{TUBE_DAMPING}" '
              f'armature="{TUBE_ARMATURE}" frictionloss="{fl:.4f}" {_TUBE_FRICTION_SOL}/>'
              f'<geom name="tube{i}" type="capsule" fromto="0 0 0 {LINK_LEN} 0 0" size="{TUBE_RADIUS}" '
              f'material="tube" density="1100" {_TUBE}/>')
    # plug: at rest the tube runs straight into the barb on the plug's -x face
    bx, by, bz = BARB
    s += (f'<body name="plug" pos="{LINK_LEN - bx} {-by} {-bz}">'
          f'<joint name="plug" type="ball" pos="{bx} {by} {bz}" stiffness="{TUBE_STIFFNESS}" '
          f'damping="{TUBE_DAMPING}" armature="{TUBE_ARMATURE}" frictionloss="{fl1}" {_TUBE_FRICTION_SOL}/>'
          f'<geom name="plug_block" type="box" size="{BLOCK_HALF[0]} {BLOCK_HALF[1]} {BLOCK_HALF[2]}" '
          f'material="plug" density="1200" contype="4" conaffinity="5" friction="0.8 0.005 0.0001"/>'
          f'<geom name="plug_barb" type="cylinder" fromto="{-BLOCK_HALF[0] + 0.001} 0 {bz} {bx} 0 {bz}" size="0.0035" '
          f'material="plug" density="1200" {_VISUAL}/>'
          f'<geom name="plug_peg" type="capsule" fromto="0 0 {PEG_TOP} 0 0 {PLUG_TIP - PLUG_RADIUS}" '
          f'size="{PLUG_RADIUS}" material="peg" density="2700" contype="4" conaffinity="5" {MATE}/>'
          f'<site name="plug_tip" pos="0 0 {PLUG_TIP}" size="0.002" group="4"/>'
          f'</body>')
    s += "</body>" * n
    return s


def _vec_fmt(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


def _arc_angle(ratio: float) -> float:
    """Central angle ``theta`` of a circular arc with length / chord = ``ratio`` (>= 1).

    Solves ``theta / (2 sin(theta / 2)) = ratio`` on ``(0, 2 pi)``.

    Examples:
        >>> round(_arc_angle(math.pi / 2), 6)  # a half circle
        3.141593
    """
    lo, hi = 1e-6, 2.0 * math.pi - 1e-6
    for _ in range(60):
        th = 0.5 * (lo + hi)
        lo, hi = (th, hi) if th / (2.0 * math.sin(th / 2.0)) < ratio else (lo, th)
    return 0.5 * (lo + hi)


def _fabrik(points: np.ndarray, seg: float, iters: int = 60, z_min: float = 0.0) -> np.ndarray:
    """Equal-length chain through fixed end points (FABRIK), kept above ``z_min``."""
    p = points.copy()
    base, goal = p[0].copy(), p[-1].copy()
    n = len(p) - 1
    for _ in range(iters):
        p[-1] = goal
        for i in range(n - 1, -1, -1):
            d = p[i] - p[i + 1]
            p[i] = p[i + 1] + seg * d / max(np.linalg.norm(d), 1e-9)
            p[i, 2] = max(p[i, 2], z_min)
        p[0] = base
        for i in range(1, n + 1):
            d = p[i] - p[i - 1]
            p[i] = p[i - 1] + seg * d / max(np.linalg.norm(d), 1e-9)
            if i < n:
                p[i, 2] = max(p[i, 2], z_min)
        if np.linalg.norm(p[-1] - goal) < 1e-7:
            break
    return p


def spiral_offset(theta: float, pitch: float, r_max: float) -> np.ndarray:
    """Point of an Archimedean spiral ``r = pitch * theta / (2 pi)`` (radius capped).

    Args:
        theta: spiral angle [rad].
        pitch: radial distance between successive turns [m].
        r_max: largest radius [m].

    Examples:
        >>> bool(np.allclose(spiral_offset(2 * math.pi, 0.001, 0.01), [0.001, 0.0]))
        True
    """
    r = min(pitch * theta / (2.0 * math.pi), r_max)
    return r * np.array([math.cos(theta), math.sin(theta)])


def spiral_next_theta(theta: float, pitch: float, arc_step: float = 0.0006) -> float:
    """Advance the spiral angle so that the path moves about ``arc_step`` per step.

    Args:
        theta: current spiral angle [rad].
        pitch: radial distance between successive turns [m].
        arc_step: path length per step [m] (the angle step is at most 1 rad).

    Examples:
        >>> round(spiral_next_theta(0.0, 0.001), 3)
        1.0
    """
    r = pitch * theta / (2.0 * math.pi)
    return theta + min(arc_step / max(r, 1e-4), 1.0)


class TubeInsertionEnv(UR7eTaskEnv):
    """Insert the plug of a flexible tube, held in the gripper, into a chamfered port.

    See the module docstring for the scene, the randomization ranges, success, progress and
    the flags.

    Args:
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        image_size: camera resolution in pixel modes.
        render_mode: ``None`` or ``"rgb_array"``.
        control: override of :attr:`default_control`.
        allow_release: a gripper command ``< 0`` releases the plug. Default ``False``: the
            hand stays closed on it (HIL-SERL's ``GripperCloseEnv`` for insertion, as in
            RAMInsertion), so exploration cannot drop the plug onto the table, from where
            re-grasping needs tool rotations the pose limits forbid.

    Examples:
        >>> env = TubeInsertionEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs["state"].shape
        (36,)
        >>> obs, r, term, trunc, info = env.step(env.expert_action())
        >>> 0.0 <= info["progress"] <= 1.0 and info["plug_held"]
        True
    """

    task_name: ClassVar[str] = "TubeInsertion"
    instruction: ClassVar[str] = "Insert the plug at the end of the tube into the port."
    horizon: ClassVar[int] = 120
    scene_camera: ClassVar[tuple] = ((0.92, -0.30, 0.30), (0.48, 0.02, 0.06))
    #: pose limits: a 43 x 52 x 17 cm box over the port, the clamp and the tube's reach; roll /
    #: pitch +-0.08 rad around the level tool (the reset tilts up to 6 deg, the expert levels it),
    #: yaw +-0.2 rad around the reset yaw (the expert turns <= 2 deg)
    default_control: ClassVar[ControlConfig] = ControlConfig(
        workspace_low=(0.27, -0.26, 0.03),
        workspace_high=(0.70, 0.26, 0.20),
        rot_limits=(0.08, 0.08, 0.2),
        gains=ImpedanceGains(stiffness=1000.0, damping=80.0, force_cap=FORCE_CAP),
    )
    #: port position (3: centre of the port top), port yaw cos/sin (2), plug tip in the
    #: port frame (3, z = height above the port top, the depth proxy), plug axis in the
    #: port frame (3), plug block centre relative to the TCP in the world frame (3)
    task_feature_dim: ClassVar[int] = 14
    #: snapshot: port pose, tube sag, level tool rotation (pose anchor), last contact forces and
    #: the expert's spiral search state; model: port / clamp placement, the plug block's
    #: contact bits (off while held) and the grasp weld
    _snapshot_attrs: ClassVar[tuple[str, ...]] = (
        "_port_pos", "_port_yaw", "_tube_sag", "_level_mat", "_force", "_spiral_theta", "_stall_steps",
        "_last_expert_step", "_new_step",
    )
    _snapshot_model_fields: ClassVar[tuple[str, ...]] = (
        *UR7eTaskEnv._snapshot_model_fields, "body_pos", "body_quat", "geom_contype", "geom_conaffinity",
    )
    _snapshot_config_attrs: ClassVar[tuple[str, ...]] = ("allow_release",)

    # ------------------------------------------------------------------ scene
    def __init__(self, obs_mode: str = "state", image_size: int = 128, render_mode: str | None = None,
                 control: ControlConfig | None = None, *, allow_release: bool = False):
        self.allow_release = bool(allow_release)
        super().__init__(obs_mode=obs_mode, image_size=image_size, render_mode=render_mode, control=control)

    @property
    def uses_gripper(self) -> bool:  # type: ignore[override]
        """The gripper matters only if opening it releases the plug."""
        return self.allow_release

    def _scene_parts(self) -> dict[str, str]:
        assets = """
<material name="port" rgba="0.55 0.6 0.68 1"/>
<material name="port_chamfer" rgba="0.75 0.72 0.35 1"/>
<material name="clamp" rgba="0.25 0.25 0.28 1"/>
<material name="tube" rgba="0.15 0.55 0.9 1"/>
<material name="plug" rgba="0.9 0.45 0.1 1"/>
<material name="peg" rgba="0.8 0.8 0.82 1"/>"""
        worldbody = f"""
<body name="port" pos="0.49 -0.02 0">
  {_port_geoms()}
</body>
<body name="clamp" pos="0.49 0.21 0">
  <geom name="clamp_base" type="box" pos="0 0 0.01" size="0.03 0.025 0.01" material="clamp" {_FIXTURE}/>
  <geom name="clamp_post" type="box" pos="0 0 0.035" size="0.012 0.018 0.015" material="clamp" {_FIXTURE}/>
  <geom name="clamp_jaw" type="cylinder" fromto="0 -0.018 {CLAMP_EXIT[2]} 0 -0.026 {CLAMP_EXIT[2]}" size="0.008" material="clamp" {_VISUAL}/>
  {_tube_xml()}
</body>"""
        equality = ('<weld name="plug_grasp" body1="gripper" body2="plug" active="false" '
                    'solref="0.004 1" solimp="0.99 0.999 0.001"/>')
        return {"worldbody": worldbody, "assets": assets, "equality": equality}

    def _task_setup(self) -> None:
        m = self.model
        # keep the arm elbow-up: without null-space posture control a stretched arm can pass
        # through the straight-elbow singularity and fold down onto the table
        self._elbow_jid = m.joint("elbow").id
        self._elbow_qadr = m.jnt_qposadr[self._elbow_jid]
        m.jnt_range[self._elbow_jid] = (ELBOW_MIN, m.jnt_range[self._elbow_jid][1])
        self._port_bid = m.body("port").id
        self._clamp_bid = m.body("clamp").id
        self._plug_bid = m.body("plug").id
        self._tip_sid = m.site("plug_tip").id
        self._grip_act = m.actuator("gripper").id
        self._block_gid = m.geom("plug_block").id
        self._hold_ctrl = (GRIPPER_STROKE - 2 * BLOCK_HALF[1]) / 2 - 1e-5
        self._tube_jids = np.array([m.joint(f"tube{i}").id for i in range(N_LINKS)] + [m.joint("plug").id])
        self._tube_qadr = np.array([m.jnt_qposadr[j] for j in self._tube_jids])
        self._tube_bids = np.array([m.body(f"tube{i}").id for i in range(N_LINKS)])
        port_geoms = [i for i in range(m.ngeom) if m.geom_bodyid[i] == self._port_bid]
        plug_geoms = [m.geom("plug_block").id, m.geom("plug_peg").id]
        grip_bodies = {m.body(n).id for n in ("gripper", "finger_left", "finger_right")}
        grip_geoms = [i for i in range(m.ngeom) if m.geom_bodyid[i] in grip_bodies]
        fixture = port_geoms + [m.geom("clamp_base").id, m.geom("clamp_post").id, m.geom("table").id]
        self._is_port = np.zeros(m.ngeom, bool)
        self._is_port[port_geoms] = True
        self._is_tool = np.zeros(m.ngeom, bool)
        self._is_tool[plug_geoms + grip_geoms] = True
        self._is_plug = np.zeros(m.ngeom, bool)
        self._is_plug[plug_geoms] = True
        self._is_fixture = np.zeros(m.ngeom, bool)
        self._is_fixture[fixture] = True
        self._port_pos = np.array([0.49, -0.02, 0.0])
        self._port_yaw = 0.0
        self._tube_sag = 0.5
        self._spiral_theta = 0.0
        self._stall_steps = 0
        self._last_expert_step = -10
        self._new_step = True
        self._force = (0.0, 0.0)

    # ------------------------------------------------------------------ reset
    def _reset_task(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        m = self.model
        px, py = rng.uniform(0.42, 0.56), rng.uniform(-0.10, 0.06)
        self.place_port(np.array([px, py, 0.0]), math.radians(rng.uniform(-15.0, 15.0)))
        cpos = np.array([px + rng.uniform(-0.05, 0.05), py + rng.uniform(0.20, 0.26), 0.0])
        m.body_pos[self._clamp_bid] = cpos
        exit_w = cpos + CLAMP_EXIT
        lo = np.asarray(self.control.workspace_low) + 0.05
        hi = np.asarray(self.control.workspace_high) - 0.05
        top = PORT_TOP
        for _ in range(200):
            r = rng.uniform(0.08, 0.15)
            phi = rng.uniform(-math.pi, math.pi)
            xy = np.array([px + r * math.cos(phi), py + r * math.sin(phi)])
            h = rng.uniform(0.05, 0.10)
            tcp = np.array([xy[0], xy[1], top + h + PLUG_TIP])
            if ((xy >= lo[:2]).all() and (xy <= hi[:2]).all()
                    and np.linalg.norm(tcp - exit_w) < 0.75 * TUBE_LEN
                    and np.linalg.norm(xy - cpos[:2]) > 0.12):
                break
        # the tube arrives along an arc; turn the tool (x = the direction of travel into the
        # barb) to meet it
        self._tube_sag = float(rng.uniform(0.4, 0.9))
        _, tangent = self._tube_arc(tcp, self._tube_sag)
        yaw = math.atan2(tangent[1], tangent[0]) + math.radians(rng.uniform(-20.0, 20.0))
        tilt = math.radians(rng.uniform(0.0, 6.0))
        ax = rng.uniform(-math.pi, math.pi)
        axis = np.array([math.cos(ax), math.sin(ax), 0.0])
        rt = np.zeros(9)
        qt = np.zeros(4)
        mujoco.mju_axisAngle2Quat(qt, axis, tilt)
        mujoco.mju_quat2Mat(rt, qt)
        mat = rt.reshape(3, 3) @ top_down_mat(yaw)
        self._level_mat = top_down_mat(yaw)
        self._spiral_theta = 0.0
        self._stall_steps = 0
        self._last_expert_step = -10
        self._force = (0.0, 0.0)
        return tcp, mat, 1.0

    def _pose_anchor(self) -> tuple[np.ndarray, np.ndarray]:
        return self.controller.tcp_pos, self._level_mat

    def place_port(self, pos: np.ndarray, yaw: float = 0.0) -> None:
        """Move the port (its axis at ``pos`` on the table, turned by ``yaw``).

        Done at reset; tests use it to build specific cases. Call ``mujoco.mj_forward``
        afterwards if the state is evaluated before the next step.
        """
        self._port_pos = np.array(pos, dtype=np.float64)
        self._port_yaw = float(yaw)
        self.model.body_pos[self._port_bid] = self._port_pos
        self.model.body_quat[self._port_bid] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))

    def _after_arm_reset(self, rng: np.random.Generator) -> None:
        m, d = self.model, self.data
        d.qpos[self.controller.finger_qadr] = self._hold_ctrl
        mujoco.mj_kinematics(m, d)
        self._set_tube(self.controller.tcp_pos, self.controller.tcp_mat)
        mujoco.mj_kinematics(m, d)
        self._set_held(True)

    def _tube_arc(self, anchor: np.ndarray, sag: float) -> tuple[np.ndarray, np.ndarray]:
        """Tube joint points on a circular arc of the tube's length from the clamp to ``anchor``.

        The arc's plane contains the chord and is tilted from level (bulging sideways, away
        from the port) down towards the table by ``sag`` in ``[0, 1]``, less (or up) where
        the arc would dip into the table. Returns ``(points [N_LINKS + 1, 3], unit tangent
        at the anchor)``.
        """
        p0 = self.model.body_pos[self._clamp_bid] + CLAMP_EXIT
        chord = anchor - p0
        c = float(np.linalg.norm(chord))
        u = chord / c
        theta = _arc_angle(TUBE_LEN / c)
        radius = TUBE_LEN / theta
        side = np.cross(np.array([0.0, 0.0, 1.0]), u)
        side /= max(float(np.linalg.norm(side)), 1e-9)
        mid = 0.5 * (p0 + anchor)
        if (mid - self._port_pos) @ side < 0.0:
            side = -side
        down = np.array([0.0, 0.0, -1.0]) + u[2] * u  # -z projected off the chord
        down /= max(float(np.linalg.norm(down)), 1e-9)
        alpha = np.linspace(-theta / 2, theta / 2, N_LINKS + 1)[:, None]
        z_min = TUBE_RADIUS + 0.001
        for w in np.linspace(sag, -0.9, 25):
            v = (1.0 - abs(w)) * side + w * down
            v /= max(float(np.linalg.norm(v)), 1e-9)
            ctr = mid - v * radius * math.cos(theta / 2)
            p = ctr + radius * (np.sin(alpha) * u + np.cos(alpha) * v)
            if p[:, 2].min() >= z_min:
                break
        tangent = math.cos(theta / 2) * u - math.sin(theta / 2) * v
        return p, tangent

    def _set_tube(self, plug_pos: np.ndarray, plug_mat: np.ndarray) -> None:
        """Shape the tube (:meth:`_tube_arc`, then FABRIK for exact link lengths) to a plug
        placed at ``(plug_pos, plug_mat)``."""
        d = self.data
        anchor = plug_pos + plug_mat @ np.asarray(BARB)
        p, _ = self._tube_arc(anchor, self._tube_sag)
        p = _fabrik(p, LINK_LEN, z_min=TUBE_RADIUS + 0.001)
        # link frames by parallel transport from the clamp frame (world aligned)
        r_prev = np.eye(3)
        for i in range(N_LINKS):
            x = p[i + 1] - p[i]
            x /= np.linalg.norm(x)
            r_i = _rot_between(r_prev[:, 0], x) @ r_prev
            d.qpos[self._tube_qadr[i]: self._tube_qadr[i] + 4] = _mat2quat(r_prev.T @ r_i)
            r_prev = r_i
        d.qpos[self._tube_qadr[-1]: self._tube_qadr[-1] + 4] = _mat2quat(r_prev.T @ plug_mat)
        d.qvel[:] = 0.0

    # ---------------------------------------------------------- control hooks
    def _set_held(self, held: bool) -> None:
        """Grasp (weld on) or release the plug.

        While held, the block-pad contacts are switched off (the weld carries the plug; the
        eight box-box pad contacts would triple the solver cost) and the fingers are servoed
        onto the block faces, so the hand looks and reads (gripper width) closed on it.
        """
        m = self.model
        if held:
            self.activate_weld("plug_grasp")
            m.geom_contype[self._block_gid], m.geom_conaffinity[self._block_gid] = 0, 1
            self.data.ctrl[self._grip_act] = self._hold_ctrl
        else:
            self.deactivate_eq("plug_grasp")
            m.geom_contype[self._block_gid], m.geom_conaffinity[self._block_gid] = 4, 5

    def _before_physics(self, action: np.ndarray) -> None:
        self._clamp_target_tilt()
        if self.plug_held:
            if action[6] < -GRIPPER_THRESHOLD and self.allow_release:
                self._set_held(False)
            else:
                self.data.ctrl[self._grip_act] = self._hold_ctrl  # stay closed on the block

    def _clamp_target_tilt(self) -> None:
        """Keep the target's tool axis within ``MAX_TILT`` of straight down.

        The arm has no null-space posture control, so large tool rotations (a random policy
        turning the tool by > 90 deg) can fold the arm elbow-down onto the table, a state
        no Cartesian expert recovers from.
        """
        d, mid = self.data, self.controller.mocap_id
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, d.mocap_quat[mid])
        z = r.reshape(3, 3)[:, 2]
        tilt = math.acos(max(-1.0, min(1.0, -z[2])))
        if tilt <= MAX_TILT:
            return
        axis = np.array([-z[1], z[0], 0.0])  # z x (0, 0, -1): tilting back towards down
        n = float(np.linalg.norm(axis))
        axis = axis / n if n > 1e-9 else np.array([1.0, 0.0, 0.0])
        dq, q = np.zeros(4), np.zeros(4)
        mujoco.mju_axisAngle2Quat(dq, axis, tilt - MAX_TILT)
        mujoco.mju_mulQuat(q, dq, d.mocap_quat[mid])
        d.mocap_quat[mid] = q

    def _after_physics(self) -> None:
        if (not self.plug_held and self.data.ctrl[self._grip_act] > 0.5 * FINGER_TRAVEL + 1e-9
                and self._block_in_hand()):
            self._set_held(True)

    def _block_in_hand(self) -> bool:
        """Closed fingers around the grip block (a closing gripper would hold the plug)?"""
        c = self.controller
        w = c.gripper_width
        if not (2 * BLOCK_HALF[1] - 0.003 < w < 2 * BLOCK_HALF[1] + 0.004):
            return False
        r_t = c.tcp_mat
        rel = r_t.T @ (self.data.xpos[self._plug_bid] - c.tcp_pos)
        r_p = self.data.xmat[self._plug_bid].reshape(3, 3)
        across = max(abs(r_p[:, 1] @ r_t[:, 1]), abs(r_p[:, 0] @ r_t[:, 1]))
        return bool(abs(rel[0]) < 0.009 and abs(rel[1]) < 0.005 and abs(rel[2]) < 0.022 and across > 0.9)

    # --------------------------------------------------------------- geometry
    @property
    def plug_held(self) -> bool:
        return self.eq_is_active("plug_grasp")

    def _port_top(self) -> np.ndarray:
        return self._port_pos + np.array([0.0, 0.0, PORT_TOP])

    def _geometry(self) -> dict[str, Any]:
        """Plug pose relative to the port and derived insertion quantities."""
        d = self.data
        tip = d.site_xpos[self._tip_sid].copy()
        r_p = d.xmat[self._plug_bid].reshape(3, 3).copy()
        axis = r_p[:, 2]
        top = self._port_top()
        rel = tip - top
        # lateral error of the peg axis at the centre of its rounded tip (inside the hole it
        # is bounded by the clearance whatever the tilt)
        ctr = tip - PLUG_RADIUS * axis - top
        lat = float(math.hypot(ctr[0], ctr[1]))
        depth_raw = float(-rel[2])
        inside = lat < HOLE_RADIUS + CHAMFER  # within the chamfer's mouth
        depth = float(np.clip(depth_raw, 0.0, PORT_DEPTH)) if inside else 0.0
        ang = float(math.acos(max(-1.0, min(1.0, -axis[2]))))
        return {"tip": tip, "ctr": ctr + top, "rot": r_p, "axis": axis, "top": top, "rel": rel, "lat": lat,
                "depth": depth, "depth_raw": depth_raw, "angle": ang, "inside": inside,
                "pos": d.xpos[self._plug_bid].copy()}

    def _grasp_pose(self, g: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """TCP pose that grasps the plug block (square section) across one pair of faces.

        The fingers close along one of the plug's ``x``/``y`` axes (four grasps, two per face
        pair); any rotation of the tool about that closing axis keeps the pads on the faces,
        so the tool is turned about it (by up to ``REGRASP_MAX_PITCH`` from the plug axis) to
        point as straight down as possible. The grasp with the most vertical tool wins
        (ties, the half-turn twins: the one nearer the current tool orientation).
        """
        r_t = self.controller.tcp_mat
        r_p = g["rot"]
        z_p = r_p[:, 2]
        best, best_score = None, 1e9
        for u in (r_p[:, 1], -r_p[:, 1], r_p[:, 0], -r_p[:, 0]):
            w = np.cross(u, z_p)
            beta = math.atan2(-w[2], -z_p[2])
            beta = max(-REGRASP_MAX_PITCH, min(REGRASP_MAX_PITCH, beta))
            z_t = math.cos(beta) * z_p + math.sin(beta) * w
            r_c = np.column_stack([np.cross(u, z_t), u, z_t])
            score = math.acos(max(-1.0, min(1.0, -z_t[2]))) + 0.25 * _angle(r_t.T @ r_c)
            if score < best_score:
                best, best_score = r_c, score
        return g["pos"], best

    def _update_contact_forces(self) -> None:
        """Normal forces: (plug on port, plug/gripper on any fixture incl. the table)."""
        m, d = self.model, self.data
        plug_port, tool_fix = 0.0, 0.0
        if d.ncon:
            g1 = d.contact.geom1[: d.ncon]
            g2 = d.contact.geom2[: d.ncon]
            sel = ((self._is_tool[g1] & self._is_fixture[g2]) | (self._is_tool[g2] & self._is_fixture[g1]))
            f = np.zeros(6)
            for i in np.flatnonzero(sel):
                if d.contact.efc_address[i] < 0:
                    continue
                mujoco.mj_contactForce(m, d, int(i), f)
                tool_fix += f[0]
                a, b = g1[i], g2[i]
                if (self._is_plug[a] and self._is_port[b]) or (self._is_plug[b] and self._is_port[a]):
                    plug_port += f[0]
        self._force = (float(plug_port), float(tool_fix))

    def _tube_max_bend(self) -> float:
        """Largest bend between adjacent tube links (and into the plug) [rad]."""
        q = self.data.qpos[self._tube_qadr[1:, None] + np.arange(4)]
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        # angle between the link axes (x), i.e. the joint rotation without its twist
        cos_bend = 1.0 - 2.0 * (q[:, 2] ** 2 + q[:, 3] ** 2)
        return float(np.arccos(np.clip(cos_bend, -1.0, 1.0)).max())

    # ------------------------------------------------------------ observation
    def _task_features(self) -> np.ndarray:
        g = self._geometry()
        r_port = _yaw_mat(self._port_yaw)
        return np.concatenate([
            g["top"], [math.cos(self._port_yaw), math.sin(self._port_yaw)],
            r_port.T @ g["rel"], r_port.T @ g["axis"], g["pos"] - self.controller.tcp_pos,
        ])

    def _progress(self, g: dict[str, Any], held: bool) -> float:
        dist = math.hypot(g["lat"], max(g["rel"][2], 0.0))
        p = (0.4 * (1.0 - math.tanh(20.0 * dist))
             + 0.2 * (1.0 - min(g["angle"] / math.radians(30.0), 1.0))
             + 0.4 * min(g["depth"] / DEPTH_GOAL, 1.0))
        if held:
            return p
        pos, _ = self._grasp_pose(g)
        dg = float(np.linalg.norm(self.controller.tcp_pos - pos))
        return 0.5 * p + 0.1 * (1.0 - math.tanh(10.0 * dg))

    def _evaluate(self) -> TaskStatus:
        g = self._geometry()
        held = self.plug_held
        self._update_contact_forces()
        plug_port, tool_fix = self._force
        success = g["depth"] >= DEPTH_GOAL - 1e-9 and g["lat"] < SUCCESS_LATERAL
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._tip_sid, vel, 0)
        # jammed: pressed on the port, not going down, and either off the hole (on the rim /
        # chamfer / top) or wedged in it at a tilt
        jammed = bool(plug_port > 0.5 and vel[5] > -0.003 and not success
                      and g["lat"] < PORT_OUTER + PLUG_RADIUS
                      and (g["lat"] > CLEARANCE or g["angle"] > JAM_TILT))
        bend = self._tube_max_bend()
        flags = {
            "plug_held": held,
            "jammed": jammed,
            "plug_dropped": bool(not held and not (g["inside"] and g["depth"] > 0.002)),
            "tube_buckled": bool(bend > BUCKLE_BEND),
            "insertion_depth": g["depth"],
            "lateral_error": g["lat"],
            "axis_angle": g["angle"],
            "contact_force": tool_fix,
        }
        progress = 1.0 if success else min(self._progress(g, held), 0.99)
        return TaskStatus(success=bool(success), progress=float(np.clip(progress, 0.0, 1.0)),
                          flags=flags, unsafe=bool(tool_fix > UNSAFE_FORCE))

    # ----------------------------------------------------------------- expert
    def expert_action(self) -> np.ndarray:
        """Closed-loop scripted expert (phase chosen from the current state).

        Not holding the plug: open, get clear of the plug, go 6 cm behind the grip block
        along the approach axis of the most vertical grasp, descend onto it and close. Holding it: align the plug axis with the port axis while
        moving the tip over the port (higher while far away), hover 1 cm above the mouth,
        then descend compliantly (the target stays a few mm below the TCP, so the push is a
        few N); if the tip stalls on the rim, run an Archimedean spiral around the port axis
        (pitch 0.5 x clearance) until the depth grows; push to the floor.
        """
        g = self._geometry()
        if self._steps not in (self._last_expert_step, self._last_expert_step + 1):
            self._spiral_theta, self._stall_steps = 0.0, 0  # the expert was not in control
        self._new_step = self._steps != self._last_expert_step
        self._last_expert_step = self._steps
        a = self._posture_action()
        if a is not None:
            return a
        if not self.plug_held:
            self._spiral_theta, self._stall_steps = 0.0, 0
            return self._regrasp_action(g)
        return self._insert_action(g)

    def _posture_action(self) -> np.ndarray | None:
        """Unfold / fold the arm when its elbow is near a limit (a policy left it there).

        Near the folded limit the TCP moves away from the base (and up), near the stretched
        limit towards it, while the tool turns back towards pointing down; ``None`` when the
        elbow is comfortable.
        """
        c = self.controller
        q = float(self.data.qpos[self._elbow_qadr])
        lo, hi = self.model.jnt_range[self._elbow_jid]
        if lo + ELBOW_MARGIN < q < hi - ELBOW_MARGIN:
            return None
        tcp = c.tcp_pos
        out = np.array([tcp[0], tcp[1], 0.0])
        out /= max(float(np.linalg.norm(out)), 1e-9)
        step = out if q >= hi - ELBOW_MARGIN else -out
        goal = tcp + 0.02 * (step + np.array([0.0, 0.0, 0.5]))
        r_goal = _rot_between(c.tcp_mat[:, 2], np.array([0.0, 0.0, -1.0])) @ c.tcp_mat
        return c.delta_action_to(goal, r_goal, 1.0 if self.plug_held else -1.0)

    def _move(self, tip_goal: np.ndarray, g: dict[str, Any], r_goal: np.ndarray, fine: bool) -> np.ndarray:
        """Action moving the plug tip to ``tip_goal`` and the tool to ``r_goal``."""
        c = self.controller
        err = tip_goal - g["tip"]
        if fine:
            # integral action on the measured tip error (removes the tube / friction offset)
            goal = c.target_pos + 0.6 * err
        else:
            goal = c.tcp_pos + err
        return c.delta_action_to(goal, r_goal, 1.0)

    def _insert_action(self, g: dict[str, Any]) -> np.ndarray:
        c = self.controller
        r_goal = _rot_between(g["axis"], np.array([0.0, 0.0, -1.0])) @ c.tcp_mat
        top = g["top"]
        lat, h = g["lat"], g["rel"][2]
        if g["inside"] and g["depth_raw"] > 0.0015 and lat < HOLE_RADIUS:
            # inside the hole: push down compliantly (gently just above the floor: no impact;
            # harder while not moving, e.g. the tube holding the plug back), with a small
            # centring force
            self._stall_steps = 0
            push = 0.008 if g["depth"] < PORT_DEPTH - 0.008 else 0.003
            if self._tip_vz() > -0.002:
                push = 0.012
            return c.delta_action_to(self._push_goal(g, np.zeros(2), push, 0.001), r_goal, 1.0)
        if lat > 0.003:
            # transit above the port: higher while far (never sweep the plug into the port)
            safe = 0.012 + min(max(lat - 0.006, 0.0) * 0.6, 0.03)
            if h < safe - 0.008 and lat > PORT_OUTER:
                goal = np.array([g["tip"][0], g["tip"][1], top[2] + safe])
            else:
                goal = np.array([top[0], top[1], top[2] + safe])
            return self._move(goal, g, r_goal, fine=lat < 0.012 and h < safe + 0.01)
        if h > 0.013 or g["angle"] > math.radians(3.0):
            goal = np.array([top[0], top[1], top[2] + 0.01])
            return self._move(goal, g, r_goal, fine=True)
        # at the mouth: descend; spiral search while stalled on the rim
        stalled = h < 0.0015 and self._tip_vz() > -0.004 and self._force[0] > 0.3
        if self._new_step:
            self._stall_steps = self._stall_steps + 1 if stalled else 0
        offset = np.zeros(2)
        if self._stall_steps >= 2:
            if self._new_step:
                self._spiral_theta = spiral_next_theta(self._spiral_theta, SPIRAL_PITCH)
            offset = spiral_offset(self._spiral_theta, SPIRAL_PITCH, SPIRAL_MAX_R)
        else:
            self._spiral_theta = 0.0
        return c.delta_action_to(self._push_goal(g, offset, 0.006, 0.003), r_goal, 1.0)

    def _push_goal(self, g: dict[str, Any], offset: np.ndarray, push: float, lateral: float) -> np.ndarray:
        """Target ``push`` below the TCP (a push of ``K * push``), integrating the lateral
        axis error with the target kept within ``lateral`` of the TCP (a bounded side force)."""
        c = self.controller
        tcp, tgt = c.tcp_pos, c.target_pos
        err = g["top"][:2] + offset - g["ctr"][:2]
        xy = tgt[:2] + 0.6 * err
        dxy = xy - tcp[:2]
        n = float(np.linalg.norm(dxy))
        if n > lateral:
            dxy *= lateral / n
        return np.array([tcp[0] + dxy[0], tcp[1] + dxy[1], tcp[2] - push])

    def _tip_vz(self) -> float:
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self._tip_sid, vel, 0)
        return float(vel[5])

    def _regrasp_action(self, g: dict[str, Any]) -> np.ndarray:
        c = self.controller
        pos, r_g = self._grasp_pose(g)
        approach = r_g[:, 2]
        tcp, r_t = c.tcp_pos, c.tcp_mat
        rel = r_g.T @ (tcp - pos)  # tcp in the grasp frame (z < 0: behind the block)
        lat = float(math.hypot(rel[0], rel[1]))
        along = float(rel[2])
        ang = _angle(r_t.T @ r_g)
        # corridor along the approach axis behind the block, wider further back
        tol = 0.004 + 0.1 * max(-along, 0.0)
        if lat < tol and ang < math.radians(10.0) and -0.08 < along < 0.008:
            blocked = float((c.target_pos - tcp) @ approach) > 0.006  # hand stopped short
            if lat < 0.004 and (along > -0.008 or (blocked and along > -0.02)):
                return c.delta_action_to(pos, r_g, 1.0)  # around the block: close
            goal = pos + approach * min(along + 0.015, 0.0)
            return c.delta_action_to(goal, r_g, -1.0)  # descend onto the block, open
        p = r_t.T @ (pos - tcp)  # block centre in the tool frame
        gap = 0.5 * c.gripper_width
        if abs(p[0]) < 0.035 and abs(p[1]) < gap + 0.03 and -0.07 < p[2] < 0.04:
            if abs(p[1]) < gap:
                # the block is between the fingers: centre it while pulling the hand back
                goal = tcp - 0.02 * r_t[:, 2] + 0.5 * p[1] * r_t[:, 1]
            else:
                # the block is beside a finger: move the hand away from it sideways
                goal = tcp - 0.02 * math.copysign(1.0, p[1]) * r_t[:, 1]
            return c.delta_action_to(goal, None, -1.0)
        if along > -0.045:
            # beside the plug: first move sideways until clear of it, then back along the
            # approach axis (keeping the orientation)
            if lat < 0.06:
                out = r_g[:, :2] @ (rel[:2] / lat) if lat > 1e-4 else r_g[:, 0]
                return c.delta_action_to(tcp + 0.02 * out, None, -1.0)
            return c.delta_action_to(tcp - 0.02 * approach, None, -1.0)
        return c.delta_action_to(pos - 0.06 * approach, r_g, -1.0)
