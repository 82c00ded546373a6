"""Per-step failure labels of logged episodes, from the tasks' discrete failure events (FA-RL baseline).

The logged episodes (:class:`~uniintervene_trl.data.RolloutDataset`: generated rollouts and
HIL-SERL training logs) do not store the tasks' failure flags, so each episode is replayed in
the simulator from its reset seed with its logged executed actions (as
:func:`~uniintervene_trl.recovery.evaluation.failure_states` does: the bare task env, no time
limit, no operator; an episode whose replay drifts from the log by more than ``replay_atol``
on the state vector is skipped) and ``info["failure"]`` is read after every step (any of the
task's :attr:`~ur7e_envs.base.UR7eTaskEnv.FAILURE_FLAGS`).

Alignment: ``failure[t]`` is the flag after action ``a_t`` (of ``o_{t+1}``); a failure
**event starts** at step ``t`` when ``failure[t]`` holds and the flag of ``o_t`` (the reset
info for ``t = 0``) does not. :func:`failure_lookahead_labels` marks step ``t`` (observation
``o_t``) positive when an event starts at one of the steps ``t .. t + horizon - 1``, i.e. within
the next ``horizon`` actions (FA-RL's recovery horizon 40, used as the failure look-ahead);
steps inside an ongoing failure are negative unless a new event starts within the window.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase

from .rollouts import RolloutDataset

logger = logging.getLogger(__name__)

__all__ = [
    "FAILURE_KEY",
    "FAILURE_LABEL_KEY",
    "FAILURE_LOOKAHEAD",
    "FailureEvents",
    "failure_lookahead_labels",
    "failure_onsets",
    "label_failure_events",
    "replay_failure_flags",
]

#: the failure look-ahead of the labels (FA-RL's recovery horizon, steps)
FAILURE_LOOKAHEAD = 40
#: per-step entry: the failure flag after the step (``info["failure"]`` of ``o_{t+1}``), ``[T, 1]`` bool
FAILURE_KEY = "failure"
#: per-step entry: a failure event starts within the look-ahead, ``[T, 1]`` bool
FAILURE_LABEL_KEY = "failure_label"


def failure_onsets(failure: np.ndarray, initial: bool = False) -> np.ndarray:
    """The steps where a failure event starts (the flag rises).

    Args:
        failure: ``[T]`` per-step flags (``failure[t]``: after action ``a_t``).
        initial: the flag at reset (an event ongoing at reset does not start at step 0).

    Examples:
        >>> failure_onsets(np.array([0, 1, 1, 0, 1], bool)).tolist()
        [1, 4]
        >>> failure_onsets(np.array([1, 1, 0], bool), initial=True).tolist()
        []
    """
    f = np.asarray(failure, dtype=bool).reshape(-1)
    prev = np.concatenate([[bool(initial)], f[:-1]])
    return np.flatnonzero(f & ~prev)


def failure_lookahead_labels(failure: np.ndarray, horizon: int = FAILURE_LOOKAHEAD,
                             initial: bool = False) -> np.ndarray:
    """Step ``t`` is positive when a failure event starts at one of the steps ``t .. t + horizon - 1``.

    Args:
        failure: ``[T]`` per-step flags (``failure[t]``: after action ``a_t``).
        horizon: the look-ahead in steps (>= 1).
        initial: the flag at reset.

    Returns:
        ``[T]`` bool labels.

    Examples:
        >>> f = np.zeros(10, bool); f[6:8] = True
        >>> failure_lookahead_labels(f, horizon=3).astype(int).tolist()
        [0, 0, 0, 0, 1, 1, 1, 0, 0, 0]
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    f = np.asarray(failure, dtype=bool).reshape(-1)
    labels = np.zeros(f.shape[0], dtype=bool)
    for s in failure_onsets(f, initial):
        labels[max(0, s - horizon + 1):s + 1] = True
    return labels


def replay_failure_flags(env, episode: TensorDictBase, seed: int, *, replay_atol: float = 1e-4
                         ) -> tuple[np.ndarray, bool] | None:
    """Replay one logged episode from its reset seed and read ``info["failure"]`` after every step.

    Args:
        env: the task env (``ur7e_envs.make(task)``; its ``unwrapped`` is used, as
            :func:`~uniintervene_trl.recovery.evaluation.failure_states` does).
        episode: the ``[T]`` episode (``observation`` and the executed ``action``).
        seed: its reset seed.
        replay_atol: the tolerance on the state vector before each step.

    Returns:
        ``(failure [T] bool, flag at reset)``, or ``None`` when the replay drifts from the log
        (logged as a warning).
    """
    base = env.unwrapped
    obs, info = base.reset(seed=int(seed))
    initial = bool(info.get("failure", False))
    logged = episode.get("observation").numpy()
    actions = episode.get("action").numpy()
    T = int(actions.shape[0])
    out = np.zeros(T, dtype=bool)
    for t in range(T):
        if not np.allclose(obs["state"], logged[t], atol=replay_atol):
            logger.warning("replay drifts from the log at step %d (max diff %.2e)", t,
                           float(np.abs(obs["state"] - logged[t]).max()))
            return None
        obs, _, _, _, info = base.step(actions[t])
        out[t] = bool(info.get("failure", False))
    return out, initial


@dataclass
class FailureEvents:
    """The failure flags and look-ahead labels of a dataset's replayed episodes.

    Attributes:
        failure: per episode id (index into the dataset's metas), the ``[T]`` flags.
        labels: per episode id, the ``[T]`` look-ahead labels.
        drifted: episode ids skipped because the replay drifted from the log.
        no_seed: episode ids skipped because their metadata has no reset seed.
        horizon: the look-ahead the labels use.
    """

    failure: dict[int, np.ndarray] = field(default_factory=dict)
    labels: dict[int, np.ndarray] = field(default_factory=dict)
    drifted: list[int] = field(default_factory=list)
    no_seed: list[int] = field(default_factory=list)
    horizon: int = FAILURE_LOOKAHEAD

    def summary(self) -> dict[str, float]:
        """Counts and rates: episodes labelled / skipped, steps, positive rate, events per episode."""
        steps = sum(int(v.size) for v in self.labels.values())
        pos = sum(int(v.sum()) for v in self.labels.values())
        events = sum(int(failure_onsets(v).size) for v in self.failure.values())
        n = len(self.labels)
        return {"episodes": n, "drifted": len(self.drifted), "no_seed": len(self.no_seed), "steps": steps,
                "positive_rate": pos / steps if steps else 0.0,
                "episodes_with_failure": sum(bool(v.any()) for v in self.failure.values()),
                "events_per_episode": events / n if n else 0.0}

    def save(self, path: str, identities: Sequence[str]) -> None:
        """Write the flags and labels to ``path`` (``.npz``), keyed by the episodes' identities (``identities[i]`` of episode ``i``)."""
        ids = sorted(self.failure)
        np.savez_compressed(path, identities=np.array([identities[i] for i in ids]), horizon=self.horizon,
                            lengths=np.array([self.failure[i].size for i in ids], dtype=np.int64),
                            failure=np.concatenate([self.failure[i] for i in ids]) if ids else np.zeros(0, bool),
                            labels=np.concatenate([self.labels[i] for i in ids]) if ids else np.zeros(0, bool),
                            drifted=np.array([identities[i] for i in self.drifted]),
                            no_seed=np.array([identities[i] for i in self.no_seed]))

    @classmethod
    def load(cls, path: str, identities: Sequence[str]) -> FailureEvents:
        """Read a :meth:`save` file back onto the episodes of ``identities`` (episodes it does not cover are left out)."""
        z = np.load(path)
        index = {ident: i for i, ident in enumerate(identities)}
        out = cls(horizon=int(z["horizon"]))
        bounds = np.concatenate([[0], np.cumsum(z["lengths"])])
        for k, ident in enumerate(z["identities"].tolist()):
            if ident in index:
                i = index[ident]
                out.failure[i] = z["failure"][bounds[k]:bounds[k + 1]].astype(bool)
                out.labels[i] = z["labels"][bounds[k]:bounds[k + 1]].astype(bool)
        out.drifted = [index[x] for x in z["drifted"].tolist() if x in index]
        out.no_seed = [index[x] for x in z["no_seed"].tolist() if x in index]
        return out

    def annotate(self, dataset: RolloutDataset, episode_id: int) -> TensorDictBase | None:
        """The episode with ``failure`` and ``failure_label`` (``[T, 1]`` bool) set; ``None`` if skipped."""
        if episode_id not in self.labels:
            return None
        td = dataset._episodes[episode_id].to_tensordict()
        td.set(FAILURE_KEY, torch.as_tensor(self.failure[episode_id]).reshape(-1, 1))
        td.set(FAILURE_LABEL_KEY, torch.as_tensor(self.labels[episode_id]).reshape(-1, 1))
        return td


def label_failure_events(dataset: RolloutDataset, task: str | None = None, *, env=None,
                         horizon: int = FAILURE_LOOKAHEAD, replay_atol: float = 1e-4,
                         episode_ids: Sequence[int] | None = None) -> FailureEvents:
    """Replay a dataset's episodes in the simulator and label every step with the failure look-ahead.

    Args:
        dataset: the logged episodes (one task).
        task: the task (default: the dataset's only task).
        env: the task env (default ``ur7e_envs.make(task)``, closed afterwards).
        horizon: the failure look-ahead (FA-RL: 40).
        replay_atol: the replay tolerance on the state vector.
        episode_ids: the episodes to label (default all).

    Examples:
        >>> import tempfile
        >>> from uniintervene_trl.collectors import RolloutConfig, collect_rollouts
        >>> d = tempfile.mkdtemp()
        >>> _ = collect_rollouts("Reach", 2, d, config=RolloutConfig(max_episode_steps=15))
        >>> ev = label_failure_events(RolloutDataset(d))
        >>> ev.summary()["episodes"], ev.summary()["positive_rate"]  # Reach has no failure events
        (2, 0.0)
    """
    if task is None:
        if len(dataset.tasks) != 1:
            raise ValueError(f"the dataset holds tasks {dataset.tasks}: pass task=")
        task = dataset.tasks[0]
    own = env is None
    if own:
        import ur7e_envs

        env = ur7e_envs.make(task)
    out = FailureEvents(horizon=horizon)
    try:
        for i in (range(len(dataset)) if episode_ids is None else episode_ids):
            meta = dataset.metas[i]
            if meta.get("seed") is None:
                logger.warning("episode %d has no reset seed; skipped", i)
                out.no_seed.append(i)
                continue
            res = replay_failure_flags(env, dataset._episodes[i], int(meta["seed"]), replay_atol=replay_atol)
            if res is None:
                logger.warning("episode %d: replay drifts from the log; skipped", i)
                out.drifted.append(i)
                continue
            failure, initial = res
            out.failure[i] = failure
            out.labels[i] = failure_lookahead_labels(failure, horizon, initial)
    finally:
        if own:
            env.close()
    return out
