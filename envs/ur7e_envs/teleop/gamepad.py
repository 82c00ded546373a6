"""A gamepad through pygame's joystick API: a documented button map and the polled device.

The default :class:`GamepadMap` is for an Xbox-layout pad as SDL 2 numbers it on Linux
(axes ``0`` / ``1`` left stick, ``3`` / ``4`` right stick; buttons ``0`` A, ``1`` B, ``2`` X,
``3`` Y, ``5`` RB; hat ``0`` the d-pad), in the spirit of LeRobot's gym-hil gamepad teleop
(hold a shoulder button to intervene, sticks move the end effector):

=================  ==========================================================
left stick         up / down: ``+x`` / ``-x``; left / right: ``+y`` / ``-y``
right stick        up / down: ``+z`` / ``-z``; left / right: ``+rz`` / ``-rz``
d-pad              up / down: ``+ry`` / ``-ry``; left / right: ``+rx`` / ``-rx``
RB (held)          intervene (take over; releasing hands back)
A / B              close / open the gripper
Y                  done: end the session after this episode
X                  reset: discard this episode
=================  ==========================================================

Other pads number their axes and buttons differently: pass a ``GamepadMap`` with their
indices (``python -c "import pygame; ..."`` prints them; see the README's "Drive it yourself").
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .devices import DeviceInput, PolledDevice, TeleopDeviceError, missing_package_error

__all__ = ["GamepadMap", "GamepadDevice"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GamepadMap:
    """Which axis / button / hat of a gamepad drives what (defaults: the module's table).

    Args:
        x_axis, y_axis, z_axis, yaw_axis: axis indices of ``dx``, ``dy``, ``dz``, ``rz``.
        invert: per motion axis (``dx, dy, dz, rz``), whether stick-positive is motion-negative
            (SDL reports stick up and stick left as negative values).
        hat: the d-pad's hat index (``ry`` from its vertical, ``rx`` from its horizontal part),
            or ``None``.
        intervene, close, open, done, reset: button indices.
        axis_deadzone: stick values with ``|v| < axis_deadzone`` read zero (sticks drift).

    Examples:
        >>> m = GamepadMap()
        >>> axes = [0.0, -1.0, 0.0, 0.0, 0.0, 0.0]  # left stick pushed up
        >>> buttons = [1, 0, 0, 0, 0, 1]            # A and RB held
        >>> i = m.read(axes, buttons, [(0, 0)])
        >>> i.twist.tolist(), i.gripper, i.intervene
        ([1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, True)
    """

    x_axis: int = 1
    y_axis: int = 0
    z_axis: int = 4
    yaw_axis: int = 3
    invert: tuple[bool, bool, bool, bool] = (True, True, True, True)
    hat: int | None = 0
    intervene: int = 5
    close: int = 0
    open: int = 1
    done: int = 3
    reset: int = 2
    axis_deadzone: float = 0.1

    def __post_init__(self):
        if not 0 <= self.axis_deadzone < 1:
            raise ValueError(f"GamepadMap.axis_deadzone must be in [0, 1), got {self.axis_deadzone}")
        if len(self.invert) != 4:
            raise ValueError(f"GamepadMap.invert needs 4 flags (dx, dy, dz, rz), got {self.invert}")

    def required(self) -> tuple[int, int, int]:
        """The number of axes, buttons and hats a pad needs for this map."""
        axes = max(self.x_axis, self.y_axis, self.z_axis, self.yaw_axis) + 1
        buttons = max(self.intervene, self.close, self.open, self.done, self.reset) + 1
        return axes, buttons, (0 if self.hat is None else self.hat + 1)

    def read(self, axes: Sequence[float], buttons: Sequence[int], hats: Sequence[tuple[int, int]] = ()) -> DeviceInput:
        """The input given by one reading of the pad's axes, buttons and hats."""
        n_axes, n_buttons, n_hats = self.required()
        if len(axes) < n_axes or len(buttons) < n_buttons or len(hats) < n_hats:
            raise ValueError(f"this GamepadMap needs >= {n_axes} axes, {n_buttons} buttons, {n_hats} hats; the pad "
                             f"reports {len(axes)}, {len(buttons)}, {len(hats)} (pass a GamepadMap for this pad)")

        def axis(i: int, flip: bool) -> float:
            v = float(np.clip(axes[i], -1.0, 1.0))
            v = 0.0 if abs(v) < self.axis_deadzone else v
            return -v if flip else v

        twist = np.zeros(6)
        twist[0] = axis(self.x_axis, self.invert[0])
        twist[1] = axis(self.y_axis, self.invert[1])
        twist[2] = axis(self.z_axis, self.invert[2])
        twist[5] = axis(self.yaw_axis, self.invert[3])
        if self.hat is not None:
            hx, hy = hats[self.hat]
            twist[3], twist[4] = float(hx), float(hy)
        twist = twist + 0.0  # no -0.0
        close, opening = bool(buttons[self.close]), bool(buttons[self.open])
        gripper = 1.0 if close and not opening else (-1.0 if opening and not close else 0.0)
        return DeviceInput(twist=twist, gripper=gripper, intervene=bool(buttons[self.intervene]),
                           done=bool(buttons[self.done]), reset=bool(buttons[self.reset]))


class GamepadDevice(PolledDevice):
    """A gamepad read with pygame in a daemon thread.

    Args:
        index: which joystick (pygame's index).
        mapping: the button map (default :class:`GamepadMap`).
        poll_hz: reader rate.

    Raises:
        TeleopDeviceError: pygame is missing, no joystick is connected, or the pad has fewer
            axes / buttons than the map needs.
    """

    name = "gamepad"

    def __init__(self, index: int = 0, mapping: GamepadMap | None = None, poll_hz: float = 100.0):
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        try:
            import pygame
        except ImportError as e:
            raise missing_package_error("gamepad", "pygame", "pygame") from e
        self._pygame = pygame
        self.mapping = mapping or GamepadMap()
        os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")  # read while the viewer has focus
        pygame.display.init()  # the event queue (joystick state) needs the video subsystem
        pygame.joystick.init()
        count = pygame.joystick.get_count()
        if count <= index:
            raise TeleopDeviceError(f"no gamepad found: pygame sees {count} joystick(s), index {index} requested; "
                                    "plug the pad in (on Linux the user needs read access to /dev/input/event*, "
                                    "e.g. membership of the 'input' group)")
        self._pad = pygame.joystick.Joystick(index)
        need = self.mapping.required()
        have = (self._pad.get_numaxes(), self._pad.get_numbuttons(), self._pad.get_numhats())
        if any(h < n for h, n in zip(have, need)):
            raise TeleopDeviceError(f"the gamepad {self._pad.get_name()!r} has {have[0]} axes, {have[1]} buttons, "
                                    f"{have[2]} hats; the map needs {need[0]}, {need[1]}, {need[2]}: pass a GamepadMap "
                                    "with this pad's indices")
        logger.info("gamepad: %s opened", self._pad.get_name())
        super().__init__(poll_hz=poll_hz)

    def _poll(self) -> DeviceInput:
        pad = self._pad
        self._pygame.event.pump()
        axes = [pad.get_axis(i) for i in range(pad.get_numaxes())]
        buttons = [pad.get_button(i) for i in range(pad.get_numbuttons())]
        hats = [pad.get_hat(i) for i in range(pad.get_numhats())]
        return self.mapping.read(axes, buttons, hats)

    def _release(self) -> None:
        if getattr(self, "_pad", None) is not None:
            self._pygame.joystick.quit()
            self._pad = None
