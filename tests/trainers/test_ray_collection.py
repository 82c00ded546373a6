"""Collection in Ray actors (``HILConfig.collection="ray"``, TorchRL's ``RayCollector``) on a local 2-CPU cluster.

One test, because a Ray cluster takes tens of seconds to start: a Ray actor killed (SIGKILL)
after the first checkpoint stops the run with a clear error naming the worker, the checkpoint
intact; the resumed run then has whole episodes of both actors, the configured UTD, and the
recorded seeds restoring each episode's start.
"""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pytest
import ur7e_envs

from uniintervene_trl.collectors.weight_sync import CollectorWorkerDied
from uniintervene_trl.data.episodes import load_episodes
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer
from uniintervene_trl.trainers.checkpoints import read_checkpoint

pytest.importorskip("ray")

TINY = dict(task="Reach", training_starts=50, eval_episodes=1, buffer_capacity=2000, worker_frames=10,
            progress_bar=False, sac=SACConfig(batch_size=16), hidden=(32, 32), collection="ray", num_workers=2)


def _index(run_dir):
    with open(os.path.join(run_dir, "episodes", "index.jsonl")) as f:
        return [json.loads(line) for line in f]


class _KillsActorAtFirstCheckpoint(HILTrainer):
    """Kills the process of Ray actor 1 (SIGKILL) right after the first checkpoint is written."""

    killed_pid: int | None = None

    def save_checkpoint(self):
        out = super().save_checkpoint()
        if self.killed_pid is None:
            import ray

            actor = self.collector.remote_collectors[1]
            self.killed_pid = ray.get(actor.__ray_call__.remote(lambda _self: os.getpid()))
            os.kill(self.killed_pid, signal.SIGKILL)
        return out


def test_ray_collection_survives_a_killed_actor_and_resumes_with_whole_episodes(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    run_dir = str(tmp_path / "run")
    trainer = _KillsActorAtFirstCheckpoint(HILConfig(total_steps=300, checkpoint_every=100, utd=1.0, **TINY), run_dir)
    start = time.monotonic()
    with pytest.raises(CollectorWorkerDied, match=r"collector worker 1 died .*latest checkpoint \(1\d\d env steps"):
        trainer.train()
    assert time.monotonic() - start < 120  # bounded: never a hang
    ckpt = read_checkpoint(os.path.join(run_dir, "checkpoints", "latest"))  # intact, loadable
    assert 100 <= ckpt["counters"]["env_steps"] < 300
    summary = HILTrainer(HILConfig(total_steps=300, checkpoint_every=100, utd=1.0, **TINY), run_dir,
                         resume=True).train()
    index = _index(run_dir)
    # utd learner steps per stored env step after each episode at or past training_starts (timing decides
    # which actor's episode comes first, and so how many steps come before the learner starts)
    learned = sum(e["length"] for e in index if e["env_step"] >= TINY["training_starts"])
    assert 0 < learned <= summary["env_steps"] and summary["learner_updates"] == learned
    eps = load_episodes(run_dir)
    assert [e["episode"] for e in index] == list(range(len(index))) and len(eps) == len(index)
    assert len({e["episode_index"] for e in index}) == len(index)  # no episode (seed) twice
    for e in eps:
        done = e["next", "done"].reshape(-1)
        assert bool(done[-1]) and not bool(done[:-1].any())  # complete, not partial
    assert sum(e["length"] for e in index) == sum(e.shape[0] for e in eps) == summary["env_steps"]
    assert summary["episodes"] == len(index) and summary["env_steps"] >= 300
    assert {e["episode_index"] % 2 for e in index} == {0, 1}  # both actors' episodes came back
    env = ur7e_envs.make("Reach")
    for meta, ep in list(zip(index, eps))[::3]:  # the recorded seeds are the actors' real ones
        obs, _ = env.reset(seed=meta["seed"])
        assert np.allclose(obs["state"], ep["observation"][0].numpy(), atol=1e-6)
