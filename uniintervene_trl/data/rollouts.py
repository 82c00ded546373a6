"""The dataset of prior rollouts: success and failure episodes for the value critic, split by episode, NTTG-labelled.

Two sources, one schema (:mod:`uniintervene_trl.data.episodes`):

* the episode logs of HIL-SERL runs (``<run_dir>/episodes``, written by
  :class:`~uniintervene_trl.trainers.hil.HILTrainer`): failures are the episodes that never
  reached success;
* :func:`~uniintervene_trl.collectors.rollouts.collect_rollouts`
  (``recipes/collect_rollouts.py``): the scripted expert with injected perturbations, which
  adds a per-step ``perturbation`` key (:data:`PERTURBATIONS`, 0 = none).

:class:`RolloutDataset` loads any number of such run folders, splits them 80/10/10 at the
episode level (:class:`SplitConfig`, :func:`assign_splits`) and adds the NTTG progress label
of Appendix "Progress Labeling" (``v_t = t / (T - 1)`` on successes, 0 on failures) and the
episode / time indices that later code needs to rebuild windows.

The collection side (:class:`~uniintervene_trl.collectors.policies.PerturbationConfig`,
:class:`~uniintervene_trl.collectors.rollouts.RolloutConfig`, ``sample_plan``,
``PerturbedExpertPolicy``, ``collect_rollouts``) lives in :mod:`uniintervene_trl.collectors`.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from .episodes import load_episodes
from .targets import nttg_labels

__all__ = [
    "PERTURBATIONS",
    "PERTURBATION_KEY",
    "SplitName",
    "SplitConfig",
    "assign_splits",
    "RolloutDataset",
]

logger = logging.getLogger(__name__)

SplitName = Literal["train", "val", "test"]

#: value of the per-step ``perturbation`` key for each kind
#: (:class:`~uniintervene_trl.collectors.policies.PerturbedExpertPolicy` writes it)
PERTURBATIONS: dict[str, int] = {"none": 0, "stall": 1, "jitter": 2, "jam": 3, "drop": 4, "wander": 5}
#: the per-step key that records the injected perturbation (``[T, 1]`` int64)
PERTURBATION_KEY: NestedKey = "perturbation"
SPLITS: tuple[str, ...] = ("train", "val", "test")


@dataclass(frozen=True)
class SplitConfig:
    """Episode-level train/val/test split.

    Args:
        fractions: train, val and test fractions (normalized).
        seed: split seed.
        method: ``"hash"`` (default): an episode's split is a hash of ``(seed, its identity)``
            alone, so it never changes when episodes are appended to a run or runs are added
            (no episode moves from test to train as the data grows); the fractions are met in
            expectation. ``"permutation"``: a seeded permutation of the episodes sorted by
            identity, with exact counts, but appending episodes reshuffles it.

    The identity of an episode is ``"<task>:<reset seed>"`` when its metadata has a seed
    (episodes with the same initial scene always share a split), else
    ``"<run folder name>:<episode id>"``.
    """

    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    seed: int = 0
    method: Literal["hash", "permutation"] = "hash"

    def __post_init__(self):
        if len(self.fractions) != 3 or any(f < 0 for f in self.fractions) or sum(self.fractions) <= 0:
            raise ValueError(f"SplitConfig.fractions must be 3 non-negative numbers, got {self.fractions}")
        if self.method not in ("hash", "permutation"):
            raise ValueError(f"SplitConfig.method must be 'hash' or 'permutation', got {self.method!r}")


def assign_splits(identities: Sequence[str], config: SplitConfig | None = None) -> list[str]:
    """The split (``"train"``, ``"val"`` or ``"test"``) of each episode identity.

    Examples:
        >>> ids = [f"Reach:{i}" for i in range(10)]
        >>> s = assign_splits(ids, SplitConfig(method="permutation"))
        >>> [s.count(n) for n in ("train", "val", "test")]
        [8, 1, 1]
        >>> assign_splits(ids[:5]) == assign_splits(ids)[:5]  # hash: stable under appending
        True
    """
    config = config or SplitConfig()
    f = np.asarray(config.fractions, dtype=np.float64)
    cum = np.cumsum(f / f.sum())
    if config.method == "hash":
        out = []
        for ident in identities:
            h = hashlib.blake2b(f"{config.seed}:{ident}".encode(), digest_size=8).digest()
            u = int.from_bytes(h, "little") / 2.0**64
            out.append(SPLITS[int(np.searchsorted(cum, u, side="right").clip(max=2))])
        return out
    unique = sorted(set(identities))
    g = torch.Generator().manual_seed(int(config.seed))
    perm = torch.randperm(len(unique), generator=g).tolist()
    n = len(unique)
    n_train = int(round(cum[0] * n))
    n_val = int(round(cum[1] * n)) - n_train
    which = {}
    for rank, j in enumerate(perm):
        which[unique[j]] = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"
    return [which[i] for i in identities]


def _key_set(td: TensorDictBase) -> set:
    return {k if isinstance(k, str) else tuple(k) for k in td.keys(True, True)}


class RolloutDataset:
    """Success / failure episodes from run folders, split by episode, with NTTG labels.

    Loads every episode of the given run folders (HIL-SERL runs or
    :func:`~uniintervene_trl.collectors.rollouts.collect_rollouts` output) with
    :func:`~uniintervene_trl.data.episodes.load_episodes` and adds, per transition:

    * ``nttg`` (``[1]`` float): ``v_t = t / (T - 1)`` on successful episodes, 0 on failed
      ones (Appendix "Progress Labeling", the target of the label and hinge terms of
      Eq. (vf_proxy));
    * ``success`` (``[1]`` bool): the EPISODE's outcome (``("next", "success")`` stays the
      per-step flag); an episode is a success if any of its steps is;
    * ``episode_id`` (index into :attr:`metas`), ``t`` (time index) and ``T`` (episode
      length), all ``[1]`` int64, to rebuild windows;
    * ``task_id`` (``[1]`` int64, index into :attr:`tasks`) for instruction conditioning
      (:attr:`instructions` gives the text).

    All episodes must agree on the shapes of their entries (state vectors differ between
    tasks, so a dataset holds one task in state mode; ``ValueError`` otherwise). Episodes
    whose keys differ (e.g. HIL-SERL logs have no ``perturbation``) are made consistent: keys in ``fill_missing`` are filled with their value, other keys missing from
    some episode are dropped (logged). Episodes stay memory-mapped in :meth:`episodes`;
    :meth:`split` concatenates a split into memory once (cached).

    Args:
        run_dirs: one or more run folders (each holding ``episodes/``).
        split: the episode-level split (default 80/10/10, hashed: stable under appending).
        fill_missing: per-step keys to fill with a constant where an episode lacks them.

    Examples:
        >>> import tempfile
        >>> from uniintervene_trl.collectors import RolloutConfig, collect_rollouts
        >>> d = tempfile.mkdtemp()
        >>> _ = collect_rollouts("Reach", 4, d, config=RolloutConfig(max_episode_steps=25))
        >>> ds = RolloutDataset(d, SplitConfig(method="permutation", fractions=(0.5, 0.25, 0.25)))
        >>> len(ds), sorted(ds.split("train").keys())[:4]
        (4, ['T', 'action', 'episode_id', 'intervener'])
    """

    def __init__(
        self,
        run_dirs: str | Sequence[str] = (),
        split: SplitConfig | None = None,
        *,
        fill_missing: Mapping[str, Any] | None = None,
    ):
        if isinstance(run_dirs, (str, os.PathLike)):
            run_dirs = [run_dirs]
        episodes, metas = [], []
        for run_dir in run_dirs:
            eps, ms = load_episodes(os.fspath(run_dir), with_meta=True)
            name = os.path.basename(os.path.normpath(os.fspath(run_dir)))
            for m in ms:
                m.setdefault("run", name)
            episodes += eps
            metas += ms
        self._build(episodes, metas, split, fill_missing)

    @classmethod
    def from_episodes(
        cls,
        episodes: Sequence[TensorDictBase],
        metas: Sequence[dict] | None = None,
        split: SplitConfig | None = None,
        *,
        fill_missing: Mapping[str, Any] | None = None,
    ) -> RolloutDataset:
        """Build from in-memory episodes (schema TensorDicts) and optional metadata dicts."""
        self = cls.__new__(cls)
        metas = [dict(m) for m in metas] if metas is not None else [{"episode": i} for i in range(len(episodes))]
        if len(metas) != len(episodes):
            raise ValueError(f"{len(episodes)} episodes but {len(metas)} metadata dicts")
        self._build(list(episodes), metas, split, fill_missing)
        return self

    def _build(self, episodes, metas, split, fill_missing) -> None:
        self.split_config = split or SplitConfig()
        self.fill_missing = dict({PERTURBATION_KEY: 0} if fill_missing is None else fill_missing)
        if not episodes:
            raise ValueError("no episodes to load")
        key_sets = [_key_set(e) for e in episodes]
        common = set.intersection(*key_sets)
        # a filled key takes its shape and dtype from the first episode that has it
        refs = {}
        for k, v in self.fill_missing.items():
            k = k if isinstance(k, str) else tuple(k)
            j = next((j for j, ks in enumerate(key_sets) if k in ks), None)
            if j is not None:
                refs[k] = (v, episodes[j].get(k))
        dropped = set.union(*key_sets) - common - set(refs)
        if dropped:
            logger.warning("keys missing from some episodes are dropped: %s", sorted(map(str, dropped)))
        keep = sorted(common | set(refs), key=str)
        for k in common:
            shapes: dict[tuple, set] = {}
            for e, m in zip(episodes, metas):
                shapes.setdefault(tuple(e.get(k).shape[1:]), set()).add(str(m.get("task", "?")))
            if len(shapes) > 1:
                raise ValueError(
                    f"episodes disagree on the shape of {k!r}: "
                    + ", ".join(f"{list(sh)} ({', '.join(sorted(t))})" for sh, t in shapes.items())
                    + "; state vectors differ between tasks: build one RolloutDataset per task")
        self.tasks: list[str] = sorted({str(m.get("task", "")) for m in metas})
        self.instructions: dict[str, str] = {}
        for m in metas:
            self.instructions.setdefault(str(m.get("task", "")), str(m.get("instruction", "")))
        self.metas: list[dict] = []
        self._episodes: list[TensorDictBase] = []
        for i, (ep, meta, present) in enumerate(zip(episodes, metas, key_sets)):
            T = int(ep.shape[0])
            td = ep.select(*[k for k in keep if k in present])
            td.unlock_()
            for k, (v, ref) in refs.items():
                if k not in present:
                    td.set(k, torch.full((T, *ref.shape[1:]), v, dtype=ref.dtype))
            success = bool(ep["next", "success"].any())
            td.set("nttg", nttg_labels(T, success).unsqueeze(-1))
            td.set("success", torch.full((T, 1), success, dtype=torch.bool))
            td.set("episode_id", torch.full((T, 1), i, dtype=torch.int64))
            td.set("t", torch.arange(T, dtype=torch.int64).unsqueeze(-1))
            td.set("T", torch.full((T, 1), T, dtype=torch.int64))
            td.set("task_id", torch.full((T, 1), self.tasks.index(str(meta.get("task", ""))), dtype=torch.int64))
            meta = {**meta, "success": success, "length": T}
            self.metas.append(meta)
            self._episodes.append(td)
        idents = [self.identity(m) for m in self.metas]
        names = assign_splits(idents, self.split_config)
        for m, n in zip(self.metas, names):
            m["split"] = n
        self._cache: dict[str, TensorDictBase] = {}
        self._index_cache: dict[tuple[str, bool], torch.Tensor] = {}

    @staticmethod
    def identity(meta: Mapping[str, Any]) -> str:
        """The identity an episode is split by (see :class:`SplitConfig`)."""
        if meta.get("seed") is not None:
            return f"{meta.get('task', '')}:{int(meta['seed'])}"
        return f"{meta.get('run', '')}:{meta.get('episode', '')}"

    def __len__(self) -> int:
        return len(self._episodes)

    def _check(self, split: str) -> None:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")

    def episode_ids(self, split: SplitName) -> list[int]:
        """Indices (into :attr:`metas`) of the episodes of a split."""
        self._check(split)
        return [i for i, m in enumerate(self.metas) if m["split"] == split]

    def episode(self, episode_id: int) -> TensorDictBase:
        """One episode by its index into :attr:`metas` (``[T]``, memory-mapped leaves, annotated keys)."""
        if not 0 <= int(episode_id) < len(self._episodes):
            raise IndexError(f"episode {episode_id} is not in this dataset of {len(self._episodes)} episodes")
        return self._episodes[int(episode_id)]

    def episodes(self, split: SplitName) -> list[TensorDictBase]:
        """The episodes of a split (``[T]`` each, memory-mapped leaves, annotated keys)."""
        return [self._episodes[i] for i in self.episode_ids(split)]

    def split(self, split: SplitName) -> TensorDictBase:
        """All transitions of a split as one flat in-memory TensorDict (cached)."""
        if split not in self._cache:
            eps = self.episodes(split)
            if not eps:
                raise ValueError(f"split {split!r} has no episodes ({len(self)} episodes in the dataset)")
            self._cache[split] = torch.cat([e.to_tensordict() for e in eps], 0)
        return self._cache[split]

    def _indices(self, split: SplitName, success: bool) -> torch.Tensor:
        key = (split, success)
        if key not in self._index_cache:
            flags = self.split(split).get("success").reshape(-1)
            self._index_cache[key] = torch.nonzero(flags == success).reshape(-1)
        return self._index_cache[key]

    def sample(self, batch_size: int, split: SplitName = "train", *, success: bool | None = None,
               generator: torch.Generator | None = None) -> TensorDictBase:
        """Uniformly sampled transitions of a split (optionally of successful / failed episodes only).

        ``success=False`` draws from failed trajectories, e.g. the candidate states
        :math:`\\mathcal{N}(o_t)` of the CQL term of Eq. (vf_proxy).
        """
        data = self.split(split)
        if success is None:
            idx = torch.randint(data.shape[0], (batch_size,), generator=generator)
        else:
            pool = self._indices(split, success)
            if pool.numel() == 0:
                raise ValueError(f"split {split!r} has no {'successful' if success else 'failed'} episodes")
            idx = pool[torch.randint(pool.numel(), (batch_size,), generator=generator)]
        return data[idx]

    def sample_balanced(self, batch_size: int, split: SplitName = "train", generator: torch.Generator | None = None,
                        success_fraction: float = 0.5) -> TensorDictBase:
        """Transitions drawn ``success_fraction`` from successful and the rest from failed episodes.

        The balanced success / failure sampling of Appendix "Training Objective" (``0.5``), so
        the rarer side is not drowned out. Counts are exact (``round(batch_size *
        success_fraction)`` successes); if a split has only one side, all come from it (logged).

        Examples:
            >>> ds = RolloutDataset.from_episodes(*_toy_episodes([5, 3, 4, 6], [True, False, True, False]),
            ...                                   SplitConfig(fractions=(1, 0, 0)))
            >>> b = ds.sample_balanced(10, generator=torch.Generator().manual_seed(0))
            >>> int(b["success"].sum())
            5
        """
        if not 0.0 <= success_fraction <= 1.0:
            raise ValueError(f"success_fraction must be in [0, 1], got {success_fraction}")
        pos, neg = self._indices(split, True), self._indices(split, False)
        n_pos = int(round(batch_size * success_fraction))
        if pos.numel() == 0 or neg.numel() == 0:
            if pos.numel() == 0 and neg.numel() == 0:
                raise ValueError(f"split {split!r} is empty")
            logger.warning("split %r has only %s episodes: no balancing", split,
                           "successful" if neg.numel() == 0 else "failed")
            n_pos = batch_size if neg.numel() == 0 else 0
        ip = pos[torch.randint(pos.numel(), (n_pos,), generator=generator)] if n_pos else pos[:0]
        n_neg = batch_size - n_pos
        ineg = neg[torch.randint(neg.numel(), (n_neg,), generator=generator)] if n_neg else neg[:0]
        return self.split(split)[torch.cat([ip, ineg])]

    def summary(self) -> dict[str, dict[str, int]]:
        """Per split: episodes, successes, failures, transitions."""
        out = {}
        for s in SPLITS:
            ms = [self.metas[i] for i in self.episode_ids(s)]
            out[s] = {"episodes": len(ms), "successes": sum(m["success"] for m in ms),
                      "failures": sum(not m["success"] for m in ms), "transitions": sum(m["length"] for m in ms)}
        return out


def _toy_episodes(lengths: Sequence[int], successes: Sequence[bool], obs_dim: int = 3,
                  task: str = "Toy") -> tuple[list[TensorDictBase], list[dict]]:
    """Synthetic schema episodes (observation = time index), for doctests and tests."""
    eps, metas = [], []
    for i, (T, ok) in enumerate(zip(lengths, successes)):
        t = torch.arange(T, dtype=torch.float32).unsqueeze(-1)
        last = torch.zeros(T, 1, dtype=torch.bool)
        last[-1] = True
        succ = last & ok
        eps.append(TensorDict({
            "observation": t.expand(T, obs_dim).clone(), "action": torch.zeros(T, 7),
            "policy_action": torch.zeros(T, 7), "intervener": torch.zeros(T, 1, dtype=torch.int64),
            "next": {"observation": (t + 1).expand(T, obs_dim).clone(), "reward": succ.float(), "done": last,
                     "terminated": succ, "truncated": last & (not ok), "success": succ,
                     "progress": (t + 1) / T},
        }, [T]))
        metas.append({"episode": i, "seed": i, "task": task, "instruction": "toy", "success": bool(ok)})
    return eps, metas
