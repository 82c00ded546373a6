"""Asynchronous collection (``HILConfig.collection="async"``) and the faults every collection path survives."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import ur7e_envs

from uniintervene_trl.data.episodes import load_episodes
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer
from uniintervene_trl.trainers.checkpoints import read_checkpoint

TINY = dict(task="Reach", training_starts=50, eval_episodes=1, buffer_capacity=2000, worker_frames=10,
            progress_bar=False)


def _index(run_dir):
    with open(os.path.join(run_dir, "episodes", "index.jsonl")) as f:
        return [json.loads(line) for line in f]


def _whole_log(run_dir, env_steps):
    """The episode log holds whole episodes, once each, numbered 0..n-1, summing to the counters."""
    index = _index(run_dir)
    assert [e["episode"] for e in index] == list(range(len(index)))
    assert len({e["episode_index"] for e in index}) == len(index)  # no episode (seed) twice
    eps = load_episodes(run_dir)
    assert len(eps) == len(index)
    for e in eps:
        done = e["next", "done"].reshape(-1)
        assert bool(done[-1]) and not bool(done[:-1].any())  # complete, not partial
    assert sum(e["length"] for e in index) == sum(e.shape[0] for e in eps) == env_steps
    return index


def test_async_collection_stores_whole_episodes_of_both_workers_at_the_configured_utd(tmp_path):
    cfg = HILConfig(total_steps=300, checkpoint_every=0, collection="async", num_workers=2, utd=1.0,
                    sac=SACConfig(batch_size=16), **TINY)
    summary = HILTrainer(cfg, str(tmp_path / "run")).train()
    index = _whole_log(str(tmp_path / "run"), summary["env_steps"])
    # utd learner steps per stored env step once training starts: after each episode that brings the
    # counter to training_starts or past it (which worker finishes first, and so that count, is timing)
    learned = sum(e["length"] for e in index if e["env_step"] >= cfg.training_starts)
    assert 0 < learned <= summary["env_steps"] and summary["learner_updates"] == learned
    assert summary["achieved_utd"] == pytest.approx(learned / summary["env_steps"])
    by_worker = {w: [e["episode_index"] for e in index if e["episode_index"] % 2 == w] for w in (0, 1)}
    assert by_worker[0] and by_worker[1]  # both workers' episodes came back
    for w, indices in by_worker.items():  # each worker's episodes in its order: w, w + 2, ...
        assert indices == list(range(w, w + 2 * len(indices), 2))
    # the recorded seed restores the episode's start (the seeds are the workers' real ones)
    first = load_episodes(str(tmp_path / "run"))[0]
    env = ur7e_envs.make("Reach")
    obs, _ = env.reset(seed=index[0]["seed"])
    assert np.allclose(obs["state"], first["observation"][0].numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="collection"):
        HILConfig(collection="threads")


_RUN = """
import faulthandler, signal, sys
faulthandler.register(signal.SIGUSR1, all_threads=True)  # the test asks for the stacks of a hung run
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer
cfg = HILConfig(total_steps=100000, checkpoint_every=60, collection=sys.argv[2], num_workers=int(sys.argv[3]),
                sac=SACConfig(batch_size=16), task="Reach", training_starts=50, eval_episodes=1, buffer_capacity=2000,
                worker_frames=10, progress_bar=False)
HILTrainer(cfg, sys.argv[1]).train()
"""


def _start(run_dir, collection, workers):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-c", _RUN, run_dir, collection, str(workers)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)


def _wait_for_checkpoints(proc, run_dir, n=2, timeout=300):
    """Wait until the run has taken ``n`` checkpoints (its env_steps pass n * 60)."""
    marker = os.path.join(run_dir, "checkpoints", "latest", "COMPLETE")
    deadline = time.time() + timeout
    while time.time() < deadline:
        if os.path.isfile(marker):
            try:
                if read_checkpoint(os.path.dirname(marker))["counters"]["env_steps"] >= 60 * n:
                    return
            except Exception:  # noqa: BLE001 - being rewritten right now
                pass
        if proc.poll() is not None:
            pytest.fail("the run stopped: " + proc.communicate()[0][-3000:])
        time.sleep(0.5)
    proc.kill()
    pytest.fail("no checkpoint in time")


@pytest.mark.parametrize("collection,workers", [("sync", 1), ("sync", 2), ("async", 2)])
def test_kill_9_after_a_checkpoint_then_resume_loses_nothing(tmp_path, collection, workers):
    run_dir = str(tmp_path / "run")
    proc = _start(run_dir, collection, workers)
    _wait_for_checkpoints(proc, run_dir)
    os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its collector workers
    proc.wait()
    ckpt = read_checkpoint(os.path.join(run_dir, "checkpoints", "latest"))["counters"]
    cfg = HILConfig(total_steps=ckpt["env_steps"] + 60, checkpoint_every=60, collection=collection,
                    num_workers=workers, sac=SACConfig(batch_size=16), **TINY)
    trainer = HILTrainer(cfg, run_dir, resume=True)
    assert trainer.env_steps == ckpt["env_steps"]  # the episode log was cut back to the checkpoint
    _whole_log(run_dir, trainer.env_steps)
    summary = trainer.train()
    index = _whole_log(run_dir, summary["env_steps"])
    assert summary["episodes"] == len(index) and summary["human_steps"] == sum(e["human_steps"] for e in index)


def test_a_killed_collector_worker_stops_the_run_with_a_clear_error_and_an_intact_checkpoint(tmp_path):
    run_dir = str(tmp_path / "run")
    proc = _start(run_dir, "async", 2)
    _wait_for_checkpoints(proc, run_dir, n=1)
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    workers = [c for c in children if "resource_tracker" not in
               subprocess.run(["ps", "-o", "args=", "-p", c], capture_output=True, text=True).stdout]
    assert workers, "no collector worker process found"
    os.kill(int(workers[-1]), signal.SIGKILL)
    try:
        out = proc.communicate(timeout=240)[0]  # bounded: never a hang
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGUSR1)  # its threads' stacks, for the failure message
        time.sleep(2)
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("the run hung after its collector worker was killed:\n" + proc.communicate()[0][-6000:])
    assert proc.returncode != 0
    assert "RuntimeError" in out or "died" in out.lower() or "failed" in out.lower(), out[-3000:]
    state = read_checkpoint(os.path.join(run_dir, "checkpoints", "latest"))  # intact, loadable
    assert state["counters"]["env_steps"] >= 60
