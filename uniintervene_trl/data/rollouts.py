"""Prior rollouts: success and failure episodes for the value critic, and their dataset.

Two sources, one schema (:mod:`uniintervene_trl.data.episodes`):

* the episode logs of HIL-SERL runs (``<run_dir>/episodes``, written by
  :class:`~uniintervene_trl.trainers.hil.HILTrainer`): failures are the episodes that never
  reached success;
* :func:`collect_rollouts` (``recipes/collect_rollouts.py``): the scripted expert with
  injected perturbations, run through :func:`~uniintervene_trl.envs.make_env` with a TorchRL
  policy (:class:`PerturbedExpertPolicy`), so the episodes come out of the same env, tagging
  (:func:`~uniintervene_trl.data.replay.tag_transitions`) and log as the HIL-SERL ones, plus
  a per-step ``perturbation`` key (:data:`PERTURBATIONS`, 0 = none).

Perturbation kinds (:class:`PerturbationConfig`): ``stall`` (zero actions: the arm holds
still, the gripper holds its command), ``jitter`` (random actions: the arm wanders around
where it was), ``jam`` (task-appropriate: push down off-target, or, on WipeWhiteboard, press
hard into the board without sweeping), ``drop`` (the expert's motion with the gripper
opened), ``wander`` (the arm leaves the task for a random point of the workspace, sometimes
letting go of what it holds, and explores there: the unproductive exploration of an RL
policy, whose states lie off every successful trajectory). Their timing uses the privileged progress (as the simulated operator does); it is
never stored in the observation.
Each episode follows one of four modes (:class:`RolloutConfig`): ``clean`` (no perturbation),
``transient`` (finite perturbations the closed-loop expert recovers from, mostly successes),
``persistent`` (the last perturbation lasts until the horizon: failures) and ``corrected``
(the simulated operator, :class:`~ur7e_envs.operator.OperatorWrapper`, watches; the last
perturbation lasts until it takes over, so those episodes carry ``intervener = 2`` steps
right after a stagnation).

:class:`RolloutDataset` loads any number of such run folders, splits them 80/10/10 at the
episode level and adds the NTTG progress label of Appendix "Progress Labeling"
(``v_t = t / (T - 1)`` on successes, 0 on failures) and the episode / time indices that later
code needs to rebuild windows.
"""

from __future__ import annotations

import hashlib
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
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .episodes import EpisodeLog, load_episodes, select_transition_keys
from .replay import AGENT, HUMAN, tag_transitions
from .targets import nttg_labels

if TYPE_CHECKING:
    from ur7e_envs.operator import OperatorConfig

__all__ = [
    "PERTURBATIONS",
    "PERTURBATION_KEY",
    "EPISODE_MODES",
    "PerturbationKind",
    "EpisodeMode",
    "SplitName",
    "PerturbationConfig",
    "RolloutConfig",
    "sample_plan",
    "PerturbedExpertPolicy",
    "collect_rollouts",
    "SplitConfig",
    "assign_splits",
    "RolloutDataset",
]

logger = logging.getLogger(__name__)

PerturbationKind = Literal["stall", "jitter", "jam", "drop", "wander"]
EpisodeMode = Literal["clean", "transient", "persistent", "corrected"]
SplitName = Literal["train", "val", "test"]
JamStyle = Literal["press_down", "press_forward"]

#: value of the per-step ``perturbation`` key for each kind
PERTURBATIONS: dict[str, int] = {"none": 0, "stall": 1, "jitter": 2, "jam": 3, "drop": 4, "wander": 5}
#: the per-step key that records the injected perturbation (``[T, 1]`` int64)
PERTURBATION_KEY: NestedKey = "perturbation"
EPISODE_MODES: tuple[str, ...] = ("clean", "transient", "persistent", "corrected")
SPLITS: tuple[str, ...] = ("train", "val", "test")


def _check_probs(name: str, probs: Mapping[str, float], allowed: Sequence[str]) -> None:
    bad = set(probs) - set(allowed)
    if bad:
        raise ValueError(f"{name}: unknown entries {sorted(bad)} (allowed: {list(allowed)})")
    if any(p < 0 for p in probs.values()) or sum(probs.values()) <= 0:
        raise ValueError(f"{name} must be non-negative with a positive sum, got {dict(probs)}")


def _choice(rng: np.random.Generator, probs: Mapping[str, float]) -> str:
    names = list(probs)
    p = np.asarray([probs[n] for n in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


@dataclass(frozen=True)
class PerturbationConfig:
    """What is injected into the scripted expert, and how often.

    Args:
        kinds: probability of each perturbation kind (normalized): ``stall`` (zero actions
            for k steps), ``jitter`` (random actions for k steps), ``jam`` (task-appropriate
            push, see ``jam_style``), ``drop`` (the gripper opened for k steps).
        durations: ``(low, high)`` steps (inclusive) of a finite perturbation of each kind.
        onset: ``(low, high)`` of the task-progress fraction at which a perturbation starts:
            it starts once the episode's best progress has covered this fraction of the way
            from the reset progress to 1, so it usually lands before success.
        onset_by_task: task name -> ``onset`` override, for tasks whose progress jumps near
            the end: RAMInsertion's stays below ~0.3 until the module drops into the slot and
            then reaches 1 within a few steps, so its perturbations start in ``(0.02, 0.25)``.
        min_gap: expert steps between two perturbations of an episode.
        jitter_radius: the jitter moves the impedance target to the TCP position at onset
            plus a random offset (AR(1), stationary std ``jitter_radius`` per axis) [m]: the
            arm wanders around where it stalled instead of drifting away (an unbounded
            random walk lifts a grasped eggplant to success now and then).
        jitter_rot_scale: std of the jitter's rotation actions (white).
        jitter_correlation: AR(1) coefficient of the jitter offset (0: it jumps every step;
            near 1: slow wandering).
        jam_lateral: lateral action of a ``press_down`` jam (random direction per jam).
        jam_push: downward action of a ``press_down`` jam.
        jam_press_depth: a ``press_forward`` jam holds the impedance target this far past the
            TCP along ``+x`` [m]: on WipeWhiteboard (K = 800 N/m) about 18 N, twice the
            expert's wiping force and below the task's 25 N limit, so the jam stalls the
            wipe without making the episode unrecoverable.
        jam_style: task name -> jam style; tasks not listed use ``default_jam``.
            ``press_down`` (open loop): push down while sliding sideways (off-target
            insertion, pressing the towel or an object into the table);
            ``press_forward`` (closed loop): press hard into the whiteboard (``+x``) in
            place, without sweeping.
        default_jam: the jam style of the unlisted tasks.
        wander_distance: ``(low, high)`` distance [m] of a wander's destination from the TCP
            at onset (a random direction, mostly horizontal, clipped to the workspace box).
        wander_release: probability that a wander opens the gripper (drops what it holds).
        final_kinds: kind probabilities of the open-ended last perturbation of
            ``persistent`` / ``corrected`` episodes (``None``: ``kinds``). The default makes
            most failures leave the successful trajectories (wander, jam, drop), as the
            failures of a learning policy do, instead of freezing in a state that
            successful episodes also pass through.
        final_onset: ``onset`` range of that last perturbation (``None``: ``onset`` /
            ``onset_by_task``). A learning policy mostly fails before its first subgoal
            (no grasp, no contact), so failed episodes by default leave the task early and
            stay low, like the failures of Appendix "Value Function Quality"; a task in
            ``onset_by_task`` keeps its own range.
    """

    kinds: Mapping[str, float] = field(
        default_factory=lambda: {"stall": 0.3, "jitter": 0.25, "jam": 0.25, "drop": 0.2})
    durations: Mapping[str, tuple[int, int]] = field(
        default_factory=lambda: {"stall": (8, 30), "jitter": (5, 20), "jam": (8, 25), "drop": (3, 8),
                                 "wander": (8, 25)})
    onset: tuple[float, float] = (0.05, 0.7)
    onset_by_task: Mapping[str, tuple[float, float]] = field(
        default_factory=lambda: {"RAMInsertion": (0.02, 0.25)})
    min_gap: int = 5
    jitter_radius: float = 0.025
    jitter_rot_scale: float = 0.2
    jitter_correlation: float = 0.8
    jam_lateral: float = 0.3
    jam_push: float = 1.0
    jam_press_depth: float = 0.022
    jam_style: Mapping[str, JamStyle] = field(default_factory=lambda: {"WipeWhiteboard": "press_forward"})
    default_jam: JamStyle = "press_down"
    wander_distance: tuple[float, float] = (0.08, 0.2)
    wander_release: float = 0.5
    final_kinds: Mapping[str, float] | None = field(
        default_factory=lambda: {"wander": 0.45, "jam": 0.2, "drop": 0.15, "stall": 0.1, "jitter": 0.1})
    final_onset: tuple[float, float] | None = (0.0, 0.35)

    def __post_init__(self):
        kinds = [k for k in PERTURBATIONS if k != "none"]
        _check_probs("PerturbationConfig.kinds", self.kinds, kinds)
        if self.final_kinds is not None:
            _check_probs("PerturbationConfig.final_kinds", self.final_kinds, kinds)
        for k in set(self.kinds) | set(self.final_kinds or {}):
            if k not in self.durations:
                raise ValueError(f"PerturbationConfig.durations lacks an entry for {k!r}")
            lo, hi = self.durations[k]
            if not 1 <= lo <= hi:
                raise ValueError(f"PerturbationConfig.durations[{k!r}] must satisfy 1 <= low <= high")
        for lo, hi in [self.onset, *self.onset_by_task.values(), *([self.final_onset] if self.final_onset else [])]:
            if not 0.0 <= lo <= hi < 1.0:
                raise ValueError(f"PerturbationConfig onsets must satisfy 0 <= low <= high < 1, got {(lo, hi)}")
        if not 0.0 <= self.jitter_correlation < 1.0:
            raise ValueError("PerturbationConfig.jitter_correlation must be in [0, 1)")
        if not 0.0 <= self.wander_distance[0] <= self.wander_distance[1]:
            raise ValueError(f"PerturbationConfig.wander_distance must satisfy 0 <= low <= high, "
                             f"got {self.wander_distance}")
        if not 0.0 <= self.wander_release <= 1.0:
            raise ValueError("PerturbationConfig.wander_release must be in [0, 1]")
        styles = ("press_down", "press_forward")
        if self.default_jam not in styles or any(s not in styles for s in self.jam_style.values()):
            raise ValueError(f"jam styles must be one of {styles}")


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


class PerturbedExpertPolicy(TensorDictModuleBase):
    """A TorchRL policy: the scripted expert of a ``make_env`` env, with planned perturbations.

    Writes ``action`` and ``perturbation`` (``[1]`` int64, :data:`PERTURBATIONS`). Call
    :meth:`begin_episode` before each episode; :attr:`record` then lists what was injected
    (``kind``, ``start``, ``end`` (exclusive, ``None``: it lasted to the episode's end),
    ``corrected``: it ended because the operator took over). A perturbation starts once the
    episode's best progress has covered its ``onset`` fraction from the reset progress to 1
    (and ``min_gap`` steps after the previous one); any perturbation ends when the operator
    takes over, after which the policy proposes the expert's action again. One episode per
    ``env.rollout`` call (as :func:`collect_rollouts` does), not an auto-resetting collector.

    Args:
        env: an unbatched env built by :func:`~uniintervene_trl.envs.make_env` (with or
            without the operator).
        config: the perturbations.

    Examples:
        >>> from uniintervene_trl.envs import make_env
        >>> env = make_env("Reach")
        >>> policy = PerturbedExpertPolicy(env)
        >>> policy.begin_episode([{"kind": "stall", "onset": 0.0, "duration": 3}], np.random.default_rng(0))
        >>> td = env.rollout(5, policy, tensordict=env.reset(seed=0), auto_reset=False)
        >>> td["perturbation"].squeeze(-1).tolist(), policy.record[0]["end"]
        ([1, 1, 1, 0, 0], 3)
    """

    in_keys: list = []
    out_keys: list = ["action", PERTURBATION_KEY]

    def __init__(self, env, config: PerturbationConfig | None = None):
        super().__init__()
        base = env.base_env if hasattr(env, "base_env") else env
        gym_env = base._env
        self._task_env = gym_env.unwrapped
        if not hasattr(self._task_env, "expert_action"):
            raise TypeError("PerturbedExpertPolicy needs a UR7e task env (with expert_action())")
        self._operator = getattr(gym_env, "operator", None)
        self.config = config or PerturbationConfig()
        self.begin_episode([], np.random.default_rng(0))

    def begin_episode(self, events: Sequence[Mapping[str, Any]], rng: np.random.Generator) -> None:
        """Reset for a new episode with these planned events (see :func:`sample_plan`)."""
        self._plan = [dict(e) for e in events]
        self._rng = rng
        self._t = 0
        self._p0: float | None = None
        self._best = 0.0
        self._next_allowed = 0
        self._active: dict | None = None
        self.record: list[dict] = []

    def _start(self, event: dict) -> None:
        pc = self.config
        ev = {"kind": event["kind"], "start": self._t, "end": None, "corrected": False,
              "planned_duration": event["duration"], "remaining": event["duration"]}
        if ev["kind"] == "jam":
            ev["style"] = pc.jam_style.get(self._task_env.task_name, pc.default_jam)
            th = self._rng.uniform(0.0, 2 * np.pi)
            a = np.zeros(7)
            a[:3] = [pc.jam_lateral * np.cos(th), pc.jam_lateral * np.sin(th), -pc.jam_push]
            ev["action"] = a
        elif ev["kind"] in ("jitter", "wander"):
            c = self._task_env.controller
            ev["anchor"] = c.tcp_pos.copy()
            ev["noise"] = pc.jitter_radius * self._rng.standard_normal(3)
            ev["gripper"] = 0.0  # hold
            if ev["kind"] == "wander":
                d = self._rng.normal(size=3) * np.array([1.0, 1.0, 0.4])
                d /= max(np.linalg.norm(d), 1e-9)
                dist = self._rng.uniform(*pc.wander_distance)
                ev["anchor"] = np.clip(ev["anchor"] + dist * d, c.low, c.high)
                ev["gripper"] = -1.0 if self._rng.random() < pc.wander_release else 0.0
        self._active = ev
        self.record.append(ev)

    def _end(self, corrected: bool = False) -> None:
        ev = self._active
        ev["end"], ev["corrected"] = self._t, corrected
        self._active = None
        self._next_allowed = self._t + self.config.min_gap

    def _perturbed(self, ev: dict, expert: np.ndarray) -> np.ndarray:
        pc = self.config
        kind = ev["kind"]
        if kind == "stall":
            return np.zeros(7)
        if kind == "jam":
            if ev["style"] == "press_forward":
                c = self._task_env.controller
                return c.delta_action_to(c.tcp_pos + np.array([pc.jam_press_depth, 0.0, 0.0]), None, 0.0)
            return ev["action"].copy()
        if kind == "drop":
            a = expert.copy()
            a[6] = -1.0
            return a
        rho = pc.jitter_correlation
        ev["noise"] = rho * ev["noise"] + np.sqrt(1 - rho**2) * pc.jitter_radius * self._rng.standard_normal(3)
        # jitter wanders around where it started; wander around a far destination
        a = self._task_env.controller.delta_action_to(ev["anchor"] + ev["noise"], None, ev["gripper"])
        a[3:6] = pc.jitter_rot_scale * self._rng.standard_normal(3)
        return a

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        env = self._task_env
        p = float(np.clip(env.status.progress, 0.0, 1.0))
        if self._p0 is None:
            self._p0 = self._best = p
        self._best = max(self._best, p)
        human_next = self._operator is not None and self._operator.intervening
        if self._active is not None and human_next:
            self._end(corrected=True)
        if self._active is None and self._plan and not human_next and self._t >= self._next_allowed:
            frac = (self._best - self._p0) / max(1.0 - self._p0, 1e-6)
            if frac >= self._plan[0]["onset"]:
                self._start(self._plan.pop(0))
        expert = np.asarray(env.expert_action(), dtype=np.float64)
        code = 0
        action = expert
        if self._active is not None:
            ev = self._active
            action = np.clip(self._perturbed(ev, expert), -1.0, 1.0)
            code = PERTURBATIONS[ev["kind"]]
            if ev["remaining"] is not None:
                ev["remaining"] -= 1
        self._t += 1
        if self._active is not None and self._active["remaining"] == 0:
            self._end()
        tensordict.set("action", torch.as_tensor(action, dtype=torch.float32))
        tensordict.set(PERTURBATION_KEY, torch.tensor([code], dtype=torch.int64))
        return tensordict

    def episode_record(self) -> list[dict]:
        """The injected perturbations of the episode, JSON-serializable."""
        hidden = ("action", "anchor", "noise", "remaining", "style", "gripper")
        return [{k: v for k, v in ev.items() if k not in hidden} for ev in self.record]


def collect_rollouts(
    task: str,
    num_episodes: int,
    out_dir: str | None = None,
    *,
    config: RolloutConfig | None = None,
    obs_mode: Literal["state", "pixels", "state+pixels"] = "state",
    image_size: int = 128,
    seed: int = 2_000_000,
    obs_keys: Sequence[NestedKey] | None = None,
) -> tuple[list[TensorDictBase], list[dict]]:
    """Record expert episodes with injected perturbations (successes and failures).

    Episode ``i`` (its id in the log: appending to an existing ``out_dir`` continues the ids)
    resets with seed ``seed + i`` (disjoint from demo seeds 1_000_000+, evaluation seeds
    10_000+ and the hashed training seeds) and draws its plan from an RNG seeded by the same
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
    from ..envs import make_env
    from ..modules.sac import obs_keys_for
    from .demos import task_instruction

    config = config or RolloutConfig()
    obs_keys = list(obs_keys) if obs_keys is not None else obs_keys_for(obs_mode)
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
                    "source": "collect_rollouts"}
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


# ------------------------------------------------------------------------------ the dataset
@dataclass(frozen=True)
class SplitConfig:
    """Episode-level train/val/test split.

    Args:
        fractions: train, val and test fractions (normalized).
        seed: split seed.
        method: ``"hash"`` (default): an episode's split is a hash of ``(seed, its identity)``
            alone, so it never changes when episodes are appended to a run or runs are added
            (no episode moves from test to train as the data grows); the fractions are met in
            expectation. ``"permutation"``: a seeded permutation of the episodes sorted by
            identity, with exact counts, but appending episodes reshuffles it.

    The identity of an episode is ``"<task>:<reset seed>"`` when its metadata has a seed
    (episodes with the same initial scene always share a split), else
    ``"<run folder name>:<episode id>"``.
    """

    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    seed: int = 0
    method: Literal["hash", "permutation"] = "hash"

    def __post_init__(self):
        if len(self.fractions) != 3 or any(f < 0 for f in self.fractions) or sum(self.fractions) <= 0:
            raise ValueError(f"SplitConfig.fractions must be 3 non-negative numbers, got {self.fractions}")
        if self.method not in ("hash", "permutation"):
            raise ValueError(f"SplitConfig.method must be 'hash' or 'permutation', got {self.method!r}")


def assign_splits(identities: Sequence[str], config: SplitConfig | None = None) -> list[str]:
    """The split (``"train"``, ``"val"`` or ``"test"``) of each episode identity.

    Examples:
        >>> ids = [f"Reach:{i}" for i in range(10)]
        >>> s = assign_splits(ids, SplitConfig(method="permutation"))
        >>> [s.count(n) for n in ("train", "val", "test")]
        [8, 1, 1]
        >>> assign_splits(ids[:5]) == assign_splits(ids)[:5]  # hash: stable under appending
        True
    """
    config = config or SplitConfig()
    f = np.asarray(config.fractions, dtype=np.float64)
    cum = np.cumsum(f / f.sum())
    if config.method == "hash":
        out = []
        for ident in identities:
            h = hashlib.blake2b(f"{config.seed}:{ident}".encode(), digest_size=8).digest()
            u = int.from_bytes(h, "little") / 2.0**64
            out.append(SPLITS[int(np.searchsorted(cum, u, side="right").clip(max=2))])
        return out
    unique = sorted(set(identities))
    g = torch.Generator().manual_seed(int(config.seed))
    perm = torch.randperm(len(unique), generator=g).tolist()
    n = len(unique)
    n_train = int(round(cum[0] * n))
    n_val = int(round(cum[1] * n)) - n_train
    which = {}
    for rank, j in enumerate(perm):
        which[unique[j]] = "train" if rank < n_train else "val" if rank < n_train + n_val else "test"
    return [which[i] for i in identities]


def _key_set(td: TensorDictBase) -> set:
    return {k if isinstance(k, str) else tuple(k) for k in td.keys(True, True)}


class RolloutDataset:
    """Success / failure episodes from run folders, split by episode, with NTTG labels.

    Loads every episode of the given run folders (HIL-SERL runs or
    :func:`collect_rollouts` output) with
    :func:`~uniintervene_trl.data.episodes.load_episodes` and adds, per transition:

    * ``nttg`` (``[1]`` float): ``v_t = t / (T - 1)`` on successful episodes, 0 on failed
      ones (Appendix "Progress Labeling", the target of the label and hinge terms of
      Eq. (vf_proxy));
    * ``success`` (``[1]`` bool): the EPISODE's outcome (``("next", "success")`` stays the
      per-step flag); an episode is a success if any of its steps is;
    * ``episode_id`` (index into :attr:`metas`), ``t`` (time index) and ``T`` (episode
      length), all ``[1]`` int64, to rebuild windows;
    * ``task_id`` (``[1]`` int64, index into :attr:`tasks`) for instruction conditioning
      (:attr:`instructions` gives the text).

    All episodes must agree on the shapes of their entries (state vectors differ between
    tasks, so a dataset holds one task in state mode; ``ValueError`` otherwise). Episodes
    whose keys differ (e.g. HIL-SERL logs have no ``perturbation``) are made consistent: keys in ``fill_missing`` are filled with their value, other keys missing from
    some episode are dropped (logged). Episodes stay memory-mapped in :meth:`episodes`;
    :meth:`split` concatenates a split into memory once (cached).

    Args:
        run_dirs: one or more run folders (each holding ``episodes/``).
        split: the episode-level split (default 80/10/10, hashed: stable under appending).
        fill_missing: per-step keys to fill with a constant where an episode lacks them.

    Examples:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> _ = collect_rollouts("Reach", 4, d, config=RolloutConfig(max_episode_steps=25))
        >>> ds = RolloutDataset(d, SplitConfig(method="permutation", fractions=(0.5, 0.25, 0.25)))
        >>> len(ds), sorted(ds.split("train").keys())[:4]
        (4, ['T', 'action', 'episode_id', 'intervener'])
    """

    def __init__(
        self,
        run_dirs: str | Sequence[str] = (),
        split: SplitConfig | None = None,
        *,
        fill_missing: Mapping[str, Any] | None = None,
    ):
        if isinstance(run_dirs, (str, os.PathLike)):
            run_dirs = [run_dirs]
        episodes, metas = [], []
        for run_dir in run_dirs:
            eps, ms = load_episodes(os.fspath(run_dir), with_meta=True)
            name = os.path.basename(os.path.normpath(os.fspath(run_dir)))
            for m in ms:
                m.setdefault("run", name)
            episodes += eps
            metas += ms
        self._build(episodes, metas, split, fill_missing)

    @classmethod
    def from_episodes(
        cls,
        episodes: Sequence[TensorDictBase],
        metas: Sequence[dict] | None = None,
        split: SplitConfig | None = None,
        *,
        fill_missing: Mapping[str, Any] | None = None,
    ) -> RolloutDataset:
        """Build from in-memory episodes (schema TensorDicts) and optional metadata dicts."""
        self = cls.__new__(cls)
        metas = [dict(m) for m in metas] if metas is not None else [{"episode": i} for i in range(len(episodes))]
        if len(metas) != len(episodes):
            raise ValueError(f"{len(episodes)} episodes but {len(metas)} metadata dicts")
        self._build(list(episodes), metas, split, fill_missing)
        return self

    def _build(self, episodes, metas, split, fill_missing) -> None:
        self.split_config = split or SplitConfig()
        self.fill_missing = dict({PERTURBATION_KEY: 0} if fill_missing is None else fill_missing)
        if not episodes:
            raise ValueError("no episodes to load")
        key_sets = [_key_set(e) for e in episodes]
        common = set.intersection(*key_sets)
        # a filled key takes its shape and dtype from the first episode that has it
        refs = {}
        for k, v in self.fill_missing.items():
            k = k if isinstance(k, str) else tuple(k)
            j = next((j for j, ks in enumerate(key_sets) if k in ks), None)
            if j is not None:
                refs[k] = (v, episodes[j].get(k))
        dropped = set.union(*key_sets) - common - set(refs)
        if dropped:
            logger.warning("keys missing from some episodes are dropped: %s", sorted(map(str, dropped)))
        keep = sorted(common | set(refs), key=str)
        for k in common:
            shapes: dict[tuple, set] = {}
            for e, m in zip(episodes, metas):
                shapes.setdefault(tuple(e.get(k).shape[1:]), set()).add(str(m.get("task", "?")))
            if len(shapes) > 1:
                raise ValueError(
                    f"episodes disagree on the shape of {k!r}: "
                    + ", ".join(f"{list(sh)} ({', '.join(sorted(t))})" for sh, t in shapes.items())
                    + "; state vectors differ between tasks: build one RolloutDataset per task")
        self.tasks: list[str] = sorted({str(m.get("task", "")) for m in metas})
        self.instructions: dict[str, str] = {}
        for m in metas:
            self.instructions.setdefault(str(m.get("task", "")), str(m.get("instruction", "")))
        self.metas: list[dict] = []
        self._episodes: list[TensorDictBase] = []
        for i, (ep, meta, present) in enumerate(zip(episodes, metas, key_sets)):
            T = int(ep.shape[0])
            td = ep.select(*[k for k in keep if k in present])
            td.unlock_()
            for k, (v, ref) in refs.items():
                if k not in present:
                    td.set(k, torch.full((T, *ref.shape[1:]), v, dtype=ref.dtype))
            success = bool(ep["next", "success"].any())
            td.set("nttg", nttg_labels(T, success).unsqueeze(-1))
            td.set("success", torch.full((T, 1), success, dtype=torch.bool))
            td.set("episode_id", torch.full((T, 1), i, dtype=torch.int64))
            td.set("t", torch.arange(T, dtype=torch.int64).unsqueeze(-1))
            td.set("T", torch.full((T, 1), T, dtype=torch.int64))
            td.set("task_id", torch.full((T, 1), self.tasks.index(str(meta.get("task", ""))), dtype=torch.int64))
            meta = {**meta, "success": success, "length": T}
            self.metas.append(meta)
            self._episodes.append(td)
        idents = [self.identity(m) for m in self.metas]
        names = assign_splits(idents, self.split_config)
        for m, n in zip(self.metas, names):
            m["split"] = n
        self._cache: dict[str, TensorDictBase] = {}
        self._index_cache: dict[tuple[str, bool], torch.Tensor] = {}

    @staticmethod
    def identity(meta: Mapping[str, Any]) -> str:
        """The identity an episode is split by (see :class:`SplitConfig`)."""
        if meta.get("seed") is not None:
            return f"{meta.get('task', '')}:{int(meta['seed'])}"
        return f"{meta.get('run', '')}:{meta.get('episode', '')}"

    def __len__(self) -> int:
        return len(self._episodes)

    def _check(self, split: str) -> None:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")

    def episode_ids(self, split: SplitName) -> list[int]:
        """Indices (into :attr:`metas`) of the episodes of a split."""
        self._check(split)
        return [i for i, m in enumerate(self.metas) if m["split"] == split]

    def episodes(self, split: SplitName) -> list[TensorDictBase]:
        """The episodes of a split (``[T]`` each, memory-mapped leaves, annotated keys)."""
        return [self._episodes[i] for i in self.episode_ids(split)]

    def split(self, split: SplitName) -> TensorDictBase:
        """All transitions of a split as one flat in-memory TensorDict (cached)."""
        if split not in self._cache:
            eps = self.episodes(split)
            if not eps:
                raise ValueError(f"split {split!r} has no episodes ({len(self)} episodes in the dataset)")
            self._cache[split] = torch.cat([e.to_tensordict() for e in eps], 0)
        return self._cache[split]

    def _indices(self, split: SplitName, success: bool) -> torch.Tensor:
        key = (split, success)
        if key not in self._index_cache:
            flags = self.split(split).get("success").reshape(-1)
            self._index_cache[key] = torch.nonzero(flags == success).reshape(-1)
        return self._index_cache[key]

    def sample(self, batch_size: int, split: SplitName = "train", *, success: bool | None = None,
               generator: torch.Generator | None = None) -> TensorDictBase:
        """Uniformly sampled transitions of a split (optionally of successful / failed episodes only).

        ``success=False`` draws from failed trajectories, e.g. the candidate states
        :math:`\\mathcal{N}(o_t)` of the CQL term of Eq. (vf_proxy).
        """
        data = self.split(split)
        if success is None:
            idx = torch.randint(data.shape[0], (batch_size,), generator=generator)
        else:
            pool = self._indices(split, success)
            if pool.numel() == 0:
                raise ValueError(f"split {split!r} has no {'successful' if success else 'failed'} episodes")
            idx = pool[torch.randint(pool.numel(), (batch_size,), generator=generator)]
        return data[idx]

    def sample_balanced(self, batch_size: int, split: SplitName = "train", generator: torch.Generator | None = None,
                        success_fraction: float = 0.5) -> TensorDictBase:
        """Transitions drawn ``success_fraction`` from successful and the rest from failed episodes.

        The balanced success / failure sampling of Appendix "Training Objective" (``0.5``), so
        the rarer side is not drowned out. Counts are exact (``round(batch_size *
        success_fraction)`` successes); if a split has only one side, all come from it (logged).

        Examples:
            >>> ds = RolloutDataset.from_episodes(*_toy_episodes([5, 3, 4, 6], [True, False, True, False]),
            ...                                   SplitConfig(fractions=(1, 0, 0)))
            >>> b = ds.sample_balanced(10, generator=torch.Generator().manual_seed(0))
            >>> int(b["success"].sum())
            5
        """
        if not 0.0 <= success_fraction <= 1.0:
            raise ValueError(f"success_fraction must be in [0, 1], got {success_fraction}")
        pos, neg = self._indices(split, True), self._indices(split, False)
        n_pos = int(round(batch_size * success_fraction))
        if pos.numel() == 0 or neg.numel() == 0:
            if pos.numel() == 0 and neg.numel() == 0:
                raise ValueError(f"split {split!r} is empty")
            logger.warning("split %r has only %s episodes: no balancing", split,
                           "successful" if neg.numel() == 0 else "failed")
            n_pos = batch_size if neg.numel() == 0 else 0
        ip = pos[torch.randint(pos.numel(), (n_pos,), generator=generator)] if n_pos else pos[:0]
        n_neg = batch_size - n_pos
        ineg = neg[torch.randint(neg.numel(), (n_neg,), generator=generator)] if n_neg else neg[:0]
        return self.split(split)[torch.cat([ip, ineg])]

    def summary(self) -> dict[str, dict[str, int]]:
        """Per split: episodes, successes, failures, transitions."""
        out = {}
        for s in SPLITS:
            ms = [self.metas[i] for i in self.episode_ids(s)]
            out[s] = {"episodes": len(ms), "successes": sum(m["success"] for m in ms),
                      "failures": sum(not m["success"] for m in ms), "transitions": sum(m["length"] for m in ms)}
        return out


def _toy_episodes(lengths: Sequence[int], successes: Sequence[bool], obs_dim: int = 3,
                  task: str = "Toy") -> tuple[list[TensorDictBase], list[dict]]:
    """Synthetic schema episodes (observation = time index), for doctests and tests."""
    eps, metas = [], []
    for i, (T, ok) in enumerate(zip(lengths, successes)):
        t = torch.arange(T, dtype=torch.float32).unsqueeze(-1)
        last = torch.zeros(T, 1, dtype=torch.bool)
        last[-1] = True
        succ = last & ok
        eps.append(TensorDict({
            "observation": t.expand(T, obs_dim).clone(), "action": torch.zeros(T, 7),
            "policy_action": torch.zeros(T, 7), "intervener": torch.zeros(T, 1, dtype=torch.int64),
            "next": {"observation": (t + 1).expand(T, obs_dim).clone(), "reward": succ.float(), "done": last,
                     "terminated": succ, "truncated": last & (not ok), "success": succ,
                     "progress": (t + 1) / T},
        }, [T]))
        metas.append({"episode": i, "seed": i, "task": task, "instruction": "toy", "success": bool(ok)})
    return eps, metas
