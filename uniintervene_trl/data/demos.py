"""Demonstrations as a dataset: :func:`load_demo_dataset` reads a demo episode log as one flat TensorDict.

Recording them (:func:`~uniintervene_trl.collectors.demos.collect_demos`, with
:class:`~uniintervene_trl.collectors.policies.ExpertPolicy`) lives in
:mod:`uniintervene_trl.collectors`; :func:`~uniintervene_trl.envs.task_instruction` in
:mod:`uniintervene_trl.envs`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDictBase

from .episodes import load_episodes

__all__ = ["load_demo_dataset", "shape_progress_rewards"]


def load_demo_dataset(path: str, obs_keys: Sequence[NestedKey] = ("observation",)) -> TensorDictBase:
    """All demo transitions of ``path`` as one flat TensorDict."""
    eps = load_episodes(path)
    if not eps:
        raise FileNotFoundError(f"no demo episodes in {path!r}")
    return torch.cat([e.to_tensordict() for e in eps], 0)


def shape_progress_rewards(transitions: TensorDictBase, gamma: float, weight: float = 1.0) -> TensorDictBase:
    """Flat transitions (whole episodes in time order) with the progress-shaped reward of
    :class:`~ur7e_envs.wrappers.ProgressShapedReward`: ``r + gamma * Phi(s') - Phi(s)``,
    ``Phi = weight * progress``, ``Phi = 0`` at a terminal state.

    ``Phi(s_t)`` is the previous step's ``("next", "progress")`` within an episode; an episode's
    first state has no stored progress, its own ``("next", "progress")`` stands in (one step per
    episode shaped by about ``(gamma - 1) * Phi`` instead of the true difference).

    Args:
        transitions: ``[N]`` transitions with ``("next", "reward" | "progress" | "done" | "terminated")``.
        gamma: the learner's discount.
        weight: the potential's scale.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"reward": torch.tensor([[0.0], [1.0]]), "progress": torch.tensor([[0.5], [1.0]]),
        ...     "done": torch.tensor([[False], [True]]), "terminated": torch.tensor([[False], [True]])}}, [2])
        >>> [round(r, 4) for r in shape_progress_rewards(td, gamma=0.9)["next", "reward"].flatten().tolist()]
        [-0.05, 0.5]
    """
    out = transitions.clone()
    nxt = transitions["next"]
    progress = nxt["progress"].reshape(-1).to(torch.float32)
    done = nxt["done"].reshape(-1).bool()
    terminated = nxt.get("terminated", nxt["done"]).reshape(-1).bool()
    start = torch.ones_like(done)
    start[1:] = done[:-1]  # a step after an episode's last one starts the next episode
    phi_next = torch.where(terminated, torch.zeros_like(progress), weight * progress)
    phi = torch.where(start, weight * progress, weight * torch.roll(progress, 1))
    reward = nxt["reward"]
    out.set(("next", "reward"), (reward.reshape(-1) + gamma * phi_next - phi).reshape(reward.shape).to(reward.dtype))
    return out
