"""Figure data exports (on tiny fake run folders) and the plots drawn from them; make_table --figures."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from uniintervene_trl.viz import (
    export_learning_curves,
    export_memory_map,
    merge_learning_curves,
    plot_memory_map,
    plot_method_curves,
    plot_trigger_cases,
    plot_value_overlays,
)
from uniintervene_trl.viz.figure_data import (
    band_over_seeds,
    bin_episode_log,
    pick_trigger_episode,
    records_without_curves,
)

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def _fake_run(root, method, task, seed, rows=None, evals=(), final_sr=0.5):
    d = os.path.join(root, method, task, f"seed_{seed}")
    os.makedirs(d)
    if rows is not None:
        os.makedirs(os.path.join(d, "episodes"))
        with open(os.path.join(d, "episodes", "index.jsonl"), "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in rows)
    with open(os.path.join(d, "results.json"), "w") as f:
        json.dump({"evals": [{"env_step": s, "success_rate": sr} for s, sr in evals],
                   "final_eval": {"success_rate": final_sr}}, f)
    return d


def _rows(human):
    """Episodes of 100 steps, ``human[i]`` human steps each; even episodes succeed."""
    return [{"env_step": 100 * (i + 1), "success": i % 2 == 0, "human_steps": h, "length": 100}
            for i, h in enumerate(human)]


@pytest.fixture
def runs(tmp_path):
    root = str(tmp_path / "runs")
    # 2 seeds of hil_serl on PickEggplant, bins of 200 steps (2 episodes each)
    _fake_run(root, "hil_serl", "PickEggplant", 0, _rows([50, 30, 20, 10]), [(205, 0.2), (398, 0.6)])
    _fake_run(root, "hil_serl", "PickEggplant", 1, _rows([10, 10, 0, 0]), [(195, 0.4), (402, 1.0)])
    os.makedirs(os.path.join(root, "hil_serl", "PickEggplant", "seed_2", "episodes"))  # unfinished: no results.json
    _fake_run(root, "bc", "PickEggplant", 0, final_sr=0.3)
    _fake_run(root, "bc", "PickEggplant", 1, final_sr=0.5)
    return root


def test_bin_and_band():
    bins = bin_episode_log(_rows([50, 30, 20, 10]), 200)
    assert list(bins) == [200, 400]
    assert bins[200] == {"ir": 0.4, "success": 0.5, "episodes": 2}
    band = band_over_seeds([{200: 0.4, 400: 0.15}, {200: 0.1, 400: 0.0}, {200: 0.1}])
    assert band["steps"] == [200, 400] and band["n"] == [3, 2]
    assert band["mean"] == [0.2, 0.075] and band["min"] == [0.1, 0.0] and band["max"] == [0.4, 0.15]
    assert band["std"][0] == pytest.approx(np.std([0.4, 0.1, 0.1]), abs=1e-4)
    with pytest.raises(ValueError):
        bin_episode_log([], 0)


def test_export_learning_curves(runs):
    lc = export_learning_curves(runs, bin_steps=200)
    assert list(lc["methods"]) == ["bc", "hil_serl"]  # METHOD_ORDER first
    hil = lc["methods"]["hil_serl"]["tasks"]["PickEggplant"]
    assert hil["seeds"] == [0, 1]  # seed_2 has no results.json
    # seed 0: IR 0.4 then 0.15; seed 1: 0.1 then 0.0
    assert hil["ir"]["steps"] == [200, 400]
    assert hil["ir"]["mean"] == [0.25, 0.075] and hil["ir"]["min"] == [0.1, 0.0] and hil["ir"]["max"] == [0.4, 0.15]
    assert hil["train_success"]["mean"] == [0.5, 0.5]
    # evals at 205 / 195 and 398 / 402 line up on the 200-step grid
    assert hil["eval_sr"]["steps"] == [200, 400] and hil["eval_sr"]["mean"] == [0.3, 0.8]
    bc = lc["methods"]["bc"]["tasks"]["PickEggplant"]
    assert bc["reference"] and bc["final_sr"] == 0.4 and bc["final_sr_seeds"] == [0.3, 0.5]
    json.dumps(lc)  # JSON-ready
    with pytest.raises(FileNotFoundError, match="nope"):
        export_learning_curves(os.path.join(runs, "nope"))


def _fake_memory(root, task, bins, value_start, value_goal, n_bins):
    import torch
    from tensordict import TensorDict

    d = os.path.join(root, "memory", task, "memory")
    os.makedirs(d)
    TensorDict({"bin": torch.tensor(bins), "value_start": torch.tensor(value_start),
                "value_goal": torch.tensor(value_goal)}, [len(bins)]).memmap(os.path.join(d, "entries"))
    with open(os.path.join(d, "memory.json"), "w") as f:
        json.dump({"task": task, "config": {"bins": n_bins, "quota": 2}}, f)


def test_export_memory_map(tmp_path):
    root = str(tmp_path)
    _fake_memory(root, "RAMInsertion", [0, 0, 2], [0.1, 0.2, 0.7], [0.6, 0.5, 0.9], 3)
    mm = export_memory_map(root)
    rec = mm["tasks"]["RAMInsertion"]
    assert list(mm["tasks"]) == ["RAMInsertion"]  # the other tasks have no memory
    assert rec["counts"] == [2, 0, 1] and rec["size"] == 3
    assert rec["lift"] == pytest.approx([0.5, 0.3, 0.2], abs=1e-4)
    assert rec["median_lift"][0] == pytest.approx(0.4, abs=1e-4) and rec["median_lift"][1] is None
    json.dumps(mm)


def test_pick_trigger_episode():
    v = np.array([0.1, 0.6, 0.5, 0.2, 0.3, 0.3])
    pick = pick_trigger_episode(v, np.array([0, 0, 0.6, 0.9, 0.1, 0.1]), onset=1)
    assert pick == {"fire_step": 2, "local_min_step": 3, "drop": 0.4, "fires_after_onset": True}
    assert not pick_trigger_episode(v, np.array([0.9, 0, 0, 0, 0, 0]), onset=3)["fires_after_onset"]
    assert pick_trigger_episode(v, np.zeros(6), onset=None) is None


def _case():
    return {"task": "RAMInsertion", "episode_id": 7, "split": "test", "value": [0.2, 0.6, 0.3, 0.1, None],
            "score": [0.1, 0.3, 0.7, 0.9, 0.8], "trigger_label": [0, 0, 1, 1, 1], "perturbation": [0, 1, 1, 1, 1],
            "fire_step": 2, "local_min_step": 3, "onset_step": 1, "perturbations": [{"kind": "jam", "start": 1}]}


def test_plots_write_pngs(runs, tmp_path):
    lc = export_learning_curves(runs, bin_steps=200)
    overlays = {"grid": 3, "splits": ["val"], "n_per_class": 1, "tasks": {"A": {
        "success": {"n": 2, "curves": [[0.1, 0.5, 0.9]], "mean": [0.1, 0.4, 0.8]},
        "failure": {"n": 1, "curves": [[0.1, 0.2, None]], "mean": [0.1, 0.2, 0.1]}}}}
    memory = {"tasks": {"A": {"bins": 3, "quota": 2, "size": 3, "bin": [0, 0, 2], "lift": [0.5, 0.3, 0.2],
                              "counts": [2, 0, 1]}}}
    paths = [plot_method_curves(lc, str(tmp_path / "lc.png")),
             plot_method_curves(lc, str(tmp_path / "lc1.png"), tasks=["PickEggplant"], band="std"),
             plot_value_overlays(overlays, str(tmp_path / "vo.png")),
             plot_trigger_cases({"threshold": 0.5, "cases": [_case(), _case()]}, str(tmp_path / "tc.png")),
             plot_memory_map(memory, str(tmp_path / "sub" / "mm.png"))]
    for p in paths:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="band"):
        plot_method_curves(lc, str(tmp_path / "x.png"), band="iqr")
    with pytest.raises(ValueError, match="no task"):
        plot_method_curves(lc, str(tmp_path / "x.png"), methods=["fa_rl"])


def test_make_table_figures(runs, tmp_path):
    """--export-figures writes what runs/ has, --figures draws it and skips the missing JSON; no results file needed."""
    _fake_memory(runs, "PickEggplant", [0, 1], [0.1, 0.5], [0.6, 0.9], 2)
    data, figs = tmp_path / "figure_data", tmp_path / "figures"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": ROOT}
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "make_table.py"), "--export-figures",
                          "--runs", runs, "--figure-data", str(data), "--figures", str(figs),
                          "--results", str(tmp_path / "none.json")],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert sorted(os.listdir(data)) == ["learning_curves.json", "memory_map.json"]
    assert "skipped value_overlays" in out.stdout and "skipped trigger_cases" in out.stdout
    assert sorted(os.listdir(figs)) == ["learning_curves.png", "learning_curves_ablations.png", "memory_map.png"]
    assert "skipped value_overlays.png" in out.stdout and "tables skipped" in out.stdout
    with open(data / "learning_curves.json") as f:
        assert json.load(f)["methods"]["hil_serl"]["tasks"]["PickEggplant"]["seeds"] == [0, 1]


def test_records_without_curves(runs, tmp_path):
    """A record whose run folder was gone at export is named; make_table --figures prints it."""
    lc = export_learning_curves(runs, bin_steps=200)
    base = {"steps": 1000, "sr": 0.5, "ir": 0.3, "ir_thirds": [0.4, 0.3, 0.2], "training_success": 0.8,
            "wall_clock_s": 60.0, "config": {}, "commit": "abc1234"}
    records = [{**base, "method": "hil_serl", "task": "PickEggplant", "seed": s} for s in (0, 1, 2)]
    records += [{**base, "method": "bc", "task": "PickEggplant", "seed": 0},
                {**base, "method": "hil_serl", "task": "NotATask", "seed": 0}]
    assert records_without_curves(lc, records) == [("hil_serl", "PickEggplant", 2)]
    data = tmp_path / "figure_data"
    data.mkdir()
    (data / "learning_curves.json").write_text(json.dumps(lc))
    results = tmp_path / "runs.json"
    results.write_text(json.dumps(records[:4]))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": ROOT}
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "make_table.py"), "--figure-data", str(data),
                          "--figures", str(tmp_path / "figs"), "--results", str(results)],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "1 record(s)" in out.stdout and "hil_serl PickEggplant seed 2" in out.stdout


def test_export_figures_methods_merges(runs, tmp_path):
    """--export-figures --methods M replaces M's learning curves and keeps the other methods' (folders gone)."""
    data = tmp_path / "figure_data"
    data.mkdir()
    old = export_learning_curves(runs, bin_steps=1000)
    old["methods"]["uniintervene"] = {"label": "UniIntervene", "tasks": {"PickEggplant": {"seeds": [7]}}}
    (data / "learning_curves.json").write_text(json.dumps({"source": "old export", **old}))
    reruns = str(tmp_path / "reruns")
    _fake_run(reruns, "hil_serl", "PickEggplant", 5, _rows([0, 0, 0, 0]), [(400, 1.0)])
    _fake_run(reruns, "bc", "PickEggplant", 9, final_sr=0.9)  # not asked for: left as it was
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": ROOT}
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", "make_table.py"), "--export-figures",
                          "--runs", reruns, "--methods", "hil_serl", "--figure-data", str(data),
                          "--results", str(tmp_path / "none.json")],
                         cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "hil_serl replaced" in out.stdout
    assert sorted(os.listdir(data)) == ["learning_curves.json"]  # no other figure re-exported
    merged = json.loads((data / "learning_curves.json").read_text())
    assert merged["methods"]["hil_serl"]["tasks"]["PickEggplant"]["seeds"] == [5]
    assert merged["methods"]["bc"]["tasks"]["PickEggplant"]["seeds"] == [0, 1]
    assert merged["methods"]["uniintervene"]["tasks"]["PickEggplant"]["seeds"] == [7]
    assert merged["method_sources"]["bc"] == "old export"
    assert merged["method_sources"]["hil_serl"].endswith("--methods hil_serl")
    bad = {**old, "bin_steps": 200}
    with pytest.raises(ValueError, match="bin_steps"):
        merge_learning_curves(old, bad)
