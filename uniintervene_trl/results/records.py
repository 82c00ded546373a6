"""Run records: the fields of one ``runs.json`` entry, how a run's config and commit are recorded, validation.

:func:`run_record` builds the record of one run from a trainer summary, :func:`validate_run`
checks one (a :class:`ResultsError` naming the entry and field), :func:`config_diff` keeps the
settings that differ from the defaults and :func:`git_commit` names the code that ran.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import subprocess
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = [
    "RUN_FIELDS",
    "DEFAULT_RESULTS",
    "IDENTITY_KEYS",
    "ResultsError",
    "flatten_dict",
    "config_diff",
    "git_commit",
    "run_record",
    "validate_run",
]

#: the fields every record must have
RUN_FIELDS = ("method", "task", "seed", "steps", "sr", "ir", "ir_thirds", "training_success", "wall_clock_s",
              "config", "commit")

#: where the recipes append their records (relative to the working directory)
DEFAULT_RESULTS = os.path.join("docs", "results", "runs.json")

#: config keys that are record fields of their own (not repeated in ``config``)
IDENTITY_KEYS = ("task", "method", "seed")


class ResultsError(ValueError):
    """A results file or record is invalid (unparseable, not a list, a bad field)."""


# ------------------------------------------------------------------------------ config diff
def flatten_dict(d: Mapping, prefix: str = "") -> dict[str, Any]:
    """Flatten nested mappings into ``"a.b"`` keys (lists and other values are kept whole).

    Args:
        d: a (nested) mapping.
        prefix: prepended to every key (with a ``.``).

    Examples:
        >>> flatten_dict({"sac": {"gamma": 0.99, "hidden": [8, 8]}, "operator": {}, "utd": 2})
        {'sac.gamma': 0.99, 'sac.hidden': [8, 8], 'utd': 2}
    """
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten_dict(v, key))
        else:
            out[key] = v
    return out


def _jsonable(x: Any) -> Any:
    """``x`` as JSON would give it back (tuples become lists)."""
    return json.loads(json.dumps(x))


def config_diff(config: Mapping, default: Mapping, exclude: Iterable[str] = IDENTITY_KEYS) -> dict[str, Any]:
    """The settings of ``config`` that differ from ``default``, nested keys flattened.

    Both are compared after a JSON round trip (a tuple equals the same list). Keys absent from
    ``default`` count as non-default; keys only in ``default`` are ignored. ``exclude`` drops
    keys that the record holds as fields of their own (task, method, seed).

    Args:
        config: the run's settings, e.g. ``HILConfig.to_dict()``.
        default: the defaults, e.g. ``HILConfig().to_dict()``.
        exclude: flattened keys left out.

    Examples:
        >>> run = {"task": "Reach", "utd": 2.0, "hidden": (256, 256), "sac": {"gamma": 0.99, "lr": 3e-4},
        ...        "operator": {"patience": 5}}
        >>> base = {"task": "PickEggplant", "utd": 1.0, "hidden": [256, 256], "sac": {"gamma": 0.97, "lr": 3e-4},
        ...         "operator": {}}
        >>> config_diff(run, base)
        {'utd': 2.0, 'sac.gamma': 0.99, 'operator.patience': 5}
    """
    run, base = flatten_dict(_jsonable(dict(config))), flatten_dict(_jsonable(dict(default)))
    skip = set(exclude)
    return {k: v for k, v in run.items() if k not in skip and (k not in base or base[k] != v)}


# -------------------------------------------------------------------------------------- git
def git_commit(cwd: str | None = None) -> str | None:
    """Short hash of ``HEAD``, with ``-dirty`` if tracked files have uncommitted changes.

    Args:
        cwd: a folder inside the repository (default: this package's folder, so the answer
            does not depend on the working directory).

    Returns:
        e.g. ``"3c3e291"`` or ``"3c3e291-dirty"``; ``None`` if git or the repository is
        unavailable.

    Examples:
        >>> c = git_commit()
        >>> c is None or len(c.split("-")[0]) >= 4
        True
    """
    cwd = cwd or os.path.dirname(os.path.abspath(__file__))
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=cwd, capture_output=True, text=True,
                              timeout=30)
        if head.returncode != 0:
            return None
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=cwd,
                                capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError):
        return None
    commit = head.stdout.strip()
    if status.returncode != 0 or status.stdout.strip():
        commit += "-dirty"
    return commit


def _in_commits(commit: str, hashes: Sequence[str]) -> bool:
    """Whether a record's short ``commit`` (``-dirty`` or not) is one of the full ``hashes``."""
    short = commit.removesuffix("-dirty")
    return any(h.startswith(short) for h in hashes)


def _commits_since(since: str, cwd: str | None = None) -> list[str]:
    """Full hashes of ``since`` and of the commits reachable from HEAD but not from ``since``."""
    cwd = cwd or os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run(["git", "rev-list", "HEAD", f"^{since}"], cwd=cwd, capture_output=True, text=True)
    full = subprocess.run(["git", "rev-parse", "--verify", f"{since}^{{commit}}"], cwd=cwd, capture_output=True,
                          text=True)
    if out.returncode != 0 or full.returncode != 0:
        raise ResultsError(f"--since-commit {since!r}: git does not know this commit ({(out.stderr or full.stderr).strip()})")
    return [full.stdout.strip(), *out.stdout.split()]


# ---------------------------------------------------------------------------------- records
def run_record(summary: Mapping, *, config: Mapping, default_config: Mapping, wall_clock_s: float,
               commit: str | None, steps: int | None = None, steps_unit: str | None = None,
               **extra: Any) -> dict[str, Any]:
    """The ``runs.json`` record of one run, from a ``HILTrainer`` summary or a BC result.

    A HIL summary (:meth:`~uniintervene_trl.trainers.HILTrainer.summary`) gives ``steps`` (its
    ``env_steps``), ``ir``, ``ir_thirds``, ``training_success`` (``train_success``), and the
    extra fields ``human_steps``, ``episodes``, ``learner_updates``, ``achieved_utd``, ``evals``
    (``[{"env_step", "sr"}]``); a config with ``collection`` gives the ``collection`` field. A BC result
    has no ``env_steps``: pass ``steps`` (its gradient steps) and ``steps_unit="gradient_steps"``;
    its ``ir``, ``ir_thirds`` and ``training_success`` are ``None``. Both give ``sr`` and
    ``failed_max_progress`` from ``final_eval``, and ``date`` (UTC, ISO 8601). An agentic run
    (``final_eval["agentic"]``: the evaluation with the agentic module on) adds
    ``agentic_steps``, ``agentic_chunks``, ``recovery_rate`` (online: chunks no takeover
    followed within 20 steps), ``triggers_per_episode``, ``sr_agentic`` and ``agentic_eval``.

    Args:
        summary: ``task``, ``method``, ``seed``, ``final_eval`` (``success_rate``), and for HIL
            runs ``env_steps``, ``ir``, ``ir_thirds``, ``train_success``, ``evals``.
        config: the run's settings as a dict (e.g. ``HILConfig.to_dict()``).
        default_config: the default settings (e.g. ``HILConfig().to_dict()``).
        wall_clock_s: seconds the run took.
        commit: :func:`git_commit` taken at the start of the run.
        steps: training steps (default: ``summary["env_steps"]``).
        steps_unit: ``"env_steps"`` (default with ``env_steps``) or e.g. ``"gradient_steps"``.
        **extra: more fields (e.g. ``run_dir``); they override the derived ones.

    Examples:
        >>> summary = {"task": "Reach", "method": "hil_serl", "seed": 1, "env_steps": 600, "ir": 0.25,
        ...            "human_steps": 150, "ir_thirds": [0.4, 0.2, 0.15], "train_success": 0.9,
        ...            "final_eval": {"success_rate": 0.75, "failed_max_progress": 0.5},
        ...            "evals": [{"env_step": 600, "success_rate": 0.75}]}
        >>> r = run_record(summary, config={"utd": 2.0, "seed": 1}, default_config={"utd": 1.0, "seed": 0},
        ...                wall_clock_s=12.5, commit="abc1234")
        >>> r["steps"], r["sr"], r["ir"], r["config"], r["evals"]
        (600, 0.75, 0.25, {'utd': 2.0}, [{'env_step': 600, 'sr': 0.75}])
        >>> bc = run_record({"task": "Reach", "method": "bc", "seed": 0, "final_eval": {"success_rate": 0.5}},
        ...                 config={}, default_config={}, wall_clock_s=3.0, commit=None, steps=100,
        ...                 steps_unit="gradient_steps")
        >>> bc["steps"], bc["steps_unit"], bc["ir"], bc["ir_thirds"], bc["training_success"]
        (100, 'gradient_steps', None, None, None)
    """
    final = summary.get("final_eval") or {}
    if "success_rate" not in final:
        raise ResultsError("run_record: the summary has no final_eval.success_rate (the final evaluation)")
    if steps is None:
        if summary.get("env_steps") is None:
            raise ResultsError("run_record: pass steps= (the summary has no env_steps)")
        steps = summary["env_steps"]
        steps_unit = steps_unit or "env_steps"
    ir = summary.get("ir")
    record: dict[str, Any] = {
        "method": summary["method"],
        "task": summary["task"],
        "seed": int(summary["seed"]),
        "steps": int(steps),
        "steps_unit": steps_unit or "env_steps",
        "sr": float(final["success_rate"]),
        "ir": None if ir is None else float(ir),
        "ir_thirds": None if summary.get("ir_thirds") is None else [float(x) for x in summary["ir_thirds"]],
        "training_success": None if summary.get("train_success") is None else float(summary["train_success"]),
        "wall_clock_s": round(float(wall_clock_s), 3),
        "config": config_diff(config, default_config),
        "commit": commit,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "failed_max_progress": final.get("failed_max_progress"),
    }
    for key in ("human_steps", "episodes", "learner_updates"):
        if summary.get(key) is not None:
            record[key] = int(summary[key])
    if summary.get("achieved_utd") is not None:  # learner steps per env step, as run (issue 24)
        record["achieved_utd"] = round(float(summary["achieved_utd"]), 4)
    if "collection" in config:  # how the run collected: "sync", "async" or "ray" (issue 24)
        record["collection"] = config["collection"]
    agentic = final.get("agentic")
    if agentic is not None:  # an agentic method (issue 13): its online and deployment numbers
        record["agentic_steps"] = int(summary.get("agent_steps", 0))
        record["agentic_chunks"] = int(summary.get("agentic_chunks", 0))
        record["recovery_rate"] = summary.get("recovery_rate")
        record["triggers_per_episode"] = summary.get("triggers_per_episode")
        record["sr_agentic"] = float(agentic["success_rate"])
        record["agentic_eval"] = {k: agentic.get(k) for k in ("agentic_chunks", "agentic_steps", "failed_max_progress")}
    if summary.get("evals"):
        record["evals"] = [{"env_step": int(e["env_step"]), "sr": float(e["success_rate"])} for e in summary["evals"]]
    record.update(extra)
    validate_run(record)
    return record


def _is_rate(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and 0.0 <= x <= 1.0


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _describe(record: Any) -> str:
    if isinstance(record, Mapping):
        return ", ".join(f"{k}={record.get(k)!r}" for k in ("method", "task", "seed") if k in record)
    return type(record).__name__


def validate_run(record: Any, where: str = "record") -> None:
    """Raise :class:`ResultsError` naming the entry and field unless ``record`` is a valid record.

    Args:
        record: a candidate record.
        where: how the error names it (e.g. ``"runs.json entry 3"``).

    Examples:
        >>> ok = {"method": "bc", "task": "Reach", "seed": 0, "steps": 100, "sr": 0.5, "ir": None,
        ...       "ir_thirds": None, "training_success": None, "wall_clock_s": 1.0, "config": {}, "commit": None}
        >>> validate_run(ok)
        >>> validate_run(dict(ok, sr=50))
        Traceback (most recent call last):
        ...
        uniintervene_trl.results.records.ResultsError: record (method='bc', task='Reach', seed=0): field 'sr' must be a rate in [0, 1], got 50
    """
    if not isinstance(record, Mapping):
        raise ResultsError(f"{where}: must be a JSON object, got {type(record).__name__}")
    name = f"{where} ({_describe(record)})"
    missing = [k for k in RUN_FIELDS if k not in record]
    if missing:
        raise ResultsError(f"{name}: missing field(s) {', '.join(missing)}")

    def bad(field: str, what: str) -> ResultsError:
        return ResultsError(f"{name}: field {field!r} must be {what}, got {record[field]!r}")

    for k in ("method", "task"):
        if not isinstance(record[k], str) or not record[k]:
            raise bad(k, "a non-empty string")
    if not _is_int(record["seed"]):
        raise bad("seed", "an integer")
    if not _is_int(record["steps"]) or record["steps"] < 0:
        raise bad("steps", "an integer >= 0")
    if not _is_rate(record["sr"]):
        raise bad("sr", "a rate in [0, 1]")
    for k in ("ir", "training_success"):
        if record[k] is not None and not _is_rate(record[k]):
            raise bad(k, "a rate in [0, 1] or null")
    thirds = record["ir_thirds"]
    if thirds is not None and not (isinstance(thirds, list) and len(thirds) == 3 and all(map(_is_rate, thirds))):
        raise bad("ir_thirds", "a list of 3 rates in [0, 1] or null")
    w = record["wall_clock_s"]
    if not isinstance(w, (int, float)) or isinstance(w, bool) or not math.isfinite(w) or w < 0:
        raise bad("wall_clock_s", "a number of seconds >= 0")
    if not isinstance(record["config"], Mapping):
        raise bad("config", "an object of the non-default settings")
    if record["commit"] is not None and not isinstance(record["commit"], str):
        raise bad("commit", "a string or null")
    evals = record.get("evals")
    if evals is not None and not (isinstance(evals, list) and all(
            isinstance(e, Mapping) and _is_int(e.get("env_step")) and _is_rate(e.get("sr")) for e in evals)):
        raise bad("evals", "a list of {env_step: int, sr: rate}")
