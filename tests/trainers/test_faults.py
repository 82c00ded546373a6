"""Faults a run survives with a clear error and no saved data lost (issue 24 item 4).

The disk-full cases run in a subprocess under ``RLIMIT_FSIZE`` (a write past the limit fails with
EFBIG, as a full disk fails with ENOSPC; both are ``OSError``s at the same call), so they hold on
any machine without mounting a small tmpfs.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys

import pytest

from uniintervene_trl.data.episodes import EpisodeLog, EpisodeLogError, load_episodes
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer, RunFolderError
from uniintervene_trl.trainers.checkpoints import read_checkpoint

TINY = dict(task="Reach", training_starts=50, eval_episodes=1, buffer_capacity=2000, progress_bar=False,
            sac=SACConfig(batch_size=16), hidden=(32, 32))


def _digest(folder):
    """path -> sha1 of every file under ``folder``."""
    out = {}
    for root, _, files in os.walk(folder):
        for name in files:
            path = os.path.join(root, name)
            with open(path, "rb") as f:
                out[os.path.relpath(path, folder)] = hashlib.sha1(f.read()).hexdigest()
    return out


def _train(run_dir, total_steps, resume=False):
    cfg = HILConfig(total_steps=total_steps, checkpoint_every=60, **TINY)
    return HILTrainer(cfg, run_dir, resume=resume).train()


_LIMITED = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer
cfg = HILConfig(total_steps=int(sys.argv[3]), checkpoint_every=60, task="Reach", training_starts=50, eval_episodes=1,
                buffer_capacity=2000, progress_bar=False, sac=SACConfig(batch_size=16), hidden=(32, 32))
HILTrainer(cfg, sys.argv[1], resume=True).train()
"""


def _limited(run_dir, limit_bytes, total_steps):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-c", _LIMITED, run_dir, str(limit_bytes), str(total_steps)], env=env,
                          capture_output=True, text=True, timeout=300)


def test_an_uncreatable_run_folder_is_refused_naming_it(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.raises(RunFolderError, match="a_file/run.*cannot be created or written"):
        HILTrainer(HILConfig(total_steps=60, **TINY), str(blocker / "run"))
    assert blocker.read_text() == "not a folder" and sorted(os.listdir(tmp_path)) == ["a_file"]


def test_a_full_disk_at_a_checkpoint_stops_the_run_and_leaves_the_last_checkpoint(tmp_path):
    run_dir = str(tmp_path / "run")
    _train(run_dir, 60)  # a complete run with its checkpoint at 60 steps
    ckpt = os.path.join(run_dir, "checkpoints", "latest")
    before = _digest(ckpt)
    out = _limited(run_dir, 64 * 1024, 200)  # episodes fit, the next checkpoint's files do not
    assert out.returncode != 0
    assert "RunFolderError" in out.stderr and "could not write the checkpoint" in out.stderr, out.stderr[-3000:]
    assert "the previous checkpoint is left as it was" in out.stderr
    assert _digest(ckpt) == before  # untouched, and nothing half-written beside it
    assert sorted(os.listdir(os.path.dirname(ckpt))) == ["latest"]
    # the disk has room again: the run resumes from the checkpoint, the log cut back to it, and finishes
    summary = _train(run_dir, 120, resume=True)
    index = EpisodeLog(run_dir).index()
    assert summary["episodes"] == len(index) == len(load_episodes(run_dir))
    assert sum(e["length"] for e in index) == summary["env_steps"]


def test_a_full_disk_at_an_episode_leaves_the_episode_log_as_it_was(tmp_path):
    run_dir = str(tmp_path / "run")
    _train(run_dir, 60)
    log = os.path.join(run_dir, "episodes")
    before = _digest(log)
    out = _limited(run_dir, 4096, 200)  # the buffers start (a 4 KiB shared-memory arena), no episode file fits
    assert out.returncode != 0
    assert "EpisodeLogError" in out.stderr and "could not write episode" in out.stderr, out.stderr[-3000:]
    assert "the episode log is as it was before this episode" in out.stderr
    # the resume cut the log back to the checkpoint (the same episodes), the failed one left no trace
    assert _digest(log) == before
    assert not [n for n in os.listdir(log) if n.endswith(".tmp")]
    read_checkpoint(os.path.join(run_dir, "checkpoints", "latest"))  # still whole


def test_a_corrupted_episode_or_index_is_named_and_nothing_is_changed(tmp_path):
    run_dir = str(tmp_path / "run")
    _train(run_dir, 60)
    log = os.path.join(run_dir, "episodes")
    episode = sorted(n for n in os.listdir(log) if n.startswith("ep_"))[0]
    data = next(os.path.join(r, f) for r, _, fs in os.walk(os.path.join(log, episode)) for f in fs
                if f.endswith(".memmap"))
    with open(data, "r+b") as f:  # a file cut short, as by a crash of the disk or a bad copy
        f.truncate(os.path.getsize(data) // 2)
    before = _digest(run_dir)
    with pytest.raises(EpisodeLogError, match=f"{episode}.*corrupt"):
        load_episodes(run_dir)
    assert _digest(run_dir) == before
    # a torn line in the index: named with its line number, on load and on resume
    os.truncate(data, 0)
    index = os.path.join(log, "index.jsonl")
    with open(index, "a") as f:
        f.write('{"episode": 99, "len')
    before = _digest(run_dir)
    lines = sum(1 for _ in open(index))
    with pytest.raises(EpisodeLogError, match=rf"index.jsonl:{lines}: the episode index is corrupt"):
        EpisodeLog(run_dir).index()
    with pytest.raises(EpisodeLogError, match="index.jsonl"):
        HILTrainer(HILConfig(total_steps=120, checkpoint_every=60, **TINY), run_dir, resume=True)
    assert _digest(run_dir) == before
    assert json.loads(open(index).readline())["episode"] == 0
