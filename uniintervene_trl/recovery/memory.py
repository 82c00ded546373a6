"""Recovery memory: mined high-value recovery segments, balanced items and top-1 retrieval.

Paper Sec. 3.4 and Appendix "Recovery Memory Construction". Prior rollouts are scored with the
frozen proxy value V and min-max normalized per episode (``v``, as the trigger labels). A
window ``[t, t + L]`` is a **candidate** recovery segment when

* ``v_{t+L} - v_t >= delta`` (the value rises by ``delta`` within ``L`` steps),
* ``v_t >= start_min`` (the start is "already reasonably high"), and
* ``V(o_{t+L}) >= goal_min`` (the goal's raw value exceeds a threshold).

Candidates are the recovery policy's BC data; a balanced subset, ``bins x quota`` **items**
over equal-width bins of the start value (at most ``per_episode_cap`` items per episode, a
bin short of its quota passes the deficit to the next one, the last bin absorbs the rest),
forms the memory ``M``: entries ``(o_fail, s_fail, l, o_g, s_g)`` with their metadata and
retrieval key ``phi(o_fail, l)``. Retrieval (Eq. 7) returns the goal of the entry whose key
has the highest cosine similarity with ``phi(o_t, l)``.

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
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torch import nn

from .._keys import (
    GOAL_INDEX_KEY,
    GOAL_KEY,
    GOAL_OBSERVATION_KEY,
    GOAL_SIMILARITY_KEY,
    GOAL_STATE_KEY,
    GOAL_VALUE_KEY,
)
from .._utils import atomic_dir
from ..data.labels import DEFAULT_MIN_RANGE, minmax_normalize

logger = logging.getLogger(__name__)

__all__ = [
    "MemoryConfig",
    "memory_config_for",
    "PAPER_MEMORY",
    "RecoveryCandidates",
    "mine_recovery_segments",
    "select_memory_items",
    "LatentEmbedder",
    "RecoveryMemory",
    "MemoryRouter",
    "load_recovery_memory",
]

_FORMAT = "uniintervene_trl.recovery_memory/1"

#: Appendix table "Recovery memory": candidates, items, bins x quota, L, delta (per task).
PAPER_MEMORY: dict[str, dict[str, Any]] = {
    "PickEggplant": {"candidates": 11879, "items": 120, "bins": 10, "quota": 12, "span": 8, "delta": 0.40},
    "TubeInsertion": {"candidates": 14861, "items": 120, "bins": 10, "quota": 12, "span": 8, "delta": 0.40},
    "RAMInsertion": {"candidates": 40742, "items": 120, "bins": 10, "quota": 12, "span": 8, "delta": 0.40},
    "WipeWhiteboard": {"candidates": 17638, "items": 120, "bins": 10, "quota": 12, "span": 8, "delta": 0.40},
    "FoldTowel": {"candidates": 3574, "items": 240, "bins": 20, "quota": 12, "span": 16, "delta": 0.50},
}


@dataclass(frozen=True)
class MemoryConfig:
    """Mining and balancing rules of the recovery memory (Appendix "Recovery Memory Construction").

    Args:
        span: ``L``, the segment length in steps (paper: 8; FoldTowel 16).
        delta: the required rise of the normalized value over the segment (paper: 0.40;
            FoldTowel 0.50).
        start_min: the smallest normalized start value ``v_t`` (paper: "already reasonably
            high"; our default 0.2).
        goal_min: the smallest RAW proxy value ``V(o_{t+L})`` of the goal (paper: "exceeds a
            threshold"; our default 0.2, on the sigmoid value's ``(0, 1)`` scale).
        bins: number of equal-width bins over the candidates' normalized start values.
        quota: items per bin (paper: 12).
        per_episode_cap: at most this many items from one episode (our default 2).
        seed: seed of the per-bin sampling.
        min_range: guard of the per-episode min-max normalization.

    Examples:
        >>> MemoryConfig().span, memory_config_for("FoldTowel").span
        (8, 16)
    """

    span: int = 8
    delta: float = 0.40
    start_min: float = 0.2
    goal_min: float = 0.2
    bins: int = 10
    quota: int = 12
    per_episode_cap: int = 2
    seed: int = 0
    min_range: float = DEFAULT_MIN_RANGE

    def __post_init__(self):
        if self.span < 1:
            raise ValueError(f"MemoryConfig.span must be >= 1, got {self.span}")
        if not 0.0 < self.delta <= 1.0:
            raise ValueError(f"MemoryConfig.delta must be in (0, 1], got {self.delta}")
        if self.bins < 1 or self.quota < 1 or self.per_episode_cap < 1:
            raise ValueError("MemoryConfig.bins, quota and per_episode_cap must be >= 1")

    @property
    def items(self) -> int:
        """The memory size the balancing aims for, ``bins x quota``."""
        return self.bins * self.quota

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def memory_config_for(task: str, **overrides: Any) -> MemoryConfig:
    """The paper's memory settings of a task (L, delta, bins), with overrides.

    Examples:
        >>> c = memory_config_for("FoldTowel", seed=3)
        >>> c.span, c.delta, c.bins, c.items, c.seed
        (16, 0.5, 20, 240, 3)
    """
    paper = PAPER_MEMORY.get(task)
    base = MemoryConfig() if paper is None else MemoryConfig(
        span=paper["span"], delta=paper["delta"], bins=paper["bins"], quota=paper["quota"])
    return replace(base, **overrides)


@dataclass
class RecoveryCandidates:
    """Candidate recovery segments mined from scored episodes (one row per segment).

    Attributes:
        episode: index of the episode (into the sequence passed to the miner), ``[N]`` int64.
        t: segment start step, ``[N]`` int64 (the goal is observation ``t + span``).
        value_start: normalized value ``v_t``, ``[N]``.
        value_goal: normalized value ``v_{t+L}``, ``[N]``.
        raw_goal: raw proxy value ``V(o_{t+L})``, ``[N]``.
        span: ``L``.
    """

    episode: np.ndarray
    t: np.ndarray
    value_start: np.ndarray
    value_goal: np.ndarray
    raw_goal: np.ndarray
    span: int

    def __len__(self) -> int:
        return int(self.episode.shape[0])

    def take(self, idx: np.ndarray) -> RecoveryCandidates:
        """The candidates at ``idx``."""
        return RecoveryCandidates(self.episode[idx], self.t[idx], self.value_start[idx], self.value_goal[idx],
                                  self.raw_goal[idx], self.span)


def mine_recovery_segments(values: Sequence[np.ndarray], config: MemoryConfig | None = None) -> RecoveryCandidates:
    """Mine every candidate window ``[t, t + L]`` of V-scored episodes (the three rules above).

    Args:
        values: one raw value curve per episode, ``V(o_0..o_T)`` (``T + 1`` values: the
            observations of the ``T`` transitions and the last next-observation, so a window
            ``[t, t + L]`` has its ``L`` actions ``a_t..a_{t+L-1}`` logged).
        config: the rules (default :class:`MemoryConfig`).

    Returns:
        The candidates, ordered by episode then ``t``.

    Examples:
        >>> v = np.array([0.0, 0.1, 0.3, 0.3, 0.9, 1.0])   # normalized = raw here
        >>> c = mine_recovery_segments([v], MemoryConfig(span=2, delta=0.4, start_min=0.1, goal_min=0.5))
        >>> c.t.tolist(), c.value_goal.round(2).tolist()
        ([2, 3], [0.9, 1.0])
    """
    cfg = config or MemoryConfig()
    L = cfg.span
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("episode", "t", "vs", "vg", "raw")}
    for i, raw in enumerate(values):
        raw = np.asarray(raw, dtype=np.float64).reshape(-1)
        if raw.size <= L:
            continue
        v = minmax_normalize(raw, cfg.min_range)
        vs, vg, rg = v[:-L], v[L:], raw[L:]
        keep = (vg - vs >= cfg.delta - 1e-12) & (vs >= cfg.start_min) & (rg >= cfg.goal_min)
        t = np.nonzero(keep)[0]
        cols["episode"].append(np.full(t.size, i, dtype=np.int64))
        cols["t"].append(t.astype(np.int64))
        cols["vs"].append(vs[t])
        cols["vg"].append(vg[t])
        cols["raw"].append(rg[t])

    def cat(k: str, dtype) -> np.ndarray:
        return np.concatenate(cols[k]).astype(dtype) if cols[k] else np.zeros(0, dtype=dtype)

    return RecoveryCandidates(cat("episode", np.int64), cat("t", np.int64), cat("vs", np.float64),
                              cat("vg", np.float64), cat("raw", np.float64), L)


def select_memory_items(candidates: RecoveryCandidates, config: MemoryConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Balance candidates into ``bins x quota`` memory items (Appendix "Recovery Memory Construction").

    Equal-width bins span the candidates' normalized start values. Bins are filled in order:
    each draws (seeded, without replacement) up to its quota plus the deficit carried from the
    bins before it, skipping candidates whose episode already gave ``per_episode_cap`` items;
    the last bin absorbs the remaining deficit. If the last bin cannot either, the
    remainder is drawn from the candidates left in any bin (still under the cap); a memory
    that stays short of ``bins x quota`` is returned as is (logged).

    Args:
        candidates: from :func:`mine_recovery_segments`.
        config: bins, quota, cap and seed.

    Returns:
        ``(indices into candidates, bin of each item)``, both ``[n_items]`` int64.

    Examples:
        >>> c = RecoveryCandidates(np.arange(6), np.zeros(6, int), np.linspace(0.2, 0.6, 6),
        ...                        np.ones(6), np.ones(6), 8)
        >>> idx, b = select_memory_items(c, MemoryConfig(bins=2, quota=2))
        >>> sorted(idx.tolist()), b.tolist()
        ([0, 2, 4, 5], [0, 0, 1, 1])
    """
    cfg = config or MemoryConfig()
    n = len(candidates)
    if n == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    rng = np.random.default_rng(cfg.seed)
    lo, hi = float(candidates.value_start.min()), float(candidates.value_start.max())
    width = (hi - lo) / cfg.bins if hi > lo else 1.0
    bin_of = np.clip(((candidates.value_start - lo) / width).astype(np.int64), 0, cfg.bins - 1)
    used = np.zeros(n, dtype=bool)
    per_episode: dict[int, int] = {}
    chosen: list[int] = []
    chosen_bin: list[int] = []

    def draw(pool: np.ndarray, want: int, b: int) -> int:
        got = 0
        for j in rng.permutation(pool):
            if got >= want:
                break
            ep = int(candidates.episode[j])
            if used[j] or per_episode.get(ep, 0) >= cfg.per_episode_cap:
                continue
            used[j] = True
            per_episode[ep] = per_episode.get(ep, 0) + 1
            chosen.append(int(j))
            chosen_bin.append(b)
            got += 1
        return got

    carry = 0
    for b in range(cfg.bins):
        want = cfg.quota + carry
        carry = want - draw(np.nonzero(bin_of == b)[0], want, b)
    if carry > 0:  # the last bin could not absorb it: fill from whatever is left, still capped
        rest = np.nonzero(~used)[0]
        for j in rng.permutation(rest):
            if carry == 0:
                break
            carry -= draw(np.array([j]), 1, int(bin_of[j]))
    if carry > 0:
        logger.info("recovery memory: %d of %d items (%d candidates, per-episode cap %d)",
                    len(chosen), cfg.items, n, cfg.per_episode_cap)
    order = np.argsort(np.asarray(chosen_bin), kind="stable")
    return np.asarray(chosen, dtype=np.int64)[order], np.asarray(chosen_bin, dtype=np.int64)[order]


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
        goal = self.entries.get("goal")[idx]
        td.set(GOAL_OBSERVATION_KEY, goal.get("observation"))
        td.set(GOAL_STATE_KEY, goal.get("state"))
        td.set(GOAL_INDEX_KEY, idx.unsqueeze(-1))
        td.set(GOAL_SIMILARITY_KEY, best.unsqueeze(-1))
        return td

    @torch.no_grad()
    def retrieve(self, td: TensorDictBase, *, write: bool = True) -> TensorDictBase:
        """Retrieve the goal of the most similar failure state, per row of ``td`` (Eq. 7).

        Writes (``write=True``, in place, and returns ``td``) or returns (a new TensorDict
        of ``td``'s batch size) the keys ``("recovery_goal", "observation")`` (``o_g``),
        ``("recovery_goal", "state")`` (``s_g``), ``("recovery_goal", "index")``,
        ``("recovery_goal", "similarity")`` and ``("recovery_goal", "value")``.
        """
        idx, best = self.lookup(td)
        goal = self.entries.get("goal")[idx.reshape(-1)].reshape(td.batch_size)
        out = td if write else TensorDict({}, td.batch_size, device=td.device)
        out.set(GOAL_OBSERVATION_KEY, goal.get("observation"))
        if "state" in goal.keys():
            out.set(GOAL_STATE_KEY, goal.get("state"))
        for k in goal.keys():
            if k not in ("observation", "state"):
                out.set((GOAL_KEY, k), goal.get(k))
        out.set(GOAL_INDEX_KEY, idx.unsqueeze(-1))
        out.set(GOAL_SIMILARITY_KEY, best.unsqueeze(-1))
        if "value_goal" in self.entries.keys():
            vg = self.entries.get("value_goal")[idx.reshape(-1)].reshape(*td.batch_size, 1)
            out.set(GOAL_VALUE_KEY, vg.float())
        return out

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

