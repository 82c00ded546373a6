"""The training collectors: each path's collector, the worker tag, dead workers named."""

from __future__ import annotations

import functools
from types import SimpleNamespace

import pytest
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import RandomPolicy, check_env_specs

from uniintervene_trl.collectors.weight_sync import CollectorWorkerDied
from uniintervene_trl.collectors.workers import (
    WORKER_KEY,
    WorkerTag,
    collector_worker_deaths,
    make_training_collector,
    shutdown_collector,
)
from uniintervene_trl.envs import make_env


def test_worker_tag_stamps_every_step_and_keeps_the_specs():
    env = TransformedEnv(make_env("Reach"), WorkerTag(2))
    check_env_specs(env)
    steps = env.rollout(5)
    assert (steps[WORKER_KEY] == 2).all() and (steps["next", WORKER_KEY] == 2).all()


def test_one_sync_env_yields_whole_episodes():
    env_fn = functools.partial(make_env, "Reach")
    collector = make_training_collector("sync", [env_fn], RandomPolicy(env_fn().action_spec), worker_frames=50)
    try:
        for episode, _ in zip(collector, range(2)):
            done = episode["next", "done"].reshape(-1)
            assert done[-1] and not done[:-1].any()  # exactly one episode, complete
    finally:
        shutdown_collector(collector)


def test_bad_paths_are_named():
    env_fn = functools.partial(make_env, "Reach")
    with pytest.raises(ValueError, match="'sync', 'async' or 'ray', got 'threads'"):
        make_training_collector("threads", [env_fn], RandomPolicy(env_fn().action_spec), worker_frames=50)
    with pytest.raises(ValueError, match="at least one env"):
        make_training_collector("sync", [], RandomPolicy(env_fn().action_spec), worker_frames=50)


@pytest.mark.parametrize("error", [RuntimeError("worker 1 (exit code -9) failed"),
                                   ValueError("Cannot close a process while it is still running.")])
def test_a_dead_async_worker_becomes_collector_worker_died_whichever_error_torchrl_raises(error):
    """TorchRL's faulty-process check raises RuntimeError, or ValueError when a terminated sibling is slow to exit."""
    procs = [SimpleNamespace(exitcode=None, pid=11), SimpleNamespace(exitcode=-9, pid=12)]
    collector = SimpleNamespace(procs=procs)
    note = "at 120 env steps; the run stops here and its latest checkpoint (100 env steps) is intact"
    with pytest.raises(CollectorWorkerDied, match=r"worker 1 \(pid 12, exit code -9\) died \(.*\) at 120 env steps.*"
                                                  r"checkpoint \(100 env steps"):
        with collector_worker_deaths(collector, "async", lambda: note):
            raise error
    procs[1].exitcode = None  # nobody died: the error is not ours to rename
    with pytest.raises(type(error)):
        with collector_worker_deaths(collector, "async", lambda: note):
            raise error
    with pytest.raises(type(error)):  # the sync path watches nothing
        with collector_worker_deaths(collector, "sync", lambda: note):
            raise error
