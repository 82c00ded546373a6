"""The simulated operator: when it takes over, how it acts, when it hands back."""

from __future__ import annotations

import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.evaluation import run_episode  # noqa: E402
from ur7e_envs.operator import (  # noqa: E402
    HUMAN,
    POLICY,
    InterventionInfoWrapper,
    OperatorConfig,
    OperatorPhase,
    OperatorWrapper,
    SimulatedOperator,
)


def _feed(op, progresses, unsafe=None):
    out = []
    for i, p in enumerate(progresses):
        out.append(op.observe(p, bool(unsafe and i in unsafe), False))
    return out


def test_stagnation_triggers_after_patience_plus_reaction_delay():
    op = SimulatedOperator(OperatorConfig(patience=5, reaction_delay=2))
    op.reset(seed=0)
    flags = _feed(op, [0.1] * 12)
    # first observation sets the reference; clock hits 5 at the 6th, then 2 steps of delay
    assert flags.index(True) == 5 + 2
    assert op.reason == "stagnation"


def test_steady_progress_is_never_taken_over():
    op = SimulatedOperator(OperatorConfig(patience=5, min_progress=0.02))
    op.reset(seed=0)
    assert not any(_feed(op, np.linspace(0, 1, 60) * 0.99))


def test_slow_progress_below_min_progress_counts_as_stagnation():
    op = SimulatedOperator(OperatorConfig(patience=5, min_progress=0.02, reaction_delay=0))
    op.reset(seed=0)
    assert any(_feed(op, np.arange(20) * 0.001))


def test_unsafe_and_regression_trigger_early():
    cfg = OperatorConfig(patience=50, reaction_delay=1)
    op = SimulatedOperator(cfg)
    op.reset(seed=0)
    flags = _feed(op, [0.1, 0.2, 0.3, 0.3, 0.3], unsafe={2})
    assert flags == [False, False, False, True, True] and op.reason == "unsafe"
    op.reset(seed=0)
    flags = _feed(op, [0.1, 0.3, 0.5, 0.3, 0.3, 0.3])
    assert flags[3] is False and flags[4] is True and op.reason == "regression"


def test_hand_back_after_recovery_and_max_takeover():
    cfg = OperatorConfig(patience=3, reaction_delay=0, recover_delta=0.2, min_takeover=2, max_takeover=10)
    op = SimulatedOperator(cfg)
    op.reset(seed=0)
    _feed(op, [0.2] * 4)
    assert op.intervening
    # progress recovers by 0.2 -> hand back (after at least min_takeover steps)
    assert _feed(op, [0.3, 0.45]) == [True, False]
    assert op.phase == OperatorPhase.WATCHING and op.helped
    # now repeat_patience applies; a takeover that never recovers ends at max_takeover
    op = SimulatedOperator(cfg)
    op.reset(seed=0)
    _feed(op, [0.2] * 4)
    flags = _feed(op, [0.2] * 12)
    assert flags[:9] == [True] * 9 and flags[9] is False


def test_operator_finishes_after_its_last_hand_back():
    cfg = OperatorConfig(patience=3, repeat_patience=3, reaction_delay=0, recover_delta=0.1, min_takeover=1,
                         max_takeover=5, max_handbacks=1)
    op = SimulatedOperator(cfg)
    op.reset(seed=0)
    _feed(op, [0.2] * 4)
    assert op.intervening and not op.finishing
    assert _feed(op, [0.35]) == [False] and op.handbacks == 1 and op.finishing
    _feed(op, [0.35] * 4)  # the policy stalls again: second takeover
    assert op.intervening and op.takeovers == 2
    # recovery and max_takeover no longer hand back: the operator keeps control until success
    assert all(_feed(op, [0.5, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7]))
    assert op.observe(1.0, False, True) is False and op.phase == OperatorPhase.WATCHING
    # max_handbacks=None: every takeover ends by the hand-back rule
    op = SimulatedOperator(dataclasses.replace(cfg, max_handbacks=None))
    op.reset(seed=0)
    _feed(op, [0.2] * 4 + [0.35] + [0.35] * 4)
    assert op.intervening and op.takeovers == 2
    assert _feed(op, [0.5]) == [False] and op.handbacks == 2 and not op.finishing


def test_repeat_patience_is_used_after_a_hand_back():
    cfg = OperatorConfig(patience=10, repeat_patience=3, reaction_delay=0, recover_delta=0.1,
                         min_takeover=1)
    op = SimulatedOperator(cfg)
    op.reset(seed=0)
    _feed(op, [0.0] * 11)
    assert op.intervening
    _feed(op, [0.2])
    assert not op.intervening
    flags = _feed(op, [0.2] * 5)
    assert flags.index(True) == 2  # clock reached 3 on the 3rd stalled observation


def test_spacemouse_model_noise_deadzone_clip_and_button():
    cfg = OperatorConfig(noise_std=0.0, dead_zone=0.05, max_deflection=0.8, speed_gain=(1.0, 1.0))
    op = SimulatedOperator(cfg)
    op.reset(seed=0)
    a = op.act([0.9, -0.03, 0.5, 2.0, 0, 0, 0.3])
    np.testing.assert_allclose(a, [0.8, 0.0, 0.5, 0.8, 0, 0, 1.0])
    assert op.act([0, 0, 0, 0, 0, 0, -0.2])[6] == -1.0
    noisy = SimulatedOperator(OperatorConfig(noise_std=0.1))
    noisy.reset(seed=3)
    x = np.stack([noisy.act(np.full(7, 0.5)) for _ in range(200)])
    assert 0.02 < x[:, :6].std() < 0.3
    again = SimulatedOperator(OperatorConfig(noise_std=0.1))
    again.reset(seed=3)
    np.testing.assert_array_equal(x, np.stack([again.act(np.full(7, 0.5)) for _ in range(200)]))


@pytest.mark.parametrize("field,value", [("patience", 0), ("reaction_delay", -1), ("speed_gain", (0.0, 1.0)),
                                         ("noise_correlation", 1.0), ("max_handbacks", -1)])
def test_invalid_config_raises(field, value):
    with pytest.raises(ValueError, match=field):
        OperatorConfig(**{field: value})


def test_wrapper_reports_tags_and_executes_operator_action():
    env = OperatorWrapper(ur7e_envs.make("Reach"), OperatorConfig(patience=5, reaction_delay=1))
    _, info = env.reset(seed=1)
    assert info["intervener"] == POLICY
    tags, executed_ok = [], True
    zero = np.zeros(7)
    for _ in range(20):
        _, _, term, trunc, info = env.step(zero)
        tags.append(int(info["intervener"]))
        np.testing.assert_array_equal(info["policy_action"], zero.astype(np.float32))
        if info["intervener"] == POLICY:
            executed_ok &= bool(np.all(info["executed_action"] == 0))
        else:
            executed_ok &= bool(np.any(info["executed_action"] != 0))
        if term or trunc:
            break
    assert tags[:6] == [POLICY] * 6 and HUMAN in tags
    assert executed_ok


def test_info_wrapper_never_intervenes():
    env = InterventionInfoWrapper(ur7e_envs.make("Reach"))
    env.reset(seed=0)
    for _ in range(30):
        _, _, term, trunc, info = env.step(np.zeros(7))
        assert info["intervener"] == POLICY
        if term or trunc:
            break


def test_operator_trajectory_is_seeded():
    def run(seed):
        env = OperatorWrapper(ur7e_envs.make("Reach"), OperatorConfig(patience=4, noise_std=0.2))
        env.reset(seed=seed)
        out = [env.step(np.zeros(7))[4]["executed_action"] for _ in range(25)]
        return np.stack(out)

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


@pytest.mark.parametrize("task", ur7e_envs.TASKS)
def test_expert_policy_is_never_taken_over(task):
    env = OperatorWrapper(ur7e_envs.make(task))
    for seed in (0, 1):
        ep = run_episode(env, seed, policy=lambda obs: env.unwrapped.expert_action())
        assert ep.interventions == 0, (task, seed)
        assert ep.success, (task, seed)


@pytest.mark.parametrize("task", ur7e_envs.TASKS)
def test_zero_action_policy_gets_rescued(task):
    env = OperatorWrapper(ur7e_envs.make(task))
    seeds = range(4)
    eps = [run_episode(env, s, policy=lambda obs: np.zeros(7)) for s in seeds]
    assert all(e.interventions > 0 for e in eps)
    assert sum(e.success for e in eps) >= 3, [(e.seed, e.success, e.final_progress) for e in eps]


@pytest.mark.parametrize("task", ur7e_envs.TASKS)
def test_uniform_random_policy_gets_rescued(task):
    """The default operator saves episodes of a policy acting uniformly at random (README
    table: >= 95% on 20 seeds per task, ``recipes/operator_eval.py --policy random``)."""
    env = OperatorWrapper(ur7e_envs.make(task))
    eps = []
    for seed in range(3):
        rng = np.random.default_rng([seed, 7919])
        eps.append(run_episode(env, seed, policy=lambda obs, rng=rng: rng.uniform(-1.0, 1.0, 7)))
    assert all(e.interventions > 0 for e in eps)
    assert all(e.success for e in eps), [(e.seed, e.success, e.final_progress) for e in eps]


def _feed_agentic(op, progresses, agentic):
    out = []
    for i, p in enumerate(progresses):
        op.agentic_active = i in agentic
        out.append(op.observe(p, False, False))
    return out


def test_pause_during_agentic_stops_the_stagnation_clock_for_one_chunk():
    base = OperatorConfig(patience=5, reaction_delay=0)
    chunk = set(range(2, 10))                                     # an 8-step chunk from the 3rd step
    plain = SimulatedOperator(base)
    plain.reset(seed=0)
    assert _feed_agentic(plain, [0.1] * 20, chunk).index(True) == 5    # the default: the clock runs anyway
    paused = SimulatedOperator(dataclasses.replace(base, pause_during_agentic=True))
    paused.reset(seed=0)
    assert _feed_agentic(paused, [0.1] * 20, chunk).index(True) == 5 + 8
    # the grace is per stall: back-to-back chunks pause the clock for agentic_grace steps only
    capped = SimulatedOperator(dataclasses.replace(base, pause_during_agentic=True, agentic_grace=3))
    capped.reset(seed=0)
    assert _feed_agentic(capped, [0.1] * 30, set(range(1, 30))).index(True) == 5 + 3
    # a progress rise restarts the grace with the clock
    fresh = SimulatedOperator(dataclasses.replace(base, pause_during_agentic=True, agentic_grace=3))
    fresh.reset(seed=0)
    progress = [0.1] * 4 + [0.2] * 30                              # rise at step 4
    assert _feed_agentic(fresh, progress, set(range(1, 34))).index(True) == 4 + 5 + 3
    with pytest.raises(ValueError, match="agentic_grace"):
        OperatorConfig(agentic_grace=-1)


def test_pause_during_agentic_never_delays_an_unsafe_takeover():
    op = SimulatedOperator(OperatorConfig(patience=50, reaction_delay=0, pause_during_agentic=True))
    op.reset(seed=0)
    flags = []
    for i in range(6):
        op.agentic_active = True
        flags.append(op.observe(0.1, i == 3, False))
    assert flags.index(True) == 3 and op.reason == "unsafe"


def test_wrapper_flag_holds_for_one_step():
    env = OperatorWrapper(ur7e_envs.make("PickEggplant"), OperatorConfig(pause_during_agentic=True))
    env.reset(seed=0)
    env.set_agentic_active(True)
    assert env.operator.agentic_active
    env.step(np.zeros(7))
    assert not env.operator.agentic_active
