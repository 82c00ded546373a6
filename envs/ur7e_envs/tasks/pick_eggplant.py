"""Pick Eggplant: grasp a purple eggplant among 3-4 distractors and lift it clear.

The paper's multi-object task (appendix "Task Suite"): an eggplant and three or four
distractor objects lie at random poses on the table; the arm must grasp the eggplant and
lift it, leaving the distractors undisturbed.

Scene (primitive geoms only):

* **eggplant**: a free body made of a capsule (radius 22 mm, 160 mm long, purple, the only
  colliding geom) plus a visual green calyx and stem (178 mm overall), 0.2 kg. It lies on
  its side; its long axis is the body's local x axis.
* **distractors**: a pool of six free bodies (red cube, blue box, yellow can, green puck,
  orange ball, cyan ball, 0.08-0.18 kg). Each episode uses 3 or 4 of them; the unused ones
  are *parked*: moved out of sight, made non-colliding and invisible, and held in place by
  gravity compensation, so they cost nothing in the physics.

Grasping is a plain **friction grasp** (pads: friction 1.5, condim 4; measured ~4.1 N normal
force per pad on the 44 mm eggplant, i.e. ~6x its weight in friction); no weld is used, so a
bad grasp (one pad, off-centre) can slip like a real one. The eggplant has rolling friction
(condim 6) so that a nudge does not send it rolling across the table.

Success: the eggplant is grasped (both pads touch it and the gripper is commanded closed)
and its centre is lifted >= 10 cm above its resting height, with every distractor less than
2 cm from its reset position. Failure flags in ``info``: ``distractor_displaced`` (also sets
``unsafe``), ``eggplant_dropped`` (it was lifted >= 3 cm in the hand and is no longer
grasped), ``max_distractor_displacement`` [m]; stage flags ``grasped`` and ``lift`` [m].
``info["failure"]``: ``distractor_displaced`` or ``eggplant_dropped`` (``FAILURE_FLAGS``).

Progress (privileged, notes/mujoco.md section 7)::

    0.3 * (1 - tanh(10 * |tcp - eggplant centre|)) + 0.2 * grasped + 0.5 * clip(lift / 0.10, 0, 1)

Examples:
    >>> import ur7e_envs
    >>> env = ur7e_envs.make("PickEggplant")
    >>> obs, info = env.reset(seed=0)
    >>> obs["state"].shape
    (46,)
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..base import TaskStatus, UR7eTaskEnv
from ..control import ControlConfig
from ..robot import GRIPPER_STROKE, ImpedanceGains
from ..rotations import top_down_mat, yaw_quat

__all__ = [
    "PickEggplantEnv",
    "EGGPLANT_RADIUS",
    "EGGPLANT_HALF_LENGTH",
    "LIFT_SUCCESS",
    "DISPLACEMENT_LIMIT",
    "DISTRACTOR_POOL",
    "MAX_DISTRACTORS",
]

logger = logging.getLogger(__name__)

EGGPLANT_RADIUS = 0.022  # capsule radius [m] (44 mm diameter fits the 85 mm stroke)
EGGPLANT_HALF_LENGTH = 0.058  # half-length of the capsule's cylinder part [m]
EGGPLANT_MASS = 0.2  # [kg]
#: half extent along the long axis, calyx and stem included [m]
EGGPLANT_REACH = 0.10
LIFT_SUCCESS = 0.10  # success lift of the eggplant centre [m]
LIFT_TARGET = 0.15  # the expert lifts this high [m]
DROP_LIFT = 0.03  # a grasp that lifted this much and is lost is a drop [m]
DISPLACEMENT_LIMIT = 0.02  # max distractor displacement [m]
MAX_DISTRACTORS = 4
PARK_POS = (-0.9, 1.1, 0.5)  # where unused distractors wait (out of reach and view)
#: third-person camera (position, look-at): closer than the default, the objects are small
SCENE_CAMERA = ((1.1, -0.55, 0.62), (0.47, 0.0, 0.1))


@dataclass(frozen=True)
class _Distractor:
    """One distractor of the pool: MJCF geom type, size, colour, mass, footprint radius."""

    name: str
    gtype: str
    size: tuple[float, ...]
    rgba: tuple[float, float, float, float]
    mass: float

    @property
    def radius(self) -> float:
        """Radius of the object's footprint on the table (bounding circle) [m]."""
        if self.gtype == "box":
            return math.hypot(self.size[0], self.size[1])
        return self.size[0]

    @property
    def rest_z(self) -> float:
        """Height of the centre when resting on the table [m]."""
        if self.gtype == "box":
            return self.size[2]
        if self.gtype == "cylinder":
            return self.size[1]
        return self.size[0]


#: the distractor pool (3 or 4 of them are used per episode)
DISTRACTOR_POOL: tuple[_Distractor, ...] = (
    _Distractor("red_cube", "box", (0.0225, 0.0225, 0.0225), (0.85, 0.15, 0.12, 1.0), 0.12),
    _Distractor("blue_box", "box", (0.035, 0.025, 0.02), (0.15, 0.3, 0.85, 1.0), 0.15),
    _Distractor("yellow_can", "cylinder", (0.03, 0.04), (0.95, 0.8, 0.1, 1.0), 0.18),
    _Distractor("green_puck", "cylinder", (0.035, 0.02), (0.2, 0.7, 0.3, 1.0), 0.12),
    _Distractor("orange_ball", "sphere", (0.03,), (1.0, 0.5, 0.05, 1.0), 0.1),
    _Distractor("cyan_ball", "sphere", (0.025,), (0.2, 0.8, 0.85, 1.0), 0.08),
)

# reset ranges (documented in PickEggplantEnv)
EGG_X, EGG_Y = (0.38, 0.58), (-0.16, 0.16)
DIS_X, DIS_Y = (0.30, 0.68), (-0.27, 0.27)
TCP_X, TCP_Y, TCP_Z, TCP_YAW = (
    (0.40, 0.50),
    (-0.08, 0.08),
    (0.22, 0.28),
    (-math.pi / 6, math.pi / 6),
)
# clearances used by the reset sampler [m]
CLEAR_GRASP = 0.09  # distractor footprint <-> eggplant centre (open fingers reach 59 mm)
CLEAR_EGG = 0.03  # distractor footprint <-> eggplant surface
CLEAR_OBJ = 0.03  # distractor <-> distractor

# expert parameters [m, rad]
HOVER_DZ = 0.10  # hover height of the tcp above the grasp height
SAFE_Z = 0.105  # below this the expert rises before moving sideways
FUNNEL_GAIN = 4.0  # allowed height above grasp per metre of xy error
FINGER_REACH = 0.0505  # finger (pad + finger box) centre distance from the tcp when open
FINGER_RADIUS = 0.014  # bounding radius of a finger's footprint
GRASP_CLEARANCE = 0.01  # wanted finger <-> distractor footprint clearance
#: grasp candidates (offset along the axis [m], yaw deviation [rad]), cheapest first
GRASP_CANDIDATES = sorted(
    (
        (s, y)
        for s in (0.0, 0.015, -0.015, 0.03, -0.03, 0.045, -0.045)
        for y in (0.0, 0.25, -0.25, 0.5, -0.5)
    ),
    key=lambda c: abs(c[0]) + 0.06 * abs(c[1]),
)


def _seg_point_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


class PickEggplantEnv(UR7eTaskEnv):
    """Grasp the eggplant among 3-4 distractors and lift it >= 10 cm without disturbing them.

    Reset randomization (uniform, from the env's ``np_random``):

    * eggplant centre x in [0.38, 0.58] m, y in [-0.16, 0.16] m, yaw in [-pi, pi);
    * number of distractors in {3, 4}, drawn without replacement from the six-object pool
      :data:`DISTRACTOR_POOL`; each at x in [0.30, 0.68] m, y in [-0.27, 0.27] m, yaw in
      [-pi, pi), by rejection sampling with footprint clearances of 9 cm to the eggplant
      centre (room for the open fingers), 3 cm to the eggplant surface and 3 cm between
      distractors;
    * initial TCP x in [0.40, 0.50] m, y in [-0.08, 0.08] m, z in [0.22, 0.28] m, pointing
      down with yaw in [-30, 30] deg, gripper open.

    State features (``task_feature_dim = 24``): eggplant centre (3), ``cos 2yaw, sin 2yaw``
    of its long axis (2), four distractor slots of ``(x, y, z, mask)`` (16; empty slots are
    zeros), eggplant centre minus TCP (3).

    Control: K = 1500 N/m, 40 N force cap, dt 2 ms x 50 substeps (notes section 8).

    Examples:
        >>> env = PickEggplantEnv()
        >>> obs, info = env.reset(seed=1)
        >>> obs, r, term, trunc, info = env.step(env.expert_action())
        >>> 0.0 <= info["progress"] <= 1.0
        True
    """

    task_name = "PickEggplant"
    #: the discrete failure events whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ("distractor_displaced", "eggplant_dropped")
    instruction = "pick up the eggplant and lift it, leaving the other objects undisturbed"
    horizon = 100
    scene_camera = SCENE_CAMERA
    #: pose limits: a 28 x 40 x 30 cm box over the eggplant, distractor and lift region; roll /
    #: pitch +-0.05 rad (the expert never tilts), yaw +-1.7 rad (the symmetric grasp needs <= 90 deg)
    default_control = ControlConfig(
        workspace_low=(0.34, -0.20, 0.0),
        workspace_high=(0.62, 0.20, 0.30),
        rot_limits=(0.05, 0.05, 1.7),
        gains=ImpedanceGains(stiffness=1500.0, damping=100.0, force_cap=40.0),
    )
    task_feature_dim = 3 + 2 + 4 * MAX_DISTRACTORS + 3
    task_frame_features = (0, 3)  # the eggplant centre
    #: snapshot: the episode's distractors and their reset positions, the rest height, the
    #: lifted-then-lost (drop) latch and the expert's re-open flag; the model arrays the reset
    #: rewrites to park / show the distractors
    _snapshot_attrs = ("_active", "_dis_p0", "_egg_rest_z", "_was_lifted", "_reopen")
    _snapshot_model_fields = (*UR7eTaskEnv._snapshot_model_fields, "geom_contype", "geom_conaffinity",
                              "geom_rgba", "body_gravcomp")

    # ------------------------------------------------------------ scene
    def _scene_parts(self) -> dict[str, str]:
        r, h = EGGPLANT_RADIUS, EGGPLANT_HALF_LENGTH
        m = EGGPLANT_MASS
        ixx = 0.5 * m * r * r
        iyy = m * (3 * r * r + (2 * h + 2 * r) ** 2) / 12.0
        obj = 'contype="4" conaffinity="5"'
        wb = f"""
<body name="eggplant" pos="0.5 0 {r}">
  <freejoint name="eggplant_joint"/>
  <inertial pos="0.003 0 0" mass="{m}" diaginertia="{ixx:.4g} {iyy:.4g} {iyy:.4g}"/>
  <geom name="eggplant" type="capsule" fromto="{-h} 0 0 {h} 0 0" size="{r}" rgba="0.32 0.1 0.4 1"
        friction="1 0.01 0.003" condim="6" {obj}/>
  <geom name="eggplant_calyx" type="cylinder" fromto="0.064 0 0 0.078 0 0" size="0.0165"
        rgba="0.25 0.5 0.15 1" contype="0" conaffinity="0" group="1"/>
  <geom name="eggplant_stem" type="cylinder" fromto="0.078 0 0 {EGGPLANT_REACH - 0.002} 0 0" size="0.0045"
        rgba="0.3 0.45 0.15 1" contype="0" conaffinity="0" group="1"/>
</body>"""
        for i, dis in enumerate(DISTRACTOR_POOL):
            size = " ".join(f"{s:g}" for s in dis.size)
            rgba = " ".join(f"{c:g}" for c in dis.rgba)
            cond = 'condim="6" friction="1 0.005 0.001"' if dis.gtype == "sphere" else 'condim="4"'
            wb += f"""
<body name="distractor{i}" pos="{PARK_POS[0] + 0.1 * i} {PARK_POS[1]} {PARK_POS[2]}">
  <freejoint name="distractor{i}_joint"/>
  <geom name="distractor{i}" type="{dis.gtype}" size="{size}" rgba="{rgba}" mass="{dis.mass}" {cond} {obj}/>
</body>"""
        return {"worldbody": wb}

    def _task_setup(self) -> None:
        m = self.model
        self._egg_body = m.body("eggplant").id
        self._egg_geom = m.geom("eggplant").id
        self._pad_l = m.geom("pad_left").id
        self._pad_r = m.geom("pad_right").id
        self._dis_bodies = np.array(
            [m.body(f"distractor{i}").id for i in range(len(DISTRACTOR_POOL))]
        )
        self._dis_geoms = np.array(
            [m.geom(f"distractor{i}").id for i in range(len(DISTRACTOR_POOL))]
        )
        self._dis_rgba = m.geom_rgba[self._dis_geoms].copy()
        self._dis_contype = m.geom_contype[self._dis_geoms].copy()
        self._dis_conaff = m.geom_conaffinity[self._dis_geoms].copy()
        self._dis_radius = np.array([dis.radius for dis in DISTRACTOR_POOL])
        self._grasp_cands = np.array(GRASP_CANDIDATES, dtype=np.float64)
        self._active = np.zeros(0, dtype=int)  # pool indices in use this episode
        self._dis_p0 = np.zeros((0, 3))
        self._egg_rest_z = EGGPLANT_RADIUS
        self._was_lifted = False
        self._reopen = False

    # ------------------------------------------------------------ reset
    def _sample_layout(self, rng: np.random.Generator):
        """Eggplant pose and a collision-free distractor layout (rejection sampling)."""
        for _ in range(100):
            egg = np.array([rng.uniform(*EGG_X), rng.uniform(*EGG_Y)])
            yaw = float(rng.uniform(-math.pi, math.pi))
            u = np.array([math.cos(yaw), math.sin(yaw)])
            a, b = egg - EGGPLANT_REACH * u, egg + EGGPLANT_REACH * u
            n = int(rng.integers(3, MAX_DISTRACTORS + 1))
            idx = rng.choice(len(DISTRACTOR_POOL), size=n, replace=False)
            placed: list[tuple[int, np.ndarray, float]] = []
            for k in idx:
                rad = DISTRACTOR_POOL[k].radius
                for _ in range(200):
                    p = np.array([rng.uniform(*DIS_X), rng.uniform(*DIS_Y)])
                    if np.linalg.norm(p - egg) < rad + CLEAR_GRASP:
                        continue
                    if _seg_point_dist(p, a, b) < rad + EGGPLANT_RADIUS + CLEAR_EGG:
                        continue
                    if any(
                        np.linalg.norm(p - q) < rad + DISTRACTOR_POOL[j].radius + CLEAR_OBJ
                        for j, q, _ in placed
                    ):
                        continue
                    placed.append((int(k), p, float(rng.uniform(-math.pi, math.pi))))
                    break
                else:
                    break
            if len(placed) == n:
                return egg, yaw, placed
        raise RuntimeError("PickEggplant: could not sample a distractor layout")  # pragma: no cover

    def _reset_task(self, rng: np.random.Generator):
        m = self.model
        egg, yaw, placed = self._sample_layout(rng)
        self.set_free_body_pose("eggplant", [egg[0], egg[1], EGGPLANT_RADIUS], yaw_quat(yaw))
        self._egg_rest_z = EGGPLANT_RADIUS
        # park the whole pool, then bring in the chosen ones
        for i in range(len(DISTRACTOR_POOL)):
            self.set_free_body_pose(
                f"distractor{i}", [PARK_POS[0] + 0.1 * i, PARK_POS[1], PARK_POS[2]]
            )
        m.geom_contype[self._dis_geoms] = 0
        m.geom_conaffinity[self._dis_geoms] = 0
        m.geom_rgba[self._dis_geoms, 3] = 0.0
        m.body_gravcomp[self._dis_bodies] = 1.0
        active = []
        p0 = []
        for k, p, dyaw in placed:
            dis = DISTRACTOR_POOL[k]
            pos = [p[0], p[1], dis.rest_z]
            self.set_free_body_pose(f"distractor{k}", pos, yaw_quat(dyaw))
            g, b = self._dis_geoms[k], self._dis_bodies[k]
            m.geom_contype[g] = self._dis_contype[k]
            m.geom_conaffinity[g] = self._dis_conaff[k]
            m.geom_rgba[g] = self._dis_rgba[k]
            m.body_gravcomp[b] = 0.0
            active.append(k)
            p0.append(pos)
        self._active = np.array(active, dtype=int)
        self._dis_p0 = np.array(p0, dtype=np.float64)
        self._was_lifted = False
        self._reopen = False
        tcp = np.array([rng.uniform(*TCP_X), rng.uniform(*TCP_Y), rng.uniform(*TCP_Z)])
        return tcp, top_down_mat(float(rng.uniform(*TCP_YAW))), -1.0

    # ------------------------------------------------------------ state helpers
    @property
    def eggplant_pos(self) -> np.ndarray:
        """World position of the eggplant's centre (the grasp point of the progress measure)."""
        return self.data.xpos[self._egg_body].copy()

    @property
    def eggplant_axis(self) -> np.ndarray:
        """Unit vector along the eggplant's long axis (towards the calyx)."""
        return self.data.xmat[self._egg_body].reshape(3, 3)[:, 0].copy()

    @property
    def distractor_positions(self) -> np.ndarray:
        """Current centres of this episode's distractors, shape ``[n, 3]``."""
        return self.data.xpos[self._dis_bodies[self._active]].copy()

    def distractor_displacements(self) -> np.ndarray:
        """Distance of each active distractor from its reset position [m]."""
        if len(self._active) == 0:
            return np.zeros(0)
        return np.linalg.norm(self.distractor_positions - self._dis_p0, axis=1)

    def _pad_touch(self) -> tuple[bool, bool]:
        """Whether the left / right pad is in contact with the eggplant."""
        d = self.data
        n = d.ncon
        if n == 0:
            return False, False
        g = d.contact.geom[:n]
        ok = d.contact.efc_address[:n] >= 0
        egg = (g[:, 0] == self._egg_geom) | (g[:, 1] == self._egg_geom)
        other = np.where(g[:, 0] == self._egg_geom, g[:, 1], g[:, 0])
        sel = ok & egg
        return bool(np.any(sel & (other == self._pad_l))), bool(
            np.any(sel & (other == self._pad_r))
        )

    def is_grasped(self) -> bool:
        """Both pads touch the eggplant and the gripper is commanded closed."""
        if not self.gripper_closed_command:
            return False
        left, right = self._pad_touch()
        return left and right

    # ------------------------------------------------------------ features / evaluation
    def _task_features(self) -> np.ndarray:
        egg = self.eggplant_pos
        ax = self.eggplant_axis
        yaw2 = 2.0 * math.atan2(ax[1], ax[0])
        slots = np.zeros((MAX_DISTRACTORS, 4))
        n = len(self._active)
        if n:
            slots[:n, :3] = self.distractor_positions
            slots[:n, 3] = 1.0
        rel = egg - self.controller.tcp_pos
        return np.concatenate([egg, [math.cos(yaw2), math.sin(yaw2)], slots.reshape(-1), rel])

    def _after_physics(self) -> None:
        lift = self.data.xpos[self._egg_body][2] - self._egg_rest_z
        if lift >= DROP_LIFT and self.is_grasped():
            self._was_lifted = True

    def _evaluate(self) -> TaskStatus:
        egg = self.data.xpos[self._egg_body]
        tcp = self.data.site_xpos[self.controller.tcp_id]
        grasped = self.is_grasped()
        lift = float(egg[2] - self._egg_rest_z)
        disp = self.distractor_displacements()
        max_disp = float(disp.max()) if disp.size else 0.0
        displaced = max_disp > DISPLACEMENT_LIMIT
        dist = float(np.linalg.norm(tcp - egg))
        progress = (
            0.3 * (1.0 - math.tanh(10.0 * dist))
            + 0.2 * float(grasped)
            + 0.5 * float(np.clip(lift / LIFT_SUCCESS, 0.0, 1.0))
        )
        success = grasped and lift >= LIFT_SUCCESS and not displaced
        dropped = self._was_lifted and not grasped
        flags = {
            "grasped": bool(grasped),
            "lift": lift,
            "distractor_displaced": bool(displaced),
            "eggplant_dropped": bool(dropped),
            "max_distractor_displacement": max_disp,
        }
        return TaskStatus(
            bool(success), float(np.clip(progress, 0.0, 1.0)), flags, unsafe=bool(displaced)
        )

    # ------------------------------------------------------------ expert
    def _grasp_plan(self, egg: np.ndarray, u: np.ndarray) -> tuple[float, float]:
        """Grasp offset along the eggplant axis and yaw deviation that keep the fingers clear.

        Candidates (offset, yaw deviation from perpendicular) are scored by the clearance
        between the open fingers and the distractors' footprints; the cheapest candidate with
        at least ``GRASP_CLEARANCE`` wins (the centred, perpendicular grasp when the
        eggplant lies in the open), else the one with the largest clearance.
        """
        if len(self._active) == 0:
            return 0.0, 0.0
        pos = self.data.xpos[self._dis_bodies[self._active], :2]
        rad = self._dis_radius[self._active]
        cands = self._grasp_cands  # [k, 2] (offset, dyaw)
        cy, sy = np.cos(cands[:, 1]), np.sin(cands[:, 1])
        v = np.array([-u[1], u[0]])
        # closing axis of each candidate: v rotated by dyaw
        w = cy[:, None] * v[None] - sy[:, None] * u[None]
        centre = egg[None, :2] + cands[:, :1] * u[None]
        fingers = np.stack(
            [centre + FINGER_REACH * w, centre - FINGER_REACH * w], axis=1
        )  # [k, 2, 2]
        dist = (
            np.linalg.norm(fingers[:, :, None, :] - pos[None, None], axis=-1)
            - rad[None, None]
            - FINGER_RADIUS
        )
        clear = dist.min(axis=(1, 2))
        ok = np.flatnonzero(clear >= GRASP_CLEARANCE)
        i = int(ok[0]) if ok.size else int(np.argmax(clear))
        return float(cands[i, 0]), float(cands[i, 1])

    def expert_action(self) -> np.ndarray:
        """Closed-loop scripted pick: the phase is chosen from the current state.

        * grasped -> lift the eggplant to 15 cm above its resting height;
        * TCP at the grasp pose (centred on the eggplant, fingers across its axis, at the
          height of its centre) and not recovering from a missed grasp -> close;
        * otherwise open the gripper and move along a funnel: above ``SAFE_Z`` towards the
          hover point 10 cm above the grasp point, descending only as the xy and yaw errors
          shrink (rising first if the hand is low and far from the eggplant).

        The grasp point is re-planned every step from the eggplant's current pose (shifted
        along its axis and/or turned by up to 30 deg if a distractor sits where a finger would
        go, see :meth:`_grasp_plan`).
        """
        c = self.controller
        d = self.data
        tcp = c.tcp_pos
        R = c.tcp_mat
        egg = d.xpos[self._egg_body].copy()
        ax = d.xmat[self._egg_body].reshape(3, 3)[:, 0]
        yaw_cur = math.atan2(R[1, 0], R[0, 0])
        width = c.gripper_width

        if self.is_grasped():
            goal = tcp.copy()
            goal[2] = tcp[2] + (self._egg_rest_z + LIFT_TARGET - egg[2])
            return c.delta_action_to(goal, top_down_mat(yaw_cur), 1.0)

        axn = math.hypot(ax[0], ax[1])
        u = ax[:2] / axn if axn > 1e-6 else np.array([1.0, 0.0])
        offset, dyaw = self._grasp_plan(egg, u)
        grasp = egg.copy()
        grasp[:2] += offset * u
        # tool x along the eggplant axis puts the fingers across it; pick the closest of
        # the two equivalent yaws
        yaw_egg = math.atan2(u[1], u[0]) + dyaw
        yaw_des = yaw_egg + math.pi * round((yaw_cur - yaw_egg) / math.pi)
        yaw_err = abs(yaw_cur - yaw_des)
        tilt = math.acos(float(np.clip(-R[2, 2], -1.0, 1.0)))
        grasp[2] = max(egg[2], 0.018)
        exy = float(np.linalg.norm(grasp[:2] - tcp[:2]))
        ez = abs(tcp[2] - grasp[2])
        closing = self.gripper_closed_command
        if self._reopen and width > GRIPPER_STROKE - 0.012:
            self._reopen = False
        if closing and width < 2 * EGGPLANT_RADIUS - 0.008:
            self._reopen = True  # closed on nothing: open fully before trying again
        tol = 0.015 if closing else 0.008
        at_pose = exy < tol and ez < tol and yaw_err < 0.15 and tilt < 0.15
        mat = top_down_mat(yaw_des)
        if at_pose and not self._reopen:
            return c.delta_action_to(grasp, mat, 1.0)

        allowed = FUNNEL_GAIN * max(exy - 0.005, 0.0) + 0.3 * (yaw_err + tilt)
        if width < GRIPPER_STROKE - 0.015:
            allowed = max(allowed, 0.05)  # do not descend with closed fingers
        goal = grasp.copy()
        goal[2] = grasp[2] + min(allowed, HOVER_DZ)
        if exy > 0.03 and tcp[2] < min(SAFE_Z, goal[2]) - 0.015:
            goal[:2] = tcp[:2]  # rise before moving sideways over the clutter
        return c.delta_action_to(goal, mat, -1.0)
