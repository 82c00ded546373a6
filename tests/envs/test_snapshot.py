"""Simulator snapshots: ``env.unwrapped.get_state()`` / ``set_state()`` replay a trajectory exactly."""

from __future__ import annotations

import copy
import os
import pickle

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.snapshot import _DERIVED_FIELDS, capture, restore  # noqa: E402
from ur7e_envs.tasks.reach import ReachEnv  # noqa: E402
from ur7e_envs.tasks.tube_insertion import TubeInsertionEnv  # noqa: E402

ALL_TASKS = (*ur7e_envs.TASKS, "Reach")
NOISE = 0.1


def noisy_expert(env, rng: np.random.Generator) -> np.ndarray:
    a = env.unwrapped.expert_action() + NOISE * rng.normal(size=7)
    return np.clip(a, -1.0, 1.0)


def rollout(env, actions) -> list[tuple]:
    out = []
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append(({k: v.copy() for k, v in obs.items()}, reward, terminated, truncated, dict(info)))
    return out


def assert_same_trajectory(a: list[tuple], b: list[tuple]) -> None:
    assert len(a) == len(b)
    for t, ((o1, r1, te1, tr1, i1), (o2, r2, te2, tr2, i2)) in enumerate(zip(a, b, strict=True)):
        assert o1.keys() == o2.keys()
        for k in o1:
            assert np.array_equal(o1[k], o2[k]), f"step {t}: obs[{k!r}] differs by {np.abs(o1[k] - o2[k]).max()}"
        assert (r1, te1, tr1) == (r2, te2, tr2), f"step {t}: reward / done flags differ"
        assert i1.keys() == i2.keys()
        for k in i1:  # progress, success, unsafe, sim_error and every task flag, exactly
            assert i1[k] == i2[k] and type(i1[k]) is type(i2[k]), f"step {t}: info[{k!r}] {i1[k]!r} != {i2[k]!r}"


def assert_tree_equal(a, b, path="state") -> None:
    """Exact equality of nested dicts / sequences / arrays / scalars."""
    assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_tree_equal(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_tree_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), path
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def assert_plain(x, path="state") -> None:
    """Only dicts, lists, tuples, numpy arrays / scalars and Python scalars."""
    if isinstance(x, dict):
        for k, v in x.items():
            assert isinstance(k, str), path
            assert_plain(v, f"{path}[{k!r}]")
    elif isinstance(x, list | tuple):
        for i, v in enumerate(x):
            assert_plain(v, f"{path}[{i}]")
    else:
        assert isinstance(x, np.ndarray | np.generic | int | float | bool | str | type(None)), (path, type(x))


_PLAIN = (np.ndarray, np.generic, int, float, bool, str, tuple, type(None))


def plain_attrs(obj) -> dict:
    """Copies of an object's plain attributes (scratch buffers ``_tmp*`` excluded)."""
    return {k: copy.deepcopy(v) for k, v in vars(obj).items() if isinstance(v, _PLAIN) and not k.startswith("_tmp")}


def model_arrays(model) -> dict:
    return {k: np.array(getattr(model, k)) for k in dir(model)
            if not k.startswith("_") and isinstance(getattr(model, k, None), np.ndarray)}


def contacts(data) -> dict:
    """The contact list and constraint forces (arena data, not restorable by copying arrays)."""
    n = data.ncon
    return {"ncon": n, "geom": data.contact.geom[:n].copy(), "pos": data.contact.pos[:n].copy(),
            "efc_address": data.contact.efc_address[:n].copy(), "efc_force": data.efc_force.copy()}


def derived(data) -> dict:
    """Kinematics, velocities, forces and sensors as the last step left them."""
    return {k: np.array(getattr(data, k)) for k in _DERIVED_FIELDS if hasattr(data, k)}


def run_to_snapshot(task: str, seed: int = 0, steps: int = 15):
    env = ur7e_envs.make(task, obs_mode="state")
    env.reset(seed=seed)
    rng = np.random.default_rng(seed + 100)
    for _ in range(steps):
        env.step(noisy_expert(env, rng))
    return env, rng


@pytest.mark.parametrize("task", ALL_TASKS)
def test_restore_replays_the_trajectory_exactly(task):
    env, rng = run_to_snapshot(task)
    u = env.unwrapped
    snap = capture(env)
    assert_plain(snap)
    assert snap["task"] == task and snap["obs_mode"] == "state" and snap["steps"] == 15
    assert snap["last_substep"] is not None  # taken after a step: contacts are recomputed
    frozen = copy.deepcopy(snap)
    # everything the restored env must match, as it was at the snapshot
    attrs, ctrl_attrs, model = plain_attrs(u), plain_attrs(u.controller), model_arrays(u.model)
    cons, der = contacts(u.data), derived(u.data)
    status = copy.deepcopy(u.status)
    expert = u.expert_action()

    actions = [noisy_expert(env, rng) for _ in range(1)]
    traj_a = rollout(env, actions)
    for _ in range(24):  # the expert closes the loop on the evolving state
        actions.append(noisy_expert(env, rng))
        traj_a += rollout(env, actions[-1:])
    assert_tree_equal(snap, frozen)  # stepping the env does not touch the snapshot

    restore(env, snap)
    assert np.array_equal(u.expert_action(), expert)
    traj_b = rollout(env, actions)
    assert_same_trajectory(traj_a, traj_b)
    restore(env, snap)  # the same snapshot twice: the same trajectory twice
    assert_same_trajectory(traj_a, rollout(env, actions))
    assert_tree_equal(snap, frozen)

    # into a fresh env reset with another seed (and stepped), through a pickle round trip
    other = ur7e_envs.make(task, obs_mode="state")
    other.reset(seed=7)
    other.step(other.action_space.sample())
    restore(other, pickle.loads(pickle.dumps(snap)))
    uo = other.unwrapped
    assert_tree_equal(plain_attrs(uo), attrs, "task attributes")
    assert_tree_equal(plain_attrs(uo.controller), ctrl_attrs, "controller attributes")
    assert_tree_equal(model_arrays(uo.model), model, "model")
    assert_tree_equal(contacts(uo.data), cons, "contacts")
    assert_tree_equal(derived(uo.data), der, "derived data")
    assert uo.status == status
    assert np.array_equal(uo.expert_action(), expert)
    assert_same_trajectory(traj_a, rollout(other, actions))


@pytest.mark.parametrize("task", ["PickEggplant", "FoldTowel"])
def test_snapshot_right_after_reset(task):
    env = ur7e_envs.make(task)
    obs0, _ = env.reset(seed=4)
    snap = capture(env)
    assert snap["last_substep"] is None
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, 7) for _ in range(10)]
    traj = rollout(env, actions)
    other = ur7e_envs.make(task)  # never reset
    restore(other, snap)
    assert np.array_equal(other.unwrapped._last_obs["state"], obs0["state"])
    assert_same_trajectory(traj, rollout(other, actions))


def test_mutating_the_snapshot_or_env_after_restore_is_isolated():
    env, rng = run_to_snapshot("WipeWhiteboard", seed=1)
    u = env.unwrapped
    snap = u.get_state()
    actions = [noisy_expert(env, rng) for _ in range(10)]
    traj = rollout(env, actions)
    u.set_state(snap)
    frozen = copy.deepcopy(snap)

    def scribble(x):
        if isinstance(x, dict):
            for v in x.values():
                scribble(v)
        elif isinstance(x, np.ndarray) and x.size and x.dtype.kind in "fiub":
            x[...] = 1
    scribble(snap)  # the restored env holds copies, not views of the snapshot
    assert_same_trajectory(traj, rollout(env, actions))
    u._cleared[:] = True  # and a mutated env does not write into the snapshot
    u.set_state(frozen)
    assert not u._cleared.all()
    assert_same_trajectory(traj, rollout(env, actions))


def test_grasp_in_progress_survives_restore():
    # PickEggplant: a friction grasp (gripper commanded closed, both pads on the eggplant)
    env = ur7e_envs.make("PickEggplant")
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(80):
        _, _, _, _, info = env.step(u.expert_action())
        if info["grasped"] and info["lift"] > 0.04:
            break
    assert info["grasped"] and u.gripper_closed_command and u._was_lifted
    snap = capture(env)
    actions = [u.expert_action()]
    traj = rollout(env, actions)
    for _ in range(14):
        actions.append(u.expert_action())
        traj += rollout(env, actions[-1:])
    other = ur7e_envs.make("PickEggplant")
    other.reset(seed=5)
    restore(other, snap)
    assert other.unwrapped.gripper_closed_command and other.unwrapped.is_grasped() and other.unwrapped._was_lifted
    assert_same_trajectory(traj, rollout(other, actions))

    # FoldTowel: a corner held by an equality the expert switched on (anchor rewritten in eq_data)
    env = ur7e_envs.make("FoldTowel")
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(60):
        env.step(u.expert_action())
        if u.grasped_corner is not None:
            break
    for _ in range(5):
        env.step(u.expert_action())
    corner = u.grasped_corner
    assert corner is not None
    snap = capture(env)
    actions = [u.expert_action()]
    traj = rollout(env, actions)
    for _ in range(14):
        actions.append(u.expert_action())
        traj += rollout(env, actions[-1:])
    other = ur7e_envs.make("FoldTowel")
    other.reset(seed=3)
    restore(other, snap)
    uo = other.unwrapped
    assert uo.grasped_corner == corner
    e = uo._grasp_eq[corner]
    assert np.array_equal(uo.model.eq_data[e], snap["model"]["eq_data"][e])
    assert_same_trajectory(traj, rollout(other, actions))


def test_restore_at_the_ram_latch_step():
    # the latch switches welds, gravity compensation and the latch geoms, then refreshes the
    # kinematics (mj_kinematics) after the physics: the snapshot keeps that refreshed data
    env = ur7e_envs.make("RAMInsertion")
    env.reset(seed=0)
    u = env.unwrapped
    for _ in range(60):
        _, _, _, _, info = env.step(u.expert_action())
        if info["latched"]:
            break
    assert info["latched"] and u.eq_is_active("seat") and not u.eq_is_active("grasp")
    snap, der, cons = capture(env), derived(u.data), contacts(u.data)
    actions = [u.expert_action()]
    traj = rollout(env, actions)
    for _ in range(4):
        actions.append(u.expert_action())
        traj += rollout(env, actions[-1:])
    other = ur7e_envs.make("RAMInsertion")
    other.reset(seed=1)
    restore(other, snap)
    uo = other.unwrapped
    assert uo.latched and uo.eq_is_active("seat") and uo.model.body_gravcomp[uo._ram_bid] == 0.0
    assert_tree_equal(derived(uo.data), der, "derived data")
    assert_tree_equal(contacts(uo.data), cons, "contacts")
    assert np.array_equal(uo.expert_action(), actions[0])
    assert_same_trajectory(traj, rollout(other, actions))


def test_wiped_markers_survive_restore_with_pixels():
    env = ur7e_envs.make("WipeWhiteboard", obs_mode="state+pixels", image_size=32)
    env.reset(seed=2)
    u = env.unwrapped
    for _ in range(120):
        _, _, _, _, info = env.step(u.expert_action())
        if info["cleared_fraction"] > 0.1:
            break
    assert info["cleared_fraction"] > 0.1 and info["eraser_held"]
    snap = capture(env)
    cleared = u._cleared.copy()
    actions = [u.expert_action()]
    traj = rollout(env, actions)
    for _ in range(7):
        actions.append(u.expert_action())
        traj += rollout(env, actions[-1:])
    other = ur7e_envs.make("WipeWhiteboard", obs_mode="state+pixels", image_size=32)
    other.reset(seed=9)
    restore(other, snap)
    uo = other.unwrapped
    assert np.array_equal(uo._cleared, cleared) and uo.cleared_fraction == snap["task_state"]["_cleared"].mean()
    assert np.array_equal(uo.model.geom_rgba[uo._marker_gids, 3] == 0.0, cleared)  # wiped ones invisible
    assert_same_trajectory(traj, rollout(other, actions))  # pixels included
    env.close()
    other.close()


def test_time_limit_and_order_enforcing_wrappers():
    env = ur7e_envs.make("Reach")
    env.reset(seed=0)
    for _ in range(45):
        env.step(np.zeros(7))
    snap = capture(env)
    assert snap["wrappers"]["time_limit_elapsed_steps"] == 45
    other = ur7e_envs.make("Reach")  # never reset: OrderEnforcing would refuse step()
    restore(other, snap)
    assert [other.step(np.zeros(7))[3] for _ in range(5)] == [False] * 4 + [True]
    # a bare get_state() dict: the task env's step counter sets the TimeLimit
    restore(other, env.unwrapped.get_state())
    assert [other.step(np.zeros(7))[3] for _ in range(5)] == [False] * 4 + [True]


def test_mismatched_snapshot_raises():
    env, _ = run_to_snapshot("PickEggplant", steps=2)
    snap = env.unwrapped.get_state()
    reach = ur7e_envs.make("Reach").unwrapped
    with pytest.raises(ValueError, match=r"task 'PickEggplant' \(this env: 'Reach'\)") as err:
        reach.set_state(snap)
    assert "nq=" in str(err.value) and "nmocap=" in str(err.value)  # model sizes named too

    reach.reset(seed=0)
    reach_snap = reach.get_state()
    with pytest.raises(ValueError, match=r"obs_mode 'state' \(this env: 'pixels'\)"):
        ReachEnv(obs_mode="pixels").set_state(reach_snap)
    tube_snap = ur7e_envs.make("TubeInsertion").unwrapped
    tube_snap.reset(seed=0)
    with pytest.raises(ValueError, match="allow_release=False"):
        TubeInsertionEnv(allow_release=True).set_state(tube_snap.get_state())
    with pytest.raises(ValueError, match="not a get_state"):
        reach.set_state({"physics": np.zeros(3)})
    with pytest.raises(RuntimeError, match="reset"):
        ReachEnv().get_state()
