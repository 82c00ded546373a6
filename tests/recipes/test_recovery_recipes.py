"""Smoke run of the recovery chain: rollouts -> value -> memory -> FAST + pi_rec -> sim recovery rate."""

from __future__ import annotations

import json
import os
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def _run(*args, cwd, check=True):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", args[0]), *args[1:]], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=900)
    if check:
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    return out


def test_memory_and_recovery_chain(tmp_path):
    from uniintervene_trl.results import RECOVERY_FIELDS, load_recovery_results

    cwd = str(tmp_path)
    results = os.path.join(cwd, "recovery.json")  # never the repo's docs/results
    _run("collect_rollouts.py", "--task", "Reach", "--episodes", "16", "--out", "rollouts/Reach", cwd=cwd)
    _run("train_value.py", "--rollouts", "rollouts/Reach", "--out", "value/Reach", "--max-epochs", "2", cwd=cwd)
    out = _run("build_memory.py", "--task", "Reach", "--rollouts", "rollouts/Reach", "--value", "value/Reach/value",
               "--out", "memory/Reach", "--delta", "0.1", "--start-min", "0", "--goal-min", "0",
               "--results", results, cwd=cwd).stdout
    assert "candidates" in out
    with open(os.path.join(cwd, "memory", "Reach", "audit.json")) as f:
        audit = json.load(f)
    assert audit["candidates"] > 0 and audit["overrides"]["delta"] == 0.1
    assert 0 < audit["memory"]["items"] <= 120 and audit["memory"]["audit_train"]["all"]["queries"] > 0
    for name in ("memory", "memory_centered", "segments_train", "segments_val"):
        assert os.path.isdir(os.path.join(cwd, "memory", "Reach", name)), name
    # a memory that does not fit: another task -> a clear error from the recovery recipe
    bad = _run("train_recovery.py", "--task", "PickEggplant", "--memory", "memory/Reach", "--out", "rec/x",
               cwd=cwd, check=False)
    assert bad.returncode != 0 and "holds the memory of Reach" in bad.stderr
    # held-out states from a memory scored by another value: refused before any training
    other = os.path.join(cwd, "memory", "Other")
    os.makedirs(other)
    with open(os.path.join(other, "audit.json"), "w") as f:
        json.dump({**audit, "value": "value/Other/value"}, f)
    bad = _run("train_recovery.py", "--task", "Reach", "--memory", "memory/Reach", "--out", "rec/y",
               "--states-memory", "memory/Other", cwd=cwd, check=False)
    assert bad.returncode != 0 and "scores its episodes with value/Other/value" in bad.stderr
    assert not os.path.exists(os.path.join(cwd, "rec", "y"))
    out = _run("train_recovery.py", "--task", "Reach", "--memory", "memory/Reach", "--out", "recovery/Reach",
               "--epochs", "2", "--states", "4", "--results", results, cwd=cwd).stdout
    assert "recovery" in out
    with open(os.path.join(cwd, "recovery", "Reach", "report.json")) as f:
        report = json.load(f)
    assert set(report["recovery"]) == {"recovery", "no_goal", "zero", "logged", "expert"}
    assert report["fast"]["valid_rate"] == 1.0 and report["fast"]["tokens_per_chunk"] > 0
    for name in ("tokenizer", "policy_goal", "policy_no_goal"):
        assert os.path.isdir(os.path.join(cwd, "recovery", "Reach", name)), name
    [rec] = load_recovery_results(results)
    assert rec["task"] == "Reach" and set(RECOVERY_FIELDS) <= set(rec)
    assert set(rec["baselines"]) == {"zero", "logged", "no_goal"}
    # decoded under the coefficient budget: every chunk the trials ran was well-formed (no validation split here)
    assert rec["head"] == "fast" and rec["valid_rate"] == rec["trial_valid_rate"] == 1.0
    # a continuous head on the same memory: its own record beside FAST's, sharing the memory fields
    out = _run("train_recovery.py", "--task", "Reach", "--memory", "memory/Reach", "--out", "recovery_l1/Reach",
               "--head", "l1", "--epochs", "2", "--states", "4", "--segments", "expert_windows",
               "--weighting", "value_gain", "--states-memory", "memory/Reach", "--results", results, cwd=cwd).stdout
    assert "[l1]" in out
    assert not os.path.isdir(os.path.join(cwd, "recovery_l1", "Reach", "tokenizer"))
    fast, l1 = load_recovery_results(results)
    assert (fast["head"], l1["head"]) == ("fast", "l1") and l1["candidates"] == fast["candidates"]
    assert l1["valid_rate"] == 1.0 and "token_accuracy" not in l1 and 0.0 <= l1["recovery_rate"] <= 1.0
    assert l1["recovery_config"]["segments"] == "expert_windows" and l1["segments_train"] > 0
    assert l1["prior_episodes"] == {"scripted": 16, "hil_logs": 0}
    assert l1["recovery_config"]["states_memory"] == "memory/Reach"  # named in the record (make_table's label)


def test_expert_windows_keep_only_the_humans_steps_of_a_hil_log():
    """A scripted rollout gives its unperturbed windows; a HIL-SERL log only windows the human acted throughout."""
    import importlib.util

    import torch

    from uniintervene_trl import Intervener
    from uniintervene_trl.collectors import ROLLOUT_SOURCE
    from uniintervene_trl.data import RolloutDataset, SplitConfig
    from uniintervene_trl.data.rollouts import _toy_episodes

    spec = importlib.util.spec_from_file_location("train_recovery", os.path.join(ROOT, "recipes", "train_recovery.py"))
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    eps, metas = _toy_episodes([20, 20], [True, True])
    eps[0]["perturbation"] = torch.zeros(20, 1, dtype=torch.int64)
    eps[0]["perturbation"][4:6] = 1  # an injected perturbation at steps 4-5
    metas[0]["source"] = ROLLOUT_SOURCE
    eps[1]["intervener"][10:20] = int(Intervener.HUMAN)  # the operator took over at step 10 of the learner's episode
    ds = RolloutDataset.from_episodes(eps, metas, SplitConfig(method="permutation", fractions=(1.0, 0.0, 0.0)))
    seg = recipe._expert_windows(ds, "train", torch.zeros(1, 4), horizon=8, stride=1)
    starts = {int(e): sorted(int(t) for t, i in zip(seg["t"], seg["episode_id"]) if int(i) == int(e))
              for e in seg["episode_id"].unique()}
    assert starts[0] == list(range(6, 13))  # windows clear of steps 4-5, from either end of the 20 steps
    assert starts[1] == list(range(10, 13))  # the human's steps 10-19 only, never the learner's


def test_recovery_variant_label_names_a_memory_with_hil_logs():
    """make_table's variant label says when the memory held HIL-SERL log episodes, and how many scripted rollouts beside them."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_table", os.path.join(ROOT, "recipes", "make_table.py"))
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    cfg = {"recovery_config": {"segments": "expert_windows", "window_stride": 1, "goal_source": "retrieved"}}
    assert recipe.variant_label(cfg) == "segments expert_windows (stride 1), goal retrieved"
    assert recipe.variant_label({**cfg, "prior_episodes": {"scripted": 400, "hil_logs": 0}}) == recipe.variant_label(cfg)
    assert recipe.variant_label({**cfg, "prior_episodes": {"scripted": 400, "hil_logs": 12}}).endswith(
        "memory: 400 scripted + 12 HIL-SERL log episodes")
    # a training seed, the states of another seed and a wider head are named (the defaults are not)
    seeded = {"recovery_config": {**cfg["recovery_config"], "seed": 1, "states_seed": 0, "execute_steps": 2,
                                  "head_hidden": [256, 256], "epochs": 30}}
    assert recipe.variant_label(seeded).endswith("re-decoded every 2 steps, training seed 1, states of seed 0")
    wide = {"recovery_config": {**cfg["recovery_config"], "seed": 0, "states_seed": 0, "head_hidden": [512, 512, 512],
                                "epochs": 60}}
    assert recipe.variant_label(wide).endswith("goal retrieved, head MLP 512x512x512, 60 epochs")
    elsewhere = {"recovery_config": {**cfg["recovery_config"], "states_memory": "runs/memory_hil/RAMInsertion"}}
    assert recipe.variant_label(elsewhere).endswith("held-out states of runs/memory_hil/RAMInsertion")
