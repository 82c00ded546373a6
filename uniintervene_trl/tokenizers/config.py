"""Settings and saved-file constants of the FAST tokenizer (:class:`FASTConfig`).

The recipe itself is described in :mod:`uniintervene_trl.tokenizers.fast`; the file names and
the format tag here define a saved tokenizer folder (``tokenizer.json`` + ``fast_config.json``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CONFIG_FILE", "FALLBACKS", "FASTConfig", "TOKENIZER_FILE"]

#: the fallbacks of an invalid (wrong-length) sequence, see :class:`FASTConfig`
FALLBACKS = ("pad_truncate", "zeros", "hold")
#: file names inside a saved tokenizer folder
TOKENIZER_FILE = "tokenizer.json"
CONFIG_FILE = "fast_config.json"

#: the ``format`` / ``version`` tags of ``fast_config.json`` (a saved tokenizer's layout)
_FORMAT = "uniintervene_fast"
_FORMAT_VERSION = 1


@dataclass(frozen=True)
class FASTConfig:
    """Settings of a :class:`~uniintervene_trl.tokenizers.fast.FASTTokenizer`.

    [P] = paper, [U] = our default.

    Args:
        horizon: ``H``, steps per chunk [P: 8].
        action_dim: ``D``, action dimensions [P: 7, end-effector delta + gripper].
        scale: quantization scale, ``Q = round(scale * C)`` [P/reference: 10]. Larger means
            smaller error and more tokens.
        vocab_size: the most BPE tokens (alphabet + merges) [reference: 1024].
        min_frequency: BPE merges need at least this many occurrences [reference: 2].
        q_low, q_high: the normalization quantiles [reference: 0.01, 0.99].
        min_range: [U: 0.1, raw action units] the smallest ``q99 - q01``: a narrower range
            is widened to ``min_range`` around its midpoint. A constant dimension (a gripper
            that is always +1) would otherwise divide by ~0. Raw actions span ``[-1, 1]``,
            so 0.1 is 5 % of the span; a guarded dimension is still quantized to about
            ``0.1 / 2 * 0.029 = 0.0015`` raw RMSE.
        max_len: [U: 32] the classification head's sequence length, EOS included
            (:meth:`~uniintervene_trl.tokenizers.fast.FASTTokenizer.pad`).
        fallback: what :meth:`~uniintervene_trl.tokenizers.fast.FASTTokenizer.decode`
            returns for a sequence of the wrong length [U: ``"pad_truncate"``]:

            * ``"pad_truncate"``: pad with zero coefficients or truncate to ``H * D``, then
              decode as usual (UniVLA's choice; keeps what was predicted);
            * ``"zeros"``: the all-zero chunk in *normalized* space, as the reference does:
              after denormalizing this is the midpoint of ``[q01, q99]`` of every dimension,
              **not** "no motion" (nor a neutral gripper);
            * ``"hold"``: a NaN chunk, meaning "no new chunk": the caller repeats its
              previous chunk (or stops).

            The validity mask is ``False`` in every case.
        clip_input: [U: True] clip normalized inputs to ``[-1, 1]`` before the DCT. Decoding
            clips anyway, so values beyond the quantiles cannot be reproduced; clipping first
            keeps the alphabet bounded (at most ``2 * round(scale * sqrt(H)) + 1`` symbols)
            and the targets decodable. The reference (openpi) does not clip.

    Examples:
        >>> FASTConfig().horizon, FASTConfig().fallback
        (8, 'pad_truncate')
        >>> FASTConfig(fallback="stop")
        Traceback (most recent call last):
        ...
        ValueError: fallback must be one of ('pad_truncate', 'zeros', 'hold'), got 'stop'
    """

    horizon: int = 8
    action_dim: int = 7
    scale: float = 10.0
    vocab_size: int = 1024
    min_frequency: int = 2
    q_low: float = 0.01
    q_high: float = 0.99
    min_range: float = 0.1
    max_len: int = 32
    fallback: str = "pad_truncate"
    clip_input: bool = True

    def __post_init__(self) -> None:
        for name in ("horizon", "action_dim", "vocab_size", "min_frequency", "max_len"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ValueError(f"scale must be positive, got {self.scale!r}")
        if not (0.0 <= self.q_low < self.q_high <= 1.0):
            raise ValueError(f"need 0 <= q_low < q_high <= 1, got {self.q_low!r}, {self.q_high!r}")
        if not (math.isfinite(self.min_range) and self.min_range > 0):
            raise ValueError(f"min_range must be positive, got {self.min_range!r}")
        if self.fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {FALLBACKS}, got {self.fallback!r}")
