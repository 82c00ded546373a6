"""Wipe Whiteboard scripted expert: raster wiping of the remaining markers, regrasp and drag of a dropped eraser."""

from __future__ import annotations

import math

import numpy as np

from ...rotations import rotation_angle_between, top_down_mat
from .scene import BOARD_X, DRAG_X, ERASER_HALF, WRIST_2_RANGE

__all__ = ["WipeWhiteboardExpert"]

# expert parameters
_PRESS = 0.012  # target this far behind the surface: K * 12 mm ~ 9.6 N
_SWEEP = 0.0105  # in-contact target speed [m / step]
_STANDOFF = 0.03  # face gap while lining up in front of a row [m]
_ROW_MARGIN = 0.007  # columns keep markers this far inside the face's long half
_OVERSHOOT = 0.006  # sweep past the last marker of a row [m]
_TOUCH_LEAD = 0.008  # near the board the target leads the tcp by at most this [m]


class WipeWhiteboardExpert:
    """The closed-loop expert of :class:`~ur7e_envs.tasks.wipe_whiteboard.WipeWhiteboardEnv` (a mixin).

    Its only memory is ``_sweep_dir`` (the env's snapshot keeps it); everything else is re-derived
    from the state every step (see the env's docstring, "Expert").
    """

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
