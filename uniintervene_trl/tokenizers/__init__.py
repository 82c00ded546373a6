"""Action tokenizers of the recovery policy: FAST (DCT + BPE) chunks of end-effector actions."""

from __future__ import annotations

from .fast import (
    CONFIG_FILE,
    FALLBACKS,
    TOKENIZER_FILE,
    FASTConfig,
    FASTTokenizer,
    action_chunks,
    dct_matrix,
    tokenizer_report,
)

__all__ = [
    "CONFIG_FILE",
    "FALLBACKS",
    "FASTConfig",
    "FASTTokenizer",
    "TOKENIZER_FILE",
    "action_chunks",
    "dct_matrix",
    "tokenizer_report",
]
