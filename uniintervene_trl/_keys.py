"""TensorDict keys of the recovery half of UniIntervene (memory goal, FAST tokens, chunks).

One home for the key names the recovery memory, the recovery policy, its loss and the
online transform share (paper Sec. 3.4-3.5). Goal entries live under one sub-TensorDict,
:data:`GOAL_KEY`, so a retrieved goal travels as a unit::

    td["recovery_goal", "observation"]   # o_g, the goal observation  [..., obs_dim]
    td["recovery_goal", "state"]         # s_g, the goal proprio state [..., PROPRIO_DIM]
    td["recovery_goal", "index"]         # j*, the memory entry        [..., 1] int64
    td["recovery_goal", "similarity"]    # cos(phi(o_t, l), key_j*)    [..., 1]
    td["recovery_goal", "value"]         # normalized goal value        [..., 1]
"""

from __future__ import annotations

__all__ = [
    "GOAL_KEY",
    "GOAL_OBSERVATION_KEY",
    "GOAL_STATE_KEY",
    "GOAL_INDEX_KEY",
    "GOAL_SIMILARITY_KEY",
    "GOAL_VALUE_KEY",
    "RECOVERY_TOKENS_KEY",
    "RECOVERY_LOGITS_KEY",
    "RECOVERY_CHUNK_KEY",
    "RECOVERY_CHUNK_VALID_KEY",
    "INSTRUCTION_EMBEDDING_KEY",
]

GOAL_KEY = "recovery_goal"
GOAL_OBSERVATION_KEY = (GOAL_KEY, "observation")
GOAL_STATE_KEY = (GOAL_KEY, "state")
GOAL_INDEX_KEY = (GOAL_KEY, "index")
GOAL_SIMILARITY_KEY = (GOAL_KEY, "similarity")
GOAL_VALUE_KEY = (GOAL_KEY, "value")

#: FAST token ids of a chunk, ``[..., max_len]`` int64, padded (see the recovery policy).
RECOVERY_TOKENS_KEY = "recovery_tokens"
#: per-position logits over the head vocabulary, ``[..., max_len, vocab + 3]``.
RECOVERY_LOGITS_KEY = "recovery_logits"
#: the decoded chunk of raw env actions, ``[..., 8, 7]``.
RECOVERY_CHUNK_KEY = "recovery_chunk"
#: whether the chunk's tokens decoded to a well-formed ``8 x 7`` chunk, ``[..., 1]`` bool.
RECOVERY_CHUNK_VALID_KEY = "recovery_chunk_valid"
#: the instruction embedding (same key as the proxy value's ``INSTRUCTION_KEY``).
INSTRUCTION_EMBEDDING_KEY = "instruction_embedding"
