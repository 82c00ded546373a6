"""Retrieval audit of a recovery memory (paper table "Retrieval audit": queries, top-1, lift)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from ..data.labels import MiningConfig, mine_trigger_labels
from .build import ScoredEpisode
from .memory import RecoveryMemory

__all__ = ["trigger_steps", "retrieval_audit"]


def trigger_steps(episode: ScoredEpisode, mining: MiningConfig | None = None) -> np.ndarray:
    """Steps ``t < T`` of an episode where the mined trigger labels fire (the intervention points).

    The labels are mined on the episode's proxy-value curve with the intervention module's
    rules (default ``MiningConfig(scope="running")``, the causal labels it is trained on).
    """
    labels, _ = mine_trigger_labels(episode.values[:-1], mining or MiningConfig(scope="running"))
    return np.nonzero(np.asarray(labels))[0]


@torch.no_grad()
def retrieval_audit(memory: RecoveryMemory, episodes: Sequence[ScoredEpisode],
                    mining: MiningConfig | None = None) -> dict[str, dict[str, float]]:
    """Top-1 cosine and lift of retrieval from every query step (Eq. 7 audit).

    For each query step ``t`` of each episode: ``top1`` = cosine of the retrieved entry,
    ``lift`` = its normalized goal value minus the query's own normalized value ``v_t``.

    Args:
        memory: the memory.
        episodes: the query episodes (scored with the same proxy value as the memory).
        mining: the trigger-label rules that pick the "trigger" query set.

    Returns:
        ``{"all": {...}, "trigger": {...}}``, each ``{"queries", "top1", "lift"}`` (NaN when
        the query set is empty).
    """
    vg = memory.entries.get("value_goal").double().numpy()
    sims, lifts, trig = [], [], []
    for ep in episodes:
        z = memory.embedder.normalize(ep.latents[:-1])
        best, idx = memory.similarities(z).max(-1)
        sims.append(best.double().numpy())
        lifts.append(vg[idx.numpy()] - ep.normalized[:-1])
        mask = np.zeros(ep.length, dtype=bool)
        mask[trigger_steps(ep, mining)] = True
        trig.append(mask)
    out = {}
    for name, sel in (("all", None), ("trigger", trig)):
        s = np.concatenate([a if sel is None else a[m] for a, m in zip(sims, sel or sims)]) if sims else np.zeros(0)
        li = np.concatenate([a if sel is None else a[m] for a, m in zip(lifts, sel or lifts)]) if lifts else np.zeros(0)
        out[name] = {"queries": int(s.size), "top1": float(s.mean()) if s.size else float("nan"),
                     "lift": float(li.mean()) if li.size else float("nan")}
    return out
