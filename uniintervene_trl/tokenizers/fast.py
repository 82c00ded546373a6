"""FAST action tokenizer (Pertsch et al. 2025, "FAST: Efficient Action Tokenization").

A chunk of ``H`` actions of ``D`` dimensions (the recovery policy's 8 x 7 end-effector
chunks) becomes a short sequence of discrete tokens:

1. normalize each dimension with quantiles, ``x = (a - q01) / (q99 - q01) * 2 - 1``
   (``q01``/``q99`` pooled over all timesteps of the fitting chunks, the range widened to at
   least :attr:`FASTConfig.min_range` around its midpoint), clipped to ``[-1, 1]``;
2. DCT-II along time with orthonormal scaling, one matrix multiply ``C = M @ x`` for the
   whole batch (``M`` is :func:`dct_matrix`, identical to ``scipy.fft.dct(x, type=2,
   axis=time, norm="ortho")``);
3. quantize ``Q = round(scale * C)`` (round half to even, as ``np.around``), the only lossy
   step: the time-domain RMSE is at most about ``1 / (scale * sqrt(12))`` (0.029 at scale 10);
4. flatten low-frequency-first (C order of ``[H, D]``: the DC term of every dimension, then
   frequency 1 of every dimension, ...);
5. map each integer to one Private-Use-Area character ``chr(0xE000 + q - min_token)``
   (clamped to the fitted alphabet at both ends, so unseen values stay inside it) and
   byte-pair encode the string with a HF ``tokenizers`` BPE model that has no normalizer
   and no pre-tokenizer, so merges span the whole sequence (the "clean" back-end of the
   research notes; about 10 % shorter than the reference's ByteLevel one).

Decoding concatenates the tokens' strings, maps them back to the ``H * D`` integers,
inverts the DCT, clips to ``[-1, 1]`` and denormalizes. A sequence of the wrong length (the
classification head can emit anything) is *invalid*: :meth:`FASTTokenizer.decode` never
raises, returns a validity mask and applies :attr:`FASTConfig.fallback`.

Our choices where the paper is silent (see :class:`FASTConfig`): ``min_range = 0.1`` (raw
action units), inputs clipped to ``[-1, 1]`` before the DCT (``clip_input``), fallback
``"pad_truncate"``.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
from tokenizers import Tokenizer, models, trainers

from .._utils import atomic_dir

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

logger = logging.getLogger(__name__)

#: the fallbacks of an invalid (wrong-length) sequence, see :class:`FASTConfig`
FALLBACKS = ("pad_truncate", "zeros", "hold")
#: file names inside a saved tokenizer folder
TOKENIZER_FILE = "tokenizer.json"
CONFIG_FILE = "fast_config.json"

_FORMAT = "uniintervene_fast"
_FORMAT_VERSION = 1
#: first code point of the integer alphabet: the Basic Multilingual Plane's Private Use Area
_PUA_START = 0xE000
#: size of that area (U+E000..U+F8FF); a larger alphabet is refused
_PUA_SIZE = 0xF8FF - 0xE000 + 1


@dataclass(frozen=True)
class FASTConfig:
    """Settings of a :class:`FASTTokenizer` ([P] = paper, [U] = our default).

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
            (:meth:`FASTTokenizer.pad`).
        fallback: what :meth:`FASTTokenizer.decode` returns for a sequence of the wrong
            length [U: ``"pad_truncate"``]:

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


def dct_matrix(n: int) -> np.ndarray:
    """The orthonormal DCT-II matrix ``M`` (``[n, n]``): ``M @ x`` is ``dct(x, norm="ortho")``.

    ``M[k, t] = sqrt(2 / n) * cos(pi * (2t + 1) * k / (2n))``, row 0 scaled by ``1 / sqrt(2)``;
    ``M`` is orthogonal, so the inverse DCT is ``M.T``.

    Args:
        n: the transform length (the chunk horizon).

    Examples:
        >>> import scipy.fft
        >>> x = np.random.default_rng(0).normal(size=(8, 3))
        >>> bool(np.allclose(dct_matrix(8) @ x, scipy.fft.dct(x, type=2, axis=0, norm="ortho")))
        True
        >>> bool(np.allclose(dct_matrix(8) @ dct_matrix(8).T, np.eye(8)))
        True
    """
    t = np.arange(n)
    m = np.sqrt(2.0 / n) * np.cos(np.pi * (2 * t[None, :] + 1) * t[:, None] / (2 * n))
    m[0] /= np.sqrt(2.0)
    return m


def action_chunks(actions: Any, horizon: int = 8, stride: int = 1) -> np.ndarray:
    """Cut one episode's actions ``[T, D]`` into chunks ``[N, horizon, D]`` (windows inside it).

    Window ``i`` holds steps ``i * stride .. i * stride + horizon - 1``; an episode shorter
    than ``horizon`` gives no chunk (``[0, horizon, D]``).

    Args:
        actions: ``[T, D]`` array (numpy or a CPU torch tensor).
        horizon: steps per chunk.
        stride: steps between the starts of consecutive chunks.

    Examples:
        >>> a = np.arange(20.0).reshape(10, 2)
        >>> action_chunks(a, horizon=8).shape
        (3, 8, 2)
        >>> action_chunks(a, horizon=8, stride=2)[:, 0, 0].tolist()
        [0.0, 4.0]
        >>> action_chunks(a[:5], horizon=8).shape
        (0, 8, 2)
    """
    arr = actions.detach().cpu().numpy() if hasattr(actions, "detach") else np.asarray(actions)
    if arr.ndim != 2:
        raise ValueError(f"actions must be one episode of shape [T, D], got {arr.shape}")
    if horizon < 1 or stride < 1:
        raise ValueError(f"horizon and stride must be >= 1, got {horizon}, {stride}")
    if arr.shape[0] < horizon:
        return np.zeros((0, horizon, arr.shape[1]), dtype=arr.dtype)
    windows = np.lib.stride_tricks.sliding_window_view(arr, horizon, axis=0)  # [N, D, H]
    return np.ascontiguousarray(windows[::stride].transpose(0, 2, 1))


def _to_str(codes: np.ndarray) -> list[str]:
    """Rows of alphabet indices ``[N, L]`` -> one Private-Use-Area string per row."""
    points = (codes.astype(np.int64) + _PUA_START).astype("<u4")
    return [row.tobytes().decode("utf-32-le") for row in points]


class FASTTokenizer:
    """FAST tokenizer of ``[H, D]`` action chunks: quantile-normalize, DCT, quantize, BPE.

    Fit it on training chunks, then :meth:`encode` to token ids and :meth:`decode` back to
    raw actions with a validity mask (see the module docstring for the recipe and
    :class:`FASTConfig` for the settings). Token ids lie in ``[0, vocab_size)``; the
    classification head adds :attr:`bos_id`, :attr:`eos_id` and :attr:`pad_id` above
    ``config.vocab_size`` (:attr:`head_vocab_size` classes, :meth:`pad`).

    Args:
        config: the settings (the defaults are the paper's 8 x 7 chunks).

    Examples:
        >>> rng = np.random.default_rng(0)
        >>> t = np.linspace(0, 1, 8)[None, :, None]
        >>> chunks = rng.uniform(-0.5, 0.5, (400, 1, 7)) + rng.uniform(-0.5, 0.5, (400, 1, 7)) * t
        >>> tok = FASTTokenizer().fit(chunks)
        >>> ids = tok.encode(chunks[:3])
        >>> actions, valid = tok.decode(ids)
        >>> actions.shape, valid.tolist()
        ((3, 8, 7), [True, True, True])
        >>> bool(np.abs(actions - chunks[:3]).max() < 0.1)
        True
        >>> tok.decode([ids[0][:-1]])[1].tolist()   # a token missing: invalid, no exception
        [False]
    """

    def __init__(self, config: FASTConfig | None = None) -> None:
        self.config = config if config is not None else FASTConfig()
        self.q01: np.ndarray | None = None
        self.q99: np.ndarray | None = None
        self.min_token: int | None = None
        self.max_token: int | None = None
        self.meta: dict[str, Any] = {}
        self.n_fit_chunks = 0
        self._tok: Tokenizer | None = None
        self._id_to_str: list[str] = []
        self._dct = dct_matrix(self.config.horizon)
        self.n_decoded = 0
        self.n_invalid = 0

    # ------------------------------------------------------------------ properties
    @property
    def fitted(self) -> bool:
        """Whether :meth:`fit` (or :meth:`load`) has run."""
        return self._tok is not None

    @property
    def vocab_size(self) -> int:
        """The BPE vocabulary actually trained (alphabet + merges, ``<= config.vocab_size``)."""
        return self._tokenizer().get_vocab_size()

    @property
    def alphabet_size(self) -> int:
        """Number of distinct quantized values, ``max_token - min_token + 1``."""
        self._tokenizer()
        return int(self.max_token - self.min_token + 1)

    @property
    def pad_id(self) -> int:
        """Padding id of the classification head (``config.vocab_size``)."""
        return self.config.vocab_size

    @property
    def bos_id(self) -> int:
        """Begin-of-sequence id of the classification head (``config.vocab_size + 1``)."""
        return self.config.vocab_size + 1

    @property
    def eos_id(self) -> int:
        """End-of-sequence id of the classification head (``config.vocab_size + 2``)."""
        return self.config.vocab_size + 2

    @property
    def head_vocab_size(self) -> int:
        """Classes of the per-token head: ``config.vocab_size`` + PAD, BOS, EOS."""
        return self.config.vocab_size + 3

    @property
    def invalid_rate(self) -> float:
        """Fraction of the sequences decoded so far that were invalid (0 before any)."""
        return self.n_invalid / self.n_decoded if self.n_decoded else 0.0

    def __repr__(self) -> str:
        if not self.fitted:
            return f"FASTTokenizer(unfitted, {self.config})"
        return (f"FASTTokenizer(H={self.config.horizon}, D={self.config.action_dim}, "
                f"scale={self.config.scale}, vocab={self.vocab_size}, alphabet={self.alphabet_size})")

    # ------------------------------------------------------------------ helpers
    def _tokenizer(self) -> Tokenizer:
        if self._tok is None:
            raise RuntimeError("FASTTokenizer is not fitted: call fit(chunks) or FASTTokenizer.load(path)")
        return self._tok

    def _check_chunks(self, chunks: Any, name: str = "chunks") -> tuple[np.ndarray, bool]:
        """``chunks`` as float64 ``[N, H, D]`` and whether a single ``[H, D]`` chunk was given."""
        arr = chunks.detach().cpu().numpy() if hasattr(chunks, "detach") else np.asarray(chunks)
        h, d = self.config.horizon, self.config.action_dim
        single = arr.ndim == 2
        if single:
            arr = arr[None]
        if arr.ndim != 3 or arr.shape[1:] != (h, d):
            raise ValueError(f"{name} must have shape [N, {h}, {d}] or [{h}, {d}] "
                             f"(horizon x action_dim), got {tuple(np.shape(chunks))}")
        if not np.issubdtype(arr.dtype, np.number):
            raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}")
        arr = arr.astype(np.float64)
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} contains NaN or inf")
        return arr, single

    def normalize(self, actions: Any, clip: bool = False) -> np.ndarray:
        """Raw actions ``[..., D]`` -> ``(a - q01) / (q99 - q01) * 2 - 1`` (guarded range).

        Args:
            actions: raw actions, last dimension ``D``.
            clip: also clip to ``[-1, 1]``.

        Examples:
            >>> tok = FASTTokenizer(FASTConfig(horizon=2, action_dim=1))
            >>> tok.q01, tok.q99 = np.array([0.0]), np.array([4.0])
            >>> tok.normalize(np.array([[0.0], [2.0], [6.0]]))[:, 0].tolist()
            [-1.0, 0.0, 2.0]
        """
        if self.q01 is None or self.q99 is None:
            raise RuntimeError("FASTTokenizer is not fitted: call fit(chunks) or FASTTokenizer.load(path)")
        x = (np.asarray(actions, dtype=np.float64) - self.q01) / (self.q99 - self.q01) * 2.0 - 1.0
        return np.clip(x, -1.0, 1.0) if clip else x

    def denormalize(self, x: Any) -> np.ndarray:
        """Normalized actions ``[..., D]`` -> raw: ``(x + 1) / 2 * (q99 - q01) + q01``.

        Examples:
            >>> tok = FASTTokenizer(FASTConfig(horizon=2, action_dim=1))
            >>> tok.q01, tok.q99 = np.array([0.0]), np.array([4.0])
            >>> tok.denormalize(np.array([-1.0, 0.0, 1.0])[:, None])[:, 0].tolist()
            [0.0, 2.0, 4.0]
        """
        if self.q01 is None or self.q99 is None:
            raise RuntimeError("FASTTokenizer is not fitted: call fit(chunks) or FASTTokenizer.load(path)")
        return (np.asarray(x, dtype=np.float64) + 1.0) / 2.0 * (self.q99 - self.q01) + self.q01

    def _quantize(self, chunks: np.ndarray) -> np.ndarray:
        """Raw ``[N, H, D]`` -> quantized DCT coefficients ``[N, H * D]`` (int64, low freq first)."""
        x = self.normalize(chunks, clip=self.config.clip_input)
        coeff = np.matmul(self._dct, x)  # [N, H, D], DCT-II along time
        q = np.around(self.config.scale * coeff).astype(np.int64)
        return q.reshape(q.shape[0], -1)

    def _dequantize(self, q: np.ndarray) -> np.ndarray:
        """Quantized coefficients ``[N, H * D]`` -> raw actions ``[N, H, D]`` (clipped)."""
        h, d = self.config.horizon, self.config.action_dim
        coeff = q.reshape(-1, h, d).astype(np.float64) / self.config.scale
        x = np.clip(np.matmul(self._dct.T, coeff), -1.0, 1.0)
        return self.denormalize(x)

    # ------------------------------------------------------------------ fit
    def fit(self, chunks: Any, meta: Mapping[str, Any] | None = None) -> FASTTokenizer:
        """Fit the normalization statistics and train the BPE model on ``chunks``.

        Args:
            chunks: raw training chunks ``[N, H, D]`` (e.g. from :func:`action_chunks`).
            meta: JSON-serializable notes saved with the tokenizer (e.g. ``{"task": ...}``).

        Returns:
            ``self``.

        Raises:
            ValueError: wrong shape, non-finite values, or an alphabet of quantized values
                larger than ``config.vocab_size`` (lower ``scale`` or raise ``vocab_size``).

        Examples:
            >>> chunks = np.random.default_rng(0).uniform(-1, 1, (50, 8, 7)).cumsum(1) / 8
            >>> tok = FASTTokenizer().fit(chunks, meta={"task": "demo"})
            >>> tok.meta, tok.vocab_size <= 1024
            ({'task': 'demo'}, True)
        """
        cfg = self.config
        arr, _ = self._check_chunks(chunks)
        if arr.shape[0] == 0:
            raise ValueError("fit needs at least one chunk")
        pooled = arr.reshape(-1, cfg.action_dim)
        lo = np.quantile(pooled, cfg.q_low, axis=0)
        hi = np.quantile(pooled, cfg.q_high, axis=0)
        mid, rng = (lo + hi) / 2.0, hi - lo
        guarded = rng < cfg.min_range
        half = np.where(guarded, cfg.min_range / 2.0, rng / 2.0)
        self.q01 = np.where(guarded, mid - half, lo)
        self.q99 = np.where(guarded, mid + half, hi)
        if guarded.any():
            logger.info("FAST: range guard (min_range=%g) widened dims %s", cfg.min_range,
                        np.flatnonzero(guarded).tolist())

        q = self._quantize(arr)
        min_token, max_token = int(q.min()), int(q.max())
        alphabet = max_token - min_token + 1
        if alphabet > cfg.vocab_size:
            raise ValueError(
                f"FAST alphabet of {alphabet} quantized values ({min_token}..{max_token}) exceeds "
                f"vocab_size={cfg.vocab_size}: lower scale ({cfg.scale}) or raise vocab_size")
        if alphabet > _PUA_SIZE:
            raise ValueError(f"FAST alphabet of {alphabet} values exceeds the {_PUA_SIZE} "
                             "private-use characters: lower scale")
        self.min_token, self.max_token = min_token, max_token

        tok = Tokenizer(models.BPE())
        trainer = trainers.BpeTrainer(
            vocab_size=cfg.vocab_size, min_frequency=cfg.min_frequency, special_tokens=[],
            initial_alphabet=[chr(_PUA_START + k) for k in range(alphabet)],
            show_progress=False)
        tok.train_from_iterator(_to_str(q - min_token), trainer=trainer)
        self._set_tokenizer(tok)
        self.meta = dict(meta) if meta is not None else {}
        self.n_fit_chunks = int(arr.shape[0])
        logger.info("FAST fitted on %d chunks: alphabet %d (%d..%d), vocab %d", arr.shape[0],
                    alphabet, min_token, max_token, self.vocab_size)
        return self

    def _set_tokenizer(self, tok: Tokenizer) -> None:
        vocab = tok.get_vocab()
        id_to_str = [""] * tok.get_vocab_size()
        for s, i in vocab.items():
            id_to_str[i] = s
        self._tok, self._id_to_str = tok, id_to_str

    # ------------------------------------------------------------------ encode / decode
    def encode(self, chunks: Any) -> list[list[int]]:
        """Raw chunks ``[N, H, D]`` (or one ``[H, D]``) -> token ids, one list per chunk.

        Quantized values outside the fitted alphabet are clamped into it.

        Raises:
            ValueError: if ``chunks`` is not ``[N, H, D]`` / ``[H, D]`` or not finite.

        Examples:
            >>> tok = FASTTokenizer().fit(np.random.default_rng(0).normal(0, 0.3, (100, 8, 7)))
            >>> len(tok.encode(np.zeros((8, 7))))
            1
        """
        tok = self._tokenizer()
        arr, _ = self._check_chunks(chunks)
        if arr.shape[0] == 0:
            return []
        codes = np.clip(self._quantize(arr) - self.min_token, 0, self.max_token - self.min_token)
        return [tok.encode(s).ids for s in _to_str(codes)]

    def _clean(self, seq: Any) -> list[int]:
        """One head output -> the token ids it holds: cut at EOS, drop everything else invalid."""
        if hasattr(seq, "tolist"):
            seq = seq.tolist()
        if isinstance(seq, (int, np.integer)):
            seq = [seq]
        if not isinstance(seq, (list, tuple)):
            return []
        vocab, out = len(self._id_to_str), []
        for i in seq:
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                continue
            if i == self.eos_id:
                break
            if 0 <= i < vocab:
                out.append(int(i))
        return out

    def decode(self, ids: Any, fallback: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Token ids -> raw action chunks ``[N, H, D]`` (float64) and a validity mask ``[N]``.

        ``ids`` is a batch of sequences (a list of lists or of 1-D arrays, a 2-D array or
        tensor) or one sequence (a flat list, also an empty one, giving ``N = 1``; a 2-D array
        with no rows gives ``N = 0``). Per sequence: everything after the first
        :attr:`eos_id` is ignored, ids outside ``[0, vocab_size)`` (PAD, BOS, negative,
        huge, non-integer) are dropped, the tokens' strings are concatenated and mapped back
        to integers. A length other than ``H * D`` is invalid (``valid = False``) and
        ``fallback`` applies (see :class:`FASTConfig`). Never raises on bad ids.

        Args:
            ids: the token ids.
            fallback: overrides ``config.fallback`` for this call (an unknown name is a
                ``ValueError``, the only one).

        Examples:
            >>> tok = FASTTokenizer().fit(np.random.default_rng(0).normal(0, 0.3, (100, 8, 7)))
            >>> actions, valid = tok.decode([[], [10**9, -1], tok.encode(np.zeros((8, 7)))[0]])
            >>> actions.shape, valid.tolist()
            ((3, 8, 7), [False, False, True])
            >>> bool(np.isnan(tok.decode([], fallback="hold")[0]).all())
            True
        """
        self._tokenizer()
        fallback = self.config.fallback if fallback is None else fallback
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {FALLBACKS}, got {fallback!r}")
        is_2d = getattr(ids, "ndim", None) == 2  # an array or tensor [N, L], also N = 0
        if hasattr(ids, "tolist"):
            ids = ids.tolist()
        if isinstance(ids, (int, np.integer)):
            ids = [ids]
        if not isinstance(ids, (list, tuple)):
            ids = []
        nested = bool(ids) and all(isinstance(s, (list, tuple)) or getattr(s, "ndim", None) == 1 for s in ids)
        batch = list(ids) if is_2d or nested else [ids]

        n, length = len(batch), self.config.horizon * self.config.action_dim
        q = np.zeros((n, length), dtype=np.int64)
        valid = np.zeros(n, dtype=bool)
        for j, seq in enumerate(batch):
            s = "".join(self._id_to_str[i] for i in self._clean(seq))
            vals = np.frombuffer(s.encode("utf-32-le"), dtype="<u4").astype(np.int64)
            vals = vals - _PUA_START + self.min_token
            valid[j] = vals.size == length
            m = min(vals.size, length)
            q[j, :m] = vals[:m]
        actions = self._dequantize(q)
        bad = ~valid
        if bad.any():
            if fallback == "zeros":
                actions[bad] = self.denormalize(np.zeros((1, 1, self.config.action_dim)))
            elif fallback == "hold":
                actions[bad] = np.nan
        self.n_decoded += n
        self.n_invalid += int(bad.sum())
        if bad.any():
            logger.debug("FAST decode: %d of %d sequences invalid (fallback %s)", int(bad.sum()), n, fallback)
        return actions, valid

    def pad(self, ids: Sequence[Sequence[int]], max_len: int | None = None, bos: bool = False
            ) -> tuple[np.ndarray, np.ndarray]:
        """Token sequences -> a ``[N, max_len]`` int64 target array for the per-token head.

        Each row is ``[BOS?] ids... EOS PAD...``; a sequence that does not fit is truncated
        (its EOS dropped) and flagged in the returned ``fits`` mask. :meth:`decode` reads these
        rows directly (it stops at EOS and drops PAD/BOS).

        Args:
            ids: token sequences (from :meth:`encode`).
            max_len: row length, ``config.max_len`` by default.
            bos: prepend :attr:`bos_id`.

        Examples:
            >>> tok = FASTTokenizer().fit(np.random.default_rng(0).normal(0, 0.3, (100, 8, 7)))
            >>> rows, fits = tok.pad(tok.encode(np.zeros((2, 8, 7))))
            >>> rows.shape, fits.tolist(), bool(tok.decode(rows)[1].all())
            ((2, 32), [True, True], True)
        """
        max_len = self.config.max_len if max_len is None else int(max_len)
        rows = np.full((len(ids), max_len), self.pad_id, dtype=np.int64)
        fits = np.zeros(len(ids), dtype=bool)
        for j, seq in enumerate(ids):
            full = ([self.bos_id] if bos else []) + [int(i) for i in seq] + [self.eos_id]
            fits[j] = len(full) <= max_len
            rows[j, : min(len(full), max_len)] = full[:max_len]
        return rows, fits

    # ------------------------------------------------------------------ save / load
    def state_dict(self) -> dict[str, Any]:
        """The JSON content of ``fast_config.json`` (config, statistics, alphabet bounds, meta)."""
        self._tokenizer()
        return {
            "format": _FORMAT, "version": _FORMAT_VERSION, "config": asdict(self.config),
            "q01": [float(v) for v in self.q01], "q99": [float(v) for v in self.q99],
            "min_token": int(self.min_token), "max_token": int(self.max_token),
            "vocab_size": self.vocab_size, "n_fit_chunks": self.n_fit_chunks, "meta": self.meta,
        }

    def save(self, path: str) -> str:
        """Save atomically to the folder ``path`` (``tokenizer.json`` + ``fast_config.json``).

        Returns:
            ``path``.

        Examples:
            >>> import tempfile
            >>> tok = FASTTokenizer().fit(np.random.default_rng(0).normal(0, 0.3, (100, 8, 7)))
            >>> path = tok.save(os.path.join(tempfile.mkdtemp(), "fast"))
            >>> sorted(os.listdir(path))
            ['fast_config.json', 'tokenizer.json']
            >>> x = np.zeros((8, 7))
            >>> FASTTokenizer.load(path).encode(x) == tok.encode(x)
            True
        """
        state = self.state_dict()
        with atomic_dir(path) as tmp:
            self._tok.save(os.path.join(tmp, TOKENIZER_FILE))
            with open(os.path.join(tmp, CONFIG_FILE), "w") as f:
                json.dump(state, f, indent=2)
        return path

    @classmethod
    def load(cls, path: str) -> FASTTokenizer:
        """Load a tokenizer saved by :meth:`save` (same ids, same decodes).

        Raises:
            FileNotFoundError: ``path`` or one of its two files is missing.
            ValueError: a file is corrupt or inconsistent.
        """
        tok_file, cfg_file = os.path.join(path, TOKENIZER_FILE), os.path.join(path, CONFIG_FILE)
        if not os.path.isdir(path):
            raise FileNotFoundError(f"no FAST tokenizer folder at {path!r}")
        for f in (tok_file, cfg_file):
            if not os.path.isfile(f):
                raise FileNotFoundError(f"FAST tokenizer folder {path!r} lacks {os.path.basename(f)}")
        try:
            with open(cfg_file) as f:
                state = json.load(f)
            if not isinstance(state, dict) or state.get("format") != _FORMAT:
                raise ValueError(f"not a {_FORMAT} file")
            if state.get("version") != _FORMAT_VERSION:
                raise ValueError(f"unsupported version {state.get('version')!r}")
            known = {f.name for f in fields(FASTConfig)}
            config = FASTConfig(**{k: v for k, v in state["config"].items() if k in known})
            obj = cls(config)
            obj.q01 = np.asarray(state["q01"], dtype=np.float64)
            obj.q99 = np.asarray(state["q99"], dtype=np.float64)
            obj.min_token, obj.max_token = int(state["min_token"]), int(state["max_token"])
            obj.meta = dict(state.get("meta") or {})
            obj.n_fit_chunks = int(state.get("n_fit_chunks", 0))
        except (ValueError, KeyError, TypeError, AttributeError) as e:
            raise ValueError(f"corrupt FAST config {cfg_file!r}: {e}") from e
        if obj.q01.shape != (config.action_dim,) or obj.q99.shape != (config.action_dim,):
            raise ValueError(f"corrupt FAST config {cfg_file!r}: q01/q99 must have {config.action_dim} values")
        if not (obj.q99 > obj.q01).all():
            raise ValueError(f"corrupt FAST config {cfg_file!r}: q99 must exceed q01")
        try:
            tok = Tokenizer.from_file(tok_file)
        except Exception as e:  # tokenizers raises its own Exception subclasses
            raise ValueError(f"corrupt FAST tokenizer file {tok_file!r}: {e}") from e
        obj._set_tokenizer(tok)
        vocab = tok.get_vocab()
        missing = [k for k in range(obj.max_token - obj.min_token + 1) if chr(_PUA_START + k) not in vocab]
        if missing or tok.get_vocab_size() != state.get("vocab_size"):
            raise ValueError(f"FAST tokenizer {tok_file!r} does not match {cfg_file!r} "
                             f"({len(missing)} alphabet symbols missing)")
        return obj


def tokenizer_report(tok: FASTTokenizer, chunks: Any) -> dict[str, Any]:
    """Round-trip quality of ``tok`` on (held-out) raw chunks ``[N, H, D]``.

    Errors are over the valid decodes. ``rmse``, ``rmse_raw``, ``max_abs_err`` and
    ``max_abs_err_raw`` compare with the originals clipped into ``[q01, q99]`` (what the
    tokenizer can represent: the quantization error, bounded by about
    ``1 / (scale * sqrt(12))`` in normalized units); ``rmse_total`` and ``rmse_raw_total``
    compare with the unclipped originals, so values beyond the quantiles (``clip_rate`` of
    them) count too.

    Returns:
        a dict: ``rmse`` (normalized units), ``rmse_raw`` (raw units), ``rmse_per_dim``
        (normalized), ``max_abs_err`` (normalized), ``max_abs_err_raw``, ``rmse_total``,
        ``rmse_raw_total``, ``clip_rate`` (fraction of normalized values outside
        ``[-1, 1]``), ``tokens_per_chunk`` (mean), ``tokens_p95``, ``tokens_max``,
        ``valid_rate``, ``within_max_len`` (fraction whose tokens + EOS fit
        ``config.max_len``, see :meth:`FASTTokenizer.pad`), ``n_chunks``, ``vocab_size``,
        ``alphabet_size``, ``compression`` (``H * D`` values per token).

    Examples:
        >>> chunks = np.random.default_rng(0).normal(0, 0.3, (200, 8, 7))
        >>> r = tokenizer_report(FASTTokenizer().fit(chunks[:150]), chunks[150:])
        >>> r["valid_rate"], r["n_chunks"], r["rmse"] < 0.03
        (1.0, 50, True)
    """
    arr, _ = tok._check_chunks(chunks)
    n, nan = arr.shape[0], float("nan")
    ids = tok.encode(arr)
    decoded, valid = tok.decode(ids) if n else (arr.copy(), np.zeros(0, dtype=bool))
    lengths = np.array([len(s) for s in ids], dtype=np.float64)
    x, x_hat = tok.normalize(arr[valid]), tok.normalize(decoded[valid])
    x_clip = np.clip(x, -1.0, 1.0)
    err, err_total = x_hat - x_clip, x_hat - x
    err_raw = decoded[valid] - tok.denormalize(x_clip)
    err_raw_total = decoded[valid] - arr[valid]
    some = err.size > 0

    def _rms(e: np.ndarray, axis: Any = None) -> Any:
        return np.sqrt(np.mean(e**2, axis=axis)) if some else nan

    return {
        "n_chunks": int(n),
        "rmse": float(_rms(err)),
        "rmse_raw": float(_rms(err_raw)),
        "rmse_per_dim": ([float(v) for v in _rms(err, axis=(0, 1))] if some
                         else [nan] * tok.config.action_dim),
        "max_abs_err": float(np.abs(err).max()) if some else nan,
        "max_abs_err_raw": float(np.abs(err_raw).max()) if some else nan,
        "rmse_total": float(_rms(err_total)),
        "rmse_raw_total": float(_rms(err_raw_total)),
        "clip_rate": float(np.mean(np.abs(tok.normalize(arr)) > 1.0)) if n else nan,
        "tokens_per_chunk": float(lengths.mean()) if n else nan,
        "tokens_p95": float(np.percentile(lengths, 95)) if n else nan,
        "tokens_max": int(lengths.max()) if n else 0,
        "valid_rate": float(valid.mean()) if n else nan,
        "within_max_len": float(np.mean(lengths + 1 <= tok.config.max_len)) if n else nan,
        "vocab_size": tok.vocab_size,
        "alphabet_size": tok.alphabet_size,
        "compression": float(tok.config.horizon * tok.config.action_dim / lengths.mean()) if n else nan,
    }
