"""The training collectors of :class:`~uniintervene_trl.trainers.HILTrainer`: one env, several in sync, async, on Ray.

:func:`make_training_collector` builds the TorchRL collector of a ``collection`` path from one env
constructor per worker; :class:`WorkerTag` stamps each worker's index on its steps (the async and
Ray paths yield whole episodes of whichever worker finished one); :func:`collector_worker_deaths`
turns a dead worker into :class:`~uniintervene_trl.collectors.weight_sync.CollectorWorkerDied`
naming the worker and what the run can resume from; :func:`shutdown_collector` closes a collector
and its weight-sync schemes.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.collectors.distributed import RayCollector
from torchrl.data import Unbounded
from torchrl.envs import EnvBase, Transform

from .._utils import ray_init_kwargs
from .weight_sync import CollectorWorkerDied, WorkerWatchingWeightSync

__all__ = ["WORKER_KEY", "Collection", "TrainingCollector", "WorkerTag", "make_training_collector",
           "collector_worker_deaths", "shutdown_collector"]

#: the key of :class:`WorkerTag` (not stored: the episode log keeps the transition keys only)
WORKER_KEY = "collector_worker"

#: how a HIL run collects (``HILConfig.collection``)
Collection = Literal["sync", "async", "ray"]

TrainingCollector = Collector | MultiSyncCollector | MultiAsyncCollector | RayCollector

_UNBOUNDED_FRAMES = 2**62  # a collector's total_frames for a run that stops by its own step count


class WorkerTag(Transform):
    """Stamps a collector worker's index on every step, so the trainer knows whose episode it got.

    Args:
        worker: the worker's index.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from uniintervene_trl.envs import make_env
        >>> env = TransformedEnv(make_env("Reach"), WorkerTag(3))
        >>> int(env.reset()[WORKER_KEY])
        3
    """

    def __init__(self, worker: int):
        super().__init__(in_keys=[], out_keys=[WORKER_KEY])
        self.worker = int(worker)

    def _tag(self, td: TensorDictBase) -> TensorDictBase:
        return td.set(WORKER_KEY, torch.full((*td.batch_size, 1), self.worker, dtype=torch.int64, device=td.device))

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._tag(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._tag(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec[WORKER_KEY] = Unbounded(shape=(*observation_spec.shape, 1), dtype=torch.int64,
                                                 device=observation_spec.device)
        return observation_spec


def make_training_collector(collection: Collection, env_fns: Sequence[Callable[[], EnvBase]],
                            policy: TensorDictModuleBase, *, worker_frames: int,
                            ray_address: str | None = None) -> TrainingCollector:
    """The collector of one ``collection`` path over one env per entry of ``env_fns``.

    * ``"sync"`` with one env: a :class:`~torchrl.collectors.Collector` yielding one complete
      episode per iteration (``trajs_per_batch=1``);
    * ``"sync"`` with several: a :class:`~torchrl.collectors.MultiSyncCollector` yielding
      ``[num_workers, worker_frames]`` steps per round (episodes cross rounds);
    * ``"async"``: a :class:`~torchrl.collectors.MultiAsyncCollector` yielding whole episodes of
      whichever worker finished one (the envs must carry :class:`WorkerTag`);
    * ``"ray"``: a :class:`~torchrl.collectors.distributed.RayCollector`, one remote collector per
      env (``num_cpus=1``), episodes first-ready first-served, started from ``policy``'s weights.

    The process-based paths push weights with :class:`WorkerWatchingWeightSync` (a dead worker
    raises instead of blocking the push).

    Args:
        collection: the path.
        env_fns: picklable env constructors, one per worker.
        policy: the acting policy.
        worker_frames: steps per worker per batch of the multi-worker paths.
        ray_address: the Ray cluster (``None``: a local one of ``len(env_fns)`` CPUs).

    Examples:
        >>> import functools
        >>> from torchrl.envs.utils import RandomPolicy
        >>> from uniintervene_trl.envs import make_env
        >>> env_fn = functools.partial(make_env, "Reach")
        >>> collector = make_training_collector("sync", [env_fn], RandomPolicy(env_fn().action_spec),
        ...                                     worker_frames=50)
        >>> bool(next(iter(collector))["next", "done"][-1])
        True
        >>> shutdown_collector(collector)
    """
    if collection not in ("sync", "async", "ray"):
        raise ValueError(f"collection must be 'sync', 'async' or 'ray', got {collection!r}")
    if not env_fns:
        raise ValueError("make_training_collector needs at least one env constructor")
    if collection == "ray":
        collector = RayCollector(list(env_fns), policy, frames_per_batch=worker_frames,
                                 total_frames=_UNBOUNDED_FRAMES,  # RayCollector stops at once on -1
                                 trajs_per_batch=1, collector_kwargs={"traj_format": "cat"}, sync=False,
                                 remote_configs={"num_cpus": 1},
                                 ray_init_config=ray_init_kwargs(ray_address, len(env_fns)))
        collector.update_policy_weights_()  # the actors start from this policy's weights
        return collector
    if collection == "async":
        collector = MultiAsyncCollector(list(env_fns), policy, frames_per_batch=worker_frames, total_frames=-1,
                                        trajs_per_batch=1, traj_format="cat",
                                        weight_sync_schemes={"policy": (sync := WorkerWatchingWeightSync())})
    elif len(env_fns) == 1:
        return Collector(env_fns[0](), policy, frames_per_batch=1, total_frames=-1, trajs_per_batch=1,
                         traj_format="cat")
    else:
        collector = MultiSyncCollector(list(env_fns), policy, frames_per_batch=len(env_fns) * worker_frames,
                                       total_frames=-1, cat_results="stack",
                                       weight_sync_schemes={"policy": (sync := WorkerWatchingWeightSync())})
    sync.watch(collector.procs)
    return collector


@contextlib.contextmanager
def collector_worker_deaths(collector: TrainingCollector | None, collection: Collection, stop_note: Callable[[], str],
                            ray_actors: Sequence = ()) -> Iterator[None]:
    """A dead collector worker inside the block becomes :class:`CollectorWorkerDied` naming the worker.

    * ``"async"``: TorchRL's ``MultiAsyncCollector`` finds the dead worker, terminates the others
      and raises a ``RuntimeError``; on a loaded machine a terminated sibling may still be running
      0.1 s later and its ``Process.close()`` raises ``ValueError`` instead. Either way the error
      names the dead worker's index, pid and exit code; with no worker dead it is raised as it was.
    * ``"ray"``: Ray raises ``RayActorError`` (with the actor's id) from ``ray.get`` on the dead
      actor's task; a weight push to it fails in torch.distributed's transport instead (a
      ``RuntimeError``), and then each of ``ray_actors`` is pinged (10 s each) to find the dead
      one; with all alive the error is raised as it was.
    * ``"sync"``: nothing to watch (its weight push raises :class:`CollectorWorkerDied` itself).

    Args:
        collector: the collector (its ``procs`` on the async path).
        collection: its path.
        stop_note: called once a worker is found dead; its text ends the message (e.g. ``"at 120
            env steps; the run stops here ..."``).
        ray_actors: the Ray path's remote collectors, in worker order (a ``RayCollector``
            forgets them when it shuts down).

    Examples:
        >>> from types import SimpleNamespace
        >>> procs = [SimpleNamespace(exitcode=None, pid=11), SimpleNamespace(exitcode=-9, pid=12)]
        >>> with collector_worker_deaths(SimpleNamespace(procs=procs), "async", lambda: "at 120 env steps"):
        ...     raise RuntimeError("a worker failed")
        Traceback (most recent call last):
        ...
        uniintervene_trl.collectors.weight_sync.CollectorWorkerDied: collector worker 1 (pid 12, exit code -9) died (RuntimeError: a worker failed) at 120 env steps
    """
    if collection == "async":
        with _async_worker_deaths(collector, stop_note):
            yield
    elif collection == "ray":
        with _ray_worker_deaths(ray_actors, stop_note):
            yield
    else:
        yield


@contextlib.contextmanager
def _async_worker_deaths(collector, stop_note: Callable[[], str]) -> Iterator[None]:
    try:
        yield
    except (RuntimeError, ValueError) as e:
        if isinstance(e, CollectorWorkerDied):
            raise
        dead = []
        for w, proc in enumerate(getattr(collector, "procs", None) or []):
            with contextlib.suppress(ValueError):  # a closed process: not the one that died
                if proc.exitcode not in (None, 0):
                    dead.append(f"worker {w} (pid {proc.pid}, exit code {proc.exitcode})")
        if not dead:
            raise
        raise CollectorWorkerDied(f"collector {', '.join(dead)} died ({type(e).__name__}: {str(e).splitlines()[0]}) "
                                  f"{stop_note()}") from e


@contextlib.contextmanager
def _ray_worker_deaths(ray_actors: Sequence, stop_note: Callable[[], str]) -> Iterator[None]:
    import ray
    from ray.exceptions import RayActorError

    try:
        yield
    except (RayActorError, RuntimeError) as e:
        if isinstance(e, CollectorWorkerDied):
            raise
        ids = [a._actor_id.hex() for a in ray_actors]
        if isinstance(e, RayActorError):
            dead = ids.index(e.actor_id) if e.actor_id in ids else None
        else:
            dead = None
            for w, actor in enumerate(ray_actors):
                try:
                    ray.get(actor.__ray_ready__.remote(), timeout=10)
                except Exception:  # noqa: BLE001 -- dead, gone or not answering: that is the one
                    dead = w
                    break
            if dead is None:
                raise
        worker = f"collector worker {dead}" if dead is not None else "a collector worker"
        raise CollectorWorkerDied(f"the Ray actor of {worker} died ({type(e).__name__}: {str(e).splitlines()[0]}) "
                                  f"{stop_note()}") from e


def shutdown_collector(collector: TrainingCollector) -> None:
    """Shut ``collector`` down, its weight-sync schemes too.

    torchrl 0.14.1: ``MultiSyncCollector.shutdown`` leaves its weight-sync schemes open, and their
    ``__del__`` at interpreter exit starts a queue thread and hangs the process.
    """
    collector.shutdown()
    for scheme in (getattr(collector, "_weight_sync_schemes", None) or {}).values():
        scheme.shutdown()
