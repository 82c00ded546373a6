"""Recovery memory: balanced recovery segments, retrieval keys and top-1 retrieval (Eq. 7).

The memory ``M`` holds entries ``(o_fail, s_fail, l, o_g, s_g)`` with their metadata and
retrieval key ``phi(o_fail, l)``, built from the items that
:func:`~uniintervene_trl.recovery.mining.select_memory_items` balances out of the mined
candidates. Retrieval (Eq. 7) returns the goal of the entry whose key has the highest cosine
similarity with ``phi(o_t, l)``; a per-task :class:`MemoryRouter` picks the memory by
instruction.

``phi`` is the frozen proxy value's encoder latent (:class:`LatentEmbedder`), L2-normalized;
that latent ends in a ReLU (non-negative, so cosines run high), so ``center=True`` subtracts
the mean key first (measured both ways in ``docs/results/recovery.json``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import nn

from .._keys import (
    GOAL_INDEX_KEY,
    GOAL_KEY,
    GOAL_SIMILARITY_KEY,
    GOAL_VALUE_KEY,
)
from .._utils import atomic_dir
from .mining import (
    PAPER_MEMORY,
    MemoryConfig,
    RecoveryCandidates,
    memory_config_for,
    mine_recovery_segments,
    select_memory_items,
)

logger = logging.getLogger(__name__)

__all__ = [
    # re-exported from .mining (their home), for code that imports them from here
    "MemoryConfig",
    "memory_config_for",
    "PAPER_MEMORY",
    "RecoveryCandidates",
    "mine_recovery_segments",
    "select_memory_items",
    # the memory
    "LatentEmbedder",
    "RecoveryMemory",
    "MemoryRouter",
    "load_recovery_memory",
]

_FORMAT = "uniintervene_trl.recovery_memory/1"


class LatentEmbedder(nn.Module):
    """``phi(o, l)``: a frozen encoder's latent, optionally mean-centered, L2-normalized (Eq. 7).

    Args:
        encoder: the encoder (default use: ``ProxyValue.encoder``); called with the tensors
            of ``in_keys`` in order.
        in_keys: the TensorDict keys it reads (e.g. ``["observation"]`` or with
            ``"instruction_embedding"``).
        center: subtract :attr:`center_vector` (set by :meth:`fit_center`) before normalizing.

    Examples:
        >>> emb = LatentEmbedder(nn.Linear(3, 4), ["observation"])
        >>> z = emb(torch.randn(5, 3))
        >>> z.shape, bool(torch.allclose(z.norm(dim=-1), torch.ones(5)))
        (torch.Size([5, 4]), True)
    """

    def __init__(self, encoder: nn.Module, in_keys: Sequence[NestedKey], *, center: bool = False):
        super().__init__()
        self.encoder = encoder.eval()
        for p in self.encoder.parameters():
            p.requires_grad_(False)
        self.in_keys = list(in_keys)
        self.center = bool(center)
        out = getattr(encoder, "out_features", None)
        self.register_buffer("center_vector", torch.zeros(int(out)) if out else torch.zeros(0))

    @torch.no_grad()
    def latent(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The raw encoder latent."""
        return self.encoder(*inputs)

    @torch.no_grad()
    def fit_center(self, latents: torch.Tensor) -> None:
        """Set the centering vector to the mean of ``latents`` (the memory's raw keys)."""
        self.center_vector = latents.mean(0).detach().clone()

    @torch.no_grad()
    def normalize(self, z: torch.Tensor) -> torch.Tensor:
        """Center (if enabled) and L2-normalize raw latents."""
        if self.center and self.center_vector.numel():
            z = z - self.center_vector
        return z / z.norm(dim=-1, keepdim=True).clamp_min(1e-8)

    @torch.no_grad()
    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.normalize(self.latent(*inputs))

    def from_tensordict(self, td: TensorDictBase) -> torch.Tensor:
        """``phi`` of the keys of a TensorDict."""
        return self(*[td.get(k) for k in self.in_keys])

    def fingerprint(self) -> str:
        """A hash of the encoder's weights and buffers (identifies the embedding space)."""
        h = hashlib.sha256()
        for name, t in sorted(self.encoder.state_dict().items()):
            h.update(name.encode())
            h.update(t.detach().cpu().contiguous().numpy().tobytes())
        return h.hexdigest()[:16]


@dataclass
class _MemoryMeta:
    task: str
    instruction: str
    obs_mode: str
    encoder: str
    center: bool
    in_keys: list
    config: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


def _key_str(key: NestedKey) -> str:
    return key if isinstance(key, str) else "/".join(key)


def _str_key(text: str) -> NestedKey:
    parts = tuple(text.split("/"))
    return parts[0] if len(parts) == 1 else parts


class RecoveryMemory:
    """The recovery memory of one task: entries, retrieval keys and top-1 cosine retrieval (Eq. 7).

    Entries (a ``[N]`` TensorDict, :attr:`entries`): ``fail`` (the observation keys at the
    segment start, ``o_fail``; ``("fail", "state")`` is ``s_fail``), ``goal`` (the same at
    ``t + L``: ``o_g``, ``s_g``), ``key`` (``phi(o_fail, l)``), ``instruction_embedding``
    (the embedding of ``l``, if the embedder reads one), ``episode_id``, ``t``,
    ``value_start`` / ``value_goal`` (normalized), ``raw_goal`` and ``bin``.

    Args:
        entries: the entries (see above).
        embedder: ``phi`` (its encoder is kept frozen).
        task: the task the memory was built for.
        instruction: its instruction ``l``.
        obs_mode: the observation mode of the entries.
        config: the :class:`MemoryConfig` used (stored with the memory).
        extra: more metadata (candidate counts, sources; JSON-serializable).

    Examples:
        >>> emb = LatentEmbedder(nn.Identity(), ["observation"])
        >>> fail = TensorDict({"observation": torch.eye(3), "state": torch.eye(3)}, [3])
        >>> goal = TensorDict({"observation": 2 * torch.eye(3), "state": 2 * torch.eye(3)}, [3])
        >>> mem = RecoveryMemory.from_segments(fail, goal, emb, task="Reach")
        >>> out = mem.retrieve(TensorDict({"observation": torch.tensor([0.1, 0.9, 0.0])}, []))
        >>> int(out["recovery_goal", "index"]), out["recovery_goal", "observation"].tolist()
        (1, [0.0, 2.0, 0.0])
    """

    def __init__(self, entries: TensorDictBase, embedder: LatentEmbedder, *, task: str, instruction: str = "",
                 obs_mode: str = "state", config: MemoryConfig | Mapping[str, Any] | None = None,
                 extra: Mapping[str, Any] | None = None):
        if entries.batch_dims != 1:
            raise ValueError(f"memory entries must be a [N] TensorDict, got batch size {entries.batch_size}")
        self.entries = entries
        self.embedder = embedder
        cfg = config.to_dict() if isinstance(config, MemoryConfig) else dict(config or {})
        self.meta = _MemoryMeta(task, instruction, obs_mode, embedder.fingerprint(), embedder.center,
                                [_key_str(k) for k in embedder.in_keys], cfg, dict(extra or {}))

    # ------------------------------------------------------------------ building
    @classmethod
    def from_segments(cls, fail: TensorDictBase, goal: TensorDictBase, embedder: LatentEmbedder, *, task: str,
                      instruction: str = "", obs_mode: str = "state", metadata: TensorDictBase | None = None,
                      config: MemoryConfig | None = None, extra: Mapping[str, Any] | None = None) -> RecoveryMemory:
        """Build from the failure and goal observations of ``N`` segments; computes the keys.

        ``fail`` must hold every key the embedder reads (an instruction embedding, if read,
        is taken from ``fail``); ``metadata`` (``[N]``) adds per-entry fields.
        """
        n = fail.batch_size[0]
        if goal.batch_size[0] != n:
            raise ValueError(f"{n} failure observations but {goal.batch_size[0]} goals")
        raw = embedder.latent(*[fail.get(k) for k in embedder.in_keys]) if n else torch.zeros(0)
        if embedder.center and n:
            embedder.fit_center(raw)
        entries = TensorDict({"fail": fail.clone(), "goal": goal.clone()}, [n])
        entries.set("key", embedder.normalize(raw) if n else torch.zeros(0, embedder.center_vector.numel()))
        if metadata is not None:
            entries.update(metadata)
        return cls(entries, embedder, task=task, instruction=instruction, obs_mode=obs_mode, config=config,
                   extra=extra)

    def __len__(self) -> int:
        return int(self.entries.batch_size[0])

    @property
    def task(self) -> str:
        return self.meta.task

    @property
    def keys(self) -> torch.Tensor:
        """The ``[N, d]`` unit retrieval keys."""
        return self.entries.get("key")

    # ----------------------------------------------------------------- retrieval
    @torch.no_grad()
    def similarities(self, query: torch.Tensor) -> torch.Tensor:
        """Cosine similarity of unit queries ``[..., d]`` with every key: ``[..., N]``."""
        return query @ self.keys.T

    @torch.no_grad()
    def lookup(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Top-1 entry of each row of ``td``: ``(index [...], cosine [...])`` (Eq. 7)."""
        if len(self) == 0:
            raise RuntimeError(f"the recovery memory of {self.task} is empty")
        missing = [k for k in self.embedder.in_keys if k not in td.keys(include_nested=True)]
        if missing:
            raise KeyError(f"retrieval reads {self.embedder.in_keys}; the tensordict lacks {missing}")
        sim = self.similarities(self.embedder.from_tensordict(td))
        best, idx = sim.max(-1)
        return idx, best

    @torch.no_grad()
    def retrieve_excluding(self, td: TensorDictBase, episode_key: NestedKey = "episode_id") -> TensorDictBase:
        """Replace the goal of each (training) row by the goal retrieved from its failure state.

        The top-1 entry (Eq. 7) among the entries of OTHER episodes than the row's
        (``td[episode_key]``, matched against the entries' ``episode_id``), so a training
        segment never retrieves itself. Writes the goal keys of :meth:`retrieve` into ``td``
        (in place) and returns it. Used to train the recovery policy on the goals it sees at
        deployment (``goal_source="retrieved"``) instead of the segment's own hindsight goal.
        """
        if len(self) == 0:
            raise RuntimeError(f"the recovery memory of {self.task} is empty")
        sim = self.similarities(self.embedder.from_tensordict(td))
        same = td.get(episode_key).reshape(-1, 1) == self.entries.get("episode_id").reshape(1, -1)
        best, idx = sim.masked_fill(same.reshape(sim.shape), float("-inf")).max(-1)
        if bool(torch.isinf(best).any()):
            raise ValueError("a row's episode holds every memory entry: nothing else to retrieve")
        return self._write_goal(td, idx, best)

    def _write_goal(self, out: TensorDictBase, idx: torch.Tensor, best: torch.Tensor) -> TensorDictBase:
        """Write the goal keys of entries ``idx`` (cosine ``best``) into ``out`` (batch shape of ``idx``)."""
        flat = idx.reshape(-1)
        goal = self.entries.get("goal")[flat].reshape(out.batch_size)
        for k in goal.keys():  # o_g ("observation"), s_g ("state") and any other goal entry
            out.set((GOAL_KEY, k), goal.get(k))
        out.set(GOAL_INDEX_KEY, idx.unsqueeze(-1))
        out.set(GOAL_SIMILARITY_KEY, best.unsqueeze(-1))
        if "value_goal" in self.entries.keys():
            out.set(GOAL_VALUE_KEY, self.entries.get("value_goal")[flat].reshape(*out.batch_size, 1).float())
        return out

    @torch.no_grad()
    def retrieve(self, td: TensorDictBase, *, write: bool = True) -> TensorDictBase:
        """Retrieve the goal of the most similar failure state, per row of ``td`` (Eq. 7).

        Writes (``write=True``, in place, and returns ``td``) or returns (a new TensorDict
        of ``td``'s batch size) the keys ``("recovery_goal", "observation")`` (``o_g``),
        ``("recovery_goal", "state")`` (``s_g``), ``("recovery_goal", "index")``,
        ``("recovery_goal", "similarity")`` and ``("recovery_goal", "value")``.
        """
        idx, best = self.lookup(td)
        return self._write_goal(td if write else TensorDict({}, td.batch_size, device=td.device), idx, best)

    # ------------------------------------------------------------------- storage
    def save(self, path: str | os.PathLike) -> str:
        """Write the memory (entries, embedder weights, metadata) atomically into folder ``path``."""
        path = os.path.abspath(os.fspath(path))
        meta = {"format": _FORMAT, **asdict(self.meta), "size": len(self)}
        with atomic_dir(path) as tmp:
            self.entries.memmap(os.path.join(tmp, "entries"))
            torch.save({k: v.detach().cpu() for k, v in self.embedder.state_dict().items()},
                       os.path.join(tmp, "embedder.pt"))
            with open(os.path.join(tmp, "memory.json"), "w") as f:
                json.dump(meta, f, indent=2, default=str)
        return path


def load_recovery_memory(path: str | os.PathLike, encoder: nn.Module, *, task: str | None = None,
                         obs_mode: str | None = None) -> RecoveryMemory:
    """Load a memory written by :meth:`RecoveryMemory.save`, checking it belongs to this setup.

    Args:
        path: the memory folder.
        encoder: the encoder ``phi`` wraps (e.g. the frozen ``ProxyValue.encoder``); its
            weights must be the ones the memory was built with.
        task: expected task (``None``: not checked).
        obs_mode: expected observation mode (``None``: not checked).

    Raises:
        FileNotFoundError: no memory at ``path``.
        ValueError: a corrupt memory, or one built for another task, obs mode or encoder.
    """
    path = os.fspath(path)
    meta_file = os.path.join(path, "memory.json")
    if not os.path.isfile(meta_file):
        raise FileNotFoundError(f"no recovery memory at {path} (missing memory.json)")
    try:
        with open(meta_file) as f:
            meta = json.load(f)
        if meta.get("format") != _FORMAT:
            raise ValueError(f"format {meta.get('format')!r} is not {_FORMAT!r}")
        entries = TensorDict.load_memmap(os.path.join(path, "entries")).to_tensordict()
        emb_state = torch.load(os.path.join(path, "embedder.pt"), map_location="cpu", weights_only=True)
    except (OSError, ValueError, KeyError, RuntimeError, json.JSONDecodeError) as e:
        raise ValueError(f"corrupt recovery memory at {path}: {e}") from e
    if task is not None and meta["task"] != task:
        raise ValueError(f"the recovery memory at {path} was built for task {meta['task']!r}, not {task!r}")
    if obs_mode is not None and meta["obs_mode"] != obs_mode:
        raise ValueError(f"the recovery memory at {path} was built for obs_mode {meta['obs_mode']!r}, "
                         f"not {obs_mode!r}")
    embedder = LatentEmbedder(encoder, [_str_key(k) for k in meta["in_keys"]], center=meta["center"])
    if embedder.fingerprint() != meta["encoder"]:
        raise ValueError(f"the recovery memory at {path} was built with another encoder (fingerprint "
                         f"{meta['encoder']}, this one {embedder.fingerprint()}): rebuild it with "
                         "recipes/build_memory.py for this proxy value")
    embedder.center_vector = emb_state["center_vector"]
    mem = RecoveryMemory.__new__(RecoveryMemory)
    mem.entries = entries
    mem.embedder = embedder
    mem.meta = _MemoryMeta(meta["task"], meta["instruction"], meta["obs_mode"], meta["encoder"], meta["center"],
                           meta["in_keys"], meta.get("config", {}), meta.get("extra", {}))
    if len(mem) != int(meta.get("size", len(mem))):
        raise ValueError(f"corrupt recovery memory at {path}: {len(mem)} entries, memory.json says {meta['size']}")
    return mem


class MemoryRouter:
    """The per-task router: the instruction picks the task's memory (paper Sec. 3.4).

    Args:
        memories: the memories, one per task (their instructions must differ).

    Examples:
        >>> emb = LatentEmbedder(nn.Identity(), ["observation"])
        >>> obs = TensorDict({"observation": torch.eye(2), "state": torch.eye(2)}, [2])
        >>> a = RecoveryMemory.from_segments(obs, obs, emb, task="A", instruction="do a")
        >>> router = MemoryRouter([a])
        >>> router.route("do a").task, router["A"].task
        ('A', 'A')
    """

    def __init__(self, memories: Sequence[RecoveryMemory]):
        self._by_instruction: dict[str, RecoveryMemory] = {}
        self._by_task: dict[str, RecoveryMemory] = {}
        for m in memories:
            key = m.meta.instruction.strip().lower()
            if key in self._by_instruction:
                raise ValueError(f"two memories share the instruction {m.meta.instruction!r}")
            self._by_instruction[key] = m
            self._by_task[m.task] = m

    def route(self, instruction: str) -> RecoveryMemory:
        """The memory of the task with this instruction."""
        key = instruction.strip().lower()
        if key not in self._by_instruction:
            raise KeyError(f"no recovery memory for instruction {instruction!r}; known: "
                           f"{sorted(m.meta.instruction for m in self._by_instruction.values())}")
        return self._by_instruction[key]

    def __getitem__(self, task: str) -> RecoveryMemory:
        if task not in self._by_task:
            raise KeyError(f"no recovery memory for task {task!r}; known: {sorted(self._by_task)}")
        return self._by_task[task]

    def __len__(self) -> int:
        return len(self._by_task)

    def retrieve(self, td: TensorDictBase, instruction: str, *, write: bool = True) -> TensorDictBase:
        """:meth:`RecoveryMemory.retrieve` on the memory this instruction routes to."""
        return self.route(instruction).retrieve(td, write=write)

