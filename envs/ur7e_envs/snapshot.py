"""Snapshots of a UR7e env: :class:`SnapshotMixin` (``get_state`` / ``set_state``), :func:`capture`, :func:`restore`.

:meth:`SnapshotMixin.get_state` / :meth:`SnapshotMixin.set_state` (methods of every
:class:`~ur7e_envs.base.UR7eTaskEnv`) cover the task env itself (physics, controller, step
counter, task bookkeeping, RNG); a task declares its own bookkeeping in ``_snapshot_attrs``,
``_snapshot_model_fields`` and ``_snapshot_config_attrs`` (or overrides ``_task_state``). The
wrappers ``gym.make`` adds keep state of their own: ``TimeLimit`` counts ``_elapsed_steps``
(it truncates the episode at the horizon), ``OrderEnforcing`` refuses ``step`` before a
``reset`` and ``PassiveEnvChecker`` compares the first step's data with the reset's.
:func:`capture` / :func:`restore` also save / set those, so that an env restored from a
snapshot taken at step ``k`` truncates at the same step as the original and may be stepped
without a reset.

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

import copy
import dataclasses
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

__all__ = ["SNAPSHOT_PHYSICS", "SNAPSHOT_VERSION", "SnapshotMixin", "capture", "restore", "wrapper_chain"]

#: the MuJoCo state a snapshot holds: every input of ``mj_step`` (time, qpos, qvel, act,
#: actuator history, qacc_warmstart, ctrl, qfrc_applied, xfrc_applied, eq_active, mocap pose,
#: userdata, plugin state, plastic state)
SNAPSHOT_PHYSICS = mujoco.mjtState.mjSTATE_INTEGRATION
#: layout version of :meth:`SnapshotMixin.get_state` dicts
SNAPSHOT_VERSION = 1
#: model sizes a snapshot must match
_SNAPSHOT_SIZES = ("nq", "nv", "nu", "na", "nbody", "ngeom", "nsite", "nmocap", "neq", "nsensordata")
#: mjData arrays computed *from* the state (kinematics, velocities, forces, sensors). Between
#: steps they are those of the last substep's forward pass (one substep older than ``qpos``),
#: and the controller, the task hooks and the experts read them before the next physics step,
#: so a snapshot keeps them as they are instead of recomputing them.
_DERIVED_FIELDS = (
    "xpos", "xquat", "xmat", "xipos", "ximat", "xanchor", "xaxis", "geom_xpos", "geom_xmat",
    "geom_xquat", "site_xpos", "site_xmat", "site_xquat", "cam_xpos", "cam_xmat", "light_xpos",
    "light_xdir", "subtree_com", "cdof", "cinert", "flexvert_xpos", "flexedge_length", "ten_length",
    "actuator_length", "cvel", "cdof_dot", "flexedge_velocity", "ten_velocity", "actuator_velocity",
    "subtree_linvel", "subtree_angmom", "qfrc_bias", "qfrc_spring", "qfrc_damper", "qfrc_gravcomp",
    "qfrc_fluid", "qfrc_passive", "qfrc_actuator", "actuator_force", "act_dot", "qfrc_smooth",
    "qacc_smooth", "qfrc_constraint", "qacc", "cacc", "cfrc_int", "cfrc_ext", "sensordata", "energy",
)


class SnapshotMixin:
    """``get_state`` / ``set_state`` of :class:`~ur7e_envs.base.UR7eTaskEnv` (its first base class).

    The host env provides ``model``, ``data``, ``controller``, ``control``, ``task_name``,
    ``obs_mode``, ``image_size``, ``_steps``, ``_status``, ``_last_obs`` and ``np_random``; it
    calls :meth:`_init_snapshot` once the model exists, :meth:`_record_last_substep` before the
    last physics substep of a step, stores the state at the end of each step in ``_step_end``
    and sets ``_replay_valid`` (whether the last substep can be recomputed).
    """

    #: task attributes that change during an episode (set in ``_reset_task``, the physics hooks,
    #: ``_evaluate`` or the expert); :meth:`get_state` deep-copies them (``_task_state``)
    _snapshot_attrs: ClassVar[tuple[str, ...]] = ()
    #: MjModel arrays the task rewrites at run time (object placement, welds, visibility);
    #: :meth:`get_state` copies them whole. ``eq_data``: :meth:`activate_weld` rewrites it
    _snapshot_model_fields: ClassVar[tuple[str, ...]] = ("eq_data",)
    #: constructor options a snapshot must match (e.g. ``allow_release``)
    _snapshot_config_attrs: ClassVar[tuple[str, ...]] = ()

    def _init_snapshot(self) -> None:
        """Allocate the snapshot bookkeeping (called once the model exists)."""
        # snapshot bookkeeping: the physics state (and rewritable model arrays) before the last
        # substep of the last step, and the physics state at the end of that step
        n_state = mujoco.mj_stateSize(self.model, SNAPSHOT_PHYSICS)
        self._pre_substep = np.zeros(n_state)
        self._pre_substep_model = {k: np.array(getattr(self.model, k)) for k in self._snapshot_model_fields}
        self._step_end = np.zeros(n_state)
        self._replay_valid = False

    def _record_last_substep(self) -> None:
        """Keep the physics state (and rewritable model arrays) the last substep starts from."""
        mujoco.mj_getState(self.model, self.data, self._pre_substep, SNAPSHOT_PHYSICS)
        for k, v in self._pre_substep_model.items():
            np.copyto(v, getattr(self.model, k))

    def _task_state(self) -> dict[str, Any]:
        """The task's bookkeeping for :meth:`get_state`: deep copies of :attr:`_snapshot_attrs`.

        Override (extending ``super()``'s dict) for state that is not a plain attribute.
        """
        return {k: copy.deepcopy(getattr(self, k)) for k in self._snapshot_attrs}

    def _set_task_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`_task_state` dict (deep-copied, so the snapshot stays reusable)."""
        for k in self._snapshot_attrs:
            setattr(self, k, copy.deepcopy(state[k]))

    def _snapshot_config(self) -> dict[str, Any]:
        """Construction options that change the dynamics or the observation."""
        cfg: dict[str, Any] = {"control": dataclasses.asdict(self.control)}
        if self.obs_mode != "state":
            cfg["image_size"] = self.image_size
        cfg.update({k: copy.deepcopy(getattr(self, k)) for k in self._snapshot_config_attrs})
        return cfg

    def get_state(self) -> dict[str, Any]:
        """Snapshot of everything that decides the env's future, as a plain picklable dict.

        Restoring it with :meth:`set_state` and stepping with the same actions reproduces the
        original observations, rewards, ``terminated`` / ``truncated`` and ``info`` exactly
        (and the scripted expert's actions). The dict holds copies (numpy arrays, Python
        scalars, dicts); stepping or mutating the env afterwards does not change it.

        Contents: ``physics`` (``mj_getState`` with :data:`SNAPSHOT_PHYSICS`: time, qpos, qvel,
        act, qacc_warmstart, ctrl, applied forces, eq_active, mocap pose, userdata, plugin
        state); ``model`` (the MjModel arrays the task rewrites at run time, e.g. weld
        ``eq_data``, object placement and visibility); ``derived`` (kinematics, velocities and
        sensors as the last physics step left them, one substep older than ``qpos``);
        ``last_substep`` (the state that substep started from, to recompute its contacts; ``None``
        after a reset); ``controller`` (pose-limit anchor; its target and gripper command are the
        mocap pose and ``ctrl``); ``steps``, ``status``, ``last_obs``; ``rng`` (``np_random``'s
        bit generator state); ``task_state`` (the task's bookkeeping, :meth:`_task_state`); and
        what :meth:`set_state` checks: ``version``, ``task``, ``obs_mode``, ``sizes`` (nq, nv,
        nmocap, neq, ...) and ``config`` (control parameters, task options).

        It covers this env only: wrappers keep their own state (``TimeLimit``'s elapsed steps:
        use :func:`ur7e_envs.snapshot.capture` / :func:`~ur7e_envs.snapshot.restore`; the
        simulated operator's state is not included).

        Returns:
            The snapshot dict.

        Raises:
            RuntimeError: before the first :meth:`reset`.

        Examples:
            >>> import ur7e_envs
            >>> env = ur7e_envs.make("Reach").unwrapped
            >>> _ = env.reset(seed=0)
            >>> snap = env.get_state()
            >>> a = [0.5, 0.0, -0.5, 0.0, 0.0, 0.0, 0.0]
            >>> first = [env.step(a)[0]["state"] for _ in range(3)]
            >>> env.set_state(snap)
            >>> again = [env.step(a)[0]["state"] for _ in range(3)]
            >>> all((x == y).all() for x, y in zip(first, again)), snap["task"], snap["steps"]
            (True, 'Reach', 0)
        """
        if self._last_obs is None:
            raise RuntimeError("call reset() before get_state()")
        m, d = self.model, self.data
        physics = np.zeros(mujoco.mj_stateSize(m, SNAPSHOT_PHYSICS))
        mujoco.mj_getState(m, d, physics, SNAPSHOT_PHYSICS)
        # the last substep can be recomputed if nothing touched the state since the step
        replay = self._replay_valid and np.array_equal(physics, self._step_end)
        rng = None
        if self._np_random is not None:
            bg = self._np_random.bit_generator
            rng = {"bit_generator": type(bg).__name__, "state": copy.deepcopy(bg.state),
                   "seed": copy.deepcopy(getattr(self, "_np_random_seed", None))}
        return {
            "version": SNAPSHOT_VERSION,
            "task": self.task_name,
            "obs_mode": self.obs_mode,
            "sizes": {k: int(getattr(m, k)) for k in _SNAPSHOT_SIZES},
            "config": self._snapshot_config(),
            "physics_spec": int(SNAPSHOT_PHYSICS),
            "physics": physics,
            "model": {k: np.array(getattr(m, k)) for k in self._snapshot_model_fields},
            "last_substep": (
                {"physics": self._pre_substep.copy(),
                 "model": {k: v.copy() for k, v in self._pre_substep_model.items()}}
                if replay else None
            ),
            "derived": {k: np.array(getattr(d, k)) for k in _DERIVED_FIELDS if hasattr(d, k)},
            "controller": self.controller.get_state(),
            "steps": int(self._steps),
            "status": dataclasses.asdict(self._status),  # deep copy
            "last_obs": {k: v.copy() for k, v in self._last_obs.items()},
            "rng": rng,
            "task_state": self._task_state(),
        }

    def _snapshot_problems(self, state: Any) -> list[str]:
        """Why ``state`` cannot be restored into this env (empty: it can)."""
        keys = ("version", "task", "obs_mode", "sizes", "config", "physics_spec", "physics", "model",
                "last_substep", "derived", "controller", "steps", "status", "last_obs", "rng", "task_state")
        if not isinstance(state, dict) or any(k not in state for k in keys):
            missing = [k for k in keys if not isinstance(state, dict) or k not in state]
            return [f"not a get_state() dict (missing {', '.join(missing)})"]
        m = self.model
        out = []
        if state["version"] != SNAPSHOT_VERSION:
            out.append(f"layout version {state['version']!r} (this code reads {SNAPSHOT_VERSION})")
        if state["task"] != self.task_name:
            out.append(f"task {state['task']!r} (this env: {self.task_name!r})")
        if state["obs_mode"] != self.obs_mode:
            out.append(f"obs_mode {state['obs_mode']!r} (this env: {self.obs_mode!r})")
        for k in _SNAPSHOT_SIZES:
            if state["sizes"].get(k) != int(getattr(m, k)):
                out.append(f"model size {k}={state['sizes'].get(k)} (this env: {int(getattr(m, k))})")
        n = mujoco.mj_stateSize(m, SNAPSHOT_PHYSICS)
        if state["physics_spec"] != int(SNAPSHOT_PHYSICS) or np.shape(state["physics"]) != (n,):
            out.append(f"physics state spec {state['physics_spec']} / size {np.shape(state['physics'])} "
                       f"(this env: {int(SNAPSHOT_PHYSICS)} / ({n},))")
        cfg = self._snapshot_config()
        for k in sorted(set(cfg) | set(state["config"])):
            if state["config"].get(k) != cfg.get(k):
                out.append(f"config {k}={state['config'].get(k)!r} (this env: {cfg.get(k)!r})")
        if set(state["model"]) != set(self._snapshot_model_fields):
            out.append(f"model fields {sorted(state['model'])} (this env: {sorted(self._snapshot_model_fields)})")
        for k, v in {**state["model"], **state["derived"]}.items():
            cur = getattr(m, k, None) if k in state["model"] else getattr(self.data, k, None)
            if cur is None or np.shape(v) != np.shape(cur):
                out.append(f"array {k} of shape {np.shape(v)} (this env: {np.shape(cur) if cur is not None else 'none'})")
        return out

    def set_state(self, state: dict[str, Any]) -> None:
        """Put the env back into a :meth:`get_state` snapshot.

        The env may have been reset with another seed, stepped, or never reset: afterwards
        :meth:`step` continues exactly as it did from the snapshot. The snapshot is copied, not
        referenced, so it can be restored any number of times. Physics: ``mj_setState`` of the
        snapshot's state, then its derived arrays (kinematics, sensors as the last step left
        them) and contacts (the last substep's forward pass recomputed from the state it
        started from; ``mj_forward`` for a snapshot taken right after a reset).

        Args:
            state: a dict returned by :meth:`get_state` of an env of the same task, obs mode,
                model and configuration (possibly pickled and loaded).

        Raises:
            ValueError: the snapshot does not fit this env (another task, obs mode, model size,
                control configuration or task option; the message names each mismatch).

        Examples:
            >>> import ur7e_envs
            >>> env = ur7e_envs.make("Reach").unwrapped
            >>> _ = env.reset(seed=0); _ = env.step(env.expert_action())
            >>> snap = env.get_state()
            >>> other = ur7e_envs.make("Reach").unwrapped; _ = other.reset(seed=1)
            >>> other.set_state(snap)
            >>> a = env.expert_action()
            >>> bool((env.step(a)[0]["state"] == other.step(a)[0]["state"]).all())
            True
            >>> ur7e_envs.make("PickEggplant").unwrapped.set_state(snap)  # doctest: +ELLIPSIS
            Traceback (most recent call last):
            ...
            ValueError: PickEggplant.set_state: the snapshot does not fit this env: task 'Reach' (this env: 'PickEggplant'); ...
        """
        problems = self._snapshot_problems(state)
        if problems:
            raise ValueError(f"{self.task_name}.set_state: the snapshot does not fit this env: " + "; ".join(problems))
        m, d = self.model, self.data
        last = state["last_substep"]
        if last is not None:
            # recompute the last substep's forward pass from the state it started from: it
            # rebuilds the contacts and constraint forces (arena data no array copy restores)
            self._set_model_arrays(last["model"])
            mujoco.mj_setState(m, d, np.ascontiguousarray(last["physics"], dtype=np.float64), SNAPSHOT_PHYSICS)
            mujoco.mj_forward(m, d)
        self._set_model_arrays(state["model"])
        mujoco.mj_setState(m, d, np.ascontiguousarray(state["physics"], dtype=np.float64), SNAPSHOT_PHYSICS)
        if last is None:
            mujoco.mj_forward(m, d)
        for k, v in state["derived"].items():
            getattr(d, k)[...] = v
        self.controller.set_state(state["controller"])
        self._steps = int(state["steps"])
        self._status = type(self._status)(**copy.deepcopy(state["status"]))  # a TaskStatus
        self._last_obs = {k: np.array(v) for k, v in state["last_obs"].items()}
        rng = state["rng"]
        if rng is None:
            self._np_random = None
        else:
            gen = np.random.Generator(getattr(np.random, rng["bit_generator"])())
            gen.bit_generator.state = copy.deepcopy(rng["state"])
            self._np_random = gen
            self._np_random_seed = copy.deepcopy(rng["seed"])
        self._set_task_state(state["task_state"])
        # a get_state() right away gives an equivalent snapshot
        if last is not None:
            self._pre_substep[:] = last["physics"]
            for k, v in self._pre_substep_model.items():
                np.copyto(v, last["model"][k])
        mujoco.mj_getState(m, d, self._step_end, SNAPSHOT_PHYSICS)
        self._replay_valid = last is not None

    def _set_model_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        for k, v in arrays.items():
            getattr(self.model, k)[...] = v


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
