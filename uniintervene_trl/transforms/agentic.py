"""The agentic intervention as a TorchRL transform (paper Algorithm 1, Sec. 3.1).

:class:`AgenticIntervention` sits last in the env's ``Compose``. On every step it

1. keeps, per env, the frozen proxy value's history ``V_{t-K..t}`` with its running min / max
   (reset on episode start; ``V`` is appended on every executed step);
2. outside a recovery chunk, scores ``s_int`` with the intervention module on
   ``(o_t, [l,] a_t, V_{t-K..t})`` (``a_t`` the learner policy's proposal); when
   ``s_int >= tau`` it retrieves a goal from the recovery memory, decodes an ``H x A``
   chunk with the recovery actor and executes its first action;
3. inside a chunk, executes the chunk's next action open-loop (the trigger is not
   re-checked, paper P); ``cooldown`` idle steps follow a chunk (default 0, paper U); with
   ``hold_chunks > 1`` an intervention holds control like the operator does: when a chunk ends
   by itself it decodes the next one at once (a fresh goal from the new state), until
   ``hold_chunks`` chunks ran or the value rose ``hold_rise`` above its value at the trigger;
   with ``fade_steps`` the share of episodes in which the trigger may fire falls from 1 to 0
   as the transform's executed steps run through the window (the agent hands the task back to
   the policy, as HIL-SERL's operator intervenes less as training goes on); with ``max_value``
   no chunk starts where ``V_t >= max_value`` (near the goal, where the chunks undo progress);
4. after the base step, decides who acted, **human > agentic > policy**: the Gym
   operator wrapper reports ``intervener`` 0 (policy) or 2 (human, it executed its own
   action); the transform turns 0 into :attr:`~ur7e_envs.types.Intervener.AGENT` (1) where it
   swapped the action, and a human takeover aborts the chunk. Before each step it tells the
   simulated operator which envs run a chunk's action
   (:meth:`~ur7e_envs.operator.OperatorWrapper.set_agentic_active`; with
   ``OperatorConfig.pause_during_agentic`` the operator's stagnation clock then stands still).

Keys written (per transition, under ``"next"``; ``step_mdp`` carries them to the root of
``t + 1`` like any observation):

* ``intervener`` ``[*B, 1]`` int64 (0 / 1 / 2), ``policy_action`` ``[*B, A]`` (what the
  learner's policy proposed, before the swap) and ``executed_action`` ``[*B, A]`` (what
  the env ran; the operator wrapper's report is kept where it has one);
* ``intervention_score`` ``[*B, 1]``: ``s_int`` of the step (NaN where it was not scored:
  inside a chunk, in cooldown, right after a human step, at reset);
* ``agentic_fired`` ``[*B, 1]`` bool: a chunk started on this step (the trigger fired, or a
  held intervention decoded its next chunk);
* ``("recovery_goal", "index")`` ``[*B, 1]`` int64: the memory entry of the chunk the
  transform proposed on this step, -1 when none;
* ``value`` ``[*B, 1]``: ``V(o_{t+1})`` (and ``V(o_0)`` at reset), so the root ``value``
  of a step is ``V(o_t)``.

The root ``action`` of the step is overwritten in place with the executed action (the
collected data then trains SAC on what was executed, as
:func:`~uniintervene_trl.data.replay.tag_transitions` does for data without this transform).

With no parent env (a replay buffer, a model) the transform is the identity.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import NestedKey, TensorDictBase
from torch import nn
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import Transform

from .._keys import (
    ACTION_KEY,
    EXECUTED_ACTION_KEY,
    GOAL_INDEX_KEY,
    INTERVENER_KEY,
    OBSERVATION_KEY,
    POLICY_ACTION_KEY,
    RECOVERY_CHUNK_KEY,
    Intervener,
)
from ..modules.intervention import VALUE_HISTORY_KEY

__all__ = [
    "AGENTIC_FIRED_KEY",
    "INTERVENTION_SCORE_KEY",
    "VALUE_KEY",
    "AgenticIntervention",
    "check_execute_steps",
    "check_fade_steps",
    "proxy_value_fn",
]

#: ``V(o)`` of the frozen proxy value, ``[*B, 1]``
VALUE_KEY: NestedKey = "value"
#: the online intervention score ``s_int``, ``[*B, 1]`` (NaN: not scored on that step)
INTERVENTION_SCORE_KEY: NestedKey = "intervention_score"
#: whether the trigger fired (a recovery chunk started) on the step, ``[*B, 1]`` bool
AGENTIC_FIRED_KEY: NestedKey = "agentic_fired"

TensorDictFn = Callable[[TensorDictBase], TensorDictBase]


class _ProxyValueFn(nn.Module):
    """``td -> V(o) [*B, 1]`` of a frozen :class:`~uniintervene_trl.modules.value.ProxyValue`."""

    def __init__(self, net: nn.Module, in_keys: Sequence[NestedKey] | None = None):
        super().__init__()
        if in_keys is None:
            from ..modules.value import value_in_keys

            hp = getattr(net, "hparams", {})
            in_keys = value_in_keys(hp.get("obs_mode", "state"), instruction=hp.get("instruction_dim", 0) > 0)
        self.net = net.eval().requires_grad_(False)
        self.in_keys = list(in_keys)

    def forward(self, td: TensorDictBase) -> torch.Tensor:
        return self.net.value(*[td.get(k) for k in self.in_keys])


def proxy_value_fn(net: nn.Module, in_keys: Sequence[NestedKey] | None = None) -> nn.Module:
    """Wrap a :class:`~uniintervene_trl.modules.value.ProxyValue` as ``td -> V(o)`` (frozen, eval mode).

    Args:
        net: the proxy value (its parameters are frozen in place).
        in_keys: the keys it reads (default :func:`~uniintervene_trl.modules.value.value_in_keys`
            of its obs mode and instruction conditioning).

    Examples:
        >>> from tensordict import TensorDict
        >>> from uniintervene_trl.modules import ProxyValue
        >>> fn = proxy_value_fn(ProxyValue(3, hidden=(8,), latent_dim=4))
        >>> fn(TensorDict({"observation": torch.zeros(2, 3)}, [2])).shape
        torch.Size([2, 1])
    """
    return _ProxyValueFn(net, in_keys)


def check_fade_steps(fade_steps: Sequence[float] | None) -> tuple[float, float] | None:
    """``fade_steps`` as ``(start, end)`` floats; raises ``ValueError`` unless ``0 <= start < end`` (``None`` passes).

    Examples:
        >>> check_fade_steps([10, 30])
        (10.0, 30.0)
    """
    if fade_steps is None:
        return None
    steps = tuple(float(x) for x in fade_steps)
    if len(steps) != 2 or not 0 <= steps[0] < steps[1]:
        raise ValueError(f"fade_steps must be (start, end) with 0 <= start < end, got {tuple(fade_steps)}")
    return steps


def check_execute_steps(execute_steps: int | None, chunk_size: int) -> int | None:
    """``execute_steps`` as an int, ``None`` for a whole chunk (``None`` or ``chunk_size``); raises ``ValueError``
    unless ``1 <= execute_steps <= chunk_size``.

    Examples:
        >>> check_execute_steps(2, 8), check_execute_steps(8, 8)
        (2, None)
    """
    if execute_steps is not None and not 1 <= execute_steps <= chunk_size:
        raise ValueError(f"execute_steps must be in [1, chunk_size={chunk_size}] or None, got {execute_steps}")
    return None if execute_steps in (None, chunk_size) else int(execute_steps)


def _as_value_fn(value: Any) -> Callable[[TensorDictBase], torch.Tensor]:
    if isinstance(value, nn.Module) and hasattr(value, "value") and hasattr(value, "encoder"):
        return proxy_value_fn(value)  # a ProxyValue
    if not callable(value):
        raise TypeError(f"value must be a ProxyValue or a callable td -> V [*B, 1], got {type(value).__name__}")
    return value


class AgenticIntervention(Transform):
    """Agentic recovery in place of the policy's actions when the intervention score fires (Algorithm 1).

    Paper: UniIntervene, Sec. 3.1 and Algorithm 1 (``../shared/paper/uniintervene.tex``).
    Place it **last** in the env (``make_env(..., transforms=[AgenticIntervention(...)])``):
    the inverse pass visits transforms in reverse order, so it sees the raw policy action and
    the transforms before it map the swapped action to env space. See the module docstring
    for the keys it writes and the precedence rule.

    The components are injectable, so tests and ablations can pass tiny fresh networks or
    scripted callables:

    Args:
        value: the frozen proxy value, a :class:`~uniintervene_trl.modules.value.ProxyValue`
            (wrapped with :func:`proxy_value_fn`) or any callable ``td -> V [*B, 1]``.
        intervention: ``td -> td`` writing ``score_key`` (``[*B, 1]``), e.g.
            :func:`~uniintervene_trl.modules.intervention.make_intervention_module`; it reads
            the observation keys, ``action`` (the policy's proposal) and ``value_history``
            (the running-min-max normalized ``V_{t-K..t}``,
            :func:`~uniintervene_trl.data.targets.running_normalize_history` online).
        recovery: ``td -> td`` writing ``recovery_chunk`` ``[*B, H, A]``, e.g.
            :class:`~uniintervene_trl.modules.RecoveryActor`. A chunk with a non-finite
            entry (a tokenizer's ``"hold"`` fallback) is not started.
        memory: a :class:`~uniintervene_trl.recovery.RecoveryMemory` (anything with
            ``retrieve(td, write=False) -> td`` of goal keys), or a
            :class:`~uniintervene_trl.recovery.MemoryRouter` together with ``instruction``;
            ``None``: no goal (a goal-free recovery policy; ``recovery_goal.index`` is -1).
        instruction: the task instruction a ``MemoryRouter`` routes by.
        threshold: ``tau_int``; fire when ``s_int >= threshold`` (paper: 0.5).
        chunk_size: ``H``, the number of actions of a chunk (paper: 8).
        history_len: ``K``; the window holds ``K + 1`` values (paper: 8).
        min_range: the running min-max guard (as
            :func:`~uniintervene_trl.data.targets.running_normalize_history`).
        cooldown: idle steps after a chunk ends (or is aborted) before the trigger may fire
            again (paper U: 0).
        rechunk_threshold: the threshold of the score right after a chunk ended by itself
            (``None``: ``threshold``). Lower than ``threshold``, a stall that the chunk did not
            resolve gets a back-to-back chunk instead of the policy's action.
        stall_threshold: the threshold inside a value stall (``None``: ``threshold``): a stall is
            ``V_t - V_{t - stall_window} < stall_min_rise`` (raw frozen values of the window).
        stall_window: the steps the stall trend looks back (``<= history_len``; shorter than the
            critic's window reacts sooner).
        stall_min_rise: the value rise over ``stall_window`` below which the env is in a stall.
        stall_patience: fire whatever ``s_int`` says once the env has been in a stall for this many
            scored steps in a row (``None``: never). The operator's clock gives a stall 20 steps; a
            stall that starts with the episode (the arm far from the object, ``V`` flat and low)
            keeps ``s_int`` under tau until the operator is about to take over (measured:
            docs/online.md).
        hold_chunks: the most chunks one intervention runs back-to-back (1: the paper's single
            chunk per trigger). The operator holds control until progress rose ``recover_delta``;
            an 8-step chunk that only brings the arm back hands a policy that cannot yet grasp the
            same stall again (measured: docs/online.md).
        hold_rise: the intervention hands back early once ``V`` rose this far above ``V`` at the
            trigger (``None``: it runs all ``hold_chunks``). The trigger is not re-scored while it holds.
        fade_steps: ``(start, end)`` in steps this transform executed (summed over its envs): the
            share of episodes in which the trigger may fire is 1 before ``start``, falls linearly to
            0 at ``end`` and stays 0 (``None``: always 1). Episodes are allotted deterministically
            (an error-diffusion accumulator, no random draw): at a share of 0.5 every other episode
            starting runs without the agent. A policy that the agent relieves of most of the task does
            not learn it alone (measured on RAMInsertion: docs/online.md).
        max_value: no chunk starts (neither a trigger nor a held intervention's next chunk) where the
            frozen ``V_t >= max_value`` (``None``: anywhere). Measured on the held runs' logs: chunks
            started near the goal lose progress and are followed by a takeover (TubeInsertion: 35-73 %
            of the agentic runs started at ``V >= 0.1``, by value bin, against 29 % below; docs/online.md).
        execute_steps: re-decode the running chunk every this many of its steps from the state reached
            (receding horizon: Diffusion Policy's action horizon; ``None`` or ``chunk_size``: each
            chunk runs whole, open-loop, the paper). The re-decoded actions fill the chunk's remaining
            steps, so a chunk still lasts ``chunk_size`` steps, and its retrieved goal is kept for the
            re-decodes (one goal per chunk, as ``run_recovery_trials(execute=k)`` offline). A
            goal-free flow head recovered 0.57 of RAMInsertion's held-out failure states re-decoded
            every 2 steps against 0.27 open-loop (docs/recovery.md).
        suppress_after_human: do not score on the step right after a human step (the
            operator is most likely still in control; an agentic chunk would be aborted).
        write_executed_action: overwrite the root ``action`` in place with the executed one.
        previous_observation_key: where the intervention module finds ``o_{t-1}`` (the
            observation of the previous step; ``o_0`` right after a reset), e.g.
            ``"previous_observation"`` for FA-RL's two-frame failure predictor; ``None``
            (default): not kept.
        record_keys: more ``[*B, 1]`` outputs of the intervention module to write per step,
            NaN where not scored (e.g. ``("risk", "trigger_score")``: the paper's
            ``sigmoid(R_hat)`` is ``sigmoid(risk)``; compare both online).
        score_key, value_key, fired_key, goal_index_key, action_key, intervener_key,
        policy_action_key, executed_action_key: the keys (defaults: the module docstring).

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule as Mod
        >>> from uniintervene_trl.envs import make_env
        >>> value = lambda td: td["observation"][..., :1]
        >>> always = Mod(lambda o: torch.ones(*o.shape[:-1], 1), ["observation"], ["intervention_score"])
        >>> chunk = Mod(lambda o: torch.full((*o.shape[:-1], 8, 7), 0.1), ["observation"], ["recovery_chunk"])
        >>> env = make_env("Reach", transforms=[AgenticIntervention(value, always, chunk)])
        >>> td = env.rollout(10)
        >>> td["next", "intervener"].squeeze(-1).tolist()
        [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]
        >>> td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist()  # one chunk of 8
        [0, 8]
        >>> bool((td["action"] == 0.1).all()), bool((td["next", "policy_action"] == 0.1).any())
        (True, False)
    """

    def __init__(
        self,
        value: Any,
        intervention: TensorDictFn,
        recovery: TensorDictFn,
        memory: Any = None,
        *,
        instruction: str | None = None,
        threshold: float = 0.5,
        chunk_size: int = 8,
        history_len: int = 8,
        min_range: float = 0.1,
        cooldown: int = 0,
        rechunk_threshold: float | None = None,
        stall_threshold: float | None = None,
        stall_window: int = 4,
        stall_min_rise: float = 0.02,
        stall_patience: int | None = None,
        hold_chunks: int = 1,
        hold_rise: float | None = None,
        fade_steps: Sequence[float] | None = None,
        max_value: float | None = None,
        execute_steps: int | None = None,
        suppress_after_human: bool = True,
        write_executed_action: bool = True,
        previous_observation_key: NestedKey | None = None,
        record_keys: Sequence[NestedKey] = (),
        score_key: NestedKey = INTERVENTION_SCORE_KEY,
        value_key: NestedKey = VALUE_KEY,
        fired_key: NestedKey = AGENTIC_FIRED_KEY,
        goal_index_key: NestedKey = GOAL_INDEX_KEY,
        action_key: NestedKey = ACTION_KEY,
        intervener_key: NestedKey = INTERVENER_KEY,
        policy_action_key: NestedKey = POLICY_ACTION_KEY,
        executed_action_key: NestedKey = EXECUTED_ACTION_KEY,
    ):
        super().__init__(in_keys=[], out_keys=[])
        if chunk_size < 1 or history_len < 1 or cooldown < 0:
            raise ValueError("chunk_size and history_len must be >= 1 and cooldown >= 0")
        if stall_patience is not None and stall_patience < 1:
            raise ValueError(f"stall_patience must be >= 1 or None, got {stall_patience}")
        if hold_chunks < 1:
            raise ValueError(f"hold_chunks must be >= 1, got {hold_chunks}")
        if hold_rise is not None and hold_rise <= 0:
            raise ValueError(f"hold_rise must be > 0 or None, got {hold_rise}")
        fade_steps = check_fade_steps(fade_steps)
        self.value_fn = _as_value_fn(value)
        self.intervention = intervention
        self.recovery = recovery
        self.memory = memory
        self.instruction = instruction
        self.threshold = float(threshold)
        self.chunk_size = int(chunk_size)
        self.history_len = int(history_len)
        self.min_range = float(min_range)
        self.cooldown = int(cooldown)
        if not 1 <= stall_window <= history_len:
            raise ValueError(f"stall_window must be in [1, history_len={history_len}], got {stall_window}")
        self.rechunk_threshold = None if rechunk_threshold is None else float(rechunk_threshold)
        self.stall_threshold = None if stall_threshold is None else float(stall_threshold)
        self.stall_window, self.stall_min_rise = int(stall_window), float(stall_min_rise)
        self.stall_patience = None if stall_patience is None else int(stall_patience)
        self.hold_chunks = int(hold_chunks)
        self.hold_rise = None if hold_rise is None else float(hold_rise)
        self.fade_steps = fade_steps
        self.max_value = None if max_value is None else float(max_value)
        self.execute_steps = check_execute_steps(execute_steps, chunk_size)
        self._goal_td: TensorDictBase | None = None  # each env's retrieved goal, kept for the re-decodes
        self.steps_executed = 0  # env steps this transform saw executed (all its envs), the fade's clock
        self._share_credit = 0.0  # the fade's error-diffusion accumulator over starting episodes
        self.suppress_after_human = bool(suppress_after_human)
        self.write_executed_action = bool(write_executed_action)
        self.score_key, self.value_key, self.fired_key = score_key, value_key, fired_key
        self.record_keys = list(record_keys)
        if score_key in self.record_keys:
            raise ValueError(f"record_keys must not repeat score_key {score_key!r}")
        self.goal_index_key, self.action_key = goal_index_key, action_key
        self.intervener_key, self.policy_action_key = intervener_key, policy_action_key
        self.executed_action_key = executed_action_key
        self.previous_observation_key = previous_observation_key
        # per-env state, flat over the env batch ([N] with N = batch numel, 1 for batch [])
        for name in ("_hist", "_lo", "_hi", "_chunk", "_cursor", "_cool", "_goal", "_last_human", "_prev_obs",
                     "_after_chunk", "_hold_left", "_hold_from", "_stalled", "_agent_on"):
            self.register_buffer(name, None, persistent=False)
        self._pending: dict[str, torch.Tensor] | None = None
        self._root_action: torch.Tensor | None = None
        self._wrapper_methods: dict[str, Callable | None] = {}  # looked up once per name

    # ------------------------------------------------------------------ the operator
    def _wrapper_method(self, name: str) -> Callable | None:
        """A method of a Gym wrapper under the parent env (``None`` if there is none; found once).

        ``set_agentic_active`` (the operator: with ``pause_during_agentic`` its stagnation clock
        stands still on agentic steps) and ``set_agentic_readout`` (a person's viewer: it shows the
        value and ``s_int``). Looked up through Gymnasium's public ``get_wrapper_attr`` on the Gym
        env under the parent's ``GymWrapper`` (TorchRL forwards the call). Batched parents
        (``SerialEnv``, ``ParallelEnv``) are not searched: their wrappers never see the calls, so
        both need single envs (the HIL trainer's default; with ``num_workers > 1`` each
        collector worker holds a single env and its own transform).
        """
        if name not in self._wrapper_methods:
            base, method = self.parent.base_env, None
            if self.parent.batch_size.numel() == 1 and hasattr(base, "get_wrapper_attr"):
                try:
                    method = base.get_wrapper_attr(name)
                except AttributeError:  # no such wrapper in the chain
                    pass
            self._wrapper_methods[name] = method
        return self._wrapper_methods[name]

    # ------------------------------------------------------------------ state
    def _init_state(self, n: int, action_dim: int, device, dtype) -> None:
        H, K = self.chunk_size, self.history_len
        self._hist = torch.zeros(n, K + 1, device=device)
        self._lo = torch.zeros(n, device=device)
        self._hi = torch.zeros(n, device=device)
        self._chunk = torch.zeros(n, H, action_dim, device=device, dtype=dtype)
        self._cursor = torch.full((n,), H, dtype=torch.long, device=device)  # H: no chunk
        self._cool = torch.zeros(n, dtype=torch.long, device=device)
        self._goal = torch.full((n,), -1, dtype=torch.long, device=device)
        self._last_human = torch.zeros(n, dtype=torch.bool, device=device)
        self._after_chunk = torch.zeros(n, dtype=torch.bool, device=device)  # a chunk ended by itself last step
        self._hold_left = torch.zeros(n, dtype=torch.long, device=device)  # chunks the intervention may still add
        self._hold_from = torch.zeros(n, device=device)  # V at the trigger of the intervention
        self._stalled = torch.zeros(n, dtype=torch.long, device=device)  # scored steps in a stall in a row
        self._agent_on = torch.ones(n, dtype=torch.bool, device=device)  # the trigger may fire in this episode

    def _ensure_state(self, n: int, device) -> None:
        if self._cursor is not None and self._cursor.numel() == n:
            return
        spec = self.parent.full_action_spec[self.action_key]
        self._init_state(n, spec.shape[-1], device, spec.dtype)

    @property
    def chunk_position(self) -> torch.Tensor | None:
        """Per env (flat), the index of the next chunk action; ``chunk_size`` when no chunk runs."""
        return self._cursor

    def _values(self, td: TensorDictBase, n: int) -> torch.Tensor:
        with torch.no_grad():
            return self.value_fn(td).reshape(n).to(torch.float32)

    def _in_stall(self, idx: torch.Tensor) -> torch.Tensor:
        """Whether the envs ``idx`` are in a value stall: ``V_t - V_{t - stall_window} < stall_min_rise``."""
        return self._hist[idx, -1] - self._hist[idx, -1 - self.stall_window] < self.stall_min_rise

    def _thresholds(self, idx: torch.Tensor) -> torch.Tensor | float:
        """The score threshold of the envs ``idx`` this step: ``threshold``, lowered right after a chunk / in a stall."""
        if self.rechunk_threshold is None and self.stall_threshold is None:
            return self.threshold
        thr = torch.full((idx.numel(),), self.threshold, device=self._cursor.device)
        if self.rechunk_threshold is not None:
            thr = torch.where(self._after_chunk[idx], min(self.threshold, self.rechunk_threshold), thr)
        if self.stall_threshold is not None:
            thr = torch.where(self._in_stall(idx), thr.clamp_max(self.stall_threshold), thr)
        return thr

    @property
    def agent_share(self) -> float:
        """The share of starting episodes in which the trigger may fire now (``fade_steps``; 1 without)."""
        if self.fade_steps is None:
            return 1.0
        start, end = self.fade_steps
        return min(1.0, max(0.0, (end - self.steps_executed) / (end - start)))

    def _allot_episodes(self, mask: torch.Tensor) -> None:
        """Whether the agent may act in each episode starting (``mask``), at the fade's current share."""
        if self.fade_steps is None:
            return
        share = self.agent_share
        for i in mask.nonzero().reshape(-1).tolist():
            self._share_credit += share
            self._agent_on[i] = self._share_credit >= 1.0 - 1e-9
            if self._agent_on[i]:
                self._share_credit -= 1.0

    def _normalized_history(self) -> torch.Tensor:
        span = (self._hi - self._lo).clamp_min(self.min_range)
        return (self._hist - self._lo[:, None]) / span[:, None]

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        if self.parent is None:
            return tensordict_reset
        shape = tensordict_reset.batch_size
        n = shape.numel()
        device = tensordict_reset.device
        self._ensure_state(n, self._cursor.device if self._cursor is not None else device)
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        mask = (torch.ones(n, dtype=torch.bool, device=self._cursor.device) if reset is None
                else reset.reshape(n, -1).any(-1).to(self._cursor.device))
        v = self._values(tensordict_reset, n).to(self._hist.device)
        self._hist = torch.where(mask[:, None], v[:, None].expand_as(self._hist), self._hist)
        self._lo = torch.where(mask, v, self._lo)
        self._hi = torch.where(mask, v, self._hi)
        self._cursor = torch.where(mask, torch.full_like(self._cursor, self.chunk_size), self._cursor)
        self._cool = torch.where(mask, torch.zeros_like(self._cool), self._cool)
        self._goal = torch.where(mask, torch.full_like(self._goal, -1), self._goal)
        self._last_human = self._last_human & ~mask
        self._after_chunk = self._after_chunk & ~mask
        self._hold_left = torch.where(mask, torch.zeros_like(self._hold_left), self._hold_left)
        self._stalled = torch.where(mask, torch.zeros_like(self._stalled), self._stalled)
        self._allot_episodes(mask)
        if self.previous_observation_key is not None:
            obs = tensordict_reset.get(OBSERVATION_KEY).reshape(n, -1).to(self._hist.device)
            if self._prev_obs is None or self._prev_obs.shape != obs.shape:
                self._prev_obs = obs.clone()
            else:
                self._prev_obs = torch.where(mask[:, None], obs, self._prev_obs)
        action = self.parent.full_action_spec[self.action_key]
        tensordict_reset.set(self.value_key, v.reshape(*shape, 1).to(device))
        for key in (self.score_key, *self.record_keys):
            tensordict_reset.set(key, torch.full((*shape, 1), float("nan"), device=device))
        tensordict_reset.set(self.fired_key, torch.zeros(*shape, 1, dtype=torch.bool, device=device))
        tensordict_reset.set(self.goal_index_key, torch.full((*shape, 1), -1, dtype=torch.long, device=device))
        keys = tensordict_reset.keys(True, True)
        if self.intervener_key not in keys:
            tensordict_reset.set(self.intervener_key, torch.zeros(*shape, 1, dtype=torch.long, device=device))
        for key in (self.policy_action_key, self.executed_action_key):
            if key not in keys:
                tensordict_reset.set(key, action.zero().to(device))
        return tensordict_reset

    # ------------------------------------------------------------------ step, input side
    def _retrieve(self, td: TensorDictBase) -> TensorDictBase:
        if self.instruction is not None:
            return self.memory.retrieve(td, self.instruction, write=False)
        return self.memory.retrieve(td, write=False)

    @torch.no_grad()
    def _start_chunks(self, flat: TensorDictBase, idx: torch.Tensor) -> torch.Tensor:
        """Retrieve goals and decode chunks for the envs ``idx``; returns which of them started."""
        work = flat[idx]
        goal = torch.full((idx.numel(),), -1, dtype=torch.long, device=idx.device)
        g = None
        if self.memory is not None:
            g = self._retrieve(work)
            work.update(g)
            if self.goal_index_key in g.keys(True, True):
                goal = g.get(self.goal_index_key).reshape(-1).to(torch.long).to(idx.device)
        chunk = self._decode(work)
        ok = torch.isfinite(chunk).flatten(1).all(-1)
        start = idx[ok]
        self._chunk[start] = chunk[ok]
        self._cursor[start] = 0
        self._goal[start] = goal[ok]
        if g is not None and self.execute_steps is not None:
            n = self._cursor.numel()
            if self._goal_td is None or self._goal_td.batch_size[0] != n:
                self._goal_td = g.apply(lambda x: torch.zeros((n, *x.shape[1:]), dtype=x.dtype, device=x.device),
                                        batch_size=[n])
            self._goal_td[start] = g[ok]
        return ok

    def _decode(self, work: TensorDictBase) -> torch.Tensor:
        chunk = self.recovery(work).get(RECOVERY_CHUNK_KEY)
        H, A = self._chunk.shape[-2:]
        if tuple(chunk.shape[-2:]) != (H, A):
            raise ValueError(f"the recovery chunk has shape {tuple(chunk.shape[-2:])}, expected ({H}, {A})")
        return chunk.reshape(-1, H, A).to(self._chunk)

    @torch.no_grad()
    def _redecode(self, flat: TensorDictBase, idx: torch.Tensor) -> None:
        """Decode new chunks for the running chunks ``idx`` from the state reached, into their remaining steps."""
        work = flat[idx]
        if self._goal_td is not None:
            work.update(self._goal_td[idx])
        new = self._decode(work)
        H, A = self._chunk.shape[-2:]
        cur = self._cursor[idx]
        j = torch.arange(H, device=cur.device)
        src = (j[None] - cur[:, None]).clamp_min(0)  # step j of the chunk takes step j - cursor of the new one
        shifted = new.gather(1, src[..., None].expand(-1, -1, A))
        keep = (j[None] < cur[:, None]) | ~torch.isfinite(new).flatten(1).all(-1)[:, None]  # a bad decode: keep the old
        self._chunk[idx] = torch.where(keep[..., None], self._chunk[idx], shifted)

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.parent is None:  # a replay buffer / model: nothing to swap
            return tensordict
        action = tensordict.get(self.action_key)
        shape = tensordict.batch_size
        n = shape.numel()
        self._ensure_state(n, action.device)
        dev = self._cursor.device
        H = self.chunk_size
        policy = action.detach().reshape(n, -1).clone().to(dev)
        score = torch.full((n,), float("nan"), device=dev)
        recorded = {key: torch.full((n,), float("nan"), device=dev) for key in self.record_keys}
        fired = torch.zeros(n, dtype=torch.bool, device=dev)
        hold = self._after_chunk & (self._hold_left > 0)  # a held intervention's chunk just ended by itself
        if self.hold_rise is not None:
            hold = hold & (self._hist[:, -1] < self._hold_from + self.hold_rise)
        may_start = self._agent_on  # this episode has the agent, and V is under the ceiling
        if self.max_value is not None:
            may_start = may_start & (self._hist[:, -1] < self.max_value)
        hold = hold & may_start
        ended = torch.where(self._after_chunk, torch.zeros_like(self._hold_left), self._hold_left)
        self._hold_left = torch.where(hold, self._hold_left - 1, ended)  # an intervention that hands back is over
        can_fire = (self._cursor >= H) & (self._cool <= 0) & ~hold & may_start
        if self.suppress_after_human:
            can_fire = can_fire & ~self._last_human
        idle = self._cursor >= H
        trigger = torch.zeros(n, dtype=torch.bool, device=dev)  # the score fired: a new intervention
        redecode = torch.zeros(n, dtype=torch.bool, device=dev)  # a running chunk re-decoded on this step
        if self.execute_steps is not None:
            redecode = (self._cursor > 0) & (self._cursor < H) & (self._cursor % self.execute_steps == 0)
        if bool(can_fire.any() | hold.any() | redecode.any()):
            flat = tensordict.exclude("next").reshape(n) if len(shape) != 1 else tensordict.exclude("next")
        if bool(can_fire.any()):
            idx = can_fire.nonzero().squeeze(-1)
            work = flat[idx]
            work.set(VALUE_HISTORY_KEY, self._normalized_history()[idx])
            work.set(self.action_key, policy[idx].to(action.dtype))
            if self.previous_observation_key is not None:
                work.set(self.previous_observation_key, self._prev_obs[idx].to(work.get(OBSERVATION_KEY)))
            with torch.no_grad():
                out = self.intervention(work)
            s = out.get(self.score_key).reshape(-1).to(torch.float32).to(dev)
            score[idx] = s
            for key, buf in recorded.items():
                buf[idx] = out.get(key).reshape(-1).to(torch.float32).to(dev)
            fire = s >= self._thresholds(idx)
            if self.stall_patience is not None:
                self._stalled[idx] = torch.where(self._in_stall(idx), self._stalled[idx] + 1, 0)
                fire = fire | (self._stalled[idx] >= self.stall_patience)
            trigger[idx[fire]] = True
        start = trigger | hold  # a held intervention's next chunk starts unscored
        if bool(redecode.any()):
            self._redecode(flat, redecode.nonzero().squeeze(-1))
        if bool(start.any()):
            sidx = start.nonzero().squeeze(-1)
            fired[sidx] = self._start_chunks(flat, sidx)
            new = trigger & fired
            self._stalled = torch.where(trigger, torch.zeros_like(self._stalled), self._stalled)
            self._hold_left = torch.where(new, torch.full_like(self._hold_left, self.hold_chunks - 1),
                                          torch.where(hold & ~fired, torch.zeros_like(self._hold_left), self._hold_left))
            self._hold_from = torch.where(new, self._hist[:, -1], self._hold_from)
        # cooldown runs on idle steps that did not start a chunk
        self._cool = torch.where(idle & ~fired, (self._cool - 1).clamp_min(0), self._cool)
        active = self._cursor < H
        setter = self._wrapper_method("set_agentic_active")
        if setter is not None:  # a single env: tell its operator whether this step is agentic
            setter(bool(active[0]))
        readout = self._wrapper_method("set_agentic_readout")
        if readout is not None:  # a person's viewer: what the trigger sees on this step
            readout(bool(active[0]), float(self._hist[0, -1]), float(score[0]), bool(fired[0]))
        pos = self._cursor.clamp_max(H - 1)
        step_action = self._chunk[torch.arange(n, device=dev), pos]
        executed = torch.where(active[:, None], step_action, policy.to(step_action.dtype))
        self._cursor = torch.where(active, self._cursor + 1, self._cursor)
        finished = active & (self._cursor >= H)
        self._cool = torch.where(finished, torch.full_like(self._cool, self.cooldown), self._cool)
        self._after_chunk = finished
        self._pending = {"policy": policy, "swapped": active, "executed": executed, "score": score,
                         "fired": fired, "recorded": recorded, "goal": torch.where(active, self._goal, torch.full_like(self._goal, -1))}
        self._root_action = action
        tensordict.set(self.action_key, executed.reshape(action.shape).to(action))
        return tensordict

    # ------------------------------------------------------------------ step, output side
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        p, self._pending = self._pending, None
        if self.parent is None or p is None:
            return next_tensordict
        shape = next_tensordict.batch_size
        n = shape.numel()
        dev = self._cursor.device
        out_dev = next_tensordict.device
        keys = next_tensordict.keys(True, True)
        reported = (next_tensordict.get(self.intervener_key).reshape(n).to(torch.long).to(dev)
                    if self.intervener_key in keys else torch.zeros(n, dtype=torch.long, device=dev))
        human = reported == int(Intervener.HUMAN)
        agent = p["swapped"] & ~human
        who = torch.where(human, torch.full_like(reported, int(Intervener.HUMAN)),
                          torch.where(agent, torch.full_like(reported, int(Intervener.AGENT)), reported))
        next_tensordict.set(self.intervener_key, who.reshape(*shape, 1).to(out_dev))
        policy = p["policy"]
        next_tensordict.set(self.policy_action_key, policy.reshape(*shape, -1).to(out_dev))
        if self.executed_action_key in keys:
            executed = next_tensordict.get(self.executed_action_key)
        else:
            executed = p["executed"].reshape(*shape, -1).to(out_dev)
            next_tensordict.set(self.executed_action_key, executed)
        root = self._root_action
        self._root_action = None
        if self.write_executed_action and root is not None:
            with torch.no_grad():
                root.copy_(executed.reshape(root.shape).to(root))
        # a human takeover aborts the chunk (precedence human > agentic)
        self.steps_executed += n
        aborted = human & (self._cursor < self.chunk_size)
        self._cursor = torch.where(human, torch.full_like(self._cursor, self.chunk_size), self._cursor)
        self._cool = torch.where(aborted, torch.full_like(self._cool, self.cooldown), self._cool)
        self._last_human = human
        self._after_chunk = self._after_chunk & ~human
        self._hold_left = torch.where(human, torch.zeros_like(self._hold_left), self._hold_left)
        self._stalled = torch.where(human, torch.zeros_like(self._stalled), self._stalled)
        # V(o_{t+1}) enters the history of the next step
        v = self._values(next_tensordict, n).to(dev)
        self._hist = torch.cat([self._hist[:, 1:], v[:, None]], -1)
        self._lo = torch.minimum(self._lo, v)
        self._hi = torch.maximum(self._hi, v)
        next_tensordict.set(self.value_key, v.reshape(*shape, 1).to(out_dev))
        if self.previous_observation_key is not None:  # o_t is the previous observation of step t + 1
            self._prev_obs = tensordict.get(OBSERVATION_KEY).reshape(n, -1).to(dev).clone()
        next_tensordict.set(self.score_key, p["score"].reshape(*shape, 1).to(out_dev))
        for key, val in p["recorded"].items():
            next_tensordict.set(key, val.reshape(*shape, 1).to(out_dev))
        next_tensordict.set(self.fired_key, p["fired"].reshape(*shape, 1).to(out_dev))
        next_tensordict.set(self.goal_index_key, p["goal"].reshape(*shape, 1).to(out_dev))
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The identity: the transform acts on env steps only (not on stored data)."""
        return tensordict

    # ------------------------------------------------------------------ specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec.shape
        device = observation_spec.device
        observation_spec[self.value_key] = Unbounded(shape=(*shape, 1), dtype=torch.float32, device=device)
        for key in (self.score_key, *self.record_keys):
            observation_spec[key] = Unbounded(shape=(*shape, 1), dtype=torch.float32, device=device)
        observation_spec[self.fired_key] = Binary(n=1, shape=(*shape, 1), dtype=torch.bool, device=device)
        head = self.goal_index_key[0] if isinstance(self.goal_index_key, tuple) else None
        if head is not None and head not in observation_spec.keys():
            observation_spec[head] = Composite(shape=shape, device=device)
        observation_spec[self.goal_index_key] = Unbounded(shape=(*shape, 1), dtype=torch.long, device=device)
        keys = observation_spec.keys(True, True)
        if self.intervener_key not in keys:
            observation_spec[self.intervener_key] = Unbounded(shape=(*shape, 1), dtype=torch.long, device=device)
        if self.parent is not None:
            action = self.parent.full_action_spec[self.action_key]
            for key in (self.policy_action_key, self.executed_action_key):
                if key not in keys:
                    observation_spec[key] = Unbounded(shape=action.shape, dtype=action.dtype, device=device)
        return observation_spec

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(threshold={self.threshold}, chunk_size={self.chunk_size}, "
                f"rechunk_threshold={self.rechunk_threshold}, stall_threshold={self.stall_threshold}, "
                f"stall_patience={self.stall_patience}, hold_chunks={self.hold_chunks}, hold_rise={self.hold_rise}, "
                f"fade_steps={self.fade_steps}, max_value={self.max_value}, "
                f"history_len={self.history_len}, cooldown={self.cooldown}, memory={self.memory is not None})")
