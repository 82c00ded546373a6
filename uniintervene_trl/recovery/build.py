"""From V-scored prior rollouts to the recovery memory and the recovery policy's BC segments.

The pipeline of Appendix "Recovery Memory Construction" (training order: frozen V -> memory ->
pi_rec, all on the same V-scored rollouts):

1. :func:`score_episodes`: the frozen proxy value scores every observation ``o_0..o_T`` of
   each episode (``V = min(V1, V2)``) and gives the encoder latent ``phi`` reads;
2. :func:`~uniintervene_trl.recovery.memory.mine_recovery_segments` and
   :func:`~uniintervene_trl.recovery.memory.select_memory_items` (the rules and the balancing);
3. :func:`build_recovery_memory`: the items become memory entries;
4. :func:`recovery_segments`: EVERY candidate becomes a BC example
   ``(o_t, l, o_{t+L}, s_{t+L}) -> a_{t:t+H}`` (the first ``H = 8`` actions when ``L > H``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import NestedKey, TensorDict, TensorDictBase

from .._keys import GOAL_OBSERVATION_KEY, GOAL_STATE_KEY, INSTRUCTION_EMBEDDING_KEY
from ..data.labels import minmax_normalize
from ..data.rollouts import RolloutDataset
from ..modules.value import InstructionEmbedding, ProxyValue, value_in_keys
from .memory import LatentEmbedder, RecoveryMemory
from .mining import MemoryConfig, RecoveryCandidates, mine_recovery_segments, select_memory_items

logger = logging.getLogger(__name__)

__all__ = ["ScoredEpisode", "score_episodes", "build_recovery_memory", "recovery_segments", "proprio_of"]


def proprio_of(observation: torch.Tensor) -> torch.Tensor:
    """``s``, the proprio part of a state-mode observation (its first ``PROPRIO_DIM`` entries)."""
    from ur7e_envs.base import PROPRIO_DIM

    return observation[..., :PROPRIO_DIM]


@dataclass
class ScoredEpisode:
    """One episode with its ``T + 1`` observations scored by the frozen proxy value.

    Attributes:
        episode_id: index into the dataset's ``metas``.
        obs: ``[T + 1]`` TensorDict of the value's input keys (``o_0..o_T``) plus ``state``.
        actions: ``[T, 7]`` executed actions.
        values: ``[T + 1]`` raw ``V(o_t)``.
        normalized: ``[T + 1]`` per-episode min-max normalized values.
        latents: ``[T + 1, d]`` raw encoder latents.
        progress: ``[T + 1]`` privileged true progress (``progress`` of ``o_0`` is repeated
            from ``o_1``, the log records progress after each step).
        success: the episode outcome.
    """

    episode_id: int
    obs: TensorDictBase
    actions: torch.Tensor
    values: np.ndarray
    normalized: np.ndarray
    latents: torch.Tensor
    progress: np.ndarray
    success: bool

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


@torch.no_grad()
def score_episodes(net: ProxyValue, dataset: RolloutDataset, split: str | Sequence[str] = "train", *,
                   min_range: float | None = None) -> list[ScoredEpisode]:
    """Score every observation of a split's episodes with the frozen proxy value.

    Args:
        net: the proxy value (its ``hparams`` give the obs mode and instruction size).
        dataset: the prior rollouts.
        split: one split name or several.
        min_range: guard of the per-episode normalization (default: the labels' default).

    Returns:
        One :class:`ScoredEpisode` per episode of the split(s).
    """
    from ..data.labels import DEFAULT_MIN_RANGE

    hp = net.hparams
    instr = hp["instruction_dim"] > 0
    in_keys = value_in_keys(hp["obs_mode"], instruction=instr)
    obs_keys = [k for k in in_keys if k != INSTRUCTION_EMBEDDING_KEY]
    embedding = InstructionEmbedding(hp["instruction_dim"]) if instr else None
    net.eval()
    splits = [split] if isinstance(split, str) else list(split)
    out = []
    for s in splits:
        for i in dataset.episode_ids(s):  # type: ignore[arg-type]
            ep = dataset._episodes[i]
            obs = TensorDict({k: torch.cat([ep.get(k), ep.get(("next", k))[-1:]], 0) for k in obs_keys},
                             [ep.shape[0] + 1])
            if embedding is not None:
                text = dataset.metas[i].get("instruction", "")
                obs.set(INSTRUCTION_EMBEDDING_KEY, embedding([text]).expand(obs.shape[0], -1).clone())
            z = net.encoder(*[obs.get(k) for k in in_keys])
            v = torch.minimum(*net.heads_from_latent(z)).squeeze(-1).numpy().astype(np.float64)
            obs.set("state", proprio_of(obs.get("observation")))
            prog = ep.get(("next", "progress")).reshape(-1).float().numpy()
            progress = np.concatenate([prog[:1], prog])
            out.append(ScoredEpisode(i, obs, ep.get("action").clone(), v,
                                     minmax_normalize(v, min_range or DEFAULT_MIN_RANGE), z.clone(), progress,
                                     bool(dataset.metas[i]["success"])))
    return out


def build_recovery_memory(episodes: Sequence[ScoredEpisode], net: ProxyValue, config: MemoryConfig, *, task: str,
                          instruction: str = "", center: bool = False,
                          candidates: RecoveryCandidates | None = None) -> tuple[RecoveryMemory, RecoveryCandidates]:
    """Mine, balance and store the recovery memory of one task.

    Args:
        episodes: the scored prior rollouts (:func:`score_episodes`).
        net: the frozen proxy value (its encoder is ``phi``).
        config: mining and balancing rules.
        task: the task name.
        instruction: the task instruction (the router's key).
        center: mean-center the retrieval keys (see :class:`LatentEmbedder`).
        candidates: precomputed candidates (default: mined here).

    Returns:
        ``(memory, candidates)``; the candidates index ``episodes`` by position.
    """
    cand = candidates if candidates is not None else mine_recovery_segments([e.values for e in episodes], config)
    idx, bins = select_memory_items(cand, config)
    items = cand.take(idx)
    hp = net.hparams
    in_keys = value_in_keys(hp["obs_mode"], instruction=hp["instruction_dim"] > 0)
    embedder = LatentEmbedder(net.encoder, in_keys, center=center)
    fail = _gather(episodes, items.episode, items.t)
    goal = _gather(episodes, items.episode, items.t + items.span)
    metadata = TensorDict({
        "episode_id": torch.as_tensor([episodes[e].episode_id for e in items.episode], dtype=torch.int64),
        "t": torch.as_tensor(items.t, dtype=torch.int64),
        "value_start": torch.as_tensor(items.value_start, dtype=torch.float32),
        "value_goal": torch.as_tensor(items.value_goal, dtype=torch.float32),
        "raw_goal": torch.as_tensor(items.raw_goal, dtype=torch.float32),
        "bin": torch.as_tensor(bins, dtype=torch.int64),
    }, [len(items)])
    extra = {"candidates": len(cand), "episodes": len(episodes), "items_target": config.items}
    memory = RecoveryMemory.from_segments(fail, goal.exclude(INSTRUCTION_EMBEDDING_KEY), embedder, task=task,
                                          instruction=instruction, obs_mode=hp["obs_mode"], metadata=metadata,
                                          config=config, extra=extra)
    return memory, cand


def _gather(episodes: Sequence[ScoredEpisode], ep_idx: np.ndarray, t: np.ndarray) -> TensorDictBase:
    rows = [episodes[int(e)].obs[int(s)] for e, s in zip(ep_idx, t)]
    if not rows:
        ref = episodes[0].obs if episodes else TensorDict({}, [0])
        return ref[:0].clone()
    return torch.stack(rows, 0).to_tensordict()


def recovery_segments(episodes: Sequence[ScoredEpisode], candidates: RecoveryCandidates, *, horizon: int = 8,
                      obs_key: NestedKey = "observation") -> TensorDict:
    """The recovery policy's BC data: one example per candidate (Eq. 8's pairs).

    Each example holds ``observation`` (``o_t``), the goal ``("recovery_goal", "observation")``
    / ``("recovery_goal", "state")`` (``o_{t+L}``, ``s_{t+L}``), the instruction embedding if
    the episodes carry one, ``action_chunk`` ``a_{t:t+H}`` (``[H, 7]``: the first ``H``
    actions of the segment; candidates with fewer than ``H`` logged actions are dropped),
    ``episode_id`` and ``t``.

    Args:
        episodes: the scored episodes the candidates index.
        candidates: the mined candidates (all of them, not only the memory items).
        horizon: ``H``, the chunk length.
        obs_key: the observation key of ``o_t``.
    """
    ok = np.array([c_t + horizon <= episodes[int(e)].length for e, c_t in zip(candidates.episode, candidates.t)],
                  dtype=bool)
    if not ok.all():
        logger.info("recovery segments: %d of %d candidates lack %d logged actions and are dropped",
                    int((~ok).sum()), len(candidates), horizon)
    c = candidates.take(np.nonzero(ok)[0])
    fail = _gather(episodes, c.episode, c.t)
    goal = _gather(episodes, c.episode, c.t + c.span)
    chunks = torch.stack([episodes[int(e)].actions[int(s):int(s) + horizon] for e, s in zip(c.episode, c.t)], 0) \
        if len(c) else torch.zeros(0, horizon, 7)
    td = TensorDict({
        "observation": fail.get(obs_key),
        GOAL_OBSERVATION_KEY: goal.get(obs_key),
        GOAL_STATE_KEY: goal.get("state"),
        "action_chunk": chunks.float(),
        "episode_id": torch.as_tensor([episodes[int(e)].episode_id for e in c.episode], dtype=torch.int64),
        "t": torch.as_tensor(c.t, dtype=torch.int64),
    }, [len(c)])
    if INSTRUCTION_EMBEDDING_KEY in fail.keys():
        td.set(INSTRUCTION_EMBEDDING_KEY, fail.get(INSTRUCTION_EMBEDDING_KEY))
    return td
