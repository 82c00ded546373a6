"""Prior rollouts for the value critic: the scripted expert with injected perturbations, successes and failures.

:func:`collect_rollouts` (``recipes/collect_rollouts.py``) runs the scripted expert with
injected perturbations (:class:`~uniintervene_trl.collectors.policies.PerturbedExpertPolicy`)
through :func:`~uniintervene_trl.envs.make_env`, so the episodes come out of the same env,
tagging (:func:`~uniintervene_trl.data.replay.tag_transitions`) and log as the HIL-SERL ones,
plus a per-step ``perturbation`` key (:data:`~uniintervene_trl.data.rollouts.PERTURBATIONS`,
0 = none). :class:`~uniintervene_trl.data.rollouts.RolloutDataset` loads them (and HIL-SERL
runs) for training.

Each episode follows one of four modes (:class:`RolloutConfig`): ``clean`` (no perturbation),
``transient`` (finite perturbations the closed-loop expert recovers from, mostly successes),
``persistent`` (the last perturbation lasts until the horizon: failures) and ``corrected``
(the simulated operator, :class:`~ur7e_envs.operator.OperatorWrapper`, watches; the last
perturbation lasts until it takes over, so those episodes carry ``intervener = 2`` steps
right after a stagnation).
"""

from __future__ import annotations

import json
import logging
import os
import time
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase

from .. import _keys
from .._keys import ROLLOUT_SEED_BASE, ObsMode
from ..data.episodes import EpisodeLog, select_transition_keys
from ..data.replay import AGENT, HUMAN, tag_transitions
from ..data.rollouts import PERTURBATION_KEY
from .policies import PerturbationConfig, PerturbedExpertPolicy, _check_probs, _choice

if TYPE_CHECKING:
    from ur7e_envs.operator import OperatorConfig

__all__ = ["EPISODE_MODES", "ROLLOUT_SOURCE", "EpisodeMode", "RolloutConfig", "collect_rollouts", "sample_plan"]

logger = logging.getLogger(__name__)

EpisodeMode = Literal["clean", "transient", "persistent", "corrected"]
EPISODE_MODES: tuple[str, ...] = ("clean", "transient", "persistent", "corrected")
ROLLOUT_SOURCE = "collect_rollouts"  # the "source" of every episode this module logs (HIL-SERL logs carry none)


@dataclass(frozen=True)
class RolloutConfig:
    """The episode mix of :func:`collect_rollouts`.

    Args:
        modes: probability of each episode mode (normalized): ``clean`` (the expert alone),
            ``transient`` (finite perturbations), ``persistent`` (the last perturbation lasts
            until the horizon, so the episode fails), ``corrected`` (run with the simulated
            operator; the last perturbation lasts until it takes over). The failure rate is
            about ``persistent`` (less the persistent perturbations that happen to finish the
            task: a jitter that lifts a grasped eggplant, a jam that seats the plug) plus
            the transient perturbations the expert cannot undo (a dropped RAM module); the
            defaults give 30-50 % failures depending on the task.
        events: ``(low, high)`` number of perturbations (inclusive) of a non-clean episode.
        perturbation: the perturbations.
        operator: the simulated operator of ``corrected`` episodes (``None``: the default
            :class:`~ur7e_envs.operator.OperatorConfig`).
        max_episode_steps: horizon override (``None``: the task's horizon).

    Examples:
        >>> RolloutConfig(modes={"persistent": 1.0}).modes
        {'persistent': 1.0}
    """

    modes: Mapping[str, float] = field(
        default_factory=lambda: {"clean": 0.1, "transient": 0.2, "persistent": 0.55, "corrected": 0.15})
    events: tuple[int, int] = (1, 2)
    perturbation: PerturbationConfig = field(default_factory=PerturbationConfig)
    operator: OperatorConfig | None = None
    max_episode_steps: int | None = None

    def __post_init__(self):
        _check_probs("RolloutConfig.modes", self.modes, EPISODE_MODES)
        if not 1 <= self.events[0] <= self.events[1]:
            raise ValueError(f"RolloutConfig.events must satisfy 1 <= low <= high, got {self.events}")

    def to_dict(self) -> dict:
        """JSON-serializable form."""
        return asdict(self)


def sample_plan(config: RolloutConfig, rng: np.random.Generator, task: str = "") -> tuple[str, list[dict]]:
    """Draw an episode's mode and its planned perturbations.

    Each planned event is ``{"kind", "onset", "duration"}`` with ``duration = None`` for the
    last event of ``persistent`` / ``corrected`` episodes.

    Args:
        config: the episode mix.
        rng: the episode's random generator.
        task: task name (selects ``PerturbationConfig.onset_by_task``).

    Examples:
        >>> mode, events = sample_plan(RolloutConfig(modes={"persistent": 1.0}), np.random.default_rng(0))
        >>> mode, events[-1]["duration"]
        ('persistent', None)
    """
    mode = _choice(rng, config.modes)
    if mode == "clean":
        return mode, []
    pc = config.perturbation
    n = int(rng.integers(config.events[0], config.events[1] + 1))
    lo, hi = pc.onset_by_task.get(task, pc.onset)
    onsets = np.sort(rng.uniform(lo, hi, n))
    open_ended = mode in ("persistent", "corrected")
    if open_ended and pc.final_onset is not None and task not in pc.onset_by_task:
        # the open-ended perturbation comes last: the earlier (finite) ones precede it
        onsets[-1] = rng.uniform(*pc.final_onset)
        onsets[:-1] = np.minimum(onsets[:-1], onsets[-1])
    events = []
    for i, u in enumerate(onsets):
        final = i == n - 1 and open_ended
        kind = _choice(rng, pc.final_kinds if final and pc.final_kinds is not None else pc.kinds)
        lo, hi = pc.durations[kind]
        duration: int | None = None if final else int(rng.integers(lo, hi + 1))
        events.append({"kind": kind, "onset": float(u), "duration": duration})
    return mode, events


def collect_rollouts(
    task: str,
    num_episodes: int,
    out_dir: str | None = None,
    *,
    config: RolloutConfig | None = None,
    obs_mode: ObsMode = "state",
    image_size: int = 128,
    seed: int = ROLLOUT_SEED_BASE,
    obs_keys: Sequence[NestedKey] | None = None,
) -> tuple[list[TensorDictBase], list[dict]]:
    """Record expert episodes with injected perturbations (successes and failures).

    Episode ``i`` (its id in the log: appending to an existing ``out_dir`` continues the ids)
    resets with seed ``seed + i`` (default :data:`~uniintervene_trl._keys.ROLLOUT_SEED_BASE`:
    disjoint from the demo seeds ``DEMO_SEED_BASE + i``, the evaluation seeds
    ``EVAL_SEED_BASE + i`` and the hashed training seeds) and draws its plan from an RNG seeded by the same
    number and the task name, so a collection is reproducible episode by episode. Each episode ends at success
    (terminated) or at the horizon (truncated).

    Args:
        task: task name.
        num_episodes: number of episodes.
        out_dir: write them as an episode log here (with the ``perturbation`` key, plus one line of
            ``rollout_config.jsonl`` per call); ``None``: only return them.
        config: the episode mix (default :class:`RolloutConfig`).
        obs_mode: observation mode.
        image_size: camera resolution in pixel modes.
        seed: reset seed of episode 0.
        obs_keys: observation keys to store (default: those of ``obs_mode``).

    Returns:
        the episodes (schema keys plus ``perturbation``) and their metadata: ``episode``,
        ``seed``, ``task``, ``instruction``, ``obs_mode``, ``success``, ``return``,
        ``human_steps``, ``agent_steps``, ``length``, ``mode``, ``perturbations`` (the
        record of :class:`PerturbedExpertPolicy`), ``perturbed_steps``, ``source``.

    Examples:
        >>> stalls = PerturbationConfig(kinds={"stall": 1.0}, onset=(0.1, 0.3), final_kinds=None, final_onset=None)
        >>> eps, metas = collect_rollouts("Reach", 2, config=RolloutConfig(modes={"persistent": 1.0},
        ...     perturbation=stalls, max_episode_steps=20))
        >>> [m["success"] for m in metas], int(eps[0]["perturbation"].ne(0).sum()) == metas[0]["perturbed_steps"]
        ([False, False], True)
    """
    from ..envs import make_env, task_instruction

    config = config or RolloutConfig()
    obs_keys = list(obs_keys) if obs_keys is not None else _keys.obs_keys(obs_mode)
    kw = dict(image_size=image_size, max_episode_steps=config.max_episode_steps)
    envs: dict[bool, Any] = {}
    policies: dict[bool, PerturbedExpertPolicy] = {}

    def get(corrected: bool):
        if corrected not in envs:
            from ur7e_envs.operator import OperatorConfig

            operator = (config.operator or OperatorConfig()) if corrected else False
            envs[corrected] = make_env(task, obs_mode, operator=operator, **kw)
            policies[corrected] = PerturbedExpertPolicy(envs[corrected], config.perturbation)
        return envs[corrected], policies[corrected]

    log = EpisodeLog(out_dir, obs_keys, extra_keys=(PERTURBATION_KEY,)) if out_dir else None
    first = log.next_episode_id() if log is not None else 0
    if log is not None:
        with open(os.path.join(out_dir, "rollout_config.jsonl"), "a") as f:
            f.write(json.dumps({"task": task, "obs_mode": obs_mode, "seed": seed, "first_episode": first,
                                "num_episodes": num_episodes, "config": config.to_dict()}) + "\n")
    instruction = task_instruction(task)
    episodes: list[TensorDictBase] = []
    metas: list[dict] = []
    t0 = time.perf_counter()
    try:
        for i in range(first, first + num_episodes):
            s = seed + i
            rng = np.random.default_rng([s, zlib.crc32(task.encode())])
            mode, events = sample_plan(config, rng, task)
            env, policy = get(mode == "corrected")
            policy.begin_episode(events, rng)
            with torch.no_grad():
                td = env.rollout(100_000, policy, tensordict=env.reset(seed=s), auto_reset=False,
                                 break_when_any_done=True)
            td = tag_transitions(td)
            episode = select_transition_keys(td, obs_keys)
            episode.set(PERTURBATION_KEY, td.get(PERTURBATION_KEY))
            who = episode["intervener"].reshape(-1)
            record = policy.episode_record()
            meta = {"episode": i, "seed": s, "task": task, "instruction": instruction, "obs_mode": obs_mode,
                    "success": bool(episode["next", "success"].any()),
                    "return": float(episode["next", "reward"].sum()),
                    "human_steps": int((who == HUMAN).sum()), "agent_steps": int((who == AGENT).sum()),
                    "length": int(episode.shape[0]), "mode": mode, "perturbations": record,
                    "perturbed_steps": int(episode[PERTURBATION_KEY].ne(0).sum()),
                    "source": ROLLOUT_SOURCE}
            if log is not None:
                log.append(episode, meta)
            episodes.append(episode)
            metas.append(meta)
    finally:
        for env in envs.values():
            env.close()
    dt = time.perf_counter() - t0
    logger.info("%s: %d episodes (%d successes) in %.1f s", task, len(metas), sum(m["success"] for m in metas), dt)
    return episodes, metas
