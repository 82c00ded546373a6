"""Episode log: every training episode of a run, the "prior rollouts" dataset.

Layout of a run folder::

    <run_dir>/episodes/index.jsonl          one JSON line per episode (metadata)
    <run_dir>/episodes/ep_000123/           the episode as a memory-mapped TensorDict

Schema of an episode TensorDict (batch size ``[T]``, one row per transition t -> t+1):

=============================  ===============================================================
``observation``                state vector at t (``[T, D]``); pixel modes add
                               ``pixels_scene`` / ``pixels_wrist`` (``[T, 3, H, W]``)
``action``                     the EXECUTED action (``[T, 7]``)
``policy_action``              what the learner's policy proposed (``[T, 7]``)
``intervener``                 0 policy, 1 agentic recovery, 2 human (``[T, 1]``)
``("next", "observation")``    state at t+1 (and the next pixels)
``("next", "reward")``         sparse reward (``[T, 1]``)
``("next", "done"/"terminated"/"truncated")``
``("next", "success")``        success at t+1 (``[T, 1]`` bool)
``("next", "progress")``       privileged progress at t+1 (``[T, 1]``)
=============================  ===============================================================

Metadata (``index.jsonl`` and each episode's ``episode.json``): ``episode`` (id), ``seed`` (the
reset seed), ``task``, ``instruction``, ``obs_mode``, ``length``, ``success``, ``return``,
``human_steps``, ``agent_steps``, ``env_step`` (training env steps at the episode's end).

Logs written before the TCP orientation entered the state as two rotation-matrix columns
(``ur7e_envs.base``) convert exactly with :func:`upgrade_episode_log` into a new folder.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Iterator, Sequence

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

__all__ = ["EPISODE_KEYS", "select_transition_keys", "EpisodeLog", "EpisodeLogError", "load_episodes",
           "upgrade_episode_log"]


class EpisodeLogError(OSError):
    """An episode log cannot be written (a full disk, an unwritable folder) or read (a corrupt episode or index).

    A failed append leaves the log as it was before it (no partial episode, the index line
    not written); reading never modifies a file.
    """


#: written into an upgraded run folder; a folder carrying it is never upgraded again
LAYOUT_MARKER = "obs_layout.json"

EPISODE_KEYS: tuple[NestedKey, ...] = (
    "action",
    "policy_action",
    "intervener",
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "success"),
    ("next", "progress"),
)


def select_transition_keys(data: TensorDictBase, obs_keys: Sequence[NestedKey]) -> TensorDictBase:
    """The stored fields of transitions: observations at t and t+1 plus :data:`EPISODE_KEYS`."""
    keys = [*obs_keys, *(("next", k) for k in obs_keys), *EPISODE_KEYS]
    present = set(data.keys(True, True))
    missing = [k for k in keys if (k if isinstance(k, str) else tuple(k)) not in present]
    if missing:
        raise KeyError(f"transitions are missing keys {missing}")
    return data.select(*keys)


class EpisodeLog:
    """Appends episodes to ``<run_dir>/episodes`` and keeps ``index.jsonl`` in sync.

    Args:
        run_dir: the run folder.
        obs_keys: observation keys to store.
        extra_keys: additional per-step keys stored when an episode has them (e.g. the
            ``perturbation`` tag of generated rollouts).

    Examples:
        >>> import tempfile, torch
        >>> d = tempfile.mkdtemp()
        >>> log = EpisodeLog(d, obs_keys=["observation"])
        >>> T = 3
        >>> ep = TensorDict({"observation": torch.zeros(T, 2), "action": torch.zeros(T, 7),
        ...     "policy_action": torch.zeros(T, 7), "intervener": torch.zeros(T, 1, dtype=torch.long),
        ...     "next": {"observation": torch.ones(T, 2), "reward": torch.zeros(T, 1),
        ...              "done": torch.zeros(T, 1, dtype=torch.bool), "terminated": torch.zeros(T, 1, dtype=torch.bool),
        ...              "truncated": torch.zeros(T, 1, dtype=torch.bool), "success": torch.zeros(T, 1, dtype=torch.bool),
        ...              "progress": torch.zeros(T, 1)}}, [T])
        >>> log.append(ep, {"episode": 0, "seed": 1, "task": "Reach"})
        >>> [e.batch_size for e in load_episodes(d)]
        [torch.Size([3])]
    """

    def __init__(self, run_dir: str, obs_keys: Sequence[NestedKey] = ("observation",),
                 extra_keys: Sequence[NestedKey] = ()):
        self.dir = os.path.join(run_dir, "episodes")
        os.makedirs(self.dir, exist_ok=True)
        self.obs_keys = list(obs_keys)
        self.extra_keys = list(extra_keys)
        self.index_path = os.path.join(self.dir, "index.jsonl")

    def append(self, episode: TensorDictBase, meta: dict) -> None:
        """Write one episode (``[T]`` transitions) and its metadata.

        Raises:
            EpisodeLogError: the episode could not be written (the disk is full, the folder is not
                writable); the log is left as it was before the call.
        """
        ep_id = int(meta["episode"])
        path = os.path.join(self.dir, f"ep_{ep_id:06d}")
        data = select_transition_keys(episode, self.obs_keys)
        present = set(episode.keys(True, True))
        for key in self.extra_keys:
            if (key if isinstance(key, str) else tuple(key)) in present:
                data.set(key, episode.get(key))
        data = data.contiguous()
        tmp = path + ".tmp"
        meta = {**meta, "length": int(data.shape[0])}
        index_size = os.path.getsize(self.index_path) if os.path.exists(self.index_path) else 0
        moved = False
        try:
            shutil.rmtree(tmp, ignore_errors=True)
            data.memmap(tmp)
            with open(os.path.join(tmp, "episode.json"), "w") as f:
                json.dump(meta, f)
            shutil.rmtree(path, ignore_errors=True)
            os.replace(tmp, path)
            moved = True
            with open(self.index_path, "a") as f:
                f.write(json.dumps(meta) + "\n")
        except (OSError, RuntimeError) as e:  # tensordict's memmap may report a failed write as RuntimeError
            shutil.rmtree(tmp, ignore_errors=True)
            if moved:
                shutil.rmtree(path, ignore_errors=True)
            if os.path.exists(self.index_path):
                os.truncate(self.index_path, index_size)  # a partly written line goes
            raise EpisodeLogError(f"could not write episode {ep_id} to {self.dir!r}: {e} (a full disk or an "
                                  "unwritable folder?); the episode log is as it was before this episode") from e

    def next_episode_id(self) -> int:
        """The id of the next episode to append (one past the largest id in the index)."""
        return max((int(m["episode"]) + 1 for m in self.index()), default=0)

    def truncate(self, num_episodes: int) -> None:
        """Drop episodes with id >= ``num_episodes`` (used when a run resumes)."""
        kept = [m for m in self.index() if int(m["episode"]) < num_episodes]
        for name in os.listdir(self.dir):
            if name.startswith("ep_") and int(name[3:9]) >= num_episodes:
                shutil.rmtree(os.path.join(self.dir, name), ignore_errors=True)
        tmp = self.index_path + ".tmp"
        with open(tmp, "w") as f:
            for m in kept:
                f.write(json.dumps(m) + "\n")
        os.replace(tmp, self.index_path)

    def index(self) -> list[dict]:
        if not os.path.exists(self.index_path):
            return []
        out = []
        with open(self.index_path) as f:
            for n, line in enumerate(f, 1):
                if not line.strip():
                    continue
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError as e:
                    raise EpisodeLogError(f"{self.index_path}:{n}: the episode index is corrupt ({e}); "
                                          "nothing was changed") from e
        return out


def _iter_episode_dirs(run_dir: str) -> Iterator[str]:
    d = os.path.join(run_dir, "episodes")
    if not os.path.isdir(d):
        raise FileNotFoundError(f"no episode log in {run_dir!r} (missing {d})")
    for name in sorted(os.listdir(d)):
        if name.startswith("ep_") and not name.endswith(".tmp"):
            yield os.path.join(d, name)


def _check_memmap_sizes(folder: str, path: str) -> None:
    """Refuse memory-mapped files shorter than their ``meta.json`` shapes say, before loading.

    tensordict's ``load_memmap`` would grow a file cut short with zeros (modifying it and reading
    zeros as data); this reads only the ``meta.json`` files and the file sizes.
    """
    meta_path = os.path.join(folder, "meta.json")
    if not os.path.isfile(meta_path):
        raise EpisodeLogError(f"episode {path!r} is corrupt: {os.path.relpath(meta_path, path)} is missing")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise EpisodeLogError(f"episode {path!r} is corrupt: {os.path.relpath(meta_path, path)}: {e}") from e
    for key, entry in meta.items():
        if not isinstance(entry, dict):
            continue
        if entry.get("type") == "TensorDict":
            _check_memmap_sizes(os.path.join(folder, key), path)
        elif "shape" in entry and "dtype" in entry:
            dtype = getattr(torch, str(entry["dtype"]).removeprefix("torch."), None)
            if not isinstance(dtype, torch.dtype):
                continue
            need = math.prod(entry["shape"]) * torch.empty((), dtype=dtype).element_size()
            filename = os.path.join(folder, key + ".memmap")
            have = os.path.getsize(filename) if os.path.isfile(filename) else -1
            if have < need:
                raise EpisodeLogError(
                    f"episode {path!r} is corrupt: {os.path.relpath(filename, path)} "
                    + ("is missing" if have < 0 else f"holds {have} bytes, its {tuple(entry['shape'])} {dtype} need {need}"))


def load_episodes(run_dir: str, *, with_meta: bool = False):
    """Load a run's episode log as a list of TensorDicts (``[T]`` each), read into memory.

    Each episode is read from its memory-mapped files and copied, so no file stays mapped: a
    memory built from thousands of episodes (about 15 files each) would otherwise exceed the
    kernel's map limit (``vm.max_map_count``, 65,530 by default) and fail with ``Cannot allocate
    memory``.

    Args:
        run_dir: the run folder.
        with_meta: also return the per-episode metadata dicts.
    """
    eps, metas = [], []
    for path in _iter_episode_dirs(run_dir):
        _check_memmap_sizes(path, path)
        try:
            eps.append(TensorDict.load_memmap(path).to_tensordict())
            with open(os.path.join(path, "episode.json")) as f:
                metas.append(json.load(f))
        except Exception as e:  # noqa: BLE001 - any failure to read one episode means a corrupt episode
            raise EpisodeLogError(f"episode {path!r} is corrupt or unreadable: {e}") from e
        length = metas[-1].get("length")
        if length is not None and eps[-1].shape[0] != length:
            raise EpisodeLogError(f"episode {path!r} is corrupt: {eps[-1].shape[0]} steps, its episode.json says {length}")
    return (eps, metas) if with_meta else eps


def _former_layout_problem(states: np.ndarray) -> str:
    """Why ``states`` cannot be former-layout states ('' if they can)."""
    from ur7e_envs.base import PROPRIO_DIM

    if states.shape[-1] < PROPRIO_DIM - 2:
        return f"has {states.shape[-1]} dims (a former-layout state has >= {PROPRIO_DIM - 2})"
    if not np.allclose(np.linalg.norm(states[..., 3:7], axis=-1), 1.0, atol=1e-3):
        return "[3:7] is not a unit quaternion"
    c0, c1 = states[..., 3:6], states[..., 6:9]
    if (np.allclose(np.linalg.norm(c0, axis=-1), 1.0, atol=1e-4) and np.allclose(np.linalg.norm(c1, axis=-1), 1.0, atol=1e-4)
            and np.allclose((c0 * c1).sum(-1), 0.0, atol=1e-4)):
        return "[3:9] already holds two orthonormal rotation columns (the current layout)"
    return ""


def upgrade_episode_log(src: str, dst: str, state_keys: Sequence[NestedKey] = ("observation", ("next", "observation"))
                        ) -> int:
    """Copy a run folder whose states have the former TCP-quaternion layout into ``dst``, with the
    states converted to the current layout (:func:`ur7e_envs.base.upgrade_quaternion_state`).

    ``src`` is only read. Files beside ``episodes/`` and the index are copied as they are; the
    copy is assembled in ``<dst>.tmp`` and renamed to ``dst`` once every episode converted (on
    any error the staging folder is removed and ``dst`` never appears); ``dst`` gets an
    ``obs_layout.json`` marker.

    Args:
        src: run folder with ``episodes/`` (a HIL run, a rollout or a demo folder).
        dst: new folder (must not exist).
        state_keys: the state-vector keys to convert.

    Returns:
        The number of episodes written.

    Raises:
        FileExistsError: ``dst`` exists.
        ValueError: ``src`` was already upgraded, or its states are not of the former layout
            (``[3:7]`` is not a unit quaternion, or ``[3:9]`` already holds rotation columns).
    """
    from ur7e_envs.base import upgrade_quaternion_state

    if os.path.exists(os.path.join(src, LAYOUT_MARKER)):
        raise ValueError(f"{src!r} is already in the current layout ({LAYOUT_MARKER})")
    if os.path.exists(dst):
        raise FileExistsError(f"{dst!r} exists; choose a new folder")
    paths = list(_iter_episode_dirs(src))
    staging = dst.rstrip("/") + ".tmp"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        shutil.copytree(src, staging, ignore=lambda d, names: [n for n in names if n.startswith("ep_")])
        for path in paths:
            td = TensorDict.load_memmap(path).to_tensordict()
            for key in state_keys:
                old = td.get(key).numpy()
                problem = _former_layout_problem(old)
                if problem:
                    raise ValueError(f"{path!r}: {key!r} {problem}; not a former-layout log")
                td.set(key, torch.from_numpy(upgrade_quaternion_state(old)), inplace=False)
            out = os.path.join(staging, "episodes", os.path.basename(path))
            td.memmap(out)
            shutil.copy2(os.path.join(path, "episode.json"), os.path.join(out, "episode.json"))
        with open(os.path.join(staging, LAYOUT_MARKER), "w") as f:
            json.dump({"tcp_orientation": "rot6", "upgraded_from": os.path.abspath(src)}, f)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    os.replace(staging, dst)
    return len(paths)
