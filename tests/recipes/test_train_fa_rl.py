"""recipes/train_fa_rl.py on a tiny generated dataset, then method ``fa_rl`` builds and runs from its artifact."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def test_train_fa_rl_recipe_and_agentic_method(tmp_path):
    from uniintervene_trl.collectors import RolloutConfig, collect_rollouts
    from uniintervene_trl.envs import make_env
    from uniintervene_trl.modules.value import ProxyValue, save_proxy_value
    from uniintervene_trl.trainers.methods import agentic_config_for, build_agentic_intervention

    task = "PickEggplant"
    rollouts = tmp_path / "runs" / "rollouts" / task
    collect_rollouts(task, 4, str(rollouts), config=RolloutConfig(max_episode_steps=30))
    obs_dim = make_env(task).observation_spec["observation"].shape[-1]
    value = save_proxy_value(ProxyValue(obs_dim, hidden=(16,), latent_dim=8),
                             str(tmp_path / "runs" / "value" / task / "value"))
    out, results = tmp_path / "runs" / "fa_rl" / task, tmp_path / "fa_rl.json"
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "train_fa_rl.py"), "--task", task,
                           "--rollouts", str(rollouts), "--value", value, "--out", str(out),
                           "--results", str(results), "--predictor-steps", "20", "--recovery-steps", "20",
                           "--hidden", "16"], cwd=str(tmp_path), env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    assert sorted(os.listdir(out)) == ["failure_labels.npz", "metrics.json", "predictor", "recovery"]
    with open(out / "metrics.json") as f:
        metrics = json.load(f)
    assert metrics["labels"]["episodes"] + metrics["labels"]["drifted"] == 4
    assert metrics["train"]["steps"] > 0 and 0.0 <= metrics["train"]["positive_rate"] <= 1.0
    with open(results) as f:
        (record,) = json.load(f)
    assert record["task"] == task and "val_f1" in record and record["train_seconds"] > 0
    # the registry's fa_rl method loads the artifact and runs online
    cfg = agentic_config_for("fa_rl", {"root": str(tmp_path / "runs")})
    transform = build_agentic_intervention(task, cfg)
    td = make_env(task, transforms=[transform]).rollout(12)
    assert td["next", "intervention_score"].shape == (12, 1)
    assert td["next", "failure"].shape == (12, 1)


if __name__ == "__main__":
    pytest.main([__file__, "--capture", "no", "--exitfirst"])
