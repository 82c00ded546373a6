"""Demonstrations as a dataset: :func:`load_demo_dataset` reads a demo episode log as one flat TensorDict.

Recording them (:func:`~uniintervene_trl.collectors.demos.collect_demos`, with
:class:`~uniintervene_trl.collectors.policies.ExpertPolicy`) lives in
:mod:`uniintervene_trl.collectors`; :func:`~uniintervene_trl.envs.task_instruction` in
:mod:`uniintervene_trl.envs`. Those names stay importable from here for older code.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase

from .._utils import moved_names
from .episodes import load_episodes

__all__ = ["load_demo_dataset"]

# moved (this module must not import them: data sits below collectors and envs)
__getattr__ = moved_names(__name__, {
    "ExpertPolicy": "uniintervene_trl.collectors.policies",
    "collect_demos": "uniintervene_trl.collectors.demos",
    "task_instruction": "uniintervene_trl.envs",
})


def load_demo_dataset(path: str, obs_keys: Sequence[NestedKey] = ("observation",)) -> TensorDictBase:
    """All demo transitions of ``path`` as one flat TensorDict."""
    eps = load_episodes(path)
    if not eps:
        raise FileNotFoundError(f"no demo episodes in {path!r}")
    return torch.cat([e.to_tensordict() for e in eps], 0)
