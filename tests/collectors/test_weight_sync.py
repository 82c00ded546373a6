"""The weight push to collector workers stops with a clear error when a worker is dead (never a hang)."""

from __future__ import annotations

import os
import signal
import time

import pytest

from uniintervene_trl.collectors.weight_sync import CollectorWorkerDied, WorkerWatchingWeightSync
from uniintervene_trl.objectives import SACConfig
from uniintervene_trl.trainers import HILConfig, HILTrainer


@pytest.mark.parametrize("collection", ["sync", "async"])
def test_a_weight_push_to_a_killed_worker_raises_naming_it(tmp_path, collection):
    cfg = HILConfig(total_steps=100, checkpoint_every=0, collection=collection, num_workers=2, task="Reach",
                    training_starts=50, eval_episodes=1, buffer_capacity=2000, worker_frames=10,
                    sac=SACConfig(batch_size=16), progress_bar=False)
    trainer = HILTrainer(cfg, str(tmp_path / "run"))
    try:
        collector = trainer.collector
        scheme = collector._weight_sync_schemes["policy"]
        assert isinstance(scheme, WorkerWatchingWeightSync)
        collector.update_policy_weights_()  # both alive: acknowledged
        os.kill(collector.procs[1].pid, signal.SIGKILL)
        collector.procs[1].join(timeout=10)
        start = time.monotonic()
        with pytest.raises(CollectorWorkerDied, match=r"collector worker 1 \(pid \d+\) died"):
            collector.update_policy_weights_()
        assert time.monotonic() - start < 30
    finally:
        trainer.close()


def test_the_scheme_pickles_without_the_process_handles():
    import pickle

    scheme = WorkerWatchingWeightSync(poll_s=0.2)
    scheme.watch([object()])
    clone = pickle.loads(pickle.dumps(scheme))
    assert clone._procs == () and clone.poll_s == 0.2 and clone.sync
