"""Datasets and buffers: episode logs, replay buffers, the rollout dataset, demo loading, labels and targets.

The critics' training data is prepared here too: :mod:`~uniintervene_trl.data.value_batches`
(balanced proxy-value batches with CQL candidates, instruction embeddings) and
:mod:`~uniintervene_trl.data.critic_targets` (the intervention module's per-step targets from
a frozen proxy value).

Nothing here collects episodes or runs a policy: that is :mod:`uniintervene_trl.collectors`
(``collect_demos``, ``collect_rollouts``, ``ExpertPolicy``, ``PerturbedExpertPolicy``,
``PerturbationConfig``, ``RolloutConfig``).
"""

from __future__ import annotations

from .agreement import LabelAgreement, label_agreement, stagnation_ground_truth
from .critic_targets import INTERVENTION_TARGET_KEYS, TargetConfig, prepare_intervention_data
from .demos import load_demo_dataset
from .episodes import (
    EPISODE_KEYS,
    EpisodeLog,
    EpisodeLogError,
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
    RolloutDataset,
    SplitConfig,
    assign_splits,
)
from .targets import (
    minmax_normalize,
    nttg_labels,
    running_minmax,
    running_normalize_history,
    temporal_value_risk,
    value_history,
)
from .value_batches import CANDIDATES_KEY, add_instruction_embedding, make_value_batch

__all__ = [
    "AGENT",
    "EPISODE_KEYS",
    "EpisodeLog",
    "EpisodeLogError",
    "HUMAN",
    "InterventionReplayBuffer",
    "POLICY",
    "load_demo_dataset",
    "load_episodes",
    "nstep_transitions",
    "upgrade_episode_log",
    "select_transition_keys",
    "tag_transitions",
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
    "running_normalize_history",
    "stagnation_ground_truth",
    "temporal_value_risk",
    "value_history",
    "PERTURBATIONS",
    "PERTURBATION_KEY",
    "RolloutDataset",
    "SplitConfig",
    "assign_splits",
    "CANDIDATES_KEY",
    "add_instruction_embedding",
    "make_value_batch",
    "INTERVENTION_TARGET_KEYS",
    "TargetConfig",
    "prepare_intervention_data",
]
