"""RAM Insertion: press a held memory module into a spring-loaded, latching slot.

The scene (all primitive geoms):

* a **motherboard** block (15 mm tall) carrying a **slot housing**: two 3 mm walls along the
  slot's x axis with a gap of ``1.2 mm + 2 * 0.5 mm`` (0.5 mm clearance per side), 1 mm x 45
  degree lead-in chamfers on the inner top edges, and two end blocks (2 mm end clearance);
* a spring-loaded **plunger** forming the slot floor (slide joint, preload ~10 N,
  k = 4000 N/m, 3 mm travel, so seating needs ~21-22 N), 7 mm below the wall tops;
* two white **latches** (visual only) at the slot ends: tilted open, upright once latched;
* the green **RAM module** (60 x 30 x 1.2 mm plate with a gold contact strip and chips),
  held across its thickness by the closed gripper through a weld equality.

Force mechanism ("pressing home needs a deliberate push"): the task's impedance force cap
is 15 N on every axis (``ImpedanceGains.force_cap``), below the ~22 N seating force, so a
policy that lowers the module into the slot gently (downward action ``|a_z| <= 0.5``) ends
in the **near miss**: module inside the slot, resting on the plunger at ~1.4 mm travel,
latches open (``|a_z| = 0.55`` still stops at ~2.6 mm). The z force cap rises linearly from
15 N at ``a_z = -0.5`` to 35 N at ``a_z <= -0.7``: a firm, sustained downward push (the
SpaceMouse pressed down; the operator's speed gain 0.7-1 on the expert's ``a_z = -1`` still
gets there) seats it, and ``K * max_pos_error = 1000 N/m * 35 mm = 35 N`` lets the target
drive that force. The plunger's damper (300 N s/m) stops a fast but weak descent from
bouncing the plunger home. When the plunger has travelled >= 2.8 mm ("home") the env
latches: ``latched`` is set, a module-slot weld is activated (the gripper weld is dropped)
and the latch visuals close. Success = latched.

Grasp: by default the hand stays closed on the module whatever the gripper command
(``allow_release=False``, HIL-SERL's ``GripperCloseEnv``, the env training uses: a random
policy opens the gripper on a quarter of its steps, and a dropped module is lost). With
``allow_release=True`` a gripper command ``< 0`` opens the fingers and releases the weld.
The held module's weight is compensated like a configured payload. A released module standing upright in
the slot can be re-grasped (closing the fingers around its top re-activates the weld);
a module that fell over is lost (``module_dropped``).

Randomization at reset (uniform):

* slot centre ``x in [0.42, 0.56]``, ``y in [-0.12, 0.12]`` m, slot yaw in ``[-30, 30]`` deg;
* module (= tool) yaw: slot yaw + ``[-0.05, 0.05]`` rad;
* module position: ``[-2, 2]`` cm in x and y around the slot centre, module bottom 5 cm above
  the slot's wall tops (HIL-SERL's RAM reset: 5 cm above the target, +-2 cm, +-0.05 rad).

Pose limits (HIL-SERL's ``ABS_POSE_LIMIT`` around the target): the TCP target stays within
+-3 x +-2 cm and -5..+6 cm of the entry pose, roll +-0.01, pitch +-0.1, yaw +-0.4 rad of the
slot's orientation; 1 cm and 0.06 rad per step at ``|a| = 1``.

Progress (privileged, notes section 7): ``0.3 * alignment + 0.3 * depth / slot_depth +
0.4 * plunger_travel / 3 mm``, where alignment mixes an approach term (distance of the
module's bottom centre to the hover point 5 mm above the slot, linear and tanh parts),
lateral alignment and yaw alignment (full once the module is inside the slot); 1 once
latched.

Failure flags in ``info``: ``near_miss`` (inside the slot on the plunger, not latched),
``misaligned`` (module on top of the slot, blocked by the walls), ``module_dropped``,
``plunger_travel`` (mm), ``contact_force`` (N, module/gripper on the fixture) and ``unsafe``
(contact force above 60 N). ``info["failure"]``: ``near_miss``, ``misaligned`` or
``module_dropped`` (``FAILURE_FLAGS``).
"""

from __future__ import annotations

import logging
import math
from typing import ClassVar

import mujoco
import numpy as np

from ..base import HeldToolTaskEnv, TaskStatus, UR7eTaskEnv
from ..control import GRIPPER_THRESHOLD, ControlConfig
from ..robot import FINGER_TRAVEL, GRIPPER_STROKE, ImpedanceGains
from ..rotations import mat_to_quat, pitch_quat, top_down_mat

__all__ = ["RAMInsertionEnv"]

logger = logging.getLogger(__name__)

# ----------------------------------------------------------------- geometry [m]
MODULE_HALF = (0.030, 0.0006, 0.015)  # 60 x 1.2 x 30 mm plate (module frame: x long, y thin, z up)
MODULE_MASS = 0.1  # heavier than a real module (10 g): constraint softness is mass-normalised
CLEARANCE = 0.0005
GAP = 2 * MODULE_HALF[1] + 2 * CLEARANCE  # 2.2 mm
WALL_T = 0.003
CHAMFER = 0.001
END_CLEAR = 0.002
END_INNER = MODULE_HALF[0] + END_CLEAR  # inner half length between the end blocks
END_T = 0.006
WALL_HALF_LEN = END_INNER + END_T
BASE_H = 0.0035  # plunger rest top above the motherboard top (0.5 mm left at full travel)
SLOT_DEPTH = 0.007  # wall top above the plunger rest top
WALL_TOP = BASE_H + SLOT_DEPTH  # in the slot frame (origin: motherboard top, slot centre)
MB_HALF = (0.09, 0.07, 0.0075)  # motherboard block
MB_TOP = 2 * MB_HALF[2]
PLUNGER_TRAVEL = 0.003
LATCH_TRAVEL = 0.0028
PLUNGER_K = 4000.0
PLUNGER_PRELOAD = 10.0
PLUNGER_ARMATURE = 0.05
CONTACT_SOLIMP = "0.95 0.99 0.0005"  # module, plunger and plunger limit
PLUNGER_DAMPING = 300.0  # N s/m: contact-spring friction, absorbs impacts (no bounce home)
HOLD_OFFSET = 0.018  # module centre below the TCP along the tool axis
HOVER = 0.005  # hover height of the module bottom above the wall tops
LATCH_OPEN_ANGLE = math.radians(35.0)

# ---------------------------------------------------------------- force levels [N]
FORCE_CAP = 15.0
PRESS_CAP = 35.0
PRESS_RAMP = (0.5, 0.7)  # downward |a_z| over which the z cap ramps FORCE_CAP -> PRESS_CAP
FORCE_LIMIT = 60.0
# reset around the slot's entry pose (HIL-SERL's RAM insertion reset)
RESET_HEIGHT = 0.05
RESET_XY_NOISE = 0.02
RESET_YAW_NOISE = 0.05

_FIXTURE = 'contype="4" conaffinity="5"'
_VISUAL = 'contype="0" conaffinity="0"'


def _wrap_half_pi(a: float) -> float:
    """Wrap an angle to ``[-pi/2, pi/2)`` (the module is symmetric under a half turn)."""
    return (a + math.pi / 2) % math.pi - math.pi / 2


class RAMInsertionEnv(HeldToolTaskEnv):
    """Align a held RAM module with a slot and press it home until the latches close.

    See the module docstring for the scene, the randomization ranges, the force mechanism,
    progress and flags.

    Args:
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        image_size: camera resolution in pixel modes.
        render_mode: ``None`` or ``"rgb_array"``.
        control: override of :attr:`default_control`.
        allow_release: a gripper command ``< 0`` opens the hand and releases the module;
            ``False`` (default, HIL-SERL's ``GripperCloseEnv``) keeps the module clamped
            whatever the gripper command (random exploration then cannot drop it).

    Examples:
        >>> env = RAMInsertionEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs["state"].shape
        (33,)
        >>> obs, r, term, trunc, info = env.step(env.expert_action())
        >>> 0.0 <= info["progress"] <= 1.0
        True
    """

    task_name = "RAMInsertion"
    #: the discrete failure events whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ("near_miss", "misaligned", "module_dropped")
    instruction = "Insert the RAM module into the slot and press it down until it latches."
    horizon = 100
    scene_camera = ((0.78, -0.48, 0.3), (0.48, 0.0, 0.035))
    #: HIL-SERL's RAM insertion (``examples/experiments/ram_insertion/config.py``): 1 cm and
    #: 0.06 rad per step, the pose bounded around the slot's entry pose to +-3 x +-2 cm, roll
    #: +-0.01, pitch +-0.1, yaw +-0.4 rad. Deviation: z from -5 cm (HIL-SERL -1 cm) to +6 cm
    #: (+5 cm), because pressing home here needs the impedance target ~35 mm below the TCP
    #: (35 N = 1000 N/m x 35 mm) once the module is ~10 mm into the slot.
    default_control = ControlConfig(
        pos_scale=0.01,
        rot_scale=0.06,
        anchor_box=((-0.03, -0.02, -0.05), (0.03, 0.02, 0.06)),
        rot_limits=(0.01, 0.1, 0.4),
        max_pos_error=0.035,
        gains=ImpedanceGains(stiffness=1000.0, damping=80.0, force_cap=FORCE_CAP),
    )
    #: slot position (3), slot yaw cos/sin (2), module bottom centre in the slot frame (3),
    #: module yaw relative to the slot wrapped to [-pi/2, pi/2) (1), module up-axis tilt in
    #: the slot frame (2)
    task_feature_dim = 11
    task_frame_features = (0, 3)  # the slot
    #: snapshot: slot yaw, the latch and the last contact forces; model: slot placement, the
    #: pressing z force cap, latch visuals, the held module's gravity compensation, the welds
    _snapshot_attrs = ("_slot_yaw", "latched", "_contact_force", "_housing_force")
    _snapshot_model_fields = (*UR7eTaskEnv._snapshot_model_fields, "body_pos", "body_quat",
                              "actuator_forcerange", "geom_pos", "geom_quat", "body_gravcomp")

    # ------------------------------------------------------------------ scene
    def _scene_parts(self) -> dict[str, str]:
        g2, t, ch = GAP / 2, WALL_T, CHAMFER
        a = ch / math.sqrt(2.0)
        walls = ""
        for side, sgn in (("l", 1.0), ("r", -1.0)):
            lo_h = WALL_TOP - ch
            walls += (
                f'<geom name="wall_{side}" type="box" pos="0 {sgn * (g2 + t / 2):.6f} {lo_h / 2:.6f}" '
                f'size="{WALL_HALF_LEN:.6f} {t / 2:.6f} {lo_h / 2:.6f}" material="housing" {_FIXTURE}/>'
                f'<geom name="wall_{side}_top" type="box" pos="0 {sgn * (g2 + ch + (t - ch) / 2):.6f} {WALL_TOP - ch / 2:.6f}" '
                f'size="{WALL_HALF_LEN:.6f} {(t - ch) / 2:.6f} {ch / 2:.6f}" material="housing" {_FIXTURE}/>'
                f'<geom name="wall_{side}_chamfer" type="box" pos="0 {sgn * (g2 + ch):.6f} {WALL_TOP - ch:.6f}" '
                f'quat="{math.cos(math.pi / 8):.8f} {math.sin(math.pi / 8):.8f} 0 0" '
                f'size="{WALL_HALF_LEN:.6f} {a:.6f} {a:.6f}" material="housing" {_FIXTURE}/>'
            )
        for side, sgn in (("p", 1.0), ("n", -1.0)):
            walls += (
                f'<geom name="end_{side}" type="box" pos="{sgn * (END_INNER + END_T / 2):.6f} 0 {WALL_TOP / 2:.6f}" '
                f'size="{END_T / 2:.6f} {g2 + t:.6f} {WALL_TOP / 2:.6f}" material="housing" {_FIXTURE}/>'
                f'<geom name="latch_{side}" type="box" pos="{sgn * 0.04:.3f} 0 0.012" size="0.0015 0.0045 0.010" material="latch" {_VISUAL}/>'
                f'<geom name="latch_{side}_tooth" type="box" pos="{sgn * 0.036:.3f} 0 0.02" size="0.0042 0.0035 0.0012" material="latch" {_VISUAL}/>'
            )
        plunger_h = 0.0035
        worldbody = f"""
<body name="slot" pos="0.48 0 {MB_TOP}">
  <geom name="motherboard" type="box" pos="0 0 {-MB_HALF[2]}" size="{MB_HALF[0]} {MB_HALF[1]} {MB_HALF[2]}" material="pcb" {_FIXTURE}/>
  {walls}
  <site name="slot_site" pos="0 0 {WALL_TOP}" size="0.003" group="4"/>
  <body name="plunger" pos="0 0 {BASE_H - plunger_h:.6f}">
    <joint name="plunger" type="slide" axis="0 0 1" range="{-PLUNGER_TRAVEL} 0" stiffness="{PLUNGER_K}"
           springref="{PLUNGER_PRELOAD / PLUNGER_K:.6f}" damping="{PLUNGER_DAMPING}" armature="{PLUNGER_ARMATURE}" solreflimit="0.004 1" solimplimit="{CONTACT_SOLIMP}"/>
    <geom name="plunger" type="box" size="{END_INNER + END_T / 2:.6f} {g2 + t / 2:.6f} {plunger_h}" mass="0.05"
          rgba="0.3 0.3 0.32 1" contype="8" conaffinity="8" friction="0.3 0.005 0.0001" solref="0.004 1" solimp="{CONTACT_SOLIMP}"/>
  </body>
</body>
<body name="ram" pos="0.48 0.2 0.1">
  <freejoint name="ram"/>
  <inertial pos="0 0 0" mass="{MODULE_MASS}" diaginertia="{MODULE_MASS / 12 * (4 * MODULE_HALF[1] ** 2 + 4 * MODULE_HALF[2] ** 2):.4g} {MODULE_MASS / 12 * (4 * MODULE_HALF[0] ** 2 + 4 * MODULE_HALF[2] ** 2):.4g} {MODULE_MASS / 12 * (4 * MODULE_HALF[0] ** 2 + 4 * MODULE_HALF[1] ** 2):.4g}"/>
  <geom name="ram_pcb" type="box" size="{MODULE_HALF[0]} {MODULE_HALF[1]} {MODULE_HALF[2]}" material="ram"
        contype="4" conaffinity="13" friction="0.3 0.005 0.0001" solref="0.004 1" solimp="{CONTACT_SOLIMP}" mass="0"/>
  <geom name="ram_contacts" type="box" pos="0 0 {-MODULE_HALF[2] + 0.002}" size="{MODULE_HALF[0] - 0.002} {MODULE_HALF[1] + 0.00005} 0.002" rgba="0.85 0.68 0.2 1" {_VISUAL} mass="0"/>
  <geom name="ram_chip0" type="box" pos="-0.018 0 -0.003" size="0.006 {MODULE_HALF[1] + 0.0001} 0.005" rgba="0.08 0.08 0.08 1" {_VISUAL} mass="0"/>
  <geom name="ram_chip1" type="box" pos="0 0 -0.003" size="0.006 {MODULE_HALF[1] + 0.0001} 0.005" rgba="0.08 0.08 0.08 1" {_VISUAL} mass="0"/>
  <geom name="ram_chip2" type="box" pos="0.018 0 -0.003" size="0.006 {MODULE_HALF[1] + 0.0001} 0.005" rgba="0.08 0.08 0.08 1" {_VISUAL} mass="0"/>
</body>"""
        assets = (
            '<material name="pcb" rgba="0.12 0.16 0.3 1"/>'
            '<material name="housing" rgba="0.08 0.08 0.09 1"/>'
            '<material name="latch" rgba="0.92 0.92 0.9 1"/>'
            '<material name="ram" rgba="0.1 0.55 0.2 1"/>'
        )
        equality = (
            '<weld name="grasp" body1="gripper" body2="ram" active="false" solref="0.004 1" solimp="0.95 0.99 0.001"/>'
            '<weld name="seat" body1="slot" body2="ram" active="false" solref="0.004 1" solimp="0.95 0.99 0.001"/>'
        )
        contact = '<exclude body1="plunger" body2="slot"/>'
        return {"worldbody": worldbody, "assets": assets, "equality": equality, "contact": contact}

    # ------------------------------------------------------------------ setup
    def _task_setup(self) -> None:
        m = self.model
        self._slot_bid = m.body("slot").id
        self._ram_bid = m.body("ram").id
        self._plunger_qadr = m.joint("plunger").qposadr[0]
        self._imp_z = m.actuator("imp_z").id
        self._grip_act = m.actuator("gripper").id
        self._latch_geoms = {
            s: (m.geom(f"latch_{s}").id, m.geom(f"latch_{s}_tooth").id) for s in ("p", "n")
        }
        for ids in self._latch_geoms.values():
            m.geom_sameframe[list(ids)] = 0  # their pose is rewritten at run time
        self._ram_geom = m.geom("ram_pcb").id
        self._plunger_geom = m.geom("plunger").id
        slot_geoms = [i for i in range(m.ngeom) if m.geom_bodyid[i] == self._slot_bid and m.geom_contype[i]]
        self._housing_geoms = {i for i in slot_geoms if m.geom(i).name != "motherboard"}
        self._fixture_geoms = set(slot_geoms) | {self._plunger_geom}
        grip_bodies = {m.body(n).id for n in ("gripper", "finger_left", "finger_right")}
        self._tool_geoms = {i for i in range(m.ngeom) if m.geom_bodyid[i] in grip_bodies} | {self._ram_geom}
        # module corner points (bottom and top) in the module frame
        hx, hy, hz = MODULE_HALF
        self._corners = np.array([[sx * hx, sy * hy, -hz] for sx in (-1, 1) for sy in (-1, 1)])
        self.latched = False
        self._contact_force = 0.0
        self._housing_force = 0.0

    def _set_latch_visuals(self, closed: bool) -> None:
        """Place the latch lever and tooth geoms (closed: upright, hooked over the module)."""
        m = self.model
        lever_half, pivot_z = 0.010, 0.002
        for side, sgn in (("p", 1.0), ("n", -1.0)):
            lever, tooth = self._latch_geoms[side]
            ang = 0.0 if closed else sgn * LATCH_OPEN_ANGLE
            c, s = math.cos(ang), math.sin(ang)
            r = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
            pivot = np.array([sgn * (WALL_HALF_LEN + 0.0015), 0.0, pivot_z])
            m.geom_pos[lever] = pivot + r @ np.array([0.0, 0.0, lever_half])
            m.geom_quat[lever] = pitch_quat(ang)
            m.geom_pos[tooth] = pivot + r @ np.array([-sgn * 0.0042, 0.0, 2 * lever_half - 0.0012])
            m.geom_quat[tooth] = pitch_quat(ang)

    # ------------------------------------------------------------------ reset
    def _reset_task(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        m = self.model
        sx = rng.uniform(0.42, 0.56)
        sy = rng.uniform(-0.12, 0.12)
        syaw = rng.uniform(-math.radians(30), math.radians(30))
        m.body_pos[self._slot_bid] = (sx, sy, MB_TOP)
        m.body_quat[self._slot_bid] = (math.cos(syaw / 2), 0.0, 0.0, math.sin(syaw / 2))
        self._slot_yaw = syaw
        self.latched = False
        self._set_latch_visuals(closed=False)
        m.actuator_forcerange[self._imp_z] = (-FORCE_CAP, FORCE_CAP)
        self.data.qpos[self._plunger_qadr] = 0.0
        # HIL-SERL's reset: 5 cm above the target, +-2 cm in x / y, +-0.05 rad of yaw
        myaw = syaw + rng.uniform(-RESET_YAW_NOISE, RESET_YAW_NOISE)
        entry = self._entry_tcp(sx, sy)
        xy = entry[:2] + rng.uniform(-RESET_XY_NOISE, RESET_XY_NOISE, size=2)
        z = entry[2] + RESET_HEIGHT
        self._contact_force = 0.0
        self._housing_force = 0.0
        return np.array([xy[0], xy[1], z]), top_down_mat(myaw), 1.0

    @staticmethod
    def _entry_tcp(sx: float, sy: float) -> np.ndarray:
        """TCP position with the held, upright module's bottom centred on the slot's wall tops."""
        return np.array([sx, sy, MB_TOP + WALL_TOP + MODULE_HALF[2] + HOLD_OFFSET])

    def _pose_anchor(self) -> tuple[np.ndarray, np.ndarray]:
        sx, sy = self.model.body_pos[self._slot_bid][:2]
        return self._entry_tcp(sx, sy), top_down_mat(self._slot_yaw)

    def _after_arm_reset(self, rng: np.random.Generator) -> None:
        d = self.data
        # fingers closed on the 1.2 mm plate (not through it)
        d.qpos[self.controller.finger_qadr] = (GRIPPER_STROKE - 2 * MODULE_HALF[1]) / 2 - 2e-5
        mujoco.mj_kinematics(self.model, d)
        tcp = self.controller.tcp_pos
        r_t = self.controller.tcp_mat
        r_m = r_t @ np.diag([1.0, -1.0, -1.0])
        self.set_free_body_pose("ram", tcp + r_t[:, 2] * HOLD_OFFSET, mat_to_quat(r_m))
        mujoco.mj_kinematics(self.model, d)
        self._set_grasp(True)
        self.deactivate_eq("seat")

    # ---------------------------------------------------------- control hooks
    def _before_physics(self, action: np.ndarray) -> None:
        d = self.data
        push = float(np.clip((-action[2] - PRESS_RAMP[0]) / (PRESS_RAMP[1] - PRESS_RAMP[0]), 0.0, 1.0))
        cap = FORCE_CAP + (PRESS_CAP - FORCE_CAP) * push
        self.model.actuator_forcerange[self._imp_z] = (-cap, cap)
        if self.eq_is_active("grasp"):
            if action[6] < -GRIPPER_THRESHOLD and self.allow_release:
                self._set_grasp(False)
            else:
                d.ctrl[self._grip_act] = FINGER_TRAVEL  # stay clamped on the module

    def _after_physics(self) -> None:
        g = self._geometry()
        if not self.latched and g["travel"] >= LATCH_TRAVEL and g["inserted"]:
            self.latched = True
            self._set_grasp(False)
            self.activate_weld("seat")
            self._set_latch_visuals(closed=True)
            mujoco.mj_kinematics(self.model, self.data)
        elif (not self.latched and not self.eq_is_active("grasp") and self.gripper_closed_command
              and self.controller.gripper_width < 4 * MODULE_HALF[1] + 0.0015 and self._in_hand()):
            self._set_grasp(True)

    def _set_grasp(self, on: bool) -> None:
        """Weld the module to the gripper (its weight compensated like a configured payload)."""
        if on:
            self.activate_weld("grasp")
        else:
            self.deactivate_eq("grasp")
        self.model.body_gravcomp[self._ram_bid] = 1.0 if on else 0.0

    def _in_hand(self) -> bool:
        """Is the module's top edge between the pads (a closing gripper would hold it)?"""
        d = self.data
        r_t = self.controller.tcp_mat
        rel = r_t.T @ (d.xpos[self._ram_bid] - self.controller.tcp_pos)
        r_m = d.xmat[self._ram_bid].reshape(3, 3)
        return bool(abs(rel[0]) < 0.02 and abs(rel[1]) < 0.003 and 0.008 < rel[2] < 0.03
                    and abs(r_m[:, 1] @ r_t[:, 1]) > 0.97)

    # --------------------------------------------------------------- geometry
    def _slot_frame(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        return d.xpos[self._slot_bid].copy(), d.xmat[self._slot_bid].reshape(3, 3).copy()

    def _geometry(self) -> dict:
        """Module pose relative to the slot and derived insertion quantities."""
        d = self.data
        p_s, r_s = self._slot_frame()
        p_m = d.xpos[self._ram_bid]
        r_m = d.xmat[self._ram_bid].reshape(3, 3)
        r_rel = r_s.T @ r_m
        pos_rel = r_s.T @ (p_m - p_s)
        bottom = pos_rel + r_rel @ np.array([0.0, 0.0, -MODULE_HALF[2]])
        corners = pos_rel + self._corners @ r_rel.T
        yaw = _wrap_half_pi(math.atan2(r_rel[1, 0], r_rel[0, 0]))
        tilt = r_rel[:2, 2]
        zmin = float(corners[:, 2].min())
        lateral_in = bool(np.abs(corners[:, 1]).max() < GAP / 2 + 2e-4
                          and np.abs(corners[:, 0]).max() < END_INNER + 2e-4)
        inserted = lateral_in and zmin < WALL_TOP - CHAMFER
        over_opening = abs(bottom[1]) < GAP / 2 + CHAMFER and abs(bottom[0]) < END_CLEAR + 1e-3
        travel = float(max(-d.qpos[self._plunger_qadr], 0.0))
        return {
            "pos_rel": pos_rel, "r_rel": r_rel, "bottom": bottom, "yaw": yaw, "tilt": tilt,
            "zmin": zmin, "inserted": inserted, "over_opening": over_opening, "travel": travel,
        }

    def _update_contact_forces(self) -> None:
        m, d = self.model, self.data
        total, housing, f = 0.0, 0.0, np.zeros(6)
        fix, tool, hous, ram = self._fixture_geoms, self._tool_geoms, self._housing_geoms, self._ram_geom
        for i in range(d.ncon):
            c = d.contact[i]
            if c.efc_address < 0:
                continue
            g1, g2 = c.geom1, c.geom2
            if (g1 in fix and g2 in tool) or (g2 in fix and g1 in tool):
                mujoco.mj_contactForce(m, d, i, f)
                total += f[0]
                if (g1 == ram and g2 in hous) or (g2 == ram and g1 in hous):
                    housing += f[0]
        self._contact_force, self._housing_force = total, housing

    # ----------------------------------------------------------- observation
    def _task_features(self) -> np.ndarray:
        g = self._geometry()
        p_s, _ = self._slot_frame()
        return np.concatenate([
            p_s, [math.cos(self._slot_yaw), math.sin(self._slot_yaw)], g["bottom"], [g["yaw"]], g["tilt"],
        ])

    # ------------------------------------------------------------- evaluation
    def _evaluate(self) -> TaskStatus:
        g = self._geometry()
        self._update_contact_forces()
        held = self.eq_is_active("grasp")
        b = g["bottom"]
        lat = math.hypot(b[0], b[1])
        h = b[2] - WALL_TOP
        yaw = abs(g["yaw"])
        if g["inserted"] or self.latched:
            align = 1.0
        else:
            d3 = math.sqrt(lat * lat + max(h - HOVER, 0.0) ** 2)
            approach = 0.5 * max(0.0, 1.0 - d3 / 0.25) + 0.5 * (1.0 - math.tanh(d3 / 0.02))
            tilt = math.hypot(*g["tilt"])
            yaw_term = max(0.0, 1.0 - (yaw + tilt) / math.radians(20.0))
            align = 0.4 * approach + 0.3 * math.exp(-lat / 0.003) + 0.3 * yaw_term
        depth = min(max((WALL_TOP - b[2]) / SLOT_DEPTH, 0.0), 1.0) if (g["over_opening"] or g["inserted"]) else 0.0
        travel = g["travel"]
        progress = 0.3 * align + 0.3 * depth + 0.4 * min(travel / PLUNGER_TRAVEL, 1.0)
        if self.latched:
            progress = 1.0
        on_plunger = g["inserted"] and g["zmin"] < BASE_H + 0.001
        near_miss = bool(on_plunger and not self.latched)
        misaligned = bool(not g["inserted"] and not self.latched and abs(b[0]) < WALL_HALF_LEN
                          and abs(b[1]) < GAP / 2 + WALL_T and g["zmin"] > WALL_TOP - CHAMFER - 5e-4
                          and g["zmin"] < WALL_TOP + 1e-3 and self._housing_force > 0.5)
        dropped = bool(not held and not self.latched and not g["inserted"])
        unsafe = bool(self._contact_force > FORCE_LIMIT)
        flags = {
            "latched": bool(self.latched),
            "near_miss": near_miss,
            "misaligned": misaligned,
            "module_dropped": dropped,
            "plunger_travel": float(travel * 1000.0),
            "contact_force": float(self._contact_force),
        }
        return TaskStatus(success=bool(self.latched), progress=float(np.clip(progress, 0.0, 1.0)),
                          flags=flags, unsafe=unsafe)

    # ----------------------------------------------------------------- expert
    def expert_action(self) -> np.ndarray:
        """Closed-loop scripted expert (phase chosen from the current state).

        Phases: latched -> open and lift; module released but standing in the slot ->
        re-grasp it; module held and inside the slot -> touch the plunger gently, then push
        down hard (``a_z = -1``, which raises the z force cap to 35 N) until latched; held
        and aligned at the hover point (lateral <= 1 mm, yaw <= 0.45 deg) or already
        descending within the chamfer's capture range -> descend; held, low and misaligned
        -> lift straight up; otherwise fly to the hover pose 5 mm above the slot (at a safe
        height while far), aligning yaw and tilt. Positions are placed geometrically from the
        measured module pose (the module is rigid in the hand), so every step corrects
        whatever drift or noise the previous actions left.
        """
        c = self.controller
        d = self.data
        tcp, r_t = c.tcp_pos, c.tcp_mat
        if self.latched:
            return c.delta_action_to(tcp + np.array([0.0, 0.0, 0.02]), None, -1.0, from_target=False)
        g = self._geometry()
        p_s, r_s = self._slot_frame()
        p_m = d.xpos[self._ram_bid].copy()
        r_m = d.xmat[self._ram_bid].reshape(3, 3)
        if not self.eq_is_active("grasp"):
            return self._regrasp_action(g, p_m, r_m)
        # desired module rotation: the slot's, or turned by a half turn (symmetric module)
        r_des = r_s if r_s[:, 0] @ r_m[:, 0] >= 0 else r_s @ np.diag([-1.0, -1.0, 1.0])
        r_goal = r_des @ r_m.T @ r_t
        b = g["bottom"]
        yaw, tilt = abs(g["yaw"]), float(np.hypot(*g["tilt"]))
        h = b[2] - WALL_TOP
        lat_y, lat_x = abs(b[1]), abs(b[0])
        lateral = r_s @ np.array([-b[0], -b[1], 0.0])  # module bottom -> slot centre line
        if g["inserted"]:
            # keep the rotation, let the walls centre it; touch the plunger gently (its damper
            # would spike the force), then press home
            a = c.delta_action_to(tcp, r_goal, 1.0, from_target=False)
            a[2] = -1.0 if g["zmin"] < BASE_H + 0.0005 else -0.4
            return a
        aligned = (lat_y < 0.001 and lat_x < 0.0012 and yaw < math.radians(0.45)
                   and tilt < math.radians(2.0))
        going = (h < HOVER - 0.001 and lat_y < 0.0014 and lat_x < 0.0018
                 and yaw < math.radians(0.8) and tilt < math.radians(3.0))
        if (aligned and h < HOVER + 0.002) or going:
            a = c.delta_action_to(tcp + lateral, r_goal, 1.0)
            a[2] = -0.5
            return a
        over = lat_y < GAP / 2 + CHAMFER and lat_x < END_CLEAR
        if (h < 0.001 and not over) or (h < HOVER - 0.002 and over):
            # low beside / on top of the slot, or misaligned in the chamfer: lift straight up
            goal = tcp + np.array([0.0, 0.0, HOVER + (0.004 if not over else 0.0) - h])
            return c.delta_action_to(goal, r_goal, 1.0, from_target=False)
        # fly to the hover point (higher while far), aligning the orientation
        lat = float(np.hypot(b[0], b[1]))
        hover_w = p_s + r_s @ np.array([0.0, 0.0, WALL_TOP + HOVER + min(0.02, 2.0 * max(lat - 0.003, 0.0))])
        bottom_w = p_m - r_m[:, 2] * MODULE_HALF[2]
        goal_tcp = hover_w + r_goal @ (r_t.T @ (tcp - bottom_w))  # the module is rigid in the hand
        delta = goal_tcp - c.target_pos
        vmax = float(np.clip(0.5 * np.linalg.norm(goal_tcp - tcp), 0.002, self.control.pos_scale))
        n = float(np.linalg.norm(delta))
        if n > vmax:
            goal_tcp = c.target_pos + delta * (vmax / n)
        return c.delta_action_to(goal_tcp, r_goal, 1.0)

    def _regrasp_action(self, g: dict, p_m: np.ndarray, r_m: np.ndarray) -> np.ndarray:
        """Open, come down around the top edge of a module standing in the slot, close."""
        c = self.controller
        tcp, r_t = c.tcp_pos, c.tcp_mat
        if not (g["inserted"] and r_m[2, 2] > 0.95):
            return c.delta_action_to(tcp, None, -1.0, from_target=False)  # lost: nothing to do
        r_goal = r_m @ np.diag([1.0, -1.0, -1.0])
        if r_goal[:, 0] @ r_t[:, 0] < 0:
            r_goal = r_goal @ np.diag([-1.0, -1.0, 1.0])
        grasp = p_m + r_m[:, 2] * HOLD_OFFSET
        err = grasp - tcp
        if np.linalg.norm(err) < 0.0015:
            return c.delta_action_to(grasp, r_goal, 1.0, from_target=False)
        width = c.gripper_width
        if self.gripper_closed_command and width < 0.06 and np.linalg.norm(err) < 0.003:
            return c.delta_action_to(grasp, r_goal, 1.0, from_target=False)
        pre = grasp + np.array([0.0, 0.0, 0.03])
        if width < 0.06:
            # open first (going up a little, away from the module)
            return c.delta_action_to(tcp + np.array([0.0, 0.0, 0.005]), r_goal, -1.0, from_target=False)
        if np.linalg.norm((pre - tcp)[:2]) > 0.002 and tcp[2] < pre[2] - 0.005:
            return c.delta_action_to(np.array([tcp[0], tcp[1], pre[2]]), r_goal, -1.0, from_target=False)
        if np.linalg.norm((pre - tcp)[:2]) > 0.002:
            return c.delta_action_to(pre, r_goal, -1.0)
        return c.delta_action_to(grasp, r_goal, -1.0)
