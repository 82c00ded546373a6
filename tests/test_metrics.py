"""SR / IR protocol metrics and the Table 1 formatter."""

from __future__ import annotations

import json
import os

import pytest

from uniintervene_trl.metrics import (
    PAPER_TABLE1,
    aggregate_runs,
    format_table1,
    intervention_rate,
    load_results,
)


def test_ir_is_a_ratio_of_sums():
    assert intervention_rate([10, 0, 50], [100, 100, 200]) == pytest.approx(60 / 400)
    with pytest.raises(ValueError):
        intervention_rate([0], [0])


def _write(root, method, task, seed, sr, human, steps):
    d = os.path.join(root, method, task, f"seed_{seed}")
    os.makedirs(d)
    with open(os.path.join(d, "results.json"), "w") as f:
        json.dump({"final_eval": {"success_rate": sr}, "human_steps": human, "env_steps": steps}, f)


def test_aggregate_and_table(tmp_path):
    root = str(tmp_path)
    _write(root, "hil_serl", "PickEggplant", 0, 0.8, 30, 100)
    _write(root, "hil_serl", "PickEggplant", 1, 1.0, 10, 300)
    agg = aggregate_runs(load_results(root, "hil_serl", "PickEggplant"))
    assert agg["sr"] == pytest.approx(0.9) and agg["ir"] == pytest.approx(40 / 400) and agg["seeds"] == 2
    table = format_table1(root, ["bc", "hil_serl"])
    row = [line for line in table.splitlines() if line.startswith("| HIL-SERL |")][0]
    assert "90* / 90" in row and "10.0 / 28.7" in row  # * = fewer than 3 seeds
    assert PAPER_TABLE1["uniintervene"]["RAMInsertion"] == (95, 12.1)
