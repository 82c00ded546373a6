"""The proxy value function V(o, l) = min(V1, V2) of Appendix "Proxy Value Function".

The paper stitches a frozen SigLIP tower, an MLP projector and Gemma-3-270M; no such weights
can be downloaded here, so the observation encoder is pluggable and small (documented
substitution): a LayerNorm MLP on the (standardized) state vector by default, or one small CNN
per camera plus a proprio MLP (:class:`~uniintervene_trl.modules.encoders.PixelStateEncoder`)
in the pixel modes, followed by a projection to a ``latent_dim`` latent that the twin value
heads read. ``encoder=`` picks another observation encoder from the registry
(:func:`~uniintervene_trl.modules.backbones.make_encoder`: ``"mlp"``, ``"cnn"``,
``"qwen3_vl"``, ``"siglip_gemma"``); ``"default"`` (the default) is the encoder above,
unchanged, and artifacts saved without the field load as before. The intervention module re-uses :attr:`ProxyValue.encoder` as its frozen target
encoder of the future head.

Instruction conditioning concatenates an instruction embedding to the encoder input. With no
language model available, :class:`InstructionEmbedding` is a parameter-free, deterministic
hashed bag-of-words embedding (each lower-cased word seeds a fixed random Gaussian vector; the
words' vectors are averaged and L2-normalized), identical across processes and machines.

Artifacts (:func:`save_proxy_value` / :func:`load_proxy_value`) are folders with
``weights.pt`` (the state dict, loaded with ``weights_only=True``) and ``config.json`` (the
constructor arguments under ``"model"`` plus the caller's training config), written and read by
the shared :mod:`~uniintervene_trl.modules._artifacts` helpers.
"""

from __future__ import annotations

import os
import re
import zlib
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import torch
from tensordict import NestedKey
from tensordict.nn import TensorDictModule
from torch import nn

from .._keys import INSTRUCTION_KEY, NUM_CAMERAS, OBS_MODES, ObsMode, obs_keys
from ._artifacts import CONFIG_FILE, ArtifactMessages, load_artifact, save_artifact
from .encoders import PixelStateEncoder, mlp

__all__ = [
    "INSTRUCTION_KEY",
    "ObsMode",
    "InstructionEmbedding",
    "ValueEncoder",
    "ProxyValue",
    "value_in_keys",
    "make_proxy_value_module",
    "save_proxy_value",
    "load_proxy_value",
]

_FORMAT = "uniintervene_trl.proxy_value/1"
_MESSAGES = ArtifactMessages.named("proxy-value")


class InstructionEmbedding(nn.Module):
    """Deterministic hashed bag-of-words instruction embedding (stand-in for a language model).

    Each lower-cased alphanumeric word is hashed (CRC32) into the seed of a fixed Gaussian
    vector; an instruction is the L2-normalized mean of its words' vectors. No parameters, no
    downloads, identical on every machine; instructions sharing words get similar embeddings.

    Args:
        dim: embedding dimension (the ``instruction_dim`` of :class:`ProxyValue`).
        seed: salt of the word hashes.

    Examples:
        >>> emb = InstructionEmbedding(16)
        >>> e = emb(["pick up the eggplant", "insert the RAM module"])
        >>> e.shape, bool(torch.allclose(e.norm(dim=-1), torch.ones(2)))
        (torch.Size([2, 16]), True)
        >>> bool(torch.equal(emb(["pick up the eggplant"])[0], e[0]))
        True
    """

    def __init__(self, dim: int = 32, seed: int = 0):
        super().__init__()
        if dim <= 0:
            raise ValueError(f"dim must be positive, got {dim}")
        self.dim = dim
        self.seed = seed

    def _word(self, word: str) -> torch.Tensor:
        g = torch.Generator().manual_seed(zlib.crc32(f"{self.seed}:{word}".encode()))
        return torch.randn(self.dim, generator=g)

    def embed(self, text: str) -> torch.Tensor:
        """The ``[dim]`` embedding of one instruction (zeros for an empty one)."""
        words = re.findall(r"[a-z0-9]+", text.lower())
        if not words:
            return torch.zeros(self.dim)
        v = torch.stack([self._word(w) for w in words]).mean(0)
        return v / v.norm().clamp_min(1e-8)

    def forward(self, texts: Sequence[str]) -> torch.Tensor:
        """``[len(texts), dim]`` embeddings."""
        return torch.stack([self.embed(t) for t in texts]) if len(texts) else torch.zeros(0, self.dim)


class ValueEncoder(nn.Module):
    """Observation (+ instruction) encoder of the proxy value: inputs -> ``[..., latent_dim]``.

    State mode: standardize the state vector (buffers ``obs_loc`` / ``obs_scale``, set by
    :meth:`set_normalization`; identity by default), concatenate the instruction embedding,
    then a LayerNorm MLP ``hidden -> latent_dim`` with LayerNorm + ReLU on the latent. Pixel
    modes: a :class:`PixelStateEncoder` (one CNN per camera, proprio MLP on the standardized
    state) whose features (+ instruction) go through the same MLP.

    Args:
        state_dim: state / proprio dimension.
        obs_mode: ``"state"`` (inputs: ``observation``) or ``"pixels"`` / ``"state+pixels"``
            (inputs: ``pixels_scene``, ``pixels_wrist``, ``observation``); the instruction
            embedding, if any, comes last.
        hidden: hidden widths of the MLP.
        latent_dim: latent (output) dimension.
        instruction_dim: instruction-embedding dimension (0: unconditioned).
        image_size: camera resolution (pixel modes).
        backbone: ``"default"`` (the encoders above) or a registry name
            (:func:`~uniintervene_trl.modules.backbones.make_obs_encoder`): its latent
            (``backbone.out_features`` wide; the standardized state is what it reads as
            ``observation``) replaces the default features before the MLP.
        backbone_kwargs: arguments of the registry encoder (e.g. ``pretrained_path``,
            ``config``, ``out_features``, ``lora_r``).

    Examples:
        >>> enc = ValueEncoder(5, hidden=(16,), latent_dim=8, instruction_dim=4)
        >>> enc(torch.zeros(3, 5), torch.zeros(3, 4)).shape, enc.out_features
        (torch.Size([3, 8]), 8)
    """

    def __init__(self, state_dim: int, *, obs_mode: ObsMode = "state", hidden: Sequence[int] = (256, 256),
                 latent_dim: int = 128, instruction_dim: int = 0, image_size: int = 128,
                 backbone: str = "default", backbone_kwargs: Mapping[str, Any] | None = None):
        super().__init__()
        if obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {obs_mode!r}")
        self.obs_mode = obs_mode
        self.instruction_dim = instruction_dim
        self.num_cameras = 0 if obs_mode == "state" else NUM_CAMERAS
        self.register_buffer("obs_loc", torch.zeros(state_dim))
        self.register_buffer("obs_scale", torch.ones(state_dim))
        self.backbone: nn.Module | None = None
        if backbone != "default":
            from .backbones import make_obs_encoder  # the registry imports transformers only on use

            self.pixels = None
            self.backbone = make_obs_encoder(backbone, obs_mode, state_dim, image_size=image_size,
                                             **dict(backbone_kwargs or {}))
            self._backbone_inputs = [obs_keys(obs_mode).index(k) for k in self.backbone.in_keys]
            feat = self.backbone.out_features
        elif self.num_cameras:
            self.pixels: PixelStateEncoder | None = PixelStateEncoder(self.num_cameras, state_dim, image_size=image_size)
            feat = self.pixels.out_features
        else:
            self.pixels = None
            feat = state_dim
        self.net = mlp(feat + instruction_dim, hidden, latent_dim, final_activation=False)
        self.norm = nn.Sequential(nn.LayerNorm(latent_dim), nn.ReLU())
        self.out_features = latent_dim

    @property
    def num_inputs(self) -> int:
        """Number of positional inputs (cameras, state, optional instruction)."""
        return self.num_cameras + 1 + (1 if self.instruction_dim else 0)

    @torch.no_grad()
    def set_normalization(self, loc: torch.Tensor, scale: torch.Tensor, min_scale: float = 1e-3) -> None:
        """Set the state standardization ``(x - loc) / max(scale, min_scale)`` (saved in the state dict)."""
        self.obs_loc.copy_(loc.reshape(self.obs_loc.shape))
        self.obs_scale.copy_(scale.reshape(self.obs_scale.shape).clamp_min(min_scale))

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        if len(inputs) != self.num_inputs:
            raise ValueError(f"ValueEncoder({self.obs_mode!r}, instruction_dim={self.instruction_dim}) takes "
                             f"{self.num_inputs} inputs, got {len(inputs)}")
        n = self.num_cameras
        state = (inputs[n] - self.obs_loc) / self.obs_scale
        if self.backbone is not None:
            obs = [*inputs[:n], state]
            feat = self.backbone(*(obs[i] for i in self._backbone_inputs))
        else:
            feat = self.pixels(*inputs[:n], state) if self.pixels is not None else state
        if self.instruction_dim:
            instr = inputs[n + 1].to(feat.dtype).expand(*feat.shape[:-1], self.instruction_dim)
            feat = torch.cat([feat, instr], -1)
        return self.norm(self.net(feat))


class ProxyValue(nn.Module):
    """Twin-head proxy value ``V(o, l) = min(V1(o, l), V2(o, l))`` (Appendix "Proxy Value Function").

    Both heads read the shared :attr:`encoder` latent through their own LayerNorm MLP
    (one hidden layer of ``latent_dim`` units). ``output="linear"`` gives unbounded scalars
    (the NTTG labels and the sparse-reward TD targets keep them near ``[0, 1]``);
    ``output="sigmoid"`` squashes each head into ``(0, 1)``, the range of the progress labels
    and of the sparse-reward return, so the conservative term can push unsupported states
    down to "no progress" but not below it.

    Args:
        state_dim: state / proprio dimension.
        obs_mode: ``"state"``, ``"pixels"`` or ``"state+pixels"`` (see :class:`ValueEncoder`).
        hidden: hidden widths of the encoder MLP.
        latent_dim: latent dimension (``encoder.out_features``).
        instruction_dim: instruction-embedding dimension (0: unconditioned; see
            :class:`InstructionEmbedding`).
        image_size: camera resolution (pixel modes).
        output: ``"linear"`` or ``"sigmoid"`` heads (see above).
        encoder: ``"default"`` (the small encoders of :class:`ValueEncoder`) or a registry
            encoder (``"mlp"``, ``"cnn"``, ``"qwen3_vl"``, ``"siglip_gemma"``;
            :mod:`~uniintervene_trl.modules.backbones`). Stored in :attr:`hparams` (and so in
            saved artifacts) only when not ``"default"``.
        encoder_kwargs: the registry encoder's arguments (JSON-serializable once stored:
            configs become dicts), e.g. ``{"pretrained_path": "/models/Qwen3-VL-2B-Instruct"}``.

    Examples:
        >>> net = ProxyValue(5, hidden=(16,), latent_dim=8)
        >>> v1, v2 = net(torch.zeros(3, 5))
        >>> v1.shape, net.value(torch.zeros(3, 5)).shape, net.encoder.out_features
        (torch.Size([3, 1]), torch.Size([3, 1]), 8)
    """

    def __init__(self, state_dim: int, *, obs_mode: ObsMode = "state", hidden: Sequence[int] = (256, 256),
                 latent_dim: int = 128, instruction_dim: int = 0, image_size: int = 128,
                 output: Literal["linear", "sigmoid"] = "linear", encoder: str = "default",
                 encoder_kwargs: Mapping[str, Any] | None = None):
        super().__init__()
        if output not in ("linear", "sigmoid"):
            raise ValueError(f"ProxyValue output must be 'linear' or 'sigmoid', got {output!r}")
        self.hparams: dict[str, Any] = {
            "state_dim": int(state_dim), "obs_mode": obs_mode, "hidden": [int(h) for h in hidden],
            "latent_dim": int(latent_dim), "instruction_dim": int(instruction_dim), "image_size": int(image_size),
            "output": output}
        if encoder != "default":  # old artifacts (no "encoder" field) stay the default
            from .backbones import encoder_kwargs_to_json

            self.hparams["encoder"] = encoder
            self.hparams["encoder_kwargs"] = encoder_kwargs_to_json(encoder_kwargs)
        self._squash = output == "sigmoid"
        self.encoder = ValueEncoder(state_dim, obs_mode=obs_mode, hidden=hidden, latent_dim=latent_dim,
                                    instruction_dim=instruction_dim, image_size=image_size, backbone=encoder,
                                    backbone_kwargs=encoder_kwargs)
        self.heads = nn.ModuleList(mlp(latent_dim, (latent_dim,), 1) for _ in range(2))

    def forward(self, *obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The twin heads ``(V1, V2)``, each ``[..., 1]``."""
        return self.heads_from_latent(self.encoder(*obs))

    def heads_from_latent(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The twin heads ``(V1, V2)`` of an encoder latent ``z`` (for callers that also keep ``z``)."""
        v1, v2 = self.heads[0](z), self.heads[1](z)
        if self._squash:
            return torch.sigmoid(v1), torch.sigmoid(v2)
        return v1, v2

    def value(self, *obs: torch.Tensor) -> torch.Tensor:
        """``V = min(V1, V2)``, ``[..., 1]``."""
        v1, v2 = self(*obs)
        return torch.minimum(v1, v2)


def value_in_keys(obs_mode: ObsMode = "state", instruction: bool = False) -> list[NestedKey]:
    """The TensorDict keys a :class:`ProxyValue` of this mode reads, in order (:func:`~uniintervene_trl._keys.obs_keys`).

    Examples:
        >>> value_in_keys("pixels", instruction=True)
        ['pixels_scene', 'pixels_wrist', 'observation', 'instruction_embedding']
    """
    return obs_keys(obs_mode, instruction)


class _ValueAndHeads(nn.Module):
    def __init__(self, net: ProxyValue):
        super().__init__()
        self.net = net

    def forward(self, *obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        v1, v2 = self.net(*obs)
        return torch.minimum(v1, v2), torch.cat([v1, v2], -1)


def make_proxy_value_module(net: ProxyValue, in_keys: Sequence[NestedKey] | None = None,
                            out_key: NestedKey = "value", heads_key: NestedKey = "value_heads") -> TensorDictModule:
    """Wrap a :class:`ProxyValue` as a TensorDictModule writing ``V = min(V1, V2)`` and both heads.

    Args:
        net: the value network.
        in_keys: observation keys in the network's input order (default :func:`value_in_keys`
            of ``net.hparams``: ``observation``, the cameras first in pixel modes, the
            instruction embedding last if the net takes one).
        out_key: where ``V`` (``[..., 1]``) is written.
        heads_key: where ``(V1, V2)`` (``[..., 2]``) is written.

    Examples:
        >>> from tensordict import TensorDict
        >>> mod = make_proxy_value_module(ProxyValue(5, hidden=(16,), latent_dim=8))
        >>> td = mod(TensorDict({"observation": torch.zeros(3, 5)}, [3]))
        >>> td["value"].shape, td["value_heads"].shape
        (torch.Size([3, 1]), torch.Size([3, 2]))
    """
    if in_keys is None:
        in_keys = value_in_keys(net.hparams["obs_mode"], instruction=net.hparams["instruction_dim"] > 0)
    return TensorDictModule(_ValueAndHeads(net), in_keys=list(in_keys), out_keys=[out_key, heads_key])


def save_proxy_value(net: ProxyValue, path: str | os.PathLike, config: Mapping[str, Any] | None = None) -> str:
    """Write a proxy-value artifact folder (``weights.pt`` + ``config.json``) atomically.

    The folder is written under a temporary name beside ``path`` and renamed into place (an
    existing artifact is replaced), so a reader never sees a half-written one.

    Args:
        net: the network.
        path: artifact folder.
        config: JSON-serializable training config / metadata stored beside the constructor
            arguments (key ``"model"`` is reserved).

    Returns:
        The artifact path.

    Examples:
        >>> import tempfile
        >>> p = save_proxy_value(ProxyValue(5, hidden=(16,), latent_dim=8), tempfile.mkdtemp() + "/v", {"task": "Reach"})
        >>> net, cfg = load_proxy_value(p)
        >>> cfg["task"], cfg["model"]["latent_dim"]
        ('Reach', 8)
    """
    meta = dict(config or {})
    if "model" in meta:
        raise ValueError("config key 'model' is reserved for the constructor arguments")
    meta.update({"format": _FORMAT, "model": dict(net.hparams)})
    return save_artifact(path, net.state_dict(), meta)


def load_proxy_value(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> tuple[ProxyValue, dict]:
    """Load an artifact written by :func:`save_proxy_value`: ``(net in eval mode, config)``.

    ``config`` is the stored dict (the caller's config plus ``"model"``, the constructor
    arguments, and ``"format"``).

    Raises:
        FileNotFoundError: the folder or one of its files is missing.
        ValueError: the artifact is corrupt (unreadable JSON or weights, wrong format, or
            weights that do not match the architecture).

    Examples:
        >>> load_proxy_value("/nonexistent/value")
        Traceback (most recent call last):
        ...
        FileNotFoundError: no proxy-value artifact at /nonexistent/value (missing config.json)
    """
    net, config = load_artifact(path, _FORMAT, _build, messages=_MESSAGES, map_location=map_location)
    return net.eval(), config


def _build(config: dict) -> ProxyValue:
    """The (untrained) network of a proxy-value ``config.json``."""
    if "model" not in config:
        raise ValueError(f"{CONFIG_FILE} is not a {_FORMAT} config")
    return ProxyValue(**config["model"])
