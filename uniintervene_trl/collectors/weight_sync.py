"""A weight push to collector workers that notices a dead worker instead of waiting for it forever."""

from __future__ import annotations

import queue
from collections.abc import Sequence

from torchrl.weight_update import SharedMemWeightSyncScheme

__all__ = ["CollectorWorkerDied", "WorkerWatchingWeightSync"]


class CollectorWorkerDied(RuntimeError):
    """A collector worker process exited while the trainer waited on it."""


class WorkerWatchingWeightSync(SharedMemWeightSyncScheme):
    """TorchRL's shared-memory weight sync whose acknowledgement wait watches the worker processes.

    ``MultiSyncCollector`` / ``MultiAsyncCollector.update_policy_weights_()`` writes the new
    weights into shared memory and waits for every worker to acknowledge them. In torchrl
    0.14.1 that wait has no timeout: a worker killed (OOM, ``kill -9``) before it acknowledges
    blocks the trainer for ever. This scheme polls the acknowledgement every ``poll_s`` seconds
    and raises :class:`CollectorWorkerDied`, naming the worker and its exit code, once the
    worker's process is gone. :meth:`watch` hands it the collector's processes after the
    collector has started them (they are not pickled to the workers).

    Args:
        poll_s: how often the acknowledgement wait checks the workers (seconds).

    Examples:
        >>> from uniintervene_trl.collectors.weight_sync import WorkerWatchingWeightSync
        >>> scheme = WorkerWatchingWeightSync()
        >>> scheme.sync
        True
    """

    def __init__(self, poll_s: float = 0.5):
        super().__init__(sync=True)
        self.poll_s = poll_s
        self._procs: Sequence = ()

    def watch(self, procs: Sequence) -> None:
        """Watch these worker processes (``collector.procs``, in worker order) during the wait."""
        self._procs = tuple(procs)

    def __getstate__(self):
        state = super().__getstate__()
        state["_procs"] = ()  # process handles stay in the trainer
        return state

    def _wait_for_ack(self, worker_ids: int | list[int] | None = None, timeout: float | None = None) -> None:
        if not self._ack_queues:
            return
        if worker_ids is None:
            workers = list(self._ack_queues)
        elif isinstance(worker_ids, int):
            workers = [worker_ids]
        else:
            workers = list(worker_ids)
        for w in workers:
            if w not in self._ack_queues:
                raise ValueError(f"worker {w} is not registered with the weight sync (have {sorted(self._ack_queues)})")
            waited = 0.0
            while True:
                try:
                    self._ack_queues[w].get(timeout=self.poll_s)
                    break
                except queue.Empty:
                    waited += self.poll_s
                    proc = self._procs[w] if w < len(self._procs) else None
                    if proc is not None and not proc.is_alive():
                        raise CollectorWorkerDied(
                            f"collector worker {w} (pid {proc.pid}) died (exit code {proc.exitcode}) before it took "
                            "the new policy weights; the run stops here, its last checkpoint is intact") from None
                    if timeout is not None and waited >= timeout:
                        raise TimeoutError(f"collector worker {w} did not take the new weights within {timeout} s") from None
