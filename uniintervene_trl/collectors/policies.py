"""TorchRL policies that drive the scripted expert of a ``make_env`` env: as it is, or with injected perturbations.

* :class:`ExpertPolicy`: the expert's action every step (demonstrations, reference runs).
* :class:`PerturbedExpertPolicy`: the expert with planned perturbations
  (:class:`PerturbationConfig`), writing the per-step ``perturbation`` code
  (:data:`~uniintervene_trl.data.rollouts.PERTURBATIONS`) next to the action.

Perturbation kinds: ``stall`` (zero actions: the arm holds still, the gripper holds its
command), ``jitter`` (random actions: the arm wanders around where it was), ``jam``
(task-appropriate: push down off-target, or, on WipeWhiteboard, press hard into the board
without sweeping), ``drop`` (the expert's motion with the gripper opened), ``wander`` (the arm
leaves the task for a random point of the workspace, sometimes letting go of what it holds,
and explores there: the unproductive exploration of an RL policy, whose states lie off every
successful trajectory). Their timing uses the privileged progress (as the simulated operator
does); it is never stored in the observation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..data.rollouts import PERTURBATION_KEY, PERTURBATIONS
from ..envs import gym_env_of

__all__ = ["ExpertPolicy", "JamStyle", "PerturbationConfig", "PerturbationKind", "PerturbedExpertPolicy"]

PerturbationKind = Literal["stall", "jitter", "jam", "drop", "wander"]
JamStyle = Literal["press_down", "press_forward"]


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


class ExpertPolicy(TensorDictModuleBase):
    """A TorchRL policy that queries the scripted expert of an unbatched ``make_env`` env.

    Args:
        env: a ``TransformedEnv`` built by :func:`~uniintervene_trl.envs.make_env` with
            ``num_envs=1``.
    """

    in_keys: list = []
    out_keys: list = ["action"]

    def __init__(self, env):
        super().__init__()
        self._task_env = gym_env_of(env).unwrapped
        if not hasattr(self._task_env, "expert_action"):
            raise TypeError("ExpertPolicy needs a UR7e task env (with expert_action())")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = torch.as_tensor(self._task_env.expert_action(), dtype=torch.float32)
        return tensordict.set("action", a)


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
        gym_env = gym_env_of(env)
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
