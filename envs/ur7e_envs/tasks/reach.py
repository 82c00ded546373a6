"""Reach: the smallest UR7e task, a template for new tasks and a fast fixture for tests.

Not one of the paper's five tasks. The TCP must reach a randomized goal point (within
1 cm). Progress is the fraction of the initial distance covered. It has no failure events
(``FAILURE_FLAGS = ()``: ``info["failure"]`` is always ``False``).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ..base import TaskStatus, UR7eTaskEnv
from ..control import ControlConfig
from ..rotations import top_down_mat

__all__ = ["ReachEnv"]


class ReachEnv(UR7eTaskEnv):
    """Move the TCP to a goal point.

    Reset: TCP at (0.45, 0, 0.25) + U(-5 cm, 5 cm)^3, pointing down; goal uniformly in
    x in [0.35, 0.6], y in [-0.2, 0.2], z in [0.08, 0.3]. Success: TCP within 1 cm of the
    goal. Features: goal position (3) and goal - TCP (3).

    Examples:
        >>> env = ReachEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs["state"].shape
        (28,)
    """

    task_name: ClassVar[str] = "Reach"
    #: the discrete failure events whose OR is ``info["failure"]``
    FAILURE_FLAGS: ClassVar[tuple[str, ...]] = ()
    instruction: ClassVar[str] = "move the gripper to the target point"
    horizon: ClassVar[int] = 50
    default_control: ClassVar[ControlConfig] = ControlConfig()
    task_feature_dim: ClassVar[int] = 6
    task_frame_features: ClassVar[tuple[int, int] | None] = (0, 3)  # the target
    #: snapshot: the goal and the initial distance (progress)
    _snapshot_attrs: ClassVar[tuple[str, ...]] = ("_goal", "_d0")

    def _scene_parts(self) -> dict[str, str]:
        return {
            "worldbody": '<body name="goal" mocap="true"><geom type="sphere" size="0.01" '
            'rgba="1 0.5 0 0.6" contype="0" conaffinity="0"/></body>'
        }

    def _task_setup(self) -> None:
        self._goal_mocap = self.model.body("goal").mocapid[0]
        self._goal = np.zeros(3)
        self._d0 = 1.0

    def _reset_task(self, rng):
        self._goal = rng.uniform([0.35, -0.2, 0.08], [0.6, 0.2, 0.3])
        start = np.array([0.45, 0.0, 0.25]) + rng.uniform(-0.05, 0.05, 3)
        self._d0 = max(float(np.linalg.norm(self._goal - start)), 0.02)
        return start, top_down_mat(0.0), -1.0

    def _after_arm_reset(self, rng) -> None:
        self.data.mocap_pos[self._goal_mocap] = self._goal

    def _task_features(self) -> np.ndarray:
        return np.concatenate([self._goal, self._goal - self.controller.tcp_pos])

    def _evaluate(self) -> TaskStatus:
        dist = float(np.linalg.norm(self._goal - self.controller.tcp_pos))
        return TaskStatus(success=dist < 0.01, progress=float(np.clip(1 - dist / self._d0, 0, 1)),
                          flags={"distance": dist})

    def expert_action(self) -> np.ndarray:
        return self.controller.delta_action_to(self._goal, top_down_mat(0.0), -1.0, from_target=False)
