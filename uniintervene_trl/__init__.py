"""UniIntervene on TorchRL.

The shared vocabulary (:mod:`uniintervene_trl._keys`) is re-exported here: the
:class:`~ur7e_envs.types.Intervener` tags and the observation modes.

Examples:
    >>> import uniintervene_trl
    >>> int(uniintervene_trl.Intervener.HUMAN), uniintervene_trl.OBS_MODES[0]
    (2, 'state')
"""

from __future__ import annotations

import os

# headless rendering unless the caller chose a backend: MuJoCo reads MUJOCO_GL when it is
# first imported, which any submodule may do (through ur7e_envs)
os.environ.setdefault("MUJOCO_GL", "egl")

__all__ = ["Intervener", "OBS_MODES", "ObsMode"]


def __getattr__(name: str):
    # lazy, so that light submodules (results, tables) do not import torch / MuJoCo
    if name in __all__:
        from . import _keys

        return getattr(_keys, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
