"""SR / IR protocol metrics and the Table 1 formatter."""

from __future__ import annotations

import json
import os
import subprocess
import sys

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


def _rec(method, task, seed, sr, ir=None, steps=1000, **kw):
    r = {"method": method, "task": task, "seed": seed, "steps": steps, "sr": sr, "ir": ir, "ir_thirds": None,
         "training_success": None, "wall_clock_s": 60.0, "config": {}, "commit": "abc1234"}
    r.update(kw)
    return r


def test_table1_from_run_records():
    from uniintervene_trl.tables import aggregate_records, format_table1_runs

    runs = [_rec("hil_serl", "PickEggplant", 0, 0.5, ir=0.2, steps=1000, human_steps=200),
            _rec("hil_serl", "PickEggplant", 1, 1.0, ir=0.4, steps=3000, human_steps=1200),
            *[_rec("hil_serl", "RAMInsertion", s, sr, ir=0.5, steps=100) for s, sr in ((0, 0.0), (1, 0.25), (2, 0.5))],
            _rec("bc", "PickEggplant", 0, 0.35, steps=5000, steps_unit="gradient_steps")]
    agg = aggregate_records(runs[:2])
    assert agg["sr"] == pytest.approx(0.75) and agg["ir"] == pytest.approx(1400 / 4000) and agg["seeds"] == 2
    lines = format_table1_runs(runs).splitlines()
    assert lines[0].startswith("| Method | PickEggplant SR (ours / paper) | PickEggplant IR |")
    bc, hil = lines[2], lines[3]  # the paper's row order: BC first
    cells = [c.strip() for c in hil.strip("|").split("|")]
    assert cells[0] == "HIL-SERL"
    assert cells[1:3] == ["75* / 90", "35.0 / 28.7"]  # mean SR of 0.5 and 1.0; IR pooled 1400 / 4000
    assert cells[3:5] == ["-- / 60", "-- / 30.2"]  # no TubeInsertion runs
    assert cells[5:7] == ["25 / 85", "50.0 / 32.3"]  # 3 seeds: no *
    # averages over the tasks with runs: (75 + 25) / 2, (35 + 50) / 2; the paper's over its five tasks
    assert cells[-2:] == ["50 / 81", "42.5 / 34.3"]
    assert bc.startswith("| BC (pi0.5-SFT row) | 35* / 95 | -- / -- |")
    assert len(lines) == 6  # header, rule, 2 methods, blank, footnote
    only = format_table1_runs(runs, ["hil_serl", "uniintervene"]).splitlines()
    assert only[3].startswith("| HIL-SERL + UniIntervene | -- / 95 |")


def test_seed_table_from_run_records():
    from uniintervene_trl.tables import format_seed_table

    runs = [_rec("hil_serl", "PickEggplant", s, sr, ir=0.4, steps=30000, ir_thirds=th, training_success=ts,
                 failed_max_progress=fp, wall_clock_s=w, config=cfg)
            for s, sr, th, ts, fp, w, cfg in (
                (1, 1.0, [0.49, 0.41, 0.37], 0.91, None, 1500.0, {"eval_every": 10000, "demo_path": "d/P"}),
                (0, 0.65, [0.5, 0.44, 0.3], 0.93, 0.25, 1320.0, {"eval_every": 10000, "demo_path": "d/Q"}))]
    runs.append(_rec("bc", "PickEggplant", 0, 0.3))
    lines = format_seed_table(runs, "hil_serl").splitlines()
    assert lines[0].startswith("| Task | seeds | steps | SR (%) | IR by thirds")
    assert lines[2] == "| PickEggplant | 0 / 1 | 30000 | 65 / 100 | 50-44-30, 49-41-37 | 93 / 91 | 0.25 / -- | 22 / 25 |"
    assert len(lines) == 5 and "eval_every=10000" in lines[4] and "differing between runs: demo_path" in lines[4]
    bc = format_seed_table(runs, "bc").splitlines()
    assert bc[2] == "| PickEggplant | 0 | 1000 | 30 | -- | -- | -- | 1 |"


def test_chunk_outcomes_and_takeover_sources():
    from uniintervene_trl.metrics import chunk_outcomes, takeover_sources

    who = [0, 1, 1, 1, 0, 0, 2, 2, 0, 1, 1, 0, 0, 0, 0]
    fired = [0, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0]
    c = chunk_outcomes(who, fired, horizon=3)
    assert c == {"chunks": 2, "recovered": 1, "aborted": 0, "agent_steps": 5}  # the first is followed by a takeover
    assert chunk_outcomes([0, 0], [0, 0]) == {"chunks": 0, "recovered": 0, "aborted": 0, "agent_steps": 0}
    with pytest.raises(ValueError, match="differ in length"):
        chunk_outcomes([0, 1], [0])
    progress = [0.0, 0.1, 0.2, 0.3, 0.3, 0.3, 0.3, 0.5, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6]
    s = takeover_sources(who, progress, horizon=3)
    assert s["takeovers"] == 1 and s["after_recovery"] == 1 and s["without_recovery"] == 0
    assert (s["agentic_runs"], s["followed"], s["held"], s["aborted"]) == (2, 1, 1, 0)
    assert s["unneeded"] == 1  # the second run began after progress rose 0.5 -> 0.6... over 8 steps
    assert takeover_sources([2, 2, 0], [0, 0, 0])["without_recovery"] == 1


def test_trigger_delays_replay_the_operators_stagnation_clock():
    from uniintervene_trl.metrics import trigger_delays

    #        rise -> clock restarts at 3; chunk at 6 (delay 3); hand-back at 8; takeover at 11 before any chunk
    who = [0, 0, 0, 0, 0, 0, 1, 1, 0, 0, 0, 2, 2, 0, 0]
    progress = [0.0, 0.05, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.3, 0.5, 0.5, 0.5]
    assert trigger_delays(who, progress) == {"delays": [3], "missed": 1}
    # back-to-back chunks: with the fired flags the second is a stall of its own (delay 0 after the first)
    who2, fired2 = [0, 0, 1, 1, 1, 1], [0, 0, 1, 0, 1, 0]
    assert trigger_delays(who2, [0.0] * 6, fired2) == {"delays": [2, 0], "missed": 0}
    assert trigger_delays(who2, [0.0] * 6) == {"delays": [2], "missed": 0}  # from intervener alone: one run
    # a policy that keeps progressing: the clock keeps restarting, the late chunk's delay counts from the last rise
    assert trigger_delays([0, 0, 0, 1], [0.05, 0.1, 0.15, 0.15]) == {"delays": [0], "missed": 0}
    with pytest.raises(ValueError, match="differ in length"):
        trigger_delays([0, 1], [0.0])


def test_table2_uses_the_tasks_every_row_has_and_the_agentic_table_ratio():
    from uniintervene_trl.tables import TABLE2_ROWS, format_agentic_table, format_table2

    critic = {t: {v: {"q_loss": 0.004, "f1": 0.9} for v in ("full", "future", "value", "tvr")}
              for t in ("PickEggplant", "RAMInsertion")}
    runs = [_rec(m, "PickEggplant", 0, 1.0, ir=0.2, steps=100) for _, m, _, _ in TABLE2_ROWS]
    runs.append(_rec("uniintervene", "RAMInsertion", 0, 0.0, ir=0.6, steps=100))  # only Full has RAM
    lines = format_table2(runs, critic).splitlines()
    full = [c.strip() for c in lines[-3].strip("|").split("|")]
    assert full[0] == "Full" and full[3:] == ["100 / 95", "20.0 / 11.1", "1 task(s), 1 run(s)"]  # Pick only
    assert "Tasks: PickEggplant " in lines[-1]
    runs.append(_rec("hil_serl", "PickEggplant", 0, 1.0, ir=0.4, steps=100))
    row = [r for r in format_agentic_table(runs).splitlines() if "| PickEggplant | HIL-SERL + UniIntervene |" in r][0]
    assert row.split("|")[7].strip() == "0.50"  # IR 0.2 / 0.4


def test_agentic_rows_pair_with_the_baseline_at_their_sac_settings_and_say_so():
    """After a SAC default changed, an agentic row run before it is compared with the baseline of its settings."""
    from uniintervene_trl.results import latest_runs
    from uniintervene_trl.tables import format_agentic_table, format_table1_runs

    old = {"sac.bc_weight": 0.0}
    every = [{**_rec("hil_serl", "PickEggplant", 0, 0.9, ir=0.4, steps=100), "config": old},
             {**_rec("uniintervene", "PickEggplant", 0, 0.9, ir=0.3, steps=100), "config": old},
             _rec("hil_serl", "PickEggplant", 0, 1.0, ir=0.2, steps=100)]  # at today's defaults, later
    latest = latest_runs(every)
    rows = {r.split("|")[2].strip(): r.split("|")[7].strip()
            for r in format_agentic_table(latest, baselines=every).splitlines()[2:] if r.startswith("| Pick")}
    assert rows == {"HIL-SERL": "1.00", "HIL-SERL + UniIntervene (sac.bc_weight 0.0)": "0.75"}  # 0.3 / 0.4, not / 0.2
    assert format_agentic_table(latest).splitlines()[3].split("|")[7].strip() == "--"  # no baseline at its settings
    table1 = format_table1_runs(latest).splitlines()
    assert table1[2].startswith("| HIL-SERL | 100* / 90 | 20.0 / 28.7 |")
    assert table1[3].startswith("| HIL-SERL + UniIntervene (sac.bc_weight 0.0) | 90* / ")


def test_variant_runs_sit_beside_the_protocol_rows_of_their_seed():
    from uniintervene_trl.tables import format_agentic_diagnosis, format_variant_runs_table

    protocol = [_rec("hil_serl", "PickEggplant", 0, 0.9, ir=0.4, steps=100),
                _rec("uniintervene", "PickEggplant", 0, 0.7, ir=0.38, steps=100),
                _rec("uniintervene", "PickEggplant", 1, 0.8, ir=0.30, steps=100)]
    variant = {**_rec("uniintervene", "PickEggplant", 0, 0.6, ir=0.3, steps=100),
               "config": {"agentic.recovery": "runs/x/{task}"}, "recovery_rate": 0.32, "commit": "abc", "sr_agentic": 0.95}
    rows = [line.split("|")[3].strip() for line in format_variant_runs_table([variant], protocol).splitlines()[2:]]
    assert rows == ["HIL-SERL: protocol", "HIL-SERL + UniIntervene: protocol",
                    "HIL-SERL + UniIntervene: agentic.recovery runs/x/{task}"]  # seed 1 is not this variant's
    last = [c.strip() for c in format_variant_runs_table([variant], protocol).splitlines()[-1].split("|")]
    assert last[4:8] == ["60", "30.0", "0.75", "95"]  # IR 0.3 / HIL-SERL's 0.4 on the same seed; SR with the agent on
    # a protocol row run at other SAC settings is paired with the baseline run at ITS settings, not the variant's
    old_sac = {"sac.bc_weight": 0.0}
    history = [_rec("hil_serl", "PickEggplant", 0, 0.5, ir=0.5, steps=100, config=old_sac),
               _rec("uniintervene", "PickEggplant", 0, 0.7, ir=0.45, steps=100, config=old_sac), protocol[0]]
    ratios = {line.split("|")[3].strip(): line.split("|")[6].strip()
              for line in format_variant_runs_table([variant], history).splitlines()[2:]}
    assert ratios == {"HIL-SERL: protocol": "1.00", "HIL-SERL + UniIntervene (sac.bc_weight 0.0): protocol": "0.90",
                      "HIL-SERL + UniIntervene: agentic.recovery runs/x/{task}": "0.75"}
    diag = {"method": "uniintervene", "task": "PickEggplant", "seeds": 1, "steps": 100, "human_steps": 30,
            "takeovers": 4, "after_recovery": 3, "without_recovery": 1, "human_after_recovery": 20,
            "agentic_runs": 5, "aborted": 1, "followed": 1, "held": 3, "unneeded": 0, "variant": "l1 head",
            "trigger_delay_median": 9.0, "stalls_triggered": 6, "stalls_missed": 2}
    line = format_agentic_diagnosis([diag]).splitlines()[2]
    assert "HIL-SERL + UniIntervene (l1 head)" in line and line.endswith("| 9 | 2 of 8 | -- |")


def test_variant_summary_pools_seeds_against_the_baseline_of_each_seed():
    from uniintervene_trl.tables import format_variant_summary_table

    base = [_rec("hil_serl", "RAMInsertion", s, sr, ir=0.3, steps=100) for s, sr in ((0, 1.0), (1, 0.8))]
    held = {"agentic.hold_chunks": 4}
    var = [{**_rec("uniintervene", "RAMInsertion", s, sr, ir=ir, steps=100), "config": held, "sr_agentic": 0.95,
            "agentic_steps": 50, "recovery_rate": 0.5} for s, sr, ir in ((0, 0.5, 0.15), (1, 0.6, 0.18), (2, 0.7, 0.2))]
    other = {**_rec("uniintervene", "RAMInsertion", 0, 0.9, ir=0.3, steps=100), "config": {"agentic.hold_chunks": 2}}
    lines = format_variant_summary_table([*var, other], base).splitlines()[2:]
    assert len(lines) == 2  # one row per settings
    cells = {c.split("|")[2].strip(): [x.strip() for x in c.split("|")[3:-1]] for c in lines}
    row = cells["HIL-SERL + UniIntervene: agentic.hold_chunks 4"]
    assert row[0] == "0 / 1 / 2" and row[1] == "50 / 60 / 70 (60)" and row[3] == "100 / 80 / -- (90)"  # seed 2: none
    assert row[5] == "30.0 / 30.0 / -- (30.0)" and row[6] == "0.55"  # paired seeds only: mean IR 16.5 / 30.0
    assert row[7] == "50" and row[9] == "no / yes"  # SR alone 60 < 90; with the agent on 95 >= 90
    assert cells["HIL-SERL + UniIntervene: agentic.hold_chunks 2"][6] == "1.00"


def test_variant_table2_compares_an_ablation_with_the_full_runs_of_its_own_settings():
    from uniintervene_trl.tables import format_variant_table2

    held = {"agentic.hold_chunks": 4}
    critic = {"RAMInsertion": {"full": {"q_loss": 0.006, "f1": 0.9}, "tvr": {"q_loss": 0.01, "f1": 0.6}}}
    full = [{**_rec("uniintervene", "RAMInsertion", s, sr, ir=0.2, steps=100), "config": held}
            for s, sr in ((0, 0.4), (1, 0.6))]
    tvr = {**_rec("uniintervene_no_tvr", "RAMInsertion", 0, 0.9, ir=0.3, steps=100), "config": held}
    other = {**_rec("uniintervene", "RAMInsertion", 0, 1.0, ir=0.1, steps=100), "config": {"agentic.hold_chunks": 2}}
    text = format_variant_table2([*full, tvr, other], critic)
    assert text.count("Settings:") == 1 and "Settings: agentic.hold_chunks 4." in text  # hold 2 has no ablation
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
            for line in text.splitlines() if line.startswith(("| w/o TVR", "| Full"))}
    assert rows["Full"][2:] == ["50 / 95", "20.0 / 11.1", "1 task(s), 2 run(s)"]  # not the hold-2 run's 100 / 10
    assert rows["w/o TVR"][:3] == ["0.0100 / 0.004", "0.600 / 0.832", "90 / 85"]
    assert format_variant_table2([*full, other], critic) == "No ablation run among the variant runs yet."


def test_collection_table_puts_each_path_beside_the_sync_row_of_its_task():
    from uniintervene_trl.tables import format_collection_table

    runs = [_rec("hil_serl", "PickEggplant", s, sr, ir=0.4, steps=1000, human_steps=h, wall_clock_s=w, achieved_utd=1.0)
            for s, sr, h, w in ((0, 0.9, 400, 600.0), (1, 0.5, 200, 900.0))]  # old records: no collection field
    runs += [_rec("hil_serl", "PickEggplant", s, 1.0, ir=0.3, steps=1000, human_steps=300, wall_clock_s=500.0,
                  collection="async", config={"collection": "async", "num_workers": 2}, achieved_utd=0.99)
             for s in (0, 1)]
    runs.append(_rec("bc", "PickEggplant", 0, 0.2))  # another method: not in the table
    lines = format_collection_table(runs).splitlines()
    assert len(lines) == 4
    sync = [c.strip() for c in lines[2].strip("|").split("|")]
    assert sync[:8] == ["PickEggplant", "sync", "1", "0 1", "90 / 50", "70", "30.0", "1.00"]  # IR pooled: 600 / 2000
    asy = [c.strip() for c in lines[3].strip("|").split("|")]
    assert asy[1:3] == ["async", "2"] and asy[8:10] == ["8.3", "1.50"]  # 750 s / 500 s


def _imported(code: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", code + "; import json, sys; print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_light_metrics_skip_torch_and_losses_skip_the_trainers():
    mods = _imported("import uniintervene_trl.metrics, uniintervene_trl.tables")
    assert "torch" not in mods   # the torch-backed metrics are imported on first access
    mods = _imported("from uniintervene_trl.metrics import value_quality")
    assert "uniintervene_trl.metrics.value" in mods
    mods = _imported("import uniintervene_trl.objectives")
    assert not any(m.startswith("uniintervene_trl.trainers") for m in mods)


def test_takeover_reasons_replays_the_operator_on_the_logged_progress():
    from uniintervene_trl.metrics import takeover_reasons

    # progress climbs to 0.5 then falls to 0.2 (0.3 below the best): regression, taken over after the reaction delay
    prog = [0.1, 0.3, 0.5, 0.2, 0.2, 0.2, 0.2] + [0.5] * 8
    who = [0] * 7 + [2] * 8
    out = takeover_reasons(who, prog, [False] * 15)
    assert (out["takeovers_regression"], out["human_steps_regression"], out["takeovers_stagnation"]) == (1, 8, 0)
    # a flat stall with 8 agentic steps in it: the default operator's clock runs through them (stagnation at
    # step 23); paused during chunks (the run's config dict) its takeover at 23 is one the replay did not take
    who = [0] * 5 + [1] * 8 + [0] * 10 + [2] * 4
    flat = [0.0] * len(who)
    assert takeover_reasons(who, flat, [False] * len(who))["takeovers_stagnation"] == 1
    paused = takeover_reasons(who, flat, [False] * len(who), {"pause_during_agentic": True})
    assert paused["takeovers_unmatched"] == 1 and paused["takeovers_stagnation"] == 0
    with pytest.raises(ValueError, match="differ in length"):
        takeover_reasons([0, 2], [0.0], [False, False])
