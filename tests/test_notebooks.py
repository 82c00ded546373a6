"""The notebooks run top to bottom (code cells executed in order, headless) and show what they say."""

from __future__ import annotations

import contextlib
import glob
import io
import json
import os

import pytest

NOTEBOOK_DIR = os.path.join(os.path.dirname(__file__), "..", "notebooks")
NOTEBOOKS = sorted(glob.glob(os.path.join(NOTEBOOK_DIR, "*.ipynb")))
EXPLORE = os.path.join(NOTEBOOK_DIR, "explore_tasks.ipynb")
CRITIC = os.path.join(NOTEBOOK_DIR, "critic_walkthrough.ipynb")
RECOVERY = os.path.join(NOTEBOOK_DIR, "recovery_walkthrough.ipynb")
CUSTOM_LOOP = os.path.join(NOTEBOOK_DIR, "custom_loop.ipynb")

_EXECUTED: dict[str, dict] = {}


def _execute(path: str) -> dict:
    """Run the notebook's code cells in one namespace (once per session); what the run left behind.

    Returns ``{"namespace", "stdout", "figures"}``; ``figures`` lists, per open matplotlib
    figure, its axes as ``{"images": [array shapes], "lines": [number of points]}``.
    """
    if path not in _EXECUTED:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        plt.close("all")
        with open(path) as f:
            nb = json.load(f)
        namespace: dict = {}
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            for cell in nb["cells"]:
                if cell["cell_type"] == "code":
                    exec(compile("".join(cell["source"]), path, "exec"), namespace)  # noqa: S102
        figures = [[{"images": [tuple(im.get_array().shape) for im in ax.images],
                     "lines": [len(line.get_xdata()) for line in ax.lines]} for ax in plt.figure(n).axes]
                   for n in plt.get_fignums()]
        plt.close("all")
        _EXECUTED[path] = {"namespace": namespace, "stdout": out.getvalue(), "figures": figures}
    return _EXECUTED[path]


# the budget of one notebook's run (each takes 0.5-5 s on a quiet 2-core CPU, ~15 s under load)
@pytest.mark.timeout(300)
@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_is_stripped_and_runs(path, monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    with open(path) as f:
        nb = json.load(f)
    for i, cell in enumerate(nb["cells"]):  # outputs are not committed
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, f"cell {i} has outputs: strip them"
    _execute(path)


def test_explore_tasks_shows_cameras_expert_and_takeover(monkeypatch):
    import numpy as np
    import ur7e_envs
    from ur7e_envs.operator import OperatorConfig

    monkeypatch.setenv("MPLBACKEND", "Agg")
    run = _execute(EXPLORE)
    ns, stdout, figures = run["namespace"], run["stdout"], run["figures"]
    # the last cell prints its summary as JSON: the same dict as in the namespace
    summary = json.loads(stdout[stdout.index("{"):])
    assert summary == ns["summary"]
    assert summary["tasks"] == list(ur7e_envs.TASKS) and {"RAMInsertion", "PickEggplant"} <= set(summary["tasks"])

    # both cameras at the requested 128 px, and the state of the env's observation space
    space = ns["env"].observation_space
    obs = summary["observation"]
    assert set(obs) == {"state", "pixels_scene", "pixels_wrist"}
    for cam in ("pixels_scene", "pixels_wrist"):
        assert obs[cam] == {"shape": [128, 128, 3], "dtype": "uint8"}
    assert obs["state"] == {"shape": list(space["state"].shape), "dtype": "float32"} and obs["state"]["shape"][0] > 0
    # figures: the two camera images side by side, the expert's progress, the operator plot
    assert len(figures) == 3
    assert figures[0] == [{"images": [(128, 128, 3)], "lines": []}] * 2

    # the expert solves RAMInsertion, alone, and its progress ends at 1
    expert = summary["expert"]
    assert expert["task"] == "RAMInsertion" and expert["success"] is True and expert["interventions"] == 0
    assert expert["final_progress"] == pytest.approx(1.0) and 0 < expert["steps"] < ns["env"].spec.max_episode_steps
    assert figures[1] == [{"images": [], "lines": [expert["steps"] + 1]}]
    assert ns["ep"].progress[-1] == pytest.approx(1.0) and min(ns["ep"].progress) < 0.5

    # a stuck policy: the operator takes over once the patience window has passed, and finishes the task
    op = summary["operator"]
    assert op["task"] == "PickEggplant" and op["success"] is True
    assert op["takeovers"] >= 1 and op["human_steps"] > 0 and op["steps"] < 100  # success before the loop cap
    cfg = OperatorConfig()
    assert cfg.patience <= op["first_takeover"] <= cfg.patience + cfg.reaction_delay
    assert not np.asarray(ns["human"])[: op["first_takeover"]].any() and ns["human"][op["first_takeover"]]
    assert figures[2] == [{"images": [], "lines": [op["steps"], op["steps"]]}]

    # the TorchRL env: 50 steps of 7-D actions, its state observation, and the human's steps tagged
    trl = summary["torchrl"]
    state_dim = ns["op_env"].observation_space["state"].shape[0]
    assert trl == {"batch_size": [50], "observation": [50, state_dim], "action": [50, 7],
                   "human_steps": trl["human_steps"]}
    assert 0 < trl["human_steps"] < 50


def _run_with_summary(path: str, monkeypatch) -> tuple[dict, dict, list]:
    """Execute ``path``; its namespace, the JSON summary its last cell prints (checked against
    the namespace's ``summary``) and its figures."""
    monkeypatch.setenv("MPLBACKEND", "Agg")
    run = _execute(path)
    summary = json.loads(run["stdout"].strip().splitlines()[-1])
    assert summary == run["namespace"]["summary"]
    return run["namespace"], summary, run["figures"]


def test_critic_walkthrough_scores_a_failed_rollout_and_finds_the_labels(monkeypatch):
    import numpy as np

    from uniintervene_trl.data import MiningConfig, mine_trigger_labels

    ns, summary, figures = _run_with_summary(CRITIC, monkeypatch)
    # rollouts generated on the fly: successes and failures (a stall to the 24-step horizon)
    outcomes = [e["success"] for e in summary["episodes"]]
    assert len(outcomes) == 4 and any(outcomes) and not all(outcomes)
    fail = summary["failed_episode"]
    assert summary["episodes"][fail] == {"mode": "persistent", "success": False, "length": 24}
    # one value and one trigger score per step of the failed episode, both in [0, 1]
    T = summary["steps"]
    values, scores, labels = ns["values"], ns["scores"], ns["labels"]
    assert T == 24 and values.shape == scores.shape == labels.shape == (T,)
    assert ((values >= 0) & (values <= 1)).all() and ((scores >= 0) & (scores <= 1)).all()
    assert summary["value_range"] == [float(values.min()), float(values.max())]
    # the labels are the mining rules (causal running range, as recipes/train_intervention.py) on that value curve
    expected, _ = mine_trigger_labels(values, MiningConfig(scope="running"))
    assert np.array_equal(labels, expected)
    assert summary["label_steps"] == np.flatnonzero(labels).tolist()
    assert all(0 <= t < T for t in summary["label_steps"])
    assert 0 <= summary["stall_onset"] < T
    # the plot: value and score over time, the label marks and the stall onset
    assert figures == [[{"images": [], "lines": [T, T, len(summary["label_steps"]), 2]}]]


def test_recovery_walkthrough_retrieves_decodes_and_runs_a_chunk(monkeypatch):
    import numpy as np
    import torch

    ns, summary, figures = _run_with_summary(RECOVERY, monkeypatch)
    L = ns["L"]
    # the memory holds every L-step segment of the two expert episodes
    assert summary["memory_size"] == len(ns["memory"]) == sum(t - L + 1 for t in summary["expert_steps"])
    # retrieval: a valid entry, its goal written into the query
    idx = summary["goal_index"]
    assert 0 <= idx < summary["memory_size"] and -1.0 <= summary["similarity"] <= 1.0 + 1e-6
    entries, now = ns["memory"].entries, ns["now"]
    assert torch.equal(now["recovery_goal", "observation"], entries["goal", "observation"][idx])
    assert summary["goal_progress"] == pytest.approx(float(entries["goal_progress"][idx]))
    # the decoded chunk: 8 x 7 finite actions
    assert summary["chunk_shape"] == [L, 7] and np.isfinite(ns["chunk"]).all()
    # both chunks start from the restored failure snapshot
    rec, ref = summary["recovered"], summary["reference"]
    assert rec["before"] == ref["before"] == pytest.approx(summary["fail_progress"])
    assert 1 <= rec["steps"] <= L and 1 <= ref["steps"] <= L
    # the push cost progress; the retrieved entry's expert chunk regains some of it
    assert summary["fail_progress"] < ns["experts"][0]["progress"][3 + 5]
    assert ref["after"] > ref["before"]
    # behaviour cloning lowered the loss
    assert summary["train_loss"][1] < summary["train_loss"][0]
    assert figures == [[{"images": [], "lines": [rec["steps"] + 1, ref["steps"] + 1, 2]}]]


def test_custom_loop_counts_policy_agentic_and_human_steps(monkeypatch):
    import torch

    from uniintervene_trl.data import AGENT, HUMAN

    ns, summary, _ = _run_with_summary(CUSTOM_LOOP, monkeypatch)
    counts = summary["counts"]
    # every collected frame is in the online buffer, tagged by who acted; all three acted
    assert summary["frames"] == 100 and sum(counts.values()) == 100
    assert counts["policy"] > 0 and counts["agentic"] > 0 and counts["human"] > 0
    # the scripted trigger fires once per episode; each firing runs (at most) one chunk of 8
    fired = summary["agentic_fired"]
    assert 1 <= fired <= counts["agentic"] <= 8 * fired
    online = ns["buffer"].online[:]
    assert torch.equal(online["intervener"], online["next", "intervener"])
    # the human's steps are also in the demo buffer (HIL-SERL routing); 4 SAC updates per batch of 50
    assert summary["demo_buffer"] == counts["human"] == int((online["intervener"] == HUMAN).sum())
    assert int((online["intervener"] == AGENT).sum()) == counts["agentic"]
    assert summary["updates"] == 8
