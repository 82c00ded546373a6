"""Tube Insertion scripted expert: align and insert with a spiral search on the rim, re-grasp a released plug."""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from ...rotations import rotation_angle, rotation_between
from .scene import ELBOW_MARGIN, HOLE_RADIUS, PORT_DEPTH, PORT_OUTER, SPIRAL_MAX_R, SPIRAL_PITCH

__all__ = ["TubeInsertionExpert", "spiral_offset", "spiral_next_theta"]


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


class TubeInsertionExpert:
    """The closed-loop expert of :class:`~ur7e_envs.tasks.tube_insertion.TubeInsertionEnv` (a mixin).

    Its memory (the spiral search angle, the stall counter and the last step it acted at) lives
    in the env's ``_spiral_theta``, ``_stall_steps``, ``_last_expert_step`` and ``_new_step``,
    which the env's snapshot keeps.
    """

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
        r_goal = rotation_between(c.tcp_mat[:, 2], np.array([0.0, 0.0, -1.0])) @ c.tcp_mat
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
        r_goal = rotation_between(g["axis"], np.array([0.0, 0.0, -1.0])) @ c.tcp_mat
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
        ang = rotation_angle(r_t.T @ r_g)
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
