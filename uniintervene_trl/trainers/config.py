"""Configuration of a HIL training run (:class:`HILConfig`) and the registry of training methods (:data:`METHODS`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Literal

from ..data.replay import HUMAN
from ..objectives.sac import SACConfig

__all__ = ["COLLECTIONS", "Collection", "HILConfig", "METHODS", "MethodSpec", "register_method"]

Collection = Literal["sync", "async", "ray"]
#: how a run collects: in turns with the learner, in worker processes, or in Ray actors
COLLECTIONS: tuple[str, ...] = ("sync", "async", "ray")


@dataclass
class MethodSpec:
    """How a training method configures the env and the buffer.

    Args:
        operator: whether the simulated human takes over.
        route_to_demo: interveners whose transitions also go to the demo buffer.
        transforms: ``(trainer, training=True) -> list of extra env transforms`` (e.g. the agentic
            intervention; ``training=False``: for the evaluation env).
        agentic: the method runs an agentic intervention (its ``transforms`` build one from
            ``HILConfig.agentic``); the trainer then also evaluates the policy with it on.
    """

    operator: bool = True
    route_to_demo: tuple[int, ...] = (HUMAN,)
    transforms: Callable[..., list] | None = None
    agentic: bool = False


METHODS: dict[str, MethodSpec] = {
    "hil_serl": MethodSpec(operator=True, route_to_demo=(HUMAN,)),
    "rlpd": MethodSpec(operator=False, route_to_demo=()),
}


def register_method(name: str, spec: MethodSpec) -> None:
    """Add a training method (:mod:`~uniintervene_trl.trainers.methods` registers UniIntervene, its ablations and FA-RL)."""
    METHODS[name] = spec


@dataclass
class HILConfig:
    """Configuration of a HIL training run.

    Args:
        task: task name.
        method: key of :data:`METHODS`.
        obs_mode: observation mode.
        seed: run seed.
        total_steps: env steps of training.
        training_starts: env steps before the first update (HIL-SERL: 100).
        utd: learner steps per env step.
        buffer_capacity: capacity of each replay buffer.
        demo_fraction: share of each batch from the demo buffer (HIL-SERL 0.5).
        obs_scaling: ``"none"`` (raw observations, HIL-SERL) or ``"demos"``: a fixed
            ``(x - mean) / max(std, obs_scale_floor)`` of the demo states in front of the actor
            and critic heads (state mode; saved with the networks).
        obs_scale_floor: the smallest scale of ``obs_scaling="demos"`` (dims constant in the
            demos would otherwise blow up).
        human_to_online: human-takeover steps go to the online buffer as well as the demo
            buffer (HIL-SERL, ``train_rlpd.py``); ``False``: the demo buffer only, so online
            batches hold the policy's own steps.
        storage: ``"memory"`` or ``"disk"`` replay storage.
        demo_path: folder of demonstrations (``recipes/collect_demos.py``), or ``None``.
        eval_every: env steps between evaluations (0: only at the end).
        eval_episodes: episodes per evaluation.
        checkpoint_every: env steps between checkpoints (0: only at the end).
        log_every_episode: write per-episode scalars to the logger.
        logger: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.
        image_size: camera resolution (pixel modes).
        hidden: widths of the actor/critic heads.
        sac: SAC hyper-parameters.
        operator: ``OperatorConfig`` field overrides (dict).
        progress_shaping: weight of potential-based reward shaping with the task's privileged
            progress on the training envs (:class:`~ur7e_envs.wrappers.ProgressShapedReward`,
            ``gamma`` = ``sac.gamma``; the optimal policy unchanged); 0: the sparse success reward
            (HIL-SERL, the paper). A diagnostic: progress is not observable on a real robot.
        env_kwargs: task constructor arguments for training and evaluation envs (e.g.
            ``{"allow_release": False}`` for RAMInsertion: HIL-SERL's ``GripperCloseEnv``).
        num_threads: torch threads (1 is fastest for these small networks).
        progress_bar: show a tqdm bar.
        num_workers: collector processes. 1: a :class:`~torchrl.collectors.Collector` in
            this process, one episode per round (exactly resumable); more: a
            :class:`~torchrl.collectors.MultiSyncCollector` with one env per worker.
        worker_frames: env steps of each worker per round (``num_workers > 1``); the actor's
            weights reach the workers between rounds.
        agentic: :class:`~uniintervene_trl.trainers.methods.AgenticConfig` overrides of an
            agentic method (artifact paths, ``score``, ``threshold``, ``agent_to_demo``...).
        collection: ``"sync"`` (default: collection and learning take turns; with
            ``num_workers > 1`` a ``MultiSyncCollector``) or ``"async"``: a
            :class:`~torchrl.collectors.MultiAsyncCollector` whose ``num_workers`` processes keep
            stepping their envs while the learner updates in this process (HIL-SERL's actor /
            learner split); whole episodes come back one at a time and are stored as the
            synchronous path stores them, ``utd`` learner steps per stored env step.
            ``"ray"``: the same with :class:`~torchrl.collectors.distributed.RayCollector`, one
            remote ``Collector`` per worker as a Ray actor (``num_cpus=1`` each) on a local
            Ray cluster of ``num_workers`` CPUs, or on the cluster at ``ray_address``.
        sync_every: ``collection="async"`` / ``"ray"``: learner steps between weight pushes to
            the workers (TorchRL's ``update_policy_weights_``).
        ray_address: ``collection="ray"``: the address of a running Ray cluster (``None``: a
            local one started for the run and stopped at its end).
        human_device: a person is the operator instead of the simulated one, through this device
            (``"spacemouse"``, ``"gamepad"``, ``"keyboard"``, or ``"scripted"``: a recorded input
            sequence, ``human_script``); ``None`` (default): the simulated operator. Needs
            ``num_workers == 1`` and a method with an operator (:mod:`ur7e_envs.teleop`).
        human_script: the scripted device's JSON-lines input file (replayed in a loop).
        human_view: open the MuJoCo viewer with the overlay (the keyboard needs it).
        human_realtime: pace training steps at the control rate (10 Hz) for the person.
    """

    task: str = "PickEggplant"
    method: str = "hil_serl"
    obs_mode: str = "state"
    seed: int = 0
    total_steps: int = 30_000
    training_starts: int = 100
    utd: float = 1.0
    buffer_capacity: int = 200_000
    demo_fraction: float = 0.5
    human_to_online: bool = True
    obs_scaling: Literal["none", "demos"] = "none"
    obs_scale_floor: float = 0.05
    storage: str = "memory"
    demo_path: str | None = None
    eval_every: int = 0
    eval_episodes: int = 20
    checkpoint_every: int = 5_000
    log_every_episode: bool = True
    logger: str = "csv"
    image_size: int = 128
    hidden: tuple[int, ...] = (256, 256)
    sac: SACConfig = field(default_factory=SACConfig)
    operator: dict = field(default_factory=dict)
    env_kwargs: dict = field(default_factory=dict)
    progress_shaping: float = 0.0
    num_threads: int = 1
    progress_bar: bool = True
    num_workers: int = 1
    worker_frames: int = 50
    agentic: dict = field(default_factory=dict)
    collection: Collection = "sync"
    sync_every: int = 100
    ray_address: str | None = None
    human_device: str | None = None
    human_script: str | None = None
    human_view: bool = True
    human_realtime: bool = True

    def __post_init__(self):
        if self.progress_shaping < 0:
            raise ValueError(f"progress_shaping must be >= 0, got {self.progress_shaping}")
        if self.num_workers < 1:
            raise ValueError(f"HILConfig.num_workers must be >= 1, got {self.num_workers}")
        if self.collection not in COLLECTIONS:
            raise ValueError(f"HILConfig.collection must be one of {COLLECTIONS}, got {self.collection!r}")
        if self.sync_every < 1:
            raise ValueError(f"HILConfig.sync_every must be >= 1, got {self.sync_every}")
        if self.human_device is not None and self.collection != "sync":
            raise ValueError("HILConfig.human_device needs collection='sync' (the person's env lives in this process)")
        if self.human_device is not None:
            from ur7e_envs.teleop import DEVICES

            if self.human_device not in DEVICES:
                raise ValueError(f"HILConfig.human_device must be one of {', '.join(DEVICES)}, got {self.human_device!r}")
            if self.num_workers != 1:
                raise ValueError("HILConfig.human_device needs num_workers=1 (one person drives one env)")
            if self.human_device == "scripted" and not self.human_script:
                raise ValueError("HILConfig.human_device='scripted' needs human_script (a JSON-lines input file)")
            if self.human_device == "keyboard" and not self.human_view:
                raise ValueError("HILConfig.human_device='keyboard' reads the viewer's keys: it needs human_view=True")
        elif self.human_script is not None:
            raise ValueError("HILConfig.human_script is given without human_device='scripted'")
        if self.obs_scaling not in ("none", "demos"):
            raise ValueError(f"HILConfig.obs_scaling must be 'none' or 'demos', got {self.obs_scaling!r}")
        if self.obs_scaling == "demos" and not self.demo_path:
            raise ValueError("HILConfig.obs_scaling='demos' needs demo_path")
        if self.obs_scale_floor <= 0:
            raise ValueError(f"HILConfig.obs_scale_floor must be > 0, got {self.obs_scale_floor}")
        if self.worker_frames < 1:
            raise ValueError(f"HILConfig.worker_frames must be >= 1, got {self.worker_frames}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> HILConfig:
        d = dict(d)
        d["sac"] = SACConfig(**d.get("sac", {}))
        d["hidden"] = tuple(d.get("hidden", (256, 256)))
        return cls(**d)
