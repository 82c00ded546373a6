"""A TorchRL ``LossModule`` without a value estimator whose ``in_keys`` follow ``set_keys``."""

from __future__ import annotations

from typing import Any

from tensordict import NestedKey
from torchrl.objectives import LossModule

__all__ = ["KeyedLossModule"]


class KeyedLossModule(LossModule):
    """Base of the critic and recovery losses: ``in_keys`` built lazily from :attr:`tensor_keys`.

    Subclasses define ``_set_in_keys()`` (set ``self._in_keys`` from ``self.tensor_keys``; the
    hook TorchRL's losses use too), checked when the subclass is defined;
    :meth:`set_keys` (TorchRL's) calls :meth:`_forward_value_estimator_keys`, which here only
    drops the cached list, so the next read of :attr:`in_keys` rebuilds it.

    Examples:
        >>> class Bare(KeyedLossModule):
        ...     pass
        Traceback (most recent call last):
        TypeError: Bare must define _set_in_keys() (set self._in_keys from self.tensor_keys)
    """

    _in_keys: list[NestedKey] | None = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if not callable(getattr(cls, "_set_in_keys", None)):
            raise TypeError(f"{cls.__name__} must define _set_in_keys() (set self._in_keys from self.tensor_keys)")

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
