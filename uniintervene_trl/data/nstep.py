"""N-step transitions of one episode (TorchRL ``MultiStep`` layout: ``steps_to_next_obs``).

:func:`nstep_transitions` turns the one-step transitions of a complete episode into n-step
ones: the reward becomes the discounted sum of the next ``k <= n`` rewards, the ``"next"``
entries (next observation, done / terminated / truncated, success, ...) those of the
transition ``k - 1`` steps later, and ``"steps_to_next_obs" = k`` tells the learner to
bootstrap with ``gamma ** k`` (:class:`~uniintervene_trl.objectives.SACLearner`, and
TorchRL's TD(0) estimator, read it). Near the end of the episode ``k`` shrinks: sums stop at
the episode's last transition, which keeps its terminated flag.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["nstep_transitions"]


def nstep_transitions(episode: TensorDictBase, n: int, gamma: float) -> TensorDictBase:
    """The n-step transitions of one complete episode (same length, time order kept).

    Row ``t`` of the output, with ``j = min(t + n - 1, T - 1)`` and ``k = j - t + 1``:

    - root entries (observations, ``action``, ``intervener``, ``policy_action``, ...): row
      ``t``'s, unchanged;
    - ``("next", "reward")``: ``sum_{i < k} gamma**i * reward[t + i]``;
    - every other ``"next"`` entry (observations, ``done``, ``terminated``,
      ``truncated``, ``success``, ...): row ``j``'s;
    - ``"steps_to_next_obs"``: ``k`` (``int64``, shape ``[T, 1]``).

    ``n = 1`` returns the transitions as they are, with ``steps_to_next_obs = 1``. The
    input is not modified.

    Args:
        episode: one episode of transitions ``[T]``, in time order.
        n: maximum number of rewards summed (>= 1).
        gamma: discount (in ``(0, 1]``).

    Returns:
        The n-step transitions ``[T]``.

    Raises:
        ValueError: bad ``n`` / ``gamma``, a batch that is not 1-D, or a ``done`` before
            the last transition (more than one episode).

    Examples:
        >>> from tensordict import TensorDict
        >>> ep = TensorDict({"observation": torch.arange(4.).unsqueeze(-1), "next": {
        ...     "observation": torch.arange(1., 5.).unsqueeze(-1), "reward": torch.ones(4, 1),
        ...     "done": torch.tensor([[False], [False], [False], [True]])}}, [4])
        >>> out = nstep_transitions(ep, 2, 0.5)
        >>> out["next", "reward"].squeeze(-1).tolist(), out["steps_to_next_obs"].squeeze(-1).tolist()
        ([1.5, 1.5, 1.5, 1.0], [2, 2, 2, 1])
        >>> out["next", "observation"].squeeze(-1).tolist(), out["next", "done"].squeeze(-1).tolist()
        ([2.0, 3.0, 4.0, 4.0], [False, False, True, True])
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if not 0 < gamma <= 1:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    if episode.batch_dims != 1:
        raise ValueError(f"expected one episode with batch shape [T], got {tuple(episode.batch_size)}")
    T = episode.shape[0]
    nxt = episode.get("next")
    done = nxt.get("done", None)
    if done is not None and T > 1 and bool(done[:-1].any()):
        raise ValueError("the episode has a done before its last transition: pass one episode at a time")
    out = episode.clone(recurse=False)
    t = torch.arange(T, device=episode.device)
    j = (t + n - 1).clamp_max(T - 1)
    k = j - t + 1
    if n > 1 and T > 0:
        reward = nxt.get("reward")
        new_next = nxt[j]
        total = torch.zeros_like(reward)
        for i in range(n):
            idx = t + i
            valid = (idx < T).reshape(-1, *([1] * (reward.dim() - 1)))
            total = total + torch.where(valid, (gamma**i) * reward[idx.clamp_max(T - 1)], torch.zeros_like(reward))
        new_next.set("reward", total)
        out.set("next", new_next)
    out.set("steps_to_next_obs", k.unsqueeze(-1).to(torch.int64))
    return out
