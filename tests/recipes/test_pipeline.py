"""The whole pipeline at ``--scale tiny`` (recipes/run_pipeline.py): artifacts, resume, --force; the demo's writers."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
TASK = "PickEggplant"


def _run(*args, cwd, check=True):
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "recipes", args[0]), *args[1:]], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=900)
    if check:
        assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-4000:]
    return out


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory):
    work = str(tmp_path_factory.mktemp("pipeline"))
    root = os.path.join(work, "root")
    out = _run("run_pipeline.py", "--task", TASK, "--seeds", "0", "--root", root, "--scale", "tiny",
               "--rerun", os.path.join(work, "views"), "--rerun-every", "1", cwd=work)
    return work, root, out.stdout


def _lines(stdout: str, prefix: str) -> list[str]:
    return [ln for ln in stdout.splitlines() if ln.startswith(prefix)]


def test_pipeline_writes_every_artifact(pipeline):
    _, root, stdout = pipeline
    for path in (f"demos/{TASK}/episodes", f"bc/{TASK}/seed_0/results.json", f"hil_serl/{TASK}/seed_0/results.json",
                 f"rollouts/{TASK}/rollout_config.jsonl", f"value/{TASK}/value/weights.pt",
                 f"value/{TASK}/quality.json", f"intervention/{TASK}/metrics.json",
                 *(f"intervention/{TASK}/{v}/weights.pt" for v in ("full", "future", "value", "tvr")),
                 f"memory/{TASK}/memory", f"memory/{TASK}/audit.json", f"recovery_retrieved/{TASK}/report.json",
                 f"recovery_retrieved/{TASK}/tokenizer", f"recovery_retrieved/{TASK}/policy_goal",
                 f"uniintervene/{TASK}/seed_0/results.json", "runs.json", "table.md", "pipeline_times.json"):
        assert os.path.exists(os.path.join(root, path)), path
    # the memory and the value were built on the generated rollouts plus the HIL-SERL log
    with open(os.path.join(root, "memory", TASK, "audit.json")) as f:
        assert [os.path.relpath(r, root) for r in json.load(f)["rollouts"]] == [
            f"rollouts/{TASK}", f"hil_serl/{TASK}/seed_0"]
    # the online run loaded the artifacts of this root and counted its agentic steps
    with open(os.path.join(root, "uniintervene", TASK, "seed_0", "config.json")) as f:
        assert json.load(f)["agentic"] == {"root": root}
    with open(os.path.join(root, "uniintervene", TASK, "seed_0", "results.json")) as f:
        res = json.load(f)
    with open(os.path.join(root, "uniintervene", TASK, "seed_0", "episodes", "index.jsonl")) as f:
        logged = sum(json.loads(line)["agent_steps"] for line in f if line.strip())
    assert res["agent_steps"] == logged and res["agent_steps"] > 0 and res["agentic_chunks"] > 0
    assert "agentic" in res["final_eval"]
    # the records went to the root's runs file, not docs/results
    with open(os.path.join(root, "runs.json")) as f:
        assert sorted(r["method"] for r in json.load(f)) == ["bc", "hil_serl", "uniintervene"]
    [row] = [ln for ln in stdout.splitlines() if ln.startswith(f"| {TASK} | uniintervene |")]
    assert row.split("|")[-2].strip() == str(res["agent_steps"])
    assert not _lines(stdout, "skip ") or all("fa_rl" in ln for ln in _lines(stdout, "skip "))


def test_pipeline_rerun_views_of_the_online_run(pipeline):
    from uniintervene_trl.viz import read_recording, recording_entities

    work, root, _ = pipeline
    assert sorted(os.listdir(os.path.join(work, "views"))) == [
        f"{m}_{TASK}_seed_0.{ext}" for m in ("hil_serl", "uniintervene") for ext in ("rbl", "rrd")]
    path = os.path.join(work, "views", f"uniintervene_{TASK}_seed_0.rrd")
    data = read_recording(path)
    with open(os.path.join(root, "uniintervene", TASK, "seed_0", "episodes", "index.jsonl")) as f:
        index = [json.loads(line) for line in f if line.strip()]
    prefix = f"/{TASK}/uniintervene/seed_0"
    episodes = sorted({e.split("/")[4] for e in recording_entities(path) if e.startswith(prefix)})
    assert episodes == sorted(f"episode_{i}" for i in range(len(index)))  # --rerun-every 1: all of them
    # per episode: the TCP path (one point per state), the critic's series, who acted; the chunks and goals
    ep = f"{prefix}/episode_0"
    for entity in ("world/tcp", "critic/value"):  # one row per state o_0 .. o_T (the static style rows aside)
        assert len([s for s in data[f"{ep}/{entity}"]["step"] if s is not None]) == index[0]["length"] + 1
    assert {f"{ep}/world/workspace", f"{ep}/world/tcp_path", f"{ep}/critic/intervention_score",
            f"{ep}/critic/r_hat", f"{ep}/critic/risk", f"{ep}/intervener", f"{ep}/privileged/progress"} <= set(data)
    chunks = sum(len([s for s in data.get(f"{prefix}/{e}/recovery/chunk", {}).get("step", []) if s is not None])
                 for e in episodes)
    assert chunks > 0
    fired = [e for e in episodes if f"{prefix}/{e}/recovery/goal/info" in data]
    assert fired and any("memory entry" in (t or [""])[0] for e in fired
                         for t in data[f"{prefix}/{e}/recovery/goal/info"]["TextDocument:text"] if t)
    who = {s[0] for e in episodes for s in data[f"{prefix}/{e}/intervener"].get("StateChange:state", []) if s}
    assert "agentic" in who and who <= {"policy", "agentic", "human"}


def test_pipeline_resumes_and_forces(pipeline):
    work, root, _ = pipeline
    args = ("run_pipeline.py", "--task", TASK, "--seeds", "0", "--root", root, "--scale", "tiny")
    again = _run(*args, cwd=work).stdout
    assert not _lines(again, "run "), again
    skipped = {ln.split(":")[0].removeprefix("skip ") for ln in _lines(again, "skip ")}
    assert skipped == {f"demos[{TASK}]", f"bc[{TASK}/seed_0]", f"hil_serl[hil_serl/{TASK}/seed_0]", f"rollouts[{TASK}]",
                       f"value[{TASK}]", f"intervention[{TASK}]", f"memory[{TASK}]", f"recovery[{TASK}]",
                       f"online[uniintervene/{TASK}/seed_0]", "table"}
    audit = os.path.join(root, "memory", TASK, "audit.json")
    before = os.path.getmtime(audit)
    forced = _run(*args, "--force", "memory", cwd=work).stdout
    assert [ln.split(":")[0] for ln in _lines(forced, "run ")] == [f"run  memory[{TASK}]"], forced
    assert os.path.getmtime(audit) > before
    # an interrupted stage (its folder without its artifact) is redone
    os.remove(os.path.join(root, "value", TASK, "quality.json"))
    redo = _run(*args, cwd=work).stdout
    assert [ln.split(":")[0] for ln in _lines(redo, "run ")] == [f"run  value[{TASK}]"], redo
    assert os.path.exists(os.path.join(root, "value", TASK, "quality.json"))


def test_train_hil_rejects_bad_agentic_overrides(tmp_path):
    out = _run("train_hil.py", "--task", TASK, "--method", "uniintervene", "--agentic", '{"rooot": "x"}',
               "--out", str(tmp_path), cwd=str(tmp_path), check=False)
    assert out.returncode == 2 and "unknown AgenticConfig field(s) rooot" in out.stderr
    assert not os.listdir(tmp_path)


def test_demo_help_and_writers(tmp_path):
    out = _run("demo.py", "--help", cwd=str(tmp_path))
    assert "--experts" in out.stdout and "value_trigger.png" in out.stdout
    sys.path.insert(0, os.path.join(ROOT, "recipes"))
    try:
        import demo
    finally:
        sys.path.pop(0)
    import torch
    from tensordict import TensorDict

    from uniintervene_trl.viz import recording_entities

    who = torch.tensor([0] * 6 + [1] * 8 + [2] * 4 + [0] * 2)[:, None]
    T = who.shape[0]
    fired = torch.zeros(T, 1, dtype=torch.bool)
    fired[6] = True
    obs = torch.rand(T + 1, 46)
    td = TensorDict({"observation": obs[:-1], "action": torch.zeros(T, 7), "value": torch.rand(T, 1),
                     "next": TensorDict({"observation": obs[1:], "value": torch.rand(T, 1), "intervener": who,
                                         "intervention_score": torch.where(who == 1, float("nan"), 0.3),
                                         "agentic_fired": fired, "progress": torch.linspace(0, 1, T)[:, None]},
                                        [T])}, [T])
    cameras = {"scene": np.full((T + 1, 16, 16, 3), 90, np.uint8), "wrist": np.zeros((T + 1, 16, 16, 3), np.uint8)}
    rrd, png, still = demo.write_episode(td, cameras, str(tmp_path / "demo"), f"{TASK}/uniintervene", task=TASK)
    assert sorted(os.listdir(tmp_path / "demo")) == ["demo.rbl", "demo.rrd", "demo_view.png", "value_trigger.png"]
    ents = recording_entities(rrd)
    assert {f"/{TASK}/uniintervene/{e}" for e in ("cameras/scene", "world/workspace", "world/chunk", "intervener",
                                                  "critic/intervention_score")} <= set(ents)
    from PIL import Image

    for path in (png, still):
        with Image.open(path) as im:
            assert im.size[0] > 300 and im.size[1] > 100
