"""Simulated UR7e manipulation tasks of the UniIntervene paper (Gymnasium + MuJoCo, no torch).

Importing the package registers ``ur7e_envs/<Task>-v0`` for the five tasks::

    import gymnasium as gym, ur7e_envs
    env = gym.make("ur7e_envs/PickEggplant-v0", obs_mode="state")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.unwrapped.expert_action())

See :mod:`ur7e_envs.operator` for the simulated human operator wrapper,
:mod:`ur7e_envs.snapshot` for saving / restoring an env's state (``env.unwrapped.get_state()``)
and :mod:`ur7e_envs.types` for the shared names (observation modes, cameras, the
:class:`~ur7e_envs.types.Intervener` tags).
"""

from __future__ import annotations

import gymnasium as gym

from . import snapshot, types
from .types import OBS_MODES, Intervener, ObsMode

__all__ = ["TASKS", "TASK_CLASSES", "EXTRA_TASKS", "OBS_MODES", "Intervener", "ObsMode", "env_id", "make", "snapshot",
           "types"]

#: task name -> (entry point, horizon in 10 Hz steps)
TASK_CLASSES: dict[str, tuple[str, int]] = {
    "PickEggplant": ("ur7e_envs.tasks.pick_eggplant:PickEggplantEnv", 100),
    "TubeInsertion": ("ur7e_envs.tasks.tube_insertion:TubeInsertionEnv", 120),
    "RAMInsertion": ("ur7e_envs.tasks.ram_insertion:RAMInsertionEnv", 100),
    "WipeWhiteboard": ("ur7e_envs.tasks.wipe_whiteboard:WipeWhiteboardEnv", 200),
    "FoldTowel": ("ur7e_envs.tasks.fold_towel:FoldTowelEnv", 120),
}
TASKS: tuple[str, ...] = tuple(TASK_CLASSES)
#: extra tasks that are not part of the paper's benchmark (templates, test fixtures)
EXTRA_TASKS: dict[str, tuple[str, int]] = {"Reach": ("ur7e_envs.tasks.reach:ReachEnv", 50)}


def env_id(task: str) -> str:
    """Gymnasium id of a task name (``"PickEggplant"`` -> ``"ur7e_envs/PickEggplant-v0"``)."""
    if task.startswith("ur7e_envs/"):
        return task
    if task not in TASK_CLASSES and task not in EXTRA_TASKS:
        raise ValueError(f"unknown task {task!r}; known tasks: {', '.join(TASKS)}")
    return f"ur7e_envs/{task}-v0"


def make(task: str, **kwargs) -> gym.Env:
    """``gym.make`` by task name or id."""
    return gym.make(env_id(task), **kwargs)


for _name, (_entry, _horizon) in {**TASK_CLASSES, **EXTRA_TASKS}.items():
    _id = f"ur7e_envs/{_name}-v0"
    if _id not in gym.registry:
        gym.register(_id, entry_point=_entry, max_episode_steps=_horizon)
