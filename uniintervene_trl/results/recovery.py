"""The per-task, per-head records of ``docs/results/recovery.json`` (memory audit, tokenizer, recovery rate)."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from typing import Any

from .records import _jsonable
from .store import _locked, _read_list, atomic_write_text

__all__ = ["RECOVERY_FIELDS", "RECOVERY_MEMORY_FIELDS", "DEFAULT_RECOVERY_RESULTS", "upsert_recovery_result",
           "load_recovery_results"]

#: the fields every per-task record of ``docs/results/recovery.json`` must have (issue 12)
RECOVERY_FIELDS = ("task", "candidates", "items", "top1", "lift", "tokenizer_rmse", "tokens_per_chunk",
                   "recovery_rate", "baselines")

#: the fields ``recipes/build_memory.py`` writes (shared by every head's record of a task)
RECOVERY_MEMORY_FIELDS = ("candidates", "items", "bins", "quota", "span", "delta", "memory_overrides", "queries",
                          "top1", "lift", "trigger_queries", "trigger_top1", "trigger_lift", "centered", "rollouts",
                          "train_episodes")

#: where ``recipes/build_memory.py`` / ``recipes/train_recovery.py`` write their per-task records
DEFAULT_RECOVERY_RESULTS = os.path.join("docs", "results", "recovery.json")


def upsert_recovery_result(path: str, task: str, fields: Mapping[str, Any], head: str | None = None) -> dict:
    """Merge ``fields`` into the record of ``task`` (and ``head``) in the recovery results list (atomic, locked).

    ``docs/results/recovery.json`` holds one object per task and recovery head
    (:data:`RECOVERY_FIELDS` once complete, ``head`` one of ``"fast"``, ``"l1"``, ``"flow"``; a
    record without ``head`` is a FAST one, written before the field existed). The memory
    recipe writes the memory and audit fields with ``head=None``: they go into every record of
    the task (one is made if there is none). The recovery recipe writes the tokenizer, policy and
    recovery-rate fields of one head; a head's first record starts from the task's memory fields
    (:data:`RECOVERY_MEMORY_FIELDS`). Nested dicts are merged one level deep. A file that is not a
    JSON list raises :class:`ResultsError` and is left as it is.

    Returns:
        the (last) record written.

    Examples:
        >>> import tempfile
        >>> path = os.path.join(tempfile.mkdtemp(), "recovery.json")
        >>> _ = upsert_recovery_result(path, "Reach", {"candidates": 10, "baselines": {"zero": 0.1}})
        >>> r = upsert_recovery_result(path, "Reach", {"items": 5, "baselines": {"logged": 0.2}})
        >>> r["candidates"], r["items"], r["baselines"]
        (10, 5, {'zero': 0.1, 'logged': 0.2})
        >>> r = upsert_recovery_result(path, "Reach", {"recovery_rate": 0.6}, head="l1")
        >>> r["head"], r["candidates"], "baselines" in r
        ('l1', 10, False)
        >>> len(load_recovery_results(path))
        2
    """
    with _locked(path):
        records = _read_list(path)
        of_task = [r for r in records if isinstance(r, dict) and r.get("task") == task]
        if head is None:
            targets = of_task
            if not targets:
                targets = [{"task": task}]
                records.append(targets[0])
        else:
            rec = next((r for r in of_task if r.get("head", "fast") == head), None)
            if rec is None:
                memory = {k: v for k, v in (of_task[0] if of_task else {}).items() if k in RECOVERY_MEMORY_FIELDS}
                rec = {"task": task, "head": head, **memory}
                records.append(rec)
            rec["head"] = head
            targets = [rec]
        for rec in targets:
            for k, v in _jsonable(dict(fields)).items():
                if isinstance(v, dict) and isinstance(rec.get(k), dict):
                    rec[k] = {**rec[k], **v}
                else:
                    rec[k] = v
        order = {h: i for i, h in enumerate(("fast", "l1", "flow"))}
        records.sort(key=lambda r: (str(r.get("task", "")), order.get(r.get("head", "fast"), 9)))
        atomic_write_text(path, json.dumps(records, indent=1) + "\n")
    return targets[-1]


def load_recovery_results(path: str = DEFAULT_RECOVERY_RESULTS) -> list[dict]:
    """The per-task recovery records (``[]`` if the file does not exist yet)."""
    return _read_list(path)
