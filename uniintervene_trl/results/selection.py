"""Choosing records for a table (filters, the latest run per seed) and writing generated sections into a document."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

from .records import ResultsError, _commits_since, _in_commits

__all__ = ["select_runs", "latest_runs", "replace_marked_section"]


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
