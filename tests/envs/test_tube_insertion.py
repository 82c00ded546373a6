"""TubeInsertion: expert, progress, success criterion, failure flags, reset randomization."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.base import PROPRIO_DIM  # noqa: E402
from ur7e_envs.control import ControlConfig  # noqa: E402
from ur7e_envs.evaluation import run_episode  # noqa: E402
from ur7e_envs.robot import ImpedanceGains  # noqa: E402
from ur7e_envs.tasks import tube_insertion as ti  # noqa: E402
from ur7e_envs.tasks.tube_insertion import TubeInsertionEnv  # noqa: E402

_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL,
             mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_CONTACTFULL,
             mujoco.mjtWarning.mjWARN_CNSTRFULL)


@pytest.fixture(scope="module")
def env():
    e = TubeInsertionEnv()
    yield e
    e.close()


def _step(env, action, n=1):
    for _ in range(n):
        obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float64))
    return obs, reward, terminated, truncated, info


def _seat_port_under_plug(env, depth: float, lateral: float = 0.0) -> None:
    """Move the port so the held plug's tip is ``depth`` below its top, ``lateral`` off axis."""
    g = env._geometry()
    ctr = g["ctr"]
    env.place_port(np.array([ctr[0] - lateral, ctr[1], g["tip"][2] + depth - ti.PORT_TOP]))
    mujoco.mj_forward(env.model, env.data)


def test_registered_horizon_and_dims():
    e = ur7e_envs.make("TubeInsertion")
    assert e.spec.max_episode_steps == TubeInsertionEnv.horizon == 120
    obs, info = e.reset(seed=0)
    assert obs["state"].shape == (PROPRIO_DIM + TubeInsertionEnv.task_feature_dim,)
    assert info["plug_held"] and not info["success"] and not info["plug_dropped"]
    for key in ("jammed", "tube_buckled", "insertion_depth", "lateral_error", "contact_force"):
        assert key in info
    assert isinstance(info["insertion_depth"], float) and isinstance(info["lateral_error"], float)
    e.close()


@pytest.mark.parametrize("seed", range(5))
def test_expert_succeeds_with_steady_progress(env, seed):
    stats = run_episode(env, seed)
    assert stats.success and not stats.sim_error
    assert stats.steps < 60
    assert stats.max_stall < 20  # progress rises by >= 0.02 in every 20-step window
    assert stats.max_drop < 0.1
    assert all(env.data.warning[w].number == 0 for w in _WARNINGS)


def test_progress_stalls_under_zero_action(env):
    _, info = env.reset(seed=3)
    p0 = info["progress"]
    progress = [_step(env, np.zeros(7))[4]["progress"] for _ in range(30)]
    assert max(progress) - p0 < 0.02 and abs(progress[-1] - p0) < 0.02
    assert env.plug_held  # a zero gripper command keeps holding the plug


def test_reset_randomization_and_determinism(env):
    a, _ = env.reset(seed=11)
    port_a = env._port_pos.copy()
    b, _ = env.reset(seed=11)
    np.testing.assert_array_equal(a["state"], b["state"])
    c, _ = env.reset(seed=12)
    assert np.linalg.norm(env._port_pos - port_a) > 1e-4
    assert not np.allclose(a["state"], c["state"])
    for seed in range(8):  # documented ranges
        _, info = env.reset(seed=seed)
        g = env._geometry()
        assert 0.42 <= env._port_pos[0] <= 0.56 and -0.10 <= env._port_pos[1] <= 0.06
        assert 0.08 - 0.01 <= g["lat"] <= 0.15 + 0.01
        assert 0.05 - 0.005 <= g["rel"][2] <= 0.10 + 0.005
        assert g["angle"] < math.radians(6.5) and info["plug_held"]
        assert not info["tube_buckled"]


def test_success_criterion_on_constructed_states(env):
    env.reset(seed=0)
    _seat_port_under_plug(env, depth=0.019)
    st = env._evaluate()
    assert st.success and st.progress == 1.0
    assert st.flags["insertion_depth"] == pytest.approx(0.019, abs=1e-4)
    env.reset(seed=0)
    _seat_port_under_plug(env, depth=0.010)  # half way in
    st = env._evaluate()
    assert not st.success and 0.5 < st.progress < 0.99
    env.reset(seed=0)
    _seat_port_under_plug(env, depth=0.019, lateral=0.002)  # deep but off axis
    assert not env._evaluate().success


def test_jammed_on_the_rim_and_progress_stalls(env):
    env.reset(seed=1)
    # port under the plug, the tip 2 mm above the top ring, 9.5 mm off axis (beyond the chamfer)
    g = env._geometry()
    env.place_port(np.array([g["ctr"][0] - 0.0095, g["ctr"][1], g["tip"][2] - 0.002 - ti.PORT_TOP]))
    mujoco.mj_forward(env.model, env.data)
    push = np.array([0.0, 0.0, -0.5, 0.0, 0.0, 0.0, 1.0])
    info = _step(env, push, 5)[4]
    progress = []
    for _ in range(10):
        info = _step(env, push)[4]
        progress.append(info["progress"])
        assert info["jammed"] and info["insertion_depth"] == 0.0 and not info["success"]
    assert info["contact_force"] > 1.0 and info["lateral_error"] > ti.CLEARANCE
    assert max(progress) - min(progress) < 0.02
    assert not info["unsafe"]  # the 20 N force cap holds


def test_release_drops_the_plug_and_expert_regrasps():
    env = TubeInsertionEnv(allow_release=True)  # the default keeps the hand closed on the plug
    env.reset(seed=2)
    for _ in range(12):  # the expert brings the plug over the port
        info = env.step(env.expert_action())[4]
    p_held = info["progress"]
    assert p_held > 0.3
    info = _step(env, [0, 0, 0, 0, 0, 0, -1.0], 3)[4]
    assert not info["plug_held"] and info["plug_dropped"]
    assert info["progress"] < p_held - 0.1  # a regression the operator sees
    g0 = env._geometry()["pos"]
    info = _step(env, [0, 0, 0.5, 0, 0, 0, -1.0], 5)[4]  # hand moves away, the plug stays
    assert np.linalg.norm(env._geometry()["pos"] - g0) < 0.002
    held_again, terminated = False, False
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(env.expert_action())
        held_again = held_again or info["plug_held"]
        if terminated or truncated:
            break
    assert held_again and terminated and info["success"]
    env.close()


def test_default_env_keeps_the_plug_in_hand(env):
    env.reset(seed=2)
    info = _step(env, [0, 0, 0, 0, 0, 0, -1.0], 3)[4]
    assert info["plug_held"] and not info["plug_dropped"]
    assert env.active_action_dims == (0, 1, 2, 5)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_expert_takes_over_after_random_actions(env, seed):
    rng = np.random.default_rng(100 + seed)
    env.reset(seed=seed)
    _step(env, rng.uniform(-1, 1, 7), 1)
    for _ in range(24):
        _, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 7))
        assert not info["sim_error"]
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(env.expert_action())
        if terminated or truncated:
            break
    assert info["success"] and not info["sim_error"]


def test_tube_buckled_flag(env):
    env.reset(seed=4)
    assert not env._evaluate().flags["tube_buckled"]
    adr = env._tube_qadr[4]
    half = math.radians(130.0) / 2
    env.data.qpos[adr: adr + 4] = (math.cos(half), 0.0, 0.0, math.sin(half))
    mujoco.mj_forward(env.model, env.data)
    assert env._evaluate().flags["tube_buckled"]


def test_unsafe_when_pressing_harder_than_the_cap():
    strong = ControlConfig(max_pos_error=0.06, gains=ImpedanceGains(stiffness=1500.0, force_cap=80.0))
    e = TubeInsertionEnv(control=strong)
    e.reset(seed=5)
    unsafe = False
    for _ in range(25):
        info = _step(e, [0, 0, -1.0, 0, 0, 0, 1.0])[4]
        unsafe = unsafe or info["unsafe"]
    assert unsafe and info["contact_force"] > ti.UNSAFE_FORCE
    e.close()


def test_tool_tilt_is_clamped(env):
    env.reset(seed=6)
    _step(env, [0, 0, 0, 1.0, 0.4, 0, 1.0], 25)
    z = env.controller.tcp_mat[:, 2]
    assert math.degrees(math.acos(-z[2])) < math.degrees(ti.MAX_TILT) + 2.0


class _BiasedExpertEnv(TubeInsertionEnv):
    """The expert believes the port is 6 mm off (a calibration error): it lands on the rim."""

    bias = np.array([0.006, 0.0, 0.0])

    def expert_action(self):
        true = self._port_pos.copy()
        self._port_pos = true + self.bias
        try:
            return super().expert_action()
        finally:
            self._port_pos = true


def test_spiral_search_finds_the_hole_from_a_biased_estimate():
    e = _BiasedExpertEnv()
    e.reset(seed=1)
    spiral, jammed = False, False
    for _ in range(110):
        _, _, terminated, truncated, info = e.step(e.expert_action())
        spiral = spiral or e._stall_steps >= 2
        jammed = jammed or info["jammed"]
        if terminated or truncated:
            break
    assert spiral and jammed  # stalled on the rim, searched
    assert info["success"] and not info["sim_error"]  # found the hole
    e.close()
