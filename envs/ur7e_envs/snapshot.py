"""Snapshots of a wrapped UR7e env: :func:`capture` and :func:`restore`.

:meth:`~ur7e_envs.base.UR7eTaskEnv.get_state` / :meth:`~ur7e_envs.base.UR7eTaskEnv.set_state`
cover the task env itself (physics, controller, step counter, task bookkeeping, RNG). The
wrappers ``gym.make`` adds keep state of their own: ``TimeLimit`` counts ``_elapsed_steps``
(it truncates the episode at the horizon), ``OrderEnforcing`` refuses ``step`` before a
``reset`` and ``PassiveEnvChecker`` compares the first step's data with the reset's. These
helpers also save / set those, so that an env restored from a snapshot taken at step ``k``
truncates at the same step as the original and may be stepped without a reset.

Out of scope: any other wrapper's state, in particular the simulated operator's
(:class:`~ur7e_envs.operator.OperatorWrapper`: its intervention state and RNG are not saved);
wrap a restored env in a fresh one if needed.

Examples:
    >>> import numpy as np, ur7e_envs
    >>> env = ur7e_envs.make("Reach")
    >>> _ = env.reset(seed=0)
    >>> for _ in range(45):
    ...     _ = env.step(np.zeros(7))
    >>> snap = capture(env)  # 5 steps before the horizon (50)
    >>> other = ur7e_envs.make("Reach")  # never reset
    >>> restore(other, snap)
    >>> [other.step(np.zeros(7))[3] for _ in range(5)]  # truncated at the same step
    [False, False, False, False, True]
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

__all__ = ["capture", "restore", "wrapper_chain"]


def wrapper_chain(env: gym.Env) -> list[gym.Env]:
    """``env`` and the envs it wraps, outermost first (the last one is ``env.unwrapped``)."""
    out = [env]
    while isinstance(out[-1], gym.Wrapper):
        out.append(out[-1].env)
    return out


def capture(env: gym.Env) -> dict[str, Any]:
    """Snapshot of ``env.unwrapped`` (:meth:`~ur7e_envs.base.UR7eTaskEnv.get_state`) plus
    the ``TimeLimit`` step count of the wrapper chain (``state["wrappers"]``).

    Args:
        env: a UR7e env, wrapped or not.

    Returns:
        The snapshot dict (plain, picklable); :func:`restore` puts it back.
    """
    state = env.unwrapped.get_state()
    elapsed = None
    for w in wrapper_chain(env):
        if isinstance(w, TimeLimit) and w._elapsed_steps is not None:
            elapsed = int(w._elapsed_steps)
            break
    state["wrappers"] = {"time_limit_elapsed_steps": elapsed}
    return state


def restore(env: gym.Env, state: dict[str, Any]) -> None:
    """Put a (wrapped) UR7e env back into a snapshot.

    Calls :meth:`~ur7e_envs.base.UR7eTaskEnv.set_state` on ``env.unwrapped``, then sets every
    ``TimeLimit`` in the chain to the snapshot's elapsed steps (those saved by :func:`capture`,
    else the task env's step counter ``state["steps"]``), marks every ``OrderEnforcing`` as
    reset and gives a never-reset ``PassiveEnvChecker`` the snapshot's observation as the reset
    data its first-step check compares with. Other wrappers are left as they are.

    Args:
        env: a UR7e env, wrapped or not, of the snapshot's task and configuration.
        state: a :func:`capture` or ``get_state()`` dict.

    Raises:
        ValueError: the snapshot does not fit the env (see ``set_state``).
    """
    env.unwrapped.set_state(state)
    elapsed = (state.get("wrappers") or {}).get("time_limit_elapsed_steps")
    if elapsed is None:
        elapsed = int(state["steps"])
    for w in wrapper_chain(env):
        if isinstance(w, TimeLimit):
            w._elapsed_steps = elapsed
        elif isinstance(w, OrderEnforcing):
            w._has_reset = True
        elif isinstance(w, PassiveEnvChecker) and not w.checked_step and getattr(w, "_previous_data", 0) is None:
            w._previous_data = ({k: v.copy() for k, v in state["last_obs"].items()}, {})
