"""Replay buffers, demonstrations and episode logs."""

from __future__ import annotations

from .demos import ExpertPolicy, collect_demos, load_demo_dataset, task_instruction
from .episodes import EPISODE_KEYS, EpisodeLog, load_episodes, select_transition_keys
from .replay import AGENT, HUMAN, POLICY, InterventionReplayBuffer, tag_transitions

__all__ = [
    "AGENT",
    "EPISODE_KEYS",
    "EpisodeLog",
    "ExpertPolicy",
    "HUMAN",
    "InterventionReplayBuffer",
    "POLICY",
    "collect_demos",
    "load_demo_dataset",
    "load_episodes",
    "select_transition_keys",
    "tag_transitions",
    "task_instruction",
]
