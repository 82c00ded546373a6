"""A person as the operator: :class:`HumanOperator`, a drop-in for the simulated operator.

``OperatorWrapper(env, operator=HumanOperator(device))`` behaves as with the simulated
operator: on every step the wrapper asks the operator for a command; when the person acts,
the env executes their action and the step is tagged ``intervener = 2`` with the policy's
proposal in ``policy_action`` and the person's in ``executed_action``, so the buffers, the IR
counters, the agentic trigger and the tables work unchanged.

The person acts on a step when the device reports any input (HIL-SERL's
``SpacemouseIntervention``: the twist's norm above ``1e-3``, or a gripper button), or the
intervention button is held; releasing everything hands back (after ``release_steps`` more
steps, 0 by default as in HIL-SERL). The twist maps to the task's 7-D action
(:func:`twist_to_action`): the same per-step scales the policy's actions have
(``ControlConfig.pos_scale`` / ``rot_scale``), the dimensions the task does not use zeroed, and
the target clamped to the task's pose limits by the controller, so the person cannot leave
the safety box either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control import ACTION_DIM
from ..operator import OperatorPhase
from .devices import DeviceInput, InputDevice

__all__ = ["HumanOperatorConfig", "HumanOperator", "twist_to_action"]


@dataclass(frozen=True)
class HumanOperatorConfig:
    """How a device's input becomes the person's action.

    Args:
        intervention_threshold: the twist's norm above which the person acts (HIL-SERL: 1e-3).
        translation_scale: gain on the twist's ``dx, dy, dz`` (1: full deflection = one full
            action step, ``pos_scale`` metres).
        rotation_scale: gain on ``rx, ry, rz``.
        release_steps: the person keeps control this many steps after the last input.
    """

    intervention_threshold: float = 1e-3
    translation_scale: float = 1.0
    rotation_scale: float = 1.0
    release_steps: int = 0

    def __post_init__(self):
        if self.intervention_threshold < 0:
            raise ValueError(f"HumanOperatorConfig.intervention_threshold must be >= 0, got {self.intervention_threshold}")
        if self.translation_scale <= 0 or self.rotation_scale <= 0:
            raise ValueError("HumanOperatorConfig.translation_scale and rotation_scale must be > 0")
        if self.release_steps < 0:
            raise ValueError(f"HumanOperatorConfig.release_steps must be >= 0, got {self.release_steps}")


def twist_to_action(inp: DeviceInput, active_dims: tuple[int, ...], gripper_closed: bool,
                    config: HumanOperatorConfig | None = None) -> np.ndarray:
    """The 7-D action of a device input for a task.

    Args:
        inp: the device's input.
        active_dims: the task's ``active_action_dims`` (others are zeroed; no gripper dim: the
            gripper button is ignored).
        gripper_closed: whether the gripper is commanded closed now (resolves a toggle).
        config: scales (default :class:`HumanOperatorConfig`).

    Examples:
        >>> from ur7e_envs.teleop.devices import DeviceInput
        >>> inp = DeviceInput(twist=[0.5, 0, 0, 0, 0, 1], gripper=1.0)
        >>> twist_to_action(inp, (0, 1, 2, 5, 6), gripper_closed=False).tolist()
        [0.5, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0]
        >>> twist_to_action(inp, (0, 1, 2), gripper_closed=False).tolist()  # no yaw, no gripper
        [0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    cfg = config or HumanOperatorConfig()
    a = np.zeros(ACTION_DIM)
    a[:3] = inp.twist[:3] * cfg.translation_scale
    a[3:6] = inp.twist[3:] * cfg.rotation_scale
    if inp.toggle_gripper:
        a[6] = -1.0 if gripper_closed else 1.0
    else:
        a[6] = inp.gripper
    mask = np.zeros(ACTION_DIM, dtype=bool)
    mask[list(active_dims)] = True
    return np.clip(np.where(mask, a, 0.0), -1.0, 1.0)


class HumanOperator:
    """The operator role played by a person through an input device.

    Has the interface :class:`~ur7e_envs.operator.OperatorWrapper` uses (:meth:`reset`,
    :meth:`command`, :meth:`observe`, ``phase``, ``takeovers``, ``intervening``,
    ``agentic_active``). :meth:`command` reads the device once per step.

    Args:
        device: the input device.
        config: see :class:`HumanOperatorConfig`.

    Examples:
        >>> import numpy as np, ur7e_envs
        >>> from ur7e_envs.operator import OperatorWrapper
        >>> from ur7e_envs.teleop import ScriptedDevice
        >>> dev = ScriptedDevice([{}, {"twist": [0, 0, 1, 0, 0, 0]}, {}])
        >>> env = OperatorWrapper(ur7e_envs.make("PickEggplant"), operator=HumanOperator(dev))
        >>> _ = env.reset(seed=0)
        >>> [int(env.step(np.zeros(7))[4]["intervener"]) for _ in range(3)]
        [0, 2, 0]
    """

    def __init__(self, device: InputDevice, config: HumanOperatorConfig | None = None):
        self.device = device
        self.config = config or HumanOperatorConfig()
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start an episode under the policy (the seed is unused: a person is not seeded)."""
        self.phase = OperatorPhase.WATCHING
        self.takeovers = 0
        self.human_steps = 0
        self._hold = 0
        self.done_requested = False
        self.reset_requested = False
        self.last_input = DeviceInput()
        self.agentic_active = False
        release = getattr(self.device, "release_all", None)
        if release is not None:
            release()

    @property
    def intervening(self) -> bool:
        return self.phase == OperatorPhase.INTERVENING

    def wants_control(self, inp: DeviceInput) -> bool:
        """HIL-SERL's rule: any motion past the threshold, a gripper input, or the button."""
        moving = float(np.linalg.norm(inp.twist)) > self.config.intervention_threshold
        return bool(inp.intervene or moving or inp.gripper != 0 or inp.toggle_gripper)

    def command(self, env) -> np.ndarray | None:
        """Read the device; the person's 7-D action for this step, or ``None`` (the policy acts)."""
        inp = self.device.read()
        self.last_input = inp
        self.done_requested |= inp.done
        self.reset_requested |= inp.reset
        if self.wants_control(inp):
            self._hold = self.config.release_steps
        elif self._hold > 0 and self.intervening:
            self._hold -= 1
        else:
            self.phase = OperatorPhase.WATCHING
            return None
        if not self.intervening:
            self.takeovers += 1
        self.phase = OperatorPhase.INTERVENING
        self.human_steps += 1
        base = env.unwrapped
        return twist_to_action(inp, tuple(base.active_action_dims), bool(base.gripper_closed_command), self.config)

    def observe(self, progress: float, unsafe: bool, success: bool) -> bool:
        """Nothing to decide from the task's state: a person decides by acting (see :meth:`command`)."""
        return self.intervening
