"""Goal images of a state-mode memory: its source episodes replayed to the goal step and rendered."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from uniintervene_trl.viz import (
    EpisodeViews,
    GoalImages,
    episode_frames,
    goal_images_of,
    read_recording,
)


@pytest.fixture(scope="module")
def rollouts(tmp_path_factory):
    from uniintervene_trl.collectors import RolloutConfig, collect_rollouts

    out = str(tmp_path_factory.mktemp("rollouts"))
    collect_rollouts("Reach", 2, out, config=RolloutConfig(modes={"clean": 1.0}, max_episode_steps=12))
    return out


def _memory(rollouts, steps=((0, 2, 5), (1, 1, 4))):
    """A two-entry memory whose goals are logged states ``o_g`` of the source episodes (``(episode, t, goal)``)."""
    from uniintervene_trl.data import RolloutDataset
    from uniintervene_trl.recovery import LatentEmbedder, RecoveryMemory

    ds = RolloutDataset([rollouts])
    fail = torch.stack([ds.episode(e)["observation"][t] for e, t, _ in steps])
    goal = torch.stack([ds.episode(e)["observation"][g] for e, _, g in steps])
    meta = TensorDict({"episode_id": torch.tensor([e for e, _, _ in steps]), "t": torch.tensor([t for _, t, _ in steps]),
                       "value_goal": torch.tensor([0.8, 0.9])}, [len(steps)])
    return ds, RecoveryMemory.from_segments(TensorDict({"observation": fail}, [2]), TensorDict({"observation": goal}, [2]),
                                            LatentEmbedder(nn.Identity(), ["observation"]), task="Reach", metadata=meta)


def test_goal_images_replay_the_source_episode_to_the_goal(rollouts):
    import ur7e_envs

    ds, memory = _memory(rollouts)
    images = GoalImages(memory, [rollouts], image_size=64)
    assert not images.dataset_loaded
    cams = images(0)
    assert sorted(cams) == ["scene", "wrist"] and cams["scene"].shape == (64, 64, 3) and images.deviation[0] < 1e-5
    # the same frames as stepping the episode's logged actions by hand to its step 5
    env = ur7e_envs.make("Reach", obs_mode="state", image_size=64)
    base = env.unwrapped
    base.reset(seed=int(ds.metas[0]["seed"]))
    for a in ds.episode(0)["action"][:5].numpy():
        base.step(a)
    assert np.array_equal(base.render_cameras()["pixels_scene"], cams["scene"])
    env.close()
    assert images(0) is cams  # cached
    images.close()


def test_goal_images_refuse_a_drifted_replay_and_unknown_sources(rollouts, tmp_path):
    ds, memory = _memory(rollouts)
    memory.entries["goal", "observation"][1] += 0.5  # no logged step is this goal any more
    images = GoalImages(memory, [rollouts], image_size=32)
    assert images(1) is None and 1 not in images.deviation
    with pytest.raises(FileNotFoundError, match="audit.json"):
        GoalImages.from_memory_dir(str(tmp_path / "memory"), memory)
    assert goal_images_of(str(tmp_path / "memory"), memory) is None  # a warning, no images
    with open(tmp_path / "audit.json", "w") as f:
        json.dump({"rollouts": [rollouts]}, f)
    assert GoalImages.from_memory_dir(str(tmp_path / "memory"), memory).sources == [rollouts]
    with open(tmp_path / "audit.json", "w") as f:
        json.dump({"rollouts": [str(tmp_path / "gone")]}, f)
    with pytest.raises(FileNotFoundError, match="gone"):
        GoalImages.from_memory_dir(str(tmp_path / "memory"), memory)(0)


def test_views_show_the_rendered_goal(rollouts, tmp_path):
    _, memory = _memory(rollouts)
    T = 6
    fired = torch.zeros(T, 1, dtype=torch.bool)
    fired[1] = True
    td = TensorDict({"observation": torch.rand(T, 8), "action": torch.zeros(T, 7),
                     "next": TensorDict({"observation": torch.rand(T, 8), "agentic_fired": fired,
                                         "intervener": torch.tensor([[0], [1], [1], [1], [0], [0]]),
                                         ("recovery_goal", "index"): torch.where(fired, 0, -1)}, [T])}, [T])
    path = str(tmp_path / "v.rrd")
    views = EpisodeViews(path, memory=memory, goal_images=GoalImages(memory, [rollouts], image_size=32))
    views.log_episode("Reach/episode_0", episode_frames(td))
    views.close()
    data = read_recording(path)
    image = data["/Reach/episode_0/recovery/goal/image"]
    assert [s for s, b in zip(image["step"], image["EncodedImage:blob"]) if b] == [1]
    [text] = [t for t in data["/Reach/episode_0/recovery/goal/info"]["TextDocument:text"] if t]
    assert "source episode replayed" in text[0]
    assert os.path.getsize(path) > 0
