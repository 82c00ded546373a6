"""README tables generated from run records (``docs/results/runs.json``, :mod:`uniintervene_trl.results`).

* :func:`format_table1_runs`: the paper's Table 1 layout, ours / paper per task; SR is the
  mean over seeds of the final evaluation SR, IR is pooled over the seeds (human steps / all
  steps: a ratio of sums, :func:`~uniintervene_trl.metrics.intervention_rate`).
* :func:`format_agentic_table`: the agentic runs (UniIntervene, its ablations, FA-RL) beside
  HIL-SERL: SR alone / with the module, IR and its ratio, triggers, online recovery rate;
* :func:`format_table2`: the paper's Table 2 (ablations on PickEggplant + RAMInsertion);
* :func:`format_seed_table`: the per-seed details of one method (SR, IR by thirds of
  training, training success, best progress of failed evaluation episodes, wall-clock).

One module per family: :mod:`.protocol` (Table 1, per seed), :mod:`.hil_serl` (the lever
screening, collection paths), :mod:`.recovery` (memory, offline sweep, recovery policy),
:mod:`.agentic` (agentic runs, Table 2, the diagnosis, variant runs).

``recipes/make_table.py`` selects the records (latest per method, task and seed; filters)
and writes these tables between the README's marker comments.
"""

from .agentic import (
    PAPER_TABLE2_ONLINE,
    TABLE2_ROWS,
    TABLE2_TASKS,
    critic_variant_metrics,
    format_agentic_diagnosis,
    format_agentic_table,
    format_table2,
    format_variant_runs_table,
    format_variant_summary_table,
    format_variant_table2,
)
from .hil_serl import (
    SCREENING_SEEDS,
    format_collection_table,
    format_expert_noise_table,
    format_lever_seeds_table,
    format_policy_modes_table,
    format_screening_table,
    run_levers,
)
from .protocol import (
    METHOD_ORDER,
    aggregate_records,
    format_seed_table,
    format_table1_runs,
    settings_note,
)
from .recovery import PAPER_RETRIEVAL, format_recovery_tables, recovery_target_met

__all__ = [
    "METHOD_ORDER", "aggregate_records", "format_table1_runs", "format_seed_table", "settings_note",
    "SCREENING_SEEDS", "run_levers", "format_screening_table", "format_lever_seeds_table", "format_collection_table",
    "format_expert_noise_table", "format_policy_modes_table",
    "PAPER_RETRIEVAL", "format_recovery_tables", "recovery_target_met",
    "PAPER_TABLE2_ONLINE", "TABLE2_ROWS", "TABLE2_TASKS", "format_agentic_table", "format_table2",
    "format_agentic_diagnosis", "format_variant_runs_table", "format_variant_summary_table", "format_variant_table2",
    "critic_variant_metrics",
]
