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
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, fields
from typing import Any

import numpy as np
from tokenizers import Tokenizer, models, trainers

from .._utils import atomic_dir
from ._dct import _PUA_SIZE, _PUA_START, _to_str, action_chunks, dct_matrix
from .config import _FORMAT, _FORMAT_VERSION, CONFIG_FILE, FALLBACKS, TOKENIZER_FILE, FASTConfig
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

logger = logging.getLogger(__name__)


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
        self._token_lengths = np.zeros(0, dtype=np.int64)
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
        self._token_lengths = np.array([len(s) for s in id_to_str], dtype=np.int64)

    @property
    def token_lengths(self) -> np.ndarray:
        """Coefficients each token id decodes to, ``[vocab_size]`` int64 (its merged string's length).

        The table a decoder needs to emit exactly ``H * D`` coefficients (valid by construction,
        :class:`~uniintervene_trl.modules.recovery_tokens.CoefficientBudget`); built at :meth:`fit`,
        saved with the tokenizer and checked against the BPE model at :meth:`load`.

        Examples:
            >>> tok = FASTTokenizer().fit(np.random.default_rng(0).normal(0, 0.3, (100, 8, 7)))
            >>> lengths = tok.token_lengths
            >>> lengths.shape == (tok.vocab_size,), int(lengths.min()), int(lengths[tok.encode(np.zeros((8, 7)))[0]].sum())
            (True, 1, 56)
        """
        self._tokenizer()
        return self._token_lengths.copy()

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
            "token_lengths": self._token_lengths.tolist(),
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
        stored = state.get("token_lengths")  # absent in files written before the table existed
        if stored is not None and list(stored) != obj._token_lengths.tolist():
            raise ValueError(f"FAST tokenizer {tok_file!r} does not match {cfg_file!r}: its tokens' coefficient "
                             "counts differ from the stored token_lengths")
        return obj
