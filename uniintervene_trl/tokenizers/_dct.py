"""The numerics of the FAST tokenizer that need no fitted state.

The orthonormal DCT-II matrix (:func:`dct_matrix`), the cutting of an episode into action
chunks (:func:`action_chunks`) and the integer alphabet written as Private-Use-Area
characters, the strings the BPE model is trained on (:func:`_to_str`, ``_PUA_START``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["action_chunks", "dct_matrix"]

#: first code point of the integer alphabet: the Basic Multilingual Plane's Private Use Area
_PUA_START = 0xE000
#: size of that area (U+E000..U+F8FF); a larger alphabet is refused
_PUA_SIZE = 0xF8FF - 0xE000 + 1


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
