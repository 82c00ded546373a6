"""A TorchRL ``LossModule`` without a value estimator whose ``in_keys`` follow ``set_keys``."""

from __future__ import annotations

from typing import Any

from tensordict import NestedKey
from torchrl.objectives import LossModule

__all__ = ["KeyedLossModule"]


class KeyedLossModule(LossModule):
    """Base of the critic and recovery losses: ``in_keys`` built lazily from :attr:`tensor_keys`.

    Subclasses implement :meth:`_set_in_keys` (set ``self._in_keys`` from ``self.tensor_keys``);
    :meth:`set_keys` (TorchRL's) calls :meth:`_forward_value_estimator_keys`, which here only
    drops the cached list, so the next read of :attr:`in_keys` rebuilds it.
    """

    _in_keys: list[NestedKey] | None = None

    def _set_in_keys(self) -> None:
        raise NotImplementedError(f"{type(self).__name__} must set self._in_keys in _set_in_keys()")

    def _forward_value_estimator_keys(self, **kwargs: Any) -> None:
        # no value estimator: only the keys read change
        self._in_keys = None

    @property
    def in_keys(self) -> list[NestedKey]:
        """The keys a batch needs."""
        if self._in_keys is None:
            self._set_in_keys()
        return self._in_keys

    @in_keys.setter
    def in_keys(self, values: list[NestedKey]) -> None:
        self._in_keys = values
