"""Array helpers of the label modules: time-last checks and numpy / torch round trips."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

__all__ = ["Array", "as_1d_numpy", "check_time_last", "like"]

#: a value array: numpy or torch, time on the last dimension
Array = TypeVar("Array", np.ndarray, torch.Tensor)


def check_time_last(values, name: str = "values") -> None:
    if values.ndim == 0:
        raise ValueError(f"{name} must have a time dimension, got a scalar")
    if values.ndim >= 2 and values.shape[-1] == 1:
        raise ValueError(
            f"{name} has shape {tuple(values.shape)}: time is the LAST dimension; "
            "pass values[..., 0] for an episode-log column [T, 1]"
        )


def as_1d_numpy(values, name: str) -> np.ndarray:
    arr = values.detach().cpu().numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
    if arr.ndim == 2 and arr.shape[-1] == 1:
        arr = arr[:, 0]
    if arr.ndim != 1:
        raise ValueError(f"{name} must be one episode, shape [T] or [T, 1]; got {arr.shape}")
    return arr


def like(result: np.ndarray, template) -> np.ndarray | torch.Tensor:
    """``result`` as the array kind of ``template`` (torch tensors keep their device)."""
    if isinstance(template, torch.Tensor):
        return torch.as_tensor(result, device=template.device)
    return result
