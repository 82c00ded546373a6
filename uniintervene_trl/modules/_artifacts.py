"""One save / load for the networks' artifact folders: ``weights.pt`` (the state dict) + ``config.json`` (with a format tag).

:func:`save_artifact` writes the folder atomically (:func:`~uniintervene_trl._utils.atomic_dir`:
a reader never sees a half-written one, an existing artifact is replaced);
:func:`load_artifact` checks the files and the format tag, builds the network from the
config, loads the weights with ``weights_only=True`` and turns every failure into a
``FileNotFoundError`` (a file is missing) or a ``ValueError`` (a corrupt artifact) worded by
the artifact kind's :class:`ArtifactMessages`. The proxy value, the intervention module and
the recovery policy (:mod:`~uniintervene_trl.modules.value`,
:mod:`~uniintervene_trl.modules.intervention`, :mod:`~uniintervene_trl.modules.recovery_policy`)
save and load through these two.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from .._utils import atomic_dir

__all__ = ["CONFIG_FILE", "WEIGHTS_FILE", "ArtifactMessages", "load_artifact", "save_artifact"]

#: the state dict of an artifact folder
WEIGHTS_FILE = "weights.pt"
#: the JSON config of an artifact folder (its ``"format"`` tag names the kind and version)
CONFIG_FILE = "config.json"


@dataclass(frozen=True)
class ArtifactMessages:
    """The error messages of one artifact kind: ``str.format`` templates of ``path``, ``file`` and ``error``.

    Args:
        missing: ``FileNotFoundError`` when ``file`` is missing.
        bad_config: ``ValueError`` when ``config.json`` is unreadable, has another format tag,
            or its network cannot be built.
        bad_weights: ``ValueError`` when ``weights.pt`` cannot be loaded.
        mismatch: ``ValueError`` when the weights do not fit the network built from the config.

    Examples:
        >>> m = ArtifactMessages.named("proxy-value")
        >>> m.missing.format(path="/a", file=CONFIG_FILE)
        'no proxy-value artifact at /a (missing config.json)'
        >>> m.mismatch.format(path="/a", file=WEIGHTS_FILE, error="size")
        'corrupt proxy-value artifact at /a: bad weights.pt (size)'
    """

    missing: str
    bad_config: str
    bad_weights: str
    mismatch: str

    @classmethod
    def named(cls, kind: str) -> ArtifactMessages:
        """``no <kind> artifact at <path> (missing <file>)`` and ``corrupt <kind> artifact at <path>: bad <file> (<error>)``."""
        corrupt = f"corrupt {kind} artifact at {{path}}: bad {{file}} ({{error}})"
        return cls(missing=f"no {kind} artifact at {{path}} (missing {{file}})", bad_config=corrupt,
                   bad_weights=corrupt, mismatch=corrupt)


def save_artifact(path: str | os.PathLike, state_dict: Mapping[str, torch.Tensor], meta: Mapping[str, Any], *,
                  json_default: Callable[[Any], Any] | None = str) -> str:
    """Write an artifact folder atomically: ``weights.pt`` (``state_dict`` detached on the CPU) and ``config.json`` (``meta``).

    Args:
        path: the artifact folder (replaced if it exists).
        state_dict: the network's state dict.
        meta: the JSON config, written as given (``indent=2``); it carries the ``"format"``
            tag :func:`load_artifact` checks.
        json_default: how values JSON cannot encode are written (``str``: their text; ``None``:
            a ``TypeError``, and nothing is written).

    Returns:
        The absolute artifact path.

    Examples:
        >>> import tempfile
        >>> p = save_artifact(tempfile.mkdtemp() + "/a", nn.Linear(2, 1).state_dict(), {"format": "demo/1"})
        >>> sorted(os.listdir(p))
        ['config.json', 'weights.pt']
    """
    if "format" not in meta:
        raise ValueError("an artifact's meta needs its 'format' tag")
    path = os.path.abspath(os.fspath(path))
    text = json.dumps(meta, indent=2, default=json_default)
    with atomic_dir(path) as tmp:
        torch.save({k: v.detach().cpu().clone() for k, v in state_dict.items()}, os.path.join(tmp, WEIGHTS_FILE))
        with open(os.path.join(tmp, CONFIG_FILE), "w") as f:
            f.write(text)
    return path


def load_artifact(path: str | os.PathLike, format: str, build: Callable[[dict], nn.Module], *,
                  messages: ArtifactMessages, map_location: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """Load an artifact folder written by :func:`save_artifact`: ``(network, meta)``.

    Args:
        path: the artifact folder.
        format: the expected ``"format"`` tag of ``config.json``.
        build: ``meta -> network`` (raise ``ValueError`` / ``TypeError`` / ``KeyError`` on a
            config it cannot build from; reported as a bad ``config.json``).
        messages: the kind's error messages.
        map_location: where the weights are loaded (``torch.load``); the network stays where
            ``build`` put it.

    Returns:
        the network with the weights loaded (its mode as ``build`` left it) and the stored meta.

    Raises:
        FileNotFoundError: the folder or one of its files is missing.
        ValueError: the artifact is corrupt (unreadable JSON or weights, another format tag, or
            weights that do not fit the network).

    Examples:
        >>> import tempfile
        >>> p = save_artifact(tempfile.mkdtemp() + "/a", nn.Linear(2, 1).state_dict(), {"format": "demo/1", "n": 2})
        >>> net, meta = load_artifact(p, "demo/1", lambda m: nn.Linear(m["n"], 1), messages=ArtifactMessages.named("demo"))
        >>> meta["n"], net.weight.shape
        (2, torch.Size([1, 2]))
        >>> load_artifact(p, "other/1", lambda m: nn.Linear(2, 1),
        ...               messages=ArtifactMessages.named("other"))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: corrupt other artifact at ...: bad config.json (config.json is not a other/1 config)
    """
    path = os.fspath(path)
    for file in (CONFIG_FILE, WEIGHTS_FILE):
        if not os.path.isfile(os.path.join(path, file)):
            raise FileNotFoundError(messages.missing.format(path=path, file=file))
    try:
        with open(os.path.join(path, CONFIG_FILE)) as f:
            meta = json.load(f)
        if not isinstance(meta, dict) or meta.get("format") != format:
            raise ValueError(f"{CONFIG_FILE} is not a {format} config")
        net = build(meta)
    except (ValueError, TypeError, KeyError) as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(messages.bad_config.format(path=path, file=CONFIG_FILE, error=e)) from e
    try:
        state = torch.load(os.path.join(path, WEIGHTS_FILE), map_location=map_location, weights_only=True)
    except Exception as e:  # noqa: BLE001 - torch raises several kinds on a truncated / foreign file
        raise ValueError(messages.bad_weights.format(path=path, file=WEIGHTS_FILE, error=e)) from e
    try:
        net.load_state_dict(state)
    except Exception as e:  # noqa: BLE001 - shape / key mismatches, or a state that is not a dict
        raise ValueError(messages.mismatch.format(path=path, file=WEIGHTS_FILE, error=e)) from e
    return net, meta
