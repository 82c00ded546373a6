"""The failure look-ahead labels of FA-RL and the tasks' failure flag (sim replay)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import ur7e_envs
from tensordict import TensorDict

from uniintervene_trl.data import RolloutDataset
from uniintervene_trl.data.failure_events import (
    FailureEvents,
    failure_lookahead_labels,
    failure_onsets,
    label_failure_events,
    replay_failure_flags,
)


def test_lookahead_labels_known_answer():
    f = np.zeros(100, dtype=bool)
    f[50:60] = True   # one event starting at 50, lasting 10 steps
    f[90] = True      # a second event at 90
    assert failure_onsets(f).tolist() == [50, 90]
    labels = failure_lookahead_labels(f, horizon=40)
    expected = np.zeros(100, dtype=bool)
    expected[11:51] = True   # steps 11..50 see the onset at 50 within their next 40 actions
    expected[51:91] = True   # steps 51..90 see the onset at 90
    np.testing.assert_array_equal(labels, expected)
    # an event ongoing at reset does not start at step 0
    g = np.zeros(10, dtype=bool)
    g[:3] = True
    assert not failure_lookahead_labels(g, horizon=5, initial=True).any()
    assert failure_lookahead_labels(g, horizon=5).tolist()[:2] == [True, False]
    with pytest.raises(ValueError):
        failure_lookahead_labels(g, horizon=0)


def _scripted_drop(env, seed: int, max_steps: int = 200):
    """Run PickEggplant's expert until the eggplant is lifted 4 cm, then open the gripper."""
    base = env.unwrapped
    obs, info = base.reset(seed=seed)
    states, actions, infos = [obs["state"]], [], []
    lifted_at = None
    for t in range(max_steps):
        a = np.asarray(base.expert_action(), dtype=np.float32)
        if lifted_at is None and info.get("grasped") and info.get("lift", 0.0) >= 0.04:
            lifted_at = t
        if lifted_at is not None:
            a = np.zeros(7, dtype=np.float32)
            a[6] = -1.0  # open: the eggplant falls
        obs, _, _, _, info = base.step(a)
        actions.append(a)
        infos.append(info)
        states.append(obs["state"])
        if lifted_at is not None and t > lifted_at + 15:
            break
    return np.stack(states), np.stack(actions), infos, lifted_at


def test_failure_flag_on_scripted_drop_and_replay():
    env = ur7e_envs.make("PickEggplant")
    try:
        states, actions, infos, lifted_at = _scripted_drop(env, seed=3)
        assert lifted_at is not None, "the expert did not lift the eggplant"
        failure = np.array([i["failure"] for i in infos])
        assert not failure[:lifted_at].any()
        assert failure[lifted_at:].any()
        assert all(i["failure"] == (i["eggplant_dropped"] or i["distractor_displaced"]) for i in infos)
        # the replay from the seed and the logged actions reads the same flags
        T = actions.shape[0]
        ep = TensorDict({"observation": torch.as_tensor(states[:-1]), "action": torch.as_tensor(actions)}, [T])
        flags, initial = replay_failure_flags(env, ep, seed=3)
        np.testing.assert_array_equal(flags, failure)
        assert not initial
        # a log that does not match the seed drifts
        ep.set("observation", ep.get("observation") + 0.01)
        assert replay_failure_flags(env, ep, seed=3) is None
    finally:
        env.close()


def test_failure_in_tensordict_info():
    from uniintervene_trl.envs import make_env

    td = make_env("Reach").rollout(3)
    assert td["next", "failure"].shape == (3, 1) and td["next", "failure"].dtype == torch.bool
    assert not td["next", "failure"].any()  # Reach has no failure events


def test_label_failure_events_dataset(tmp_path):
    from uniintervene_trl.collectors import RolloutConfig, collect_rollouts

    collect_rollouts("Reach", 3, str(tmp_path), config=RolloutConfig(max_episode_steps=12))
    ds = RolloutDataset(str(tmp_path))
    ev = label_failure_events(ds)
    s = ev.summary()
    assert s["episodes"] == 3 and s["drifted"] == 0 and s["positive_rate"] == 0.0
    td = ev.annotate(ds, 0)
    assert td["failure_label"].shape == (td.shape[0], 1)
    # save / load round trip keyed by identity (here on a reordered dataset)
    keys = [f"ep{i}" for i in range(len(ds))]
    ev.failure[1] = np.arange(ev.failure[1].size) % 3 == 0
    ev.drifted.append(2)
    del ev.failure[2], ev.labels[2]
    ev.save(str(tmp_path / "labels.npz"), keys)
    back = FailureEvents.load(str(tmp_path / "labels.npz"), keys[::-1])
    assert sorted(back.labels) == [1, 2] and back.drifted == [0]
    np.testing.assert_array_equal(back.failure[1], ev.failure[1])
    np.testing.assert_array_equal(back.labels[2], ev.labels[0])


if __name__ == "__main__":
    pytest.main([__file__, "--capture", "no", "--exitfirst"])
