"""The protocol grid (methods x tasks x seeds) as Ray tasks: skip what is recorded, resume what was cut.

Each run of the grid is one Ray task (``num_cpus=1``) that trains one HIL run
(:class:`~uniintervene_trl.trainers.HILTrainer`) and appends its record to the results file
through :func:`~uniintervene_trl.results.append_run` (file-locked, so concurrent tasks never lose
a record). The driver (:func:`run_grid`):

* **skips** a run whose record is already in the results file for the same method, task, seed,
  non-default config and (clean) commit (:func:`recorded`);
* **resumes** a run whose folder holds a complete checkpoint (``--resume``); a folder left without
  one (killed before its first checkpoint) is moved aside to ``<run_dir>.incomplete-<time>`` and
  the run starts over: nothing is deleted;
* **retries** a failed run once (a Python error, a worker killed: Ray reports both), then
  reports it with its log file (``<out>/logs/<method>_<task>_seed<s>.log``); a failure never
  drops a run silently.

Locally ``ray.init(num_cpus=2)`` starts a private cluster for the call; on a cluster pass its
address (``ray.init(address=...)``), with this package installed on every node.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from .._utils import ray_init_kwargs
from ..results import append_run, config_diff, git_commit, load_runs, run_record
from .checkpoints import COMPLETE_MARKER
from .config import HILConfig

__all__ = ["GridResult", "GridRun", "execute_run", "grid_runs", "recorded", "run_grid"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GridRun:
    """One run of the grid.

    Args:
        method, task, seed: what runs.
        out: root of the run folders (``<out>/<method>/<task>/seed_<s>``) and their logs.
        demos: folder with one demo sub-folder per task (``None``: no demos).
        results: the results file the record is appended to (``None``: none).
        config: ``HILConfig`` field overrides (``sac`` as a dict of ``SACConfig`` fields).
    """

    method: str
    task: str
    seed: int
    out: str
    demos: str | None = None
    results: str | None = None
    config: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.method}/{self.task}/seed_{self.seed}"

    @property
    def run_dir(self) -> str:
        return os.path.join(self.out, self.method, self.task, f"seed_{self.seed}")

    @property
    def log_path(self) -> str:
        return os.path.join(self.out, "logs", f"{self.method}_{self.task}_seed{self.seed}.log")

    def hil_config(self) -> HILConfig:
        from ..objectives import SACConfig

        kwargs = dict(self.config)
        sac = SACConfig(**kwargs.pop("sac", {}))
        demo = os.path.join(self.demos, self.task) if self.demos else None
        return HILConfig(task=self.task, method=self.method, seed=self.seed, demo_path=demo, sac=sac,
                         progress_bar=False, **kwargs)

    def record_config(self) -> dict[str, Any]:
        """The ``config`` field its record will have (the non-default settings)."""
        return config_diff(self.hil_config().to_dict(), HILConfig().to_dict())


def grid_runs(methods: Iterable[str], tasks: Iterable[str], seeds: Iterable[int], **kwargs) -> list[GridRun]:
    """Every (method, task, seed) of the grid, in that order (``kwargs``: the :class:`GridRun` rest).

    Examples:
        >>> [r.name for r in grid_runs(["hil_serl"], ["PickEggplant", "RAMInsertion"], [0], out="runs")]
        ['hil_serl/PickEggplant/seed_0', 'hil_serl/RAMInsertion/seed_0']
    """
    return [GridRun(method=m, task=t, seed=int(s), **kwargs) for m in methods for t in tasks for s in seeds]


def recorded(run: GridRun, records: Sequence[Mapping], commit: str | None) -> bool:
    """Whether ``records`` hold this run's record for the same config and the same clean commit."""
    if not commit or commit.endswith("-dirty"):
        return False  # uncommitted code: no record can be known to come from it
    want = run.record_config()
    return any(r.get("method") == run.method and r.get("task") == run.task and r.get("seed") == run.seed
               and r.get("commit") == commit and r.get("config") == want for r in records)


def _prepare_run_dir(run: GridRun) -> bool:
    """Whether to resume; a folder without a complete checkpoint is moved aside (never deleted)."""
    if not os.path.exists(os.path.join(run.run_dir, "config.json")):
        return False
    if os.path.isfile(os.path.join(run.run_dir, "checkpoints", "latest", COMPLETE_MARKER)):
        return True
    aside = f"{run.run_dir}.incomplete-{time.strftime('%Y%m%d-%H%M%S')}"
    os.replace(run.run_dir, aside)
    logger.warning("%s had no complete checkpoint: moved to %s, starting over", run.name, aside)
    return False


def execute_run(run: GridRun, commit: str | None = None) -> dict[str, Any]:
    """Train one run (resuming it if it has a checkpoint) and append its record; returns the record.

    Its stdout / stderr (the trainer's lines) go to ``run.log_path`` (appended, one header per
    attempt). Raises what the run raises.
    """
    from .hil import HILTrainer

    os.makedirs(os.path.dirname(run.log_path), exist_ok=True)
    with open(run.log_path, "a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        resume = _prepare_run_dir(run)
        log.write(f"=== {run.name} {'resumed' if resume else 'started'} {time.strftime('%Y-%m-%d %H:%M:%S')} "
                  f"commit {commit}\n")
        log.flush()
        cfg = run.hil_config()
        start = time.perf_counter()
        trainer = HILTrainer(cfg, run.run_dir, resume=resume)
        summary = trainer.train()
        wall = time.perf_counter() - start
        extra = {"resumed": True} if resume else {}
        record = run_record(summary, config=cfg.to_dict(), default_config=HILConfig().to_dict(), wall_clock_s=wall,
                            commit=commit, run_dir=run.run_dir, **extra)
        if run.results:
            append_run(run.results, record)
        log.write(f"=== {run.name} finished: SR {record['sr']:.0%} IR {record['ir']:.1%} ({wall / 60:.1f} min)\n")
        log.flush()
    return record


@dataclass
class GridResult:
    """What a grid call did: records of the runs it finished, runs it skipped, failures with their logs."""

    finished: list[dict] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: list[tuple[str, str, str]] = field(default_factory=list)  # (run, error, log path)

    def to_dict(self) -> dict:
        return {"finished": [f"{r['method']}/{r['task']}/seed_{r['seed']}" for r in self.finished],
                "skipped": self.skipped, "failed": [list(f) for f in self.failed]}


def run_grid(runs: Sequence[GridRun], *, address: str | None = None, num_cpus: int = 2, retries: int = 1,
             commit: str | None = None, on_finish: Callable[[GridRun, dict], None] | None = None,
             progress: bool = True) -> GridResult:
    """Run the grid on Ray; see the module docstring for what is skipped, resumed and retried.

    Args:
        runs: the runs (:func:`grid_runs`); each run's ``results`` file is read to skip recorded ones.
        address: a Ray cluster's address (``None``: a local cluster of ``num_cpus`` CPUs).
        num_cpus: CPUs of the local cluster (each run takes one).
        retries: attempts after the first failure of a run.
        commit: the code's commit (default :func:`~uniintervene_trl.results.git_commit`).
        on_finish: called with each finished run and its record (progress lines).
        progress: a tqdm bar over the grid.
    """
    import ray
    from tqdm import tqdm

    commit = commit if commit is not None else git_commit()
    result = GridResult()
    cache: dict[str, list[dict]] = {}
    todo: list[GridRun] = []
    for run in runs:
        if run.results and run.results not in cache:
            cache[run.results] = load_runs(run.results) if os.path.exists(run.results) else []
        if run.results and recorded(run, cache[run.results], commit):
            result.skipped.append(run.name)
        else:
            todo.append(run)
    if not todo:
        return result
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(**ray_init_kwargs(address, num_cpus))
    task = ray.remote(num_cpus=1, max_retries=0)(execute_run)
    pending = {task.remote(run, commit): (run, 0) for run in todo}
    bar = tqdm(total=len(runs), initial=len(result.skipped), desc="grid", disable=not progress)
    try:
        while pending:
            [ready], _ = ray.wait(list(pending), num_returns=1)
            run, attempt = pending.pop(ready)
            try:
                record = ray.get(ready)
            except Exception as e:  # noqa: BLE001 - a run's error or a dead worker: retry, then report
                if attempt < retries:
                    logger.warning("%s failed (%s); retrying (attempt %d of %d)", run.name, _short(e), attempt + 2,
                                   retries + 1)
                    pending[task.remote(run, commit)] = (run, attempt + 1)
                    continue
                result.failed.append((run.name, _short(e), run.log_path))
                bar.update(1)
                continue
            result.finished.append(record)
            bar.update(1)
            if on_finish is not None:
                on_finish(run, record)
    finally:
        bar.close()
        if started_here:
            ray.shutdown()
    return result


def _short(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return (text[-1] if text else type(e).__name__)[:300]


def grid_config_from_json(text: str) -> dict[str, Any]:
    """``HILConfig`` overrides from a JSON object (``sac`` nested); a clear error for unknown fields."""
    from ..objectives import SACConfig

    d = json.loads(text)
    if not isinstance(d, dict):
        raise ValueError(f"the grid config must be a JSON object, got {text!r}")
    known = {f.name for f in dataclasses.fields(HILConfig)} - {"task", "method", "seed", "demo_path", "sac"}
    unknown = sorted(set(d) - known - {"sac"})
    if unknown:
        raise ValueError(f"unknown HILConfig field(s) {', '.join(unknown)}")
    sac_known = {f.name for f in dataclasses.fields(SACConfig)}
    bad = sorted(set(d.get("sac", {})) - sac_known)
    if bad:
        raise ValueError(f"unknown SACConfig field(s) {', '.join(bad)}")
    return d
