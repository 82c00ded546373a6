"""Round-trip quality of a fitted FAST tokenizer on held-out chunks (:func:`tokenizer_report`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .fast import FASTTokenizer

__all__ = ["tokenizer_report"]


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
        ``config.max_len``, see
        :meth:`~uniintervene_trl.tokenizers.fast.FASTTokenizer.pad`), ``n_chunks``,
        ``vocab_size``, ``alphabet_size``, ``compression`` (``H * D`` values per token).

    Examples:
        >>> from uniintervene_trl.tokenizers import FASTTokenizer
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
