"""The run-records files: atomic, locked appends and reads, and keeping records true when a default changes."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

from .records import ResultsError, _commits_since, _in_commits, _jsonable, validate_run

__all__ = [
    "atomic_write_text",
    "append_run",
    "load_runs",
    "rebase_default",
    "strip_defaults",
    "move_runs",
]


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
        uniintervene_trl.results.records.ResultsError: ...runs.json entry 0 (method='bc'): missing field(s) task, seed, steps, sr, ir, ir_thirds, training_success, wall_clock_s, config, commit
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
