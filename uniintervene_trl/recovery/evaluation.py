"""Recovery rate in simulation: restore logged failure states and count how often recovery recovers.

What the paper could not measure on a real robot: put the robot back into the state where the
trigger labels fire on a held-out rollout (replaying the logged actions from the episode's reset
seed, then :meth:`~ur7e_envs.base.UR7eTaskEnv.get_state`), run up to ``chunks`` recovery chunks
of ``H = 8`` open-loop actions (retrieve a goal, decode a chunk, execute it), and count a
**recovery** when the privileged true progress rises by at least ``min_rise`` above its value at
the failure state (or the task succeeds) before any unsafe step. Baselines run from the same
snapshots: ``zero`` (doing nothing: zero motion, the gripper command held), ``logged`` (the
actions the rollout actually took next) and any other chunk source (e.g. the ``goal=False``
ablation).

The episodes run on the bare task env (``env.unwrapped``: no time limit, no operator), so a
failure state near the horizon still gets its full ``chunks x H`` steps.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from ur7e_envs.types import STATE_KEY

from .._keys import INSTRUCTION_EMBEDDING_KEY, OBSERVATION_KEY, PIXEL_KEYS
from ..data.labels import MiningConfig
from ..data.rollouts import RolloutDataset
from .audit import trigger_steps
from .build import ScoredEpisode

logger = logging.getLogger(__name__)

__all__ = ["FailureState", "RecoveryTrial", "failure_states", "ChunkSource", "run_recovery_trials",
           "recovery_rates"]

#: ``f(td) -> [H, 7]`` actions: a chunk source called with the current observation TensorDict
ChunkSource = Callable[[TensorDictBase], np.ndarray]


@dataclass
class FailureState:
    """A restorable failure state of a logged episode.

    Attributes:
        episode_id: index into the dataset's metas.
        t: the step (the state is ``o_t``, before action ``a_t``).
        snapshot: :meth:`get_state` of the task env at ``o_t``.
        progress: the privileged progress at ``o_t``.
        logged_actions: the actions the rollout took from ``t`` on (``[<= chunks*H, 7]``).
    """

    episode_id: int
    t: int
    snapshot: dict
    progress: float
    logged_actions: np.ndarray


@dataclass
class RecoveryTrial:
    """The outcome of one chunk source from one failure state."""

    recovered: bool
    rise: float
    unsafe: bool
    steps: int
    chunks: int
    invalid_chunks: int = 0


def _first_of_runs(steps: np.ndarray) -> np.ndarray:
    if steps.size == 0:
        return steps
    keep = np.ones(steps.size, dtype=bool)
    keep[1:] = np.diff(steps) > 1
    return steps[keep]


def failure_states(env, dataset: RolloutDataset, episodes: Sequence[ScoredEpisode], *, max_states: int = 60,
                   horizon: int = 16, mining: MiningConfig | None = None, seed: int = 0,
                   replay_atol: float = 1e-4, steps: Mapping[int, Sequence[int]] | None = None
                   ) -> list[FailureState]:
    """Snapshots of the steps where the mined trigger labels fire on held-out rollouts.

    One state per trigger event (the first step of each run of consecutive labels), sampled
    (seeded) down to ``max_states`` over all episodes. Each episode is replayed from its reset
    seed with its logged executed actions; an episode whose replay drifts from the log by more
    than ``replay_atol`` is skipped (logged).

    Args:
        env: the task env (``ur7e_envs.make(task, obs_mode=...)``; its ``unwrapped`` is used).
        dataset: the rollouts the episodes come from (for the reset seeds).
        episodes: the scored held-out episodes.
        max_states: at most this many states.
        horizon: how many logged actions to keep per state (the ``logged`` baseline).
        mining: the trigger-label rules.
        seed: sampling seed.
        replay_atol: replay tolerance on the state vector.
        steps: explicit steps per episode (position in ``episodes`` -> steps) instead of the
            mined trigger events.
    """
    base = env.unwrapped
    if steps is None:
        events = [(k, int(t)) for k, ep in enumerate(episodes) for t in _first_of_runs(trigger_steps(ep, mining))]
    else:
        events = [(int(k), int(t)) for k, ts in steps.items() for t in ts]
    rng = np.random.default_rng(seed)
    if len(events) > max_states:
        events = [events[i] for i in sorted(rng.choice(len(events), max_states, replace=False))]
    by_episode: dict[int, list[int]] = {}
    for k, t in events:
        by_episode.setdefault(k, []).append(t)
    out = []
    for k, ts in by_episode.items():
        ep = episodes[k]
        meta = dataset.metas[ep.episode_id]
        if meta.get("seed") is None:
            logger.warning("episode %d has no reset seed; skipped", ep.episode_id)
            continue
        obs, _ = base.reset(seed=int(meta["seed"]))
        logged = ep.obs.get("observation").numpy()
        actions = ep.actions.numpy()
        wanted = set(ts)
        ok = True
        for t in range(max(ts) + 1):
            if not np.allclose(obs["state"], logged[t], atol=replay_atol):
                logger.warning("episode %d: replay drifts from the log at step %d (max diff %.2e); skipped",
                               ep.episode_id, t, float(np.abs(obs["state"] - logged[t]).max()))
                ok = False
                break
            if t in wanted:
                out.append(FailureState(ep.episode_id, t, base.get_state(), float(ep.progress[t]),
                                        actions[t:t + horizon].copy()))
            obs, *_ = base.step(actions[t])
        if not ok:
            out = [s for s in out if s.episode_id != ep.episode_id]
    return out


def _observation_td(obs: Mapping[str, np.ndarray], instruction: torch.Tensor | None) -> TensorDictBase:
    td = TensorDict({OBSERVATION_KEY: torch.as_tensor(obs[STATE_KEY], dtype=torch.float32)}, [])
    for k in PIXEL_KEYS:
        if k in obs:
            td.set(k, torch.as_tensor(obs[k]))
    if instruction is not None:
        td.set(INSTRUCTION_EMBEDDING_KEY, instruction)
    return td


def run_recovery_trials(env, states: Sequence[FailureState], source: ChunkSource | str, *, chunks: int = 2,
                        horizon: int = 8, min_rise: float = 0.2, instruction: torch.Tensor | None = None,
                        execute: int | None = None) -> list[RecoveryTrial]:
    """Run one chunk source from every failure state.

    Args:
        env: the task env (its ``unwrapped`` is restored and stepped).
        states: from :func:`failure_states`.
        source: a :data:`ChunkSource`, or ``"zero"`` / ``"logged"``, or ``"expert"`` (the task's
            scripted expert, closed-loop: a privileged reference, not a baseline).
        chunks: the trial's budget in chunks: ``chunks * horizon`` steps.
        horizon: ``H``.
        min_rise: the progress rise that counts as a recovery.
        instruction: the instruction embedding written into the observation TensorDict.
        execute: steps run of each decoded chunk before the next one is decoded from the state
            they ended in (receding horizon: Diffusion Policy's action horizon, ACT without its
            temporal ensemble); ``None`` or ``horizon``: each chunk runs whole, open-loop (the
            paper). The step budget is the same either way. A source with a ``reset()`` method
            (e.g. one that holds its retrieved goal) has it called at the start of every
            ``horizon``-step window, so re-decoded chunks inside a window share that state, as
            the online transform keeps one goal per trigger.
    """
    execute = horizon if execute is None else int(execute)
    if not 1 <= execute <= horizon:
        raise ValueError(f"execute must be in [1, horizon={horizon}], got {execute}")
    base = env.unwrapped
    budget = chunks * horizon
    trials = []
    for st in states:
        base.set_state(st.snapshot)
        obs = base.last_observation()
        p0, best, unsafe, steps, invalid = st.progress, st.progress, False, 0, 0
        success, done_chunks, truncated, window = False, 0, False, -1
        while steps < budget and not (unsafe or success or best - p0 >= min_rise or truncated):
            if steps // horizon != window:
                window = steps // horizon
                if hasattr(source, "reset"):
                    source.reset()
            if source == "expert":
                chunk = None
            elif source == "zero":
                chunk = np.zeros((horizon, 7))
            elif source == "logged":
                chunk = st.logged_actions[steps:steps + horizon]
                if chunk.shape[0] < horizon:
                    chunk = np.concatenate([chunk, np.zeros((horizon - chunk.shape[0], 7))], 0)
            else:
                chunk = np.asarray(source(_observation_td(obs, instruction)), dtype=np.float64).reshape(horizon, -1)
                if not np.isfinite(chunk).all():  # an undecodable chunk under the "hold" fallback: stop
                    invalid += 1
                    chunk = np.zeros((horizon, 7))
            done_chunks += 1
            for k in range(min(execute, budget - steps)):
                a = base.expert_action() if chunk is None else chunk[k]
                obs, _, terminated, truncated, info = base.step(np.clip(a, -1.0, 1.0))
                steps += 1
                unsafe |= bool(info.get("unsafe", False))
                best = max(best, float(info["progress"]))
                success |= bool(info.get("success", False))
                if unsafe or success or best - p0 >= min_rise or truncated:
                    break
        rise = best - p0
        trials.append(RecoveryTrial((success or rise >= min_rise) and not unsafe, rise, unsafe, steps, done_chunks,
                                    invalid))
    return trials


def recovery_rates(results: Mapping[str, Sequence[RecoveryTrial]]) -> dict[str, dict[str, float]]:
    """Per source: ``rate`` (share recovered), ``unsafe`` (share with an unsafe step), mean ``rise``, ``states``."""
    out = {}
    for name, trials in results.items():
        n = len(trials)
        out[name] = {"states": n,
                     "rate": float(np.mean([t.recovered for t in trials])) if n else float("nan"),
                     "unsafe": float(np.mean([t.unsafe for t in trials])) if n else float("nan"),
                     "rise": float(np.mean([t.rise for t in trials])) if n else float("nan"),
                     "invalid_chunks": int(sum(t.invalid_chunks for t in trials))}
    return out

