"""The simulated human operator: the "human" whose takeover steps IR counts.

A HIL-SERL operator watches the robot and grabs the SpaceMouse when the policy explores
unproductively. :class:`SimulatedOperator` reproduces that from the privileged task
progress and safety signal:

1. **Watching** (policy in control). A stagnation clock counts the steps since progress
   last rose by at least ``min_progress``; the operator *notices* a problem when the
   clock reaches ``patience`` (``repeat_patience`` after it has already helped once in the
   episode: operators get less patient), when progress regresses more than
   ``regress_tolerance`` below the episode's best, or at once when the task reports a
   safety violation (``info["unsafe"]``).
2. **Reacting.** The policy keeps acting for ``reaction_delay`` more steps (human reaction
   time), then the operator takes over.
3. **Takeover.** The operator drives the task's scripted expert through a SpaceMouse model:
   a per-takeover speed gain, correlated (AR(1)) hand noise, a dead-zone, a deflection
   limit and a binary gripper button.
4. **Hand-back** once progress has recovered, i.e. risen ``recover_delta`` above
   ``max(best, progress at takeover)`` (after at least ``min_takeover`` steps), or on
   success, or after ``max_takeover`` steps.
5. **Finishing.** The operator hands control back at most ``max_handbacks`` times per
   episode (default once). A policy that needs rescuing again after that is not given the
   robot back: the operator keeps correcting until the task succeeds (or the episode ends).
   A real HIL-SERL operator does the same: after handing back once and seeing the policy
   drop the part or push the tool into the board again, they finish the episode, so that
   early training episodes still reach the reward (HIL-SERL's walkthrough: at least a third
   of the early episodes should). Without this rule a uniform-random policy, which undoes a
   correction within a few steps of every hand-back (it lets go of the towel corner, or drags
   the towel), left FoldTowel at 35% success (20 seeds, ``recipes/operator_eval.py``); with it
   (and ``min_progress = 0.04``) every task is rescued in >= 97% of 60 seeds.

Safety violations (``info["unsafe"]``, e.g. WipeWhiteboard's eraser pressed above 25 N) do
not end the episode: the operator notices them at once, takes over after its reaction delay
and keeps control until progress has recovered (or, after its last hand-back, until
success). The tasks make such a step recoverable (WipeWhiteboard: markers do not clear while
the force is above the band, but one over-force step no longer fails the episode).

Defaults follow HIL-SERL practice (``../shared/notes/anchors.md``): let the policy explore
about 20-30 steps (2-3 s at 10 Hz) before intervening, SpaceMouse deltas with a
dead-zone (HIL-SERL's intervention test is ``norm > 1e-3``), button-driven gripper.
``min_progress = 0.04``: a random policy's drift towards the object (FoldTowel's approach
term) rises by 0.02 about every 15-20 steps and kept the operator watching for 40-50 steps;
the scripted experts rise by 0.04 at least every 13 steps on every task (100 seeds), so they
are never taken over.

:class:`OperatorWrapper` exposes it as a Gymnasium wrapper: it executes the operator's
action while the operator intervenes and reports ``info["intervener"]`` (0 policy,
2 human), ``info["policy_action"]`` (what the policy proposed) and
``info["executed_action"]`` (what the env ran). :class:`InterventionInfoWrapper` reports the
same keys without ever intervening (for evaluation and for the agentic-only runs).
"""

from __future__ import annotations

import enum
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from .control import ACTION_DIM, validate_action
from .types import EXECUTED_ACTION_KEY, INTERVENER_KEY, POLICY_ACTION_KEY, Intervener

__all__ = [
    "POLICY",
    "AGENT",
    "HUMAN",
    "Intervener",
    "OperatorConfig",
    "OperatorPhase",
    "SimulatedOperator",
    "InterventionInfoWrapper",
    "OperatorWrapper",
]

#: values of ``info["intervener"]`` (members of :class:`~ur7e_envs.types.Intervener`)
POLICY, AGENT, HUMAN = Intervener.POLICY, Intervener.AGENT, Intervener.HUMAN


@dataclass(frozen=True)
class OperatorConfig:
    """Parameters of the simulated operator (the same for every method).

    Args:
        patience: steps without a progress rise of ``min_progress`` before the operator
            notices stagnation (HIL-SERL: let the policy explore 20-30 steps).
        repeat_patience: patience after a hand-back within the same episode.
        min_progress: the rise of progress that resets the stagnation clock (the experts
            rise by 0.04 within at most 13 steps).
        regress_tolerance: a drop of progress this far below the episode's best counts as
            regression.
        reaction_delay: steps between noticing and taking over (0.3 s at 10 Hz).
        recover_delta: hand back once progress exceeds ``max(best, progress at takeover)``
            by this much.
        min_takeover: minimum takeover length (steps).
        max_takeover: maximum takeover length (steps); the operator then hands back anyway
            (unless it has no hand-back left, see ``max_handbacks``).
        max_handbacks: how many times per episode the operator hands control back; the
            takeover after the last hand-back lasts until success or the episode's end
            (``None``: no limit, every takeover ends by the hand-back rule).
        speed_gain: ``(low, high)`` of the per-takeover gain on the expert's deflection.
        noise_std: standard deviation of the hand noise on the six motion dimensions.
        noise_correlation: AR(1) coefficient of the hand noise (0 = white).
        dead_zone: deflections with ``|a| < dead_zone`` read as zero (SpaceMouse dead-zone).
        max_deflection: the operator's deflection is clipped to ``[-max_deflection,
            max_deflection]``.
        seed: base seed of the operator's noise (combined with the env's reset seed).
        pause_during_agentic: the stagnation clock does not run while an agentic recovery chunk
            executes (a person watching the arm gives a chunk its 0.8 s); the wrapper learns
            which steps are agentic from :meth:`OperatorWrapper.set_agentic_active`. Unsafe
            steps and regression still trigger a takeover. ``False`` (default): the clock
            runs on every step, as for every method so far.
        agentic_grace: with ``pause_during_agentic``, at most this many agentic steps pause the
            clock between two progress rises (default 8, one chunk of 0.8 s): a person gives a
            chunk its time, not an endless run of chunks that never move the task.
    """

    patience: int = 20
    repeat_patience: int = 10
    min_progress: float = 0.04
    regress_tolerance: float = 0.15
    reaction_delay: int = 3
    recover_delta: float = 0.35
    min_takeover: int = 8
    max_takeover: int = 40
    max_handbacks: int | None = 1
    speed_gain: tuple[float, float] = (0.7, 1.0)
    noise_std: float = 0.05
    noise_correlation: float = 0.7
    dead_zone: float = 0.02
    max_deflection: float = 1.0
    seed: int = 0
    pause_during_agentic: bool = False
    agentic_grace: int = 8

    def __post_init__(self):
        for name in ("patience", "repeat_patience", "min_takeover", "max_takeover"):
            if getattr(self, name) < 1:
                raise ValueError(f"OperatorConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.agentic_grace < 0:
            raise ValueError(f"OperatorConfig.agentic_grace must be >= 0, got {self.agentic_grace}")
        if self.reaction_delay < 0:
            raise ValueError(f"OperatorConfig.reaction_delay must be >= 0, got {self.reaction_delay}")
        if self.max_handbacks is not None and self.max_handbacks < 0:
            raise ValueError(f"OperatorConfig.max_handbacks must be >= 0 or None, got {self.max_handbacks}")
        if self.min_takeover > self.max_takeover:
            raise ValueError("OperatorConfig.min_takeover must be <= max_takeover")
        lo, hi = self.speed_gain
        if not 0 < lo <= hi:
            raise ValueError(f"OperatorConfig.speed_gain must satisfy 0 < low <= high, got {self.speed_gain}")
        if self.noise_std < 0 or not 0 <= self.noise_correlation < 1:
            raise ValueError("OperatorConfig.noise_std must be >= 0 and noise_correlation in [0, 1)")


class OperatorPhase(enum.IntEnum):
    """What the operator is doing."""

    WATCHING = 0
    REACTING = 1
    INTERVENING = 2


class SimulatedOperator:
    """Decides when to take over and produces SpaceMouse-like actions from an expert.

    Args:
        config: the operator's parameters.

    Examples:
        >>> op = SimulatedOperator(OperatorConfig(patience=2, reaction_delay=0))
        >>> op.reset(seed=0)
        >>> [op.observe(progress=0.0, unsafe=False, success=False) for _ in range(4)]
        [False, False, True, True]
    """

    def __init__(self, config: OperatorConfig | None = None):
        self.config = config or OperatorConfig()
        self.rng = np.random.default_rng(self.config.seed)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode (``seed`` re-seeds the noise together with ``config.seed``)."""
        if seed is not None:
            self.rng = np.random.default_rng([self.config.seed, int(seed)])
        self.phase = OperatorPhase.WATCHING
        self.best = 0.0
        self.reference = None
        self.clock = 0
        self.countdown = 0
        self.helped = False
        self.takeover_steps = 0
        self.takeover_start = 0.0
        self.takeovers = 0
        self.handbacks = 0
        self.gain = 1.0
        self.noise = np.zeros(6)
        self.reason = ""
        #: whether the step being observed ran an agentic chunk's action (set by the wrapper)
        self.agentic_active = False
        #: agentic steps that paused the clock since the last progress rise
        self.paused_steps = 0

    @property
    def intervening(self) -> bool:
        return self.phase == OperatorPhase.INTERVENING

    @property
    def finishing(self) -> bool:
        """Whether the operator has no hand-back left (it keeps control until success)."""
        limit = self.config.max_handbacks
        return limit is not None and self.handbacks >= limit

    def observe(self, progress: float, unsafe: bool, success: bool) -> bool:
        """Update from the latest step; returns whether the operator controls the next step."""
        cfg = self.config
        p = float(progress)
        if self.reference is None:  # first observation of the episode
            self.reference, self.best, self.clock = p, p, 0
            return False
        if self.phase == OperatorPhase.INTERVENING:
            self.takeover_steps += 1
            self.best = max(self.best, p)
            goal = min(1.0, max(self.best_at_takeover, self.takeover_start) + cfg.recover_delta)
            recovered = self.takeover_steps >= cfg.min_takeover and p >= goal
            timed_out = self.takeover_steps >= cfg.max_takeover
            if success or (not self.finishing and (recovered or timed_out)):
                self._hand_back(p)
            return self.intervening
        # watching or reacting
        if p >= self.reference + cfg.min_progress:
            self.reference, self.clock, self.paused_steps = p, 0, 0
        elif cfg.pause_during_agentic and self.agentic_active and self.paused_steps < cfg.agentic_grace:
            self.paused_steps += 1
        else:
            self.clock += 1
        self.best = max(self.best, p)
        if self.phase == OperatorPhase.WATCHING and not success:
            patience = cfg.repeat_patience if self.helped else cfg.patience
            reason = ""
            if unsafe:
                reason = "unsafe"
            elif p < self.best - cfg.regress_tolerance:
                reason = "regression"
            elif self.clock >= patience:
                reason = "stagnation"
            if reason:
                self.reason = reason
                self.phase = OperatorPhase.REACTING
                self.countdown = cfg.reaction_delay
        if self.phase == OperatorPhase.REACTING:
            if success:
                self.phase = OperatorPhase.WATCHING
            elif self.countdown <= 0:
                self._take_over(p)
            else:
                self.countdown -= 1
        return self.intervening

    def _take_over(self, p: float) -> None:
        lo, hi = self.config.speed_gain
        self.phase = OperatorPhase.INTERVENING
        self.takeover_steps = 0
        self.takeover_start = p
        self.best_at_takeover = self.best
        self.takeovers += 1
        self.gain = float(self.rng.uniform(lo, hi))
        self.noise = np.zeros(6)

    def _hand_back(self, p: float) -> None:
        self.phase = OperatorPhase.WATCHING
        self.helped = True
        self.handbacks += 1
        self.reference, self.clock, self.paused_steps = p, 0, 0
        self.best = max(self.best, p)

    def command(self, env: gym.Env) -> np.ndarray | None:
        """The operator's action for the next step (the expert through the SpaceMouse model) while
        it intervenes, ``None`` while the policy acts (the interface :class:`OperatorWrapper` calls)."""
        return self.act(env.unwrapped.expert_action()) if self.intervening else None

    def act(self, expert_action: np.ndarray) -> np.ndarray:
        """The operator's SpaceMouse action given the expert's action."""
        cfg = self.config
        a = validate_action(expert_action)
        rho = cfg.noise_correlation
        self.noise = rho * self.noise + np.sqrt(1 - rho**2) * cfg.noise_std * self.rng.standard_normal(6)
        motion = self.gain * a[:6] + self.noise
        motion[np.abs(motion) < cfg.dead_zone] = 0.0
        motion = np.clip(motion, -cfg.max_deflection, cfg.max_deflection)
        gripper = 1.0 if a[6] > 0 else -1.0  # button
        return np.concatenate([motion, [gripper]])


class InterventionInfoWrapper(gym.Wrapper):
    """Reports ``intervener``, ``policy_action`` and ``executed_action`` without intervening.

    Args:
        env: a UR7e task env (or any env whose actions are 7-D).

    Examples:
        >>> import ur7e_envs
        >>> env = InterventionInfoWrapper(ur7e_envs.make("PickEggplant"))
        >>> _, info = env.reset(seed=0); int(info["intervener"])
        0
    """

    def _tag(self, info: dict, policy_action, executed, intervener: int) -> dict:
        info = dict(info)
        info[INTERVENER_KEY] = np.int64(intervener)
        info[POLICY_ACTION_KEY] = np.asarray(policy_action, dtype=np.float32)
        info[EXECUTED_ACTION_KEY] = np.asarray(executed, dtype=np.float32)
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        zero = np.zeros(ACTION_DIM, dtype=np.float32)
        return obs, self._tag(info, zero, zero, POLICY)

    def step(self, action):
        a = validate_action(action)
        obs, reward, terminated, truncated, info = self.env.step(a)
        return obs, reward, terminated, truncated, self._tag(info, a, a, POLICY)


class OperatorWrapper(InterventionInfoWrapper):
    """Gymnasium wrapper in which the operator (simulated, or a person) takes over from the policy.

    While the operator intervenes the env executes the operator's action (the simulated
    operator's: the expert through the SpaceMouse model; a person's: their device's input,
    :class:`~ur7e_envs.teleop.HumanOperator`) instead of the policy's. ``info`` reports
    ``intervener`` (0 policy, 2 human), ``policy_action``, ``executed_action``,
    ``operator_phase`` and ``operator_takeovers`` (takeovers so far in the episode). With a
    person, ``human_done`` / ``human_reset`` report their requests; a reset request ends the
    episode (``truncated``).

    Args:
        env: a UR7e task env (must provide ``env.unwrapped.expert_action()``).
        config: the simulated operator's parameters (ignored when ``operator`` is given).
        operator: the operator object (default: a :class:`SimulatedOperator` with ``config``);
            anything with ``reset(seed)``, ``command(env)``, ``observe(progress, unsafe,
            success)``, ``phase``, ``takeovers`` and ``agentic_active``.

    Examples:
        >>> import numpy as np, ur7e_envs
        >>> env = OperatorWrapper(ur7e_envs.make("PickEggplant"))
        >>> _, info = env.reset(seed=0)
        >>> for _ in range(30):
        ...     _, _, _, _, info = env.step(np.zeros(7))
        >>> int(info["intervener"])  # the zero policy stalled: the operator took over
        2
    """

    def __init__(self, env: gym.Env, config: OperatorConfig | None = None, operator=None):
        super().__init__(env)
        if operator is None:
            if not hasattr(env.unwrapped, "expert_action"):
                raise TypeError("OperatorWrapper needs an env with an expert_action() method")
            operator = SimulatedOperator(config)
        elif config is not None:
            raise ValueError("OperatorWrapper takes a config or an operator, not both")
        self.operator = operator

    @property
    def config(self):
        return self.operator.config

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self.operator.reset(seed)
        self.operator.observe(info["progress"], bool(info.get("unsafe", False)), bool(info["success"]))
        return obs, self._operator_info(info)

    def _operator_info(self, info: dict) -> dict:
        info["operator_phase"] = int(self.operator.phase)
        info["operator_takeovers"] = int(self.operator.takeovers)
        if hasattr(self.operator, "done_requested"):  # a person: their requests
            info["human_done"] = bool(self.operator.done_requested)
            info["human_reset"] = bool(self.operator.reset_requested)
        return info

    def set_agentic_active(self, active: bool) -> None:
        """Tell the operator whether the next step executes an agentic recovery chunk's action.

        The agentic transform calls it before every step; it matters only with
        ``OperatorConfig.pause_during_agentic`` (the stagnation clock then stands still on those
        steps). The flag holds for the next :meth:`step` only.
        """
        self.operator.agentic_active = bool(active)

    def step(self, action):
        policy_action = validate_action(action)
        command = self.operator.command(self.env)
        human = command is not None
        executed = validate_action(command) if human else policy_action
        obs, reward, terminated, truncated, info = self.env.step(executed)
        info = self._tag(info, policy_action, executed, HUMAN if human else POLICY)
        self.operator.observe(info["progress"], bool(info.get("unsafe", False)), bool(info["success"]))
        self.operator.agentic_active = False
        info = self._operator_info(info)
        if info.get("human_reset", False):
            truncated = True
        return obs, reward, terminated, truncated, info

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)
