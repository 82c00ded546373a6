"""Smoke runs of the recipes (a few hundred steps each), chained as a user would."""

from __future__ import annotations

import json
import math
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


def _records(path):
    with open(path) as f:
        return json.load(f)


def _episode_log(path, n):
    """The ``index.jsonl`` records of an episode log that must hold exactly ``n`` episodes."""
    assert sorted(os.listdir(path)) == [f"ep_{i:06d}" for i in range(n)] + ["index.jsonl"]
    with open(os.path.join(path, "index.jsonl")) as f:
        index = [json.loads(line) for line in f]
    assert [e["episode"] for e in index] == list(range(n))
    return index


def _thirds(index):
    """IR per third of the episodes (as ``HILTrainer.summary`` cuts them)."""
    n = len(index)
    parts = [index[i * n // 3:(i + 1) * n // 3] for i in range(3)] if n >= 3 else [index] * 3
    return [sum(e["human_steps"] for e in t) / max(sum(e["length"] for e in t), 1) for t in parts]


def test_demos_bc_hil_evaluate_table(workdir):
    from uniintervene_trl.results import RUN_FIELDS, git_commit, load_runs

    task = "RAMInsertion"  # the shortest expert episodes
    results = os.path.join(workdir, "results", "runs.json")  # never the repo's docs/results
    out = _run("collect_demos.py", "--task", task, "--num", "3", "--out", "runs/demos", cwd=workdir)
    demos = _episode_log(os.path.join(workdir, "runs", "demos", task, "episodes"), 3)
    assert all(d["task"] == task and d["success"] and d["demo"] for d in demos)
    assert all(d["human_steps"] == d["length"] > 0 for d in demos)  # the expert drives every step
    n_demo = sum(d["length"] for d in demos)
    assert f"{task}: 3 demos, {n_demo} transitions" in out
    # refuses to overwrite existing demos
    env = dict(os.environ, MUJOCO_GL="egl")
    again = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "collect_demos.py"), "--task", task,
                            "--num", "3", "--out", "runs/demos"], cwd=workdir, env=env, capture_output=True, text=True)
    assert again.returncode != 0 and "already holds demos" in again.stderr
    out = _run("train_bc.py", "--task", task, "--demos", "runs/demos", "--out", "runs/bc", "--seeds", "0",
               "--steps", "100", "--eval-episodes", "2", "--results", results, cwd=workdir)
    bc_dir = os.path.join(workdir, "runs", "bc", task, "seed_0")
    assert sorted(os.listdir(bc_dir)) == ["actor.pt", "results.json"]
    bc_res = _records(os.path.join(bc_dir, "results.json"))
    assert (bc_res["task"], bc_res["method"], bc_res["seed"], bc_res["ir"]) == (task, "bc", 0, None)
    assert bc_res["final_eval"]["episodes"] == 2 and bc_res["demo_transitions"] == n_demo
    assert bc_res["bc_loss"] and all(math.isfinite(v) for v in bc_res["bc_loss"])
    assert f"{task} seed 0: SR {bc_res['final_eval']['success_rate']:.0%}" in out
    [bc] = _records(results)
    assert bc["sr"] == bc_res["final_eval"]["success_rate"]
    assert set(RUN_FIELDS) <= set(bc)
    assert (bc["method"], bc["task"], bc["seed"], bc["steps"], bc["steps_unit"]) == ("bc", task, 0, 100, "gradient_steps")
    assert bc["sr"] in (0.0, 0.5, 1.0) and bc["ir"] is None and bc["ir_thirds"] is None and bc["training_success"] is None
    assert bc["config"] == {"steps": 100, "eval_episodes": 2} and bc["wall_clock_s"] > 0
    head = git_commit()
    assert (bc["commit"] or "").removesuffix("-dirty") == (head or "").removesuffix("-dirty")
    out = _run("train_hil.py", "--task", task, "--seeds", "0", "--steps", "200", "--demos", "runs/demos",
               "--out", "runs", "--eval-episodes", "2", "--checkpoint-every", "100", "--batch-size", "32",
               "--gamma", "0.95", "--demo-fraction", "0.25", "--operator", '{"patience": 6}',
               "--results", results, cwd=workdir)
    assert "appended run 2" in out
    run = os.path.join(workdir, "runs", "hil_serl", task, "seed_0")
    assert {"checkpoints", "config.json", "episodes", "logs", "results.json"} <= set(os.listdir(run))
    assert os.path.isfile(os.path.join(run, "checkpoints", "latest", "COMPLETE"))
    with open(os.path.join(run, "results.json")) as f:
        res = json.load(f)
    assert res["env_steps"] >= 200 and 0.0 <= res["ir"] <= 1.0
    # the summary's numbers are the episode log's: whole episodes, the operator's steps, IR and its thirds
    log = _episode_log(os.path.join(run, "episodes"), res["episodes"])
    assert sum(e["length"] for e in log) == res["env_steps"] and log[-1]["env_step"] == res["env_steps"]
    assert sum(e["human_steps"] for e in log) == res["human_steps"] > 0  # patience 6: the operator takes over
    assert res["ir"] == pytest.approx(res["human_steps"] / res["env_steps"])
    assert res["ir_thirds"] == pytest.approx(_thirds(log))
    assert res["train_success"] == pytest.approx(sum(e["success"] for e in log) / len(log))
    final = res["final_eval"]
    assert final["episodes"] == 2 and final["env_step"] == res["env_steps"] and res["evals"][-1] == final
    assert 0.0 <= final["success_rate"] <= 1.0 and 0 < final["mean_length"] <= 100  # RAMInsertion's horizon
    assert f"{task} seed 0: SR {final['success_rate']:.0%}  IR {res['ir']:.1%}" in out
    with open(os.path.join(run, "config.json")) as f:
        cfg = json.load(f)
    assert cfg["sac"]["gamma"] == 0.95 and cfg["sac"]["batch_size"] == 32 and cfg["demo_fraction"] == 0.25
    assert cfg["operator"] == {"patience": 6} and cfg["sac"]["cta_ratio"] == 2  # not given: the default
    bc2, hil = load_runs(results)  # validates every record
    assert bc2 == bc
    assert (hil["method"], hil["task"], hil["seed"], hil["steps"], hil["steps_unit"]) == (
        "hil_serl", task, 0, res["env_steps"], "env_steps")
    assert hil["sr"] == res["final_eval"]["success_rate"] and hil["ir"] == pytest.approx(res["ir"])
    assert hil["ir_thirds"] == pytest.approx(res["ir_thirds"]) and len(hil["ir_thirds"]) == 3
    assert hil["training_success"] == pytest.approx(res["train_success"]) and hil["wall_clock_s"] > 0
    assert hil["config"] == {"total_steps": 200, "eval_episodes": 2, "checkpoint_every": 100, "sac.batch_size": 32,
                             "sac.gamma": 0.95, "demo_fraction": 0.25, "operator.patience": 6,
                             "demo_path": os.path.join("runs", "demos", task)}
    assert hil["evals"] == [{"env_step": res["env_steps"], "sr": hil["sr"]}] and hil["run_dir"] == os.path.join(
        "runs", "hil_serl", task, "seed_0")
    out = _run("evaluate.py", run, "--episodes", "2", cwd=workdir)
    ev = json.loads(out.strip().splitlines()[-1])
    assert ev["episodes"] == 2 and ev["success_rate"] in (0.0, 0.5, 1.0) and 0 < ev["mean_length"] <= 100
    assert {"success_rate", "mean_length", "episodes"} <= set(ev)
    # --rerun: the first episode's views, cameras rendered from the simulator in the state obs mode
    from uniintervene_trl.viz import recording_entities

    out = _run("evaluate.py", run, "--episodes", "2", "--rerun", "runs/eval.rrd", "--rerun-episodes", "1",
               cwd=workdir)
    assert json.loads(out.strip().splitlines()[-2]) == ev  # recording changes nothing evaluated
    assert "recording: runs/eval.rrd" in out and os.path.isfile(os.path.join(workdir, "runs", "eval.rbl"))
    ents = recording_entities(os.path.join(workdir, "runs", "eval.rrd"))
    ep = f"/{task}/hil_serl/episode_0"
    assert {f"{ep}/cameras/scene", f"{ep}/cameras/wrist", f"{ep}/world/tcp_path", f"{ep}/world/workspace",
            f"{ep}/intervener", f"{ep}/privileged/progress"} <= set(ents)
    assert not any(e.startswith(f"/{task}/hil_serl/episode_1") for e in ents)
    diag = json.loads(_run("diagnose_run.py", run, "--demos", "runs/demos", "--rollouts", "1",
                           cwd=workdir).strip().splitlines()[-1])
    assert 0.0 <= diag["ranking"] <= 1.0 and diag["task"] == task
    assert 0.0 < diag["return_start"] <= 1.0  # the 3 demos succeed: gamma^(T-1)
    assert len(diag["policy_expert_gap"]) == 7 and diag["batch_operator_share"] >= 0.25
    from uniintervene_trl.envs import active_action_dims

    assert len(diag["policy_scale"]) == len(active_action_dims(task, {})) and min(diag["policy_scale"]) > 0
    assert {diag["sr_mode"], diag["sr_sampled"]} <= {0.0, 1.0} and diag["length_sampled"] >= 1
    readme = os.path.join(workdir, "README.md")
    with open(readme, "w") as f:
        f.write("# r\n<!-- table1:begin -->\nOLD TEXT\n<!-- table1:end -->\nmid\n"
                "<!-- hil_serl_seeds:begin -->\nOLD TEXT\n<!-- hil_serl_seeds:end -->\nend\n")
    out = _run("make_table.py", "--results", results, "--runs", "runs", "--out", "runs/table1.md",
               "--curves", "runs/curves", "--readme", readme, cwd=workdir)
    sr = f"{100 * hil['sr']:.0f}*"
    hil_row = (f"| HIL-SERL (sac.batch_size 32, sac.gamma 0.95) | -- / 90 | -- / 28.7 | -- / 60 | -- / 30.2 | {sr} / 85 "
               f"| {100 * hil['ir']:.1f} / 32.3 |")  # the row names its non-default SAC settings
    bc_row = f"| BC (pi0.5-SFT row) | -- / 95 | -- / -- | -- / 30 | -- / -- | {100 * bc['sr']:.0f}* / 10 |"
    assert hil_row in out and bc_row in out
    with open(os.path.join(workdir, "runs", "table1.md")) as f:  # --out: the same tables in a file
        table = f.read()
    assert table.startswith("| Method |") and hil_row in table and bc_row in table
    assert f"| {task} | 0 | {hil['steps']} | {100 * hil['sr']:.0f} |" in table and "2 runs" in table
    with open(readme) as f:
        doc = f.read()
    assert "OLD TEXT" not in doc and doc.startswith("# r\n<!-- table1:begin -->\n| Method |") and "\nmid\n" in doc
    assert f"| {task} | 0 | {hil['steps']} | {100 * hil['sr']:.0f} |" in doc and doc.endswith("<!-- hil_serl_seeds:end -->\nend\n")
    assert os.path.isfile(os.path.join(workdir, "runs", "curves", f"hil_serl_{task}.png"))
    # a filter on a config key (runs without it had the default) and the missing-marker error
    out = _run("make_table.py", "--results", results, "--filter", "sac.gamma=0.95", cwd=workdir)
    assert "| HIL-SERL (sac.batch_size 32, sac.gamma 0.95) |" in out and "BC (pi0.5-SFT row)" not in out
    with open(readme, "w") as f:
        f.write("no markers\n")
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "make_table.py"), "--results", results,
                          "--readme", readme], cwd=workdir, env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "table1:begin" in bad.stderr
    with open(readme) as f:
        assert f.read() == "no markers\n"


def test_train_hil_flags_map_to_the_config_dataclasses():
    import dataclasses
    import importlib.util

    from uniintervene_trl.objectives import SACConfig
    from uniintervene_trl.trainers import HILConfig

    spec = importlib.util.spec_from_file_location("train_hil", os.path.join(ROOT, "recipes", "train_hil.py"))
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    p = recipe.build_parser()
    # nothing given: nothing passed, so the dataclasses' defaults hold
    assert recipe.config_overrides(p, p.parse_args([])) == ({}, {})
    flags = {"--gamma": ["0.99"], "--target-entropy": ["-3.5"], "--backup-entropy": [], "--actor-q-reduction": ["min"],
             "--n-step": ["3"], "--learner": ["torchrl"], "--demo-fraction": ["0.3"], "--no-human-to-online": [],
             "--cta-ratio": ["4"], "--utd": ["2"]}
    expect = {"gamma": 0.99, "target_entropy": -3.5, "backup_entropy": True, "actor_q_reduction": "min", "n_step": 3,
              "impl": "torchrl", "demo_fraction": 0.3, "human_to_online": False, "cta_ratio": 4, "utd": 2.0}
    sac_fields = {f.name for f in dataclasses.fields(SACConfig)}
    hil_fields = {f.name for f in dataclasses.fields(HILConfig)}
    for (flag, values), (name, value) in zip(flags.items(), expect.items()):
        args = p.parse_args([flag, *values])
        if name in sac_fields | hil_fields:
            hil_kw, sac_kw = recipe.config_overrides(p, args)
            assert (sac_kw if name in sac_fields else hil_kw) == {name: value}, flag
        else:  # a field this checkout does not have yet: a clear error, no run
            with pytest.raises(SystemExit):
                recipe.config_overrides(p, args)
    with pytest.raises(SystemExit):
        p.parse_args(["--learner", "other"])


def test_train_hil_rejects_bad_operator_overrides(workdir):
    env = dict(os.environ, MUJOCO_GL="egl")
    for value, message in (('{"no_such_field": 1}', "unknown OperatorConfig field(s) no_such_field"),
                           ("[1]", "must be a JSON object"), ("{", "not valid JSON")):
        out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "train_hil.py"), "--task", "RAMInsertion",
                              "--operator", value, "--out", "runs_bad", "--results", "bad.json"], cwd=workdir, env=env,
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 2 and message in out.stderr, out.stderr
    assert not os.path.exists(os.path.join(workdir, "runs_bad")) and not os.path.exists(os.path.join(workdir, "bad.json"))


def test_train_hil_rerun_needs_one_task(workdir):
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "train_hil.py"), "--task", "RAMInsertion",
                          "PickEggplant", "--rerun", "x.rrd", "--results", ""], cwd=workdir,
                         env=dict(os.environ, MUJOCO_GL="egl"), capture_output=True, text=True, timeout=120)
    assert out.returncode != 0 and "give one --task" in out.stderr and not os.path.exists(os.path.join(workdir, "x.rrd"))


def test_train_hil_with_two_collector_workers(workdir):
    out = _run("train_hil.py", "--task", "RAMInsertion", "--seeds", "0", "--steps", "60", "--demos", "", "--out", "runs_mp",
               "--eval-episodes", "1", "--checkpoint-every", "0", "--batch-size", "16", "--num-workers", "2",
               "--worker-frames", "10", "--env-kwargs", '{"max_episode_steps": 20}', "--results", "", cwd=workdir)
    run = os.path.join(workdir, "runs_mp", "hil_serl", "RAMInsertion", "seed_0")
    with open(os.path.join(run, "results.json")) as f:
        res = json.load(f)
    assert res["env_steps"] >= 60 and res["env_steps"] % 20 == 0  # whole 20-step episodes only
    log = _episode_log(os.path.join(run, "episodes"), res["episodes"])
    assert [e["length"] for e in log] == [20] * res["episodes"] == [20] * (res["env_steps"] // 20)
    assert res["human_steps"] == sum(e["human_steps"] for e in log) and res["ir"] == pytest.approx(
        res["human_steps"] / res["env_steps"])
    assert res["final_eval"]["episodes"] == 1 and 0.0 <= res["final_eval"]["success_rate"] <= 1.0
    assert f"RAMInsertion seed 0: SR {res['final_eval']['success_rate']:.0%}  IR {res['ir']:.1%}" in out
    assert not os.path.exists(os.path.join(workdir, "docs"))  # --results '': no record written


def test_expert_eval_and_demo(workdir):
    from PIL import Image

    out = _run("expert_eval.py", "--task", "RAMInsertion", "--seeds", "3", "--out", "expert.json", cwd=workdir)
    [line] = [ln for ln in out.splitlines() if ln.startswith("RAMInsertion ")]
    summary = json.loads(line.removeprefix("RAMInsertion "))
    assert _records(os.path.join(workdir, "expert.json")) == {"RAMInsertion": summary}
    assert (summary["episodes"], summary["success_rate"], summary["failed_seeds"], summary["sim_errors"]) == (3, 1.0, [], 0)
    assert summary["mean_final_progress"] == pytest.approx(1.0) and 0 < summary["mean_steps"] < 100
    out = _run("demo.py", "--task", "RAMInsertion", "--seeds", "1", "--image-size", "64", "--out", "demo", cwd=workdir)
    [row] = [ln.split() for ln in out.splitlines() if ln.startswith("RAMInsertion")]
    assert row[1] == "100%" and float(row[3]) == pytest.approx(1.0, abs=0.005)  # success, mean steps, progress
    assert sorted(os.listdir(os.path.join(workdir, "demo"))) == ["RAMInsertion.png", "demo.rrd"]
    assert os.path.getsize(os.path.join(workdir, "demo", "demo.rrd")) > 1000
    with Image.open(os.path.join(workdir, "demo", "RAMInsertion.png")) as im:  # reset / mid / end x scene | wrist
        assert im.size == (2 * 64, 3 * 64) and im.mode == "RGB"


# reset seeds of the chain's 12 Reach rollouts: the hash split puts 7 / 3 / 2 of them in train / val / test,
# each split with a success and a failure, so the value's quality report and the detector's metrics are numbers
ROLLOUT_SEED = 2_000_627


def test_rollouts_value_intervention_chain(workdir):
    from uniintervene_trl.data import RolloutDataset
    from uniintervene_trl.modules import load_intervention, load_proxy_value

    out = _run("collect_rollouts.py", "--task", "Reach", "--episodes", "12", "--seed", str(ROLLOUT_SEED),
               "--out", "rollouts/Reach", cwd=workdir)
    log = os.path.join(workdir, "rollouts", "Reach")
    collected = json.loads(out.strip().splitlines()[-1])
    assert (collected["task"], collected["episodes"]) == ("Reach", 12) and 0 < collected["successes"] < 12
    assert sorted(os.listdir(os.path.join(log, "episodes"))) == [f"ep_{i:06d}" for i in range(12)] + ["index.jsonl"]
    with open(os.path.join(log, "rollout_config.jsonl")) as f:
        [run_cfg] = [json.loads(line) for line in f]
    assert (run_cfg["task"], run_cfg["seed"], run_cfg["num_episodes"]) == ("Reach", ROLLOUT_SEED, 12)
    summary = RolloutDataset([log]).summary()
    assert sum(summary[s]["episodes"] for s in summary) == 12
    assert sum(summary[s]["successes"] for s in summary) == collected["successes"]
    assert sum(summary[s]["transitions"] for s in summary) == collected["steps"]
    for split in ("train", "val", "test"):  # what ROLLOUT_SEED was chosen for
        assert summary[split]["successes"] >= 1 and summary[split]["failures"] >= 1, (split, summary)

    # the proxy value: the artifact, its history, the overlay and the quality report on the val split
    out = _run("train_value.py", "--rollouts", "rollouts/Reach", "--out", "value/Reach", "--max-epochs", "2",
               cwd=workdir)
    value_dir = os.path.join(workdir, "value", "Reach")
    assert sorted(os.listdir(value_dir)) == ["history.json", "quality.json", "value", "value_overlay.png"]
    assert os.path.getsize(os.path.join(value_dir, "value_overlay.png")) > 1000
    quality = _records(os.path.join(value_dir, "quality.json"))
    assert json.loads(out) == quality  # the report is also the recipe's stdout
    assert set(quality) == {"episodes_success", "episodes_failure", "mean_value_success", "mean_value_failure",
                            "separation", "head_disagreement", "spearman_progress", "spearman_progress_success",
                            "spearman_per_episode", "final_value_success", "final_value_failure",
                            "progress_separation", "final_separation", "tasks", "train_seconds", "epochs",
                            "val_episodes"}
    assert quality["tasks"] == ["Reach"] and quality["epochs"] == 2 and quality["train_seconds"] > 0
    assert (quality["episodes_success"], quality["episodes_failure"]) == (summary["val"]["successes"],
                                                                          summary["val"]["failures"])
    assert quality["val_episodes"] == summary["val"]["episodes"]
    for key in ("mean_value_success", "mean_value_failure", "final_value_success", "final_value_failure"):
        assert 0.0 <= quality[key] <= 1.0, key  # sigmoid value heads (the default)
    for key in ("spearman_progress", "spearman_progress_success", "spearman_per_episode"):
        assert -1.0 <= quality[key] <= 1.0, key
    assert 0.0 <= quality["head_disagreement"] <= 1.0 and -1.0 <= quality["progress_separation"] <= 1.0
    assert quality["separation"] == pytest.approx(quality["mean_value_success"] - quality["mean_value_failure"])
    assert quality["final_separation"] == pytest.approx(quality["final_value_success"]
                                                        - quality["final_value_failure"])
    history = _records(os.path.join(value_dir, "history.json"))
    assert [h["epoch"] for h in history] == [0, 1]
    assert all(math.isfinite(h["train_loss"]) and math.isfinite(h["val_loss"]) for h in history)
    value_net, value_meta = load_proxy_value(os.path.join(value_dir, "value"))
    assert value_net.hparams["obs_mode"] == "state" and value_meta["summary"] == summary
    assert value_meta["tasks"] == ["Reach"] and value_meta["epochs"] == 2

    # the intervention module: one variant folder (weights + config) and metrics.json over all splits
    _run("train_intervention.py", "--rollouts", "rollouts/Reach", "--value", "value/Reach/value",
         "--out", "intervention/Reach", "--epochs", "2", cwd=workdir)
    out_dir = os.path.join(workdir, "intervention", "Reach")
    assert sorted(os.listdir(out_dir)) == ["full", "metrics.json"]
    assert sorted(os.listdir(os.path.join(out_dir, "full"))) == ["config.json", "weights.pt"]
    metrics = _records(os.path.join(out_dir, "metrics.json"))
    assert {"rollouts", "value", "train", "targets", "prep_seconds", "labels", "variants"} <= set(metrics)
    assert metrics["train"]["epochs"] == 2 and list(metrics["variants"]) == ["full"]
    assert set(metrics["labels"]) == {"train", "val", "test"}
    for split, labels in metrics["labels"].items():
        stats = labels["statistics"]
        assert (stats["episodes"], stats["steps"]) == (summary[split]["episodes"], summary[split]["transitions"])
        for key in ("positive_rate", "episode_positive_rate", "decline_rate", "plateau_rate", "drop_rate"):
            assert 0.0 <= stats[key] <= 1.0, (split, key)
        assert 0.0 <= labels["true_stagnation_rate"] <= 1.0
        for agreement in ("agreement", "agreement_tol2"):
            assert all(0.0 <= labels[agreement][k] <= 1.0 for k in ("precision", "recall", "f1")), (split, agreement)
    full = metrics["variants"]["full"]
    assert len(full["history"]) == 2 and full["train_seconds"] > 0
    assert set(full["f1_by_score"]) == {"risk", "trigger"}
    assert full["f1_by_score"][full["chosen_score"]] == max(full["f1_by_score"].values())  # the better F1 is kept
    for split in ("val", "test"):
        ev = full[split]
        assert ev["steps"] == summary[split]["transitions"] and ev["chosen_score"] == full["chosen_score"]
        assert ev["positive_rate"] == pytest.approx(metrics["labels"][split]["statistics"]["positive_rate"])
        assert ev["losses"] and all(math.isfinite(v) and v >= 0.0 for v in ev["losses"].values()), ev["losses"]
        assert math.isfinite(ev["q_loss"]) and ev["q_loss"] >= 0.0
        for name, score in ev["scores"].items():
            assert all(0.0 <= score[k] <= 1.0 for k in ("precision", "recall", "f1", "auroc")), (split, name)
            assert 0 < score["positives"] <= ev["steps"] and 0 <= score["predicted"] <= ev["steps"]
            assert 0.0 <= score["timing"]["detection_rate"] <= 1.0
    assert {k: full["val"]["scores"][k]["f1"] for k in full["f1_by_score"]} == full["f1_by_score"]
    net, extra = load_intervention(os.path.join(out_dir, "full"))
    assert net.config.score == full["chosen_score"] and net.config.obs_mode == "state"
    assert net.config.latent_dim == value_net.encoder.out_features and net.config.action_dim == 7
    assert extra["metrics"] == {"val": full["val"], "test": full["test"]}
    assert extra["value_artifact"] == os.path.join(value_dir, "value")


def test_upgrade_episodes_refuses_a_current_layout_log(workdir):
    # rollouts written by the current env are not of the former layout: a clear error, nothing written
    _run("collect_rollouts.py", "--task", "Reach", "--episodes", "1", "--out", "up/Reach", cwd=workdir)
    env = dict(os.environ, MUJOCO_GL="egl")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "upgrade_episodes.py"),
                          "up/Reach", "up/new"], cwd=workdir, env=env, capture_output=True, text=True)
    assert out.returncode != 0 and "not a unit quaternion" in out.stderr
    assert not os.path.exists(os.path.join(workdir, "up", "new"))


def test_make_table_fills_the_collection_and_expert_noise_sections_and_refuses_a_bad_file(tmp_path):
    runs = [{"method": "hil_serl", "task": "PickEggplant", "seed": 0, "steps": 100, "sr": sr, "ir": 0.4,
             "ir_thirds": None, "training_success": None, "wall_clock_s": wall, "config": config, "commit": "abc",
             "human_steps": 40, **extra}
            for sr, wall, config, extra in ((0.9, 600.0, {}, {}),
                                            (0.8, 400.0, {"collection": "async"}, {"collection": "async"}))]
    (tmp_path / "collection.json").write_text(json.dumps(runs))
    noise = {"RAMInsertion@noise=0": {"episodes": 20, "success_rate": 1.0, "mean_steps": 12.0, "action_noise": 0.0},
             "RAMInsertion@noise=0.3": {"episodes": 20, "success_rate": 0.35, "mean_steps": 38.0, "action_noise": 0.3}}
    (tmp_path / "noise.json").write_text(json.dumps(noise))
    from uniintervene_trl.trainers import HILConfig

    run_config = HILConfig(task="WipeWhiteboard", seed=1, utd=2.0).to_dict()  # read against today's defaults
    modes = [{"task": "WipeWhiteboard", "seed": 1, "run_config": run_config, "sr_mode": 1.0, "sr_sampled": 0.0,
              "length_mode": 87.0, "length_sampled": 200.0, "policy_scale": [1.02, 0.98, 0.96], "ranking": 0.2}]
    (tmp_path / "modes.json").write_text(json.dumps(modes))
    doc = tmp_path / "doc.md"
    doc.write_text("a\n<!-- collection:begin -->\nOLD\n<!-- collection:end -->\n"
                   "<!-- expert_noise:begin -->\nOLD\n<!-- expert_noise:end -->\n"
                   "<!-- policy_modes:begin -->\nOLD\n<!-- policy_modes:end -->\n")
    _run("make_table.py", "--results", str(tmp_path / "collection.json"), "--collection", str(doc),
         "--collection-results", str(tmp_path / "collection.json"), "--expert-noise", str(doc),
         "--expert-noise-results", str(tmp_path / "noise.json"), "--policy-modes", str(doc),
         "--policy-modes-results", str(tmp_path / "modes.json"), cwd=str(tmp_path))
    text = doc.read_text()
    assert "OLD" not in text and "| PickEggplant | async | 2 | 0 | 80 | 80 | 40.0 | – | 6.7 | 1.50 | abc |" in text
    assert "| RAMInsertion | 20 | 100 (12) | 35 (38) |" in text
    assert "| WipeWhiteboard | 1 | utd 2.0 | 100 | 0 | 87 | 200 | 0.99 | 20 |" in text
    (tmp_path / "noise.json").write_text("[not json")
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "make_table.py"), "--results", "collection.json",
                          "--expert-noise", str(doc), "--expert-noise-results", "noise.json"],
                         cwd=str(tmp_path), capture_output=True, text=True)
    assert bad.returncode != 0 and "nothing was written" in bad.stderr and doc.read_text() == text


def test_make_table_export_critic_writes_the_named_tasks_and_keeps_the_others(tmp_path):
    val = {"q_loss": 0.006, "scores": {"trigger": {"f1": 0.91}}}
    metrics = {"variants": {"full": {"val": val, "chosen_score": "trigger"},
                            "tvr": {"val": {**val, "scores": {"trigger": {"f1": 0.66}}}, "chosen_score": "trigger"}}}
    for task in ("PickEggplant", "RAMInsertion"):  # this machine's Pick critic has no ablations
        os.makedirs(tmp_path / "runs" / "intervention" / task)
        with open(tmp_path / "runs" / "intervention" / task / "metrics.json", "w") as f:
            json.dump(metrics if task == "RAMInsertion" else {"variants": {"full": metrics["variants"]["full"]}}, f)
    saved = {"PickEggplant": {"full": {"q_loss": 0.004, "f1": 0.94, "score": "trigger"}},
             "RAMInsertion": {"full": {"q_loss": 0.0036, "f1": 0.90, "score": "trigger"}}}
    with open(tmp_path / "critic.json", "w") as f:
        json.dump(saved, f)
    with open(tmp_path / "runs.json", "w") as f:
        json.dump([{"method": "hil_serl", "task": "RAMInsertion", "seed": 0, "sr": 0.9, "ir": 0.3, "steps": 100,
                    "config": {}, "commit": "abc", "ir_thirds": [0.3, 0.3, 0.3],
                    "training_success": 0.5, "wall_clock_s": 10.0}], f)
    _run("make_table.py", "--export-critic", "--runs", "runs", "--critic-variants", "critic.json",
         "--export-critic-tasks", "RAMInsertion", "--results", "runs.json", cwd=str(tmp_path))
    with open(tmp_path / "critic.json") as f:
        critic = json.load(f)
    assert critic["PickEggplant"] == saved["PickEggplant"]  # not exported: the saved entry stays
    assert critic["RAMInsertion"]["tvr"]["f1"] == 0.66 and critic["RAMInsertion"]["full"]["q_loss"] == 0.006


def test_make_table_screening_fills_the_sections_a_doc_has_and_refuses_a_doc_without_them(tmp_path):
    def run(seed, sr, config):
        return {"method": "hil_serl", "task": "RAMInsertion", "seed": seed, "steps": 100, "sr": sr, "ir": 0.4,
                "ir_thirds": [0.5, 0.4, 0.3], "training_success": 1.0, "wall_clock_s": 600.0, "config": config,
                "commit": "abc", "human_steps": 40, "evals": [], "date": f"2026-12-2{seed}"}
    (tmp_path / "runs.json").write_text(json.dumps([run(0, 0.2, {}), run(1, 0.05, {})]))
    (tmp_path / "screening.json").write_text(json.dumps([run(0, 0.9, {"sac.bc_weight": 2.0}),
                                                         run(1, 0.9, {"sac.bc_weight": 2.0})]))
    doc = tmp_path / "README.md"  # the lever seeds only, as the README has them
    doc.write_text("a\n<!-- hil_serl_lever_seeds:begin -->\nOLD\n<!-- hil_serl_lever_seeds:end -->\n")
    _run("make_table.py", "--results", "runs.json", "--screening", str(doc), "--screening-results", "screening.json",
         cwd=str(tmp_path))
    text = doc.read_text()
    assert "OLD" not in text and "| RAMInsertion | sac.bc_weight 2.0 | 0, 1 | 20 / 5 (12) | 90 / 90 (90) |" in text
    doc.write_text("no markers\n")
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "make_table.py"), "--results", "runs.json",
                          "--screening", str(doc), "--screening-results", "screening.json"],
                         cwd=str(tmp_path), capture_output=True, text=True)
    assert bad.returncode != 0 and "hil_serl_lever_seeds" in bad.stderr and doc.read_text() == "no markers\n"
