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

With ``collection="async"`` a :class:`~torchrl.collectors.MultiAsyncCollector` keeps the
``num_workers`` env processes stepping while the learner updates here (HIL-SERL's actor /
learner split): it yields whole episodes, one at a time, each stored as above (worker ``w``'s
episodes get its indices ``w, w + N, ...`` in order, read from a worker tag on its steps), then
``utd`` learner steps per stored transition, and the actor's weights are pushed to the workers
every ``sync_every`` learner steps. Resuming works as with ``MultiSyncCollector``.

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
import os
import random
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.record.loggers import get_logger
from tqdm.auto import tqdm

from .._keys import obs_keys
from .._utils import atomic_dir
from ..collectors.workers import (
    WORKER_KEY,
    TrainingCollector,
    WorkerTag,
    collector_worker_deaths,
    make_training_collector,
    shutdown_collector,
)
from ..data.demos import shape_progress_rewards
from ..data.episodes import EpisodeLog, select_transition_keys
from ..data.nstep import nstep_transitions
from ..data.replay import AGENT, HUMAN, InterventionReplayBuffer, tag_transitions
from ..envs import active_action_dims, make_env, task_instruction
from ..metrics.agentic import chunk_outcomes
from ..modules.sac import make_sac_modules
from ..objectives.sac import SACLearner
from .checkpoints import (
    COMPLETE_MARKER,
    RunFolderError,
    ensure_writable_run_dir,
    get_rng_state,
    read_checkpoint,
    set_rng_state,
)
from .config import METHODS, HILConfig
from .evaluation import evaluate_policy
from .methods import route_to_demo

__all__ = ["HILTrainer", "load_demos"]


class HILTrainer:
    """Composable HIL-SERL trainer.

    Args:
        config: the run configuration.
        run_dir: output folder (config, logs, episodes, checkpoints, results).
        resume: continue the run found in ``run_dir`` from its latest checkpoint.

    Examples:
        >>> import tempfile
        >>> from uniintervene_trl.objectives.sac import SACConfig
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
        if resume:
            _check_resumable(cfg, run_dir)
        ensure_writable_run_dir(run_dir)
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
        self.agentic_chunks = 0  # agentic recovery chunks started, and those no takeover followed
        self.agentic_recovered = 0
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
            route_to_demo=route_to_demo(self.method, cfg.agentic),
            demo_only=() if cfg.human_to_online else (HUMAN,),
        )
        self.episode_log = EpisodeLog(run_dir, self.obs_keys)
        if state is not None:
            self._restore(state)
        else:
            if demos is not None:
                if cfg.progress_shaping:  # the demos' rewards as the shaped training envs give them
                    demos = shape_progress_rewards(demos, cfg.sac.gamma, cfg.progress_shaping)
                self.buffer.add_demos(self._nstep(demos))
            with open(os.path.join(run_dir, "config.json"), "w") as f:
                json.dump(cfg.to_dict(), f, indent=2)
        self.logger = get_logger(cfg.logger, logger_name=run_dir, experiment_name="logs")
        self._collector: TrainingCollector | None = None
        self._human = None  # (HumanOperator, wrappers) of a person in the loop (HILConfig.human_device)
        self._updates_since_sync = 0  # collection="async": learner steps since the last weight push
        self._checkpointed_steps: int | None = None  # env steps of the latest checkpoint (None: none yet)
        self._ray_actors: list = []  # collection="ray": the remote collectors, in worker order
        self._partial: list[list[TensorDictBase]] = []  # per worker: steps of its episode in flight
        self._worker_episode: list[int] = []  # per worker: index of its episode in flight
        self._ready: list[TensorDictBase] = []  # stored episodes collect_episode has not returned yet
        #: called as ``hook(episode, row)`` on every stored episode: the tagged ``[T]`` episode with all
        #: its collected keys (the agentic transform's value / scores too) and its history row
        self.episode_hooks: list[Callable[[TensorDictBase, dict], None]] = []
        # restored once the collector exists: nothing drawn while building it may shift the streams
        self._pending_rng = state["rng"] if state is not None else None

    # ---------------------------------------------------------------- collection
    def _train_env_fn(self, first_episode: int, stride: int = 1, worker: int | None = None) -> Callable[[], Any]:
        """A picklable constructor of a training env running episodes ``first, first + stride, ...``
        (``worker``: tag its steps with this collector worker's index)."""
        from ur7e_envs.operator import OperatorConfig

        op = OperatorConfig(**self.config.operator) if self.method.operator else False
        wrappers: list = []
        if self.config.human_device is not None:  # a person instead of the simulated operator
            op, wrappers = self._human_operator()
        if self.config.progress_shaping:
            from ur7e_envs.wrappers import ProgressShapedReward

            wrappers = [*wrappers, functools.partial(ProgressShapedReward, gamma=self.config.sac.gamma,
                                                     weight=self.config.progress_shaping)]
        extra = self.method.transforms(self) if self.method.transforms else []
        if worker is not None:
            extra = [*extra, WorkerTag(worker)]
        return functools.partial(make_env, self.config.task, self.config.obs_mode, image_size=self.config.image_size,
                                 operator=op, episode_seeding=(self.config.seed, first_episode, stride),
                                 transforms=extra, gym_wrappers=wrappers, **self.config.env_kwargs)

    def _human_operator(self):
        """The person's operator and wrappers (pacing, viewer), built once per trainer."""
        if not self.method.operator:
            raise ValueError(f"method {self.config.method!r} runs without an operator: a human device has nothing "
                             "to drive")
        if self._human is None:
            from ur7e_envs.teleop import HumanOperator, make_device, teleop_wrappers

            cfg = self.config
            loop = {"loop": True} if cfg.human_device == "scripted" else {}  # a script replays every episode
            device = make_device(cfg.human_device, script=cfg.human_script, **loop)
            wrappers = teleop_wrappers(device, view=cfg.human_view, realtime=cfg.human_realtime)
            self._human = (HumanOperator(device), wrappers)
        return self._human

    @property
    def collector(self) -> TrainingCollector:
        if self._collector is None:
            rng = get_rng_state()
            cfg, n, first = self.config, self.config.num_workers, self.next_episode_index
            tagged = cfg.collection in ("async", "ray")  # whole episodes of whichever worker finished one
            env_fns = [self._train_env_fn(first + w, n, worker=w if tagged else None) for w in range(n)]
            self._collector = make_training_collector(cfg.collection, env_fns, self.actor,
                                                      worker_frames=cfg.worker_frames, ray_address=cfg.ray_address)
            if cfg.collection == "ray":
                self._ray_actors = list(self._collector.remote_collectors)  # it forgets them when it shuts down
            if n > 1 or tagged:
                self._partial = [[] for _ in range(n)]
                self._worker_episode = [first + w for w in range(n)]
                self.next_episode_index = first + n
            self._iter = iter(self._collector)
            set_rng_state(self._pending_rng if self._pending_rng is not None else rng)
            self._pending_rng = None
        return self._collector

    def _worker_deaths(self):
        """A dead collector worker becomes :class:`CollectorWorkerDied` naming it and the checkpoint to resume from."""
        return collector_worker_deaths(self._collector, self.config.collection, self._stop_note, self._ray_actors)

    def _stop_note(self) -> str:
        if self._checkpointed_steps is None:
            return f"at {self.env_steps} env steps; the run stops here, before its first checkpoint"
        return (f"at {self.env_steps} env steps; the run stops here and its latest checkpoint "
                f"({self._checkpointed_steps} env steps, {self.ckpt_dir!r}) is intact: --resume continues from it")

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
        if self.config.collection in ("async", "ray"):  # one whole episode of whichever worker finished one
            with self._worker_deaths():
                steps = next(self._iter).reshape(-1)
            w = int(steps[WORKER_KEY][0])
            episodes = [self._store_episode(steps, self._worker_episode[w])]
            self._worker_episode[w] += self.config.num_workers
            self.next_episode_index = max(self._worker_episode) + 1
        elif self.config.num_workers == 1:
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
        fired = batch.get(("next", "agentic_fired"), None)
        chunks = chunk_outcomes(batch["intervener"].reshape(-1).tolist(), fired.reshape(-1).tolist()) \
            if fired is not None else {"chunks": 0, "recovered": 0}
        self.agentic_chunks += chunks["chunks"]
        self.agentic_recovered += chunks["recovered"]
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
                "instruction": task_instruction(self.config.task), "success": success, "return": ret,
                "human_steps": human, "agent_steps": agent, "env_step": self.env_steps,
                "episode_index": index, "seed": _episode_seed(self.config.seed, index)}
        self.episode_log.append(episode, meta)
        row = {"episode": self.episodes, "env_step": self.env_steps, "return": ret, "success": float(success),
               "length": n, "human_steps": human, "agent_steps": agent, "agentic_chunks": chunks["chunks"],
               "agentic_recovered": chunks["recovered"], "running_ir": self.human_steps / max(self.env_steps, 1)}
        self.history.append(row)
        for hook in self.episode_hooks:
            hook(batch, row)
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

    def evaluate(self, episodes: int | None = None, agentic: bool = False) -> dict[str, float]:
        """SR of the deterministic actor on held-out seeds, no takeovers.

        Args:
            episodes: episodes (default ``eval_episodes``).
            agentic: with the method's agentic intervention on ("at deployment", paper Sec. 3.1);
                its chunks per episode and agentic steps are reported too.
        """
        transforms = self.method.transforms(self, training=False) if agentic and self.method.agentic else None
        res = evaluate_policy(self.actor, self.config.task, self.config.obs_mode,
                              episodes or self.config.eval_episodes, image_size=self.config.image_size,
                              env_kwargs=self.config.env_kwargs, transforms=transforms)
        res["env_step"] = self.env_steps
        if transforms is not None:
            return res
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
                if metrics and cfg.collection in ("async", "ray"):
                    self._updates_since_sync += int(round(cfg.utd * steps))
                    if self._updates_since_sync >= cfg.sync_every:
                        with self._worker_deaths():
                            self.collector.update_policy_weights_()  # the workers act with the new actor
                        self._updates_since_sync = 0
                elif metrics and cfg.num_workers > 1:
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
        if self.method.agentic:
            final = {**final, "agentic": self.evaluate(agentic=True)}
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
                "agent_steps": self.agent_steps, "agentic_chunks": self.agentic_chunks,
                "agentic_recovered": self.agentic_recovered,
                "recovery_rate": self.agentic_recovered / self.agentic_chunks if self.agentic_chunks else None,
                "triggers_per_episode": self.agentic_chunks / n if n else 0.0,
                "ir": self.human_steps / max(self.env_steps, 1),
                "ir_thirds": ir, "train_success": float(np.mean([h["success"] for h in self.history])) if n else 0.0,
                "learner_updates": self.learner.num_updates,
                "achieved_utd": self.learner.num_updates / max(self.env_steps, 1),  # learner steps per env step
                "final_eval": final_eval, "evals": self.evals}

    def close(self) -> None:
        human = getattr(self, "_human", None)
        if human is not None:
            self._human = None
            human[0].device.close()
        if self._collector is not None:
            collector, self._collector = self._collector, None
            shutdown_collector(collector)
            self._partial, self._worker_episode = [], []

    # --------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        return {
            "learner": self.learner.state_dict(),
            "optim": {k: o.state_dict() for k, o in self.learner.optimizers().items()},
            "counters": {"env_steps": self.env_steps, "episodes": self.episodes, "human_steps": self.human_steps,
                         "agent_steps": self.agent_steps, "num_updates": self.learner.num_updates,
                         "agentic_chunks": self.agentic_chunks, "agentic_recovered": self.agentic_recovered,
                         "next_episode_index": self.next_episode_index},
            "history": json.dumps(self.history),
            "evals": json.dumps(self.evals),
            "rng": get_rng_state(),
        }

    def save_checkpoint(self) -> str:
        """Write model, optimizers, buffers, RNG and counters atomically to ``checkpoints/latest``.

        Raises:
            RunFolderError: the checkpoint could not be written (a full disk, an unwritable
                folder); the previous checkpoint is left as it was.
        """
        state, config = self.state_dict(), self.config.to_dict()
        try:  # only writes from here: torch.save reports a failed one as RuntimeError, not OSError
            with atomic_dir(self.ckpt_dir) as tmp:
                torch.save(state, os.path.join(tmp, "state.pt"))
                self.buffer.dumps(os.path.join(tmp, "buffer"))
                with open(os.path.join(tmp, "config.json"), "w") as f:
                    json.dump(config, f)
                with open(os.path.join(tmp, COMPLETE_MARKER), "w") as f:
                    f.write(str(self.env_steps))
        except (OSError, RuntimeError) as e:
            raise RunFolderError(f"could not write the checkpoint at {self.env_steps} env steps to {self.ckpt_dir!r}: "
                                 f"{e} (a full disk or an unwritable folder?); the previous checkpoint is left as it "
                                 "was") from e
        self._checkpointed_steps = self.env_steps
        return self.ckpt_dir

    def _read_checkpoint(self) -> dict:
        return read_checkpoint(self.ckpt_dir, "; nothing to resume")

    def _restore(self, state: dict) -> None:
        self.learner.load_state_dict(state["learner"])
        for k, o in self.learner.optimizers().items():
            o.load_state_dict(state["optim"][k])
        c = state["counters"]
        self.env_steps, self.episodes = int(c["env_steps"]), int(c["episodes"])
        self.human_steps, self.agent_steps = int(c["human_steps"]), int(c["agent_steps"])
        self.agentic_chunks = int(c.get("agentic_chunks", 0))
        self.agentic_recovered = int(c.get("agentic_recovered", 0))
        # runs checkpointed before multi-worker collection used episode indices 0..episodes-1
        self.next_episode_index = int(c.get("next_episode_index", self.episodes))
        self.learner.num_updates = int(c["num_updates"])
        self.history = json.loads(state["history"])
        self.evals = json.loads(state["evals"])
        self.buffer.loads(os.path.join(self.ckpt_dir, "buffer"))
        self.episode_log.truncate(self.episodes)
        self._checkpointed_steps = self.env_steps


#: settings a resumed run must share with the run in its folder (the checkpoint's networks, data and seeds)
RESUME_FIXED = ("task", "method", "obs_mode", "seed", "image_size", "hidden")


def _check_resumable(cfg: HILConfig, run_dir: str) -> None:
    """Raise (naming the settings) when the run in ``run_dir`` is another task, method, obs mode, seed or network."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(path):
        return  # nothing there: the checkpoint read says so
    with open(path) as f:
        saved = json.load(f)
    new = cfg.to_dict()
    bad = [f"{k}: {saved.get(k)!r} there, {new[k]!r} asked" for k in RESUME_FIXED
           if k in saved and json.loads(json.dumps(saved[k])) != json.loads(json.dumps(new[k]))]
    if bad:
        raise ValueError(f"cannot resume {run_dir!r} with this config ({'; '.join(bad)}); nothing was changed")


def _next_multiple(x: int, every: int) -> int:
    if not every:
        return 1 << 62
    return (x // every + 1) * every


def _episode_seed(run_seed: int, episode: int) -> int:
    from ur7e_envs.wrappers import episode_seed

    return episode_seed(run_seed, episode)


def load_demos(path: str, obs_keys) -> TensorDictBase:
    """Load a demo dataset written by ``recipes/collect_demos.py`` (all transitions, flat)."""
    from ..data.demos import load_demo_dataset

    return load_demo_dataset(path, obs_keys)
