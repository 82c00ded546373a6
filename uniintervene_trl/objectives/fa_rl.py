"""The FA-RL baseline's losses: failure prediction (BCE) and chunk regression (Huber).

Paper Appendix "Baseline Implementation Details": the failure predictor is a binary
classifier of discrete failure events, the recovery policy an 8 x 7 chunk regressor trained
with a Huber loss. Both are TorchRL ``LossModule`` s whose keys follow ``set_keys``.
The networks are :mod:`uniintervene_trl.modules.fa_rl`; the training loop is
:mod:`uniintervene_trl.trainers.fa_rl`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase

from .._keys import OBSERVATION_KEY, RECOVERY_CHUNK_KEY
from ..modules.fa_rl import PREVIOUS_OBSERVATION_KEY, ChunkRegressor, FailurePredictor
from ..modules.intervention import VALUE_HISTORY_KEY
from ._keyed import KeyedLossModule

__all__ = ["ChunkRegressionLoss", "FailurePredictionLoss"]


class FailurePredictionLoss(KeyedLossModule):
    """Binary cross-entropy with logits of the failure predictor against the look-ahead failure labels.

    Returns ``loss_failure`` (the mean BCE) and the detached ``accuracy`` of ``logit >= 0``.

    Args:
        predictor: the failure predictor.
        pos_weight: the weight of positive examples (``BCEWithLogits``' ``pos_weight``;
            ``None``: 1), e.g. ``negatives / positives`` of the training split.

    Examples:
        >>> loss = FailurePredictionLoss(FailurePredictor(3, hidden=(8,)), pos_weight=2.0)
        >>> td = TensorDict({"observation": torch.randn(4, 3), "previous_observation": torch.randn(4, 3),
        ...                  "value_history": torch.rand(4, 9), "failure_label": torch.ones(4, 1, dtype=torch.bool)}, [4])
        >>> out = loss(td)
        >>> sorted(out.keys()), out["loss_failure"].requires_grad
        (['accuracy', 'loss_failure'], True)
        >>> loss.set_keys(label="y")
        >>> loss.in_keys[-1]
        'y'
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): ``o_t``. Defaults to ``"observation"``.
            previous_observation (NestedKey): ``o_{t-1}``. Defaults to ``"previous_observation"``.
            value_history (NestedKey): the normalized value window. Defaults to ``"value_history"``.
            label (NestedKey): the 0/1 failure label ``[..., 1]``. Defaults to ``"failure_label"``.
        """

        observation: NestedKey = OBSERVATION_KEY
        previous_observation: NestedKey = PREVIOUS_OBSERVATION_KEY
        value_history: NestedKey = VALUE_HISTORY_KEY
        label: NestedKey = "failure_label"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, predictor: FailurePredictor, *, pos_weight: float | None = None):
        super().__init__()
        if pos_weight is not None and pos_weight <= 0:
            raise ValueError(f"pos_weight must be > 0, got {pos_weight}")
        self.predictor = predictor
        self.register_buffer("pos_weight", None if pos_weight is None else torch.tensor([float(pos_weight)]))
        self.out_keys = ["loss_failure", "accuracy"]

    def _set_in_keys(self) -> None:
        tk = self.tensor_keys
        self._in_keys = [tk.observation, tk.previous_observation, tk.value_history, tk.label]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """The BCE loss and accuracy of a batch."""
        tk = self.tensor_keys
        logit = self.predictor(tensordict[tk.observation], tensordict[tk.previous_observation],
                               tensordict[tk.value_history])
        y = tensordict[tk.label].reshape(logit.shape).float()
        loss = F.binary_cross_entropy_with_logits(logit, y, pos_weight=self.pos_weight)
        with torch.no_grad():
            acc = ((logit >= 0).float() == y).float().mean()
        return TensorDict({"loss_failure": loss, "accuracy": acc}, [])


class ChunkRegressionLoss(KeyedLossModule):
    """Huber loss of the regressed chunk ``[..., H, A]`` against the target chunk (FA-RL's recovery policy).

    Returns ``loss_chunk`` (the mean Huber loss over the valid entries) and the detached
    ``rmse``. An optional boolean ``mask`` ``[..., H]`` drops the padded steps of chunks that
    run past an episode's end.

    Args:
        regressor: the chunk regressor.
        delta: the Huber threshold.

    Examples:
        >>> loss = ChunkRegressionLoss(ChunkRegressor(3, hidden=(8,)))
        >>> td = TensorDict({"observation": torch.randn(4, 3), "recovery_chunk": torch.zeros(4, 8, 7)}, [4])
        >>> out = loss(td)
        >>> sorted(out.keys()), out["loss_chunk"].requires_grad
        (['loss_chunk', 'rmse'], True)
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        Attributes:
            observation (NestedKey): ``o_t``. Defaults to ``"observation"``.
            chunk (NestedKey): the target chunk ``[..., H, A]``. Defaults to ``"recovery_chunk"``.
            mask (NestedKey): the optional valid-step mask ``[..., H]`` bool. Defaults to
                ``"chunk_mask"`` (all valid when absent).
        """

        observation: NestedKey = OBSERVATION_KEY
        chunk: NestedKey = RECOVERY_CHUNK_KEY
        mask: NestedKey = "chunk_mask"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, regressor: ChunkRegressor, *, delta: float = 1.0):
        super().__init__()
        if delta <= 0:
            raise ValueError(f"delta must be > 0, got {delta}")
        self.regressor = regressor
        self.delta = float(delta)
        self.out_keys = ["loss_chunk", "rmse"]

    def _set_in_keys(self) -> None:
        tk = self.tensor_keys
        self._in_keys = [tk.observation, tk.chunk]

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """The Huber loss and RMSE of a batch."""
        tk = self.tensor_keys
        pred = self.regressor(tensordict[tk.observation])
        target = tensordict[tk.chunk].to(pred)
        mask = tensordict.get(tk.mask, None)
        w = (torch.ones(pred.shape[:-1], device=pred.device) if mask is None
             else mask.reshape(pred.shape[:-1]).to(pred))
        w = w.unsqueeze(-1).expand_as(pred)
        count = w.sum().clamp_min(1.0)
        huber = F.huber_loss(pred, target, reduction="none", delta=self.delta)
        loss = (huber * w).sum() / count
        with torch.no_grad():
            rmse = (((pred - target) ** 2 * w).sum() / count).sqrt()
        return TensorDict({"loss_chunk": loss, "rmse": rmse}, [])
