"""Losses of the intervention module (Sec. 3.2-3.3).

``L = w_fut L_fut + w_q L_Q + w_v L_value + w_risk L_risk + w_trig L_trigger`` (all weights
1.0, Appendix Table "intervention module architecture and training settings"):

* ``L_fut`` (Eq. 3): L2-normalized MSE between ``z_hat_{t+1}`` and a FROZEN target encoder
  applied to ``o_{t+1}`` (default: the frozen proxy value's encoder; pluggable), i.e.
  ``|| z_hat/|z_hat| - z/|z| ||^2 = 2 - 2 cos`` per step;
* ``L_Q`` (Eq. 4): ``sum_k rho_beta(q_k - q*_t)`` with ``q*_t = V(o_{t+1})`` of the frozen
  proxy value;
* ``L_value``: ``rho_beta(V_aux(h_t) - V(o_t))`` (the auxiliary current-value head);
* ``L_risk`` (Eq. 6): ``rho_beta(R_hat_t - R_t)``, ``R_t`` of Eq. (5) on the per-episode
  min-max normalized proxy value (:func:`uniintervene_trl.data.labels.temporal_value_risk`);
* ``L_trigger``: the binary focal loss (alpha 0.75, gamma 2) against the mined labels
  (:func:`uniintervene_trl.data.labels.mine_trigger_labels` on the normalized value).

All targets are computed once by
:func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data` under ``no_grad`` from
a frozen :class:`~uniintervene_trl.modules.value.ProxyValue`, so training batches are plain
TensorDicts.

Where the rest went: the target preparation (``TargetConfig``, ``prepare_intervention_data``,
``running_normalize_history``) is in :mod:`uniintervene_trl.data`, the training loop and its
evaluation (``InterventionTrainConfig``, ``train_intervention``, ``fit_normalization``,
``evaluate_intervention``) in :mod:`uniintervene_trl.trainers.intervention`, the label report
in :mod:`uniintervene_trl.metrics.intervention`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from ..data.critic_targets import INTERVENTION_TARGET_KEYS
from ..modules.intervention import INTERVENTION_OUT_KEYS, InterventionNet, make_intervention_module
from ._keyed import KeyedLossModule
from .losses import binary_focal_loss

__all__ = [
    "InterventionLoss",
    "InterventionLossConfig",
    "normalized_mse",
]


def normalized_mse(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Per-sample L2-normalized squared distance ``|| p/|p| - t/|t| ||^2`` (``= 2 - 2 cos``), ``[...]``.

    The future loss of Eq. (3): it measures directional agreement in latent space, not
    magnitude (Appendix "Latent Future Prediction").

    Examples:
        >>> normalized_mse(torch.tensor([[2.0, 0.0]]), torch.tensor([[0.0, 3.0]]))
        tensor([2.])
        >>> normalized_mse(torch.tensor([[1.0, 1.0]]), torch.tensor([[5.0, 5.0]])).abs().item() < 1e-6
        True
    """
    return (F.normalize(pred, dim=-1, eps=eps) - F.normalize(target, dim=-1, eps=eps)).pow(2).sum(-1)


@dataclass(frozen=True)
class InterventionLossConfig:
    """Weights and shapes of the intervention losses (all weights 1.0 as in the paper).

    Args:
        future_weight: weight of ``L_fut`` (Eq. 3).
        q_weight: weight of ``L_Q`` (Eq. 4).
        value_weight: weight of the auxiliary current-value loss.
        risk_weight: weight of ``L_risk`` (Eq. 6).
        trigger_weight: weight of the trigger focal loss.
        beta: Smooth-L1 transition ``rho_beta`` of the Q, value and risk losses (the paper
            leaves it open; 1.0, PyTorch's default, so the value-scale errors are quadratic).
        risk_scale: ``R_t`` is regressed as ``risk_scale * R_t`` (1.0: the paper's target;
            the sign, which is all ``sigmoid(R_hat) >= 0.5`` reads, is unchanged by it).
        focal_alpha: focal-loss weight of the positives (0.75).
        focal_gamma: focal-loss focusing exponent (2.0).

    Examples:
        >>> InterventionLossConfig().focal_alpha
        0.75
    """

    future_weight: float = 1.0
    q_weight: float = 1.0
    value_weight: float = 1.0
    risk_weight: float = 1.0
    trigger_weight: float = 1.0
    beta: float = 1.0
    risk_scale: float = 1.0
    focal_alpha: float = 0.75
    focal_gamma: float = 2.0


class InterventionLoss(KeyedLossModule):
    """The summed intervention loss over a batch of prepared steps (a TorchRL ``LossModule``).

    Runs the intervention TensorDict module on (a shallow copy of) the batch and returns a
    TensorDict with each weighted term (``loss_future``, ``loss_q``, ``loss_value``,
    ``loss_risk``, ``loss_trigger``; the terms of heads an ablation removed are absent) and
    their sum ``loss``.

    The keys it reads (the module's outputs and the targets of
    :func:`~uniintervene_trl.data.critic_targets.prepare_intervention_data`) are configurable
    with :meth:`set_keys` (see
    :class:`_AcceptedKeys`); a module built with other output keys needs the matching
    ``set_keys`` (:meth:`module_out_keys` gives the ``out_keys`` argument of
    :func:`~uniintervene_trl.modules.intervention.make_intervention_module` for the
    configured keys).

    Args:
        intervention_network: the intervention TensorDictModule (:func:`make_intervention_module`).
        config: the weights (:class:`InterventionLossConfig`).

    Examples:
        >>> from uniintervene_trl.modules.intervention import InterventionConfig
        >>> net = InterventionNet(InterventionConfig(state_dim=4, hidden=(16,), latent_dim=8, head_hidden=8))
        >>> td = TensorDict({"observation": torch.randn(5, 4), "action": torch.randn(5, 7),
        ...     "value_history": torch.rand(5, 9), "target_latent": torch.randn(5, 8), "q_target": torch.rand(5, 1),
        ...     "value_target": torch.rand(5, 1), "tvr_risk": torch.randn(5, 1),
        ...     "trigger_label": torch.ones(5, 1)}, [5])
        >>> loss = InterventionLoss(make_intervention_module(net))
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss', 'loss_future', 'loss_q', 'loss_risk', 'loss_trigger', 'loss_value']
        >>> loss.set_keys(trigger_label="mined_label")
        >>> "mined_label" in loss.in_keys
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Maintains default values for all configurable tensordict keys.

        This class defines which tensordict keys can be set using
        ``.set_keys(key_name=key_value)`` and their default values.

        Attributes:
            future (NestedKey): the predicted future latent ``z_hat_{t+1}`` (module output).
                Defaults to ``"future_latent"``.
            q_heads (NestedKey): the twin Q heads ``(q1, q2)`` (module output). Defaults to ``"q_heads"``.
            value_aux (NestedKey): the auxiliary current-value head (module output). Defaults to
                ``"value_aux"``.
            risk (NestedKey): the raw risk ``R_hat`` (module output). Defaults to ``"risk"``.
            trigger_logit (NestedKey): the trigger logit (module output). Defaults to ``"trigger_logit"``.
            trigger_score (NestedKey): the trigger probability (module output). Defaults to
                ``"trigger_score"``.
            score (NestedKey): the online score ``s_int`` (module output). Defaults to
                ``"intervention_score"``.
            target_latent (NestedKey): the frozen target encoder on ``o_{t+1}``. Defaults to
                ``"target_latent"``.
            q_target (NestedKey): ``q*_t = V(o_{t+1})``. Defaults to ``"q_target"``.
            value_target (NestedKey): ``V(o_t)``. Defaults to ``"value_target"``.
            risk_target (NestedKey): ``R_t`` of Eq. (5). Defaults to ``"tvr_risk"``.
            trigger_label (NestedKey): the mined trigger label. Defaults to ``"trigger_label"``.
        """

        future: NestedKey = INTERVENTION_OUT_KEYS["future"]
        q_heads: NestedKey = INTERVENTION_OUT_KEYS["q_heads"]
        value_aux: NestedKey = INTERVENTION_OUT_KEYS["value_aux"]
        risk: NestedKey = INTERVENTION_OUT_KEYS["risk"]
        trigger_logit: NestedKey = INTERVENTION_OUT_KEYS["trigger_logit"]
        trigger_score: NestedKey = INTERVENTION_OUT_KEYS["trigger_score"]
        score: NestedKey = INTERVENTION_OUT_KEYS["score"]
        target_latent: NestedKey = INTERVENTION_TARGET_KEYS["latent"]
        q_target: NestedKey = INTERVENTION_TARGET_KEYS["q"]
        value_target: NestedKey = INTERVENTION_TARGET_KEYS["value"]
        risk_target: NestedKey = INTERVENTION_TARGET_KEYS["risk"]
        trigger_label: NestedKey = INTERVENTION_TARGET_KEYS["label"]

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    #: module output roles (:data:`INTERVENTION_OUT_KEYS`) that are tensor keys of the loss
    _OUTPUT_ROLES = ("future", "q_heads", "value_aux", "risk", "trigger_logit", "trigger_score", "score")

    def __init__(self, intervention_network: TensorDictModuleBase, config: InterventionLossConfig | None = None):
        super().__init__()
        self.intervention_network = intervention_network
        self.config = config or InterventionLossConfig()
        self._out_keys: list[str] | None = None

    @classmethod
    def from_net(cls, net: InterventionNet, config: InterventionLossConfig | None = None, *,
                 keys: Mapping[str, NestedKey] | None = None,
                 in_keys: Sequence[NestedKey] | None = None) -> InterventionLoss:
        """The loss over :func:`make_intervention_module` of ``net``, with the module's outputs
        written where the loss reads them.

        Args:
            net: the network.
            config: the weights.
            keys: :meth:`set_keys` arguments (module outputs and targets).
            in_keys: the module's inputs (default
                :func:`~uniintervene_trl.modules.intervention.default_in_keys`).

        Examples:
            >>> from uniintervene_trl.modules.intervention import InterventionConfig
            >>> net = InterventionNet(InterventionConfig(state_dim=2, hidden=(8,), latent_dim=4, head_hidden=4))
            >>> loss = InterventionLoss.from_net(net, keys={"score": ("critic", "score")})
            >>> ("critic", "score") in loss.module.out_keys
            True
        """
        loss = cls(make_intervention_module(net, in_keys), config)
        if keys:
            loss.set_keys(**keys)
            loss.intervention_network = make_intervention_module(net, in_keys, loss.module_out_keys())
        return loss

    @property
    def module(self) -> TensorDictModuleBase:
        """The intervention TensorDict module (alias of :attr:`intervention_network`)."""
        return self.intervention_network

    def module_out_keys(self) -> dict[str, NestedKey]:
        """The module's output keys by role under the configured keys (``out_keys`` of
        :func:`~uniintervene_trl.modules.intervention.make_intervention_module`)."""
        return {**INTERVENTION_OUT_KEYS, **{r: getattr(self.tensor_keys, r) for r in self._OUTPUT_ROLES}}

    def _set_in_keys(self) -> None:
        tk = self.tensor_keys
        targets = [tk.target_latent, tk.q_target, tk.value_target, tk.risk_target, tk.trigger_label]
        self._in_keys = list(dict.fromkeys([*getattr(self.intervention_network, "in_keys", []), *targets]))

    @property
    def out_keys(self) -> list[str]:
        """The entries :meth:`forward` may return (the ablated heads' terms are left out)."""
        if self._out_keys is None:
            self._out_keys = ["loss", "loss_future", "loss_q", "loss_value", "loss_risk", "loss_trigger"]
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values: list[str]) -> None:
        self._out_keys = values

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """Run the module on a shallow copy of ``tensordict`` and return :meth:`loss_terms`."""
        return self.loss_terms(self.intervention_network(tensordict.clone(False)))

    def loss_terms(self, td: TensorDictBase) -> TensorDict:
        """The loss of a batch the module has already run on (its outputs and the targets)."""
        c, tk = self.config, self.tensor_keys
        terms: dict[str, torch.Tensor] = {}
        keys = td.keys(True, True)
        if tk.future in keys:
            terms["loss_future"] = c.future_weight * normalized_mse(td[tk.future], td[tk.target_latent]).mean()
        if tk.q_heads in keys:
            qs = td[tk.q_heads]
            target = td[tk.q_target].expand_as(qs)
            terms["loss_q"] = c.q_weight * F.smooth_l1_loss(qs, target, beta=c.beta, reduction="none").sum(-1).mean()
            terms["loss_value"] = c.value_weight * F.smooth_l1_loss(td[tk.value_aux], td[tk.value_target], beta=c.beta)
        terms["loss_risk"] = c.risk_weight * F.smooth_l1_loss(td[tk.risk], c.risk_scale * td[tk.risk_target],
                                                              beta=c.beta)
        terms["loss_trigger"] = c.trigger_weight * binary_focal_loss(
            td[tk.trigger_logit], td[tk.trigger_label], alpha=c.focal_alpha, gamma=c.focal_gamma)
        out = TensorDict(terms, [])
        out["loss"] = sum(terms.values())
        return out
