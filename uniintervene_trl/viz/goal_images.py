"""Images of a recovery memory's goals, rendered by replaying their source episodes in the simulator.

A state-mode memory (the default) stores the goal's state vector ``o_g``, not its image. Every
entry records its source episode (``episode_id``, an index into the
:class:`~uniintervene_trl.data.RolloutDataset` of the rollouts the memory was built from) and
the failure step ``t``. :class:`GoalImages` replays that episode from its reset seed with its
logged executed actions (as :mod:`uniintervene_trl.data.failure_events` does) up to the logged
step whose observation is the goal, checks the replayed state against the log, and renders both
cameras there. :class:`~uniintervene_trl.viz.EpisodeViews` shows the result as
``recovery/goal/image`` when a chunk starts.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["GoalImages", "goal_images_of"]

logger = logging.getLogger(__name__)


class GoalImages:
    """Renders the goal of memory entry ``i`` (both cameras), cached, by replaying its source episode.

    Args:
        memory: the :class:`~uniintervene_trl.recovery.RecoveryMemory`.
        sources: the rollout folders the memory was built from, in the order given to
            ``recipes/build_memory.py`` (its ``audit.json`` lists them as ``rollouts``); the
            dataset is loaded at the first request.
        task: the task (default: the memory's).
        image_size: camera resolution.
        atol: tolerance of the replayed state vector against the logged one, up to the goal (a
            drifted replay gives no image). Contact-rich replays drift by 1e-4 .. 1e-2 over tens
            of steps (RAMInsertion); the default, 1 cm / 0.01 in every state dim, is close
            enough for a picture. :attr:`deviation` keeps each goal's largest deviation.
        env_kwargs: the task constructor arguments of the source episodes.

    Examples:
        >>> images = GoalImages(memory=None, sources=[], task="Reach")
        >>> images.dataset_loaded
        False
    """

    def __init__(self, memory: Any, sources: Sequence[str], task: str | None = None, *, image_size: int = 128,
                 atol: float = 1e-2, env_kwargs: dict | None = None):
        self.memory = memory
        self.sources = list(sources)
        self.task = task or memory.task
        self.image_size = image_size
        self.atol = atol
        self.env_kwargs = dict(env_kwargs or {})
        self._dataset = None
        self._env = None
        self._cache: dict[int, dict[str, np.ndarray] | None] = {}
        #: memory index -> the replay's largest state deviation from the log up to the goal
        self.deviation: dict[int, float] = {}

    @classmethod
    def from_memory_dir(cls, memory_dir: str, memory: Any, **kwargs: Any) -> GoalImages:
        """The goal images of a memory saved by ``recipes/build_memory.py`` (reads ``../audit.json``).

        Args:
            memory_dir: the memory folder (``<out>/memory``; its parent holds ``audit.json``).
            memory: the loaded memory.
            **kwargs: more :class:`GoalImages` arguments.
        """
        audit = os.path.join(os.path.dirname(os.path.normpath(memory_dir)), "audit.json")
        if not os.path.isfile(audit):
            raise FileNotFoundError(f"no {audit}: the memory's source rollouts are unknown "
                                    "(recipes/build_memory.py writes it next to the memory)")
        with open(audit) as f:
            sources = json.load(f).get("rollouts")
        if not sources:
            raise ValueError(f"{audit} lists no source rollouts")
        return cls(memory, sources, **kwargs)

    @property
    def dataset_loaded(self) -> bool:
        return self._dataset is not None

    def _load(self) -> None:
        import ur7e_envs

        from ..data import RolloutDataset

        missing = [s for s in self.sources if not os.path.isdir(s)]
        if missing:
            raise FileNotFoundError(f"the memory's source rollouts are missing: {', '.join(missing)}")
        self._dataset = RolloutDataset(self.sources)
        self._env = ur7e_envs.make(self.task, obs_mode="state", image_size=self.image_size, **self.env_kwargs)

    def __call__(self, index: int) -> dict[str, np.ndarray] | None:
        """Camera name (``scene``, ``wrist``) -> the goal's image, or ``None`` (no seed, drifted replay)."""
        index = int(index)
        if index not in self._cache:
            self._cache[index] = self._render(index)
        return self._cache[index]

    def _render(self, index: int) -> dict[str, np.ndarray] | None:
        if self._dataset is None:
            self._load()
        entry = self.memory.entries[index]
        episode_id, t = int(entry.get("episode_id").reshape(-1)[0]), int(entry.get("t").reshape(-1)[0])
        meta = self._dataset.metas[episode_id]
        if meta.get("seed") is None:
            logger.warning("memory entry %d: its source episode %d has no reset seed; no goal image", index,
                           episode_id)
            return None
        episode = self._dataset.episode(episode_id)
        logged = np.concatenate([episode.get("observation").numpy(), episode.get(("next", "observation"))[-1:].numpy()])
        goal = entry.get("goal").get("observation").numpy().reshape(-1)
        hits = [s for s in range(t, len(logged)) if np.allclose(logged[s], goal, atol=1e-6)]
        if not hits:
            logger.warning("memory entry %d: no step of episode %d matches its goal; no goal image", index, episode_id)
            return None
        goal_step = hits[0]
        actions = episode.get("action").numpy()
        base = self._env.unwrapped
        obs, _ = base.reset(seed=int(meta["seed"]))
        worst = 0.0
        for s in range(goal_step + 1):
            worst = max(worst, float(np.abs(obs["state"] - logged[s]).max()))
            if worst > self.atol:
                logger.warning("memory entry %d: the replay of episode %d drifts at step %d (%.1e); no goal image",
                               index, episode_id, s, worst)
                return None
            if s < goal_step:
                obs, *_ = base.step(actions[s])
        self.deviation[index] = worst
        return {k.removeprefix("pixels_"): v for k, v in base.render_cameras().items()}

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


def goal_images_of(memory_dir: str, memory: Any, **kwargs: Any) -> GoalImages | None:
    """:meth:`GoalImages.from_memory_dir`, or ``None`` (with a warning) where the memory's sources are unknown.

    Args:
        memory_dir: the memory folder.
        memory: the loaded memory (``None``: no goal images).
        **kwargs: more :class:`GoalImages` arguments.
    """
    if memory is None:
        return None
    try:
        return GoalImages.from_memory_dir(memory_dir, memory, **kwargs)
    except (FileNotFoundError, ValueError) as e:
        logger.warning("no goal images in the recording: %s", e)
        return None
