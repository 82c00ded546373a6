"""Collection in Ray actors (``HILConfig.collection="ray"``, TorchRL's ``RayCollector``) on a local 2-CPU cluster.

One test, because a Ray cluster takes tens of seconds to start: whole episodes of both actors,
the configured UTD, the recorded seeds restoring each episode's start, and a resume from the
checkpoint on the same path.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import ur7e_envs

from uniintervene_trl.data.episodes import load_episodes
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer

pytest.importorskip("ray")

TINY = dict(task="Reach", training_starts=50, eval_episodes=1, buffer_capacity=2000, worker_frames=10,
            progress_bar=False, sac=SACConfig(batch_size=16), hidden=(32, 32), collection="ray", num_workers=2)


def _index(run_dir):
    with open(os.path.join(run_dir, "episodes", "index.jsonl")) as f:
        return [json.loads(line) for line in f]


def test_ray_collection_stores_whole_episodes_of_both_actors_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    run_dir = str(tmp_path / "run")
    first = HILTrainer(HILConfig(total_steps=200, checkpoint_every=100, utd=1.0, **TINY), run_dir).train()
    assert first["achieved_utd"] == pytest.approx(1.0, abs=0.01)
    summary = HILTrainer(HILConfig(total_steps=300, checkpoint_every=100, utd=1.0, **TINY), run_dir,
                         resume=True).train()
    index = _index(run_dir)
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
