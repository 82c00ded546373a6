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
