"""Action tokenizers of the recovery policy: FAST (DCT + BPE) chunks of end-effector actions.

Layout: :mod:`.config` (:class:`FASTConfig`, the saved-folder file names), :mod:`._dct`
(the DCT matrix, chunking, the integer alphabet), :mod:`.fast` (:class:`FASTTokenizer`: fit,
encode, decode, save, load; re-exports everything here) and :mod:`.report`
(:func:`tokenizer_report`).
"""

from __future__ import annotations

from ._dct import action_chunks, dct_matrix
from .config import CONFIG_FILE, FALLBACKS, TOKENIZER_FILE, FASTConfig
from .fast import FASTTokenizer
from .report import tokenizer_report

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
