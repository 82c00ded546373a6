"""The FA-RL baseline's networks: a failure predictor and a chunk regressor (paper Appendix "Baseline Implementation Details").

Failure-aware RL (FA-RL, `arXiv:2601.07821 <https://arxiv.org/abs/2601.07821>`_, adapted as in
the paper's appendix) pairs a learned failure predictor with a regression recovery policy:

* :class:`FailurePredictor`: ``p(failure within the look-ahead | o_{t-1}, o_t, V_{t-K..t})``.
  State mode: an MLP over the standardized ``[o_{t-1}, o_t]`` concatenated with the value
  window (``K + 1`` running-min-max normalized proxy values) projected to 32-D by a linear
  layer. The paper's predictor is a ResNet-18 over two cameras x two frames at 224 x 224;
  pixel modes are **not implemented** (``obs_mode`` other than ``"state"`` raises
  ``ValueError``; ``transformers`` is not required by this module).
* :class:`ChunkRegressor`: ``o_t -> [H, A]`` action chunk (paper: EfficientNet-B0, H = 8,
  A = 7, Huber loss), squashed to ``[-1, 1]`` with ``tanh``. State mode only, as above.

:func:`make_fa_rl_modules` wraps both as TensorDict modules with the keys
:class:`~uniintervene_trl.transforms.AgenticIntervention` uses (``previous_observation_key=
"previous_observation"``): the predictor reads ``observation``, ``previous_observation`` and
``value_history`` and writes ``failure_logit`` and ``intervention_score`` (``[B, 1]``); the
regressor reads ``observation`` and writes ``recovery_chunk`` (``[B, H, A]`` float32).
:func:`save_fa_rl` / :func:`load_fa_rl` write and read the artifact folder (``predictor/`` and
``recovery/``, each a :mod:`~uniintervene_trl.modules._artifacts` folder).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from .._keys import OBSERVATION_KEY, RECOVERY_CHUNK_KEY
from ._artifacts import ArtifactMessages, load_artifact, save_artifact
from .intervention import VALUE_HISTORY_KEY

__all__ = [
    "FAILURE_LOGIT_KEY",
    "PREVIOUS_OBSERVATION_KEY",
    "ChunkRegressor",
    "FailurePredictor",
    "load_fa_rl",
    "load_fa_rl_networks",
    "make_fa_rl_modules",
    "save_fa_rl",
]

#: the previous observation ``o_{t-1}`` (``o_0`` at reset) the predictor reads
PREVIOUS_OBSERVATION_KEY = "previous_observation"
#: the predictor's logit, ``[B, 1]``
FAILURE_LOGIT_KEY = "failure_logit"
_SCORE_KEY = "intervention_score"
_PRED_FORMAT = "uniintervene_trl/fa_rl_predictor/1"
_REC_FORMAT = "uniintervene_trl/fa_rl_recovery/1"
_PRED_MESSAGES = ArtifactMessages.named("FA-RL failure-predictor")
_REC_MESSAGES = ArtifactMessages.named("FA-RL recovery-regressor")


def _check_mode(obs_mode: str) -> None:
    if obs_mode != "state":
        raise ValueError(f"FA-RL supports obs_mode='state' only (got obs_mode={obs_mode!r}): the paper's "
                         "ResNet-18 / EfficientNet-B0 pixel backbones are not implemented")


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers += [nn.LayerNorm(sizes[i + 1]), nn.SiLU()]
    return nn.Sequential(*layers)


class _Standardize(nn.Module):
    """``(x - mean) / std`` with buffers fitted on the training split (:meth:`fit`)."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor, min_std: float = 1e-3) -> None:
        x = x.reshape(-1, self.mean.numel()).to(self.mean)
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0, unbiased=False).clamp_min(min_std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


class FailurePredictor(nn.Module):
    """FA-RL's failure predictor (state mode): an MLP over ``[o_{t-1}, o_t]`` and the projected value window.

    ``logit = MLP([norm(o_{t-1}), norm(o_t), Linear_{K+1 -> 32}(V_{t-K..t})])``; the
    observation standardization (:meth:`fit_normalization`) is fitted on the training split.

    Args:
        obs_dim: the state-vector size.
        history_len: ``K``; the value window holds ``K + 1`` values (online: 8 -> 9).
        value_dim: the value window's projection size (paper: 32).
        hidden: the MLP's hidden sizes.
        obs_mode: ``"state"`` only (other modes raise ``ValueError``).

    Examples:
        >>> net = FailurePredictor(5, hidden=(16,))
        >>> net(torch.zeros(2, 5), torch.zeros(2, 5), torch.zeros(2, 9)).shape
        torch.Size([2, 1])
    """

    def __init__(self, obs_dim: int, history_len: int = 8, value_dim: int = 32,
                 hidden: Sequence[int] = (256, 256), obs_mode: str = "state"):
        super().__init__()
        _check_mode(obs_mode)
        self.hparams = {"obs_dim": int(obs_dim), "history_len": int(history_len), "value_dim": int(value_dim),
                        "hidden": [int(h) for h in hidden], "obs_mode": obs_mode}
        self.norm = _Standardize(obs_dim)
        self.value_proj = nn.Linear(history_len + 1, value_dim)
        self.mlp = _mlp([2 * obs_dim + value_dim, *hidden, 1])

    def fit_normalization(self, observations: torch.Tensor) -> None:
        """Fit the observation standardization on (training) observations ``[N, obs_dim]``."""
        self.norm.fit(observations)

    def forward(self, observation: torch.Tensor, previous_observation: torch.Tensor,
                value_history: torch.Tensor) -> torch.Tensor:
        """The failure logit ``[B, 1]``."""
        x = torch.cat([self.norm(previous_observation.float()), self.norm(observation.float()),
                       self.value_proj(value_history.float())], -1)
        return self.mlp(x)

    def score(self, observation: torch.Tensor, previous_observation: torch.Tensor,
              value_history: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logit, sigmoid(logit))``, both ``[B, 1]``."""
        logit = self(observation, previous_observation, value_history)
        return logit, torch.sigmoid(logit)


class ChunkRegressor(nn.Module):
    """FA-RL's recovery policy (state mode): an MLP ``o_t -> [H, A]`` action chunk in ``[-1, 1]`` (tanh).

    Args:
        obs_dim: the state-vector size.
        chunk_size: ``H`` (paper: 8).
        action_dim: ``A`` (paper: 7).
        hidden: the MLP's hidden sizes.
        obs_mode: ``"state"`` only (other modes raise ``ValueError``).

    Examples:
        >>> ChunkRegressor(5, hidden=(16,))(torch.zeros(1, 5)).shape
        torch.Size([1, 8, 7])
    """

    def __init__(self, obs_dim: int, chunk_size: int = 8, action_dim: int = 7,
                 hidden: Sequence[int] = (256, 256), obs_mode: str = "state"):
        super().__init__()
        _check_mode(obs_mode)
        self.hparams = {"obs_dim": int(obs_dim), "chunk_size": int(chunk_size), "action_dim": int(action_dim),
                        "hidden": [int(h) for h in hidden], "obs_mode": obs_mode}
        self.chunk_size, self.action_dim = int(chunk_size), int(action_dim)
        self.norm = _Standardize(obs_dim)
        self.mlp = _mlp([obs_dim, *hidden, chunk_size * action_dim])

    def fit_normalization(self, observations: torch.Tensor) -> None:
        """Fit the observation standardization on (training) observations ``[N, obs_dim]``."""
        self.norm.fit(observations)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        """The chunk ``[B, H, A]`` float32 in ``[-1, 1]``."""
        out = torch.tanh(self.mlp(self.norm(observation.float())))
        return out.reshape(*observation.shape[:-1], self.chunk_size, self.action_dim)


class _Score(nn.Module):
    def __init__(self, net: FailurePredictor):
        super().__init__()
        self.net = net

    def forward(self, observation, previous_observation, value_history):
        return self.net.score(observation, previous_observation, value_history)


def make_fa_rl_modules(predictor: FailurePredictor, recovery: ChunkRegressor
                       ) -> tuple[TensorDictModule, TensorDictModule]:
    """The TensorDict modules :class:`~uniintervene_trl.transforms.AgenticIntervention` runs (see the module docstring).

    Examples:
        >>> from tensordict import TensorDict
        >>> p, r = make_fa_rl_modules(FailurePredictor(3, hidden=(8,)), ChunkRegressor(3, hidden=(8,)))
        >>> td = TensorDict({"observation": torch.zeros(1, 3), "previous_observation": torch.zeros(1, 3),
        ...                  "value_history": torch.zeros(1, 9)}, [1])
        >>> p(td)["intervention_score"].shape, r(td)["recovery_chunk"].shape
        (torch.Size([1, 1]), torch.Size([1, 8, 7]))
    """
    pred = TensorDictModule(_Score(predictor), [OBSERVATION_KEY, PREVIOUS_OBSERVATION_KEY, VALUE_HISTORY_KEY],
                            [FAILURE_LOGIT_KEY, _SCORE_KEY])
    rec = TensorDictModule(recovery, [OBSERVATION_KEY], [RECOVERY_CHUNK_KEY])
    return pred, rec


def save_fa_rl(path: str | os.PathLike, predictor: FailurePredictor, recovery: ChunkRegressor,
               config: Mapping[str, Any] | None = None) -> str:
    """Write the FA-RL artifact folder (``predictor/`` and ``recovery/``, each written atomically).

    Args:
        path: the folder (e.g. ``runs/fa_rl/<Task>``).
        predictor: the failure predictor.
        recovery: the chunk regressor.
        config: JSON metadata stored in both configs (key ``"model"`` is reserved).

    Returns:
        the absolute folder path.

    Examples:
        >>> import tempfile
        >>> p = save_fa_rl(tempfile.mkdtemp() + "/fa", FailurePredictor(3, hidden=(8,)), ChunkRegressor(3, hidden=(8,)))
        >>> pred, rec = load_fa_rl(p)
        >>> rec.out_keys
        ['recovery_chunk']
    """
    meta = dict(config or {})
    if "model" in meta:
        raise ValueError("config key 'model' is reserved for the constructor arguments")
    path = os.path.abspath(os.fspath(path))
    os.makedirs(path, exist_ok=True)
    save_artifact(os.path.join(path, "predictor"), predictor.state_dict(),
                  {**meta, "format": _PRED_FORMAT, "model": dict(predictor.hparams)})
    save_artifact(os.path.join(path, "recovery"), recovery.state_dict(),
                  {**meta, "format": _REC_FORMAT, "model": dict(recovery.hparams)})
    return path


def load_fa_rl_networks(path: str | os.PathLike, map_location: str | torch.device = "cpu"
                        ) -> tuple[FailurePredictor, ChunkRegressor, dict]:
    """The raw networks (eval mode) and the predictor's stored config of a :func:`save_fa_rl` folder."""
    path = os.fspath(path)
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no FA-RL artifact at {path} (run recipes/train_fa_rl.py)")
    pred, meta = load_artifact(os.path.join(path, "predictor"), _PRED_FORMAT,
                               lambda m: FailurePredictor(**m["model"]), messages=_PRED_MESSAGES,
                               map_location=map_location)
    rec, _ = load_artifact(os.path.join(path, "recovery"), _REC_FORMAT,
                           lambda m: ChunkRegressor(**m["model"]), messages=_REC_MESSAGES,
                           map_location=map_location)
    return pred.eval(), rec.eval(), meta


def load_fa_rl(path: str | os.PathLike, map_location: str | torch.device = "cpu"
               ) -> tuple[TensorDictModule, TensorDictModule]:
    """Load a :func:`save_fa_rl` folder as ``(predictor, recovery)`` TensorDict modules (eval mode).

    Raises:
        FileNotFoundError: the folder or a file of it is missing (the message names the path).
        ValueError: an artifact is corrupt.

    Examples:
        >>> load_fa_rl("/nonexistent/fa_rl")
        Traceback (most recent call last):
        ...
        FileNotFoundError: no FA-RL artifact at /nonexistent/fa_rl (run recipes/train_fa_rl.py)
    """
    pred, rec, _ = load_fa_rl_networks(path, map_location)
    return make_fa_rl_modules(pred, rec)
