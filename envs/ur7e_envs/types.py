"""The shared vocabulary of the UR7e tasks: observation modes, cameras, intervention tags.

One home for the names the envs, the operator wrapper and the TorchRL side
(:mod:`uniintervene_trl._keys` re-exports them) agree on. Plain Python (no torch, no
MuJoCo), so anything can import it.

Examples:
    >>> from ur7e_envs.types import Intervener, OBS_MODES, PIXEL_KEYS
    >>> int(Intervener.HUMAN), Intervener(1).name, OBS_MODES[-1], PIXEL_KEYS[0]
    (2, 'AGENT', 'state+pixels', 'pixels_scene')
"""

from __future__ import annotations

import enum
from typing import Literal

__all__ = [
    "CAMERAS",
    "EXECUTED_ACTION_KEY",
    "INTERVENER_KEY",
    "Intervener",
    "NUM_CAMERAS",
    "OBS_MODES",
    "ObsMode",
    "PIXEL_KEYS",
    "POLICY_ACTION_KEY",
    "STATE_KEY",
    "pixel_mode",
]

#: observation modes of the tasks: the state vector, the cameras + proprio, or both
ObsMode = Literal["state", "pixels", "state+pixels"]
OBS_MODES: tuple[str, ...] = ("state", "pixels", "state+pixels")

#: MuJoCo camera names of the scene (third-person) and wrist cameras
CAMERAS: tuple[str, str] = ("scene_cam", "wrist_cam")
#: observation keys of their images, in the same order (Gymnasium and TensorDict alike)
PIXEL_KEYS: tuple[str, str] = ("pixels_scene", "pixels_wrist")
#: number of cameras a pixel mode observes
NUM_CAMERAS: int = len(CAMERAS)
#: Gymnasium key of the state vector (TorchRL's ``GymEnv`` renames it ``"observation"``)
STATE_KEY = "state"

#: ``info`` keys of the intervention tags (read verbatim into the TensorDict by the TorchRL env)
INTERVENER_KEY = "intervener"
POLICY_ACTION_KEY = "policy_action"
EXECUTED_ACTION_KEY = "executed_action"


class Intervener(enum.IntEnum):
    """Who acted on a step: the value of ``info["intervener"]`` and of the ``intervener`` tag.

    ``POLICY`` (0): the learner's policy; ``AGENT`` (1): the agentic recovery policy;
    ``HUMAN`` (2): the (simulated) human operator. An ``IntEnum``, so the members compare
    equal to the stored integers (``tensor == Intervener.HUMAN`` works).

    Examples:
        >>> Intervener.HUMAN == 2, [m.name for m in Intervener]
        (True, ['POLICY', 'AGENT', 'HUMAN'])
    """

    POLICY = 0
    AGENT = 1
    HUMAN = 2


def pixel_mode(obs_mode: str) -> bool:
    """Whether an observation mode includes the cameras (raises on an unknown mode).

    Examples:
        >>> pixel_mode("state"), pixel_mode("state+pixels")
        (False, True)
    """
    if obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs_mode {obs_mode!r}; known: {', '.join(OBS_MODES)}")
    return obs_mode != "state"
