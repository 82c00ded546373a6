"""Artifacts written by earlier code keep loading and give the same loss values, bit for bit.

``tests/data/artifacts/`` holds a proxy-value and an intervention artifact, two fixed batches and
every loss entry on them, all written by the code before the losses became TorchRL
``LossModule`` s (see the README there).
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


def _exact(out: TensorDict, ref: dict[str, str]) -> None:
    assert sorted(out.keys()) == sorted(ref)
    for k, h in ref.items():
        assert float(out[k].detach()) == float.fromhex(h), k


def test_legacy_proxy_value_artifact_loads():
    net, cfg = load_proxy_value(ART / "proxy_value_v1")
    assert cfg["task"] == "Reach" and net.hparams["instruction_dim"] == 4 and not net.training


@pytest.mark.parametrize("name", sorted(PV_CONFIGS))
def test_legacy_proxy_value_loss_bit_identical(name):
    net, _ = load_proxy_value(ART / "proxy_value_v1")
    batch, _ = _batches()
    config, warmup = PV_CONFIGS[name]
    _exact(ProxyValueLoss(net, config)(batch, warmup=warmup), REF[f"proxy_value/{name}"])


def test_legacy_intervention_artifact_loss_bit_identical():
    net, extra = load_intervention(ART / "intervention_v1")
    assert extra["chosen_score"] == "trigger" and net.config.instruction_dim == 4
    _, batch = _batches()
    _exact(InterventionLoss(make_intervention_module(net))(batch), REF["intervention/default"])


def test_legacy_gradients_bit_identical():
    ref = json.loads((ART / "reference_grads.json").read_text())
    pv_batch, iv_batch = _batches()
    net, _ = load_proxy_value(ART / "proxy_value_v1")
    net.train()
    ProxyValueLoss(net)(pv_batch)["loss"].backward()
    inet, _ = load_intervention(ART / "intervention_v1")
    inet.train()
    InterventionLoss(make_intervention_module(inet))(iv_batch)["loss"].backward()
    for name, model in (("proxy_value/default", net), ("intervention/default", inet)):
        got = {n: [float(p.grad.sum()).hex(), float(p.grad.pow(2).sum()).hex()]
               for n, p in model.named_parameters() if p.grad is not None}
        assert got == ref[name], name


def test_legacy_artifacts_keep_their_state_dict_names():
    for folder, load in (("proxy_value_v1", load_proxy_value), ("intervention_v1", load_intervention)):
        stored = torch.load(ART / folder / "weights.pt", weights_only=True)
        net, _ = load(ART / folder)
        assert list(net.state_dict()) == list(stored), folder
