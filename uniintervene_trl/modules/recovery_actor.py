"""The per-step TensorDict interface of the recovery policy: :class:`RecoveryActor` (inputs -> tokens -> decoded chunk)."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .._keys import (
    RECOVERY_CHUNK_KEY,
    RECOVERY_CHUNK_VALID_KEY,
    RECOVERY_LOGITS_KEY,
    RECOVERY_TOKENS_KEY,
)
from .recovery_policy import RecoveryPolicy
from .recovery_tokens import CoefficientBudget, strip_token_sequences

__all__ = ["RecoveryActor"]

logger = logging.getLogger(__name__)


class RecoveryActor(TensorDictModuleBase):
    """The per-step TensorDict interface of ``pi_rec``: inputs -> tokens, decoded chunk, validity.

    Reads :func:`recovery_in_keys` (``observation``, the goal keys unless ``goal=False``,
    ``instruction_embedding`` unless ``instruction_dim = 0``; with a camera encoder also the
    cameras of ``o_t`` and of the goal, :attr:`RecoveryPolicy.in_keys`), greedily decodes the token
    rows (:meth:`RecoveryPolicy.generate`), strips the specials and decodes the content
    with ``tokenizer.decode`` into a float32 chunk and a validity flag. A row the tokenizer
    cannot decode into a well-formed chunk (wrong number of coefficients) is
    ``valid = False`` and its chunk is the **tokenizer's fallback**, unchanged: with
    :class:`~uniintervene_trl.tokenizers.fast.FASTTokenizer` ``"pad_truncate"`` (the
    default: zero-pad or truncate the coefficients and decode), ``"zeros"`` (the midpoint of
    the normalization range) or ``"hold"`` (NaN: the caller keeps its previous chunk).

    With a tokenizer that has a ``token_lengths`` table (:class:`FASTTokenizer` does) and
    ``constrained`` (the default), decoding is masked by a
    :class:`~uniintervene_trl.modules.recovery_tokens.CoefficientBudget` of ``H * D``
    coefficients, so every decode is valid by construction; the fallback above then only
    serves tokens from elsewhere (:meth:`decode_tokens`). A policy whose ``max_len`` cannot hold
    ``H * D`` coefficients with that tokenizer decodes unconstrained (a logged warning).

    A policy with a continuous head (``head="l1"`` or ``"flow"``) needs no tokenizer (pass
    ``None``): its chunk is regressed or integrated (:meth:`RecoveryPolicy.predict_chunk`),
    ``valid`` is whether it is finite, and no tokens or logits are written.

    Writes ``recovery_tokens`` ``[*B, max_len]`` int64 (FAST head), ``recovery_chunk`` ``[*B, H, D]``
    float32, ``recovery_chunk_valid`` ``[*B, 1]`` bool (and ``recovery_logits``
    ``[*B, max_len, V + 3]`` when ``write_logits``), for batch shape ``[]`` or ``[B]``.

    Args:
        policy: the recovery policy.
        tokenizer: a fitted tokenizer with ``decode(list[list[int]]) -> (chunks [N, H, D],
            valid [N])`` and ``vocab_size <= policy.config.vocab_size`` (``None`` for a
            continuous head).
        in_keys: the input keys in :meth:`RecoveryPolicy.forward` order (default
            :attr:`RecoveryPolicy.in_keys`, :func:`recovery_in_keys` of the policy's config).
        write_logits: also write the masked greedy step logits.
        chunk_shape: ``(H, D)`` of a chunk (default: the tokenizer's ``config.horizon`` /
            ``config.action_dim`` if it has them, else ``(8, 7)``; a continuous head's own).
        constrained: mask decoding with the tokenizer's coefficient budget (when it has
            ``token_lengths``); ``False`` decodes unconstrained (the paper's plain greedy decode).
        sample: sample tokens (FAST) at ``temperature`` instead of the greedy argmax.
        temperature: sampling temperature.

    Examples:
        >>> from tensordict import TensorDict
        >>> class Tok:  # a stand-in tokenizer: 56 tokens are one chunk, token k -> value k
        ...     vocab_size = 4
        ...     def decode(self, seqs):
        ...         valid = np.array([len(s) == 56 for s in seqs])
        ...         out = np.zeros((len(seqs), 8, 7))
        ...         for j, s in enumerate(seqs):
        ...             out[j].flat[: min(len(s), 56)] = s[:56]
        ...         return out, valid
        >>> from uniintervene_trl.modules.recovery_config import RecoveryPolicyConfig
        >>> cfg = RecoveryPolicyConfig(obs_dim=3, goal=False, vocab_size=4, width=16, ff_dim=32, context_hidden=(16,))
        >>> actor = RecoveryActor(RecoveryPolicy(cfg), Tok())
        >>> td = actor(TensorDict({"observation": torch.zeros(3)}, []))
        >>> td["recovery_chunk"].shape, td["recovery_tokens"].shape, td["recovery_chunk_valid"].shape
        (torch.Size([8, 7]), torch.Size([32]), torch.Size([1]))
    """

    def __init__(self, policy: RecoveryPolicy, tokenizer: Any = None, *, in_keys: Sequence[NestedKey] | None = None,
                 write_logits: bool = False, chunk_shape: tuple[int, int] | None = None, constrained: bool = True,
                 sample: bool = False, temperature: float = 1.0):
        super().__init__()
        cfg = policy.config
        self.budget: CoefficientBudget | None = None
        if cfg.continuous:
            if write_logits:
                raise ValueError(f"head={cfg.head!r} has no token logits to write")
            chunk_shape = (cfg.horizon, cfg.action_dim)
        else:
            if tokenizer is None:
                raise ValueError("the FAST head needs its tokenizer to decode tokens into a chunk")
            tok_vocab = int(tokenizer.vocab_size)
            if tok_vocab > cfg.vocab_size:
                raise ValueError(f"the tokenizer's vocabulary ({tok_vocab}) exceeds the policy's vocab_size "
                                 f"({cfg.vocab_size}): its ids would collide with PAD/BOS/EOS")
        default = policy.in_keys
        in_keys = default if in_keys is None else list(in_keys)
        if len(in_keys) != len(default):
            raise ValueError(f"in_keys must name {len(default)} entries ({default}), got {in_keys}")
        self.policy = policy
        self.tokenizer = tokenizer
        self.write_logits = write_logits
        if chunk_shape is None:
            tcfg = getattr(tokenizer, "config", None)
            chunk_shape = (int(getattr(tcfg, "horizon", 8)), int(getattr(tcfg, "action_dim", 7)))
        self.chunk_shape = tuple(chunk_shape)
        self.sample, self.temperature = bool(sample), float(temperature)
        lengths = getattr(tokenizer, "token_lengths", None)
        if constrained and lengths is not None and not cfg.continuous:
            h, d = self.chunk_shape
            budget = CoefficientBudget(lengths, h * d, cfg.vocab_size)
            if budget.positions_needed() > cfg.max_len:  # the budget cannot hold: decode as before, say why
                logger.warning("RecoveryActor: the policy's %d token positions cannot hold %d coefficients with this "
                               "tokenizer (the shortest valid row takes %d): decoding unconstrained, invalid rows "
                               "take the tokenizer's fallback", cfg.max_len, h * d, budget.positions_needed())
            else:
                self.budget = budget
        self.in_keys = in_keys
        self.out_keys = ([] if cfg.continuous else [RECOVERY_TOKENS_KEY]) + [
            RECOVERY_CHUNK_KEY, RECOVERY_CHUNK_VALID_KEY] + ([RECOVERY_LOGITS_KEY] if write_logits else [])

    def _inputs(self, td: TensorDictBase) -> tuple[Any, ...]:
        return self.policy.read_inputs(td, self.in_keys)  # a missing key is a KeyError

    def decode_tokens(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Token rows ``[..., L]`` -> ``(chunk [..., H, D] float32, valid [..., 1] bool)``."""
        lead = tokens.shape[:-1]
        seqs = strip_token_sequences(tokens.reshape(-1, tokens.shape[-1]), self.policy.config.vocab_size)
        h, d = self.chunk_shape
        if seqs:
            chunk, valid = self.tokenizer.decode(seqs)
            chunk = torch.as_tensor(np.asarray(chunk, dtype=np.float32), device=tokens.device)
            valid = torch.as_tensor(np.asarray(valid, dtype=bool), device=tokens.device)
        else:
            chunk = torch.zeros(0, h, d, device=tokens.device)
            valid = torch.zeros(0, dtype=torch.bool, device=tokens.device)
        return chunk.reshape(*lead, h, d), valid.reshape(*lead, 1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.policy.config.continuous:
            chunk = self.policy.predict_chunk(*self._inputs(tensordict)).float()
            tensordict.set(RECOVERY_CHUNK_KEY, chunk)
            tensordict.set(RECOVERY_CHUNK_VALID_KEY, torch.isfinite(chunk).flatten(-2).all(-1, keepdim=True))
            return tensordict
        out = self.policy.generate(*self._inputs(tensordict), return_logits=self.write_logits, budget=self.budget,
                                   sample=self.sample, temperature=self.temperature)
        tokens, logits = out if self.write_logits else (out, None)
        chunk, valid = self.decode_tokens(tokens)
        tensordict.set(RECOVERY_TOKENS_KEY, tokens)
        tensordict.set(RECOVERY_CHUNK_KEY, chunk)
        tensordict.set(RECOVERY_CHUNK_VALID_KEY, valid)
        if logits is not None:
            tensordict.set(RECOVERY_LOGITS_KEY, logits)
        return tensordict
