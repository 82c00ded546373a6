"""Token layout of the recovery policy's head: content ids ``[0, V)``, then ``PAD = V``, ``BOS = V + 1``, ``EOS = V + 2``.

A target row is ``t_0 ... t_{n-1} EOS PAD ...`` (:func:`pad_token_sequences`); the
teacher-forcing input is ``BOS t_0 ... t_{L-2}`` (:func:`teacher_forcing_inputs`);
:func:`strip_token_sequences` turns decoded rows back into content ids. With
``V = tokenizer.pad_id`` (:func:`recovery_vocab_size`) the rows equal
:meth:`~uniintervene_trl.tokenizers.fast.FASTTokenizer.pad`'s (except for an over-long
sequence, which we truncate keeping its EOS); :func:`tokenize_chunks` encodes action chunks
straight into target rows. :class:`CoefficientBudget` masks a decoder's logits so that every
decoded row holds exactly ``H * D`` coefficients (valid by construction).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

__all__ = [
    "CoefficientBudget",
    "pad_token_sequences",
    "recovery_vocab_size",
    "special_token_ids",
    "strip_token_sequences",
    "teacher_forcing_inputs",
    "tokenize_chunks",
]

logger = logging.getLogger(__name__)


def special_token_ids(vocab_size: int) -> tuple[int, int, int]:
    """``(PAD, BOS, EOS) = (V, V + 1, V + 2)`` of a head over a BPE vocabulary of ``V`` ids.

    Examples:
        >>> special_token_ids(10)
        (10, 11, 12)
    """
    v = int(vocab_size)
    if v < 1:
        raise ValueError(f"vocab_size must be positive, got {vocab_size}")
    return v, v + 1, v + 2


def pad_token_sequences(seqs: Sequence[Sequence[int]], vocab_size: int, max_len: int = 32
                        ) -> tuple[torch.Tensor, torch.Tensor]:
    """Token sequences -> ``[N, max_len]`` target rows ``t_0 ... EOS PAD ...`` and a truncation mask.

    A sequence longer than ``max_len - 1`` keeps its first ``max_len - 1`` tokens (EOS is
    always written); such rows are flagged ``True`` in the returned mask and counted in a
    logged warning.

    Args:
        seqs: content token ids, each in ``[0, vocab_size)``.
        vocab_size: the BPE vocabulary size ``V`` (PAD ``= V``, EOS ``= V + 2``).
        max_len: row length, EOS included.

    Returns:
        ``(tokens, truncated)``: int64 ``[N, max_len]`` and bool ``[N]``.

    Raises:
        ValueError: a token outside ``[0, vocab_size)`` or ``max_len < 1``.

    Examples:
        >>> tokens, truncated = pad_token_sequences([[3, 1], [], [0, 1, 2, 3, 4]], vocab_size=5, max_len=4)
        >>> tokens.tolist(), truncated.tolist()
        ([[3, 1, 7, 5], [7, 5, 5, 5], [0, 1, 2, 7]], [False, False, True])
        >>> strip_token_sequences(tokens, vocab_size=5)
        [[3, 1], [], [0, 1, 2]]
    """
    pad, _, eos = special_token_ids(vocab_size)
    if max_len < 1:
        raise ValueError(f"max_len must be >= 1, got {max_len}")
    out = torch.full((len(seqs), max_len), pad, dtype=torch.long)
    truncated = torch.zeros(len(seqs), dtype=torch.bool)
    for j, seq in enumerate(seqs):
        ids = [int(i) for i in seq]
        if any(i < 0 or i >= vocab_size for i in ids):
            raise ValueError(f"sequence {j} has a token outside [0, {vocab_size}): {ids}")
        if len(ids) > max_len - 1:
            truncated[j] = True
            ids = ids[: max_len - 1]
        out[j, : len(ids)] = torch.tensor(ids, dtype=torch.long)
        out[j, len(ids)] = eos
    if truncated.any():
        logger.warning("pad_token_sequences: %d of %d sequences longer than max_len - 1 = %d were truncated",
                       int(truncated.sum()), len(seqs), max_len - 1)
    return out, truncated


def strip_token_sequences(ids: torch.Tensor | np.ndarray | Sequence[Sequence[int]], vocab_size: int
                          ) -> list[list[int]]:
    """Head rows ``[N, L]`` -> content token lists: cut at the first EOS or PAD, drop BOS.

    The inverse of :func:`pad_token_sequences` (for rows that were not truncated). Any other
    id outside ``[0, vocab_size)`` is dropped too.

    Examples:
        >>> strip_token_sequences(torch.tensor([[6, 0, 4, 7, 5], [1, 5, 2, 2, 2]]), vocab_size=5)
        [[0, 4], [1]]
    """
    pad, bos, eos = special_token_ids(vocab_size)
    rows = ids.tolist() if hasattr(ids, "tolist") else [list(r) for r in ids]
    if rows and not isinstance(rows[0], list):
        rows = [rows]
    out: list[list[int]] = []
    for row in rows:
        seq: list[int] = []
        for i in row:
            if i == eos or i == pad:
                break
            if 0 <= i < vocab_size:
                seq.append(int(i))
        out.append(seq)
    return out


def teacher_forcing_inputs(tokens: torch.Tensor, vocab_size: int) -> torch.Tensor:
    """Decoder inputs of target rows ``[..., L]``: ``BOS`` then ``tokens[..., :-1]``.

    Examples:
        >>> teacher_forcing_inputs(torch.tensor([[3, 1, 7, 5]]), vocab_size=5).tolist()
        [[6, 3, 1, 7]]
    """
    _, bos, _ = special_token_ids(vocab_size)
    first = torch.full_like(tokens[..., :1], bos)
    return torch.cat([first, tokens[..., :-1]], -1)


def recovery_vocab_size(tokenizer: Any) -> int:
    """The ``V`` a policy should use with ``tokenizer``: its ``pad_id`` if it has one, else ``vocab_size``.

    :class:`~uniintervene_trl.tokenizers.fast.FASTTokenizer` puts its head specials above
    ``config.vocab_size`` (the *configured* BPE size, known before fitting), whose
    ``pad_id`` is then this ``V``: the policy's rows and :meth:`FASTTokenizer.pad`'s agree.
    Any ``V >= tokenizer.vocab_size`` works with :class:`RecoveryActor`, which strips the
    specials before decoding.

    Examples:
        >>> class Tok:
        ...     vocab_size = 40
        >>> recovery_vocab_size(Tok())
        40
    """
    pad = getattr(tokenizer, "pad_id", None)
    return int(pad) if pad is not None else int(tokenizer.vocab_size)


def tokenize_chunks(tokenizer: Any, chunks: Any, vocab_size: int | None = None, max_len: int = 32
                    ) -> tuple[torch.Tensor, torch.Tensor]:
    """Encode raw chunks ``[N, 8, 7]`` with ``tokenizer`` into padded target rows ``[N, max_len]``.

    Args:
        tokenizer: a fitted tokenizer with ``encode(chunks) -> list[list[int]]``.
        chunks: raw action chunks.
        vocab_size: the policy's ``V`` (default :func:`recovery_vocab_size`).
        max_len: row length, EOS included.

    Returns:
        ``(tokens, truncated)`` as :func:`pad_token_sequences`.
    """
    v = recovery_vocab_size(tokenizer) if vocab_size is None else int(vocab_size)
    return pad_token_sequences(tokenizer.encode(chunks), v, max_len)


class CoefficientBudget:
    """Decoding constraint: every row decodes to exactly ``total = H * D`` coefficients (valid by construction).

    Each content id ``c`` of a BPE tokenizer decodes to ``lengths[c]`` quantized coefficients
    (:attr:`~uniintervene_trl.tokenizers.fast.FASTTokenizer.token_lengths`). At each position
    :meth:`mask` leaves a content id open only if its coefficients still fit and the rest can
    still be written in the positions left before a final EOS (``min_tokens``, the fewest tokens
    that sum to a count, by dynamic programming over the lengths the vocabulary has), and opens EOS
    only once exactly ``total`` coefficients are written. PAD, BOS and the head's ids beyond the
    tokenizer's vocabulary are always closed. So a greedy or sampled decode under this mask always
    ends at ``total`` coefficients with its EOS.

    Args:
        lengths: coefficients per content id ``[V_tok]`` (all >= 1).
        total: coefficients of a chunk, ``H * D``.
        vocab_size: the head's BPE vocabulary ``V >= V_tok`` (PAD ``= V``, BOS, EOS after it).

    Examples:
        >>> budget = CoefficientBudget([1, 2, 3], total=5, vocab_size=4)
        >>> budget.min_tokens.tolist()          # fewest tokens summing to 0..5 coefficients
        [0, 1, 1, 1, 2, 2]
        >>> used = torch.tensor([0, 5])
        >>> budget.allowed(used, position=0, length=4).int().tolist()   # ids 0..3, PAD, BOS, EOS
        [[1, 1, 1, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 1]]
        >>> budget.allowed(torch.tensor([0]), position=2, length=4).int().tolist()  # 1 slot + EOS left
        [[0, 0, 0, 0, 0, 0, 0]]
    """

    def __init__(self, lengths: Sequence[int] | np.ndarray | torch.Tensor, total: int, vocab_size: int):
        lengths = torch.as_tensor(np.asarray(lengths, dtype=np.int64))
        v = int(vocab_size)
        if lengths.ndim != 1 or lengths.numel() == 0 or bool((lengths < 1).any()):
            raise ValueError("lengths must be a non-empty 1-D table of coefficient counts >= 1 per token id")
        if lengths.numel() > v:
            raise ValueError(f"the tokenizer's {lengths.numel()} ids exceed the head's vocab_size {v}")
        if total < 1:
            raise ValueError(f"total must be positive, got {total}")
        self.total, self.vocab_size = int(total), v
        pad, bos, eos = special_token_ids(v)
        #: coefficients per head class ``[V + 3]``; ids without a token and the specials write none
        self.class_lengths = torch.zeros(v + 3, dtype=torch.long)
        self.class_lengths[: lengths.numel()] = lengths
        self.content = torch.zeros(v + 3, dtype=torch.bool)
        self.content[: lengths.numel()] = True
        self.eos_id = eos
        inf = self.total + 1  # more tokens than any row can hold: unreachable
        best = [0] + [inf] * self.total
        sizes = sorted(set(lengths.tolist()))
        for r in range(1, self.total + 1):
            best[r] = min((best[r - k] + 1 for k in sizes if k <= r), default=inf)
        #: the fewest tokens whose coefficients sum to ``r``, for ``r = 0 .. total`` (``total + 1``: impossible)
        self.min_tokens = torch.tensor(best, dtype=torch.long)

    def positions_needed(self) -> int:
        """Positions the shortest valid row takes, EOS included (``min_tokens[total] + 1``)."""
        return int(self.min_tokens[self.total]) + 1

    def to(self, device: torch.device | str) -> CoefficientBudget:
        """Move the tables to ``device`` (in place); returns ``self``."""
        self.class_lengths = self.class_lengths.to(device)
        self.content = self.content.to(device)
        self.min_tokens = self.min_tokens.to(device)
        return self

    def allowed(self, used: torch.Tensor, position: int, length: int) -> torch.Tensor:
        """Which classes ``[N, V + 3]`` rows that have written ``used`` ``[N]`` coefficients may emit at ``position``.

        ``length`` is the number of positions of a row (EOS included); ``position`` counts from 0.
        """
        rest = self.total - used.unsqueeze(-1) - self.class_lengths          # [N, C] left after this class
        fits = self.content & (rest >= 0)
        after = length - position - 1                                        # positions after this one
        need = self.min_tokens[rest.clamp(0, self.total)] + 1                # the rest and the final EOS
        ok = fits & (need <= after)
        ok[:, self.eos_id] = used == self.total
        return ok

    def mask(self, used: torch.Tensor, position: int, length: int, dtype: torch.dtype = torch.float32
             ) -> torch.Tensor:
        """:meth:`allowed` as additive logits: 0 where open, ``-inf`` where closed."""
        ok = self.allowed(used, position, length)
        return torch.where(ok, 0.0, float("-inf")).to(dtype)
