"""Tube Insertion scene: dimensions and mechanics of port, tube and plug, their MJCF, and the tube's shape at reset."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ...rotations import pitch_quat, yaw_quat

__all__ = [
    "PLUG_RADIUS", "CLEARANCE", "N_SIDES", "HOLE_RADIUS", "HOLE_CORNER", "CHAMFER", "PORT_DEPTH", "FLOOR_H",
    "PORT_TOP", "WALL_T", "PORT_OUTER", "DEPTH_GOAL", "SUCCESS_LATERAL", "BLOCK_HALF", "PEG_TOP", "PLUG_TIP",
    "BARB", "N_LINKS", "LINK_LEN", "TUBE_RADIUS", "TUBE_LEN", "CLAMP_EXIT", "TUBE_STIFFNESS", "TUBE_DAMPING",
    "TUBE_ARMATURE", "TUBE_FRICTION", "FORCE_CAP", "MAX_TILT", "ELBOW_MIN", "ELBOW_MARGIN", "REGRASP_MAX_PITCH",
    "UNSAFE_FORCE", "SPIRAL_PITCH", "SPIRAL_MAX_R", "JAM_TILT", "BUCKLE_BEND", "MATE",
    "arc_angle", "fabrik", "scene_parts",
]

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
        qz = yaw_quat(th)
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
        qy = pitch_quat(math.pi / 4)  # 45 degrees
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


def scene_parts() -> dict[str, str]:
    """MJCF fragments of the port, the clamp, the tube and the plug (keys of ``build_model_xml``)."""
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


def arc_angle(ratio: float) -> float:
    """Central angle ``theta`` of a circular arc with length / chord = ``ratio`` (>= 1).

    Solves ``theta / (2 sin(theta / 2)) = ratio`` on ``(0, 2 pi)``.

    Examples:
        >>> round(arc_angle(math.pi / 2), 6)  # a half circle
        3.141593
    """
    lo, hi = 1e-6, 2.0 * math.pi - 1e-6
    for _ in range(60):
        th = 0.5 * (lo + hi)
        lo, hi = (th, hi) if th / (2.0 * math.sin(th / 2.0)) < ratio else (lo, th)
    return 0.5 * (lo + hi)


def fabrik(points: np.ndarray, seg: float, iters: int = 60, z_min: float = 0.0) -> np.ndarray:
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
