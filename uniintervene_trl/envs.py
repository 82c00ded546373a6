"""TorchRL side of the UR7e tasks: ``make_env`` builds a ``TransformedEnv`` over ``GymEnv``.

The env reads ``success``, ``progress``, ``intervener``, ``policy_action``,
``executed_action``, ``sim_error``, ``unsafe`` and ``failure`` (any of the task's discrete
failure events, :attr:`ur7e_envs.base.UR7eTaskEnv.FAILURE_FLAGS`) from the Gymnasium ``info`` into the
tensordict (under ``"next"`` after a step), and applies the standard transforms
``InitTracker``, ``StepCounter``, ``RewardSum``, ``DoubleToFloat`` and, in pixel modes,
``ToTensorImage`` on ``pixels_scene`` / ``pixels_wrist`` (uint8 HWC -> float CHW in [0, 1]).
The state vector is ``"observation"`` (``GymEnv`` renames the Gymnasium ``"state"`` key).

``progress`` is privileged: the simulated operator and evaluation use it; a policy must not.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    EnvCreator,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    ToTensorImage,
    Transform,
    TransformedEnv,
)
from torchrl.envs.libs.gym import GymWrapper, default_info_dict_reader

from ._keys import EXECUTED_ACTION_KEY, INTERVENER_KEY, PIXEL_KEYS, POLICY_ACTION_KEY

os.environ.setdefault("MUJOCO_GL", "egl")  # also set by the package __init__, before any MuJoCo import

__all__ = ["INFO_KEYS", "PIXEL_KEYS", "InfoReader", "info_spec", "make_gym_env", "make_env", "gym_env_of",
           "task_instruction",
           "active_action_dims", "task_frame_slice"]

#: keys of the Gymnasium info read into the tensordict
INFO_KEYS: tuple[str, ...] = (
    "success",
    "progress",
    INTERVENER_KEY,
    POLICY_ACTION_KEY,
    EXECUTED_ACTION_KEY,
    "sim_error",
    "unsafe",
    "failure",
)


def gym_env_of(env) -> Any:
    """The Gymnasium env under a TorchRL env made by :func:`make_env` (through any transforms).

    TorchRL 0.14.1's ``GymWrapper`` keeps the wrapped env in the private ``_env`` and offers no
    public accessor; this is the one place that reads it.

    Examples:
        >>> env = make_env("Reach")
        >>> type(gym_env_of(env).unwrapped).__name__
        'ReachEnv'
    """
    base = env.base_env if hasattr(env, "base_env") else env
    if not hasattr(base, "_env"):
        raise TypeError(f"{type(base).__name__} does not wrap a Gymnasium env (expected a TorchRL GymWrapper)")
    return base._env


def task_instruction(task: str) -> str:
    """The language instruction of a task (its env class's ``instruction``).

    Examples:
        >>> task_instruction("Reach")
        'move the gripper to the target point'
    """
    return _task_class(task).instruction


def _task_class(task: str) -> type:
    """A task's env class, from its registered entry point (no env is built)."""
    import gymnasium as gym
    import ur7e_envs

    mod, cls = gym.spec(ur7e_envs.env_id(task)).entry_point.split(":")
    return getattr(importlib.import_module(mod), cls)


def task_frame_slice(task: str) -> tuple[int, int]:
    """``(start, stop)`` of the task frame's origin (a world position) in the task's state vector.

    The object the task is about (:attr:`ur7e_envs.base.UR7eTaskEnv.task_frame_features`, after
    the proprio block); a recovery goal expressed in this frame transfers across episodes whose
    objects lie elsewhere (``RecoveryPolicyConfig(goal_frame="task")``).

    Examples:
        >>> task_frame_slice("PickEggplant")  # the eggplant centre
        (22, 25)
    """
    from ur7e_envs.base import PROPRIO_DIM

    frame = _task_class(task).task_frame_features
    if frame is None:
        raise ValueError(f"task {task!r} defines no task frame (task_frame_features is None)")
    return PROPRIO_DIM + frame[0], PROPRIO_DIM + frame[1]


def active_action_dims(task: str, env_kwargs: dict | None = None) -> tuple[int, ...]:
    """The action dimensions a task uses (its pose limits and gripper use, see
    :attr:`ur7e_envs.base.UR7eTaskEnv.active_action_dims`); SAC's default target entropy is
    ``-len(...) / 2``."""
    import ur7e_envs

    env = ur7e_envs.make(task, **(env_kwargs or {}))
    try:
        return tuple(getattr(env.unwrapped, "active_action_dims", range(env.action_space.shape[-1])))
    finally:
        env.close()


def info_spec(action_dim: int = 7) -> Composite:
    """Specs of the info entries read into the tensordict (per env, unbatched)."""
    return Composite(
        success=Binary(n=1, shape=(1,), dtype=torch.bool),
        progress=Unbounded(shape=(1,), dtype=torch.float32),
        intervener=Unbounded(shape=(1,), dtype=torch.int64),
        policy_action=Unbounded(shape=(action_dim,), dtype=torch.float32),
        executed_action=Unbounded(shape=(action_dim,), dtype=torch.float32),
        sim_error=Binary(n=1, shape=(1,), dtype=torch.bool),
        unsafe=Binary(n=1, shape=(1,), dtype=torch.bool),
        failure=Binary(n=1, shape=(1,), dtype=torch.bool),
    )


class InfoReader(default_info_dict_reader):
    """Reads the task/operator info entries with fixed shapes and dtypes (missing -> zeros).

    Args:
        keys: info keys to read (default :data:`INFO_KEYS`).
        spec: their specs (default :func:`info_spec`).
    """

    def __init__(self, keys: Sequence[str] = INFO_KEYS, spec: Composite | None = None):
        spec = info_spec() if spec is None else spec
        super().__init__(list(keys), spec=spec)

    def __call__(self, info_dict, tensordict):
        for key in self.keys:
            spec = self.info_spec[key]
            if key in info_dict:
                val = torch.as_tensor(np.asarray(info_dict[key]), dtype=spec.dtype).reshape(spec.shape)
            else:
                val = spec.zero()
            tensordict.set(key, val.to(tensordict.device) if tensordict.device is not None else val)
        return tensordict


def make_gym_env(
    task: str,
    obs_mode: str = "state",
    *,
    image_size: int = 128,
    operator=False,
    max_episode_steps: int | None = None,
    episode_seeding: tuple[int, ...] | None = None,
    gym_wrappers: Sequence[Callable] = (),
    **task_kwargs,
):
    """The Gymnasium env of a task, wrapped with the operator (or the info-only wrapper).

    Args:
        task: task name (``"PickEggplant"``) or Gymnasium id.
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        image_size: camera resolution in pixel modes.
        operator: ``False`` (no takeovers, info keys only), ``True`` (default
            :class:`~ur7e_envs.operator.OperatorConfig`), an ``OperatorConfig``, or an operator
            object (a person: :class:`~ur7e_envs.teleop.HumanOperator`).
        max_episode_steps: override of the task horizon.
        episode_seeding: ``(run seed, first episode index[, stride])``: reset episode ``k``
            with a seed derived from both (:class:`~ur7e_envs.wrappers.EpisodeSeeding`), for
            exactly resumable training runs.
        gym_wrappers: callables ``env -> env`` applied outside the operator wrapper, innermost
            first (a person's pacing and viewer: :func:`ur7e_envs.teleop.teleop_wrappers`).
        **task_kwargs: passed to the task constructor.
    """
    import ur7e_envs
    from ur7e_envs.operator import InterventionInfoWrapper, OperatorConfig, OperatorWrapper
    from ur7e_envs.wrappers import EpisodeSeeding

    kwargs = dict(obs_mode=obs_mode, image_size=image_size, **task_kwargs)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = int(max_episode_steps)
    env = ur7e_envs.make(task, **kwargs)
    if operator is False or operator is None:
        env = InterventionInfoWrapper(env)
    elif operator is True or isinstance(operator, OperatorConfig):
        env = OperatorWrapper(env, OperatorConfig() if operator is True else operator)
    elif callable(getattr(operator, "command", None)):  # an operator object (a person)
        env = OperatorWrapper(env, operator=operator)
    else:
        raise TypeError(f"operator must be a bool, an OperatorConfig or an operator object, got "
                        f"{type(operator).__name__}")
    for wrap in gym_wrappers:
        env = wrap(env)
    # outermost, so that the operator's noise is re-seeded from the episode seed as well
    return EpisodeSeeding(env, *episode_seeding) if episode_seeding is not None else env


def _single_env(task, obs_mode, image_size, operator, max_episode_steps, device, episode_seeding,
                gym_wrappers, task_kwargs) -> EnvBase:
    genv = make_gym_env(
        task, obs_mode, image_size=image_size, operator=operator,
        max_episode_steps=max_episode_steps, episode_seeding=episode_seeding, gym_wrappers=gym_wrappers,
        **task_kwargs,
    )
    env = GymWrapper(genv, device=device)
    env.set_info_dict_reader(InfoReader())
    return env


def make_env(
    task: str,
    obs_mode: str = "state",
    num_envs: int = 1,
    parallel: bool = False,
    *,
    image_size: int = 128,
    operator=False,
    max_episode_steps: int | None = None,
    seed: int | None = None,
    device: str | torch.device = "cpu",
    transforms: Sequence[Transform] = (),
    episode_seeding: tuple[int, ...] | None = None,
    gym_wrappers: Sequence[Callable] = (),
    **task_kwargs,
) -> TransformedEnv:
    """A TorchRL env of a UR7e task with the standard transforms.

    Args:
        task: task name (``"PickEggplant"``, ...) or Gymnasium id.
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        num_envs: number of copies; 1 gives an unbatched env, more a batched env.
        parallel: with ``num_envs > 1``, ``ParallelEnv`` (worker processes) instead of
            ``SerialEnv``.
        image_size: camera resolution in pixel modes.
        operator: ``False``, ``True``, an :class:`~ur7e_envs.operator.OperatorConfig` or an
            operator object (a person, :class:`~ur7e_envs.teleop.HumanOperator`; single env only):
            the (simulated) human takes over inside each env (its takeovers appear as
            ``("next", "intervener") == Intervener.HUMAN`` (2) and ``("next", "executed_action")``).
        max_episode_steps: override of the task horizon.
        seed: seed the env(s) (``env.set_seed``).
        device: device of the tensordicts.
        transforms: extra transforms appended after the standard ones (e.g. the agentic
            intervention transform, which should come last).
        episode_seeding: ``(run seed, first episode index[, stride])`` for per-episode seeds (single
            env only; see :func:`make_gym_env`).
        gym_wrappers: Gymnasium wrappers outside the operator (see :func:`make_gym_env`).
        **task_kwargs: passed to the task constructor.

    Examples:
        >>> env = make_env("PickEggplant", obs_mode="state")
        >>> td = env.rollout(3)
        >>> td["next", "progress"].shape
        torch.Size([3, 1])
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if episode_seeding is not None and num_envs != 1:
        raise ValueError("episode_seeding is supported with num_envs=1 only")
    if num_envs != 1 and (gym_wrappers or callable(getattr(operator, "command", None))):
        raise ValueError("an operator object (a person) and gym_wrappers need num_envs=1: one person, one env")
    args = (task, obs_mode, image_size, operator, max_episode_steps, device, episode_seeding,
            tuple(gym_wrappers), dict(task_kwargs))

    def create() -> EnvBase:
        return _single_env(*args)

    if num_envs == 1:
        base: EnvBase = create()
    else:
        batched: Callable = ParallelEnv if parallel else SerialEnv
        base = batched(num_envs, EnvCreator(create), device=device)
    ts: list[Transform] = [InitTracker(), StepCounter(), RewardSum(), DoubleToFloat()]
    if obs_mode != "state":
        keys: list[NestedKey] = list(PIXEL_KEYS)
        ts.append(ToTensorImage(in_keys=keys, out_keys=keys))
    ts.extend(transforms)
    env = TransformedEnv(base, Compose(*ts))
    if seed is not None:
        env.set_seed(int(seed))
    return env
