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


def test_format_critic_table(tmp_path):
    import json

    from uniintervene_trl.metrics import format_critic_table

    q = {"mean_value_success": 0.6, "mean_value_failure": 0.1, "separation": 0.5, "spearman_progress": 0.81,
         "spearman_progress_success": 0.9}

    def variant(f1_trigger, f1_risk=0.1):
        timing = {"detection_rate": 0.9, "median_delay": 7.0, "false_triggers_per_100": 0.25}
        split = {"q_loss": 0.004, "scores": {"trigger": {"f1": f1_trigger, "auroc": 0.95, "timing": timing},
                                             "risk": {"f1": f1_risk, "auroc": 0.6, "timing": timing}}}
        return {"chosen_score": "trigger", "val": split, "test": split}

    (tmp_path / "value" / "PickEggplant").mkdir(parents=True)
    (tmp_path / "value" / "PickEggplant" / "quality.json").write_text(json.dumps(q))
    (tmp_path / "intervention" / "PickEggplant").mkdir(parents=True)
    metrics = {"variants": {"full": variant(0.9), "future": variant(0.8), "tvr": variant(0.5)}}
    (tmp_path / "intervention" / "PickEggplant" / "metrics.json").write_text(json.dumps(metrics))
    table = format_critic_table(str(tmp_path / "value"), str(tmp_path / "intervention"))
    lines = table.splitlines()
    assert len(lines) == 3  # header, rule, the one task present
    row = lines[2]
    assert row.startswith("| PickEggplant | 0.60 / 0.10 | 0.50 | 0.81 / 0.90 |")
    assert "0.900 / 0.800 / -- / 0.500" in row  # the chosen score's F1; a missing ablation shows --
    assert "90%, 7, 0.25" in row and "0.0040" in row
    # with the oracle reference (the true progress' separation) beside the value's
    q["progress_separation"] = 0.123
    (tmp_path / "value" / "PickEggplant" / "quality.json").write_text(json.dumps(q))
    row = format_critic_table(str(tmp_path / "value"), str(tmp_path / "intervention")).splitlines()[2]
    assert row.startswith("| PickEggplant | 0.60 / 0.10 | 0.50 (0.12) | 0.81 / 0.90 |")


def test_format_critic_table_over_seeds(tmp_path):
    import json

    from uniintervene_trl.metrics import format_critic_table

    timing = {"detection_rate": 1.0, "median_delay": 5.0, "false_triggers_per_100": 0.0}
    for seed, f1 in ((0, 0.8), (1, 0.9)):
        d = tmp_path / f"int{seed}" / "RAMInsertion"
        d.mkdir(parents=True)
        split = {"q_loss": 0.01, "scores": {"trigger": {"f1": f1, "auroc": 0.9, "timing": timing}}}
        d.joinpath("metrics.json").write_text(json.dumps(
            {"variants": {"full": {"chosen_score": "trigger", "val": split, "test": split}}}))
    table = format_critic_table(str(tmp_path / "none"), [str(tmp_path / "int0"), str(tmp_path / "int1")])
    row = table.splitlines()[2]
    assert row.startswith("| RAMInsertion | -- | -- | -- | 0.850 +- 0.050 / -- / -- / -- (n=2) | 0.850 +- 0.050 |")
