"""Online outcome of agentic recovery chunks: did the human still have to take over?"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["chunk_outcomes"]

_AGENT, _HUMAN = 1, 2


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
