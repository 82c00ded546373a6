"""Choosing records for a table and the generated sections' markers."""

from __future__ import annotations

import os
import subprocess

import pytest

from uniintervene_trl.results import (
    ResultsError,
    replace_marked_section,
    select_runs,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def test_select_latest_filters_and_since_commit(make_record):
    runs = [make_record(seed=0, sr=0.1), make_record(seed=1, sr=0.2), make_record(seed=0, sr=0.3),
            make_record(seed=0, sr=0.9, config={"sac.n_step": 3}), make_record(method="bc", seed=0, sr=0.4, ir=None)]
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
    runs = [make_record(seed=0, commit=old), make_record(seed=1, commit=new + "-dirty"), make_record(seed=2, commit=None)]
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
