"""Demonstrations recorded by a person: drive the arm with a device, keep the successful episodes.

The same format as :func:`~uniintervene_trl.collectors.demos.collect_demos` (an episode log whose
transitions carry the online keys, ``intervener = 2``), so ``load_demo_dataset`` and the HIL
trainer's ``demo_path`` read a person's demos and the scripted expert's alike. The arm holds
still (a zero action) while the person does not touch the device. An episode is kept when the
task succeeds; it is discarded when the person asks to reset it (the device's reset button, or
Home in the viewer) or when the horizon runs out first. Episodes are appended after any already
in the folder, never over them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModule

from .._keys import DEMO_SEED_BASE, INTERVENER_KEY
from ..data.episodes import EpisodeLog
from ..data.replay import HUMAN, tag_transitions

__all__ = ["TeleopSession", "collect_teleop_demos"]


@dataclass
class TeleopSession:
    """What a recording session gave: the kept episodes and the count of each outcome."""

    demos: list[TensorDictBase] = field(default_factory=list)
    accepted: int = 0
    discarded_reset: int = 0
    discarded_timeout: int = 0
    stopped_by_person: bool = False
    episode_ids: list[int] = field(default_factory=list)

    @property
    def discarded(self) -> int:
        return self.discarded_reset + self.discarded_timeout

    def summary(self) -> str:
        why = "" if not self.discarded else f" ({self.discarded_reset} reset, {self.discarded_timeout} timed out)"
        return f"{self.accepted} accepted, {self.discarded} discarded{why}"


#: the "policy" of a recording session: the arm holds still while the person does not touch the device
_HOLD_STILL = TensorDictModule(lambda obs: torch.zeros(*obs.shape[:-1], 7), in_keys=["observation"],
                               out_keys=["action"])


def collect_teleop_demos(
    task: str,
    device,
    num_demos: int,
    out_dir: str | None = None,
    *,
    obs_mode: str = "state",
    image_size: int = 128,
    obs_keys: Sequence[NestedKey] = ("observation",),
    seed: int = DEMO_SEED_BASE,
    max_episodes: int | None = None,
    view: bool = True,
    realtime: bool = True,
    launch: Callable | None = None,
    on_episode: Callable[[TeleopSession], None] | None = None,
) -> TeleopSession:
    """Record ``num_demos`` successful episodes driven by a person through ``device``.

    Args:
        task: task name.
        device: an :class:`~ur7e_envs.teleop.InputDevice`.
        num_demos: successful episodes to keep.
        out_dir: append them to the episode log here (``None``: only return them).
        obs_mode, image_size, obs_keys: observation mode, camera size, keys stored.
        seed: base seed of the episodes: episode ``k`` of the folder resets with
            ``ur7e_envs.wrappers.episode_seed(seed, k)`` (saved as its ``seed``, so
            ``env.reset(seed=...)`` restores its start), ``k`` counting on past the last episode earlier
            sessions kept in the folder, so an appended session does not replay their starts.
        max_episodes: stop after this many episodes, kept or not (default ``3 * num_demos``).
        view, realtime, launch: see :func:`ur7e_envs.teleop.teleop_wrappers`.
        on_episode: called after every episode with the session so far (progress lines).

    The session also ends when the person asks to (the device's done button, End in the
    viewer, or closing the viewer).
    """
    from ur7e_envs.teleop import HumanOperator, teleop_wrappers
    from ur7e_envs.wrappers import episode_seed

    from ..envs import make_env, task_instruction

    log = EpisodeLog(out_dir, obs_keys) if out_dir else None
    first_id = log.next_episode_id() if log is not None else 0
    # past the episode index of the last episode an earlier session kept in this folder
    first_index = max((int(m.get("episode_index", -1)) + 1 for m in log.index()), default=0) if log is not None else 0
    operator = HumanOperator(device)
    env = make_env(task, obs_mode, image_size=image_size, operator=operator, episode_seeding=(seed, first_index),
                   gym_wrappers=teleop_wrappers(device, view=view, realtime=realtime, launch=launch))
    session = TeleopSession()
    try:
        for i in range(max_episodes or 3 * num_demos):
            if session.accepted >= num_demos or session.stopped_by_person:
                break
            with torch.no_grad():
                td = env.rollout(10_000, _HOLD_STILL, break_when_any_done=True)
            session.stopped_by_person = bool(operator.done_requested)
            if bool(td["next", "success"].any()):
                td = tag_transitions(td)
                td.set(INTERVENER_KEY, torch.full_like(td[INTERVENER_KEY], HUMAN))
                ep_id = first_id + session.accepted
                if log is not None:
                    log.append(td, {"episode": ep_id, "seed": episode_seed(seed, first_index + i),
                                    "episode_index": first_index + i, "task": task, "obs_mode": obs_mode,
                                    "instruction": task_instruction(task), "success": True, "demo": True,
                                    "teleop": device.name, "human_steps": int(operator.human_steps),
                                    "agent_steps": 0})
                session.demos.append(td)
                session.episode_ids.append(ep_id)
                session.accepted += 1
            elif operator.reset_requested:
                session.discarded_reset += 1
            else:
                session.discarded_timeout += 1
            if on_episode is not None:
                on_episode(session)
    finally:
        env.close()
    return session
