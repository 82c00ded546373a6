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

``info["failure"]`` (``FAILURE_FLAGS``): ``jammed``, ``plug_dropped`` or ``tube_buckled``.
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

from .env import TubeInsertionEnv
from .expert import TubeInsertionExpert, spiral_next_theta, spiral_offset
from .scene import (
    BLOCK_HALF,
    CLEARANCE,
    DEPTH_GOAL,
    HOLE_RADIUS,
    MAX_TILT,
    PLUG_RADIUS,
    PLUG_TIP,
    PORT_DEPTH,
    PORT_TOP,
    SUCCESS_LATERAL,
    UNSAFE_FORCE,
)

__all__ = [
    "BLOCK_HALF",
    "CLEARANCE",
    "DEPTH_GOAL",
    "HOLE_RADIUS",
    "MAX_TILT",
    "PLUG_RADIUS",
    "PLUG_TIP",
    "PORT_DEPTH",
    "PORT_TOP",
    "SUCCESS_LATERAL",
    "UNSAFE_FORCE",
    "TubeInsertionEnv",
    "TubeInsertionExpert",
    "spiral_offset",
    "spiral_next_theta",
]
