"""The goal-conditioned recovery policy ``pi_rec`` (Sec. 3.5, Eq. 8) in state mode.

``pi_rec`` reads the current observation ``o_t``, the recovery goal ``g_t = (o_g, s_g)``
retrieved from the recovery memory and the instruction embedding, and emits the FAST tokens
(:class:`~uniintervene_trl.tokenizers.fast.FASTTokenizer`) of an ``8 x 7`` action chunk,
one token at a time; it is trained by per-token cross-entropy (Eq. 8,
:class:`~uniintervene_trl.objectives.recovery.RecoveryLoss`) and decoded greedily.

The paper attaches a "compact causal head" to a Qwen3-VL backbone; in simulation (state
mode) we use (documented substitution, the paper-spec digest's section 3, "Sim"):

* **context**: standardize ``o_t``, ``o_g`` and ``s_g`` (buffers set by
  :meth:`RecoveryPolicy.set_normalization`, saved in the state dict), concatenate the
  instruction embedding, LayerNorm MLP ``context_hidden -> width``;
* **decoder**: a ``layers``-deep causal Transformer (``nn.TransformerEncoder`` layers,
  pre-norm, causal mask) of ``width`` units with learned position embeddings. The context
  enters as a **prefix token** (position 0): every token position attends to it, so the
  goal conditions every step, and the token sequence proper starts at position 1 with BOS;
* **head**: final LayerNorm, ``Linear(width, V + 3)``.

Token layout: content ids ``[0, V)`` (the BPE vocabulary), then ``PAD = V``,
``BOS = V + 1``, ``EOS = V + 2``. A target row is ``t_0 ... t_{n-1} EOS PAD ...``
(:func:`pad_token_sequences`); the teacher-forcing input is ``BOS t_0 ... t_{L-2}``
(:func:`teacher_forcing_inputs`). With ``V = tokenizer.pad_id``
(:func:`recovery_vocab_size`) the rows equal :meth:`FASTTokenizer.pad`'s (except for an
over-long sequence, which we truncate keeping its EOS).

Greedy decoding (:meth:`RecoveryPolicy.generate`) masks BOS and PAD (they are never
emitted as content), stops each row at its EOS (PAD afterwards), forces EOS at the last
position and stops early once every row has ended. It uses a small key/value cache over
the ``nn.TransformerEncoderLayer`` weights; the cache-free loop (``use_cache=False``, kept
as the reference and tested to give the same tokens) recomputes the whole prefix at every
step. Batch-1 latency of the default config (width 256, 2 layers, ``ff_dim`` 512, V = 1024)
on one thread of the shared 2-vCPU development machine (load ~2.3): 12.8 ms for a full
32-position decode (cache-free: 38 ms), 5.1 ms for 12 positions (a typical FAST chunk is
10-12 tokens + EOS, and decoding stops at EOS). So the 5 ms target is about met for typical
chunks, not for a full 32-token decode: one position costs ~0.4 ms, most of it the
matrix-vector products that stream ~5 MB of fp32 weights (bf16 / int8 weights were not
faster on this CPU).

:class:`RecoveryActor` is the per-step TensorDict interface of the online transform:
``actor(td)["recovery_chunk"]`` is the decoded ``[8, 7]`` chunk (``[B, 8, 7]`` for a batch).
Artifacts: :func:`save_recovery_policy` / :func:`load_recovery_policy` (``weights.pt`` +
``config.json``; the tokenizer is saved separately with its own ``save``).

Beside FAST, ``RecoveryPolicyConfig.head`` selects a continuous chunk head on the same context:
``"l1"`` (direct chunk regression, ACT's L1 loss) or ``"flow"`` (flow matching, pi0's decoding),
:mod:`~uniintervene_trl.modules.recovery_heads`. With the tokenizer's coefficient table,
:class:`RecoveryActor` masks FAST decoding so that every chunk is valid by construction
(:class:`CoefficientBudget`).

The code lives in five modules, re-exported here: :mod:`~uniintervene_trl.modules.recovery_tokens`
(the token layout helpers and the decoding budget), :mod:`~uniintervene_trl.modules.recovery_config`
(the config and the keys a policy reads), :mod:`~uniintervene_trl.modules.recovery_policy`
(network, decoding, artifacts), :mod:`~uniintervene_trl.modules.recovery_heads` (the
continuous heads) and :mod:`~uniintervene_trl.modules.recovery_actor` (:class:`RecoveryActor`).
"""

from __future__ import annotations

from .recovery_actor import RecoveryActor
from .recovery_config import GOAL_FRAMES, GoalFrame, RecoveryPolicyConfig, recovery_in_keys
from .recovery_heads import (
    ChunkRegressionHead,
    FlowMatchingHead,
    FlowPrediction,
    sinusoidal_time_embedding,
)
from .recovery_policy import (
    RecoveryInputs,
    RecoveryPolicy,
    goal_in_task_frame,
    load_recovery_policy,
    save_recovery_policy,
)
from .recovery_tokens import (
    CoefficientBudget,
    pad_token_sequences,
    recovery_vocab_size,
    special_token_ids,
    strip_token_sequences,
    teacher_forcing_inputs,
    tokenize_chunks,
)

__all__ = [
    "ChunkRegressionHead",
    "CoefficientBudget",
    "FlowMatchingHead",
    "FlowPrediction",
    "GOAL_FRAMES",
    "GoalFrame",
    "RecoveryActor",
    "RecoveryInputs",
    "RecoveryPolicy",
    "RecoveryPolicyConfig",
    "goal_in_task_frame",
    "load_recovery_policy",
    "pad_token_sequences",
    "recovery_in_keys",
    "recovery_vocab_size",
    "save_recovery_policy",
    "sinusoidal_time_embedding",
    "special_token_ids",
    "strip_token_sequences",
    "teacher_forcing_inputs",
    "tokenize_chunks",
]
