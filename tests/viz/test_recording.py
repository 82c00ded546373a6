"""Rerun episode views: frames of a rollout, the entities written, read back with rerun's reader, the still."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from uniintervene_trl.viz import (
    EpisodeViews,
    WorkspaceLimits,
    episode_frames,
    read_recording,
    recording_entities,
)
from uniintervene_trl.viz.snapshot import recording_episodes, render_snapshot

H = 3  # chunk length of the synthetic episode


def _episode(T: int = 10) -> TensorDict:
    """A synthetic agentic episode: policy, a 3-step chunk from step 2, policy, a human takeover at the end.

    As in a raw rollout, the root ``intervener`` of step t is step t - 1's (carried by ``step_mdp``).
    """
    who = torch.tensor([0, 0, 1, 1, 1, 0, 0, 0, 2, 2])[:T, None]
    fired = torch.zeros(T, 1, dtype=torch.bool)
    fired[2] = True
    score = torch.linspace(0.1, 0.9, T)[:, None]
    score[3:5] = float("nan")  # inside the chunk: not scored
    obs = torch.arange(T + 1, dtype=torch.float32)[:, None].expand(T + 1, 6) / 10
    return TensorDict({
        "observation": obs[:-1], "action": torch.arange(T * 7, dtype=torch.float32).reshape(T, 7),
        "value": torch.linspace(0, 1, T)[:, None], "intervener": torch.cat([torch.zeros(1, 1, dtype=who.dtype), who[:-1]]),
        "next": TensorDict({
            "observation": obs[1:], "value": torch.linspace(0, 1, T + 1)[1:, None], "intervener": who,
            "intervention_score": score, "trigger_score": score, "risk": torch.zeros(T, 1), "agentic_fired": fired,
            ("recovery_goal", "index"): torch.where(fired, 1, -1), "progress": torch.linspace(0, 0.5, T)[:, None],
        }, [T]),
    }, [T])


def _memory():
    from uniintervene_trl.recovery import LatentEmbedder, RecoveryMemory

    fail = TensorDict({"observation": torch.eye(6)[:2]}, [2])
    goal = TensorDict({"observation": 2 * torch.eye(6)[:2]}, [2])
    meta = TensorDict({"value_goal": torch.tensor([0.7, 0.9]), "value_start": torch.tensor([0.1, 0.2])}, [2])
    return RecoveryMemory.from_segments(fail, goal, LatentEmbedder(nn.Identity(), ["observation"]), task="Reach",
                                        metadata=meta)


def test_episode_frames_align_states_and_steps():
    td = _episode()
    f = episode_frames(td, cameras={"scene": np.zeros((11, 4, 4, 3), np.uint8)})
    assert f["tcp"].shape == (11, 3) and np.allclose(f["tcp"][:, 0], np.arange(11) / 10)  # o_0 .. o_T
    assert f["value"].shape == (11,) and f["value"][0] == 0.0 and f["value"][-1] == 1.0
    assert f["intervener"].tolist() == [0, 0, 1, 1, 1, 0, 0, 0, 2, 2]
    assert f["fired"].nonzero()[0].tolist() == [2] and f["goal_index"][2] == 1 and f["goal_index"][0] == -1
    assert np.isnan(f["intervention_score"][3:5]).all() and np.isfinite(f["intervention_score"][:3]).all()
    assert np.allclose(f["risk"], 0.5)  # sigmoid(R_hat = 0)
    assert np.isnan(f["progress"][0]) and f["progress"][-1] == pytest.approx(0.5)  # no progress at reset
    with pytest.raises(ValueError, match="expected T \\+ 1"):
        episode_frames(td, cameras={"scene": np.zeros((10, 4, 4, 3), np.uint8)})


def test_views_write_every_entity_and_the_blueprint(tmp_path):
    from rerun.chunk import RrdReader

    path = str(tmp_path / "views.rrd")
    views = EpisodeViews(path, limits=WorkspaceLimits((0, 0, 0), (1, 1, 1), ((-0.1,) * 3, (0.1,) * 3)),
                         memory=_memory(), threshold=0.5)
    views.log_episode("Reach/episode_0", episode_frames(_episode(), cameras={
        "scene": np.full((11, 8, 8, 3), 100, np.uint8), "wrist": np.zeros((11, 8, 8, 3), np.uint8)}))
    views.close()
    ep = "/Reach/episode_0"
    assert {f"{ep}/{e}" for e in ("cameras/scene", "cameras/wrist", "world/workspace", "world/pose_limits",
                                  "world/tcp", "world/tcp_path", "world/goal", "world/chunk", "critic/value",
                                  "critic/intervention_score", "critic/trigger_score", "critic/r_hat", "critic/risk",
                                  "critic/threshold", "intervener", "privileged/progress", "recovery/chunk",
                                  "recovery/goal/observation", "recovery/goal/info")} <= set(recording_entities(path))
    data = read_recording(path)
    assert len([s for s in data[f"{ep}/cameras/scene"]["step"] if s is not None]) == 11
    # s_int only where scored; who acted as state changes with the three named, coloured states
    steps = [s for s, v in zip(data[f"{ep}/critic/intervention_score"]["step"],
                               data[f"{ep}/critic/intervention_score"]["Scalars:scalars"]) if v]
    assert steps == [0, 1, 2, 5, 6, 7, 8, 9]
    states = [(s, v[0]) for s, v in zip(data[f"{ep}/intervener"]["step"], data[f"{ep}/intervener"]["StateChange:state"])
              if v]
    assert states == [(0, "policy"), (2, "agentic"), (5, "policy"), (8, "human")]
    # the chunk: its 3 executed actions, its TCP path, the goal from the memory (entry 1), cleared at step 5
    chunk = data[f"{ep}/recovery/chunk"]
    [(step, tensor)] = [(s, t) for s, t in zip(chunk["step"], chunk["Tensor:data"]) if t]
    assert step == 2 and tensor[0]["shape"] == [H, 7] and tensor[0]["buffer"][:7] == list(range(14, 21))
    goal = data[f"{ep}/recovery/goal/observation"]
    [bars] = [b for b in goal["BarChart:values"] if b]
    assert bars[0]["buffer"] == [0.0, 2.0, 0.0, 0.0, 0.0, 0.0]  # o_g of entry 1
    [text] = [t for t in data[f"{ep}/recovery/goal/info"]["TextDocument:text"] if t]
    assert "memory entry 1 of 2" in text[0] and "value_goal: 0.9" in text[0]
    cleared = [s for s, c in zip(data[f"{ep}/world/chunk"]["step"], data[f"{ep}/world/chunk"].get("Clear:is_recursive",
                                                                                              [])) if c]
    assert cleared == [5]
    [strip] = [s for s in data[f"{ep}/world/chunk"]["LineStrips3D:strips"] if s]
    assert np.allclose(np.asarray(strip[0])[:, 0], [0.2, 0.3, 0.4, 0.5])  # o_2 .. o_5
    # the blueprint is in the recording and beside it
    assert os.path.isfile(str(tmp_path / "views.rbl")) and RrdReader(path).blueprints()
    assert recording_episodes(data) == [ep]


def test_views_reject_misaligned_frames(tmp_path):
    views = EpisodeViews(str(tmp_path / "v.rrd"))
    frames = episode_frames(_episode())
    frames["tcp"] = frames["tcp"][:-1]
    with pytest.raises(ValueError, match="expected T \\+ 1"):
        views.log_episode("Reach/episode_0", frames)
    views.close()


def test_limits_of_a_task_env():
    from uniintervene_trl.envs import gym_env_of, make_env

    env = make_env("RAMInsertion")
    try:
        env.reset()
        lim = WorkspaceLimits.of_env(env)
        ctrl = gym_env_of(env).unwrapped.controller
        assert np.allclose(lim.low, ctrl.low) and np.allclose(lim.high, ctrl.high)
        box = lim.pose_box(np.asarray(ctrl.tcp_pos))
        if ctrl.config.anchor_box is not None:
            assert box is not None and (box[0] <= box[1]).all()
            assert (box[0] >= np.asarray(lim.low) - 1e-9).all() and (box[1] <= np.asarray(lim.high) + 1e-9).all()
        else:
            assert box is None
    finally:
        env.close()


def test_evaluation_renders_and_records_episodes(tmp_path):
    from uniintervene_trl.envs import make_env
    from uniintervene_trl.trainers import evaluate_policy

    env = make_env("RAMInsertion")
    spec = env.action_spec
    env.close()

    def policy(td):
        td.set("action", torch.zeros(spec.shape))
        return td

    seen = []
    views = EpisodeViews.for_task(str(tmp_path / "eval.rrd"), "RAMInsertion")

    def log(i, td, cameras, env):
        frames = episode_frames(td, cameras)
        seen.append((td.shape[0], {k: v.shape[0] for k, v in cameras.items()}))
        limits = WorkspaceLimits.of_env(env)  # this episode's anchor (RAMInsertion's pose limits are at its slot)
        box = limits.pose_box(frames["tcp"][0])
        assert (frames["tcp"] >= box[0] - 0.02).all() and (frames["tcp"] <= box[1] + 0.02).all()
        views.log_episode(f"RAMInsertion/episode_{i}", frames, limits=limits)

    res = evaluate_policy(policy, "RAMInsertion", episodes=2, on_episode=log, record_episodes=1)
    views.close()
    assert res["episodes"] == 2 and len(seen) == 1  # only the first episode is rendered
    T, cams = seen[0]
    assert sorted(cams) == ["scene", "wrist"] and set(cams.values()) == {T + 1}
    data = read_recording(str(tmp_path / "eval.rrd"))
    assert len([s for s in data["/RAMInsertion/episode_0/world/tcp"]["step"] if s is not None]) == T + 1
    assert "/RAMInsertion/episode_0/world/pose_limits" in data
    assert views.limits.anchor is None and not views.limits.anchor_at_reset  # anchored at the slot, not the reset
    png = render_snapshot(str(tmp_path / "eval.rrd"), str(tmp_path / "eval.png"))
    assert os.path.getsize(png) > 10_000


def test_snapshot_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no recording"):
        render_snapshot(str(tmp_path / "missing.rrd"), str(tmp_path / "x.png"))
    path = str(tmp_path / "v.rrd")
    views = EpisodeViews(path)
    views.log_episode("Reach/episode_0", episode_frames(_episode()))
    views.close()
    with pytest.raises(ValueError, match="no episode 'Reach/episode_9'"):
        render_snapshot(path, str(tmp_path / "x.png"), episode="Reach/episode_9")
    assert not os.path.exists(str(tmp_path / "x.png"))
    assert os.path.getsize(render_snapshot(path, str(tmp_path / "x.png"), episode="Reach/episode_0", step=3)) > 0
