"""Replay buffers, demonstrations and episode logs."""

from __future__ import annotations

from .agreement import LabelAgreement, label_agreement, stagnation_ground_truth
from .demos import ExpertPolicy, collect_demos, load_demo_dataset, task_instruction
from .episodes import (
    EPISODE_KEYS,
    EpisodeLog,
    load_episodes,
    select_transition_keys,
    upgrade_episode_log,
)
from .mining import (
    MiningConfig,
    MiningRule,
    add_trigger_targets,
    label_statistics,
    mine_trigger_labels,
)
from .nstep import nstep_transitions
from .replay import AGENT, HUMAN, POLICY, InterventionReplayBuffer, tag_transitions
from .rollouts import (
    PERTURBATION_KEY,
    PERTURBATIONS,
    PerturbationConfig,
    PerturbedExpertPolicy,
    RolloutConfig,
    RolloutDataset,
    SplitConfig,
    assign_splits,
    collect_rollouts,
)
from .targets import (
    minmax_normalize,
    nttg_labels,
    running_minmax,
    temporal_value_risk,
    value_history,
)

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
    "nstep_transitions",
    "upgrade_episode_log",
    "select_transition_keys",
    "tag_transitions",
    "task_instruction",
    "LabelAgreement",
    "MiningConfig",
    "MiningRule",
    "add_trigger_targets",
    "label_agreement",
    "label_statistics",
    "mine_trigger_labels",
    "minmax_normalize",
    "nttg_labels",
    "running_minmax",
    "stagnation_ground_truth",
    "temporal_value_risk",
    "value_history",
    "PERTURBATIONS",
    "PERTURBATION_KEY",
    "PerturbationConfig",
    "PerturbedExpertPolicy",
    "RolloutConfig",
    "RolloutDataset",
    "SplitConfig",
    "assign_splits",
    "collect_rollouts",
]
