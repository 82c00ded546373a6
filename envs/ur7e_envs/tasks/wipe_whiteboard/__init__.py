"""Wipe Whiteboard: wipe a marked region off a vertical whiteboard with a held eraser.

The paper's contact-rich task (appendix "Task Suite"): "The arm holds an eraser and must
wipe a marked region on a vertical whiteboard while maintaining contact force." Modelled
after notes/mujoco.md section 5:

* a whiteboard standing on the table in front of the robot, its front face the plane
  ``x = BOARD_X`` (normal ``-x``, facing the robot); the arm wipes with the tool pointing
  horizontally along ``+x``;
* the eraser: a 50 x 24 x 24 mm felt bar held across its width by the closed gripper
  (weld equality). By default the hand stays closed on it whatever the gripper command
  (``allow_release=False``, HIL-SERL's ``GripperCloseEnv``: the tool is held for the whole
  episode, and the pose limits keep the TCP >= 14 cm above the table, where a dropped eraser
  lies out of reach); with ``allow_release=True`` opening the gripper drops it;
* the marked region: a grid of visual-only marker geoms (``contype 0``) on the board.
  A marker clears while its centre lies inside the eraser face touching the board (within
  ``CLEAR_GAP`` of the face plane) *and* the eraser-board normal force averaged over the
  control period is in the band ``[F_MIN, F_MAX]``; cleared markers turn transparent.

``info["failure"]`` (``FAILURE_FLAGS``): ``over_force`` or ``lost_contact``.

Over-force: a control step whose averaged normal force exceeds ``F_MAX`` is a safety
violation (``info["unsafe"]``, ``over_force``; counted in ``over_force_steps``) and clears
nothing, but does not fail the episode: the simulated operator takes over at once (after its
reaction delay) and the wipe can still be completed. Earlier, success required that *no*
step of the episode exceeded ``F_MAX``, so a single early over-force step silently doomed the
whole 200-step episode (eraser clamped, uniform-random policy with the operator: 9 of 20 episodes
wiped 100% of the region and still failed).

The eraser-board force comes from a MuJoCo ``contact`` sensor (computed in C) summed over
the physics substeps, because box-on-box contacts flicker while sliding (notes section 5):
only the period average is meaningful.
"""

from __future__ import annotations

from .env import WipeWhiteboardEnv
from .expert import WipeWhiteboardExpert
from .scene import BOARD_X, ERASER_HALF, F_MAX, F_MIN, GRID_SHAPE, REGION_SIZE

__all__ = [
    "BOARD_X",
    "ERASER_HALF",
    "F_MIN",
    "F_MAX",
    "GRID_SHAPE",
    "REGION_SIZE",
    "WipeWhiteboardEnv",
    "WipeWhiteboardExpert",
]
