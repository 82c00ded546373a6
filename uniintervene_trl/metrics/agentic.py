"""Online outcome of agentic recovery chunks: did the human still have to take over?"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["TAKEOVER_REASONS", "chunk_outcomes", "takeover_reasons", "takeover_sources", "trigger_delays"]

_AGENT, _HUMAN = 1, 2
#: why the simulated operator took over (``ur7e_envs.operator``), and ``unmatched``: a logged takeover
#: the replay did not take (an unsafe step, which the log does not keep, or a person's takeover)
TAKEOVER_REASONS: tuple[str, ...] = ("stagnation", "regression", "unsafe", "unmatched")


def chunk_outcomes(intervener: Sequence[int], fired: Sequence[bool], horizon: int = 20) -> dict[str, int]:
    """Count the agentic chunks of one episode and those after which no human took over.

    A chunk starts at a step where ``fired`` is true and runs while ``intervener`` is 1. It is
    **aborted** when the step that ends it is a human step, and **recovered** when no human
    step follows within ``horizon`` steps of its end (an episode that ends first counts as
    recovered: nobody took over). This is the online autonomous-recovery rate of issue 13
    (the paper has none).

    Args:
        intervener: per step 0 (policy), 1 (agentic) or 2 (human).
        fired: per step, whether a chunk started.
        horizon: steps after a chunk in which a takeover counts against it (20).

    Returns:
        ``chunks``, ``recovered``, ``aborted`` (human took over inside the chunk) and
        ``agent_steps``.

    Examples:
        >>> chunk_outcomes([0, 1, 1, 0, 0, 1, 1, 2, 2], [0, 1, 0, 0, 0, 1, 0, 0, 0], horizon=3)
        {'chunks': 2, 'recovered': 1, 'aborted': 1, 'agent_steps': 4}
        >>> chunk_outcomes([0, 1, 1, 0, 0, 2], [0, 1, 0, 0, 0, 0], horizon=3)["recovered"]
        0
    """
    who = np.asarray(intervener, dtype=np.int64).reshape(-1)
    starts = np.flatnonzero(np.asarray(fired, dtype=bool).reshape(-1))
    if who.shape[0] != np.asarray(fired).reshape(-1).shape[0]:
        raise ValueError(f"intervener ({who.shape[0]} steps) and fired ({np.asarray(fired).size}) differ in length")
    recovered = aborted = 0
    for s in starts:
        e = s
        while e < len(who) and who[e] == _AGENT:
            e += 1
        if e < len(who) and who[e] == _HUMAN:
            aborted += 1
            continue
        if not (who[e:e + horizon] == _HUMAN).any():
            recovered += 1
    return {"chunks": int(len(starts)), "recovered": int(recovered), "aborted": int(aborted),
            "agent_steps": int((who == _AGENT).sum())}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[(start, end)]`` (end exclusive) of the runs of true values."""
    out, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(mask)))
    return out


def takeover_sources(intervener: Sequence[int], progress: Sequence[float], horizon: int = 20,
                     rising: float = 0.04) -> dict[str, int]:
    """Where the human steps of one episode come from, and what the agentic runs did.

    Takeovers (runs of human steps) are split by what preceded them within ``horizon``
    steps: ``after_recovery`` (an agentic run ended there: the recovery did not hold, or
    the human aborted it) or ``without_recovery`` (the trigger did not fire in time).
    Agentic runs (consecutive agentic steps; back-to-back chunks form one run) are
    ``aborted`` (a human step ends them), ``followed`` (a takeover starts within
    ``horizon`` steps after them), or ``held`` (neither); ``unneeded`` counts runs that began
    while the privileged progress was rising (>= ``rising`` over the 8 steps before): the
    trigger fired on a productive policy.

    Args:
        intervener: per step 0 / 1 / 2.
        progress: per step, the privileged task progress after the step.
        horizon: the look-back / look-ahead in steps.
        rising: the progress rise of a productive stretch.

    Examples:
        >>> takeover_sources([0, 1, 1, 2, 2, 0, 0, 0, 2], [0, .1, .1, .1, .3, .3, .3, .3, .3], horizon=2)
        {'takeovers': 2, 'human_steps': 3, 'after_recovery': 1, 'without_recovery': 1, 'human_after_recovery': 2, 'agentic_runs': 1, 'aborted': 1, 'followed': 0, 'held': 0, 'unneeded': 0}
    """
    who = np.asarray(intervener, dtype=np.int64).reshape(-1)
    prog = np.asarray(progress, dtype=np.float64).reshape(-1)
    human_runs, agent_runs = _runs(who == _HUMAN), _runs(who == _AGENT)
    ends = np.array([e for _, e in agent_runs], dtype=np.int64)
    after = [(s, e) for s, e in human_runs if ends.size and ((ends <= s) & (ends >= s - horizon)).any()]
    out = {"takeovers": len(human_runs), "human_steps": int((who == _HUMAN).sum()), "after_recovery": len(after),
           "without_recovery": len(human_runs) - len(after), "human_after_recovery": int(sum(e - s for s, e in after)),
           "agentic_runs": len(agent_runs), "aborted": 0, "followed": 0, "held": 0, "unneeded": 0}
    for s, e in agent_runs:
        if e < len(who) and who[e] == _HUMAN:
            out["aborted"] += 1
        elif (who[e:e + horizon] == _HUMAN).any():
            out["followed"] += 1
        else:
            out["held"] += 1
        before = prog[max(s - 8, 0):s]
        if before.size >= 2 and before[-1] - before[0] >= rising:
            out["unneeded"] += 1
    return out


def trigger_delays(intervener: Sequence[int], progress: Sequence[float], fired: Sequence[bool] | None = None,
                   min_progress: float = 0.04) -> dict[str, list[int] | int]:
    """How late the trigger fires in a stall: steps from the stagnation clock's start to the chunk (issue 21 item 4).

    Replays the simulated operator's stagnation clock (``ur7e_envs.operator``) over the policy's
    steps: it starts when the policy gets control (episode start, the end of a takeover or of a
    chunk) and restarts at every rise of the privileged progress by ``min_progress`` (the
    operator's default). A stall ends with a chunk (its delay is the chunk's start minus the
    clock's start; a chunk right after a chunk: 0) or with a human takeover before any chunk
    (``missed``: the trigger came too late or not at all).

    Args:
        intervener: per step 0 (policy), 1 (agentic) or 2 (human).
        progress: per step, the privileged task progress after the step.
        fired: per step, whether a chunk started (``None``: the first step of each agentic run,
            so back-to-back chunks count once).
        min_progress: the progress rise that restarts the clock.

    Returns:
        ``delays`` (one per chunk that ended a stall, in steps) and ``missed``.

    Examples:
        >>> trigger_delays([0, 0, 0, 0, 1, 1, 0, 0, 2, 2], [0, .1, .1, .1, .1, .1, .1, .1, .1, .1])
        {'delays': [2], 'missed': 1}
    """
    who = np.asarray(intervener, dtype=np.int64).reshape(-1)
    prog = np.asarray(progress, dtype=np.float64).reshape(-1)
    if fired is None:
        starts = (who == _AGENT) & np.concatenate([[True], who[:-1] != _AGENT])
    else:
        starts = np.asarray(fired, dtype=bool).reshape(-1)
    if not (who.shape == prog.shape == starts.shape):
        raise ValueError(f"intervener, progress and fired differ in length: {who.shape}, {prog.shape}, {starts.shape}")
    delays: list[int] = []
    missed = 0
    onset: int | None = None
    reference = 0.0
    for t in range(len(who)):
        if starts[t]:
            if onset is not None:
                delays.append(t - onset)
            elif t and who[t - 1] == _AGENT:  # a back-to-back chunk: the clock started at the last one's end
                delays.append(0)
            onset = None
        elif who[t] == _HUMAN:
            if onset is not None:
                missed += 1
            onset = None
        elif who[t] == _AGENT:
            continue
        elif onset is None:  # the policy gets control: the clock starts
            onset, reference = t, prog[t - 1] if t else 0.0
            if prog[t] >= reference + min_progress:
                onset, reference = t + 1, prog[t]
        elif prog[t] >= reference + min_progress:  # progress: the clock restarts after this step
            onset, reference = t + 1, prog[t]
    return {"delays": delays, "missed": missed}


def takeover_reasons(intervener: Sequence[int], progress: Sequence[float], success: Sequence[bool],
                     operator: Any = None, start_progress: float = 0.0) -> dict[str, int]:
    """Why each human takeover of one logged episode began: the simulated operator replayed on its progress.

    Feeds the logged privileged progress (and the agentic steps, for ``pause_during_agentic``) to
    a fresh :class:`ur7e_envs.operator.SimulatedOperator` and reads its ``reason`` at every logged
    takeover: ``stagnation`` (no rise of ``min_progress`` above the clock's reference for the
    patience: a chunk that only restores lost progress does not reset it), ``regression`` (progress
    fell ``regress_tolerance`` below the episode's best: no trigger can pre-empt it once it
    happened) or ``unmatched`` (the replay had not taken over: an unsafe step, not logged).

    Args:
        intervener: per step 0 (policy), 1 (agentic) or 2 (human).
        progress: per step, the privileged progress after the step.
        success: per step, whether the task was solved.
        operator: the run's ``OperatorConfig`` (or its dict; ``None``: the defaults).
        start_progress: the progress at reset (the log keeps the steps' only; ~0 on every task).

    Returns:
        per reason ``r``: ``takeovers_<r>`` and ``human_steps_<r>`` (the steps of those takeovers);
        ``takeovers_regression_agentic`` / ``human_steps_regression_agentic``: the regressions in
        whose fall (from the episode's best step to the operator noticing) an agentic step ran.

    Examples:
        >>> out = takeover_reasons([0] * 23 + [2] * 8, [0.0] * 31, [False] * 31)
        >>> out["takeovers_stagnation"], out["human_steps_stagnation"], out["takeovers_regression"]
        (1, 8, 0)
        >>> takeover_reasons([0, 1, 1, 0, 0, 0, 2], [0.3, 0.5, 0.2, 0.2, 0.2, 0.2, 0.5], [False] * 7)[
        ...     "takeovers_regression_agentic"]
        1
    """
    from ur7e_envs.operator import OperatorConfig, OperatorPhase, SimulatedOperator

    if operator is None or isinstance(operator, dict):  # a run's config holds the overrides, as the trainer reads them
        operator = OperatorConfig(**(operator or {}))
    who = np.asarray(intervener, dtype=np.int64).reshape(-1)
    prog = np.asarray(progress, dtype=np.float64).reshape(-1)
    done = np.asarray(success, dtype=bool).reshape(-1)
    if not (who.shape == prog.shape == done.shape):
        raise ValueError(f"intervener, progress and success differ in length: {who.shape}, {prog.shape}, {done.shape}")
    out = {f"{kind}_{r}": 0 for r in (*TAKEOVER_REASONS, "regression_agentic") for kind in ("takeovers", "human_steps")}
    op = SimulatedOperator(operator)
    op.reset(0)
    op.observe(start_progress, False, False)
    notice = 0
    for t in range(len(who)):
        op.agentic_active = bool(who[t] == _AGENT)
        watching = op.phase == OperatorPhase.WATCHING
        op.observe(float(prog[t]), False, bool(done[t]))
        if watching and op.phase != OperatorPhase.WATCHING:  # the operator noticed on this step
            notice = t
        if t + 1 < len(who) and who[t + 1] == _HUMAN and who[t] != _HUMAN:
            reason = op.reason if op.intervening and op.reason in TAKEOVER_REASONS else "unmatched"
            end = t + 1
            while end < len(who) and who[end] == _HUMAN:
                end += 1
            out[f"takeovers_{reason}"] += 1
            out[f"human_steps_{reason}"] += end - t - 1
            best = int(np.argmax(prog[:notice + 1]))
            if reason == "regression" and (who[best + 1:notice + 1] == _AGENT).any():
                out["takeovers_regression_agentic"] += 1
                out["human_steps_regression_agentic"] += end - t - 1
    return out
