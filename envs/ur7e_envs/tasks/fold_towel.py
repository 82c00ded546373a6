"""Fold Towel: fold an 8x8 flex cloth diagonally, corner onto opposite corner.

The towel is a MuJoCo ``flexcomp`` grid (dim 2, 8x8 vertices, 0.28 m square, 0.1 kg) with
inextensible edges (``<edge equality="true">``), self-collision and ordinary (not passive)
contacts with the table plane; physics at dt 4 ms, 25 substeps per 10 Hz step
(notes/mujoco.md section 3).

Vertex ``(i, j)`` (``i, j`` in ``0..7``) is vertex / body ``towel_{i*8+j}``. The task is the
diagonal fold along the line through the corners ``A = (0, 0)`` and ``B = (7, 7)`` (the grid
diagonal along which the flex triangles have their diagonal edges, so the inextensible cloth
can crease there): the *moving* corner ``c0 = (0, 7)`` is laid onto the *target* corner
``c1 = (7, 0)``, so that the moving half (``j > i``) lies mirrored on the static half
(``i > j``).

Grasping is a vertex ``connect`` equality from the gripper body to one of the four corner
vertex bodies: it is switched on when the gripper closes with the TCP within
:data:`ATTACH_RADIUS` of a corner vertex, and off as soon as the gripper is commanded open.
The gripper does not collide with the cloth (only the equality moves it); the cloth collides
with the table (with friction) and with itself (frictionless, ``condim=1``: self-contacts are
most of the cost once the layers touch, and one row each instead of three halves it).
"""

from __future__ import annotations

import logging
from typing import ClassVar

import mujoco
import numpy as np

from ..base import TaskStatus, UR7eTaskEnv
from ..control import ControlConfig
from ..robot import ImpedanceGains
from ..rotations import top_down_mat

__all__ = [
    "FoldTowelEnv",
    "GRID",
    "SPACING",
    "ATTACH_RADIUS",
    "CORNER_TOL",
    "MIRROR_TOL",
    "DRAG_TOL",
    "SETTLED_SPEED",
    "FLAT_TOL",
]

logger = logging.getLogger(__name__)

GRID = 8  #: vertices per side
SPACING = 0.04  #: vertex spacing [m] (towel side 0.28 m)
TOWEL_MASS = 0.1  #: [kg]
VERT_RADIUS = 0.005  #: flex contact radius [m] (a layer is 1 cm thick)
ATTACH_RADIUS = 0.025  #: TCP-to-corner distance under which closing the gripper grasps [m]
CORNER_TOL = 0.02  #: success: planar distance between c0 and c1 [m]
MIRROR_TOL = 0.03  #: success: mean planar mirror error [m]
DRAG_TOL = 0.03  #: failure flag: mean planar displacement of the static half [m]
SETTLED_SPEED = 0.05  #: success: every vertex slower than this (per axis) [m/s]
FLAT_TOL = 0.03  #: expert: a static corner this far from its flat position is re-laid [m]

# corner vertex indices: moving c0, fold-line corners A, B, target c1 (the fold line is the
# grid diagonal i = j, along the triangles' diagonal edges, so the cloth can crease there)
_C0, _CA, _CB, _C1 = GRID - 1, 0, GRID * GRID - 1, GRID * (GRID - 1)
CORNERS = (_C0, _CA, _CB, _C1)
# lowest reachable TCP height (the pads touch the table 16 mm below the TCP) + margin
_TCP_MIN_Z = 0.018
_GRASP_BELOW_TCP = 0.011  # a corner grasped from the table hangs this far below the TCP


def _mirror_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Moving-side vertex indices ``(i, j), j > i`` and their mirror partners ``(j, i)``."""
    mov = [i * n + j for i in range(n) for j in range(n) if j > i]
    par = [j * n + i for i in range(n) for j in range(n) if j > i]
    return np.array(mov), np.array(par)


class FoldTowelEnv(UR7eTaskEnv):
    """Diagonal towel fold with a UR7e: grasp corner ``c0``, lay it onto corner ``c1``.

    Reset randomization (uniform, from the env's ``np_random``):

    * towel centre ``x`` in ``[0.47, 0.53]`` m, ``y`` in ``[-0.04, 0.04]`` m, lying flat;
    * towel yaw in ``[135 - 25, 135 + 25]`` degrees, so ``c0`` lies on the robot's right
      (``-y``) side, ``c1`` on its left and the fold line roughly along ``x``;
    * initial TCP ``(0.45, 0, 0.22) + U(+-0.05, +-0.05, +-0.03)`` m, pointing down with a
      yaw in ``+-0.3`` rad, gripper open.

    Success: no corner grasped, the towel at rest (every vertex slower than 5 cm/s), planar
    corner error ``||c0 - c1|| < 2 cm`` and mean planar mirror error ``e < 3 cm`` (every
    moving-half vertex against its mirror partner on the static half).

    Progress (privileged): ``(0.15 approach + 0.1 grasp + 0.75 fold) * flatness`` with
    ``fold = 1 - clip(e / e_flat)``, ``approach`` linear in the TCP-to-``c0`` distance (1 while
    ``c0`` is held), ``grasp`` = ``c0`` held; both count as done once the fold is nearly
    complete, so that releasing at the goal does not lower progress. ``flatness`` goes from 1
    down to 0.5 as the worst static corner (``A``, ``B``, ``c1``) lies 1 to 10 cm away from
    where a flat towel would put it (a towel dragged out of shape or folded the wrong way).

    Flags in ``info``: ``grasped`` (any corner attached), ``grasped_c0``, ``corner_error``,
    ``mirror_error`` [m], ``layering_ok`` (the moving half lies above the static half),
    ``towel_dragged`` (static half moved more than 3 cm on average from its reset place),
    ``static_shift`` [m], ``flat_error`` (worst static corner vs. a flat towel) [m].
    ``info["failure"]`` is ``towel_dragged`` (:attr:`FAILURE_FLAGS`).

    State features (15): the four corner vertex positions ``c0, A, B, c1`` (12) and the
    towel centre (mean vertex position, 3).

    Examples:
        >>> import ur7e_envs
        >>> env = ur7e_envs.make("FoldTowel", obs_mode="state")
        >>> obs, info = env.reset(seed=0)
        >>> obs["state"].shape
        (37,)
        >>> obs, r, term, trunc, info = env.step(env.unwrapped.expert_action())
    """

    task_name: ClassVar[str] = "FoldTowel"
    #: the discrete failure events whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ("towel_dragged",)
    instruction: ClassVar[str] = (
        "fold the towel diagonally, laying one corner onto the opposite corner"
    )
    horizon: ClassVar[int] = 120
    scene_camera: ClassVar[tuple] = ((0.9, -0.42, 0.5), (0.5, 0.0, 0.04))
    #: pose limits: a 30 x 56 x 27 cm box over the towel's reach; roll / pitch / yaw +-0.05 rad
    #: around the reset orientation (the expert never rotates the tool)
    default_control: ClassVar[ControlConfig] = ControlConfig(
        workspace_low=(0.36, -0.28, 0.0),
        workspace_high=(0.66, 0.28, 0.27),
        rot_limits=(0.05, 0.05, 0.05),
        gains=ImpedanceGains(stiffness=1500.0, damping=100.0, force_cap=40.0),
        timestep=0.004,
        substeps=25,
    )
    task_feature_dim: ClassVar[int] = 15
    task_frame_features: ClassVar[tuple[int, int] | None] = (12, 15)  # the towel centroid
    #: snapshot: the static half's reset positions (drag measure), the tool yaw and the gripper
    #: width at the step start (grasp detection); model: the corner anchors (``eq_data``)
    _snapshot_attrs: ClassVar[tuple[str, ...]] = ("_static_ref", "_tool_yaw", "_w_before")

    # ------------------------------------------------------------------ scene
    def _scene_parts(self) -> dict[str, str]:
        n, s = GRID, SPACING
        towel = f"""
<flexcomp name="towel" type="grid" count="{n} {n} 1" spacing="{s} {s} {s}" pos="0.5 0 {VERT_RADIUS}"
          dim="2" mass="{TOWEL_MASS}" radius="{VERT_RADIUS}" rgba="0.85 0.3 0.25 1">
  <edge equality="true"/>
  <contact selfcollide="auto" contype="8" conaffinity="9" condim="1" friction="0.8 0.005 0.0001"/>
</flexcomp>"""
        equality = "".join(
            f'<connect name="grasp_{k}" body1="gripper" body2="towel_{k}" anchor="0 0 0" active="false"/>'
            for k in CORNERS
        )
        return {"worldbody": towel, "equality": equality}

    def _task_setup(self) -> None:
        m = self.model
        nv = GRID * GRID
        self._vert_bodies = np.array([m.body(f"towel_{i}").id for i in range(nv)])
        if not np.array_equal(self._vert_bodies, m.flex_vertbodyid[:nv]):
            raise RuntimeError("unexpected flex vertex / body ordering")
        self._vert_qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._vert_bodies])
        self._vert_dadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self._vert_bodies])
        self._vert_dofs = (self._vert_dadr[:, None] + np.arange(3)).reshape(-1)
        self._rest = m.body_pos[self._vert_bodies].copy()
        self._gripper_body = m.body("gripper").id
        self._grasp_eq = {k: m.equality(f"grasp_{k}").id for k in CORNERS}
        self._mov, self._par = _mirror_pairs(GRID)
        self._static = np.array([i * GRID + j for i in range(GRID) for j in range(GRID) if i > j])
        grid = self._rest[:, :2]
        self._e_flat = float(np.mean(np.linalg.norm(grid[self._mov] - grid[self._par], axis=1)))
        self._static_ref = np.zeros((len(self._static), 2))
        self._fit_set = np.array([i * GRID + j for i in range(GRID) for j in range(GRID) if i >= j])
        self._rest_local = self._rest[:, :2] - self._rest[:, :2].mean(axis=0)
        self._tool_yaw = 0.0
        self._w_before = 0.0

    # ------------------------------------------------------------------ reset
    def _reset_task(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, float]:
        centre = np.array([rng.uniform(0.47, 0.53), rng.uniform(-0.04, 0.04)])
        yaw = np.deg2rad(135.0 + rng.uniform(-25.0, 25.0))
        c, s = np.cos(yaw), np.sin(yaw)
        rot = np.array([[c, -s], [s, c]])
        xy = self._rest_local @ rot.T + centre
        d = self.data
        for k in range(3):
            target = xy[:, k] if k < 2 else np.full(len(xy), VERT_RADIUS)
            d.qpos[self._vert_qadr + k] = target - self._rest[:, k]
            d.qvel[self._vert_dadr + k] = 0.0
        self._static_ref = xy[self._static].copy()
        for e in self._grasp_eq.values():
            d.eq_active[e] = 0
        tcp = np.array([0.45, 0.0, 0.22]) + rng.uniform([-0.05, -0.05, -0.03], [0.05, 0.05, 0.03])
        self._tool_yaw = float(rng.uniform(-0.3, 0.3))
        self._w_before = 0.0
        return tcp, top_down_mat(self._tool_yaw), -1.0

    # --------------------------------------------------------------- grasping
    @property
    def grasped_corner(self) -> int | None:
        """Index of the attached corner vertex, or ``None``."""
        for k, e in self._grasp_eq.items():
            if self.data.eq_active[e]:
                return k
        return None

    def _attach(self, k: int) -> None:
        m, d = self.model, self.data
        e, gb = self._grasp_eq[k], self._gripper_body
        r = d.xmat[gb].reshape(3, 3)
        # the compiler stores the anchor at qpos0: rewrite it for the current pose
        m.eq_data[e, 0:3] = r.T @ (d.flexvert_xpos[k] - d.xpos[gb])
        m.eq_data[e, 3:6] = 0.0
        d.eq_active[e] = 1

    def _release(self) -> None:
        for e in self._grasp_eq.values():
            self.data.eq_active[e] = 0

    def _before_physics(self, action: np.ndarray) -> None:
        if not self.gripper_closed_command:
            self._release()
        self._w_before = self.controller.gripper_width

    def _after_physics(self) -> None:
        # a grasp happens while the fingers close (they were not yet shut at the step start)
        if (
            self.grasped_corner is not None
            or not self.gripper_closed_command
            or self._w_before < 0.01
        ):
            return
        tcp = self.data.site_xpos[self.controller.tcp_id]
        corners = self.data.flexvert_xpos[list(CORNERS)]
        dist = np.linalg.norm(corners - tcp, axis=1)
        i = int(np.argmin(dist))
        if dist[i] < ATTACH_RADIUS:
            self._attach(CORNERS[i])

    # ------------------------------------------------------------ observation
    @property
    def vertices(self) -> np.ndarray:
        """World positions of the 64 towel vertices ``[64, 3]``."""
        return self.data.flexvert_xpos[: GRID * GRID]

    def set_vertices(self, positions: np.ndarray) -> None:
        """Place the 64 towel vertices at world ``positions [64, 3]`` at rest (then ``mj_forward``).

        Examples:
            >>> import ur7e_envs
            >>> u = ur7e_envs.make("FoldTowel").unwrapped
            >>> _ = u.reset(seed=0)
            >>> u.set_vertices(u.vertices + (0.0, 0.01, 0.0))
            >>> bool(u.status.flags["towel_dragged"])  # status is updated by the next step
            False
        """
        pos = np.asarray(positions, dtype=np.float64).reshape(GRID * GRID, 3)
        d = self.data
        for k in range(3):
            d.qpos[self._vert_qadr + k] = pos[:, k] - self._rest[:, k]
            d.qvel[self._vert_dadr + k] = 0.0
        mujoco.mj_forward(self.model, d)

    def _task_features(self) -> np.ndarray:
        v = self.vertices
        return np.concatenate([v[list(CORNERS)].reshape(-1), v.mean(axis=0)])

    def flat_corner_targets(self) -> np.ndarray:
        """Planar positions ``[4, 2]`` of the corners ``c0, A, B, c1`` if the towel lay flat.

        A rigid 2-D fit (Kabsch) of the rest grid to the static half and fold line (vertices
        ``i >= j``) that lie in the bottom layer; a corner far from its target marks a towel
        dragged out of shape or folded the wrong way.
        """
        v = self.vertices
        sel = self._fit_set[v[self._fit_set, 2] < 1.6 * VERT_RADIUS]
        if len(sel) < 6:
            sel = self._fit_set
        p, q = self._rest_local[sel], v[sel, :2]
        pm, qm = p.mean(axis=0), q.mean(axis=0)
        u, _, vt = np.linalg.svd((p - pm).T @ (q - qm))
        rot = vt.T @ u.T
        if np.linalg.det(rot) < 0:
            rot = vt.T @ np.diag([1.0, -1.0]) @ u.T
        return (self._rest_local[list(CORNERS)] - pm) @ rot.T + qm

    # ------------------------------------------------------------- evaluation
    def fold_errors(self) -> tuple[float, float]:
        """Planar ``(corner error, mean mirror error)`` of the diagonal fold [m]."""
        v = self.vertices[:, :2]
        corner = float(np.linalg.norm(v[_C0] - v[_C1]))
        mirror = float(np.mean(np.linalg.norm(v[self._mov] - v[self._par], axis=1)))
        return corner, mirror

    def _evaluate(self) -> TaskStatus:
        v = self.vertices
        corner, mirror = self.fold_errors()
        g = self.grasped_corner
        fold = 1.0 - float(np.clip(mirror / self._e_flat, 0.0, 1.0))
        tcp = self.data.site_xpos[self.controller.tcp_id]
        d0 = float(np.linalg.norm(tcp - (v[_C0] + (0.0, 0.0, _GRASP_BELOW_TCP))))
        approach = float(np.clip(1.0 - d0 / 0.35, 0.0, 1.0))
        grasp = 0.0
        if g == _C0:
            approach, grasp = 1.0, 1.0
        done = float(np.clip((fold - 0.6) / 0.3, 0.0, 1.0))  # fold nearly complete
        approach, grasp = max(approach, done), max(grasp, done)
        flat_t = self.flat_corner_targets()
        flat_err = float(np.max(np.linalg.norm(v[list(CORNERS[1:]), :2] - flat_t[1:], axis=1)))
        # a towel dragged out of shape or folded wrongly counts for less
        progress = (0.15 * approach + 0.1 * grasp + 0.75 * fold) * (
            1.0 - 0.5 * float(np.clip((flat_err - 0.01) / 0.09, 0.0, 1.0))
        )
        layer = float(np.mean(v[self._mov, 2] - v[self._par, 2]))
        shift = float(np.mean(np.linalg.norm(v[self._static, :2] - self._static_ref, axis=1)))
        speed = float(np.max(np.abs(self.data.qvel[self._vert_dofs])))
        success = (
            g is None and corner < CORNER_TOL and mirror < MIRROR_TOL and speed < SETTLED_SPEED
        )
        flags = {
            "grasped": g is not None,
            "grasped_c0": g == _C0,
            "corner_error": corner,
            "mirror_error": mirror,
            "layering_ok": bool(layer > 0.003),
            "towel_dragged": bool(shift > DRAG_TOL),
            "static_shift": shift,
            "flat_error": flat_err,
        }
        return TaskStatus(bool(success), float(np.clip(progress, 0.0, 1.0)), flags)

    # ----------------------------------------------------------------- expert
    def expert_action(self) -> np.ndarray:
        """Closed-loop diagonal fold; the phase is read from the current state.

        * holding ``c0``: move it along the arc
          ``c(theta) = m - r cos(theta) u + (0, 0, 0.015 + 0.6 r sin(theta))`` from its side
          to 1 cm above ``c1`` (``m`` the fold-line midpoint, ``u`` towards ``c1``), reading
          ``theta`` from the corner's current position; open once it is over ``c1``;
        * holding another corner: carry it to its flat position (:meth:`flat_corner_targets`)
          and open there;
        * holding nothing: if a static corner (``A``, ``B``, ``c1``) is more than 3 cm from
          its flat position (the towel was dragged out of shape or folded wrongly), grasp the
          farthest one to flatten the towel; otherwise grasp ``c0``. Reaching: open, move
          over the corner (descending in a funnel), close when within reach.
        """
        c = self.controller
        v = self.vertices
        tcp = c.tcp_pos
        mat = top_down_mat(self._tool_yaw)
        g = self.grasped_corner
        if g == _C0:
            return self._expert_fold(v, tcp, mat)
        flat_t = self.flat_corner_targets()
        err = np.linalg.norm(v[list(CORNERS), :2] - flat_t, axis=1)
        err[0] = 0.0  # c0's target is c1, not its flat position
        if g is not None:
            k = CORNERS.index(g)
            return self._expert_carry(v[g], flat_t[k], tcp, mat)
        worst = int(np.argmax(err))
        k = CORNERS[worst] if err[worst] > FLAT_TOL else _C0
        return self._expert_reach(v[k], tcp, mat)

    def _expert_reach(self, corner: np.ndarray, tcp: np.ndarray, mat: np.ndarray) -> np.ndarray:
        c = self.controller
        grasp_z = max(corner[2] + _GRASP_BELOW_TCP - 0.004, _TCP_MIN_Z)
        xy_err = float(np.linalg.norm(corner[:2] - tcp[:2]))
        dist = float(np.linalg.norm(corner + (0.0, 0.0, grasp_z - corner[2]) - tcp))
        if dist < 0.012 or (
            xy_err < 0.012 and np.linalg.norm(tcp - corner) < ATTACH_RADIUS - 0.004
        ):
            # within reach: close (the grasp attaches while the fingers close); if they are
            # already shut without a grasp, open them first
            grip = 1.0 if c.gripper_width > 0.07 else -1.0
            return c.delta_action_to(np.array([corner[0], corner[1], grasp_z]), mat, grip)
        hover_z = grasp_z + min(0.08, 2.0 * max(xy_err - 0.005, 0.0))
        goal = np.array([corner[0], corner[1], hover_z])
        if tcp[2] < grasp_z + 0.03 and xy_err > 0.03:
            goal[:2] = tcp[:2] + 0.5 * (corner[:2] - tcp[:2])  # low and far: lift on the way
        return c.delta_action_to(goal, mat, -1.0)

    def _expert_carry(
        self, corner: np.ndarray, target_xy: np.ndarray, tcp: np.ndarray, mat: np.ndarray
    ) -> np.ndarray:
        c = self.controller
        d_xy = float(np.linalg.norm(target_xy - corner[:2]))
        if d_xy < 0.01 and corner[2] < 0.025:
            return c.delta_action_to(tcp + (0.0, 0.0, 0.02), mat, -1.0)  # placed: release
        goal = np.array([target_xy[0], target_xy[1], VERT_RADIUS + 0.01 + min(0.1, 0.5 * d_xy)])
        return c.delta_action_to(goal + (tcp - corner), mat, 1.0)

    def _expert_fold(self, v: np.ndarray, tcp: np.ndarray, mat: np.ndarray) -> np.ndarray:
        c = self.controller
        mid = 0.5 * (v[_CA] + v[_CB])
        to_c1 = v[_C1, :2] - mid[:2]
        r = float(np.linalg.norm(to_c1))
        if r < 1e-6:  # degenerate towel: give up on the fold, release
            return c.delta_action_to(tcp, mat, -1.0)
        u = to_c1 / r
        corner = v[_C0]
        s = float(np.clip((corner[:2] - mid[:2]) @ u / r, -1.0, 1.0))
        theta = float(np.arccos(-s))
        target_c1 = np.array([v[_C1, 0], v[_C1, 1], v[_C1, 2] + 0.01])
        err_c1 = corner - target_c1
        if np.linalg.norm(err_c1[:2]) < 0.008 and abs(err_c1[2]) < 0.012:
            return c.delta_action_to(tcp, mat, -1.0)  # placed: release
        th = min(np.pi, theta + 0.15)
        carrot = np.array(
            [
                mid[0] - r * np.cos(th) * u[0],
                mid[1] - r * np.cos(th) * u[1],
                0.015 + 0.6 * r * np.sin(th),
            ]
        )
        if th >= np.pi:
            carrot = target_c1
        offset = tcp - corner  # the grasped corner hangs at a fixed offset from the TCP
        return c.delta_action_to(carrot + offset, mat, 1.0)
