"""Real-time pacing: a person drives the arm at the control rate (10 Hz), not as fast as the CPU.

:class:`RealTimePacing` sleeps after each step until the next tick of the control clock. A
step (physics + policy + learner update + viewer) that takes longer than a period is an
*overrun*: the clock restarts from now instead of trying to catch up (a person would see the
arm jump otherwise). ``info["pacing_overruns"]`` counts them in the episode, and each
episode's count and worst lag are logged at the next reset.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import gymnasium as gym

__all__ = ["RealTimePacing"]

logger = logging.getLogger(__name__)


class RealTimePacing(gym.Wrapper):
    """Runs steps at ``rate_hz`` of wall-clock time and counts the overruns.

    Args:
        env: the env (its control rate: ``env.metadata["render_fps"]``, 10 Hz for the tasks).
        rate_hz: steps per second (default: the env's control rate).
        clock: monotonic clock in seconds; sleep: the sleep function (tests pass fakes).

    Examples:
        >>> import numpy as np, ur7e_envs
        >>> t = [0.0]
        >>> env = RealTimePacing(ur7e_envs.make("Reach"), clock=lambda: t[0],
        ...                      sleep=lambda s: t.__setitem__(0, t[0] + s))
        >>> _ = env.reset(seed=0); _ = env.step(np.zeros(7)); round(t[0], 3)  # slept to the 0.1 s tick
        0.1
    """

    def __init__(self, env: gym.Env, rate_hz: float | None = None, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        super().__init__(env)
        rate = float(rate_hz if rate_hz is not None else env.metadata.get("render_fps", 10))
        if rate <= 0:
            raise ValueError(f"RealTimePacing rate_hz must be > 0, got {rate}")
        self.period = 1.0 / rate
        self.clock, self.sleep = clock, sleep
        self._next = None
        #: overruns in the current episode, and over the env's lifetime
        self.overruns = 0
        self.total_overruns = 0
        self.steps = 0
        self.max_lag = 0.0

    def reset(self, **kwargs):
        if self.steps:
            logger.info("real-time pacing: %d of %d steps overran the %.0f ms period (worst by %.0f ms)",
                        self.overruns, self.steps, 1e3 * self.period, 1e3 * self.max_lag)
        self.overruns, self.steps, self.max_lag = 0, 0, 0.0
        obs, info = self.env.reset(**kwargs)
        self._next = self.clock() + self.period
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        now = self.clock()
        if self._next is None:
            self._next = now
        lag = now - self._next
        if lag > 0:
            self.overruns += 1
            self.total_overruns += 1
            self.max_lag = max(self.max_lag, lag)
            self._next = now + self.period
        else:
            self.sleep(-lag)
            self._next += self.period
        self.steps += 1
        info = dict(info)
        info["pacing_overruns"] = self.overruns
        return obs, reward, terminated, truncated, info
