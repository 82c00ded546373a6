"""The recovery-policy loss (Eq. 8, and its continuous-head counterparts).

Eq. (8) of the paper, ``L_rec = - sum_i log pi_rec(a_i | o_t, g_t, l, a_{<i})``, is the
per-token cross-entropy of the FAST tokens of the recovery chunk under teacher forcing.
:class:`RecoveryLoss` averages it over the target positions that are not PAD (the content
tokens and the EOS that ends each sequence; the sum of Eq. 8 up to a constant factor) and
reports the (detached) token and sequence accuracies of the greedy (BOS/PAD-masked) argmax.
For a policy with a continuous head it is that head's loss on the raw target chunk instead:
the L1 distance of the regressed chunk (``head="l1"``, ACT) or the flow-matching velocity MSE
(``head="flow"``, pi0), both in the policy's normalized action units.

The training loop and the evaluation are in :mod:`uniintervene_trl.trainers.recovery`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase

from .._keys import (
    ACTION_CHUNK_KEY,
    GOAL_KEY,
    GOAL_OBSERVATION_KEY,
    GOAL_STATE_KEY,
    INSTRUCTION_EMBEDDING_KEY,
    RECOVERY_TOKENS_KEY,
)
from ..modules.recovery_policy import RecoveryPolicy
from ..modules.recovery_tokens import teacher_forcing_inputs
from ._keyed import KeyedLossModule

__all__ = ["RecoveryLoss"]

logger = logging.getLogger(__name__)


class RecoveryLoss(KeyedLossModule):
    """Per-token cross-entropy of the recovery policy's FAST tokens (Eq. 8), teacher-forced; or its chunk head's loss.

    Reads the observation, the goal (unless the policy has ``goal=False``), the instruction
    embedding (unless ``instruction_dim = 0``) and the target token rows ``[..., L]``
    (``t_0 ... EOS PAD ...``, :func:`~uniintervene_trl.modules.recovery_tokens.pad_token_sequences`);
    feeds ``BOS + target[..., :-1]`` and returns a TensorDict with

    * ``loss_recovery``: mean cross-entropy over the non-PAD target positions (EOS included);
    * ``token_accuracy``: fraction of those positions whose BOS/PAD-masked argmax is right;
    * ``sequence_accuracy``: fraction of rows with every such position right (if enabled).

    With per-example weights in the batch (key ``weight``) every mean is weighted by them.

    With a continuous head (``policy.config.head`` ``"l1"`` / ``"flow"``) it reads the raw
    target chunk ``[..., H, D]`` (key ``chunk``) instead of the tokens and returns
    ``loss_recovery`` only (:meth:`RecoveryPolicy.chunk_loss`).

    The keys it reads are configurable with :meth:`set_keys` (see :class:`_AcceptedKeys`).

    Args:
        policy: the recovery policy.
        label_smoothing: label smoothing of the cross-entropy (0: the plain Eq. 8).
        sequence_accuracy: also report ``sequence_accuracy``.

    Examples:
        >>> from uniintervene_trl.modules.recovery_config import RecoveryPolicyConfig
        >>> from uniintervene_trl.modules.recovery_tokens import pad_token_sequences
        >>> cfg = RecoveryPolicyConfig(obs_dim=3, goal=False, vocab_size=10, max_len=6, width=16, ff_dim=32,
        ...                            context_hidden=(16,))
        >>> loss = RecoveryLoss(RecoveryPolicy(cfg))
        >>> tokens, _ = pad_token_sequences([[1, 2], [3]], vocab_size=10, max_len=6)
        >>> td = TensorDict({"observation": torch.randn(2, 3), "recovery_tokens": tokens}, [2])
        >>> out = loss(td)
        >>> sorted(out.keys()), out["loss_recovery"].requires_grad
        (['loss_recovery', 'sequence_accuracy', 'token_accuracy'], True)
        >>> loss.set_keys(tokens="chunk_tokens")
        >>> loss.in_keys
        ['observation', 'chunk_tokens']
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            observation (NestedKey): the current observation ``o_t``. Defaults to ``"observation"``.
            goal_observation (NestedKey): the goal observation ``o_g``. Defaults to
                ``("recovery_goal", "observation")``.
            goal_state (NestedKey): the goal proprio state ``s_g``. Defaults to
                ``("recovery_goal", "state")``.
            instruction (NestedKey): the instruction embedding. Defaults to
                ``"instruction_embedding"``.
            tokens (NestedKey): the target token rows ``[..., L]`` int64. Defaults to
                ``"recovery_tokens"``.
            chunk (NestedKey): the raw target chunk ``[..., H, D]`` (continuous heads). Defaults
                to ``"action_chunk"``.
            weight (NestedKey): optional per-example weights ``[..., 1]`` (advantage-weighted BC:
                each segment counts by its value gain); absent: uniform. Defaults to
                ``"sample_weight"``.
        """

        observation: NestedKey = "observation"
        goal_observation: NestedKey = GOAL_OBSERVATION_KEY
        goal_state: NestedKey = GOAL_STATE_KEY
        instruction: NestedKey = INSTRUCTION_EMBEDDING_KEY
        tokens: NestedKey = RECOVERY_TOKENS_KEY
        chunk: NestedKey = ACTION_CHUNK_KEY
        weight: NestedKey = "sample_weight"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, policy: RecoveryPolicy, *, label_smoothing: float = 0.0, sequence_accuracy: bool = True):
        super().__init__()
        if not 0.0 <= label_smoothing < 1.0:
            raise ValueError(f"label_smoothing must be in [0, 1), got {label_smoothing}")
        self.policy = policy
        self.label_smoothing = float(label_smoothing)
        self.sequence_accuracy = sequence_accuracy
        #: the random generator of the flow head's noise and timesteps (``None``: torch's global one)
        self.generator: torch.Generator | None = None
        if policy.config.continuous:
            self.out_keys = ["loss_recovery"]
        else:
            self.out_keys = ["loss_recovery", "token_accuracy"] + (["sequence_accuracy"] if sequence_accuracy else [])

    @property
    def target_key(self) -> NestedKey:
        """The key of the targets: the token rows (FAST) or the raw chunk (continuous heads)."""
        return self.tensor_keys.chunk if self.policy.config.continuous else self.tensor_keys.tokens

    def _policy_keys(self) -> list[NestedKey]:
        """The policy's input keys under the configured names (camera keys keep their defaults)."""
        tk, cfg, cams = self.tensor_keys, self.policy.config, self.policy.cameras
        keys: list[NestedKey] = [*cams, tk.observation]
        if cfg.goal:
            keys += [*((GOAL_KEY, c) for c in cams), tk.goal_observation, tk.goal_state]
        if cfg.instruction_dim:
            keys.append(tk.instruction)
        return keys

    def policy_inputs(self, tensordict: TensorDictBase) -> tuple[torch.Tensor | tuple | None, ...]:
        """``(obs, goal_obs, goal_state, instruction)`` of a batch under the configured keys.

        With a camera encoder ``obs`` / ``goal_obs`` are ``(*cameras, state)`` tuples
        (:meth:`~uniintervene_trl.modules.recovery_policy.RecoveryPolicy.group_inputs`); a
        missing key is a ``KeyError`` (a missing goal image says so).
        """
        return self.policy.read_inputs(tensordict, self._policy_keys())

    def _set_in_keys(self) -> None:
        self._in_keys = self._policy_keys() + [self.target_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """The Eq. 8 loss and accuracies of a batch (see the class docstring)."""
        tk, cfg, pi = self.tensor_keys, self.policy.config, self.policy
        weight = tensordict.get(tk.weight, None)
        if cfg.continuous:
            loss = pi.chunk_loss(*self.policy_inputs(tensordict), tensordict[tk.chunk], generator=self.generator,
                                 weight=weight)
            return TensorDict({"loss_recovery": loss}, [])
        tokens = tensordict[tk.tokens]
        logits = pi(*self.policy_inputs(tensordict), teacher_forcing_inputs(tokens, cfg.vocab_size))
        flat_logits, flat_tokens = logits.reshape(-1, pi.num_classes), tokens.reshape(-1)
        ce = F.cross_entropy(flat_logits, flat_tokens, reduction="none", label_smoothing=self.label_smoothing)
        mask = tokens != pi.pad_id
        flat_mask = mask.reshape(-1)
        count = flat_mask.sum().clamp_min(1)
        if weight is None:
            loss = (ce * flat_mask).sum() / count
        else:  # each row's tokens count by the row's weight
            w = (mask * weight.reshape(*mask.shape[:-1], 1).to(ce.dtype)).reshape(-1)
            loss = (ce * w).sum() / w.sum().clamp_min(1e-8)
        with torch.no_grad():
            correct = (pi.mask_logits(logits).argmax(-1) == tokens) | ~mask
            out = {"loss_recovery": loss,
                   "token_accuracy": ((correct & mask).sum() / count).float()}
            if self.sequence_accuracy:
                out["sequence_accuracy"] = correct.all(-1).float().mean()
        return TensorDict(out, [])
