"""Artifacts written by earlier code keep loading and give the same loss values and gradients.

``tests/data/artifacts/`` holds a proxy-value and an intervention artifact, two fixed batches and
every loss entry on them, all written by the code before the losses became TorchRL
``LossModule`` s (see the README there).

The references were written on another machine: float32 sums taken in another order by other
CPU kernels (AVX-512 or AVX2 BLAS, vectorized reductions) differ in the last bits, so the values
are compared with tolerances, not bit for bit. Measured on an AMD EPYC (AVX2) against the stored
values: loss entries differ by at most 8.9e-7 relative, sums of squared gradients by 9.5e-7
relative, gradient sums by 4.6e-7 relative or, where they cancel to ~0, 2e-8 of the gradient's scale
``sqrt(numel * sum g^2)``.
The tolerances below leave a ~10x margin over that spread and are ~100x below what a real
change does (a loss weight moved by 1e-3 changes its terms by 1e-3 relative).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.modules.intervention import load_intervention, make_intervention_module
from uniintervene_trl.modules.value import load_proxy_value
from uniintervene_trl.objectives.intervention import InterventionLoss
from uniintervene_trl.objectives.proxy_value import ProxyValueLoss, ProxyValueLossConfig

ART = Path(__file__).resolve().parents[1] / "data" / "artifacts"
REF = json.loads((ART / "reference_losses.json").read_text())
PV_CONFIGS = {"default": (ProxyValueLossConfig(), False), "warmup": (ProxyValueLossConfig(), True),
              "failure_reward": (ProxyValueLossConfig(failure_reward=-1.0, label_on_failures=False), False)}


def _batches() -> tuple[TensorDict, TensorDict]:
    raw = torch.load(ART / "batches.pt", weights_only=True)
    pv = dict(raw["proxy_value"])
    cand = pv.pop("cql_candidates")
    pv_td = TensorDict(pv, [6])
    pv_td["cql_candidates"] = TensorDict(cand, [6, 3])
    return pv_td, TensorDict(raw["intervention"], [6])


#: float32 loss entries against the stored references (measured spread: 8.9e-7 relative)
LOSS_RTOL, LOSS_ATOL = 1e-5, 1e-7
#: per parameter: sum of squared gradients (relative, measured 9.5e-7) and gradient sum (relative, plus an
#: absolute term in units of the gradient's scale sqrt(numel * sum g^2), since sums of LayerNorm-fed weights
#: cancel to ~0: measured 2e-8 of that scale there)
GRAD_SQ_RTOL, GRAD_SUM_RTOL, GRAD_SUM_SCALE_TOL = 1e-5, 1e-5, 1e-6


def _close(out: TensorDict, ref: dict[str, str]) -> None:
    """Every loss entry of ``out`` equals the stored one within the float32 tolerance; the keys match exactly."""
    assert sorted(out.keys()) == sorted(ref)
    for k, h in ref.items():
        torch.testing.assert_close(out[k].detach().double(), torch.tensor(float.fromhex(h), dtype=torch.float64),
                                   rtol=LOSS_RTOL, atol=LOSS_ATOL, msg=lambda m, k=k: f"{k}: {m}")


def test_legacy_proxy_value_artifact_loads():
    net, cfg = load_proxy_value(ART / "proxy_value_v1")
    assert cfg["task"] == "Reach" and net.hparams["instruction_dim"] == 4 and not net.training


@pytest.mark.parametrize("name", sorted(PV_CONFIGS))
def test_legacy_proxy_value_loss_matches_reference(name):
    net, _ = load_proxy_value(ART / "proxy_value_v1")
    batch, _ = _batches()
    config, warmup = PV_CONFIGS[name]
    _close(ProxyValueLoss(net, config)(batch, warmup=warmup), REF[f"proxy_value/{name}"])


def test_legacy_intervention_artifact_loss_matches_reference():
    net, extra = load_intervention(ART / "intervention_v1")
    assert extra["chosen_score"] == "trigger" and net.config.instruction_dim == 4
    _, batch = _batches()
    _close(InterventionLoss(make_intervention_module(net))(batch), REF["intervention/default"])


def test_legacy_gradients_match_reference():
    ref = json.loads((ART / "reference_grads.json").read_text())
    pv_batch, iv_batch = _batches()
    net, _ = load_proxy_value(ART / "proxy_value_v1")
    net.train()
    ProxyValueLoss(net)(pv_batch)["loss"].backward()
    inet, _ = load_intervention(ART / "intervention_v1")
    inet.train()
    InterventionLoss(make_intervention_module(inet))(iv_batch)["loss"].backward()
    for name, model in (("proxy_value/default", net), ("intervention/default", inet)):
        grads = {n: p.grad.double() for n, p in model.named_parameters() if p.grad is not None}
        assert sorted(grads) == sorted(ref[name]), name
        for n, g in grads.items():
            ref_sum, ref_sq = (float.fromhex(h) for h in ref[name][n])
            sq = float(g.pow(2).sum())
            assert sq == pytest.approx(ref_sq, rel=GRAD_SQ_RTOL), f"{name} {n}: sum of squares"
            scale = (g.numel() * ref_sq) ** 0.5
            tol = GRAD_SUM_RTOL * abs(ref_sum) + GRAD_SUM_SCALE_TOL * scale
            assert abs(float(g.sum()) - ref_sum) <= tol, f"{name} {n}: sum"


def test_legacy_artifacts_keep_their_state_dict_names():
    for folder, load in (("proxy_value_v1", load_proxy_value), ("intervention_v1", load_intervention)):
        stored = torch.load(ART / folder / "weights.pt", weights_only=True)
        net, _ = load(ART / folder)
        assert list(net.state_dict()) == list(stored), folder
