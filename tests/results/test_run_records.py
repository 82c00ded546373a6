"""The record of one run: config diffs, building it from a summary, the commit, validation."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from uniintervene_trl.results import (
    RUN_FIELDS,
    ResultsError,
    append_run,
    config_diff,
    git_commit,
    load_runs,
    run_record,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def test_config_diff_flattens_and_keeps_only_non_defaults():
    from uniintervene_trl.objectives import SACConfig
    from uniintervene_trl.trainers import HILConfig

    default = HILConfig().to_dict()
    run = HILConfig(task="RAMInsertion", seed=2, utd=2.0, sac=SACConfig(cta_ratio=4, gamma=0.99),
                    env_kwargs={"allow_release": False}, operator={"patience": 10}).to_dict()
    assert config_diff(run, default) == {"utd": 2.0, "sac.gamma": 0.99, "sac.cta_ratio": 4,
                                         "operator.patience": 10, "env_kwargs.allow_release": False}
    assert config_diff(default, default) == {}
    # tuples equal lists (JSON round trip); keys only in the defaults are ignored
    assert config_diff({"hidden": (8, 8)}, {"hidden": [8, 8], "x": 1}) == {}
    assert config_diff({"a": {"b": {"c": 1}}}, {"a": {"b": {"c": 2}}}, exclude=()) == {"a.b.c": 1}


def test_run_record_from_a_hil_summary():
    summary = {"task": "Reach", "method": "hil_serl", "seed": 3, "env_steps": 640, "episodes": 8, "human_steps": 160,
               "agent_steps": 0, "ir": 0.25, "ir_thirds": [0.5, 0.25, 0.0], "train_success": 0.625,
               "final_eval": {"success_rate": 0.4, "failed_max_progress": 0.3, "mean_length": 80.0, "episodes": 5},
               "evals": [{"env_step": 320, "success_rate": 0.2}, {"env_step": 640, "success_rate": 0.4}]}
    r = run_record(summary, config={"seed": 3, "utd": 2.0, "sac": {"n_step": 3}},
                   default_config={"seed": 0, "utd": 1.0, "sac": {"n_step": 1}}, wall_clock_s=12.3456,
                   commit="abc1234-dirty", run_dir="runs/x")
    assert set(RUN_FIELDS) <= set(r)
    assert (r["method"], r["task"], r["seed"], r["steps"], r["steps_unit"]) == ("hil_serl", "Reach", 3, 640, "env_steps")
    assert (r["sr"], r["ir"], r["ir_thirds"], r["training_success"]) == (0.4, 0.25, [0.5, 0.25, 0.0], 0.625)
    assert r["wall_clock_s"] == 12.346 and r["commit"] == "abc1234-dirty"
    assert r["config"] == {"utd": 2.0, "sac.n_step": 3}
    assert r["evals"] == [{"env_step": 320, "sr": 0.2}, {"env_step": 640, "sr": 0.4}]
    assert r["failed_max_progress"] == 0.3 and r["human_steps"] == 160 and r["run_dir"] == "runs/x"
    assert "collection" not in r and "achieved_utd" not in r  # not in this summary / config
    with pytest.raises(ResultsError, match="final_eval"):
        run_record({"task": "Reach", "method": "bc", "seed": 0}, config={}, default_config={}, wall_clock_s=1,
                   commit=None, steps=1)


def test_run_record_names_the_collection_path_and_the_achieved_utd():
    summary = {"task": "Reach", "method": "hil_serl", "seed": 0, "env_steps": 600, "ir": 0.2, "learner_updates": 598,
               "achieved_utd": 598 / 600, "final_eval": {"success_rate": 0.5}}
    r = run_record(summary, config={"collection": "async", "num_workers": 2},
                   default_config={"collection": "sync", "num_workers": 1}, wall_clock_s=1.0, commit="abc")
    assert (r["collection"], r["learner_updates"], r["achieved_utd"]) == ("async", 598, 0.9967)
    assert r["config"] == {"collection": "async", "num_workers": 2}


def test_git_commit_matches_head():
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    if head.returncode != 0:
        pytest.skip("no git checkout")
    c = git_commit()
    assert c.removesuffix("-dirty") == head.stdout.strip()
    assert git_commit(cwd="/") is None or not os.path.isdir("/.git")


def test_validation_names_the_entry_and_field(tmp_path, make_record):
    path = tmp_path / "runs.json"
    path.write_text(json.dumps([make_record(), make_record(seed=1, ir_thirds=[0.1, 0.2])]))
    with pytest.raises(ResultsError, match=r"entry 1 \(method='hil_serl', task='PickEggplant', seed=1\): field 'ir_thirds'"):
        load_runs(str(path))
    assert len(load_runs(str(path), validate=False)) == 2
    for bad, field in ((dict(sr=1.5), "sr"), (dict(seed="0"), "seed"), (dict(config=[]), "config"),
                       (dict(wall_clock_s=-1), "wall_clock_s"), (dict(ir=float("nan")), "ir")):
        with pytest.raises(ResultsError, match=f"field '{field}'"):
            append_run(str(tmp_path / "new.json"), make_record(**bad))
    assert not (tmp_path / "new.json").exists()  # an invalid record writes nothing
    with pytest.raises(ResultsError, match="no results file"):
        load_runs(str(tmp_path / "absent.json"))
