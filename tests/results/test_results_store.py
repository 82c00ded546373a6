"""The run-records files: corrupt files left alone, concurrent appends, changed defaults, moving records."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from uniintervene_trl.results import (
    ResultsError,
    append_run,
    git_commit,
    load_runs,
    move_runs,
    rebase_default,
    select_runs,
    strip_defaults,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


@pytest.mark.parametrize("content", [b'[{"method": "bc"', b"", b'{"runs": []}', b"\xff\xfe garbage"])
def test_corrupt_file_raises_and_is_left_byte_identical(tmp_path, content, make_record):
    path = tmp_path / "runs.json"
    path.write_bytes(content)
    with pytest.raises(ResultsError, match="left as it is"):
        append_run(str(path), make_record())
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


def test_rebase_default_keeps_every_record_true_after_a_default_changes(tmp_path, make_record):
    head = git_commit(ROOT).removesuffix("-dirty")  # the commit that "changed the default"
    path = str(tmp_path / "runs.json")
    append_run(path, make_record())  # an earlier commit, the old default: must say so
    append_run(path, make_record(seed=1, config={"sac.bc_weight": 0.5}))  # an earlier commit, the new value: says so
    append_run(path, make_record(seed=2, commit=head))  # made at the change: ran the new default
    append_run(path, make_record(seed=3, commit=None))  # unknown commit: left alone
    append_run(path, make_record(method="bc", seed=4))  # not a method the setting applies to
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


def test_move_runs_appends_to_the_destination_and_loses_nothing(tmp_path, make_record):
    src, dst = str(tmp_path / "screening.json"), str(tmp_path / "runs.json")
    append_run(dst, make_record(seed=0))
    for seed, config in ((0, {}), (1, {"utd": 2.0}), (2, {})):
        append_run(src, make_record(seed=seed, config=config, commit="def5678"))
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


def test_rebase_recipe_rebases_and_promotes(tmp_path, make_record):
    runs, screening = str(tmp_path / "runs.json"), str(tmp_path / "screening.json")
    append_run(runs, make_record())
    append_run(runs, make_record(method="bc", ir=None, ir_thirds=None, training_success=None))
    from uniintervene_trl.objectives import SACConfig

    today = SACConfig().bc_weight
    bc_default = {"sac.bc_weight": today, "eval_every": 10000}  # the lever's run, now at today's default
    append_run(screening, make_record(config=bc_default, commit="def5678"))
    append_run(screening, make_record(config={"sac.bc_weight": today, "utd": 2.0}, commit="def5678"))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.path.join(ROOT, "envs")])}
    cmd = [sys.executable, os.path.join(ROOT, "recipes", "rebase_results.py"), "--key", "sac.bc_weight",
           "--old", "0.0", "--changed-in", "HEAD", runs, screening, "--promote", screening, runs]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert "1 hil_serl record(s) at the defaults moved" in out
    assert [r["config"] for r in load_runs(runs)] == [{"sac.bc_weight": 0.0}, {}, bc_default]
    assert [r["config"] for r in load_runs(screening)] == [{"sac.bc_weight": today, "utd": 2.0}]
    bad = subprocess.run(cmd[:2] + [runs], env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "--changed-in" in bad.stderr
