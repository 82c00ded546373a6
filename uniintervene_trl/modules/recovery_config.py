"""Configuration of the recovery policy ``pi_rec`` (Sec. 3.5): :class:`RecoveryPolicyConfig` and :func:`recovery_in_keys`.

The architecture (context MLP, FAST token decoder or a continuous chunk head, encoder) and the
TensorDict keys a policy reads; the network is
:class:`~uniintervene_trl.modules.recovery_policy.RecoveryPolicy`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

from tensordict import NestedKey

from .._keys import (
    GOAL_KEY,
    GOAL_OBSERVATION_KEY,
    GOAL_STATE_KEY,
    INSTRUCTION_EMBEDDING_KEY,
    OBS_MODES,
    OBSERVATION_KEY,
    RECOVERY_HEADS,
    ObsMode,
    RecoveryHead,
)
from .recovery_heads import FlowPrediction

__all__ = ["GOAL_FRAMES", "GoalFrame", "RecoveryPolicyConfig", "recovery_in_keys"]

GoalFrame = Literal["world", "task"]
#: how the policy sees the memory goal: as stored, or relative to now in the task's object frame
GOAL_FRAMES: tuple[str, ...] = ("world", "task")

#: config fields :meth:`RecoveryPolicyConfig.to_dict` leaves out at their defaults (older artifacts lack them)
_OMITTED_AT_DEFAULT = (("encoder", "default"), ("encoder_kwargs", None), ("obs_mode", "state"), ("head", "fast"),
                       ("horizon", 8), ("action_dim", 7), ("head_hidden", [256, 256]), ("flow_steps", 10),
                       ("flow_time_alpha", 1.5), ("flow_time_beta", 1.0), ("flow_prediction", "sample"),
                       ("goal_frame", "world"), ("task_frame", None))


# ------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class RecoveryPolicyConfig:
    """Architecture of :class:`RecoveryPolicy` (sim state mode; [U] = our choice).

    Args:
        obs_dim: dimension of the observation ``o_t``.
        goal_obs_dim: dimension of the goal observation ``o_g`` (read when ``goal``).
        goal_state_dim: dimension of the goal proprio state ``s_g`` (read when ``goal``).
        instruction_dim: instruction-embedding dimension (0: no instruction input).
        vocab_size: the BPE vocabulary size ``V``; the head has ``V + 3`` classes (see
            :func:`~uniintervene_trl.modules.recovery_tokens.recovery_vocab_size`).
        max_len: token positions per chunk, EOS included [U: 32].
        width: Transformer width [U: 256].
        layers: Transformer layers [U: 2].
        heads: attention heads [U: 4].
        ff_dim: feed-forward width of each layer [U: 512, ``2 * width``: batch-1 decoding is
            bound by reading the weights; 1024 measured 18 ms instead of 13 ms per 32 tokens].
        context_hidden: hidden widths of the context MLP [U: (256, 256)].
        dropout: dropout of the Transformer layers (training only).
        goal: read the goal ``(o_g, s_g)``; ``False`` is the "w/o Memory Goal" ablation.
        encoder: observation encoder before the context MLP: ``"default"`` (the standardized
            vectors as they are: today's policy) or a registry name (``"mlp"``, ``"cnn"``,
            ``"qwen3_vl"``, ``"siglip_gemma"``;
            :func:`~uniintervene_trl.modules.backbones.make_obs_encoder`). One encoder is
            shared by ``o_t`` and ``o_g`` (so ``goal_obs_dim`` must equal ``obs_dim``); ``s_g``
            and the instruction enter the context MLP as before. A camera encoder (all but
            ``"mlp"``) needs a pixel ``obs_mode`` and reads the cameras of ``o_t``
            (``pixels_scene``, ``pixels_wrist``) and, with ``goal``, of the goal
            (``("recovery_goal", "pixels_scene")``, ...), which the state-mode recovery
            memory does not store: a missing goal image is a ``KeyError`` naming the key.
        encoder_kwargs: the registry encoder's arguments (JSON form: configs as dicts).
        obs_mode: ``"state"`` or a pixel mode (only for a camera ``encoder``).
        head: how the chunk is produced from the context: ``"fast"`` (the paper's FAST tokens
            through the causal Transformer, Eq. 8), ``"l1"`` (a direct ``H x D`` regression with
            an L1 loss, as ACT) or ``"flow"`` (a flow-matching action expert, as pi0;
            :mod:`~uniintervene_trl.modules.recovery_heads`). The continuous heads ignore
            ``vocab_size``, ``max_len``, ``layers``, ``heads`` and ``ff_dim``.
        horizon: chunk length ``H`` of a continuous head (8).
        action_dim: action dimension ``D`` of a continuous head (7).
        head_hidden: hidden widths of a continuous head's MLP [U: (256, 256)].
        flow_steps: Euler integration steps of the flow head at inference (pi0: 10).
        flow_time_alpha: ``alpha`` of the flow head's training timestep ``Beta(alpha, beta)`` (pi0: 1.5).
        flow_time_beta: ``beta`` of that distribution (pi0: 1).
        flow_prediction: the flow network's output, ``"sample"`` (the clean chunk, our default:
            it trains far faster with an MLP) or ``"velocity"`` (pi0's);
            :class:`~uniintervene_trl.modules.recovery_heads.FlowMatchingHead`.
        goal_frame: how ``o_g`` / ``s_g`` enter the context. ``"world"`` (the paper's): as the
            memory stored them, from another episode whose objects lie elsewhere. ``"task"``
            [U, issue 21 item 3d]: the goal moved into this episode's task frame and taken
            relative to now, :func:`~uniintervene_trl.modules.recovery_policy.goal_in_task_frame`
            (the goal's TCP-to-object offset, gripper, contact and object-relative features
            against the current ones), so it transfers across episodes.
        task_frame: ``(start, stop)`` of the task frame's origin in the state vector
            (:func:`uniintervene_trl.envs.task_frame_slice`); needed by ``goal_frame="task"``.

    ``encoder``, ``encoder_kwargs``, ``obs_mode`` and the head fields are written by
    :meth:`to_dict` only when not at their defaults, so older configs (and artifacts) load and
    new default ones are unchanged.

    Examples:
        >>> cfg = RecoveryPolicyConfig(obs_dim=10, goal_obs_dim=10, goal_state_dim=7, vocab_size=100)
        >>> cfg.to_dict()["width"], RecoveryPolicyConfig(**cfg.to_dict()) == cfg, "encoder" in cfg.to_dict()
        (256, True, False)
        >>> enc = RecoveryPolicyConfig(obs_dim=10, goal_obs_dim=10, goal_state_dim=7, encoder="mlp",
        ...                            encoder_kwargs={"out_features": 32})
        >>> enc.to_dict()["encoder"], RecoveryPolicyConfig(**enc.to_dict()) == enc
        ('mlp', True)
    """

    obs_dim: int
    goal_obs_dim: int = 0
    goal_state_dim: int = 0
    instruction_dim: int = 0
    vocab_size: int = 1024
    max_len: int = 32
    width: int = 256
    layers: int = 2
    heads: int = 4
    ff_dim: int = 512
    context_hidden: tuple[int, ...] = (256, 256)
    dropout: float = 0.0
    goal: bool = True
    encoder: str = "default"
    encoder_kwargs: dict[str, Any] | None = None
    obs_mode: ObsMode = "state"
    head: RecoveryHead = "fast"
    horizon: int = 8
    action_dim: int = 7
    head_hidden: tuple[int, ...] = (256, 256)
    flow_steps: int = 10
    flow_time_alpha: float = 1.5
    flow_time_beta: float = 1.0
    flow_prediction: FlowPrediction = "sample"
    goal_frame: GoalFrame = "world"
    task_frame: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        if self.task_frame is not None:
            object.__setattr__(self, "task_frame", tuple(int(i) for i in self.task_frame))
        if self.goal_frame not in GOAL_FRAMES:
            raise ValueError(f"unknown goal_frame {self.goal_frame!r}: one of {GOAL_FRAMES}")
        if self.goal_frame == "task":
            if not self.goal:
                raise ValueError("goal_frame='task' needs goal=True (without a goal there is nothing to move)")
            if self.encoder != "default":
                raise ValueError("goal_frame='task' moves state vectors: it needs the default encoder")
            frame = self.task_frame
            if frame is None or len(frame) != 2 or frame[1] - frame[0] != 3 or frame[0] < 3 or frame[1] > self.obs_dim:
                raise ValueError(f"goal_frame='task' needs task_frame = (start, start + 3) inside the {self.obs_dim}-dim "
                                 f"state after the TCP position (uniintervene_trl.envs.task_frame_slice), got {frame}")
        object.__setattr__(self, "context_hidden", tuple(int(h) for h in self.context_hidden))
        object.__setattr__(self, "head_hidden", tuple(int(h) for h in self.head_hidden))
        if self.head not in RECOVERY_HEADS:
            raise ValueError(f"unknown recovery head {self.head!r}: one of {RECOVERY_HEADS}")
        if self.horizon < 1 or self.action_dim < 1 or self.flow_steps < 1:
            raise ValueError(f"horizon, action_dim and flow_steps must be positive, got {self.horizon}, "
                             f"{self.action_dim}, {self.flow_steps}")
        if self.encoder_kwargs is not None:
            from .backbones import encoder_kwargs_to_json  # never imports transformers

            object.__setattr__(self, "encoder_kwargs", encoder_kwargs_to_json(self.encoder_kwargs))
        if self.obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {self.obs_mode!r}")
        if self.encoder == "default":
            if self.obs_mode != "state" or self.encoder_kwargs is not None:
                raise ValueError("the default recovery encoder reads state vectors only: obs_mode "
                                 f"{self.obs_mode!r} / encoder_kwargs need a registry encoder (encoder='mlp', 'cnn', "
                                 "'qwen3_vl' or 'siglip_gemma')")
        elif self.goal and self.goal_obs_dim != self.obs_dim:
            raise ValueError(f"encoder {self.encoder!r} is shared by o_t and o_g: goal_obs_dim ({self.goal_obs_dim}) "
                             f"must equal obs_dim ({self.obs_dim})")
        if self.obs_dim < 1:
            raise ValueError(f"obs_dim must be positive, got {self.obs_dim}")
        if self.goal and (self.goal_obs_dim < 1 or self.goal_state_dim < 1):
            raise ValueError("goal=True needs goal_obs_dim >= 1 and goal_state_dim >= 1 "
                             f"(got {self.goal_obs_dim}, {self.goal_state_dim}); goal=False is the w/o Memory Goal ablation")
        if self.instruction_dim < 0 or self.vocab_size < 1 or self.max_len < 1 or self.layers < 1:
            raise ValueError(f"invalid RecoveryPolicyConfig {self}")
        if self.width % self.heads:
            raise ValueError(f"width {self.width} must be divisible by heads {self.heads}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable constructor arguments."""
        d = asdict(self)
        d["context_hidden"] = list(self.context_hidden)
        d["head_hidden"] = list(self.head_hidden)
        if self.task_frame is not None:
            d["task_frame"] = list(self.task_frame)
        for name, default in _OMITTED_AT_DEFAULT:
            if d[name] == default:  # the format of older artifacts
                del d[name]
        return d

    @property
    def continuous(self) -> bool:
        """Whether the head regresses or samples the chunk (``"l1"`` / ``"flow"``) instead of decoding tokens."""
        return self.head != "fast"


def recovery_in_keys(goal: bool = True, instruction: bool = False, cameras: Sequence[str] = ()
                     ) -> list[NestedKey]:
    """The TensorDict keys a recovery policy reads, in its input order.

    Args:
        goal: the policy reads the goal ``(o_g, s_g)``.
        instruction: the policy reads the instruction embedding.
        cameras: the camera keys its encoder reads (none by default; a camera encoder's
            :attr:`RecoveryPolicy.cameras`): they come before ``observation``, and the goal's
            (under ``"recovery_goal"``) before its observation.

    Examples:
        >>> recovery_in_keys(goal=True, instruction=True)
        ['observation', ('recovery_goal', 'observation'), ('recovery_goal', 'state'), 'instruction_embedding']
        >>> recovery_in_keys(goal=False)
        ['observation']
        >>> recovery_in_keys(cameras=["pixels_scene"])
        ['pixels_scene', 'observation', ('recovery_goal', 'pixels_scene'), ('recovery_goal', 'observation'), ('recovery_goal', 'state')]
    """
    keys: list[NestedKey] = [*cameras, OBSERVATION_KEY]
    if goal:
        keys += [*((GOAL_KEY, c) for c in cameras), GOAL_OBSERVATION_KEY, GOAL_STATE_KEY]
    if instruction:
        keys.append(INSTRUCTION_EMBEDDING_KEY)
    return keys
