"""Quality of a trained proxy value (Appendix "Value Function Quality"): per-episode values and their report.

:func:`episode_values` runs the value (as its TensorDict module) over the episodes of a split;
:func:`value_quality` turns them into the separation / rank-correlation report of
``recipes/train_value.py`` (``quality.json``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from tensordict import NestedKey, TensorDict

from ..data.value_batches import add_instruction_embedding
from ..modules.value import InstructionEmbedding, ProxyValue, make_proxy_value_module
from .scores import spearman

if TYPE_CHECKING:
    from ..data.rollouts import RolloutDataset

__all__ = ["episode_values", "value_quality"]


def _as_tuple(key: NestedKey) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


@torch.no_grad()
def episode_values(net: ProxyValue, dataset: RolloutDataset, split: str = "val", *,
                   in_keys: Sequence[NestedKey] | None = None) -> list[dict]:
    """Per episode of a split: ``success``, ``values`` ``V(o_t)``, ``heads`` ``[T, 2]``,
    ``next_values`` ``V(o_{t+1})`` and the true ``progress`` of ``o_{t+1}`` (numpy arrays).

    The value runs as its TensorDict module (:func:`~uniintervene_trl.modules.value.make_proxy_value_module`).

    Args:
        net: the proxy value.
        dataset: the rollouts.
        split: which split's episodes.
        in_keys: the value's observation keys (default: those of ``net.hparams``).

    Examples:
        >>> from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
        >>> ds = RolloutDataset.from_episodes(*_toy_episodes([5, 6], [True, False]), SplitConfig(fractions=(0, 1, 0)))
        >>> eps = episode_values(ProxyValue(3, hidden=(8,), latent_dim=4), ds)
        >>> len(eps), eps[0]["values"].shape, eps[0]["heads"].shape
        (2, (5,), (5, 2))
    """
    hp = net.hparams
    instr = hp["instruction_dim"] > 0
    embedding = InstructionEmbedding(hp["instruction_dim"]) if instr else None
    module = make_proxy_value_module(net, in_keys or None)
    keys = list(module.in_keys)
    net.eval()
    out = []
    for i in dataset.episode_ids(split):  # type: ignore[arg-type]
        ep = dataset._episodes[i].to_tensordict()
        if embedding is not None:
            add_instruction_embedding(ep, dataset, embedding)
        cur = module(ep.select(*keys))
        nxt = TensorDict({}, ep.batch_size)
        for k in keys:  # o_{t+1}; what "next" lacks (the instruction) is the step's own
            nk = ("next", *_as_tuple(k))
            nxt.set(k, ep.get(nk) if nk in ep.keys(include_nested=True) else ep.get(k))
        out.append({"episode_id": i, "success": bool(dataset.metas[i]["success"]),
                    "values": cur.get("value").squeeze(-1).numpy(),
                    "heads": cur.get("value_heads").numpy(),
                    "next_values": module(nxt).get("value").squeeze(-1).numpy(),
                    "progress": ep.get(("next", "progress")).reshape(-1).float().numpy()})
    return out


def value_quality(episodes: Sequence[dict]) -> dict[str, float]:
    """Quality report of Appendix "Value Function Quality" from :func:`episode_values`.

    ``mean_value_success`` / ``mean_value_failure`` (mean ``V(o_t)`` over the steps of
    successful / failed episodes, each episode weighted by its length), ``separation`` (their
    difference), ``head_disagreement`` (mean ``|V1 - V2|``), ``spearman_progress`` (rank
    correlation of ``V(o_{t+1})`` with the true progress of ``o_{t+1}``, pooled over all steps),
    ``spearman_progress_success`` (the same on successful episodes only),
    ``spearman_per_episode`` (mean within-episode correlation), ``final_value_success`` /
    ``final_value_failure`` (mean last-step value) and ``final_separation`` (their difference),
    and the oracle reference ``progress_separation``: the same success - failure difference of
    the TRUE progress (mean over steps). A value perfectly aligned with progress has about that
    separation, so when failed episodes stall mid-task (as the perturbed rollouts do) a high
    ``separation`` and a high ``spearman_progress`` pull against each other.

    Examples:
        >>> eps = [{"success": True, "values": np.array([0.0, 0.5, 1.0]), "heads": np.zeros((3, 2)),
        ...         "next_values": np.array([0.5, 1.0, 1.0]), "progress": np.array([0.3, 0.6, 1.0])},
        ...        {"success": False, "values": np.zeros(3), "heads": np.zeros((3, 2)),
        ...         "next_values": np.zeros(3), "progress": np.array([0.1, 0.2, 0.2])}]
        >>> q = value_quality(eps)
        >>> q["separation"], round(q["progress_separation"], 3)
        (0.5, 0.467)
    """
    def cat(key: str, which: bool | None) -> np.ndarray:
        arrs = [e[key] for e in episodes if which is None or e["success"] == which]
        return np.concatenate(arrs) if arrs else np.zeros(0)

    def mean(a: np.ndarray) -> float:
        return float(a.mean()) if a.size else float("nan")

    vs, vf = cat("values", True), cat("values", False)
    heads = np.concatenate([e["heads"] for e in episodes]) if episodes else np.zeros((0, 2))
    per_ep = [spearman(e["next_values"], e["progress"]) for e in episodes if len(e["progress"]) > 2]
    per_ep = [r for r in per_ep if not math.isnan(r)]
    out = {
        "episodes_success": sum(e["success"] for e in episodes),
        "episodes_failure": sum(not e["success"] for e in episodes),
        "mean_value_success": mean(vs), "mean_value_failure": mean(vf), "separation": mean(vs) - mean(vf),
        "head_disagreement": mean(np.abs(heads[:, 0] - heads[:, 1])),
        "spearman_progress": spearman(cat("next_values", None), cat("progress", None)),
        "spearman_progress_success": spearman(cat("next_values", True), cat("progress", True)) if vs.size else float("nan"),
        "spearman_per_episode": float(np.mean(per_ep)) if per_ep else float("nan"),
        "final_value_success": mean(np.array([e["values"][-1] for e in episodes if e["success"]])),
        "final_value_failure": mean(np.array([e["values"][-1] for e in episodes if not e["success"]])),
        "progress_separation": mean(cat("progress", True)) - mean(cat("progress", False)),
    }
    out["final_separation"] = out["final_value_success"] - out["final_value_failure"]
    return out
