"""The intervention module I_psi: future-conditioned twin Q, value-history risk and trigger heads.

One shared hidden state ``h_t = f(o_t, l, a_t)`` (Appendix "Backbone and Shared Hidden
State"; a LayerNorm MLP over the state vector and the action, or a small CNN per camera in
pixel modes, instead of the paper's Qwen3-VL) feeds every head:

* the future head (a two-layer MLP expanding to ``4x`` the hidden width) predicts the
  next-step latent ``z_hat_{t+1}`` (Eq. 3, ``future_latent``);
* the twin value head maps ``z_hat`` to ``(q1, q2)`` and ``q_hat = min(q1, q2)`` (Eq. 4,
  ``q_future``; ``q_heads`` holds both);
* the auxiliary current-value head regresses ``V(o_t)`` from ``h_t`` (``value_aux``);
* the value-history encoder embeds ``V_{t-K..t}`` and its one-step differences into 32
  dims (Eq. 6); the risk head reads ``(z_hat, history)`` and regresses ``R_t`` of Eq. (5)
  (``risk``, the raw ``R_hat``);
* the trigger head reads the latent and the DETACHED value ``q_hat`` (Appendix "Twin Value
  Head and Auxiliary Heads": the trigger loss cannot corrupt value calibration) and gives
  the trigger logit (``trigger_logit``) and probability (``trigger_score``).

The online intervention score ``s_int`` (``intervention_score``) is a documented choice,
:attr:`InterventionConfig.score`: ``"risk"`` gives ``sigmoid(R_hat)`` (Eq. 5's text),
``"trigger"`` the trigger head's probability; ``recipes/train_intervention.py`` measures both
and keeps the better one on validation F1.

Ablation switches (Table 2), flags of :class:`InterventionConfig`, not copies:

* ``future=False``: no future head; the Q, risk and trigger heads read ``h_t``;
* ``value=False``: no Q head and no auxiliary value head; the trigger reads no value;
* ``tvr=False``: no history encoder; the risk and trigger heads read the instantaneous
  proxy value ``V_t`` (the last entry of ``value_history``) instead of its embedding.

Inputs read by the TensorDict module (:func:`make_intervention_module`): the observation
keys of the obs mode (``observation``; or ``pixels_scene``, ``pixels_wrist``,
``observation``), optionally an instruction embedding, the action and ``value_history``
(``[..., K + 1]`` raw proxy values ``V_{t-K..t}``,
:func:`uniintervene_trl.data.labels.value_history`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import torch
from tensordict import NestedKey
from tensordict.nn import TensorDictModule
from torch import nn

from .._keys import ACTION_KEY, INSTRUCTION_KEY, NUM_CAMERAS, OBS_MODES, ObsMode, obs_keys
from ._artifacts import CONFIG_FILE, WEIGHTS_FILE, ArtifactMessages, load_artifact, save_artifact  # noqa: F401 (file names kept importable here)
from .encoders import PixelStateEncoder, mlp

__all__ = [
    "INTERVENTION_OUT_KEYS",
    "InterventionConfig",
    "InterventionNet",
    "ScoreKind",
    "VALUE_HISTORY_KEY",
    "default_in_keys",
    "load_intervention",
    "make_intervention_module",
    "save_intervention",
]

ScoreKind = Literal["risk", "trigger"]
#: the value-history window key (``[..., K + 1]`` proxy values ``V_{t-K..t}``)
VALUE_HISTORY_KEY: NestedKey = "value_history"

#: default output keys of the module, by role (override with ``out_keys`` of
#: :func:`make_intervention_module`)
INTERVENTION_OUT_KEYS: dict[str, NestedKey] = {
    "future": "future_latent",
    "q": "q_future",
    "q_heads": "q_heads",
    "value_aux": "value_aux",
    "risk": "risk",
    "trigger_logit": "trigger_logit",
    "trigger_score": "trigger_score",
    "score": "intervention_score",
}

_FORMAT = "uniintervene_trl.intervention/1"
_MESSAGES = ArtifactMessages(
    missing="intervention artifact {path!r} lacks {file}",
    bad_config="corrupt intervention artifact {path!r}: bad {file} ({error})",
    bad_weights="corrupt intervention artifact {path!r}: unreadable {file} ({error})",
    mismatch="corrupt intervention artifact {path!r}: weights do not match the config ({error})",
)


@dataclass(frozen=True)
class InterventionConfig:
    """Architecture of the intervention module (Appendix "Future-conditioned Action-Value Estimation").

    Args:
        state_dim: state-vector dimension (``observation``).
        action_dim: action dimension.
        obs_mode: ``"state"`` (MLP backbone) or a pixel mode (one small CNN per camera,
            :class:`~uniintervene_trl.modules.encoders.PixelStateEncoder`, then the MLP).
        hidden: widths of the backbone MLP; ``h_t`` has ``hidden[-1]`` features.
        latent_dim: dimension of the predicted future latent ``z_hat`` (must equal the
            ``out_features`` of the frozen target encoder, e.g. the proxy value's encoder).
        future_expansion: the future head's hidden width is ``future_expansion * hidden[-1]``
            (the paper's ``4x``).
        head_hidden: hidden width of the Q, value, risk and trigger heads (one layer each).
        history_len: ``K``, the value history holds ``K + 1`` values (Eq. 6: ``K = 8``).
        history_dim: embedding size of the value-history encoder (32).
        history_hidden: hidden width of the value-history encoder.
        history_diff_scale: the one-step differences enter the history encoder multiplied by
            this factor. The mining rules separate flat from rising windows at changes of
            ~0.01 per step on a ``[0, 1]`` value (:class:`~uniintervene_trl.data.labels.MiningConfig`);
            scaled by 50 those differences are of order one, like the values, instead of
            vanishing next to them at the encoder's input.
        instruction_dim: size of an instruction embedding concatenated to the backbone input
            (0: none).
        image_size: camera resolution in pixel modes.
        future: ablation switch; ``False`` drops the future head (heads read ``h_t``).
        value: ablation switch; ``False`` drops the Q and auxiliary value heads.
        tvr: ablation switch; ``False`` drops the history encoder (heads read ``V_t``).
        score: the online score ``intervention_score``: ``"risk"`` = ``sigmoid(R_hat)``
            (Eq. 5), ``"trigger"`` = the trigger head's probability.
        encoder: observation encoder before the backbone MLP: ``"default"`` (the state
            vector as is, or :class:`~uniintervene_trl.modules.encoders.PixelStateEncoder` in
            pixel modes) or a registry name (``"mlp"``, ``"cnn"``, ``"qwen3_vl"``,
            ``"siglip_gemma"``; :func:`~uniintervene_trl.modules.backbones.make_obs_encoder`).
            Written by :meth:`to_dict` only when not ``"default"``, so older configs load.
        encoder_kwargs: the registry encoder's arguments (JSON form: configs as dicts).

    Examples:
        >>> InterventionConfig(state_dim=20).future_hidden
        1024
    """

    state_dim: int
    action_dim: int = 7
    obs_mode: ObsMode = "state"
    hidden: tuple[int, ...] = (256, 256)
    latent_dim: int = 128
    future_expansion: int = 4
    head_hidden: int = 256
    history_len: int = 8
    history_dim: int = 32
    history_hidden: int = 256
    history_diff_scale: float = 50.0
    instruction_dim: int = 0
    image_size: int = 128
    future: bool = True
    value: bool = True
    tvr: bool = True
    score: ScoreKind = "trigger"
    encoder: str = "default"
    encoder_kwargs: dict[str, Any] | None = None

    def __post_init__(self):
        object.__setattr__(self, "hidden", tuple(int(h) for h in self.hidden))
        if self.encoder_kwargs is not None:
            from .backbones import encoder_kwargs_to_json  # never imports transformers

            object.__setattr__(self, "encoder_kwargs", encoder_kwargs_to_json(self.encoder_kwargs))
        if not self.hidden:
            raise ValueError("InterventionConfig.hidden needs at least one width")
        if self.obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {self.obs_mode!r}")
        if self.score not in ("risk", "trigger"):
            raise ValueError(f"InterventionConfig.score must be 'risk' or 'trigger', got {self.score!r}")
        if self.history_len < 1:
            raise ValueError(f"InterventionConfig.history_len must be >= 1, got {self.history_len}")

    @property
    def future_hidden(self) -> int:
        """Hidden width of the future head."""
        return self.future_expansion * self.hidden[-1]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form (inverse: ``InterventionConfig(**d)``)."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        if self.encoder == "default" and self.encoder_kwargs is None:  # the format of older artifacts
            del d["encoder"], d["encoder_kwargs"]
        return d


class InterventionNet(nn.Module):
    """The intervention module's network: backbone, future, twin-Q, value, history, risk, trigger heads.

    ``forward(*obs, [instruction,] action, value_history)`` returns a dict of the outputs
    present in the configuration, by role (keys of :data:`INTERVENTION_OUT_KEYS`).

    State inputs are standardized with the buffers ``obs_loc`` / ``obs_scale`` (identity
    until :meth:`set_normalization`; saved with the weights).

    Args:
        config: the architecture (:class:`InterventionConfig`).

    Examples:
        >>> net = InterventionNet(InterventionConfig(state_dim=6, hidden=(32,), latent_dim=8, head_hidden=16))
        >>> out = net(torch.zeros(3, 6), torch.zeros(3, 7), torch.zeros(3, 9))
        >>> sorted(out), out["q"].shape, out["future"].shape
        (['future', 'q', 'q_heads', 'risk', 'score', 'trigger_logit', 'trigger_score', 'value_aux'], torch.Size([3, 1]), torch.Size([3, 8]))
    """

    def __init__(self, config: InterventionConfig):
        super().__init__()
        self.config = c = config
        self.register_buffer("obs_loc", torch.zeros(c.state_dim))
        self.register_buffer("obs_scale", torch.ones(c.state_dim))
        self._encoder_inputs: list[int] | None = None
        if c.encoder != "default":
            from .backbones import make_obs_encoder  # imports transformers only for its backbones

            self.obs_encoder = make_obs_encoder(c.encoder, c.obs_mode, c.state_dim, image_size=c.image_size,
                                                **dict(c.encoder_kwargs or {}))
            self._encoder_inputs = [obs_keys(c.obs_mode).index(k) for k in self.obs_encoder.in_keys]
            obs_features = self.obs_encoder.out_features
        elif c.obs_mode == "state":
            self.obs_encoder: nn.Module | None = None
            obs_features = c.state_dim
        else:
            self.obs_encoder = PixelStateEncoder(NUM_CAMERAS, c.state_dim, image_size=c.image_size)
            obs_features = self.obs_encoder.out_features
        in_features = obs_features + c.instruction_dim + c.action_dim
        self.backbone = mlp(in_features, c.hidden[:-1], c.hidden[-1], final_activation=True)
        h_dim = c.hidden[-1]
        # future head: expand to 4x, project to the latent (Appendix "Latent Future Prediction")
        self.future_head = mlp(h_dim, (c.future_hidden,), c.latent_dim) if c.future else None
        z_dim = c.latent_dim if c.future else h_dim
        self.q_heads = nn.ModuleList(mlp(z_dim, (c.head_hidden,), 1) for _ in range(2)) if c.value else None
        self.value_head = mlp(h_dim, (c.head_hidden,), 1) if c.value else None
        K = c.history_len
        # V_{t-K..t} (K + 1 values) and its K one-step differences -> history_dim (Eq. 6)
        self.history_encoder = (
            mlp(2 * K + 1, (c.history_hidden,), c.history_dim, final_activation=True) if c.tvr else None
        )
        trend_dim = c.history_dim if c.tvr else 1
        self.risk_head = mlp(z_dim + trend_dim, (c.head_hidden,), 1)
        self.trigger_head = mlp(z_dim + (1 if c.value else 0) + trend_dim, (c.head_hidden,), 1)

    @property
    def num_obs_inputs(self) -> int:
        """Number of observation tensors ``forward`` takes first."""
        return 1 if self.config.obs_mode == "state" else NUM_CAMERAS + 1

    @torch.no_grad()
    def set_normalization(self, loc: torch.Tensor, scale: torch.Tensor, min_scale: float = 1e-3) -> None:
        """Set the state standardization ``(x - loc) / max(scale, min_scale)``.

        Examples:
            >>> net = InterventionNet(InterventionConfig(state_dim=2, hidden=(8,), latent_dim=4, head_hidden=4))
            >>> net.set_normalization(torch.tensor([1.0, 2.0]), torch.tensor([2.0, 0.0]))
            >>> net.obs_scale.tolist()
            [2.0, 0.0010000000474974513]
        """
        self.obs_loc.copy_(loc.reshape(-1).to(self.obs_loc))
        self.obs_scale.copy_(scale.reshape(-1).to(self.obs_scale).clamp_min(min_scale))

    def hidden_state(self, *inputs: torch.Tensor) -> torch.Tensor:
        """``h_t = f(o_t, [l,] a_t)`` from ``(*obs, [instruction,] action)``."""
        n = self.num_obs_inputs
        obs, rest = inputs[:n], inputs[n:]
        state = (obs[-1] - self.obs_loc) / self.obs_scale
        if self._encoder_inputs is not None:
            full = [*obs[:-1], state]
            feats = self.obs_encoder(*(full[i] for i in self._encoder_inputs))
        else:
            feats = state if self.obs_encoder is None else self.obs_encoder(*obs[:-1], state)
        return self.backbone(torch.cat([feats, *rest], -1))

    def encode_history(self, value_history: torch.Tensor) -> torch.Tensor:
        """The trend input of the risk / trigger heads: the history embedding, or ``V_t`` (``tvr=False``)."""
        if self.history_encoder is None:
            return value_history[..., -1:]
        diffs = value_history.diff(dim=-1) * self.config.history_diff_scale
        return self.history_encoder(torch.cat([value_history, diffs], -1))

    def forward(self, *inputs: torch.Tensor) -> dict[str, torch.Tensor]:
        *head, value_history = inputs
        if value_history.shape[-1] != self.config.history_len + 1:
            raise ValueError(
                f"value_history has {value_history.shape[-1]} entries, expected K + 1 = {self.config.history_len + 1}")
        h = self.hidden_state(*head)
        out: dict[str, torch.Tensor] = {}
        if self.future_head is not None:
            z = out["future"] = self.future_head(h)
        else:
            z = h
        trend = self.encode_history(value_history)
        trigger_in = [z]
        if self.q_heads is not None and self.value_head is not None:
            qs = torch.cat([q(z) for q in self.q_heads], -1)
            out["q_heads"] = qs
            out["q"] = qs.amin(-1, keepdim=True)
            out["value_aux"] = self.value_head(h)
            trigger_in.append(out["q"].detach())  # the trigger loss never reaches the value path
        out["risk"] = self.risk_head(torch.cat([z, trend], -1))
        out["trigger_logit"] = self.trigger_head(torch.cat([*trigger_in, trend], -1))
        out["trigger_score"] = torch.sigmoid(out["trigger_logit"])
        out["score"] = torch.sigmoid(out["risk"]) if self.config.score == "risk" else out["trigger_score"]
        return out


class _Outputs(nn.Module):
    """Turns :class:`InterventionNet`'s dict into the tuple a TensorDictModule writes."""

    def __init__(self, net: InterventionNet, roles: Sequence[str]):
        super().__init__()
        self.net = net
        self.roles = list(roles)

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.net(*inputs)
        return tuple(out[r] for r in self.roles)


def _output_roles(config: InterventionConfig) -> list[str]:
    roles = []
    if config.future:
        roles.append("future")
    if config.value:
        roles += ["q", "q_heads", "value_aux"]
    return roles + ["risk", "trigger_logit", "trigger_score", "score"]


def default_in_keys(config: InterventionConfig, *, action_key: NestedKey = ACTION_KEY,
                    history_key: NestedKey = VALUE_HISTORY_KEY,
                    instruction_key: NestedKey = INSTRUCTION_KEY) -> list[NestedKey]:
    """The keys the module reads by default: observation keys, [instruction,] action, history.

    Examples:
        >>> default_in_keys(InterventionConfig(state_dim=3, instruction_dim=4))
        ['observation', 'instruction_embedding', 'action', 'value_history']
    """
    keys: list[NestedKey] = obs_keys(config.obs_mode)
    if config.instruction_dim:
        keys.append(instruction_key)
    return keys + [action_key, history_key]


def make_intervention_module(
    net: InterventionNet,
    in_keys: Sequence[NestedKey] | None = None,
    out_keys: Mapping[str, NestedKey] | None = None,
) -> TensorDictModule:
    """Wrap an :class:`InterventionNet` as a TensorDictModule with configurable keys.

    Args:
        net: the network.
        in_keys: the inputs in ``forward`` order (default :func:`default_in_keys`:
            observation keys, ``instruction_embedding`` if the net takes one, ``action``,
            ``value_history``).
        out_keys: overrides of :data:`INTERVENTION_OUT_KEYS` by role; only the outputs the
            configuration has are written.

    Examples:
        >>> from tensordict import TensorDict
        >>> net = InterventionNet(InterventionConfig(state_dim=6, hidden=(32,), latent_dim=8, head_hidden=16,
        ...                                          value=False))
        >>> td = TensorDict({"observation": torch.zeros(2, 6), "action": torch.zeros(2, 7),
        ...                  "value_history": torch.zeros(2, 9)}, [2])
        >>> "q_future" in make_intervention_module(net)(td).keys(), td["intervention_score"].shape
        (False, torch.Size([2, 1]))
    """
    keys = {**INTERVENTION_OUT_KEYS, **(out_keys or {})}
    roles = _output_roles(net.config)
    return TensorDictModule(
        _Outputs(net, roles),
        in_keys=list(in_keys) if in_keys is not None else default_in_keys(net.config),
        out_keys=[keys[r] for r in roles],
    )


# ------------------------------------------------------------------------------ artifacts
def save_intervention(net: InterventionNet, path: str, extra: Mapping[str, Any] | None = None) -> str:
    """Save an intervention module as a folder (``weights.pt`` + ``config.json``), atomically.

    The state dict (with the normalization buffers) goes to ``weights.pt``; the
    architecture and ``extra`` (JSON-serializable: training config, metrics, chosen score)
    to ``config.json``. The folder is written next to ``path`` and renamed into place, so a
    crash never leaves a half-written artifact.

    Args:
        net: the network.
        path: the artifact folder (replaced if it exists).
        extra: more JSON entries stored under ``"extra"``.

    Returns:
        ``path``.

    Examples:
        >>> import os, tempfile
        >>> net = InterventionNet(InterventionConfig(state_dim=3, hidden=(8,), latent_dim=4, head_hidden=4))
        >>> d = save_intervention(net, os.path.join(tempfile.mkdtemp(), "critic"), {"note": "x"})
        >>> loaded, extra = load_intervention(d)
        >>> extra["note"], loaded.config == net.config
        ('x', True)
    """
    meta = {"format": _FORMAT, "config": net.config.to_dict(), "extra": dict(extra or {})}
    return save_artifact(path, net.state_dict(), meta, json_default=None)


def load_intervention(path: str, map_location: str | torch.device = "cpu") -> tuple[InterventionNet, dict]:
    """Load an artifact written by :func:`save_intervention` (``weights_only=True``).

    Raises:
        FileNotFoundError: ``path`` or one of its files is missing.
        ValueError: the artifact is corrupt (unreadable config or weights, another format
            tag, or weights that do not match the stored architecture).

    Returns:
        ``(net, extra)``, the net in eval mode.
    """
    net, meta = load_artifact(path, _FORMAT, lambda meta: InterventionNet(InterventionConfig(**meta["config"])),
                              messages=_MESSAGES, map_location=map_location)
    return net.eval(), dict(meta.get("extra", {}))

