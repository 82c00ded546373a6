"""Token layout of the recovery policy's head: content ids ``[0, V)``, then ``PAD = V``, ``BOS = V + 1``, ``EOS = V + 2``.

A target row is ``t_0 ... t_{n-1} EOS PAD ...`` (:func:`pad_token_sequences`); the
teacher-forcing input is ``BOS t_0 ... t_{L-2}`` (:func:`teacher_forcing_inputs`);
:func:`strip_token_sequences` turns decoded rows back into content ids. With
``V = tokenizer.pad_id`` (:func:`recovery_vocab_size`) the rows equal
:meth:`~uniintervene_trl.tokenizers.fast.FASTTokenizer.pad`'s (except for an over-long
sequence, which we truncate keeping its EOS); :func:`tokenize_chunks` encodes action chunks
straight into target rows.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

__all__ = [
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
