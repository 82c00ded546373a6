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
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import math
import os
import subprocess
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any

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

#: the fields every record must have
RUN_FIELDS = ("method", "task", "seed", "steps", "sr", "ir", "ir_thirds", "training_success", "wall_clock_s",
              "config", "commit")

#: where the recipes append their records (relative to the working directory)
DEFAULT_RESULTS = os.path.join("docs", "results", "runs.json")

#: the fields every per-task record of ``docs/results/recovery.json`` must have (issue 12)
RECOVERY_FIELDS = ("task", "candidates", "items", "top1", "lift", "tokenizer_rmse", "tokens_per_chunk",
                   "recovery_rate", "baselines")

#: the fields ``recipes/build_memory.py`` writes (shared by every head's record of a task)
RECOVERY_MEMORY_FIELDS = ("candidates", "items", "bins", "quota", "span", "delta", "memory_overrides", "queries",
                          "top1", "lift", "trigger_queries", "trigger_top1", "trigger_lift", "centered", "rollouts",
                          "train_episodes")

#: where ``recipes/build_memory.py`` / ``recipes/train_recovery.py`` write their per-task records
DEFAULT_RECOVERY_RESULTS = os.path.join("docs", "results", "recovery.json")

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
        uniintervene_trl.results.ResultsError: record (method='bc', task='Reach', seed=0): field 'sr' must be a rate in [0, 1], got 50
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


# -------------------------------------------------------------------------------- the file
def atomic_write_text(path: str, text: str) -> None:
    """Write ``text`` to ``path`` atomically (temporary file in the same folder, fsync, ``os.replace``).

    The file keeps its permissions (new files get the umask's). A reader sees the old or the
    new content, never a part.

    Examples:
        >>> d = tempfile.mkdtemp()
        >>> atomic_write_text(os.path.join(d, "a.txt"), "hi\\n")
        >>> open(os.path.join(d, "a.txt")).read(), os.listdir(d)
        ('hi\\n', ['a.txt'])
    """
    parent = os.path.dirname(os.path.abspath(path))
    os.makedirs(parent, exist_ok=True)
    if os.path.exists(path):
        mode = os.stat(path).st_mode & 0o7777
    else:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


@contextlib.contextmanager
def _locked(path: str) -> Iterator[None]:
    """Hold an exclusive ``fcntl.flock`` on ``<path>.lock`` (created if needed, never removed)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fd = os.open(path + ".lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _read_list(path: str) -> list:
    """The JSON list in ``path`` (``[]`` if absent); :class:`ResultsError` if it is not one."""
    if not os.path.exists(path):
        return []
    with open(path, "rb") as f:
        raw = f.read()
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ResultsError(
            f"{path} is not valid JSON ({e}); it was left as it is. Repair it (it must be a JSON list of run "
            "records) or move it away; nothing was written") from None
    if not isinstance(data, list):
        raise ResultsError(f"{path} must hold a JSON list of run records, got a {type(data).__name__}; "
                           "it was left as it is")
    return data


def append_run(path: str, record: Mapping) -> int:
    """Append one record to the JSON list in ``path``, atomically and safely under concurrency.

    Under an exclusive lock on ``<path>.lock`` the list is read, the record appended and the
    whole list written to a temporary file that then replaces ``path`` (``os.replace``), so
    appends of several processes never interleave and a reader never sees a partial file. A
    missing file is created (with its folders). An existing file that is not a JSON list raises
    :class:`ResultsError` and is left byte-identical.

    Args:
        path: the results file, e.g. :data:`DEFAULT_RESULTS`.
        record: a valid record (:func:`validate_run`), e.g. from :func:`run_record`.

    Returns:
        the number of records in the file after the append.

    Examples:
        >>> path = os.path.join(tempfile.mkdtemp(), "results", "runs.json")
        >>> r = {"method": "bc", "task": "Reach", "seed": 0, "steps": 100, "sr": 0.5, "ir": None,
        ...      "ir_thirds": None, "training_success": None, "wall_clock_s": 1.0, "config": {}, "commit": None}
        >>> append_run(path, r), append_run(path, dict(r, seed=1))
        (1, 2)
        >>> [x["seed"] for x in load_runs(path)]
        [0, 1]
    """
    validate_run(record, "new record")
    entry = _jsonable(dict(record))
    with _locked(path):
        runs = _read_list(path)
        runs.append(entry)
        atomic_write_text(path, json.dumps(runs, indent=1) + "\n")
    return len(runs)


def load_runs(path: str, validate: bool = True) -> list[dict]:
    """Read the records of ``path`` (:class:`ResultsError` naming the bad entry and field).

    Args:
        path: the results file.
        validate: check every record (:func:`validate_run`).

    Examples:
        >>> path = os.path.join(tempfile.mkdtemp(), "runs.json")
        >>> _ = open(path, "w").write('[{"method": "bc"}]')
        >>> load_runs(path)
        Traceback (most recent call last):
        ...
        uniintervene_trl.results.ResultsError: ...runs.json entry 0 (method='bc'): missing field(s) task, seed, steps, sr, ir, ir_thirds, training_success, wall_clock_s, config, commit
    """
    if not os.path.exists(path):
        raise ResultsError(f"no results file {path!r}: the training recipes (recipes/train_hil.py, "
                           "recipes/train_bc.py) append their runs there")
    runs = _read_list(path)
    if validate:
        for i, r in enumerate(runs):
            validate_run(r, f"{path} entry {i}")
    return runs


# ------------------------------------------------------------------------ changed defaults
def rebase_default(path: str, key: str, old: Any, changed_in: str, methods: Iterable[str] | None = None,
                   repo: str | None = None) -> int:
    """Keep the records of ``path`` true after the default of ``key`` changed from ``old`` in commit ``changed_in``.

    A record's ``config`` lists the settings that differ from the defaults of its commit
    (:func:`config_diff`), so once a default changes, the records made before would claim the new
    value. This writes ``key: old`` into every record of a commit before ``changed_in`` (not
    ``changed_in`` itself nor a later commit of HEAD's history) that does not list ``key``; records
    that list it, and records without a commit, are left as they are. Running it again changes
    nothing. Read records with :func:`strip_defaults` to compare them with today's defaults. Locked
    and atomic, like :func:`append_run`; an invalid file raises :class:`ResultsError` and is left
    as it is.

    Args:
        path: a run-records file, e.g. :data:`DEFAULT_RESULTS`.
        key: the flattened config key, e.g. ``"sac.bc_weight"``.
        old: the default the records before the change ran.
        changed_in: the commit that changed the default (a hash or ref git knows).
        methods: only the records of these methods (those the setting applies to); ``None``: all.
        repo: the git checkout (default: this package's).

    Returns:
        the number of records changed.

    Examples:
        >>> path = os.path.join(tempfile.mkdtemp(), "runs.json")
        >>> r = {"method": "hil_serl", "task": "Reach", "seed": 0, "steps": 100, "sr": 0.5, "ir": 0.2,
        ...      "ir_thirds": None, "training_success": None, "wall_clock_s": 1.0, "config": {}, "commit": "0000000"}
        >>> _ = append_run(path, r), append_run(path, dict(r, seed=1, config={"sac.bc_weight": 0.5}))
        >>> rebase_default(path, "sac.bc_weight", 0.0, "HEAD"), rebase_default(path, "sac.bc_weight", 0.0, "HEAD")
        (1, 0)
        >>> [x["config"] for x in load_runs(path)]
        [{'sac.bc_weight': 0.0}, {'sac.bc_weight': 0.5}]
    """
    after = _commits_since(changed_in, repo)
    methods = None if methods is None else set(methods)
    with _locked(path):
        runs = load_runs(path)
        changed = 0
        for r in runs:
            if (methods is not None and r["method"] not in methods) or not r.get("commit") or key in r["config"] \
                    or _in_commits(r["commit"], after):
                continue
            r["config"][key] = _jsonable(old)
            changed += 1
        if changed:
            atomic_write_text(path, json.dumps(runs, indent=1) + "\n")
    return changed


def strip_defaults(record: Mapping, defaults: Mapping[str, Any]) -> dict:
    """A copy of ``record`` whose ``config`` lists only the settings that differ from ``defaults`` (flattened).

    A record that states a value explicitly (a lever's run, or :func:`rebase_default`) then reads
    like one made today: what equals today's default is not a difference.

    Examples:
        >>> strip_defaults({"config": {"sac.bc_weight": 0.5, "utd": 2.0}}, {"sac.bc_weight": 0.5, "utd": 1.0})
        {'config': {'utd': 2.0}}
    """
    out = dict(record)
    out["config"] = {k: v for k, v in (record.get("config") or {}).items()
                     if not (k in defaults and _jsonable(defaults[k]) == v)}
    return out


def move_runs(src: str, dst: str, select: Callable[[Mapping], bool]) -> int:
    """Move the records of ``src`` that ``select`` accepts to the end of ``dst`` (both locked, atomic).

    ``dst`` is written first, then ``src`` without the moved records: an interruption between
    the two leaves a record in both files, never in neither. Both files are validated before
    anything is written (:class:`ResultsError`, nothing changed).

    Returns:
        the number of records moved.

    Examples:
        >>> d = tempfile.mkdtemp()
        >>> src, dst = os.path.join(d, "screening.json"), os.path.join(d, "runs.json")
        >>> r = {"method": "hil_serl", "task": "Reach", "seed": 0, "steps": 100, "sr": 0.5, "ir": 0.2,
        ...      "ir_thirds": None, "training_success": None, "wall_clock_s": 1.0, "config": {}, "commit": None}
        >>> _ = append_run(src, r), append_run(src, dict(r, seed=1, config={"utd": 2.0}))
        >>> move_runs(src, dst, lambda r: not r["config"])
        1
        >>> [x["seed"] for x in load_runs(src)], [x["seed"] for x in load_runs(dst)]
        ([1], [0])
    """
    if os.path.abspath(src) == os.path.abspath(dst):
        raise ValueError(f"move_runs: source and destination are the same file {src!r}")
    first, second = sorted((src, dst), key=os.path.abspath)  # one lock order: no deadlock
    with _locked(first), _locked(second):
        runs = load_runs(src)
        target = load_runs(dst) if os.path.exists(dst) else []
        chosen = [bool(select(r)) for r in runs]
        moved = [r for r, c in zip(runs, chosen) if c]
        if moved:
            atomic_write_text(dst, json.dumps(target + moved, indent=1) + "\n")
            atomic_write_text(src, json.dumps([r for r, c in zip(runs, chosen) if not c], indent=1) + "\n")
    return len(moved)


# -------------------------------------------------------------------------------- selection
def _parse_value(text: str) -> Any:
    """A filter value: JSON if it parses (``4``, ``0.5``, ``true``, ``null``), else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _matches(record: Mapping, key: str, value: Any, defaults: Mapping) -> bool:
    config = record.get("config") or {}
    if key in record and key != "config":
        actual = record[key]
    elif key.removeprefix("config.") in config:
        actual = config[key.removeprefix("config.")]
    elif key.removeprefix("config.") in defaults:
        actual = defaults[key.removeprefix("config.")]  # not in the diff: the run used the default
    else:
        return False
    return actual == value or (isinstance(value, (int, float)) and isinstance(actual, (int, float))
                               and not isinstance(actual, bool) and float(actual) == float(value))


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


def latest_runs(runs: Sequence[Mapping]) -> list[dict]:
    """The last record of each ``(method, task, seed)`` (later entries replace earlier ones).

    Examples:
        >>> runs = [{"method": "bc", "task": "A", "seed": 0, "sr": 0.1}, {"method": "bc", "task": "A", "seed": 1, "sr": 0.2},
        ...         {"method": "bc", "task": "A", "seed": 0, "sr": 0.3}]
        >>> [(r["seed"], r["sr"]) for r in latest_runs(runs)]
        [(0, 0.3), (1, 0.2)]
    """
    latest: dict[tuple, dict] = {}
    for r in runs:
        key = (r["method"], r["task"], r["seed"])
        latest.pop(key, None)
        latest[key] = dict(r)
    return sorted(latest.values(), key=lambda r: (r["method"], r["task"], r["seed"]))


def select_runs(runs: Sequence[Mapping], filters: Sequence[str] | Mapping[str, Any] = (),
                since_commit: str | None = None, defaults: Mapping[str, Any] | None = None,
                latest: bool = True, repo: str | None = None) -> list[dict]:
    """The records matching every filter, then (``latest``) the last one per (method, task, seed).

    Args:
        runs: records (:func:`load_runs`).
        filters: ``"key=value"`` strings (or a mapping). ``key`` is a record field (``method``,
            ``steps``, ``steps_unit``, ...) or a flattened config key (``sac.n_step``, also
            written ``config.sac.n_step``); a config key a run does not list had its default,
            looked up in ``defaults``. Values are parsed as JSON when possible (``4``, ``true``).
        since_commit: keep runs whose ``commit`` (``-dirty`` ignored) is this commit or one
            reachable from HEAD but not from it (the commits after it); runs without one are
            dropped.
        defaults: flattened default settings (e.g. ``flatten_dict(HILConfig().to_dict())``).
        latest: keep only the last matching record per (method, task, seed).
        repo: a folder of the git repository for ``since_commit`` (default: this package's).

    Examples:
        >>> runs = [{"method": "hil_serl", "task": "A", "seed": 0, "config": {}},
        ...         {"method": "hil_serl", "task": "A", "seed": 0, "config": {"sac.n_step": 3}}]
        >>> [r["config"] for r in select_runs(runs, ["sac.n_step=1"], defaults={"sac.n_step": 1})]
        [{}]
        >>> [r["config"] for r in select_runs(runs)]
        [{'sac.n_step': 3}]
    """
    pairs: list[tuple[str, Any]] = []
    if isinstance(filters, Mapping):
        pairs = list(filters.items())
    else:
        for f in filters:
            key, sep, value = f.partition("=")
            if not sep or not key:
                raise ResultsError(f"filter {f!r} must be key=value, e.g. sac.n_step=3 or method=hil_serl")
            pairs.append((key.strip(), _parse_value(value.strip())))
    defaults = defaults or {}
    out = [dict(r) for r in runs if all(_matches(r, k, v, defaults) for k, v in pairs)]
    if since_commit:
        allowed = _commits_since(since_commit, repo)
        out = [r for r in out if r.get("commit") and _in_commits(r["commit"], allowed)]
    return latest_runs(out) if latest else out


# ------------------------------------------------------------------------------- README
def replace_marked_section(text: str, name: str, content: str) -> str:
    """Replace what lies between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``text``.

    The markers stay; ``content`` goes on the lines between them. Each marker must appear
    exactly once, begin before end (:class:`ResultsError` otherwise).

    Args:
        text: e.g. the README.
        name: the section name (``table1``, ``hil_serl_seeds``).
        content: the new text between the markers.

    Examples:
        >>> doc = "intro\\n<!-- t:begin -->\\nold\\n<!-- t:end -->\\nrest\\n"
        >>> print(replace_marked_section(doc, "t", "| new |"), end="")
        intro
        <!-- t:begin -->
        | new |
        <!-- t:end -->
        rest
    """
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    nb, ne = text.count(begin), text.count(end)
    if nb != 1 or ne != 1:
        raise ResultsError(f"the marker pair {begin} ... {end} must appear exactly once (found {nb} begin, "
                           f"{ne} end); add it around the section to generate")
    i, j = text.index(begin), text.index(end)
    if j < i:
        raise ResultsError(f"{end} comes before {begin}")
    return text[:i + len(begin)] + "\n" + content.strip("\n") + "\n" + text[j:]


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
