"""A person in the loop on the TorchRL side: specs, recorded demos, training with a scripted device."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
import ur7e_envs
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import check_env_specs
from ur7e_envs.teleop import HumanOperator, ScriptedDevice, teleop_wrappers
from ur7e_envs.wrappers import episode_seed

from uniintervene_trl._keys import DEMO_SEED_BASE
from uniintervene_trl.collectors.teleop import collect_teleop_demos
from uniintervene_trl.data import load_demo_dataset
from uniintervene_trl.envs import make_env

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TASK = "RAMInsertion"  # the shortest expert episodes


def expert_script(task: str, seed: int) -> list[dict]:
    """The scripted expert's actions on one seed, as a person's device inputs (replayed open loop)."""
    env = ur7e_envs.make(task)
    env.reset(seed=seed)
    script, done = [], False
    while not done:
        a = env.unwrapped.expert_action()
        script.append({"twist": np.clip(a[:6], -1, 1).tolist(),
                       "gripper": 1.0 if a[6] > 0.5 else (-1.0 if a[6] < -0.5 else 0.0)})
        _, _, terminated, truncated, info = env.step(a)
        done = terminated or truncated
    assert info["success"]
    return script


def test_a_person_in_the_torchrl_env_is_tagged_like_the_simulated_operator():
    device = ScriptedDevice([{}, {"twist": [0, 0, 1, 0, 0, 0]}, {}], loop=True)
    env = make_env("Reach", operator=HumanOperator(device), gym_wrappers=teleop_wrappers(device, view=False,
                                                                                       realtime=False))
    check_env_specs(env, seed=0)
    policy = TensorDictModule(lambda obs: torch.full((*obs.shape[:-1], 7), 0.25), ["observation"], ["action"])
    td = env.rollout(6, policy)
    who = td["next", "intervener"].squeeze(-1).tolist()
    assert 2 in who and 0 in who
    human = td["next", "intervener"].squeeze(-1) == 2
    assert torch.equal(td["next", "executed_action"][human][:, 2], torch.ones(int(human.sum())))
    assert torch.allclose(td["next", "policy_action"], torch.full((6, 7), 0.25))
    with pytest.raises(ValueError, match="num_envs=1"):
        make_env("Reach", num_envs=2, operator=HumanOperator(device))


def test_teleop_demos_keep_successes_discard_resets_and_append(tmp_path):
    out = str(tmp_path / "demos")
    good = expert_script(TASK, episode_seed(DEMO_SEED_BASE, 0))  # the person drives episode 0 to success
    device = ScriptedDevice(good)
    session = collect_teleop_demos(TASK, device, 1, out, view=False, realtime=False)
    assert (session.accepted, session.discarded, session.episode_ids) == (1, 0, [0])
    ds = load_demo_dataset(out)
    assert int(ds.shape[0]) == len(good)
    assert bool((ds["intervener"] == 2).all())
    with open(os.path.join(out, "episodes", "index.jsonl")) as f:
        [meta] = [json.loads(line) for line in f]
    assert meta["teleop"] == "scripted device" and meta["human_steps"] > 0 and meta["success"]
    assert (meta["seed"], meta["episode_index"]) == (episode_seed(DEMO_SEED_BASE, 0), 0)
    # a second session appends after the first (never over it) from episode index 1; a reset request
    # discards that episode, the person drives the next (index 2) to success
    script = [{}, {"reset": True}] + expert_script(TASK, episode_seed(DEMO_SEED_BASE, 2))
    session = collect_teleop_demos(TASK, ScriptedDevice(script), 1, out, seed=DEMO_SEED_BASE, view=False,
                                   realtime=False, max_episodes=3)
    assert session.discarded_reset == 1 and session.accepted == 1 and session.episode_ids == [1]
    assert sorted(os.listdir(os.path.join(out, "episodes"))) == ["ep_000000", "ep_000001", "index.jsonl"]
    assert int(load_demo_dataset(out).shape[0]) == len(good) + len(script) - 2


def _run(*args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", args[0]), *args[1:]], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=600)
    return out


def test_teleop_recipe_records_and_train_hil_runs_with_a_scripted_person(tmp_path):
    script = tmp_path / "person.jsonl"
    ScriptedDevice(expert_script(TASK, episode_seed(DEMO_SEED_BASE, 0))).save(script)
    out = _run("teleop.py", "--task", TASK, "--device", "scripted", "--script", str(script), "--num", "1",
               "--out", "demos", "--no-view", "--no-realtime", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-3000:]
    assert f"{TASK}: 1 accepted, 0 discarded; demos [0]" in out.stdout
    bad = _run("teleop.py", "--task", TASK, "--device", "spacemouse", "--no-view", cwd=tmp_path)
    assert bad.returncode != 0 and "SpaceMouse" in bad.stderr + bad.stdout
    # a person who nudges the arm up every 10th step, for a few hundred training steps
    nudges = tmp_path / "nudges.jsonl"
    nudges.write_text('{"repeat": 9}\n{"twist": [0, 0, 0.5, 0, 0, 0]}\n')
    results = tmp_path / "runs.json"
    out = _run("train_hil.py", "--task", TASK, "--seeds", "0", "--steps", "300", "--demos", "demos", "--out", "runs",
               "--eval-episodes", "1", "--batch-size", "32", "--human-device", "scripted", "--human-script",
               str(nudges), "--no-human-view", "--no-human-realtime", "--results", str(results), cwd=tmp_path)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-3000:]
    with open(tmp_path / "runs" / "hil_serl" / TASK / "seed_0" / "results.json") as f:
        res = json.load(f)
    [record] = json.loads(results.read_text())
    assert record["config"]["human_device"] == "scripted"
    assert 0 < res["human_steps"] < res["env_steps"]
    # the person acts on every 10th of their device's reads, and every read is one env step
    assert res["human_steps"] == pytest.approx(res["env_steps"] / 10, abs=2)
    bad = _run("train_hil.py", "--task", TASK, "--human-device", "scripted", "--out", "runs2", cwd=tmp_path)
    assert bad.returncode != 0 and "human_script" in bad.stderr
