"""Input devices a person drives the arm with: one small interface, read off the env's thread.

Every device reports a :class:`DeviceInput`: a 6-D twist in ``[-1, 1]`` (``dx, dy, dz`` in the
world frame, then ``rx, ry, rz``), a gripper command (``+1`` close, ``-1`` open, ``0`` no
command: the gripper holds), whether the intervention button is held, and the ``done`` /
``reset`` buttons. :meth:`InputDevice.read` never blocks: hardware devices poll in a daemon
thread (:class:`PolledDevice`) and ``read`` returns the latest state, so a slow USB read never
stalls an env step (HIL-SERL's ``SpaceMouseExpert`` does the same with a reader process and
shared state).

Devices: :class:`ScriptedDevice` (replays a recorded sequence: the tests and
``train_hil.py --human-device scripted``), :class:`~ur7e_envs.teleop.spacemouse.SpaceMouseDevice`,
:class:`~ur7e_envs.teleop.gamepad.GamepadDevice` and
:class:`~ur7e_envs.teleop.keyboard.KeyboardDevice`; :func:`make_device` builds one by name.
"""

from __future__ import annotations

import abc
import json
import logging
import os
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

__all__ = ["DEVICES", "DeviceInput", "InputDevice", "PolledDevice", "ScriptedDevice", "TeleopDeviceError",
           "DeviceName", "make_device", "missing_package_error"]

logger = logging.getLogger(__name__)

DeviceName = Literal["spacemouse", "gamepad", "keyboard", "scripted"]
#: the device names :func:`make_device` knows
DEVICES: tuple[str, ...] = ("spacemouse", "gamepad", "keyboard", "scripted")


class TeleopDeviceError(RuntimeError):
    """A device is missing, unsupported or not accessible (the message says what to do)."""


def missing_package_error(device: str, package: str, import_name: str) -> TeleopDeviceError:
    """The error for a device whose Python package is not installed."""
    return TeleopDeviceError(
        f"the {device} needs the Python package {package!r} (import {import_name!r}), which is not installed; "
        f"install the teleop extra: pip install -e '.[teleop]'")


@dataclass(frozen=True)
class DeviceInput:
    """One reading of an input device.

    Args:
        twist: 6 values in ``[-1, 1]``: ``dx, dy, dz, rx, ry, rz`` (world frame, as the action).
        gripper: ``+1`` close, ``-1`` open, ``0`` no command (the gripper holds its state).
        intervene: the intervention button is held (or toggled on, for the keyboard).
        toggle_gripper: flip the gripper from its current command (a single toggle key; the
            operator resolves it against the env's gripper state).
        done: the person asks to end the session (after this episode).
        reset: the person asks to discard this episode and start again.
    """

    twist: np.ndarray = field(default_factory=lambda: np.zeros(6))
    gripper: float = 0.0
    intervene: bool = False
    toggle_gripper: bool = False
    done: bool = False
    reset: bool = False

    def __post_init__(self):
        twist = np.asarray(self.twist, dtype=np.float64).reshape(-1)
        if twist.shape != (6,):
            raise ValueError(f"DeviceInput.twist must have 6 entries, got shape {np.shape(self.twist)}")
        if not np.isfinite(twist).all():
            raise ValueError(f"DeviceInput.twist has non-finite values: {twist.tolist()}")
        object.__setattr__(self, "twist", np.clip(twist, -1.0, 1.0))
        if self.gripper not in (-1.0, 0.0, 1.0):
            raise ValueError(f"DeviceInput.gripper must be -1 (open), 0 (hold) or +1 (close), got {self.gripper}")

    def to_dict(self) -> dict:
        return {"twist": [float(v) for v in self.twist], "gripper": float(self.gripper),
                "intervene": bool(self.intervene),
                "toggle_gripper": bool(self.toggle_gripper), "done": bool(self.done), "reset": bool(self.reset)}

    @classmethod
    def from_dict(cls, d: dict) -> DeviceInput:
        unknown = set(d) - {"twist", "gripper", "intervene", "toggle_gripper", "done", "reset"}
        if unknown:
            raise ValueError(f"unknown DeviceInput field(s) {sorted(unknown)}")
        return cls(twist=np.asarray(d.get("twist", np.zeros(6))), gripper=float(d.get("gripper", 0.0)),
                   intervene=bool(d.get("intervene", False)),
                   toggle_gripper=bool(d.get("toggle_gripper", False)), done=bool(d.get("done", False)),
                   reset=bool(d.get("reset", False)))


class InputDevice(abc.ABC):
    """The interface of every device: :meth:`read` (never blocks) and :meth:`close`.

    Subclasses may override :meth:`on_key` to receive the MuJoCo viewer's key presses
    (:class:`~ur7e_envs.teleop.keyboard.KeyboardDevice`) and set ``needs_viewer``.
    """

    #: human-readable name used in messages
    name: str = "device"
    #: the device gets its input from the MuJoCo viewer's key callback
    needs_viewer: bool = False

    @abc.abstractmethod
    def read(self) -> DeviceInput:
        """The latest input (never blocks)."""

    def close(self) -> None:  # noqa: B027 - most devices hold nothing to release
        """Release the device (idempotent)."""

    def on_key(self, keycode: int) -> None:  # noqa: B027 - only the keyboard listens
        """A key press in the MuJoCo viewer (ignored by devices that do not use the keyboard)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class PolledDevice(InputDevice):
    """A device read by a daemon thread at ``poll_hz``; :meth:`read` returns the latest input.

    Subclasses implement :meth:`_poll` (one blocking read of the hardware, returning a
    :class:`DeviceInput` or ``None`` when nothing new arrived). An exception in the reader
    thread stops it and is re-raised by the next :meth:`read`, naming the device, so a
    disconnected device is a clear error, not a frozen twist.

    Args:
        poll_hz: polling rate of the reader thread.
        start: start the reader thread now (``False``: the caller calls :meth:`start`).
    """

    def __init__(self, poll_hz: float = 200.0, start: bool = True):
        if poll_hz <= 0:
            raise ValueError(f"poll_hz must be > 0, got {poll_hz}")
        self.poll_hz = float(poll_hz)
        self._lock = threading.Lock()
        self._latest = DeviceInput()
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: readings taken by the reader thread so far
        self.polls = 0
        if start:
            self.start()

    def start(self) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.poll_hz
        while not self._stop.is_set():
            try:
                value = self._poll()
            except BaseException as e:  # noqa: BLE001 - handed to the caller by read()
                with self._lock:
                    self._error = e
                return
            if value is not None:
                with self._lock:
                    self._latest = value
                    self.polls += 1
            self._stop.wait(period)

    @abc.abstractmethod
    def _poll(self) -> DeviceInput | None:
        """One blocking read of the hardware (``None``: nothing new)."""

    def read(self) -> DeviceInput:
        with self._lock:
            if self._error is not None:
                raise TeleopDeviceError(f"the {self.name} reader stopped: {self._error!r}") from self._error
            return self._latest

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._thread = None
        self._release()

    def _release(self) -> None:
        """Close the hardware handle (after the reader thread stopped)."""


class ScriptedDevice(InputDevice):
    """Replays a recorded input sequence, one entry per :meth:`read` (then idles).

    The device of the tests and of ``train_hil.py --human-device scripted``: it drives the
    operator wrapper through takeovers, hand-backs and gripper toggles exactly as a person's
    device would, without hardware. Files are JSON lines of :meth:`DeviceInput.to_dict`;
    ``{"repeat": n, ...}`` repeats an entry ``n`` times.

    Args:
        inputs: the sequence (``DeviceInput`` or dicts).
        loop: start over at the end (default: idle, i.e. no input, after the last entry).

    Examples:
        >>> dev = ScriptedDevice([{"twist": [1, 0, 0, 0, 0, 0]}, {"gripper": 1.0}])
        >>> [float(dev.read().twist[0]) for _ in range(3)], dev.reads
        ([1.0, 0.0, 0.0], 3)
    """

    name = "scripted device"

    def __init__(self, inputs: Iterable[DeviceInput | dict], loop: bool = False):
        self.inputs: list[DeviceInput] = [i if isinstance(i, DeviceInput) else DeviceInput.from_dict(i)
                                          for i in inputs]
        self.loop = bool(loop)
        self.reads = 0

    @classmethod
    def load(cls, path: str | os.PathLike, loop: bool = False) -> ScriptedDevice:
        """Read a JSON-lines script (raises naming the file and line on bad input)."""
        inputs: list[DeviceInput] = []
        with open(path) as f:
            for lineno, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    d = json.loads(line)
                    repeat = int(d.pop("repeat", 1))
                    if repeat < 1:
                        raise ValueError(f"repeat must be >= 1, got {repeat}")
                    inputs.extend([DeviceInput.from_dict(d)] * repeat)
                except (ValueError, TypeError) as e:
                    raise ValueError(f"{path}:{lineno}: not a device input ({e})") from e
        return cls(inputs, loop=loop)

    def save(self, path: str | os.PathLike) -> None:
        """Write the script as JSON lines (atomically)."""
        tmp = f"{path}.tmp"
        with open(tmp, "w") as f:
            for i in self.inputs:
                f.write(json.dumps(i.to_dict()) + "\n")
        os.replace(tmp, path)

    def read(self) -> DeviceInput:
        i = self.reads
        self.reads += 1
        if self.loop and self.inputs:
            i %= len(self.inputs)
        return self.inputs[i] if i < len(self.inputs) else DeviceInput()


def make_device(name: DeviceName | str, *, script: str | os.PathLike | Sequence[dict] | None = None,
                **kwargs) -> InputDevice:
    """Build a device by name (``"spacemouse"``, ``"gamepad"``, ``"keyboard"``, ``"scripted"``).

    Args:
        name: the device.
        script: the input sequence of the scripted device (a JSON-lines path or a list of dicts).
        **kwargs: passed to the device's constructor.

    Raises:
        TeleopDeviceError: the device's package is missing or no such device is connected
            (the message names the package, the extra and, for HID devices, the udev rule).
    """
    if name == "scripted":
        if script is None:
            raise ValueError("the scripted device needs a script (--human-script FILE)")
        if isinstance(script, (str, os.PathLike)):
            return ScriptedDevice.load(script, **kwargs)
        return ScriptedDevice(script, **kwargs)
    if name == "spacemouse":
        from .spacemouse import SpaceMouseDevice

        return SpaceMouseDevice(**kwargs)
    if name == "gamepad":
        from .gamepad import GamepadDevice

        return GamepadDevice(**kwargs)
    if name == "keyboard":
        from .keyboard import KeyboardDevice

        return KeyboardDevice(**kwargs)
    raise ValueError(f"unknown device {name!r}; known: {', '.join(DEVICES)}")
