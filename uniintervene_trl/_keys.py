"""TensorDict keys, observation modes, intervention tags and seed ranges of UniIntervene.

One home for the names the modules, losses, datasets, trainers and recipes share:

* the observation keys of each observation mode (:func:`obs_keys`) and the instruction
  embedding key (:data:`INSTRUCTION_KEY`);
* the intervention tags every stored transition carries (:data:`INTERVENER_KEY`, values of
  :class:`Intervener`, re-exported from :mod:`ur7e_envs.types` with the obs modes and
  cameras);
* the reset-seed ranges of evaluation, demonstrations and perturbed rollouts
  (:data:`EVAL_SEED_BASE`, :data:`DEMO_SEED_BASE`, :data:`ROLLOUT_SEED_BASE`);
* the keys of the recovery half (paper Sec. 3.4-3.5): memory goal, FAST tokens, chunks.
  Goal entries live under one sub-TensorDict, :data:`GOAL_KEY`, so a retrieved goal travels
  as a unit::

    td["recovery_goal", "observation"]   # o_g, the goal observation  [..., obs_dim]
    td["recovery_goal", "state"]         # s_g, the goal proprio state [..., PROPRIO_DIM]
    td["recovery_goal", "index"]         # j*, the memory entry        [..., 1] int64
    td["recovery_goal", "similarity"]    # cos(phi(o_t, l), key_j*)    [..., 1]
    td["recovery_goal", "value"]         # normalized goal value        [..., 1]

Examples:
    >>> obs_keys("pixels", instruction=True)
    ['pixels_scene', 'pixels_wrist', 'observation', 'instruction_embedding']
    >>> Intervener.HUMAN == 2, EVAL_SEED_BASE
    (True, 10000)
"""

from __future__ import annotations

from typing import Literal

from tensordict import NestedKey
from ur7e_envs.types import (
    CAMERAS,
    EXECUTED_ACTION_KEY,
    INTERVENER_KEY,
    NUM_CAMERAS,
    OBS_MODES,
    PIXEL_KEYS,
    POLICY_ACTION_KEY,
    Intervener,
    ObsMode,
)

__all__ = [
    "ACTION_KEY",
    "CAMERAS",
    "DEMO_SEED_BASE",
    "EVAL_SEED_BASE",
    "EXECUTED_ACTION_KEY",
    "INSTRUCTION_KEY",
    "INTERVENER_KEY",
    "Intervener",
    "NUM_CAMERAS",
    "OBSERVATION_KEY",
    "OBS_MODES",
    "ObsMode",
    "PIXEL_KEYS",
    "POLICY_ACTION_KEY",
    "ROLLOUT_SEED_BASE",
    "obs_keys",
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
    "RECOVERY_HEADS",
    "RecoveryHead",
    "ACTION_CHUNK_KEY",
    "INSTRUCTION_EMBEDDING_KEY",
]

# ------------------------------------------------------------------------------ observations
#: the state vector (``GymEnv`` renames the Gymnasium ``"state"`` key)
OBSERVATION_KEY = "observation"
#: the action a transition EXECUTED (what SAC trains on; see :data:`POLICY_ACTION_KEY`)
ACTION_KEY = "action"

# ------------------------------------------------------------------------------ seed ranges
# Reset seeds of the held-out / generated episodes: episode ``i`` of each kind uses
# ``BASE + i``. Training episodes never use them: their seeds are hashed from (run seed,
# episode index) by ``ur7e_envs.wrappers.episode_seed`` (uniform 32-bit values).
#: evaluation episodes of a trained policy (``evaluate_policy``: SR without takeovers)
EVAL_SEED_BASE = 10_000
#: attempts of the scripted expert's demonstrations (``collect_demos``)
DEMO_SEED_BASE = 1_000_000
#: perturbed-expert rollouts the proxy value / intervention module learn from (``collect_rollouts``)
ROLLOUT_SEED_BASE = 2_000_000


def obs_keys(obs_mode: str = "state", instruction: bool = False) -> list[NestedKey]:
    """The observation keys a policy / value / critic reads in an obs mode, in input order.

    ``"state"``: ``observation``; the pixel modes: the cameras (:data:`PIXEL_KEYS`) then
    ``observation``; with ``instruction``, :data:`INSTRUCTION_KEY` last. The privileged
    ``progress`` is never among them.

    Args:
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"``.
        instruction: append the instruction embedding.

    Examples:
        >>> obs_keys("state"), obs_keys("state", instruction=True)
        (['observation'], ['observation', 'instruction_embedding'])
    """
    if obs_mode == "state":
        keys: list[NestedKey] = [OBSERVATION_KEY]
    elif obs_mode in OBS_MODES:
        keys = [*PIXEL_KEYS, OBSERVATION_KEY]
    else:
        raise ValueError(f"unknown obs_mode {obs_mode!r}")
    return keys + ([INSTRUCTION_KEY] if instruction else [])


# ------------------------------------------------------------------------------ recovery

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
#: a recovery segment's executed (target) chunk of raw env actions, ``[..., 8, 7]``.
ACTION_CHUNK_KEY = "action_chunk"
#: the recovery policy's chunk head: FAST tokens (the paper's), an L1 chunk regression (ACT) or flow matching (pi0)
RecoveryHead = Literal["fast", "l1", "flow"]
RECOVERY_HEADS: tuple[RecoveryHead, ...] = ("fast", "l1", "flow")
#: the instruction embedding (same key as the proxy value's ``INSTRUCTION_KEY``).
INSTRUCTION_EMBEDDING_KEY = "instruction_embedding"
#: the instruction embedding an instruction-conditioned value / critic reads
INSTRUCTION_KEY: NestedKey = INSTRUCTION_EMBEDDING_KEY
