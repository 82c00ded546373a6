"""Run records (docs/results/runs.json): building, concurrent appends, validation, selection, README markers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from uniintervene_trl.results import (
    RUN_FIELDS,
    ResultsError,
    append_run,
    config_diff,
    git_commit,
    load_runs,
    move_runs,
    rebase_default,
    replace_marked_section,
    run_record,
    select_runs,
    strip_defaults,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def _record(**kw):
    r = {"method": "hil_serl", "task": "PickEggplant", "seed": 0, "steps": 1000, "sr": 0.5, "ir": 0.3,
         "ir_thirds": [0.4, 0.3, 0.2], "training_success": 0.8, "wall_clock_s": 60.0, "config": {}, "commit": "abc1234"}
    r.update(kw)
    return r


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


def test_validation_names_the_entry_and_field(tmp_path):
    path = tmp_path / "runs.json"
    path.write_text(json.dumps([_record(), _record(seed=1, ir_thirds=[0.1, 0.2])]))
    with pytest.raises(ResultsError, match=r"entry 1 \(method='hil_serl', task='PickEggplant', seed=1\): field 'ir_thirds'"):
        load_runs(str(path))
    assert len(load_runs(str(path), validate=False)) == 2
    for bad, field in ((dict(sr=1.5), "sr"), (dict(seed="0"), "seed"), (dict(config=[]), "config"),
                       (dict(wall_clock_s=-1), "wall_clock_s"), (dict(ir=float("nan")), "ir")):
        with pytest.raises(ResultsError, match=f"field '{field}'"):
            append_run(str(tmp_path / "new.json"), _record(**bad))
    assert not (tmp_path / "new.json").exists()  # an invalid record writes nothing
    with pytest.raises(ResultsError, match="no results file"):
        load_runs(str(tmp_path / "absent.json"))


@pytest.mark.parametrize("content", [b'[{"method": "bc"', b"", b'{"runs": []}', b"\xff\xfe garbage"])
def test_corrupt_file_raises_and_is_left_byte_identical(tmp_path, content):
    path = tmp_path / "runs.json"
    path.write_bytes(content)
    with pytest.raises(ResultsError, match="left as it is"):
        append_run(str(path), _record())
    assert path.read_bytes() == content
    assert sorted(os.listdir(tmp_path)) == ["runs.json", "runs.json.lock"]  # no temporary file left behind


def test_concurrent_appends_lose_nothing(tmp_path):
    path = str(tmp_path / "results" / "runs.json")
    code = ("import sys; from uniintervene_trl.results import append_run\n"
            "r = dict(method='hil_serl', task='Reach', steps=1, sr=0.5, ir=0.5, ir_thirds=None, training_success=None,"
            " wall_clock_s=0.0, config={}, commit=None)\n"
            "for i in range(20): append_run(sys.argv[1], dict(r, seed=int(sys.argv[2]) * 100 + i))\n")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    procs = [subprocess.Popen([sys.executable, "-c", code, path, str(w)], cwd=ROOT, env=env) for w in range(2)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    with open(path) as f:
        runs = json.load(f)
    assert len(runs) == 40
    assert sorted(r["seed"] for r in runs) == sorted([*range(20), *range(100, 120)])
    for w in (0, 1):  # each writer's records keep its order
        seeds = [r["seed"] for r in runs if r["seed"] // 100 == w]
        assert seeds == sorted(seeds)


def test_select_latest_filters_and_since_commit():
    runs = [_record(seed=0, sr=0.1), _record(seed=1, sr=0.2), _record(seed=0, sr=0.3),
            _record(seed=0, sr=0.9, config={"sac.n_step": 3}), _record(method="bc", seed=0, sr=0.4, ir=None)]
    latest = select_runs(runs)
    assert [(r["method"], r["seed"], r["sr"]) for r in latest] == [("bc", 0, 0.4), ("hil_serl", 0, 0.9),
                                                                    ("hil_serl", 1, 0.2)]
    # a config key a run does not list had its default; the latest *matching* record wins
    default = select_runs(runs, ["sac.n_step=1", "method=hil_serl"], defaults={"sac.n_step": 1})
    assert [(r["seed"], r["sr"]) for r in default] == [(0, 0.3), (1, 0.2)]
    assert [r["sr"] for r in select_runs(runs, {"config.sac.n_step": 3})] == [0.9]
    assert select_runs(runs, ["sac.n_step=1"]) == []  # no defaults given: unknown keys match nothing
    assert [r["sr"] for r in select_runs(runs, ["sr=0.2"])] == [0.2]
    with pytest.raises(ResultsError, match="key=value"):
        select_runs(runs, ["n_step"])
    head = subprocess.run(["git", "log", "--format=%h", "-2"], cwd=ROOT, capture_output=True, text=True)
    if head.returncode != 0 or len(head.stdout.split()) < 2:
        pytest.skip("no git history")
    new, old = head.stdout.split()
    runs = [_record(seed=0, commit=old), _record(seed=1, commit=new + "-dirty"), _record(seed=2, commit=None)]
    assert [r["seed"] for r in select_runs(runs, since_commit=new)] == [1]
    assert [r["seed"] for r in select_runs(runs, since_commit=old)] == [0, 1]
    with pytest.raises(ResultsError, match="does not know"):
        select_runs(runs, since_commit="0000000000")


def test_replace_marked_section():
    doc = "a\n<!-- table1:begin -->\nold\nold\n<!-- table1:end -->\nb\n"
    assert replace_marked_section(doc, "table1", "| x |\n") == "a\n<!-- table1:begin -->\n| x |\n<!-- table1:end -->\nb\n"
    with pytest.raises(ResultsError, match="exactly once"):
        replace_marked_section(doc, "hil_serl_seeds", "| x |")
    with pytest.raises(ResultsError, match="exactly once"):
        replace_marked_section(doc + doc, "table1", "| x |")
    with pytest.raises(ResultsError, match="comes before"):
        replace_marked_section("<!-- t:end -->\n<!-- t:begin -->\n", "t", "x")


def test_readme_has_the_table_markers():
    with open(os.path.join(ROOT, "README.md")) as f:
        readme = f.read()
    for name in ("table1", "hil_serl_seeds"):
        replace_marked_section(readme, name, "x")  # each pair present exactly once, in order


def test_rebase_default_keeps_every_record_true_after_a_default_changes(tmp_path):
    head = git_commit(ROOT).removesuffix("-dirty")  # the commit that "changed the default"
    path = str(tmp_path / "runs.json")
    append_run(path, _record())  # an earlier commit, the old default: must say so
    append_run(path, _record(seed=1, config={"sac.bc_weight": 0.5}))  # an earlier commit, the new value: says so
    append_run(path, _record(seed=2, commit=head))  # made at the change: ran the new default
    append_run(path, _record(seed=3, commit=None))  # unknown commit: left alone
    append_run(path, _record(method="bc", seed=4))  # not a method the setting applies to
    assert rebase_default(path, "sac.bc_weight", 0.0, "HEAD", methods=["hil_serl"], repo=ROOT) == 1
    want = [{"sac.bc_weight": 0.0}, {"sac.bc_weight": 0.5}, {}, {}, {}]
    assert [r["config"] for r in load_runs(path)] == want
    assert rebase_default(path, "sac.bc_weight", 0.0, "HEAD", methods=["hil_serl"], repo=ROOT) == 0  # idempotent
    assert [strip_defaults(r, {"sac.bc_weight": 0.5})["config"] for r in load_runs(path)] == \
        [{"sac.bc_weight": 0.0}, {}, {}, {}, {}]  # read against today's defaults
    with pytest.raises(ResultsError, match="git does not know"):
        rebase_default(path, "sac.bc_weight", 0.0, "no-such-commit", repo=ROOT)
    bad = tmp_path / "bad.json"
    bad.write_bytes(b'[{"method": "hil_serl"}]')
    with pytest.raises(ResultsError, match="missing field"):
        rebase_default(str(bad), "sac.bc_weight", 0.0, "HEAD", repo=ROOT)
    assert bad.read_bytes() == b'[{"method": "hil_serl"}]'


def test_move_runs_appends_to_the_destination_and_loses_nothing(tmp_path):
    src, dst = str(tmp_path / "screening.json"), str(tmp_path / "runs.json")
    append_run(dst, _record(seed=0))
    for seed, config in ((0, {}), (1, {"utd": 2.0}), (2, {})):
        append_run(src, _record(seed=seed, config=config, commit="def5678"))
    assert move_runs(src, dst, lambda r: not r["config"]) == 2
    assert [r["seed"] for r in load_runs(src)] == [1]
    assert [(r["seed"], r["commit"]) for r in load_runs(dst)] == [(0, "abc1234"), (0, "def5678"), (2, "def5678")]
    assert select_runs(load_runs(dst))[0]["commit"] == "def5678"  # the moved record is the latest of its seed
    with pytest.raises(ValueError, match="same file"):
        move_runs(src, src, bool)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ResultsError):
        move_runs(src, str(tmp_path / "bad.json"), bool)
    assert [r["seed"] for r in load_runs(src)] == [1]  # nothing moved


def test_rebase_recipe_rebases_and_promotes(tmp_path):
    runs, screening = str(tmp_path / "runs.json"), str(tmp_path / "screening.json")
    append_run(runs, _record())
    append_run(runs, _record(method="bc", ir=None, ir_thirds=None, training_success=None))
    bc_default = {"sac.bc_weight": 0.5, "eval_every": 10000}  # the lever's run, now at today's default
    append_run(screening, _record(config=bc_default, commit="def5678"))
    append_run(screening, _record(config={"sac.bc_weight": 0.5, "utd": 2.0}, commit="def5678"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.path.join(ROOT, "envs")])}
    cmd = [sys.executable, os.path.join(ROOT, "recipes", "rebase_results.py"), "--key", "sac.bc_weight",
           "--old", "0.0", "--changed-in", "HEAD", runs, screening, "--promote", screening, runs]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert "1 hil_serl record(s) at the defaults moved" in out
    assert [r["config"] for r in load_runs(runs)] == [{"sac.bc_weight": 0.0}, {}, bc_default]
    assert [r["config"] for r in load_runs(screening)] == [{"sac.bc_weight": 0.5, "utd": 2.0}]
    bad = subprocess.run(cmd[:2] + [runs], env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "--changed-in" in bad.stderr
