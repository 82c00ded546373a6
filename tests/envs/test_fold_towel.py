"""Tests of the FoldTowel task: scene, grasp, success / flags, progress, expert, takeover."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.base import PROPRIO_DIM, top_down_mat  # noqa: E402
from ur7e_envs.evaluation import run_episode  # noqa: E402
from ur7e_envs.tasks.fold_towel import CORNERS, GRID, FoldTowelEnv  # noqa: E402

C0, CA, CB, C1 = CORNERS


@pytest.fixture(scope="module")
def env():
    e = ur7e_envs.make("FoldTowel", obs_mode="state")
    yield e
    e.close()


def _folded(u: FoldTowelEnv) -> np.ndarray:
    """Vertex positions of an ideal diagonal fold of the current (flat) towel."""
    v = u.vertices.copy()
    folded = v.copy()
    for i in range(GRID):
        for j in range(GRID):
            if j > i:
                folded[i * GRID + j] = v[j * GRID + i] + (0.0, 0.0, 0.01)
    return folded


def test_spaces_and_registration(env):
    u = env.unwrapped
    assert isinstance(u, FoldTowelEnv)
    assert u.horizon == ur7e_envs.TASK_CLASSES["FoldTowel"][1] == env.spec.max_episode_steps
    obs, info = env.reset(seed=0)
    assert obs["state"].shape == (PROPRIO_DIM + u.task_feature_dim,) == (37,)
    assert u.control.timestep == pytest.approx(0.004) and u.control.substeps == 25
    assert u.model.nflex == 1 and u.model.flex_vertnum[0] == GRID * GRID
    for key in ("grasped", "corner_error", "mirror_error", "layering_ok", "towel_dragged"):
        assert key in info
    assert info["instruction"] == u.instruction


def test_reset_randomization(env):
    a, _ = env.reset(seed=1)
    va = env.unwrapped.vertices.copy()
    b, _ = env.reset(seed=1)
    np.testing.assert_array_equal(a["state"], b["state"])
    np.testing.assert_array_equal(va, env.unwrapped.vertices)
    c, info = env.reset(seed=2)
    assert not np.allclose(va, env.unwrapped.vertices)
    assert not np.allclose(a["state"][:3], c["state"][:3])
    # flat, square, in the workspace, c0 on the robot's right (-y) side of c1
    v = env.unwrapped.vertices
    assert np.all(np.abs(v[:, 2] - 0.005) < 1e-3)
    assert info["corner_error"] == pytest.approx(np.sqrt(2) * 0.28, abs=2e-3)
    assert v[C0, 1] < v[C1, 1]
    assert not info["grasped"] and not info["success"]


def test_grasp_attach_and_release(env):
    u = env.unwrapped
    env.reset(seed=0)
    c = u.controller
    mat = top_down_mat(u._tool_yaw)
    # too far: closing grasps nothing
    for _ in range(3):
        env.step(c.delta_action_to(c.tcp_pos, mat, 1.0))
    assert u.grasped_corner is None
    for _ in range(3):
        env.step(c.delta_action_to(c.tcp_pos, mat, -1.0))
    # move right onto corner c1 (a static corner) and close
    v = u.vertices[C1].copy()
    for _ in range(40):
        env.step(c.delta_action_to(v + (0.0, 0.0, 0.012), mat, -1.0))
    _, _, _, _, info = env.step(c.delta_action_to(v + (0.0, 0.0, 0.012), mat, 1.0))
    assert u.grasped_corner == C1 and info["grasped"] and not info["grasped_c0"]
    # the corner follows the hand (the anchor is rewritten at activation)
    for _ in range(5):
        env.step(c.delta_action_to(c.tcp_pos + (0.0, 0.0, 0.02), mat, 1.0))
    offset = c.tcp_pos - u.vertices[C1]
    assert u.vertices[C1, 2] > 0.05 and np.linalg.norm(offset) < 0.03
    _, _, _, _, info = env.step(c.delta_action_to(c.tcp_pos, mat, -1.0))
    assert u.grasped_corner is None and not info["grasped"]


def test_success_and_flags_on_constructed_states(env):
    u = env.unwrapped
    env.reset(seed=3)
    flat = u.vertices.copy()
    s = u._evaluate()
    assert not s.success and not s.flags["layering_ok"] and not s.flags["towel_dragged"]
    assert s.flags["mirror_error"] == pytest.approx(u._e_flat, rel=0.02)
    # ideal fold, released and at rest: success
    u.set_vertices(_folded(u))
    s = u._evaluate()
    assert s.success and s.progress > 0.95
    assert (
        s.flags["corner_error"] < 1e-3 and s.flags["mirror_error"] < 1e-3 and s.flags["layering_ok"]
    )
    # the same fold while still holding the corner is not a success
    u._attach(C0)
    s = u._evaluate()
    assert s.flags["grasped"] and not s.success
    u._release()
    # corner 3 cm off: not a success
    bad = _folded(u)
    bad[C0, :2] += (0.03, 0.0)
    u.set_vertices(bad)
    s = u._evaluate()
    assert s.flags["corner_error"] > 0.02 and not s.success
    # moving towel (not settled): not a success yet
    u.set_vertices(_folded(u))
    u.data.qvel[u._vert_dofs] = 0.2
    assert not u._evaluate().success
    # static half dragged 4 cm
    moved = flat.copy()
    moved[u._static, 0] += 0.04
    u.set_vertices(moved)
    s = u._evaluate()
    assert s.flags["towel_dragged"] and s.flags["static_shift"] > 0.03
    # the whole towel shifted 4 cm stays a flat towel for the expert, but counts as dragged
    u.set_vertices(flat + (0.04, 0.0, 0.0))
    s = u._evaluate()
    assert s.flags["towel_dragged"] and s.flags["flat_error"] < 1e-3


def test_expert_succeeds_with_rising_progress(env):
    for seed in range(5):
        ep = run_episode(env, seed)
        assert ep.success, seed
        assert not ep.sim_error
        assert ep.max_stall < 20 and ep.max_drop < 0.1
        assert ep.steps < env.unwrapped.horizon
        assert ep.progress[-1] - ep.progress[0] > 0.8


def test_zero_action_stalls(env):
    _, info = env.reset(seed=4)
    p = [info["progress"]]
    for _ in range(25):
        _, _, term, trunc, info = env.step(np.zeros(7))
        p.append(info["progress"])
        assert not term and not trunc
    assert max(p) - p[0] < 0.02
    assert not info["success"]


@pytest.mark.parametrize("mode", ["random", "zero"])
def test_expert_takeover_mid_episode(env, mode):
    u = env.unwrapped
    rng = np.random.default_rng(7)
    env.reset(seed=5)
    for _ in range(30):
        a = rng.uniform(-1, 1, 7) if mode == "random" else np.zeros(7)
        env.step(a)
    for _ in range(u.horizon - 30):
        _, _, term, trunc, info = env.step(u.expert_action())
        assert not info["sim_error"]
        if term:
            break
    assert info["success"]


def test_expert_recovers_from_dragged_static_corner(env):
    """A policy grasped c1, dragged it over the towel and let go: the expert flattens, then folds."""
    u = env.unwrapped
    c = u.controller
    env.reset(seed=6)
    mat = top_down_mat(u._tool_yaw)
    v = u.vertices[C1].copy()
    for _ in range(40):
        env.step(c.delta_action_to(v + (0.0, 0.0, 0.012), mat, -1.0))
    env.step(c.delta_action_to(v + (0.0, 0.0, 0.012), mat, 1.0))
    assert u.grasped_corner == C1
    for _ in range(10):  # drag it 12 cm towards the towel centre, low
        env.step(np.array([0.6, -0.6, 0.2, 0, 0, 0, 1.0]))
    _, _, _, _, info = env.step(np.array([0, 0, 0, 0, 0, 0, -1.0]))
    assert info["flat_error"] > 0.03
    for _ in range(150):
        _, _, term, _, info = env.step(u.expert_action())
        assert not info["sim_error"]
        if term:
            break
    assert info["success"]
