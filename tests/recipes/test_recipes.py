"""Smoke runs of the recipes (a few hundred steps each), chained as a user would."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def _run(*args, cwd):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", args[0]), *args[1:]], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out.stdout


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    return str(tmp_path_factory.mktemp("recipes"))


def test_demos_bc_hil_evaluate_table(workdir):
    task = "RAMInsertion"  # the shortest expert episodes
    out = _run("collect_demos.py", "--task", task, "--num", "3", "--out", "runs/demos", cwd=workdir)
    assert "3 demos" in out
    # refuses to overwrite existing demos
    env = dict(os.environ, MUJOCO_GL="egl")
    again = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "collect_demos.py"), "--task", task,
                            "--num", "3", "--out", "runs/demos"], cwd=workdir, env=env, capture_output=True, text=True)
    assert again.returncode != 0 and "already holds demos" in again.stderr
    out = _run("train_bc.py", "--task", task, "--demos", "runs/demos", "--out", "runs/bc", "--seeds", "0",
               "--steps", "100", "--eval-episodes", "2", cwd=workdir)
    assert "SR" in out
    out = _run("train_hil.py", "--task", task, "--seeds", "0", "--steps", "200", "--demos", "runs/demos",
               "--out", "runs", "--eval-episodes", "2", "--checkpoint-every", "100", "--batch-size", "32", cwd=workdir)
    assert "IR" in out
    run = os.path.join(workdir, "runs", "hil_serl", task, "seed_0")
    with open(os.path.join(run, "results.json")) as f:
        res = json.load(f)
    assert res["env_steps"] >= 200 and 0.0 <= res["ir"] <= 1.0
    out = _run("evaluate.py", run, "--episodes", "2", cwd=workdir)
    assert json.loads(out.strip().splitlines()[-1])["episodes"] == 2
    out = _run("make_table.py", "--runs", "runs", "--out", "runs/table1.md", "--curves", "runs/curves", cwd=workdir)
    assert "HIL-SERL" in out and "85" in out  # the paper's RAM SR beside ours
    assert os.path.isfile(os.path.join(workdir, "runs", "curves", f"hil_serl_{task}.png"))


def test_train_hil_with_two_collector_workers(workdir):
    out = _run("train_hil.py", "--task", "RAMInsertion", "--seeds", "0", "--steps", "60", "--demos", "", "--out", "runs_mp",
               "--eval-episodes", "1", "--checkpoint-every", "0", "--batch-size", "16", "--num-workers", "2",
               "--worker-frames", "10", "--env-kwargs", '{"max_episode_steps": 20}', cwd=workdir)
    assert "IR" in out
    with open(os.path.join(workdir, "runs_mp", "hil_serl", "RAMInsertion", "seed_0", "results.json")) as f:
        res = json.load(f)
    assert res["env_steps"] >= 60 and res["env_steps"] % 20 == 0  # whole 20-step episodes only


def test_expert_eval_and_demo(workdir):
    out = _run("expert_eval.py", "--task", "RAMInsertion", "--seeds", "3", cwd=workdir)
    assert '"success_rate": 1.0' in out
    out = _run("demo.py", "--task", "RAMInsertion", "--seeds", "1", "--image-size", "64", "--out", "demo", cwd=workdir)
    assert "RAMInsertion" in out
    assert os.path.getsize(os.path.join(workdir, "demo", "demo.rrd")) > 1000
    assert os.path.isfile(os.path.join(workdir, "demo", "RAMInsertion.png"))


def test_rollouts_value_intervention_chain(workdir):
    out = _run("collect_rollouts.py", "--task", "Reach", "--episodes", "12", "--out", "rollouts/Reach", cwd=workdir)
    assert "episodes" in out.lower()
    _run("train_value.py", "--rollouts", "rollouts/Reach", "--out", "value/Reach", "--max-epochs", "2", cwd=workdir)
    assert os.path.isfile(os.path.join(workdir, "value", "Reach", "quality.json"))
    assert os.path.isfile(os.path.join(workdir, "value", "Reach", "value_overlay.png"))
    _run("train_intervention.py", "--rollouts", "rollouts/Reach", "--value", "value/Reach/value",
         "--out", "intervention/Reach", "--epochs", "2", cwd=workdir)
    produced = os.listdir(os.path.join(workdir, "intervention", "Reach"))
    assert produced, "train_intervention wrote nothing"


def test_upgrade_episodes_refuses_a_current_layout_log(workdir):
    # rollouts written by the current env are not of the former layout: a clear error, nothing written
    _run("collect_rollouts.py", "--task", "Reach", "--episodes", "1", "--out", "up/Reach", cwd=workdir)
    env = dict(os.environ, MUJOCO_GL="egl")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "upgrade_episodes.py"),
                          "up/Reach", "up/new"], cwd=workdir, env=env, capture_output=True, text=True)
    assert out.returncode != 0 and "not a unit quaternion" in out.stderr
    assert not os.path.exists(os.path.join(workdir, "up", "new"))
