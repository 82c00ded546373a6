"""HIL-SERL training loop on TorchRL: collector, intervention-tagged replay, SAC, eval, checkpoints.

:class:`HILTrainer` is what ``recipes/train_hil.py`` runs and what a user can drive from
their own loop (``trainer.train()``, or ``trainer.collect_episode()`` +
``trainer.learn(n)`` + ``trainer.evaluate()``).

Collection uses a TorchRL :class:`~torchrl.collectors.Collector` that yields one complete
episode at a time (``trajs_per_batch=1``); the learner then runs ``utd * episode_length``
HIL-SERL learner steps. Episode ``k`` is reset with a seed derived from (run seed, k)
(:class:`~ur7e_envs.wrappers.EpisodeSeeding`), and checkpoints are taken between episodes,
so a run resumed from a checkpoint reproduces the uninterrupted run exactly (same RNG
streams, same buffers, same episodes).

With ``num_workers > 1`` a :class:`~torchrl.collectors.MultiSyncCollector` runs one env per
worker process. Each round yields ``worker_frames`` steps of every worker; the trainer cuts
them into episodes (worker ``w`` runs episode indices ``w, w + N, ...``, so no seed repeats),
stores the completed ones exactly as above, runs ``utd`` learner steps per stored
transition and then syncs the actor's weights to the workers (``update_policy_weights_``),
as HIL-SERL's actor process pulls the learner's weights. Such a run resumes from its
checkpoints (episodes still in flight are dropped, new episodes get unused seeds) but is not
bit-identical to an uninterrupted one: the workers' sampling noise is not checkpointed.

Per episode the trainer logs return, success, length, human steps, agentic steps and the
running intervention rate (IR = human steps / all steps), and writes the episode to the run's
episode log (the prior-rollouts dataset, :mod:`uniintervene_trl.data.episodes`).

Methods are a registry (:data:`METHODS`): ``hil_serl`` (simulated human takeovers, routed
to the demo buffer) and ``rlpd`` (demos + online RL, no human). Later methods register
extra env transforms (e.g. the agentic intervention) the same way.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.record.loggers import get_logger
from tqdm.auto import tqdm

from .._keys import EVAL_SEED_BASE, obs_keys
from .._utils import atomic_dir
from ..data.episodes import EpisodeLog, select_transition_keys
from ..data.nstep import nstep_transitions
from ..data.replay import AGENT, HUMAN, InterventionReplayBuffer, tag_transitions
from ..envs import make_env
from ..modules.sac import make_sac_modules
from ..objectives.sac import SACConfig, SACLearner

__all__ = ["HILConfig", "MethodSpec", "METHODS", "register_method", "HILTrainer", "evaluate_policy",
           "CheckpointError", "load_actor", "load_learner", "active_action_dims"]

logger = logging.getLogger(__name__)


@dataclass
class MethodSpec:
    """How a training method configures the env and the buffer.

    Args:
        operator: whether the simulated human takes over.
        route_to_demo: interveners whose transitions also go to the demo buffer.
        transforms: ``(trainer) -> list of extra env transforms`` (e.g. agentic intervention).
    """

    operator: bool = True
    route_to_demo: tuple[int, ...] = (HUMAN,)
    transforms: Callable[[Any], list] | None = None


METHODS: dict[str, MethodSpec] = {
    "hil_serl": MethodSpec(operator=True, route_to_demo=(HUMAN,)),
    "rlpd": MethodSpec(operator=False, route_to_demo=()),
}


def register_method(name: str, spec: MethodSpec) -> None:
    """Add a training method (later issues: FA-RL, UniIntervene and their ablations)."""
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
        env_kwargs: task constructor arguments for training and evaluation envs (e.g.
            ``{"allow_release": False}`` for RAMInsertion: HIL-SERL's ``GripperCloseEnv``).
        num_threads: torch threads (1 is fastest for these small networks).
        progress_bar: show a tqdm bar.
        num_workers: collector processes. 1: a :class:`~torchrl.collectors.Collector` in
            this process, one episode per round (exactly resumable); more: a
            :class:`~torchrl.collectors.MultiSyncCollector` with one env per worker.
        worker_frames: env steps of each worker per round (``num_workers > 1``); the actor's
            weights reach the workers between rounds.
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
    num_threads: int = 1
    progress_bar: bool = True
    num_workers: int = 1
    worker_frames: int = 50

    def __post_init__(self):
        if self.num_workers < 1:
            raise ValueError(f"HILConfig.num_workers must be >= 1, got {self.num_workers}")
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


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete or corrupt."""


def evaluate_policy(actor, task: str, obs_mode: str = "state", episodes: int = 20, seed_offset: int = EVAL_SEED_BASE,
                    image_size: int = 128, deterministic: bool = True, env_kwargs: dict | None = None
                    ) -> dict[str, float]:
    """Success rate of a policy over ``episodes`` held-out seeds, without any takeover.

    Seeds ``seed_offset + i`` (default :data:`~uniintervene_trl._keys.EVAL_SEED_BASE`) are never
    used for training (training seeds are hashed from the run seed and episode index). The actor acts deterministically (its mode) by default.

    Returns:
        ``success_rate``, ``mean_length``, ``episodes``, and the privileged task progress of the
        failed episodes (``failed_max_progress``: mean of each episode's best progress;
        ``failed_final_progress``: mean progress at the last step; ``None`` if none failed), which
        tells a near miss from a policy that never starts the task.
    """
    env = make_env(task, obs_mode, image_size=image_size, operator=False, **(env_kwargs or {}))
    successes, lengths, best, final = [], [], [], []
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    try:
        for i in range(episodes):
            env.set_seed(seed_offset + i)
            with torch.no_grad(), set_exploration_type(exploration):
                td = env.rollout(10_000, actor, break_when_any_done=True)
            successes.append(bool(td["next", "success"].any()))
            lengths.append(td.shape[-1])
            progress = td["next", "progress"].reshape(-1)
            if not successes[-1]:
                best.append(float(progress.max()))
                final.append(float(progress[-1]))
    finally:
        env.close()
    return {"success_rate": float(np.mean(successes)), "mean_length": float(np.mean(lengths)),
            "episodes": episodes,
            "failed_max_progress": float(np.mean(best)) if best else None,
            "failed_final_progress": float(np.mean(final)) if final else None}


class HILTrainer:
    """Composable HIL-SERL trainer.

    Args:
        config: the run configuration.
        run_dir: output folder (config, logs, episodes, checkpoints, results).
        resume: continue the run found in ``run_dir`` from its latest checkpoint.

    Examples:
        >>> import tempfile
        >>> cfg = HILConfig(task="Reach", total_steps=60, training_starts=20, checkpoint_every=0,
        ...                 progress_bar=False, hidden=(32, 32), sac=SACConfig(batch_size=16))
        >>> trainer = HILTrainer(cfg, tempfile.mkdtemp())
        >>> summary = trainer.train()
        >>> summary["env_steps"] >= 60
        True
    """

    def __init__(self, config: HILConfig, run_dir: str, resume: bool = False):
        if config.method not in METHODS:
            raise ValueError(f"unknown method {config.method!r}; known: {', '.join(METHODS)}")
        self.config = cfg = config
        self.method = METHODS[cfg.method]
        self.run_dir = run_dir
        if not resume and os.path.exists(os.path.join(run_dir, "config.json")):
            raise FileExistsError(
                f"{run_dir!r} already holds a run; resume it (resume=True / --resume) or choose another folder "
                "(nothing was changed)"
            )
        os.makedirs(run_dir, exist_ok=True)
        torch.set_num_threads(cfg.num_threads)
        self.obs_keys = obs_keys(cfg.obs_mode)
        self.ckpt_dir = os.path.join(run_dir, "checkpoints", "latest")
        state = self._read_checkpoint() if resume else None
        if not resume:
            torch.manual_seed(cfg.seed)
            np.random.seed(cfg.seed)
            random.seed(cfg.seed)
        # counters
        self.env_steps = 0
        self.episodes = 0
        self.next_episode_index = 0  # the first episode index no env has used yet
        self.human_steps = 0
        self.agent_steps = 0
        self.history: list[dict] = []
        self.evals: list[dict] = []
        # env (used for specs) and networks
        probe = make_env(cfg.task, cfg.obs_mode, image_size=cfg.image_size)
        self.action_spec = probe.action_spec
        self.state_dim = probe.observation_spec["observation"].shape[-1]
        probe.close()
        self.active_action_dims = active_action_dims(cfg.task, cfg.env_kwargs)
        demos = load_demos(cfg.demo_path, self.obs_keys) if cfg.demo_path and state is None else None
        if cfg.obs_scaling == "none":
            scaling = None
        elif demos is not None:
            obs = demos["observation"].float()
            scaling = (obs.mean(0), obs.std(0).clamp_min(cfg.obs_scale_floor))
        else:  # resumed: the checkpoint holds the values
            scaling = (torch.zeros(self.state_dim), torch.ones(self.state_dim))
        self.actor, critic = make_sac_modules(self.action_spec, self.state_dim, cfg.obs_mode, hidden=cfg.hidden,
                                              image_size=cfg.image_size, obs_scaling=scaling)
        pixel_keys = tuple(k for k in self.obs_keys if k.startswith("pixels"))
        self.learner = SACLearner(self.actor, critic, cfg.sac, pixel_keys=pixel_keys,
                                  active_action_dim=len(self.active_action_dims))
        self.buffer = InterventionReplayBuffer(
            capacity=cfg.buffer_capacity, batch_size=cfg.sac.batch_size, demo_fraction=cfg.demo_fraction,
            storage=cfg.storage, scratch_dir=os.path.join(run_dir, "replay") if cfg.storage == "disk" else None,
            route_to_demo=self.method.route_to_demo,
            demo_only=() if cfg.human_to_online else tuple(w for w in self.method.route_to_demo if w == HUMAN),
        )
        self.episode_log = EpisodeLog(run_dir, self.obs_keys)
        if state is not None:
            self._restore(state)
        else:
            if demos is not None:
                self.buffer.add_demos(self._nstep(demos))
            with open(os.path.join(run_dir, "config.json"), "w") as f:
                json.dump(cfg.to_dict(), f, indent=2)
        self.logger = get_logger(cfg.logger, logger_name=run_dir, experiment_name="logs")
        self._collector: Collector | MultiSyncCollector | None = None
        self._partial: list[list[TensorDictBase]] = []  # per worker: steps of its episode in flight
        self._worker_episode: list[int] = []  # per worker: index of its episode in flight
        self._ready: list[TensorDictBase] = []  # stored episodes collect_episode has not returned yet
        # restored once the collector exists: nothing drawn while building it may shift the streams
        self._pending_rng = state["rng"] if state is not None else None

    # ---------------------------------------------------------------- collection
    def _train_env_fn(self, first_episode: int, stride: int = 1) -> Callable[[], Any]:
        """A picklable constructor of a training env running episodes ``first, first + stride, ...``."""
        from ur7e_envs.operator import OperatorConfig

        op = OperatorConfig(**self.config.operator) if self.method.operator else False
        extra = self.method.transforms(self) if self.method.transforms else []
        return functools.partial(make_env, self.config.task, self.config.obs_mode, image_size=self.config.image_size,
                                 operator=op, episode_seeding=(self.config.seed, first_episode, stride),
                                 transforms=extra, **self.config.env_kwargs)

    @property
    def collector(self) -> Collector | MultiSyncCollector:
        if self._collector is None:
            rng = _get_rng()
            n = self.config.num_workers
            if n == 1:
                self._collector = Collector(self._train_env_fn(self.next_episode_index)(), self.actor, frames_per_batch=1, total_frames=-1,
                                            trajs_per_batch=1, traj_format="cat")
            else:
                first = self.next_episode_index
                self._collector = MultiSyncCollector(
                    [self._train_env_fn(first + w, n) for w in range(n)], self.actor,
                    frames_per_batch=n * self.config.worker_frames, total_frames=-1, cat_results="stack")
                self._partial = [[] for _ in range(n)]
                self._worker_episode = [first + w for w in range(n)]
                self.next_episode_index = first + n
            self._iter = iter(self._collector)
            self._set_rng(self._pending_rng if self._pending_rng is not None else rng)
            self._pending_rng = None
        return self._collector

    def collect_episode(self) -> TensorDictBase:
        """Run one training episode; store it in the buffer and the episode log; return it.

        With ``num_workers > 1``, runs collection rounds until an episode completes (every
        episode completed in a round is stored) and returns the oldest completed one.
        """
        while not self._ready:
            self._ready.extend(self.collect_episodes())
        return self._ready.pop(0)

    def collect_episodes(self) -> list[TensorDictBase]:
        """One collection round: store and return the episodes it completed.

        A single worker completes exactly one episode per round; with ``num_workers > 1`` a
        round is ``worker_frames`` steps of every worker and may complete none or several.
        """
        _ = self.collector
        if self.config.num_workers == 1:
            index = self.next_episode_index
            self.next_episode_index += 1
            episodes = [self._store_episode(next(self._iter).reshape(-1), index)]
        else:
            episodes = []
            batch = next(self._iter)  # [num_workers, worker_frames]
            for w in range(self.config.num_workers):
                seg = batch[w]
                ends = seg["next", "done"].reshape(-1).nonzero().reshape(-1).tolist()
                start = 0
                for end in ends:
                    steps = torch.cat([*self._partial[w], seg[start:end + 1]])
                    self._partial[w] = []
                    episodes.append(self._store_episode(steps, self._worker_episode[w]))
                    self._worker_episode[w] += self.config.num_workers
                    start = end + 1
                if start < seg.shape[0]:
                    self._partial[w].append(seg[start:])
            self.next_episode_index = max(self._worker_episode) + 1
        return episodes

    def _store_episode(self, batch: TensorDictBase, index: int) -> TensorDictBase:
        """Tag, store (buffers, episode log) and account one complete episode."""
        batch = tag_transitions(batch)
        episode = select_transition_keys(batch, self.obs_keys)
        self.buffer.extend(self._nstep(episode))
        n = episode.shape[0]
        who = episode["intervener"].reshape(-1)
        human, agent = int((who == HUMAN).sum()), int((who == AGENT).sum())
        success = bool(episode["next", "success"].any())
        ret = float(episode["next", "reward"].sum())
        self.env_steps += n
        self.human_steps += human
        self.agent_steps += agent
        meta = {"episode": self.episodes, "task": self.config.task, "obs_mode": self.config.obs_mode,
                "instruction": _instruction(self.config.task), "success": success, "return": ret,
                "human_steps": human, "agent_steps": agent, "env_step": self.env_steps,
                "episode_index": index, "seed": _episode_seed(self.config.seed, index)}
        self.episode_log.append(episode, meta)
        row = {"episode": self.episodes, "env_step": self.env_steps, "return": ret, "success": float(success),
               "length": n, "human_steps": human, "agent_steps": agent,
               "running_ir": self.human_steps / max(self.env_steps, 1)}
        self.history.append(row)
        if self.config.log_every_episode:
            self.logger.log_metrics({f"train/{k}": v for k, v in row.items() if k != "episode"}, step=self.env_steps)
        self.episodes += 1
        return episode

    def _nstep(self, transitions: TensorDictBase) -> TensorDictBase:
        """``transitions`` (whole episodes in time order) as ``sac.n_step``-step transitions."""
        n, gamma = self.config.sac.n_step, self.config.sac.gamma
        if n == 1:
            return transitions
        done = transitions["next", "done"].reshape(-1)
        ends = [*done.nonzero().reshape(-1).tolist()]
        if not ends or ends[-1] != done.shape[0] - 1:
            ends.append(done.shape[0] - 1)  # an unterminated tail is cut like an episode end
        starts = [0, *(e + 1 for e in ends[:-1])]
        return torch.cat([nstep_transitions(transitions[a:b + 1], n, gamma) for a, b in zip(starts, ends)])

    # ------------------------------------------------------------------ learning
    def learn(self, num_updates: int) -> dict[str, float]:
        """Run learner steps (no-op before ``training_starts`` env steps)."""
        metrics: dict[str, float] = {}
        if self.env_steps < self.config.training_starts or len(self.buffer) == 0:
            return metrics
        for _ in range(num_updates):
            metrics = self.learner.update(self.buffer.sample)
        return metrics

    def evaluate(self, episodes: int | None = None) -> dict[str, float]:
        """SR of the deterministic actor on held-out seeds, no takeovers."""
        res = evaluate_policy(self.actor, self.config.task, self.config.obs_mode,
                              episodes or self.config.eval_episodes, image_size=self.config.image_size,
                              env_kwargs=self.config.env_kwargs)
        res["env_step"] = self.env_steps
        self.evals.append(res)
        self.logger.log_metrics({"eval/success_rate": res["success_rate"]}, step=self.env_steps)
        return res

    def train(self) -> dict:
        """Train to ``total_steps`` env steps; checkpoint, evaluate, return the summary."""
        cfg = self.config
        bar = tqdm(total=cfg.total_steps, initial=min(self.env_steps, cfg.total_steps), disable=not cfg.progress_bar,
                   desc=f"{cfg.method}:{cfg.task}")
        next_ckpt = _next_multiple(self.env_steps, cfg.checkpoint_every)
        next_eval = _next_multiple(self.env_steps, cfg.eval_every)
        try:
            while self.env_steps < cfg.total_steps:
                steps = sum(ep.shape[0] for ep in self.collect_episodes())
                metrics = self.learn(int(round(cfg.utd * steps)))
                if metrics:
                    self.logger.log_metrics({f"loss/{k}": v for k, v in metrics.items()}, step=self.env_steps)
                if metrics and cfg.num_workers > 1:
                    self.collector.update_policy_weights_()  # the workers act with the new actor
                bar.update(min(steps, cfg.total_steps - bar.n))
                bar.set_postfix(ir=f"{self.human_steps / max(self.env_steps, 1):.2f}",
                                sr=f"{np.mean([h['success'] for h in self.history[-20:]] or [0.0]):.2f}")
                if cfg.eval_every and self.env_steps >= next_eval and self.env_steps < cfg.total_steps:
                    self.evaluate()
                    next_eval = _next_multiple(self.env_steps, cfg.eval_every)
                if cfg.checkpoint_every and self.env_steps >= next_ckpt:
                    self.save_checkpoint()
                    next_ckpt = _next_multiple(self.env_steps, cfg.checkpoint_every)
        finally:
            bar.close()
            self.close()
        self.save_checkpoint()
        final = self.evaluate()
        summary = self.summary(final)
        with open(os.path.join(self.run_dir, "results.json"), "w") as f:
            json.dump(summary, f, indent=2)
        return summary

    def summary(self, final_eval: dict | None = None) -> dict:
        n = len(self.history)
        thirds = [self.history[i * n // 3:(i + 1) * n // 3] for i in range(3)] if n >= 3 else [self.history] * 3
        ir = [sum(h["human_steps"] for h in t) / max(sum(h["length"] for h in t), 1) for t in thirds]
        return {"task": self.config.task, "method": self.config.method, "seed": self.config.seed,
                "env_steps": self.env_steps, "episodes": self.episodes, "human_steps": self.human_steps,
                "agent_steps": self.agent_steps, "ir": self.human_steps / max(self.env_steps, 1),
                "ir_thirds": ir, "train_success": float(np.mean([h["success"] for h in self.history])) if n else 0.0,
                "final_eval": final_eval, "evals": self.evals}

    def close(self) -> None:
        if self._collector is not None:
            collector, self._collector = self._collector, None
            collector.shutdown()
            # torchrl 0.14.1: MultiSyncCollector.shutdown leaves its weight-sync schemes open, and
            # their __del__ at interpreter exit starts a queue thread and hangs the process
            for scheme in (getattr(collector, "_weight_sync_schemes", None) or {}).values():
                scheme.shutdown()
            self._partial, self._worker_episode = [], []

    # --------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        return {
            "learner": self.learner.state_dict(),
            "optim": {k: o.state_dict() for k, o in self.learner.optimizers().items()},
            "counters": {"env_steps": self.env_steps, "episodes": self.episodes, "human_steps": self.human_steps,
                         "agent_steps": self.agent_steps, "num_updates": self.learner.num_updates,
                         "next_episode_index": self.next_episode_index},
            "history": json.dumps(self.history),
            "evals": json.dumps(self.evals),
            "rng": _get_rng(),
        }

    def save_checkpoint(self) -> str:
        """Write model, optimizers, buffers, RNG and counters atomically to ``checkpoints/latest``."""
        with atomic_dir(self.ckpt_dir) as tmp:
            torch.save(self.state_dict(), os.path.join(tmp, "state.pt"))
            self.buffer.dumps(os.path.join(tmp, "buffer"))
            with open(os.path.join(tmp, "config.json"), "w") as f:
                json.dump(self.config.to_dict(), f)
            with open(os.path.join(tmp, "COMPLETE"), "w") as f:
                f.write(str(self.env_steps))
        return self.ckpt_dir

    def _read_checkpoint(self) -> dict:
        path = os.path.join(self.ckpt_dir, "state.pt")
        if not os.path.isfile(os.path.join(self.ckpt_dir, "COMPLETE")) or not os.path.isfile(path):
            raise CheckpointError(f"no complete checkpoint in {self.ckpt_dir!r}; nothing to resume")
        try:
            return torch.load(path, weights_only=True)
        except Exception as e:  # noqa: BLE001 - any unpickling failure means a corrupt file
            raise CheckpointError(f"checkpoint {path!r} is corrupt or unreadable: {e}") from e

    def _restore(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        for k, o in self.learner.optimizers().items():
            o.load_state_dict(state["optim"][k])
        c = state["counters"]
        self.env_steps, self.episodes = int(c["env_steps"]), int(c["episodes"])
        self.human_steps, self.agent_steps = int(c["human_steps"]), int(c["agent_steps"])
        # runs checkpointed before multi-worker collection used episode indices 0..episodes-1
        self.next_episode_index = int(c.get("next_episode_index", self.episodes))
        self.learner.num_updates = int(c["num_updates"])
        self.history = json.loads(state["history"])
        self.evals = json.loads(state["evals"])
        self.buffer.loads(os.path.join(self.ckpt_dir, "buffer"))
        self.episode_log.truncate(self.episodes)

    @staticmethod
    def _set_rng(rng: dict) -> None:
        torch.set_rng_state(rng["torch"])
        np_state = rng["numpy"]
        np.random.set_state(("MT19937", np_state["key"].numpy().astype(np.uint32), int(np_state["pos"]),
                             int(np_state["has_gauss"]), float(np_state["cached_gaussian"])))
        random.setstate(_py_state_from(rng["python"]))


def load_actor(run_dir: str):
    """The actor of a run's latest checkpoint, without touching the run folder.

    Raises:
        CheckpointError: missing, incomplete or corrupt checkpoint (files are left as they are).
    """
    learner, cfg = load_learner(run_dir)
    return learner.actor, cfg


def load_learner(run_dir: str) -> tuple[SACLearner, HILConfig]:
    """The SAC learner (actor, critics, temperature) of a run's latest checkpoint, read-only.

    Raises:
        CheckpointError: missing, incomplete or corrupt checkpoint (files are left as they are).
    """
    cfg_path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(cfg_path):
        raise CheckpointError(f"{run_dir!r} is not a run folder (no config.json)")
    with open(cfg_path) as f:
        cfg = HILConfig.from_dict(json.load(f))
    ckpt = os.path.join(run_dir, "checkpoints", "latest")
    path = os.path.join(ckpt, "state.pt")
    if not os.path.isfile(os.path.join(ckpt, "COMPLETE")) or not os.path.isfile(path):
        raise CheckpointError(f"no complete checkpoint in {ckpt!r}")
    try:
        state = torch.load(path, weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(f"checkpoint {path!r} is corrupt or unreadable: {e}") from e
    probe = make_env(cfg.task, cfg.obs_mode, image_size=cfg.image_size)
    spec, dim = probe.action_spec, probe.observation_spec["observation"].shape[-1]
    probe.close()
    scaling = (torch.zeros(dim), torch.ones(dim)) if cfg.obs_scaling != "none" else None  # values: the checkpoint's
    actor, critic = make_sac_modules(spec, dim, cfg.obs_mode, hidden=cfg.hidden, image_size=cfg.image_size,
                                     obs_scaling=scaling)
    sac = SACConfig(**{**asdict(cfg.sac), "compile": False})  # inference only: no compile
    learner = SACLearner(actor, critic, sac, active_action_dim=len(active_action_dims(cfg.task, cfg.env_kwargs)))
    learner.load_state_dict(state["learner"])
    return learner, cfg


def active_action_dims(task: str, env_kwargs: dict | None = None) -> tuple[int, ...]:
    """The action dimensions a task uses (its pose limits and gripper use, see
    :attr:`ur7e_envs.base.UR7eTaskEnv.active_action_dims`); SAC's default target entropy is
    ``-len(...) / 2``."""
    import ur7e_envs

    env = ur7e_envs.make(task, **(env_kwargs or {}))
    try:
        return tuple(getattr(env.unwrapped, "active_action_dims", range(env.action_space.shape[-1])))
    finally:
        env.close()


def _py_state_from(s: str):
    v = json.loads(s)
    return (v[0], tuple(v[1]), v[2])


def _get_rng() -> dict:
    _, key, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "numpy": {"key": torch.from_numpy(key.astype(np.int64)), "pos": pos, "has_gauss": has_gauss,
                  "cached_gaussian": cached},
        "python": json.dumps(random.getstate()),
    }


def _next_multiple(x: int, every: int) -> int:
    if not every:
        return 1 << 62
    return (x // every + 1) * every


def _instruction(task: str) -> str:
    from ..envs import task_instruction

    return task_instruction(task)


def _episode_seed(run_seed: int, episode: int) -> int:
    from ur7e_envs.wrappers import episode_seed

    return episode_seed(run_seed, episode)


def load_demos(path: str, obs_keys) -> TensorDictBase:
    """Load a demo dataset written by ``recipes/collect_demos.py`` (all transitions, flat)."""
    from ..data.demos import load_demo_dataset

    return load_demo_dataset(path, obs_keys)
