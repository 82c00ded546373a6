"""SAC actor and twin critic as TensorDict modules (HIL-SERL: LayerNorm MLPs 256x2).

The actor is a tanh-Gaussian :class:`~torchrl.modules.ProbabilisticActor`; the critic a
:class:`~torchrl.modules.ValueOperator` over ``(observation..., action)``, which
:class:`~torchrl.objectives.SACLoss` duplicates into a twin critic. Observations are read
from ``observation`` (state mode) or from the two cameras plus the proprio vector (pixel
modes), through a pluggable encoder.

The gripper is part of the continuous 7-D action (documented choice; HIL-SERL's discrete
grasp critic with a toggle penalty is not used): the env's gripper command is absolute,
so a continuous Gaussian dimension learns it without a separate critic.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs.utils import ExplorationType
from torchrl.modules import NormalParamExtractor, ProbabilisticActor, TanhNormal, ValueOperator

from .._keys import NUM_CAMERAS, obs_keys
from .encoders import FlatEncoder, PixelStateEncoder, mlp

__all__ = ["EncoderKind", "obs_keys_for", "make_encoder", "ActorNet", "CriticNet", "make_sac_modules"]

EncoderKind = Literal["state", "pixels"]


def obs_keys_for(obs_mode: str) -> list[str]:
    """Observation keys a policy reads in an obs mode: :func:`uniintervene_trl._keys.obs_keys`.

    Examples:
        >>> obs_keys_for("pixels")
        ['pixels_scene', 'pixels_wrist', 'observation']
    """
    return obs_keys(obs_mode)  # type: ignore[return-value]


def make_encoder(obs_mode: str, state_dim: int, image_size: int = 128,
                 obs_scaling: tuple[torch.Tensor, torch.Tensor] | None = None) -> nn.Module:
    """The default encoder of an obs mode: the state vector as is (the heads are the MLPs),
    optionally with a fixed ``(loc, scale)`` scaling, or one small CNN per camera + a proprio MLP."""
    if obs_mode == "state":
        return FlatEncoder(state_dim, *(obs_scaling or (None, None)))
    if obs_scaling is not None:
        raise ValueError(f"fixed observation scaling is only implemented for obs_mode='state', got {obs_mode!r}")
    return PixelStateEncoder(NUM_CAMERAS, state_dim, image_size=image_size)


class ActorNet(nn.Module):
    """Encoder -> LayerNorm MLP -> (loc, scale) of a tanh-Gaussian over the action."""

    def __init__(self, encoder: nn.Module, action_dim: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.encoder = encoder
        self.head = mlp(encoder.out_features, hidden, 2 * action_dim)
        self.extract = NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=1e-4)

    def forward(self, *obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.extract(self.head(self.encoder(*obs)))


class CriticNet(nn.Module):
    """Q(o, a): encoder features concatenated with the action -> LayerNorm MLP -> scalar."""

    def __init__(self, encoder: nn.Module, action_dim: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.encoder = encoder
        self.head = mlp(encoder.out_features + action_dim, hidden, 1)

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        *obs, action = inputs
        return self.head(torch.cat([self.encoder(*obs), action], -1))


def make_sac_modules(
    action_spec: TensorSpec,
    state_dim: int,
    obs_mode: str = "state",
    *,
    hidden: Sequence[int] = (256, 256),
    image_size: int = 128,
    obs_scaling: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Build the SAC actor and (single) critic for a UR7e env.

    Args:
        action_spec: the env's bounded action spec.
        state_dim: dimension of ``observation``.
        obs_mode: the env's observation mode (selects keys and encoder).
        hidden: hidden widths of the actor and critic heads.
        image_size: camera resolution (pixel modes).
        obs_scaling: fixed ``(loc, scale)`` of the state, applied as ``(x - loc) / scale`` in
            front of both heads (state mode; ``None``: raw observations, HIL-SERL's choice).

    Examples:
        >>> from torchrl.data import Bounded
        >>> from tensordict import TensorDict
        >>> spec = Bounded(-1.0, 1.0, (7,))
        >>> actor, critic = make_sac_modules(spec, state_dim=26)
        >>> td = actor(TensorDict({"observation": torch.zeros(3, 26)}, [3]))
        >>> critic(td)["state_action_value"].shape, bool(td["action"].abs().max() <= 1)
        (torch.Size([3, 1]), True)
    """
    keys = obs_keys_for(obs_mode)
    action_dim = action_spec.shape[-1]
    actor_net = ActorNet(make_encoder(obs_mode, state_dim, image_size, obs_scaling), action_dim, hidden)
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=keys, out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high},
        default_interaction_type=ExplorationType.RANDOM,
        return_log_prob=False,
    )
    critic_net = CriticNet(make_encoder(obs_mode, state_dim, image_size, obs_scaling), action_dim, hidden)
    critic = ValueOperator(critic_net, in_keys=[*keys, "action"])
    return actor, critic
