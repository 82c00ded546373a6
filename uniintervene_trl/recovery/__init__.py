"""The recovery half of UniIntervene: memory mining, retrieval, its audit and the sim recovery rate.

Paper Sec. 3.4-3.5 and Appendix "Recovery Memory Construction". The recovery policy itself is
a module (:mod:`uniintervene_trl.modules.recovery`) with its loss in
:mod:`uniintervene_trl.objectives.recovery`; FAST is in :mod:`uniintervene_trl.tokenizers`.
"""

from __future__ import annotations

from .audit import retrieval_audit, trigger_steps
from .build import (
    ScoredEpisode,
    build_recovery_memory,
    proprio_of,
    recovery_segments,
    score_episodes,
)
from .memory import LatentEmbedder, MemoryRouter, RecoveryMemory, load_recovery_memory
from .mining import (
    PAPER_MEMORY,
    MemoryConfig,
    RecoveryCandidates,
    memory_config_for,
    mine_recovery_segments,
    select_memory_items,
)

__all__ = [
    "PAPER_MEMORY",
    "LatentEmbedder",
    "MemoryConfig",
    "MemoryRouter",
    "RecoveryCandidates",
    "RecoveryMemory",
    "ScoredEpisode",
    "build_recovery_memory",
    "load_recovery_memory",
    "memory_config_for",
    "mine_recovery_segments",
    "proprio_of",
    "recovery_segments",
    "retrieval_audit",
    "score_episodes",
    "select_memory_items",
    "trigger_steps",
]
