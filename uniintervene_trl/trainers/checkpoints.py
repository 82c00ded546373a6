"""Checkpoints of a HIL run: the error type, reading a checkpoint, the global RNG states, and loading a trained actor / learner."""

from __future__ import annotations

import json
import os
import random
import tempfile
from dataclasses import asdict

import numpy as np
import torch

from ..envs import active_action_dims, make_env
from ..modules.sac import make_sac_modules
from ..objectives.sac import SACConfig, SACLearner
from .config import HILConfig

__all__ = ["COMPLETE_MARKER", "CheckpointError", "RunFolderError", "ensure_writable_run_dir", "get_rng_state", "load_actor", "load_learner", "read_checkpoint", "set_rng_state"]


#: the file a checkpoint folder gets last: its presence means the checkpoint is whole
COMPLETE_MARKER = "COMPLETE"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or corrupt."""


class RunFolderError(OSError):
    """A run folder cannot be created or written (a file in the way, no permission, a full disk)."""


def ensure_writable_run_dir(run_dir: str) -> None:
    """Create ``run_dir`` if needed and check a file can be written in it (the probe is removed).

    Raises:
        RunFolderError: naming the folder and the reason; nothing is left behind.

    Examples:
        >>> d = tempfile.mkdtemp()
        >>> ensure_writable_run_dir(os.path.join(d, "run")); os.listdir(os.path.join(d, "run"))
        []
        >>> open(os.path.join(d, "file"), "w").close()
        >>> ensure_writable_run_dir(os.path.join(d, "file", "run"))
        Traceback (most recent call last):
        ...
        uniintervene_trl.trainers.checkpoints.RunFolderError: the run folder '...' cannot be created or written: ...
    """
    try:
        os.makedirs(run_dir, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write_probe_", dir=run_dir)
        os.close(fd)
        os.remove(probe)
    except OSError as e:
        raise RunFolderError(f"the run folder {run_dir!r} cannot be created or written: {e}") from e


def read_checkpoint(ckpt_dir: str, missing: str = "") -> dict:
    """The ``state.pt`` of a complete checkpoint folder (``COMPLETE`` marker written last).

    Args:
        ckpt_dir: the checkpoint folder (``<run_dir>/checkpoints/latest``).
        missing: appended to the message when the checkpoint is missing or incomplete.

    Raises:
        CheckpointError: missing, incomplete or corrupt checkpoint (files are left as they are).
    """
    path = os.path.join(ckpt_dir, "state.pt")
    if not os.path.isfile(os.path.join(ckpt_dir, COMPLETE_MARKER)) or not os.path.isfile(path):
        raise CheckpointError(f"no complete checkpoint in {ckpt_dir!r}{missing}")
    try:
        return torch.load(path, weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure means a corrupt file
        raise CheckpointError(f"checkpoint {path!r} is corrupt or unreadable: {e}") from e


def get_rng_state() -> dict:
    """The global torch / numpy / Python RNG states, as a ``torch.load(weights_only=True)``-safe dict."""
    _, key, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(key.astype(np.int64)), "pos": pos, "has_gauss": has_gauss,
                  "cached_gaussian": cached},
        "python": json.dumps(random.getstate()),
    }


def set_rng_state(rng: dict) -> None:
    """Restore the global torch / numpy / Python RNG states of a :func:`get_rng_state` dict."""
    torch.set_rng_state(rng["torch"])
    np_state = rng["numpy"]
    np.random.set_state(("MT19937", np_state["key"].numpy().astype(np.uint32), int(np_state["pos"]),
                         int(np_state["has_gauss"]), float(np_state["cached_gaussian"])))
    random.setstate(_py_state_from(rng["python"]))


def _py_state_from(s: str):
    v = json.loads(s)
    return (v[0], tuple(v[1]), v[2])


def load_actor(run_dir: str):
    """The actor of a run's latest checkpoint, without touching the run folder.

    Raises:
        CheckpointError: missing, incomplete or corrupt checkpoint (files are left as they are).
    """
    learner, cfg = load_learner(run_dir)
    return learner.actor, cfg


def load_learner(run_dir: str) -> tuple[SACLearner, HILConfig]:
    """The SAC learner (actor, critics, temperature) of a run's latest checkpoint, read-only.

    Raises:
        CheckpointError: missing, incomplete or corrupt checkpoint (files are left as they are).
    """
    cfg_path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(cfg_path):
        raise CheckpointError(f"{run_dir!r} is not a run folder (no config.json)")
    with open(cfg_path) as f:
        cfg = HILConfig.from_dict(json.load(f))
    state = read_checkpoint(os.path.join(run_dir, "checkpoints", "latest"))
    probe = make_env(cfg.task, cfg.obs_mode, image_size=cfg.image_size)
    spec, dim = probe.action_spec, probe.observation_spec["observation"].shape[-1]
    probe.close()
    scaling = (torch.zeros(dim), torch.ones(dim)) if cfg.obs_scaling != "none" else None  # values: the checkpoint's
    actor, critic = make_sac_modules(spec, dim, cfg.obs_mode, hidden=cfg.hidden, image_size=cfg.image_size,
                                     obs_scaling=scaling)
    sac = SACConfig(**{**asdict(cfg.sac), "compile": False})  # inference only: no compile
    learner = SACLearner(actor, critic, sac, active_action_dim=len(active_action_dims(cfg.task, cfg.env_kwargs)))
    learner.load_state_dict(state["learner"])
    return learner, cfg
