"""3Dconnexion SpaceMouse over raw HID: the report parser and the polled device.

HIL-SERL's operators intervene with a SpaceMouse (``franka_env/spacemouse``: a vendored
``pyspacemouse`` 1.0.3, a reader process, shared state). Its reports, as ``pyspacemouse``'s
device table reads them:

* **split layout** (SpaceNavigator, SpaceMouse Compact, SpaceMouse Pro, SpacePilot): report 1
  carries the translation ``x, y, z`` as little-endian int16 in bytes 1-6, report 2 the
  rotation ``pitch, roll, yaw`` in bytes 1-6;
* **combined layout** (SpaceMouse Wireless / Pro Wireless, the Universal Receiver): report 1
  carries all six in bytes 1-12;
* report 3: the buttons, bit 0 / bit 1 of byte 1 the left / right button.

Each axis is scaled by ``1 / 350`` (full deflection is about +-350) with pyspacemouse's signs
(``y``, ``z``, ``pitch``, ``roll`` flipped), then mapped to the action frame as HIL-SERL's
``SpaceMouseExpert`` does: ``[-y, x, z, -roll, -pitch, -yaw]``. HIL-SERL's gripper rule: the left
button closes, the right one opens.

The device reads through ``hidapi`` (``pip install hidapi``: cython-hidapi, whose wheels bundle
libusb / libudev, so no system library is needed, unlike ``pyspacemouse``'s ``easyhid``), with
the parser below, which the tests feed raw reports.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .devices import DeviceInput, PolledDevice, TeleopDeviceError, missing_package_error

__all__ = ["SPACEMOUSE_MODELS", "SPACEMOUSE_UDEV_RULE", "SpaceMouseModel", "SpaceMouseParser", "SpaceMouseDevice"]

logger = logging.getLogger(__name__)

#: the udev rule that lets a Linux user open 3Dconnexion devices without root
SPACEMOUSE_UDEV_RULE = (
    'SUBSYSTEM=="hidraw", ATTRS{idVendor}=="256f", MODE="0666"\n'
    'SUBSYSTEM=="hidraw", ATTRS{idVendor}=="046d", ATTRS{idProduct}=="c62[5-9b]", MODE="0666"'
)
_UDEV_HINT = (f"on Linux, allow access with a udev rule: write\n{SPACEMOUSE_UDEV_RULE}\nto "
              "/etc/udev/rules.d/99-spacemouse.rules, then run `sudo udevadm control --reload-rules && "
              "sudo udevadm trigger` and plug the device in again")
#: full deflection of an axis in HID counts (pyspacemouse's axis_scale)
AXIS_SCALE = 350.0


@dataclass(frozen=True)
class SpaceMouseModel:
    """A SpaceMouse model: its USB ids and report layout (``"split"`` or ``"combined"``)."""

    name: str
    vendor_id: int
    product_id: int
    layout: str


#: the models pyspacemouse's device table lists with a known layout
SPACEMOUSE_MODELS: tuple[SpaceMouseModel, ...] = (
    SpaceMouseModel("SpaceNavigator", 0x046D, 0xC626, "split"),
    SpaceMouseModel("SpaceExplorer", 0x046D, 0xC627, "split"),
    SpaceMouseModel("SpacePilot", 0x046D, 0xC625, "split"),
    SpaceMouseModel("SpacePilot Pro", 0x046D, 0xC629, "split"),
    SpaceMouseModel("SpaceMouse Pro", 0x046D, 0xC62B, "split"),
    SpaceMouseModel("SpaceMouse Compact", 0x256F, 0xC635, "split"),
    SpaceMouseModel("SpaceMouse Wireless", 0x256F, 0xC62E, "combined"),
    SpaceMouseModel("SpaceMouse Pro Wireless", 0x256F, 0xC632, "combined"),
    SpaceMouseModel("3Dconnexion Universal Receiver", 0x256F, 0xC652, "combined"),
)


def _int16(lo: int, hi: int) -> int:
    v = lo | (hi << 8)
    return v - 65536 if v >= 32768 else v


class SpaceMouseParser:
    """Turns raw SpaceMouse HID reports into :class:`~ur7e_envs.teleop.devices.DeviceInput`.

    The parser holds the latest axes and buttons (a split-layout device sends translation and
    rotation in two reports) and returns the input they give after each report.

    Args:
        layout: ``"split"`` or ``"combined"`` (see the module docstring).
        axis_deadzone: per-axis values with ``|v| < axis_deadzone`` read zero (after scaling).

    Examples:
        >>> p = SpaceMouseParser("split")
        >>> p.feed([1, 94, 1, 0, 0, 0, 0]).twist.round(2).tolist()  # x = +350: full deflection
        [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]
        >>> p.feed([3, 1, 0]).gripper  # left button: close
        1.0
    """

    def __init__(self, layout: str = "split", axis_deadzone: float = 0.0):
        if layout not in ("split", "combined"):
            raise ValueError(f"SpaceMouse layout must be 'split' or 'combined', got {layout!r}")
        if not 0 <= axis_deadzone < 1:
            raise ValueError(f"axis_deadzone must be in [0, 1), got {axis_deadzone}")
        self.layout = layout
        self.axis_deadzone = float(axis_deadzone)
        # pyspacemouse's axes: x, y, z, pitch, roll, yaw (scaled, signed as pyspacemouse does)
        self.axes = np.zeros(6)
        self.buttons = (False, False)

    def feed(self, report) -> DeviceInput:
        """Parse one report (a sequence of byte values, report id first); unknown ids are ignored."""
        data = [int(b) & 0xFF for b in report]
        if not data:
            return self.current()
        rid = data[0]
        signs = (1.0, -1.0, -1.0, -1.0, -1.0, 1.0)  # x, y, z, pitch, roll, yaw (pyspacemouse)
        if rid == 1:
            count = 6 if self.layout == "combined" else 3
            if len(data) < 1 + 2 * count:
                raise ValueError(f"SpaceMouse report 1 of the {self.layout} layout needs {1 + 2 * count} bytes, "
                                 f"got {len(data)}")
            for i in range(count):
                self.axes[i] = signs[i] * _int16(data[1 + 2 * i], data[2 + 2 * i]) / AXIS_SCALE
        elif rid == 2 and self.layout == "split":
            if len(data) < 7:
                raise ValueError(f"SpaceMouse report 2 needs 7 bytes, got {len(data)}")
            for i in range(3):
                self.axes[3 + i] = signs[3 + i] * _int16(data[1 + 2 * i], data[2 + 2 * i]) / AXIS_SCALE
        elif rid == 3 and len(data) >= 2:
            self.buttons = (bool(data[1] & 1), bool(data[1] & 2))
        return self.current()

    def current(self) -> DeviceInput:
        x, y, z, pitch, roll, yaw = np.clip(self.axes, -1.0, 1.0)
        twist = np.array([-y, x, z, -roll, -pitch, -yaw]) + 0.0  # HIL-SERL's SpaceMouseExpert.get_action (+0: no -0.0)
        twist[np.abs(twist) < self.axis_deadzone] = 0.0
        left, right = self.buttons
        gripper = 1.0 if left and not right else (-1.0 if right and not left else 0.0)
        return DeviceInput(twist=twist, gripper=gripper, intervene=left or right)


class SpaceMouseDevice(PolledDevice):
    """A SpaceMouse read through ``hidapi`` in a daemon thread.

    Args:
        model: a model name of :data:`SPACEMOUSE_MODELS` (default: the first one connected).
        axis_deadzone: per-axis dead-zone (see :class:`SpaceMouseParser`).
        poll_hz: reader rate (reads block up to 1 / poll_hz s each).

    Raises:
        TeleopDeviceError: ``hidapi`` is missing, no supported SpaceMouse is connected, or it
            cannot be opened (the message gives the udev rule).
    """

    name = "SpaceMouse"

    def __init__(self, model: str | None = None, axis_deadzone: float = 0.0, poll_hz: float = 200.0):
        try:
            import hid
        except ImportError as e:
            raise missing_package_error("SpaceMouse", "hidapi", "hid") from e
        found = {(d["vendor_id"], d["product_id"]): d for d in hid.enumerate()}
        models = [m for m in SPACEMOUSE_MODELS if (m.vendor_id, m.product_id) in found
                  and (model is None or m.name == model)]
        if not models:
            known = ", ".join(m.name for m in SPACEMOUSE_MODELS)
            want = f"a {model}" if model else "a supported SpaceMouse"
            raise TeleopDeviceError(f"no SpaceMouse found: {want} is not connected or not visible to hidapi "
                                    f"(supported: {known}); {_UDEV_HINT}")
        self.model = models[0]
        self._dev = hid.device()
        try:
            self._dev.open(self.model.vendor_id, self.model.product_id)
        except OSError as e:
            raise TeleopDeviceError(f"cannot open the {self.model.name} ({e}); {_UDEV_HINT}") from e
        self.parser = SpaceMouseParser(self.model.layout, axis_deadzone)
        logger.info("SpaceMouse: %s opened", self.model.name)
        super().__init__(poll_hz=poll_hz)

    def _poll(self) -> DeviceInput | None:
        report = self._dev.read(64, max(1, int(1000 / self.poll_hz)))
        return self.parser.feed(report) if report else None

    def _release(self) -> None:
        if getattr(self, "_dev", None) is not None:
            self._dev.close()
            self._dev = None
