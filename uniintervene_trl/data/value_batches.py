"""Training batches of the proxy value: balanced transitions, CQL candidate states, instruction embeddings.

:func:`make_value_batch` draws a success / failure balanced batch from a
:class:`~uniintervene_trl.data.rollouts.RolloutDataset` and attaches, under
:data:`CANDIDATES_KEY`, ``n_candidates`` states of failed trajectories per row (the CQL
candidate set ``N(o_t)`` of Eq. vf_cql, read by
:class:`~uniintervene_trl.objectives.proxy_value.ProxyValueLoss`);
:func:`add_instruction_embedding` writes each row's instruction embedding from its ``task_id``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import torch
from tensordict import NestedKey, TensorDictBase

from .._keys import INSTRUCTION_KEY

if TYPE_CHECKING:
    from .rollouts import RolloutDataset

__all__ = ["CANDIDATES_KEY", "add_instruction_embedding", "make_value_batch"]

#: sub-TensorDict (batch ``[B, N]``) holding the CQL candidate states of each row
CANDIDATES_KEY: NestedKey = "cql_candidates"


def add_instruction_embedding(td: TensorDictBase, dataset: RolloutDataset,
                              embedding: Callable[[list[str]], torch.Tensor]) -> TensorDictBase:
    """Write :data:`~uniintervene_trl._keys.INSTRUCTION_KEY` from each row's ``task_id`` and the dataset's instructions (in place).

    Args:
        td: rows with a ``task_id`` entry (indices into ``dataset.tasks``).
        dataset: the rollouts (their ``tasks`` and ``instructions``).
        embedding: texts -> ``[len(texts), D]``, e.g.
            :class:`~uniintervene_trl.modules.value.InstructionEmbedding`.

    Examples:
        >>> from uniintervene_trl.data.rollouts import RolloutDataset, _toy_episodes
        >>> from uniintervene_trl.modules.value import InstructionEmbedding
        >>> ds = RolloutDataset.from_episodes(*_toy_episodes([3], [True]))
        >>> ep = add_instruction_embedding(ds._episodes[0].to_tensordict(), ds, InstructionEmbedding(4))
        >>> ep["instruction_embedding"].shape
        torch.Size([3, 4])
    """
    table = embedding([dataset.instructions.get(t, t) for t in dataset.tasks])
    idx = td.get("task_id").reshape(td.batch_size)
    td.set(INSTRUCTION_KEY, table[idx])
    return td


def make_value_batch(dataset: RolloutDataset, batch_size: int, split: str = "train", *, n_candidates: int = 8,
                     success_fraction: float = 0.5, in_keys: Sequence[NestedKey] = ("observation",),
                     embedding: Callable[[list[str]], torch.Tensor] | None = None,
                     generator: torch.Generator | None = None) -> TensorDictBase:
    """A balanced batch of transitions plus :data:`CANDIDATES_KEY` (``n_candidates`` failed states per row).

    Args:
        dataset: the rollouts.
        batch_size: rows of the batch.
        split: which split to draw from.
        n_candidates: failed states per row (``0``, or a split without failures: no candidates,
            hence no CQL term).
        success_fraction: share of rows from successful episodes.
        in_keys: the value's input keys (the candidates carry those that are observations).
        embedding: the instruction embedding to write (``None``: none).
        generator: the sampling generator.

    Examples:
        >>> from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
        >>> ds = RolloutDataset.from_episodes(*_toy_episodes([5, 6], [True, False]), SplitConfig(fractions=(1, 0, 0)))
        >>> b = make_value_batch(ds, 4, n_candidates=3)
        >>> b[CANDIDATES_KEY]["observation"].shape, int(b["success"].sum())
        (torch.Size([4, 3, 3]), 2)
    """
    batch = dataset.sample_balanced(batch_size, split, generator=generator, success_fraction=success_fraction)
    obs_keys = [k for k in in_keys if k != INSTRUCTION_KEY]
    if n_candidates > 0:
        try:
            cand = dataset.sample(batch_size * n_candidates, split, success=False, generator=generator)
        except ValueError:  # no failed episodes in this split: no CQL term
            cand = None
        if cand is not None:
            batch.set(CANDIDATES_KEY, cand.select(*obs_keys).reshape(batch_size, n_candidates))
    if embedding is not None:
        add_instruction_embedding(batch, dataset, embedding)
    return batch
