"""Mining and balancing of recovery segments (Appendix "Recovery Memory Construction").

Prior rollouts are scored with the frozen proxy value V and min-max normalized per episode
(``v``, as the trigger labels). A window ``[t, t + L]`` is a **candidate** recovery segment when

* ``v_{t+L} - v_t >= delta`` (the value rises by ``delta`` within ``L`` steps),
* ``v_t >= start_min`` (the start is "already reasonably high"), and
* ``V(o_{t+L}) >= goal_min`` (the goal's raw value exceeds a threshold).

Candidates are the recovery policy's BC data; a balanced subset, ``bins x quota`` **items**
over equal-width bins of the start value (at most ``per_episode_cap`` items per episode, a
bin short of its quota passes the deficit to the next one, the last bin absorbs the rest),
forms the memory (:mod:`uniintervene_trl.recovery.memory`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from ..data.labels import DEFAULT_MIN_RANGE, minmax_normalize

logger = logging.getLogger(__name__)

__all__ = [
    "MemoryConfig",
    "memory_config_for",
    "PAPER_MEMORY",
    "RecoveryCandidates",
    "mine_recovery_segments",
    "select_memory_items",
]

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
