"""Sim recovery trials: failure states restored from logged rollouts, chunk sources, rates."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import ur7e_envs

from uniintervene_trl.collectors.rollouts import RolloutConfig, collect_rollouts
from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig
from uniintervene_trl.modules.value import ProxyValue
from uniintervene_trl.recovery import score_episodes
from uniintervene_trl.recovery.evaluation import failure_states, recovery_rates, run_recovery_trials


@pytest.fixture(scope="module")
def reach(tmp_path_factory):
    d = tmp_path_factory.mktemp("reach")
    collect_rollouts("Reach", 3, str(d), config=RolloutConfig(max_episode_steps=30))
    ds = RolloutDataset(str(d), SplitConfig(method="permutation", fractions=(1.0, 0.0, 0.0)))
    torch.manual_seed(0)
    net = ProxyValue(ds.split("train")["observation"].shape[-1], hidden=(16,), latent_dim=8, output="sigmoid")
    return ds, score_episodes(net, ds, "train")


def test_failure_states_restore_the_logged_state(reach):
    ds, eps = reach
    env = ur7e_envs.make("Reach")
    states = failure_states(env, ds, eps, steps={0: [3, 10], 1: [5]}, horizon=6)
    assert [(s.episode_id, s.t) for s in states] == [(eps[0].episode_id, 3), (eps[0].episode_id, 10),
                                                     (eps[1].episode_id, 5)]
    base = env.unwrapped
    for s in states:
        ep = next(e for e in eps if e.episode_id == s.episode_id)
        base.set_state(s.snapshot)
        assert np.allclose(base.last_observation()["state"], ep.obs["observation"][s.t].numpy(), atol=1e-5)
        obs, *_ = base.step(ep.actions[s.t].numpy())  # the logged action leads to the logged next state
        assert np.allclose(obs["state"], ep.obs["observation"][s.t + 1].numpy(), atol=1e-5)
        assert np.array_equal(s.logged_actions, ep.actions[s.t:s.t + 6].numpy())


def test_trials_sources_and_rates(reach):
    ds, eps = reach
    env = ur7e_envs.make("Reach")
    states = failure_states(env, ds, eps, steps={0: [2], 1: [2], 2: [2]})
    calls = []

    def zeros(td):
        calls.append(td["observation"].shape)
        return np.zeros((8, 7))

    results = {name: run_recovery_trials(env, states, src, min_rise=0.05)
               for name, src in (("zero", "zero"), ("mine", zeros), ("expert", "expert"), ("logged", "logged"))}
    # a chunk source gets the current observation; zeros behaves like "zero"
    assert calls and calls[0] == (eps[0].obs["observation"].shape[-1],)
    assert [t.rise for t in results["mine"]] == pytest.approx([t.rise for t in results["zero"]], abs=1e-9)
    rates = recovery_rates(results)
    # early in Reach the expert closes distance fast; doing nothing (the arm settles on its target) less so
    assert rates["expert"]["rate"] == 1.0 and rates["zero"]["rate"] < 1.0
    assert rates["expert"]["rise"] > rates["zero"]["rise"]
    assert all(r["states"] == 3 for r in rates.values())
    # a trial stops once recovered, else after chunks x H steps
    assert all(t.steps <= 16 for ts in results.values() for t in ts)
    assert all(t.steps == 16 for t in results["zero"] if not t.recovered)


def test_hold_fallback_nan_chunk_counts_invalid(reach):
    ds, eps = reach
    env = ur7e_envs.make("Reach")
    states = failure_states(env, ds, eps, steps={0: [1]})
    (trial,) = run_recovery_trials(env, states, lambda td: np.full((8, 7), np.nan))
    assert trial.invalid_chunks == 2 and not trial.recovered


def test_receding_horizon_decodes_every_execute_steps_within_the_same_budget(reach):
    ds, eps = reach
    env = ur7e_envs.make("Reach")
    states = failure_states(env, ds, eps, steps={0: [2], 1: [2]})
    calls = []

    def zeros(td):
        calls.append(1)
        return np.zeros((8, 7))

    trials = run_recovery_trials(env, states, zeros, min_rise=10.0, execute=3)  # never recovers: the whole budget
    assert [t.steps for t in trials] == [16, 16] and [t.chunks for t in trials] == [6, 6]  # 3+3+3+3+3+1
    assert len(calls) == 12
    # the logged actions replayed in slices of 2 are the same actions as whole chunks
    whole = run_recovery_trials(env, states, "logged", min_rise=0.05)
    sliced = run_recovery_trials(env, states, "logged", min_rise=0.05, execute=2)
    assert [t.rise for t in sliced] == pytest.approx([t.rise for t in whole], abs=1e-9)
    with pytest.raises(ValueError, match="execute"):
        run_recovery_trials(env, states, "zero", execute=9)

    class Held:  # a source with reset(): called at each 8-step window's first decode
        resets = 0

        def reset(self):
            Held.resets += 1

        def __call__(self, td):
            return np.zeros((8, 7))

    run_recovery_trials(env, states[:1], Held(), min_rise=10.0, execute=3)
    assert Held.resets == 2  # windows [0, 8) and [8, 16): decodes at 0, 3, 6 | 9, 12, 15
