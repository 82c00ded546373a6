"""The online agentic methods of the registry: UniIntervene, its Table 2 ablations and FA-RL.

Every method here is the same :class:`~uniintervene_trl.transforms.AgenticIntervention`
placed last in the training env, configured by an :class:`AgenticConfig`; a method is a set
of overrides of that config, not a copy of the code (paper Sec. 4, Table 2):

=============================  ===========================================================
``uniintervene``               the full critic (future + value + TVR), memory goal, ``pi_rec``
``uniintervene_no_future``     the critic trained without the future head ("w/o Future")
``uniintervene_no_value``      without the value head ("w/o Value")
``uniintervene_no_tvr``        without the temporal value-risk term ("w/o TVR")
``uniintervene_no_memory_goal`` the full critic, ``pi_rec`` trained without a goal ("w/o Memory Goal")
``fa_rl``                      FA-RL: a failure predictor over ``[o_{t-1}, o_t]`` + the value
                               window, a chunk regressor (Appendix, Baseline Implementation Details)
``uniintervene_expert_recovery`` a privileged diagnostic, not a method: UniIntervene's trigger,
                               the scripted expert's next ``H`` actions as the chunk
                               (:class:`ExpertChunk`): what IR the trigger allows when the
                               recovery works
=============================  ===========================================================

Nothing updates online (paper, "Component Order"): the proxy value, the intervention module,
the memory and the recovery policy are loaded frozen from the artifacts of the offline stages
(``recipes/train_value.py``, ``train_intervention.py``, ``build_memory.py``,
``train_recovery.py``, ``train_fa_rl.py``). Paths are templates with ``{task}`` (and
``{root}``, :attr:`AgenticConfig.root`), so one config serves every task.

Agentic steps are tagged ``intervener = 1``; they go to the online buffer (the paper is
silent; ``HILConfig.agentic["agent_to_demo"] = True`` routes them to the demo buffer too)
and count only in the IR denominator (IR = human steps / all steps).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .._keys import INSTRUCTION_EMBEDDING_KEY, RECOVERY_CHUNK_KEY
from ..data.replay import AGENT, HUMAN
from .config import MethodSpec, register_method

__all__ = ["AGENTIC_METHODS", "AgenticConfig", "ExpertChunk", "agentic_config_for", "build_agentic_intervention",
           "instruction_embedding", "route_to_demo"]

#: the instruction embedding width the recovery recipes use
INSTRUCTION_DIM = 32


@dataclass
class AgenticConfig:
    """Where the frozen components of an agentic method live, and how the trigger runs.

    Args:
        root: the artifact root the default paths start from (``"runs"``).
        value: the proxy value artifact.
        intervention: the folder of the intervention-module variants (``full``, ``future``,
            ``value``, ``tvr``; ``recipes/train_intervention.py``).
        variant: which variant triggers (``"full"``; the ablations: ``"future"`` = w/o Future,
            ``"value"`` = w/o Value, ``"tvr"`` = w/o TVR).
        memory: the recovery memory folder.
        recovery: the recovery-policy folder (``tokenizer``, ``policy_goal``, ``policy_no_goal``).
            The path fields take ``{root}``, ``{task}`` and ``{seed}`` (the run's seed: an artifact
            per seed, e.g. one recovery head per training seed; :meth:`path`).
        goal: condition ``pi_rec`` on the memory goal (``False``: w/o Memory Goal, no retrieval).
        score: the online ``s_int``: ``"trigger"`` (the trigger head, measured better offline:
            F1 0.91-0.94 vs 0.61-0.74) or ``"risk"`` (``sigmoid(R_hat)``, paper Eq. 6); both are
            recorded per step either way (``trigger_score``, ``risk``).
        threshold: ``tau_int`` (paper 0.5).
        chunk_size: ``H`` (paper 8).
        cooldown: idle steps after a chunk (paper U: 0).
        rechunk_threshold: ``tau`` right after a chunk ended by itself (``None``: ``threshold``);
            lower, a stall the chunk did not resolve gets a back-to-back chunk.
        stall_threshold: ``tau`` inside a value stall (``None``: ``threshold``).
        stall_window: steps of the stall trend (``V_t - V_{t - w}``; the critic's window is 8).
        stall_min_rise: the value rise below which the env is in a stall.
        stall_patience: fire whatever ``s_int`` says after this many scored steps in a stall
            (``None``: never).
        hold_chunks: the most chunks one intervention runs back-to-back (1: the paper's one chunk).
        hold_rise: hand back once the proxy value rose this far above its value at the trigger
            (``None``: run all ``hold_chunks``).
        fade_steps: ``[start, end]`` training env steps over which the share of episodes the agent
            may act in falls from 1 to 0 (``None``: it acts in every episode); the evaluation with
            the agent on ignores it (the deployed agent acts in every episode).
        max_value: no chunk starts where the frozen ``V_t >= max_value`` (``None``: anywhere).
        execute_steps: re-decode the running chunk every this many of its steps from the state
            reached (receding horizon; ``None``: each chunk runs whole, open-loop, the paper).
        suppress_after_human: do not score on the step after a human step.
        agent_to_demo: agentic steps also go to the demo buffer.
        kind: ``"uniintervene"`` or ``"fa_rl"`` (which components are loaded).
        fa_rl: the FA-RL artifact folder (``predictor``, ``recovery``; ``recipes/train_fa_rl.py``).
        recovery_source: ``"policy"`` (the trained recovery policy) or ``"expert"``: the
            privileged :class:`ExpertChunk` (a diagnostic upper bound; single env only).

    Examples:
        >>> cfg = agentic_config_for("uniintervene_no_tvr", {"root": "artifacts"})
        >>> cfg.variant, cfg.path("memory", "PickEggplant")
        ('tvr', 'artifacts/memory/PickEggplant/memory')
    """

    root: str = "runs"
    value: str = "{root}/value/{task}/value"
    intervention: str = "{root}/intervention/{task}"
    variant: Literal["full", "future", "value", "tvr"] = "full"
    memory: str = "{root}/memory/{task}/memory"
    recovery: str = "{root}/recovery_retrieved/{task}"
    goal: bool = True
    score: Literal["trigger", "risk"] = "trigger"
    threshold: float = 0.5
    chunk_size: int = 8
    cooldown: int = 0
    rechunk_threshold: float | None = None
    stall_threshold: float | None = None
    stall_window: int = 4
    stall_min_rise: float = 0.02
    stall_patience: int | None = None
    hold_chunks: int = 1
    hold_rise: float | None = None
    fade_steps: list[int] | None = None
    max_value: float | None = None
    execute_steps: int | None = None
    suppress_after_human: bool = True
    agent_to_demo: bool = False
    kind: Literal["uniintervene", "fa_rl"] = "uniintervene"
    fa_rl: str = "{root}/fa_rl/{task}"
    recovery_source: Literal["policy", "expert"] = "policy"

    def __post_init__(self):
        if self.variant not in ("full", "future", "value", "tvr"):
            raise ValueError(f"AgenticConfig.variant must be full / future / value / tvr, got {self.variant!r}")
        if self.score not in ("trigger", "risk"):
            raise ValueError(f"AgenticConfig.score must be 'trigger' or 'risk', got {self.score!r}")
        if self.recovery_source not in ("policy", "expert"):
            raise ValueError(f"AgenticConfig.recovery_source must be 'policy' or 'expert', got {self.recovery_source!r}")
        if self.kind not in ("uniintervene", "fa_rl"):
            raise ValueError(f"AgenticConfig.kind must be 'uniintervene' or 'fa_rl', got {self.kind!r}")
        from ..transforms.agentic import check_execute_steps, check_fade_steps

        check_fade_steps(self.fade_steps)  # the transform's own checks, at config time
        check_execute_steps(self.execute_steps, self.chunk_size)

    def path(self, name: str, task: str, seed: int | None = None) -> str:
        """The artifact path ``name`` (a path field) for ``task``, and the run's ``seed`` where it names ``{seed}``.

        A path with ``{seed}`` (e.g. ``"runs/recovery/{task}/seed_{seed}"``) gives each seed of a run its
        own artifact, as a recovery head per training seed.

        Examples:
            >>> AgenticConfig(recovery="heads/{task}/seed_{seed}").path("recovery", "Reach", seed=2)
            'heads/Reach/seed_2'
        """
        template = getattr(self, name)
        if "{seed}" in template and seed is None:
            raise ValueError(f"AgenticConfig.{name} {template!r} names {{seed}}: give the run's seed")
        return template.format(root=self.root, task=task, seed=seed)


#: per method, its overrides of :class:`AgenticConfig` (Table 1 / Table 2)
AGENTIC_METHODS: dict[str, dict[str, Any]] = {
    "uniintervene": {},
    "uniintervene_no_future": {"variant": "future"},
    "uniintervene_no_value": {"variant": "value"},
    "uniintervene_no_tvr": {"variant": "tvr"},
    "uniintervene_no_memory_goal": {"goal": False},
    "fa_rl": {"kind": "fa_rl"},
    "uniintervene_expert_recovery": {"recovery_source": "expert", "goal": False},
}


def agentic_config_for(method: str, overrides: dict | None = None) -> AgenticConfig:
    """The :class:`AgenticConfig` of ``method`` with the run's ``overrides`` on top.

    Raises:
        ValueError: ``method`` is not agentic, or an override names no field.
    """
    if method not in AGENTIC_METHODS:
        raise ValueError(f"{method!r} is not an agentic method; known: {', '.join(AGENTIC_METHODS)}")
    overrides = dict(overrides or {})
    names = {f.name for f in dataclasses.fields(AgenticConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ValueError(f"unknown AgenticConfig field(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    return AgenticConfig(**{**AGENTIC_METHODS[method], **overrides})


def instruction_embedding(task: str, dim: int = INSTRUCTION_DIM) -> torch.Tensor:
    """The task instruction's embedding ``[dim]`` (the one the recovery recipes trained with)."""
    from ..envs import task_instruction
    from ..modules.value import InstructionEmbedding

    return InstructionEmbedding(dim)([task_instruction(task)])[0]


class _WithConstants(TensorDictModuleBase):
    """Run ``module`` on a copy of the input with constant entries (e.g. the instruction) added."""

    def __init__(self, module, constants: dict):
        super().__init__()
        self.module = module
        self.constants = constants
        self.in_keys = [k for k in module.in_keys if k not in constants]
        self.out_keys = list(module.out_keys)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        work = td.copy()
        for key, value in self.constants.items():
            work.set(key, value.expand(*td.batch_size, *value.shape).to(td.device))
        out = self.module(work)
        for key in self.out_keys:
            td.set(key, out.get(key))
        return td


class ExpertChunk(TensorDictModuleBase):
    """Privileged diagnostic recovery: the scripted expert's next ``H`` actions from the current sim state.

    Simulates the task's closed-loop expert (``env.unwrapped.expert_action()``) ``H`` steps
    ahead on the env the transform is attached to, records its actions and rewinds the sim
    (``get_state`` / ``set_state``: bit-exact), so executing the chunk open-loop reproduces
    the expert's trajectory. It reads the privileged sim state: an upper bound of what a
    recovery policy can do behind the same trigger, not a method. Batch size 1 only.

    Args:
        horizon: ``H``.
        action_dim: the action size.
    """

    def __init__(self, horizon: int = 8, action_dim: int = 7):
        super().__init__()
        self.horizon, self.action_dim = int(horizon), int(action_dim)
        self.in_keys, self.out_keys = [], [RECOVERY_CHUNK_KEY]
        self.attach(None)

    def attach(self, transform) -> None:
        """Serve ``transform`` (its parent env is the one simulated); kept unregistered, no module cycle."""
        self.__dict__["transform"] = transform

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        import numpy as np

        from ..envs import gym_env_of

        if self.transform is None or self.transform.parent is None:
            raise RuntimeError("ExpertChunk needs the AgenticIntervention it serves, attached to an env")
        if td.batch_size.numel() != 1:
            raise ValueError(f"ExpertChunk runs on a single env, got batch {tuple(td.batch_size)}")
        base = gym_env_of(self.transform.parent).unwrapped
        state = base.get_state()
        actions = []
        try:
            for _ in range(self.horizon):
                a = np.asarray(base.expert_action(), dtype=np.float32)
                actions.append(a)
                _, _, terminated, truncated, _ = base.step(a)
                if terminated or truncated:
                    break
        finally:
            base.set_state(state)
        while len(actions) < self.horizon:
            actions.append(np.zeros(self.action_dim, dtype=np.float32))
        chunk = torch.as_tensor(np.stack(actions))
        td.set(RECOVERY_CHUNK_KEY, chunk.expand(*td.batch_size, *chunk.shape).clone())
        return td


def _require(path: str, what: str, stage: str) -> str:
    if not os.path.exists(path):
        raise FileNotFoundError(f"no {what} at {path!r}: run {stage} first (or set AgenticConfig paths)")
    return path


def build_agentic_intervention(task: str, config: AgenticConfig, obs_mode: str = "state", *,
                               fade: tuple[float, float] | None = None, seed: int | None = None):
    """Load the frozen components of ``config`` for ``task`` into an ``AgenticIntervention``.

    Args:
        task: the task (paths are formatted with it; the memory is checked against it).
        config: the method's configuration (:func:`agentic_config_for`).
        obs_mode: the env's observation mode.
        fade: the transform's ``fade_steps`` in its own executed steps (the trainer scales
            ``config.fade_steps`` to one collector worker; ``None``: no fade).
        seed: the run's seed, for paths that name ``{seed}`` (:meth:`AgenticConfig.path`).

    Raises:
        FileNotFoundError: an artifact is missing (the message names the path and the recipe).

    Examples:
        >>> build_agentic_intervention("Reach", AgenticConfig(root="/nonexistent"))
        Traceback (most recent call last):
        ...
        FileNotFoundError: no proxy value at '/nonexistent/value/Reach/value': run recipes/train_value.py first (or set AgenticConfig paths)
    """
    from ..modules.value import load_proxy_value
    from ..transforms import AgenticIntervention

    value, _ = load_proxy_value(_require(config.path("value", task, seed), "proxy value", "recipes/train_value.py"))
    if config.kind == "fa_rl":
        from ..modules.fa_rl import load_fa_rl  # the FA-RL baseline's predictor and regressor

        predictor, recovery = load_fa_rl(_require(config.path("fa_rl", task, seed), "FA-RL artifact",
                                                  "recipes/train_fa_rl.py"))
        return AgenticIntervention(value, predictor, recovery, None, threshold=config.threshold,
                                   chunk_size=config.chunk_size, cooldown=config.cooldown,
                                   hold_chunks=config.hold_chunks, hold_rise=config.hold_rise, fade_steps=fade,
                                   max_value=config.max_value, execute_steps=config.execute_steps,
                                   suppress_after_human=config.suppress_after_human,
                                   previous_observation_key="previous_observation")
    from ..modules.intervention import load_intervention, make_intervention_module
    from ..modules.recovery import RecoveryActor, load_recovery_policy
    from ..recovery import load_recovery_memory
    from ..tokenizers import FASTTokenizer

    net, _ = load_intervention(_require(os.path.join(config.path("intervention", task, seed), config.variant),
                                        f"intervention module ({config.variant})", "recipes/train_intervention.py"))
    net.config = dataclasses.replace(net.config, score=config.score)
    intervention = make_intervention_module(net)
    if config.recovery_source == "expert":
        actor = ExpertChunk(config.chunk_size)
    else:
        rec_dir = _require(config.path("recovery", task, seed), "recovery policy", "recipes/train_recovery.py")
        policy, _ = load_recovery_policy(os.path.join(rec_dir, "policy_goal" if config.goal else "policy_no_goal"))
        # the FAST head decodes with its tokenizer (under its coefficient budget); l1 / flow heads need none
        tokenizer = None if policy.config.continuous else FASTTokenizer.load(os.path.join(rec_dir, "tokenizer"))
        actor = RecoveryActor(policy.eval(), tokenizer)
        if policy.config.instruction_dim:
            actor = _WithConstants(actor, {INSTRUCTION_EMBEDDING_KEY: instruction_embedding(
                task, policy.config.instruction_dim)})
    memory = None
    if config.goal:
        memory = load_recovery_memory(_require(config.path("memory", task, seed), "recovery memory",
                                               "recipes/build_memory.py"), value.encoder, task=task, obs_mode=obs_mode)
    transform = AgenticIntervention(value, intervention, actor, memory, threshold=config.threshold,
                                    chunk_size=config.chunk_size, cooldown=config.cooldown,
                                    rechunk_threshold=config.rechunk_threshold,
                                    stall_threshold=config.stall_threshold, stall_window=config.stall_window,
                                    stall_min_rise=config.stall_min_rise, stall_patience=config.stall_patience,
                                    hold_chunks=config.hold_chunks, hold_rise=config.hold_rise, fade_steps=fade,
                                    max_value=config.max_value, execute_steps=config.execute_steps,
                                    suppress_after_human=config.suppress_after_human,
                                    record_keys=("trigger_score", "risk"))
    if isinstance(actor, ExpertChunk):
        actor.attach(transform)
    return transform


def _agentic_transforms(method: str):
    def transforms(trainer, training: bool = True) -> list:
        """The method's transform for a training env (one collector worker's) or, ``training=False``, an evaluation env."""
        cfg = agentic_config_for(method, trainer.config.agentic)
        workers = trainer.config.num_workers
        fade = None
        if training and cfg.fade_steps is not None:  # each worker's transform sees 1 / workers of the env steps
            fade = (cfg.fade_steps[0] / workers, cfg.fade_steps[1] / workers)
        transform = build_agentic_intervention(trainer.config.task, cfg, trainer.config.obs_mode, fade=fade,
                                               seed=trainer.config.seed)
        if fade is not None:  # a resumed run's fade goes on from its env steps
            transform.steps_executed = trainer.env_steps // workers
        return [transform]

    transforms.__name__ = f"{method}_transforms"
    return transforms


for _name in AGENTIC_METHODS:
    register_method(_name, MethodSpec(operator=True, route_to_demo=(HUMAN,), transforms=_agentic_transforms(_name),
                                      agentic=True))
del _name


def route_to_demo(spec: MethodSpec, agentic: dict | None) -> tuple[int, ...]:
    """The interveners whose steps go to the demo buffer: the method's, plus agentic steps with ``agent_to_demo``."""
    if spec.agentic and (agentic or {}).get("agent_to_demo", False):
        return tuple(sorted({*spec.route_to_demo, AGENT}))
    return spec.route_to_demo
