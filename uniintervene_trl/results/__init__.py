"""Results are data: one JSON record per training run in ``docs/results/runs.json``.

Every training recipe (``recipes/train_hil.py``, ``recipes/train_bc.py``) appends one
record per run with :func:`append_run`; the README's tables are generated from that file
by ``recipes/make_table.py`` (:func:`load_runs`, :func:`select_runs`,
:func:`replace_marked_section`), never typed by hand.

A record holds these fields (:data:`RUN_FIELDS`), extra fields are allowed:

* ``method``, ``task``, ``seed``;
* ``steps``: env steps of training (BC: its gradient steps), ``steps_unit`` says which;
* ``sr``: final evaluation success rate (0-1); ``ir``: intervention rate (0-1, ``None`` for
  BC); ``ir_thirds``: IR of the first / middle / last third of the training episodes (or
  ``None``); ``training_success``: success rate of the training episodes (or ``None``);
* ``wall_clock_s``: seconds the run took;
* ``config``: the run's non-default settings, nested keys flattened (``"sac.cta_ratio"``,
  :func:`config_diff`);
* ``commit``: ``git`` short hash of HEAD at run start, ``-dirty`` if tracked files had
  uncommitted changes, ``None`` without git (:func:`git_commit`).

:func:`append_run` is safe when several training processes append at the same time (an
exclusive ``fcntl`` lock on ``<path>.lock``, then read, append, write a temporary file and
``os.replace`` it), and it never overwrites a file it cannot parse.

The package: :mod:`~uniintervene_trl.results.records` (the record and its validation),
:mod:`~uniintervene_trl.results.store` (the files), :mod:`~uniintervene_trl.results.selection`
(what a table shows) and :mod:`~uniintervene_trl.results.recovery` (``docs/results/recovery.json``).
"""

from __future__ import annotations

from .records import (
    DEFAULT_RESULTS,
    RUN_FIELDS,
    ResultsError,
    config_diff,
    flatten_dict,
    git_commit,
    run_record,
    validate_run,
)
from .recovery import (
    DEFAULT_RECOVERY_RESULTS,
    RECOVERY_FIELDS,
    RECOVERY_MEMORY_FIELDS,
    load_recovery_results,
    upsert_recovery_result,
)
from .selection import latest_runs, replace_marked_section, select_runs
from .store import (
    append_run,
    atomic_write_text,
    load_runs,
    move_runs,
    rebase_default,
    strip_defaults,
)

__all__ = [
    "RUN_FIELDS",
    "DEFAULT_RESULTS",
    "ResultsError",
    "flatten_dict",
    "config_diff",
    "git_commit",
    "run_record",
    "validate_run",
    "append_run",
    "load_runs",
    "rebase_default",
    "strip_defaults",
    "move_runs",
    "select_runs",
    "latest_runs",
    "atomic_write_text",
    "replace_marked_section",
    "RECOVERY_FIELDS",
    "RECOVERY_MEMORY_FIELDS",
    "DEFAULT_RECOVERY_RESULTS",
    "upsert_recovery_result",
    "load_recovery_results",
]
