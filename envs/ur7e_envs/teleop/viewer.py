"""The MuJoCo passive viewer for a person in the loop, with an overlay of who is acting.

:class:`TeleopViewer` opens ``mujoco.viewer.launch_passive`` on the task's model and data,
forwards its key presses to the device (the keyboard device lives on them; End / Home end the
session after this episode / discard the episode, whatever the device; closing the window ends
the session), and after every step shows
:func:`overlay_text`: who acts (policy / agentic / human), the privileged progress, the step, the
takeovers, and where an agentic method runs, the critic's value and the trigger score ``s_int``,
so a person sees the trigger fire before deciding to take over. The agentic transform pushes the
value and score through :meth:`TeleopViewer.set_agentic_readout` (found with Gymnasium's
``get_wrapper_attr``, as the operator's ``set_agentic_active`` is).

The viewer needs a display (GLFW): on a headless machine run under ``xvfb-run`` or pass
``view=False`` to the recipes.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym

from ..types import Intervener
from .devices import InputDevice
from .keyboard import GLFW_KEYS

__all__ = ["AgenticReadout", "TeleopViewer", "overlay_text"]

logger = logging.getLogger(__name__)


@dataclass
class AgenticReadout:
    """What the agentic transform reports for the step about to run."""

    active: bool = False
    value: float = math.nan
    score: float = math.nan
    fired: bool = False


def overlay_text(info: dict, readout: AgenticReadout | None = None) -> tuple[str, str]:
    """The overlay's two columns (labels, values) for a step's ``info``.

    Examples:
        >>> left, right = overlay_text({"intervener": 2, "progress": 0.5, "operator_takeovers": 1})
        >>> left.splitlines()[0], right.splitlines()[:2]
        ('acting', ['HUMAN', '0.50'])
        >>> overlay_text({"intervener": 0, "progress": 0.1}, AgenticReadout(True, 0.3, 0.9))[1].splitlines()[0]
        'AGENTIC'
    """
    who = int(info.get("intervener", 0))
    if who == Intervener.HUMAN:
        acting = "HUMAN"
    elif who == Intervener.AGENT or (readout is not None and readout.active):
        acting = "AGENTIC"
    else:
        acting = "policy"
    rows = [("acting", acting), ("progress", f"{float(info.get('progress', 0.0)):.2f}"),
            ("takeovers", str(int(info.get("operator_takeovers", 0))))]
    if "pacing_overruns" in info:
        rows.append(("overruns", str(int(info["pacing_overruns"]))))
    if readout is not None and not (math.isnan(readout.value) and math.isnan(readout.score)):
        rows.append(("value", "-" if math.isnan(readout.value) else f"{readout.value:.2f}"))
        rows.append(("s_int", "-" if math.isnan(readout.score) else f"{readout.score:.2f}"
                     + ("  FIRED" if readout.fired else "")))
    return "\n".join(r[0] for r in rows), "\n".join(r[1] for r in rows)


class TeleopViewer(gym.Wrapper):
    """Shows the env in the MuJoCo passive viewer with the overlay; feeds keys to the device.

    Wrap it around the :class:`~ur7e_envs.operator.OperatorWrapper` (it reads the operator's
    ``info``). End / Home and closing the window reach the operator's ``done_requested`` /
    ``reset_requested`` (``info["human_done"]`` / ``["human_reset"]`` from the next step on).

    Args:
        env: the wrapped env (a UR7e task under its operator wrapper).
        device: the person's device (receives the viewer's key presses).
        launch: the viewer launcher (default ``mujoco.viewer.launch_passive``; tests pass a fake).
    """

    def __init__(self, env: gym.Env, device: InputDevice | None = None,
                 launch: Callable | None = None):
        super().__init__(env)
        self.device = device
        self.readout = AgenticReadout()
        try:  # the person's operator takes the End / Home requests
            self._operator = env.get_wrapper_attr("operator")
        except AttributeError:
            self._operator = None
        if not hasattr(self._operator, "done_requested"):
            raise TypeError("TeleopViewer wraps an OperatorWrapper whose operator is a person (HumanOperator)")
        if launch is None:
            import mujoco.viewer

            launch = mujoco.viewer.launch_passive
        base = env.unwrapped
        try:
            self.handle = launch(base.model, base.data, key_callback=self._on_key, show_left_ui=False,
                                 show_right_ui=False)
        except Exception as e:  # GLFW without a display raises from C++
            raise RuntimeError(f"cannot open the MuJoCo viewer ({e}); it needs a display: run under "
                               "`xvfb-run -a` on a headless machine, or pass --no-view") from e

    def _on_key(self, keycode: int) -> None:
        if keycode == GLFW_KEYS["end"]:
            self._operator.done_requested = True
        elif keycode == GLFW_KEYS["home"]:
            self._operator.reset_requested = True
        if self.device is not None:
            self.device.on_key(keycode)

    def set_agentic_readout(self, active: bool, value: float = math.nan, score: float = math.nan,
                            fired: bool = False) -> None:
        """The agentic transform's state for the step about to run (shown after it)."""
        self.readout = AgenticReadout(bool(active), float(value), float(score), bool(fired))

    def _show(self, info: dict) -> None:
        import mujoco

        if not self.handle.is_running():  # the person closed the window
            self._operator.done_requested = True
            return
        left, right = overlay_text(info, self.readout)
        with self.handle.lock():
            self.handle.set_texts([(mujoco.mjtFontScale.mjFONTSCALE_150, mujoco.mjtGridPos.mjGRID_TOPLEFT,
                                    left, right)])
        self.handle.sync()

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.readout = AgenticReadout()
        self._show(info)
        return obs, info

    def step(self, action):
        if not self.handle.is_running():  # closed since the last step: the operator reports it on this one
            self._operator.done_requested = True
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._show(info)
        return obs, reward, terminated, truncated, info

    def close(self):
        handle, self.handle = getattr(self, "handle", None), None
        if handle is not None:
            handle.close()
        super().close()
