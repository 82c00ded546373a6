"""Tube Insertion env: reset (port, clamp, tube shape, plug in hand), grasp weld, pose guards, geometry and evaluation."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import mujoco
import numpy as np

from ...base import HeldToolTaskEnv, TaskStatus, UR7eTaskEnv
from ...control import GRIPPER_THRESHOLD, ControlConfig
from ...robot import FINGER_TRAVEL, GRIPPER_STROKE, ImpedanceGains
from ...rotations import (
    axis_angle_mat,
    mat_to_quat,
    quat_to_mat,
    rotation_angle,
    rotation_between,
    top_down_mat,
    yaw_mat,
    yaw_quat,
)
from .expert import TubeInsertionExpert
from .scene import (
    BARB,
    BLOCK_HALF,
    BUCKLE_BEND,
    CHAMFER,
    CLAMP_EXIT,
    CLEARANCE,
    DEPTH_GOAL,
    ELBOW_MIN,
    FORCE_CAP,
    HOLE_RADIUS,
    JAM_TILT,
    LINK_LEN,
    MAX_TILT,
    N_LINKS,
    PLUG_RADIUS,
    PLUG_TIP,
    PORT_DEPTH,
    PORT_OUTER,
    PORT_TOP,
    REGRASP_MAX_PITCH,
    SUCCESS_LATERAL,
    TUBE_LEN,
    TUBE_RADIUS,
    UNSAFE_FORCE,
    arc_angle,
    fabrik,
    scene_parts,
)

__all__ = ["TubeInsertionEnv"]


class TubeInsertionEnv(TubeInsertionExpert, HeldToolTaskEnv):
    """Insert the plug of a flexible tube, held in the gripper, into a chamfered port.

    See the package docstring (:mod:`ur7e_envs.tasks.tube_insertion`) for the scene, the
    randomization ranges, success, progress and the flags.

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
    #: the discrete failure events whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ("jammed", "plug_dropped", "tube_buckled")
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
    task_frame_features: ClassVar[tuple[int, int] | None] = (0, 3)  # the port top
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

    # ------------------------------------------------------------------ scene
    def _scene_parts(self) -> dict[str, str]:
        return scene_parts()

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
        mat = axis_angle_mat(axis, tilt) @ top_down_mat(yaw)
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
        self.model.body_quat[self._port_bid] = yaw_quat(yaw)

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
        theta = arc_angle(TUBE_LEN / c)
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
        p = fabrik(p, LINK_LEN, z_min=TUBE_RADIUS + 0.001)
        # link frames by parallel transport from the clamp frame (world aligned)
        r_prev = np.eye(3)
        for i in range(N_LINKS):
            x = p[i + 1] - p[i]
            x /= np.linalg.norm(x)
            r_i = rotation_between(r_prev[:, 0], x) @ r_prev
            d.qpos[self._tube_qadr[i]: self._tube_qadr[i] + 4] = mat_to_quat(r_prev.T @ r_i)
            r_prev = r_i
        d.qpos[self._tube_qadr[-1]: self._tube_qadr[-1] + 4] = mat_to_quat(r_prev.T @ plug_mat)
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
        z = quat_to_mat(d.mocap_quat[mid])[:, 2]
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
            score = math.acos(max(-1.0, min(1.0, -z_t[2]))) + 0.25 * rotation_angle(r_t.T @ r_c)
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
        r_port = yaw_mat(self._port_yaw)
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
