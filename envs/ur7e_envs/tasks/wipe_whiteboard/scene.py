"""Wipe Whiteboard scene: dimensions, force band and success thresholds, and the MJCF of board, markers and eraser."""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "BOARD_X",
    "BOARD_HALF_W",
    "BOARD_H",
    "ERASER_HALF",
    "GRID_SHAPE",
    "REGION_SIZE",
    "MARKER_HALF",
    "REGION_CY_RANGE",
    "REGION_CZ_RANGE",
    "F_MIN",
    "F_MAX",
    "CLEAR_GAP",
    "SUCCESS_FRACTION",
    "LOST_CONTACT_STEPS",
    "HOLD_OFFSET",
    "GRIP_WIDTH_RANGE",
    "DRAG_X",
    "WIPE_Q_SEED",
    "WIPE_MAT",
    "WRIST_2_RANGE",
    "scene_parts",
]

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
WIPE_Q_SEED = np.array([-0.436, -0.958, 2.423, 1.677, -1.134, 0.0])
# tool rotation for wiping with the nominal grasp: tool x = -y (eraser long axis
# horizontal, so a dropped eraser lands on a long side), tool y = -z (fingers close
# vertically), tool z = +x (into the board)
WIPE_MAT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

#: task-specific software limit of the wrist_2 joint [rad] (UR e-series safety joint limits)
WRIST_2_RANGE = (-math.pi + 0.3, -0.3)


def scene_parts() -> dict[str, str]:
    """MJCF fragments of the board, the marker grid and the eraser (keys of ``build_model_xml``)."""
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
