"""The recovery policy network ``pi_rec`` (Sec. 3.5, Eq. 8): model, decoding, artifacts.

:class:`RecoveryPolicy` (context prefix, then a causal Transformer with a per-token head and
KV-cached greedy / sampled :meth:`~RecoveryPolicy.generate`, or a continuous chunk head with
:meth:`~RecoveryPolicy.predict_chunk`) and :func:`save_recovery_policy` /
:func:`load_recovery_policy`; its configuration :class:`~uniintervene_trl.modules.recovery_config.RecoveryPolicyConfig`
is in :mod:`~uniintervene_trl.modules.recovery_config`. The design notes and the latency measurements are in
:mod:`uniintervene_trl.modules.recovery`; the token layout in
:mod:`~uniintervene_trl.modules.recovery_tokens`.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDictBase
from torch import nn

from .._keys import (
    GOAL_KEY,
    OBSERVATION_KEY,
)
from ._artifacts import CONFIG_FILE, ArtifactMessages, load_artifact, save_artifact
from .encoders import mlp
from .recovery_config import RecoveryPolicyConfig, recovery_in_keys
from .recovery_heads import ChunkRegressionHead, FlowMatchingHead
from .recovery_tokens import CoefficientBudget, special_token_ids

__all__ = [
    "RecoveryInputs",
    "RecoveryPolicy",
    "goal_in_task_frame",
    "load_recovery_policy",
    "save_recovery_policy",
]

#: an observation input of the policy: the state vector ``[..., dim]``, or, with a camera
#: encoder, the tuple ``(*cameras [..., 3, H, W], state [..., dim])``
RecoveryInputs = torch.Tensor | tuple[torch.Tensor, ...]

_FORMAT = "uniintervene_trl.recovery_policy/1"
_MESSAGES = ArtifactMessages.named("recovery-policy")


# ------------------------------------------------------------------------------ goal frame
def goal_in_task_frame(obs: torch.Tensor, goal: torch.Tensor, task_frame: tuple[int, int],
                       goal_origin: torch.Tensor | None = None) -> torch.Tensor:
    """A memory goal moved into the current episode's task frame, relative to now (issue 21 item 3d).

    The goal state ``goal [..., d]`` (``d <= obs.shape[-1]``, the same layout as the state
    ``obs``: TCP position first, the task frame's origin at ``task_frame``) comes from another
    episode whose objects lie elsewhere. Its world positions (TCP, task-frame origin) are shifted
    by ``obs_origin - goal_origin``, and the result is taken relative to ``obs``: the TCP entry
    becomes ``(tcp_g - origin_g) - (tcp_t - origin_t)``, the displacement that puts the TCP where
    the goal had it with respect to the object; the origin entry is 0; the other entries
    (orientation, gripper, contact, object-relative features) are goal minus now.

    Args:
        obs: the current state ``[..., D]``.
        goal: the goal state ``[..., d]`` (``o_g``, or the prefix ``s_g``).
        task_frame: ``(start, stop)`` of the task frame's origin in the state.
        goal_origin: the goal episode's origin ``[..., 3]`` when ``goal`` ends before it (a
            proprio-only ``s_g``: then only its TCP entry moves); default ``goal[..., start:stop]``.

    Examples:
        >>> obs = torch.tensor([0.1, 0.0, 0.2, 1.0, 0.5, 0.0, 0.0])  # tcp (3), gripper, origin (3)
        >>> goal = torch.tensor([0.3, 0.1, 0.1, 0.0, 0.4, 0.1, 0.0])
        >>> goal_in_task_frame(obs, goal, (4, 7))  # tcp_g - origin_g = (-0.1, 0, 0.1): move by (0.3, 0, -0.1)
        tensor([ 0.3000,  0.0000, -0.1000, -1.0000,  0.0000,  0.0000,  0.0000])
    """
    a, b = task_frame
    d = goal.shape[-1]
    if goal_origin is None and d < b:
        raise ValueError(f"the goal ({d} dims) does not hold the task frame's origin at {task_frame}")
    obs = obs.to(goal.dtype).expand(*goal.shape[:-1], obs.shape[-1])
    moved = goal.clone()
    moved[..., 0:3] += obs[..., a:b] - (goal[..., a:b] if goal_origin is None else goal_origin.to(goal.dtype))
    if d >= b:
        moved[..., a:b] = obs[..., a:b]
    return moved - obs[..., :d]


# ------------------------------------------------------------------------------ policy
class RecoveryPolicy(nn.Module):
    """``pi_rec(tokens | o_t, g_t, l)``: context MLP, causal Transformer, per-token head (Eq. 8).

    See :mod:`uniintervene_trl.modules.recovery` for the architecture and
    :mod:`~uniintervene_trl.modules.recovery_tokens` for the token layout. With
    ``config.goal = False`` the goal arguments are ignored (may be ``None``); with
    ``instruction_dim = 0`` the instruction is.

    Args:
        config: the architecture.

    Examples:
        >>> cfg = RecoveryPolicyConfig(obs_dim=6, goal_obs_dim=6, goal_state_dim=3, vocab_size=20,
        ...                            max_len=8, width=32, context_hidden=(32,), ff_dim=64)
        >>> pi = RecoveryPolicy(cfg)
        >>> obs, g_obs, g_state = torch.zeros(2, 6), torch.zeros(2, 6), torch.zeros(2, 3)
        >>> from uniintervene_trl.modules.recovery_tokens import pad_token_sequences, teacher_forcing_inputs
        >>> targets, _ = pad_token_sequences([[1, 2, 3], [4]], vocab_size=20, max_len=8)
        >>> pi(obs, g_obs, g_state, None, teacher_forcing_inputs(targets, 20)).shape
        torch.Size([2, 8, 23])
        >>> pi.generate(obs, g_obs, g_state, None).shape
        torch.Size([2, 8])
    """

    def __init__(self, config: RecoveryPolicyConfig):
        super().__init__()
        self.config = config
        c = config
        self.pad_id, self.bos_id, self.eos_id = special_token_ids(c.vocab_size)
        self.num_classes = c.vocab_size + 3
        self.register_buffer("obs_loc", torch.zeros(c.obs_dim))
        self.register_buffer("obs_scale", torch.ones(c.obs_dim))
        self.obs_encoder: nn.Module | None = None
        #: the camera keys the encoder reads (before ``observation``; empty without one)
        self.cameras: list[str] = []
        self._reads_state = True
        obs_features, goal_features = c.obs_dim, c.goal_obs_dim
        if c.encoder != "default":
            from .backbones import make_obs_encoder  # imports transformers only for its backbones

            self.obs_encoder = make_obs_encoder(c.encoder, c.obs_mode, c.obs_dim, **dict(c.encoder_kwargs or {}))
            self.cameras = [k for k in self.obs_encoder.in_keys if k != OBSERVATION_KEY]
            self._reads_state = OBSERVATION_KEY in self.obs_encoder.in_keys
            obs_features = goal_features = int(self.obs_encoder.out_features)
        in_dim = obs_features + c.instruction_dim
        if c.goal:
            self.register_buffer("goal_obs_loc", torch.zeros(c.goal_obs_dim))
            self.register_buffer("goal_obs_scale", torch.ones(c.goal_obs_dim))
            self.register_buffer("goal_state_loc", torch.zeros(c.goal_state_dim))
            self.register_buffer("goal_state_scale", torch.ones(c.goal_state_dim))
            in_dim += goal_features + c.goal_state_dim
        self.context = mlp(in_dim, c.context_hidden, c.width)
        self.chunk_head: ChunkRegressionHead | FlowMatchingHead | None = None
        if c.continuous:
            self.register_buffer("action_loc", torch.zeros(c.action_dim))
            self.register_buffer("action_scale", torch.ones(c.action_dim))
            if c.head == "l1":
                self.chunk_head = ChunkRegressionHead(c.width, c.horizon, c.action_dim, c.head_hidden)
            else:
                self.chunk_head = FlowMatchingHead(c.width, c.horizon, c.action_dim, c.head_hidden,
                                                   steps=c.flow_steps, time_alpha=c.flow_time_alpha,
                                                   time_beta=c.flow_time_beta, prediction=c.flow_prediction)
            return
        self.token_embedding = nn.Embedding(self.num_classes, c.width)
        self.position_embedding = nn.Parameter(torch.zeros(c.max_len + 1, c.width))
        layer = nn.TransformerEncoderLayer(c.width, c.heads, c.ff_dim, c.dropout, batch_first=True, norm_first=True)
        self.decoder = nn.TransformerEncoder(layer, c.layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(c.width)
        self.head = nn.Linear(c.width, self.num_classes)
        nn.init.normal_(self.token_embedding.weight, std=0.02)
        nn.init.normal_(self.position_embedding, std=0.02)
        n = c.max_len + 1
        self.register_buffer("causal_mask", torch.full((n, n), float("-inf")).triu(1), persistent=False)
        banned = torch.zeros(self.num_classes)
        banned[[self.pad_id, self.bos_id]] = float("-inf")
        self.register_buffer("banned_logits", banned, persistent=False)

    # ---------------------------------------------------------------- inputs
    @property
    def in_keys(self) -> list[NestedKey]:
        """The TensorDict keys this policy reads, in input order (:func:`recovery_in_keys`)."""
        c = self.config
        return recovery_in_keys(c.goal, c.instruction_dim > 0, self.cameras)

    def group_inputs(self, values: Sequence[torch.Tensor]) -> tuple[RecoveryInputs, RecoveryInputs | None,
                                                                     torch.Tensor | None, torch.Tensor | None]:
        """``(obs, goal_obs, goal_state, instruction)`` from tensors in :attr:`in_keys` order.

        With a camera encoder ``obs`` / ``goal_obs`` are the tuples ``(*cameras, state)``.

        Examples:
            >>> pi = RecoveryPolicy(RecoveryPolicyConfig(obs_dim=2, goal=False, vocab_size=4, width=8, heads=2,
            ...                                          ff_dim=8, context_hidden=(8,)))
            >>> pi.group_inputs([torch.zeros(2)])
            (tensor([0., 0.]), None, None, None)
        """
        c, n = self.config, len(self.cameras)
        values = list(values)
        if len(values) != len(self.in_keys):
            raise ValueError(f"expected {len(self.in_keys)} inputs ({self.in_keys}), got {len(values)}")

        def take() -> RecoveryInputs:
            part = [values.pop(0) for _ in range(n + 1)]
            return tuple(part) if n else part[0]

        obs = take()
        goal_obs, goal_state = (take(), values.pop(0)) if c.goal else (None, None)
        instruction = values.pop(0) if c.instruction_dim else None
        return obs, goal_obs, goal_state, instruction

    def read_inputs(self, td: TensorDictBase, keys: Sequence[NestedKey] | None = None
                    ) -> tuple[RecoveryInputs, RecoveryInputs | None, torch.Tensor | None, torch.Tensor | None]:
        """:meth:`group_inputs` of ``td[k]`` for ``k`` in ``keys`` (default :attr:`in_keys`).

        Raises:
            KeyError: a key is missing; a missing goal image names the key and why.
        """
        keys = self.in_keys if keys is None else list(keys)
        goal_cameras = {(GOAL_KEY, k) for k in self.cameras} if self.config.goal else set()
        values = []
        for key in keys:
            try:
                values.append(td[key])
            except KeyError:
                if key in goal_cameras or (isinstance(key, tuple) and tuple(key) in goal_cameras):
                    raise KeyError(
                        f"recovery policy with encoder {self.config.encoder!r} encodes the goal image {key!r}, "
                        "which this TensorDict lacks (the state-mode recovery memory stores no goal images): "
                        "add the goal cameras, or use goal=False or encoder='mlp'") from None
                raise
        return self.group_inputs(values)

    # ---------------------------------------------------------------- normalization
    @torch.no_grad()
    def set_normalization(self, obs: tuple[torch.Tensor, torch.Tensor] | None = None,
                          goal_obs: tuple[torch.Tensor, torch.Tensor] | None = None,
                          goal_state: tuple[torch.Tensor, torch.Tensor] | None = None,
                          min_scale: float = 1e-3, actions: tuple[torch.Tensor, torch.Tensor] | None = None) -> None:
        """Set the standardizations ``(x - loc) / max(scale, min_scale)`` (saved in the state dict).

        Args:
            obs: ``(loc, scale)`` of ``o_t``.
            goal_obs: ``(loc, scale)`` of ``o_g`` (ignored when ``goal=False``).
            goal_state: ``(loc, scale)`` of ``s_g`` (ignored when ``goal=False``).
            min_scale: floor of the scales.
            actions: ``(loc, scale)`` of the chunk's actions (continuous heads only; ignored for FAST,
                whose tokenizer normalizes).
        """
        pairs = {"obs": obs}
        if self.config.goal:
            pairs.update(goal_obs=goal_obs, goal_state=goal_state)
        if self.config.continuous:
            pairs["action"] = actions
        for name, pair in pairs.items():
            if pair is None:
                continue
            loc_buf, scale_buf = getattr(self, f"{name}_loc"), getattr(self, f"{name}_scale")
            loc_buf.copy_(torch.as_tensor(pair[0]).reshape(loc_buf.shape))
            scale_buf.copy_(torch.as_tensor(pair[1]).reshape(scale_buf.shape).clamp_min(min_scale))

    def fit_normalization(self, obs: torch.Tensor, goal_obs: torch.Tensor | None = None,
                          goal_state: torch.Tensor | None = None, min_scale: float = 1e-3,
                          actions: torch.Tensor | None = None) -> None:
        """Set the standardizations to the per-dimension mean / std of data ``[..., dim]`` (``actions``: chunks).

        With ``goal_frame="task"`` the goal's statistics are those of the moved goal (:func:`goal_in_task_frame`).
        """
        if self.config.goal_frame == "task" and goal_obs is not None:
            goal_obs, goal_state = self._goal_in_frame(obs, goal_obs, goal_state)

        def stats(x: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor] | None:
            if x is None:
                return None
            x = x.detach().reshape(-1, x.shape[-1]).double()
            return x.mean(0).float(), x.std(0, unbiased=False).float()

        self.set_normalization(stats(obs), stats(goal_obs), stats(goal_state), min_scale=min_scale,
                               actions=stats(actions))

    @contextlib.contextmanager
    def _inference(self):
        """Eval mode and ``torch.inference_mode`` (about 1.5x faster small ops) for a decode; the mode is restored.

        Outputs made inside must be cloned out of inference mode by the caller.
        """
        was_training = self.training
        self.eval()
        try:
            with torch.inference_mode():
                yield
        finally:
            self.train(was_training)

    # ---------------------------------------------------------------- continuous heads
    def _require_head(self, continuous: bool, what: str) -> None:
        if self.config.continuous != continuous:
            kind = "a continuous head ('l1' / 'flow')" if continuous else "the FAST token head"
            raise RuntimeError(f"{what} needs {kind}; this policy has head={self.config.head!r}")

    def normalize_actions(self, chunk: torch.Tensor) -> torch.Tensor:
        """Raw action chunks ``[..., H, D]`` -> the continuous head's normalized units."""
        self._require_head(True, "normalize_actions")
        return (chunk.to(self.action_loc.dtype) - self.action_loc) / self.action_scale

    def chunk_loss(self, obs: RecoveryInputs, goal_obs: RecoveryInputs | None, goal_state: torch.Tensor | None,
                   instruction: torch.Tensor | None, chunk: torch.Tensor,
                   generator: torch.Generator | None = None, weight: torch.Tensor | None = None) -> torch.Tensor:
        """The continuous head's loss on raw target chunks ``[..., H, D]`` (L1, or flow-matching MSE).

        The mean over rows, or with ``weight`` (``[...]`` or ``[..., 1]``, >= 0) the weighted mean
        ``sum_i w_i l_i / sum_i w_i`` (advantage-weighted BC).
        """
        self._require_head(True, "chunk_loss")
        ctx = self.encode_context(obs, goal_obs, goal_state, instruction)
        h, d = self.config.horizon, self.config.action_dim
        if tuple(chunk.shape[-2:]) != (h, d):
            raise ValueError(f"target chunks must be [..., {h}, {d}], got {tuple(chunk.shape)}")
        target = self.normalize_actions(chunk).reshape(-1, h, d)
        rows = self.chunk_head.loss(ctx.reshape(-1, ctx.shape[-1]), target, generator)
        if weight is None:
            return rows.mean()
        w = weight.reshape(-1).to(rows.dtype)
        return (rows * w).sum() / w.sum().clamp_min(1e-8)

    @torch.no_grad()
    def predict_chunk(self, obs: RecoveryInputs, goal_obs: RecoveryInputs | None = None,
                      goal_state: torch.Tensor | None = None, instruction: torch.Tensor | None = None, *,
                      generator: torch.Generator | None = None) -> torch.Tensor:
        """The raw action chunk ``[..., H, D]`` of a continuous head (regressed, or integrated from noise).

        Examples:
            >>> cfg = RecoveryPolicyConfig(obs_dim=3, goal=False, head="flow", width=16, context_hidden=(16,),
            ...                            head_hidden=(16,), flow_steps=2)
            >>> RecoveryPolicy(cfg).predict_chunk(torch.zeros(5, 3)).shape
            torch.Size([5, 8, 7])
        """
        self._require_head(True, "predict_chunk")
        with self._inference():
            ctx = self.encode_context(obs, goal_obs, goal_state, instruction)
            lead = ctx.shape[:-1]
            x = self.chunk_head.sample(ctx.reshape(-1, ctx.shape[-1]), generator=generator)
            chunk = x * self.action_scale + self.action_loc
        return chunk.clone().reshape(*lead, self.config.horizon, self.config.action_dim)

    # ---------------------------------------------------------------- network
    def encode_context(self, obs: RecoveryInputs, goal_obs: RecoveryInputs | None = None,
                       goal_state: torch.Tensor | None = None, instruction: torch.Tensor | None = None
                       ) -> torch.Tensor:
        """The context (prefix) vector ``[..., width]`` of the inputs ``[..., dim]``."""
        c = self.config
        dtype = self.obs_loc.dtype
        obs_state = obs[-1] if isinstance(obs, (tuple, list)) else obs
        lead = obs_state.shape[:-1]
        parts = [self._encode(obs, self.obs_loc, self.obs_scale, "obs")]
        if c.goal:
            if goal_obs is None or goal_state is None:
                raise ValueError("this recovery policy is goal-conditioned (goal=True): pass goal_obs and goal_state")
            if c.goal_frame == "task":
                goal_obs, goal_state = self._goal_in_frame(obs_state, goal_obs, goal_state)
            parts.append(self._encode(goal_obs, self.goal_obs_loc, self.goal_obs_scale, "goal_obs"))
            parts.append((goal_state.to(dtype) - self.goal_state_loc) / self.goal_state_scale)
        if c.instruction_dim:
            if instruction is None:
                raise ValueError(f"instruction_dim={c.instruction_dim}: pass the instruction embedding")
            parts.append(instruction.to(dtype).expand(*lead, c.instruction_dim))
        parts = [p.expand(*lead, p.shape[-1]) for p in parts]
        return self.context(torch.cat(parts, -1))

    def _goal_in_frame(self, obs: torch.Tensor, goal_obs: torch.Tensor, goal_state: torch.Tensor | None
                       ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(o_g, s_g)`` in the task frame relative to ``obs`` (``s_g``: only its TCP position moves if it
        ends before the task frame's origin, e.g. a proprio-only ``s_g``)."""
        frame = self.config.task_frame
        dtype = self.obs_loc.dtype
        obs, goal_obs = obs.to(dtype), goal_obs.to(dtype)
        moved_state = None if goal_state is None else goal_in_task_frame(
            obs, goal_state.to(dtype), frame, goal_origin=goal_obs[..., frame[0]:frame[1]])
        return goal_in_task_frame(obs, goal_obs, frame), moved_state

    def _encode(self, x: RecoveryInputs, loc: torch.Tensor, scale: torch.Tensor, what: str) -> torch.Tensor:
        """The standardized state (and cameras) of one observation through the encoder, if any."""
        n = len(self.cameras)
        parts = tuple(x) if isinstance(x, (tuple, list)) else (x,)
        if len(parts) != n + 1:
            raise ValueError(f"{what}: expected {n + 1} tensors ({self.cameras + [OBSERVATION_KEY]}), got {len(parts)}"
                             + (" (a camera encoder takes the tuple (*cameras, state))" if n else ""))
        state = (parts[-1].to(loc.dtype) - loc) / scale
        if self.obs_encoder is None:
            return state
        lead = state.shape[:-1]
        flat = [p.reshape(-1, *p.shape[len(lead):]) for p in parts[:-1]]
        if self._reads_state:
            flat.append(state.reshape(-1, state.shape[-1]))
        feats = self.obs_encoder(*flat)
        return feats.to(loc.dtype).reshape(*lead, feats.shape[-1])

    def _decode_logits(self, ctx: torch.Tensor, tokens_in: torch.Tensor) -> torch.Tensor:
        """Logits ``[N, L, V + 3]`` of flat contexts ``[N, width]`` and inputs ``[N, L]``."""
        n = tokens_in.shape[-1] + 1
        x = torch.cat([ctx.unsqueeze(1), self.token_embedding(tokens_in)], 1) + self.position_embedding[:n]
        h = self.decoder(x, mask=self.causal_mask[:n, :n], is_causal=True)
        return self.head(self.norm(h[:, 1:]))

    def forward(self, obs: RecoveryInputs, goal_obs: RecoveryInputs | None, goal_state: torch.Tensor | None,
                instruction: torch.Tensor | None, tokens_in: torch.Tensor) -> torch.Tensor:
        """Teacher-forced logits ``[..., L, V + 3]``; ``tokens_in = BOS + target[..., :-1]``.

        Args:
            obs: ``o_t`` ``[..., obs_dim]`` (with a camera encoder the tuple
                ``(*cameras [..., 3, H, W], state [..., obs_dim])``, :attr:`cameras` order).
            goal_obs: ``o_g`` ``[..., goal_obs_dim]`` (likewise a tuple with a camera encoder;
                ``None`` when ``goal=False``).
            goal_state: ``s_g`` ``[..., goal_state_dim]`` (``None`` when ``goal=False``).
            instruction: ``[..., instruction_dim]`` (``None`` when ``instruction_dim = 0``).
            tokens_in: decoder inputs ``[..., L]``, ``L <= max_len``
                (:func:`~uniintervene_trl.modules.recovery_tokens.teacher_forcing_inputs`);
                logits ``[..., i, :]`` predict target ``i`` from ``tokens_in[..., :i + 1]``
                only (causal).
        """
        self._require_head(False, "forward (teacher-forced token logits)")
        length = tokens_in.shape[-1]
        if length > self.config.max_len:
            raise ValueError(f"{length} token positions exceed max_len={self.config.max_len}")
        ctx = self.encode_context(obs, goal_obs, goal_state, instruction)
        lead = ctx.shape[:-1]
        tokens_in = tokens_in.expand(*lead, length)
        logits = self._decode_logits(ctx.reshape(-1, ctx.shape[-1]), tokens_in.reshape(-1, length))
        return logits.reshape(*lead, length, self.num_classes)

    def mask_logits(self, logits: torch.Tensor) -> torch.Tensor:
        """``logits`` with BOS and PAD set to ``-inf``: the classes greedy decoding may pick."""
        return logits + self.banned_logits

    # ---------------------------------------------------------------- decoding
    def _layer_weights(self) -> list[tuple]:
        """The parameters of each decoder layer, gathered once per decode (attribute look-ups are slow)."""
        out = []
        for layer in self.decoder.layers:
            a = layer.self_attn
            out.append((layer.norm1.weight, layer.norm1.bias, layer.norm1.eps, a.in_proj_weight, a.in_proj_bias,
                        a.out_proj.weight, a.out_proj.bias, layer.norm2.weight, layer.norm2.bias, layer.norm2.eps,
                        layer.linear1.weight, layer.linear1.bias, layer.activation, layer.linear2.weight,
                        layer.linear2.bias))
        return out

    def _cached_step(self, x: torch.Tensor, t: int, weights: list[tuple], keys: list[torch.Tensor],
                     values: list[torch.Tensor]) -> torch.Tensor:
        """One position ``t`` (``x``: ``[N, width]``) through the layers, caching its keys / values.

        The same computation as ``nn.TransformerEncoderLayer(norm_first=True)`` without
        dropout, for the single new position; ``keys[j]`` / ``values[j]`` are ``[N, H, T, d]``.
        """
        n, w = x.shape
        h = self.config.heads
        shape = (w,)
        for (n1w, n1b, n1e, qkv_w, qkv_b, out_w, out_b, n2w, n2b, n2e, l1w, l1b, act, l2w, l2b), k, v in zip(
                weights, keys, values):
            qkv = F.linear(F.layer_norm(x, shape, n1w, n1b, n1e), qkv_w, qkv_b).view(n, 3, h, w // h)
            k[:, :, t] = qkv[:, 1]
            v[:, :, t] = qkv[:, 2]
            a = F.scaled_dot_product_attention(qkv[:, 0].unsqueeze(2), k[:, :, : t + 1], v[:, :, : t + 1])
            x = x + F.linear(a.view(n, w), out_w, out_b)
            x = x + F.linear(act(F.linear(F.layer_norm(x, shape, n2w, n2b, n2e), l1w, l1b)), l2w, l2b)
        return x

    @torch.no_grad()
    def generate(self, obs: RecoveryInputs, goal_obs: RecoveryInputs | None = None,
                 goal_state: torch.Tensor | None = None, instruction: torch.Tensor | None = None,
                 max_len: int | None = None, *, use_cache: bool = True, return_logits: bool = False,
                 budget: CoefficientBudget | None = None, sample: bool = False, temperature: float = 1.0,
                 generator: torch.Generator | None = None) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        """Greedy (or sampled) autoregressive decoding: token rows ``[..., max_len]`` (``t_0 ... EOS PAD ...``).

        BOS and PAD are masked out (never emitted as content); a row stops at its first EOS
        and is PAD afterwards; the last position is forced to EOS, so every row has one;
        the loop stops as soon as every row has ended. Deterministic without ``sample``: no
        dropout. With a ``budget`` every row holds exactly ``budget.total`` coefficients (each
        step's logits masked by :meth:`CoefficientBudget.mask`): valid by construction.

        Args:
            obs, goal_obs, goal_state, instruction: as :meth:`forward`.
            max_len: positions to decode (default and at most ``config.max_len``).
            use_cache: decode with a key/value cache (fast); ``False`` recomputes the whole
                prefix with :meth:`forward` at every step (the reference; same tokens).
            return_logits: also return the masked step logits ``[..., max_len, V + 3]``
                (zeros after a row's early stop).
            budget: the coefficient budget of the tokenizer (``None``: unconstrained, the
                tokenizer's fallback handles a wrong length).
            sample: draw each token from ``softmax(logits / temperature)`` instead of the argmax.
            temperature: the sampling temperature (> 0).
            generator: the random generator of the sampling.

        Returns:
            int64 tokens (and the logits when ``return_logits``).

        Raises:
            ValueError: ``max_len`` out of range, or too short for the budget's shortest row.
        """
        self._require_head(False, "generate (token decoding)")
        length = self.config.max_len if max_len is None else int(max_len)
        if not 1 <= length <= self.config.max_len:
            raise ValueError(f"max_len must be in [1, {self.config.max_len}], got {max_len}")
        if budget is not None:
            if budget.vocab_size != self.config.vocab_size:
                raise ValueError(f"the budget's vocab_size ({budget.vocab_size}) is not the policy's "
                                 f"({self.config.vocab_size})")
            if budget.positions_needed() > length:
                raise ValueError(f"{length} positions cannot hold {budget.total} coefficients with this vocabulary "
                                 f"(the shortest valid row takes {budget.positions_needed()}, EOS included)")
        if sample and not temperature > 0:
            raise ValueError(f"temperature must be positive, got {temperature}")
        with self._inference():
            ctx = self.encode_context(obs, goal_obs, goal_state, instruction)
            lead = ctx.shape[:-1]
            tokens, logits = self._greedy(ctx.reshape(-1, ctx.shape[-1]), length, use_cache, return_logits,
                                          budget, temperature if sample else None, generator)
        tokens = tokens.clone().reshape(*lead, length)
        if logits is not None:
            return tokens, logits.clone().reshape(*lead, length, self.num_classes)
        return tokens

    def _greedy(self, ctx: torch.Tensor, length: int, use_cache: bool, return_logits: bool,
                budget: CoefficientBudget | None = None, temperature: float | None = None,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The decoding loop of :meth:`generate` over flat contexts ``[N, width]``."""
        n, w = ctx.shape
        dev = ctx.device
        if budget is not None:
            budget = budget.to(dev)
            used = torch.zeros(n, dtype=torch.long, device=dev)
        tokens = torch.full((n, length), self.pad_id, dtype=torch.long, device=dev)
        logits_out = ctx.new_zeros(n, length, self.num_classes) if return_logits else None
        done = torch.zeros(n, dtype=torch.bool, device=dev)
        token = torch.full((n,), self.bos_id, dtype=torch.long, device=dev)
        pos, norm, head = self.position_embedding, self.norm, self.head
        if use_cache:
            weights = self._layer_weights()
            h = self.config.heads
            keys = [ctx.new_empty(n, h, length + 1, w // h) for _ in weights]
            values = [ctx.new_empty(n, h, length + 1, w // h) for _ in weights]
            self._cached_step(ctx + pos[0], 0, weights, keys, values)
        for i in range(length):
            if use_cache:
                x = self._cached_step(self.token_embedding(token) + pos[i + 1], i + 1, weights, keys, values)
                x = F.linear(F.layer_norm(x, (w,), norm.weight, norm.bias, norm.eps), head.weight, head.bias)
                step = x + self.banned_logits
            else:
                inputs = torch.cat([torch.full((n, 1), self.bos_id, dtype=torch.long, device=dev), tokens[:, :i]], 1)
                step = self.mask_logits(self._decode_logits(ctx, inputs)[:, -1])
            if budget is not None:
                step = step + budget.mask(used, i, length, step.dtype)
            if logits_out is not None:
                logits_out[:, i] = step
            if i == length - 1:
                token = torch.full_like(token, self.eos_id)
            elif temperature is not None:
                token = torch.multinomial(torch.softmax(step / temperature, -1), 1, generator=generator).squeeze(-1)
            else:
                token = step.argmax(-1)
            token = token.masked_fill(done, self.pad_id)
            tokens[:, i] = token
            if budget is not None:
                used = used + budget.class_lengths[token]
            done |= token == self.eos_id
            if bool(done.all()):
                break
        return tokens, logits_out


# ------------------------------------------------------------------------------ artifacts
def save_recovery_policy(policy: RecoveryPolicy, path: str | os.PathLike,
                         config: Mapping[str, Any] | None = None) -> str:
    """Write a recovery-policy artifact folder (``weights.pt`` + ``config.json``) atomically.

    Args:
        policy: the policy (its normalization buffers are in the weights).
        path: artifact folder (an existing one is replaced).
        config: JSON-serializable training config / metadata (key ``"model"`` is reserved).

    Returns:
        The artifact path.

    Examples:
        >>> import tempfile
        >>> cfg = RecoveryPolicyConfig(obs_dim=3, goal=False, vocab_size=4, width=16, ff_dim=32, context_hidden=(16,))
        >>> p = save_recovery_policy(RecoveryPolicy(cfg), tempfile.mkdtemp() + "/rec", {"task": "Reach"})
        >>> pi, meta = load_recovery_policy(p)
        >>> meta["task"], pi.config == cfg
        ('Reach', True)
    """
    meta = dict(config or {})
    if "model" in meta:
        raise ValueError("config key 'model' is reserved for the policy's RecoveryPolicyConfig")
    meta.update({"format": _FORMAT, "model": policy.config.to_dict()})
    return save_artifact(path, policy.state_dict(), meta)


def load_recovery_policy(path: str | os.PathLike, map_location: str | torch.device = "cpu"
                         ) -> tuple[RecoveryPolicy, dict]:
    """Load an artifact written by :func:`save_recovery_policy`: ``(policy in eval mode, config)``.

    Raises:
        FileNotFoundError: the folder or one of its files is missing.
        ValueError: the artifact is corrupt (unreadable JSON or weights, wrong format, or
            weights that do not match the architecture).

    Examples:
        >>> load_recovery_policy("/nonexistent/rec")
        Traceback (most recent call last):
        ...
        FileNotFoundError: no recovery-policy artifact at /nonexistent/rec (missing config.json)
    """
    policy, config = load_artifact(path, _FORMAT, _build, messages=_MESSAGES, map_location=map_location)
    return policy.to(map_location).eval(), config


def _build(config: dict) -> RecoveryPolicy:
    """The (untrained) policy of a recovery-policy ``config.json``."""
    if not isinstance(config.get("model"), dict):
        raise ValueError(f"{CONFIG_FILE} is not a {_FORMAT} config")
    return RecoveryPolicy(RecoveryPolicyConfig(**config["model"]))
