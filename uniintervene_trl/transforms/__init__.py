"""TorchRL env transforms of UniIntervene: the agentic intervention (paper Algorithm 1).

:class:`AgenticIntervention` is placed last in a UR7e env (``make_env(..., transforms=[...])``):
it scores the intervention module on every step, swaps in a recovery chunk when the score
reaches ``tau`` and is the one place that decides who acted on a step, human > agentic >
policy (``("next", "intervener")``, values of :class:`~ur7e_envs.types.Intervener`).
"""

from __future__ import annotations

from .agentic import (
    AGENTIC_FIRED_KEY,
    INTERVENTION_SCORE_KEY,
    VALUE_KEY,
    AgenticIntervention,
    proxy_value_fn,
)

__all__ = [
    "AGENTIC_FIRED_KEY",
    "INTERVENTION_SCORE_KEY",
    "VALUE_KEY",
    "AgenticIntervention",
    "proxy_value_fn",
]
