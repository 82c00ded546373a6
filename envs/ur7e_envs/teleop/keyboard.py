"""The keyboard, through the MuJoCo viewer's key callback (no extra package or privilege).

``mujoco.viewer.launch_passive(..., key_callback=device.on_key)`` calls :meth:`KeyboardDevice.on_key`
with the GLFW key code of every key press and auto-repeat (there is no release event), so a
motion key moves the arm for ``hold_s`` after its first press and stays active while the OS
repeats it. The default map (:class:`KeyboardMap`) avoids the letter keys, which toggle the
viewer's rendering flags, and Backspace, which resets the viewer's data:

=====================  =============================================
Up / Down              ``+x`` / ``-x``
Left / Right           ``+y`` / ``-y``
Page Up / Page Down    ``+z`` / ``-z``
Insert / Delete        ``+rz`` / ``-rz`` (yaw)
keypad 8 / 2, 4 / 6    ``+ry`` / ``-ry``, ``+rx`` / ``-rx``
Space                  toggle the intervention (take over / hand back)
Enter                  toggle the gripper (close / open)
End                    done: end the session after this episode
Home                   reset: discard this episode
=====================  =============================================

A motion or gripper key also counts as intervening on the steps it acts (HIL-SERL's rule: any
input takes over), so Space is only needed to hold the arm still under the person's control.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .devices import DeviceInput, InputDevice

__all__ = ["GLFW_KEYS", "KeyboardMap", "KeyboardDevice"]

#: GLFW key codes used by the default map (``mujoco.viewer`` passes these)
GLFW_KEYS: dict[str, int] = {
    "space": 32, "enter": 257, "insert": 260, "delete": 261, "right": 262, "left": 263, "down": 264,
    "up": 265, "page_up": 266, "page_down": 267, "home": 268, "end": 269,
    "kp_2": 322, "kp_4": 324, "kp_6": 326, "kp_8": 328,
}


def _default_motion() -> dict[int, tuple[int, float]]:
    k = GLFW_KEYS
    return {k["up"]: (0, 1.0), k["down"]: (0, -1.0), k["left"]: (1, 1.0), k["right"]: (1, -1.0),
            k["page_up"]: (2, 1.0), k["page_down"]: (2, -1.0), k["insert"]: (5, 1.0), k["delete"]: (5, -1.0),
            k["kp_8"]: (4, 1.0), k["kp_2"]: (4, -1.0), k["kp_4"]: (3, 1.0), k["kp_6"]: (3, -1.0)}


@dataclass(frozen=True)
class KeyboardMap:
    """Key codes of the keyboard device (defaults: the module's table).

    Args:
        motion: key code -> (twist index, sign).
        intervene, gripper, done, reset: key codes of the toggles and requests.
        speed: twist magnitude of a held motion key (``1``: the task's full step).
        hold_s: a first press keeps its axis active this long (covers the OS's auto-repeat delay).
        repeat_hold_s: an auto-repeat keeps it active this much longer (covers the repeat interval).
    """

    motion: dict[int, tuple[int, float]] = field(default_factory=_default_motion)
    intervene: int = GLFW_KEYS["space"]
    gripper: int = GLFW_KEYS["enter"]
    done: int = GLFW_KEYS["end"]
    reset: int = GLFW_KEYS["home"]
    speed: float = 0.5
    hold_s: float = 0.3
    repeat_hold_s: float = 0.12

    def __post_init__(self):
        if not 0 < self.speed <= 1:
            raise ValueError(f"KeyboardMap.speed must be in (0, 1], got {self.speed}")
        if self.hold_s <= 0 or self.repeat_hold_s <= 0:
            raise ValueError("KeyboardMap.hold_s and repeat_hold_s must be > 0")
        for code, (axis, sign) in self.motion.items():
            if not 0 <= axis < 6 or sign not in (-1.0, 1.0):
                raise ValueError(f"KeyboardMap.motion[{code}] must be (axis 0-5, sign +-1), got {(axis, sign)}")


class KeyboardDevice(InputDevice):
    """Key presses from the MuJoCo viewer turned into device inputs.

    Args:
        mapping: the key map (default :class:`KeyboardMap`).
        clock: a monotonic clock in seconds (tests pass a fake one).

    Examples:
        >>> t = [0.0]
        >>> kb = KeyboardDevice(clock=lambda: t[0])
        >>> kb.on_key(GLFW_KEYS["up"]); kb.read().twist.tolist(), kb.read().intervene
        ([0.5, 0.0, 0.0, 0.0, 0.0, 0.0], True)
        >>> t[0] = 1.0; kb.read().intervene  # released: the hold ran out
        False
    """

    name = "keyboard"
    needs_viewer = True

    def __init__(self, mapping: KeyboardMap | None = None, clock: Callable[[], float] = time.monotonic):
        self.mapping = mapping or KeyboardMap()
        self.clock = clock
        self._lock = threading.Lock()
        self._until: dict[int, float] = {}  # key code -> time its motion stops
        self._intervene = False
        self._toggle = False  # a gripper toggle not read yet
        self._done = False
        self._reset = False

    def on_key(self, keycode: int) -> None:
        m, now = self.mapping, self.clock()
        with self._lock:
            if keycode in m.motion:
                held = self._until.get(keycode, -np.inf) > now
                self._until[keycode] = now + (m.repeat_hold_s if held else m.hold_s)
            elif keycode == m.intervene:
                self._intervene = not self._intervene
            elif keycode == m.gripper:
                self._toggle = True
            elif keycode == m.done:
                self._done = True
            elif keycode == m.reset:
                self._reset = True

    def read(self) -> DeviceInput:
        m, now = self.mapping, self.clock()
        with self._lock:
            twist = np.zeros(6)
            for code, until in self._until.items():
                if until > now:
                    axis, sign = m.motion[code]
                    twist[axis] += sign * m.speed
            toggle, self._toggle = self._toggle, False
            done, reset = self._done, self._reset
            self._done = self._reset = False
            moving = bool(np.any(twist != 0))
            return DeviceInput(twist=twist, toggle_gripper=toggle, intervene=self._intervene or moving or toggle,
                               done=done, reset=reset)

    def release_all(self) -> None:
        """Forget held keys and the intervention toggle (a new episode starts under the policy)."""
        with self._lock:
            self._until.clear()
            self._intervene = False
