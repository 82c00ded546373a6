"""The protocol grid on Ray: what is skipped, resumed, retried, and the kill -9 of the grid runner."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from uniintervene_trl.results import load_runs
from uniintervene_trl.trainers.grid import (
    GridRun,
    _prepare_run_dir,
    grid_config_from_json,
    grid_runs,
    recorded,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TINY = {"total_steps": 120, "checkpoint_every": 60, "eval_episodes": 1, "training_starts": 50, "buffer_capacity": 2000,
        "sac": {"batch_size": 16}}


def _run(tmp_path, seed=0, **config):
    return GridRun("hil_serl", "Reach", seed, out=str(tmp_path / "runs"), results=str(tmp_path / "runs.json"),
                   config={**TINY, **config})


def test_recorded_needs_the_same_config_and_a_clean_commit(tmp_path):
    run = _run(tmp_path)
    rec = {"method": "hil_serl", "task": "Reach", "seed": 0, "commit": "abc1234", "config": run.record_config()}
    assert recorded(run, [rec], "abc1234")
    assert not recorded(run, [rec], "abc1234-dirty")   # uncommitted code: rerun
    assert not recorded(run, [rec], "def5678")         # other code
    assert not recorded(_run(tmp_path, utd=2.0), [rec], "abc1234")  # other config
    assert not recorded(_run(tmp_path, seed=1), [rec], "abc1234")
    assert [r.name for r in grid_runs(["hil_serl"], ["Reach"], [0, 1], out="x")] == ["hil_serl/Reach/seed_0",
                                                                                     "hil_serl/Reach/seed_1"]
    with pytest.raises(ValueError, match="unknown HILConfig field.*utdd"):
        grid_config_from_json('{"utdd": 2}')
    with pytest.raises(ValueError, match="unknown SACConfig field.*gama"):
        grid_config_from_json('{"sac": {"gama": 0.9}}')


def test_a_run_folder_without_a_checkpoint_is_moved_aside_not_deleted(tmp_path):
    run = _run(tmp_path)
    assert _prepare_run_dir(run) is False  # nothing there: a fresh start
    os.makedirs(run.run_dir)
    with open(os.path.join(run.run_dir, "config.json"), "w") as f:
        f.write("{}")
    assert _prepare_run_dir(run) is False
    [aside] = [d for d in os.listdir(os.path.dirname(run.run_dir)) if d.startswith("seed_0.incomplete-")]
    assert os.listdir(os.path.join(os.path.dirname(run.run_dir), aside)) == ["config.json"]
    ckpt = os.path.join(run.run_dir, "checkpoints", "latest")
    os.makedirs(ckpt)
    open(os.path.join(run.run_dir, "config.json"), "w").close()
    open(os.path.join(ckpt, "COMPLETE"), "w").close()
    assert _prepare_run_dir(run) is True


def _grid(tmp_path, *extra, seeds=("0",), wait=True):
    cmd = [sys.executable, os.path.join(ROOT, "recipes", "run_grid.py"), "--methods", "hil_serl", "--tasks",
           "Reach", "--seeds", *seeds, "--out", "runs", "--demos", "", "--results", "runs.json", "--readme", "",
           "--config", json.dumps(TINY), "--num-cpus", "1", *extra]
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    if not wait:
        return subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True, start_new_session=True)
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)


def test_grid_runs_skips_retries_and_reports(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (the ray extra)")
    out = _grid(tmp_path, seeds=("0",))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    assert "hil_serl/Reach/seed_0: SR" in out.stdout
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {"finished": 1, "skipped": 0, "failed": 0}
    [rec] = load_runs(str(tmp_path / "runs.json"))
    assert (rec["task"], rec["seed"]) == ("Reach", 0) and rec["steps"] >= 120  # whole episodes
    # again: the record is there for this config and commit (when the tree is clean) -> skipped, else rerun
    again = _grid(tmp_path, seeds=("0",))
    assert again.returncode == 0, again.stderr[-3000:]
    clean = not rec["commit"].endswith("-dirty")
    assert json.loads(again.stdout.strip().splitlines()[-1])["skipped"] == (1 if clean else 0)
    # a run that fails in its worker is retried once, then reported with its log, and the grid exits 1
    bad = _grid(tmp_path, "--config", json.dumps({**TINY, "env_kwargs": {"no_such_option": 1}}), seeds=("5",))
    assert bad.returncode == 1
    assert "hil_serl/Reach/seed_5: FAILED after 2 attempt(s)" in bad.stderr and "no_such_option" in bad.stderr
    log = tmp_path / "runs" / "logs" / "hil_serl_Reach_seed5.log"
    assert "(log: runs/logs/hil_serl_Reach_seed5.log)" in bad.stderr and log.read_text().count("=== hil_serl") == 2


def _process_tree(pid: int) -> list[int]:
    """``pid`` and all its descendants (``pgrep -P``, recursively)."""
    tree, frontier = [pid], [pid]
    while frontier:
        kids = subprocess.run(["pgrep", "-P", str(frontier.pop())], capture_output=True, text=True).stdout.split()
        tree += [int(k) for k in kids]
        frontier += [int(k) for k in kids]
    return tree


def test_grid_runner_killed_mid_grid_loses_and_repeats_nothing(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (the ray extra)")
    results = tmp_path / "runs.json"
    proc = _grid(tmp_path, "--config", json.dumps({**TINY, "total_steps": 360}), seeds=("0", "1"), wait=False)
    # wait until one run is recorded and the other has a checkpoint, then kill -9 the whole grid
    deadline = time.time() + 420
    second = tmp_path / "runs" / "hil_serl" / "Reach"
    while time.time() < deadline:
        done = load_runs(str(results)) if results.exists() else []
        ckpts = [s for s in ("seed_0", "seed_1") if (second / s / "checkpoints" / "latest" / "COMPLETE").exists()]
        if len(done) == 1 and len(ckpts) == 2:
            break
        time.sleep(0.5)
    else:
        proc.kill()
        pytest.fail("the grid did not get to one recorded run and two checkpoints: " + proc.communicate()[0][-3000:])
    tree = _process_tree(proc.pid)  # Ray's raylet and workers run in sessions of their own: kill them by pid too
    os.killpg(proc.pid, signal.SIGKILL)
    for pid in tree:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    proc.wait()
    [first] = load_runs(str(results))
    out = _grid(tmp_path, "--config", json.dumps({**TINY, "total_steps": 360}), seeds=("0", "1"))
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    records = load_runs(str(results))
    by_seed = {}
    for r in records:
        by_seed.setdefault(r["seed"], []).append(r)
    other = 1 - first["seed"]
    clean = not first["commit"].endswith("-dirty")
    if clean:  # the finished run is not redone: its log has one start; the other resumed from its checkpoint
        assert len(by_seed[first["seed"]]) == 1
        log = (tmp_path / "runs" / "logs" / f"hil_serl_Reach_seed{first['seed']}.log").read_text()
        assert log.count("=== hil_serl") == 2  # started, finished
    assert len(by_seed[other]) == 1 and by_seed[other][0]["resumed"] is True and by_seed[other][0]["steps"] >= 360
    episodes = second / f"seed_{other}" / "episodes" / "index.jsonl"
    index = [json.loads(line) for line in episodes.read_text().splitlines()]
    assert [e["episode"] for e in index] == list(range(len(index)))  # no duplicate, missing or partial episode
    assert sum(e["length"] for e in index) == by_seed[other][0]["steps"]
