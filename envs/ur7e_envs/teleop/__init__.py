"""A person in the loop: input devices, the human operator, real-time pacing and the viewer.

Take over from a learning policy (or record demos) on the UR7e tasks with a SpaceMouse, a
gamepad or the keyboard; every step is tagged exactly as the simulated operator's
(``intervener``, ``policy_action``, ``executed_action``)::

    import ur7e_envs
    from ur7e_envs.teleop import make_device, make_teleop_env

    device = make_device("keyboard")           # or "spacemouse", "gamepad"
    env = make_teleop_env("PickEggplant", device)
    obs, info = env.reset(seed=0)

The devices need the ``teleop`` extra (``pip install -e '.[teleop]'``: ``hidapi`` for the
SpaceMouse, ``pygame`` for the gamepad); the keyboard needs nothing but the viewer. Plain
Python and MuJoCo (no torch), like the rest of :mod:`ur7e_envs`.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym

from .devices import (
    DEVICES,
    DeviceInput,
    DeviceName,
    InputDevice,
    PolledDevice,
    ScriptedDevice,
    TeleopDeviceError,
    make_device,
)
from .gamepad import GamepadDevice, GamepadMap
from .human import HumanOperator, HumanOperatorConfig, twist_to_action
from .keyboard import GLFW_KEYS, KeyboardDevice, KeyboardMap
from .pacing import RealTimePacing
from .spacemouse import SPACEMOUSE_MODELS, SPACEMOUSE_UDEV_RULE, SpaceMouseDevice, SpaceMouseParser
from .viewer import AgenticReadout, TeleopViewer, overlay_text

__all__ = [
    "AgenticReadout", "DEVICES", "DeviceInput", "DeviceName", "GLFW_KEYS", "GamepadDevice", "GamepadMap",
    "HumanOperator", "HumanOperatorConfig", "InputDevice", "KeyboardDevice", "KeyboardMap", "PolledDevice",
    "RealTimePacing", "SPACEMOUSE_MODELS", "SPACEMOUSE_UDEV_RULE", "ScriptedDevice", "SpaceMouseDevice",
    "SpaceMouseParser", "TeleopDeviceError", "TeleopViewer", "make_device", "make_teleop_env", "overlay_text",
    "teleop_wrappers", "twist_to_action",
]


def teleop_wrappers(device: InputDevice, *, view: bool = True, realtime: bool = True,
                    rate_hz: float | None = None, launch: Callable | None = None) -> list[Callable[[gym.Env], gym.Env]]:
    """The wrappers a person in the loop needs outside the operator wrapper: pacing, then the viewer.

    Args:
        device: the person's device (the viewer feeds it key presses).
        view: open the MuJoCo viewer (required by the keyboard device).
        realtime: pace steps at the control rate (``rate_hz``, default the env's 10 Hz).
        launch: the viewer launcher (tests pass a fake).
    """
    if device.needs_viewer and not view:
        raise ValueError(f"the {device.name} reads its keys from the MuJoCo viewer: it needs view=True")
    wrappers: list[Callable[[gym.Env], gym.Env]] = []
    if realtime:
        wrappers.append(lambda env: RealTimePacing(env, rate_hz))
    if view:
        wrappers.append(lambda env: TeleopViewer(env, device, launch=launch))
    return wrappers


def make_teleop_env(task: str, device: InputDevice, *, config: HumanOperatorConfig | None = None,
                    view: bool = True, realtime: bool = True, rate_hz: float | None = None,
                    launch: Callable | None = None, **kwargs) -> gym.Env:
    """A task env driven by a person: ``TeleopViewer(RealTimePacing(OperatorWrapper(task, HumanOperator)))``.

    Args:
        task: task name.
        device: the person's device.
        config: how the device's input maps to actions.
        view, realtime, rate_hz, launch: see :func:`teleop_wrappers`.
        **kwargs: passed to :func:`ur7e_envs.make` (``obs_mode``, ...).

    Examples:
        >>> import numpy as np
        >>> env = make_teleop_env("Reach", ScriptedDevice([{"twist": [1, 0, 0, 0, 0, 0]}]), view=False,
        ...                       realtime=False)
        >>> _ = env.reset(seed=0); int(env.step(np.zeros(7))[4]["intervener"])
        2
    """
    from .. import make
    from ..operator import OperatorWrapper

    env: gym.Env = OperatorWrapper(make(task, **kwargs), operator=HumanOperator(device, config))
    for wrap in teleop_wrappers(device, view=view, realtime=realtime, rate_hz=rate_hz, launch=launch):
        env = wrap(env)
    return env
