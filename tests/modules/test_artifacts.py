"""The one artifact save / load (modules._artifacts) and the three kinds written through it."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest
import torch
from torch import nn

from uniintervene_trl.modules import (
    InterventionConfig,
    InterventionNet,
    ProxyValue,
    RecoveryPolicy,
    RecoveryPolicyConfig,
    load_intervention,
    load_proxy_value,
    load_recovery_policy,
    save_intervention,
    save_proxy_value,
    save_recovery_policy,
)
from uniintervene_trl.modules._artifacts import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    ArtifactMessages,
    load_artifact,
    save_artifact,
)

ART = Path(__file__).resolve().parents[1] / "data" / "artifacts"
DEMO = ArtifactMessages.named("demo")


def test_round_trip_detaches_and_keeps_meta_order(tmp_path):
    net = nn.Linear(3, 2)
    path = save_artifact(tmp_path / "a", net.state_dict(), {"z": 1, "format": "demo/1", "a": [1, 2]})
    assert path == str((tmp_path / "a").resolve()) and sorted(os.listdir(path)) == [CONFIG_FILE, WEIGHTS_FILE]
    assert list(json.loads((tmp_path / "a" / CONFIG_FILE).read_text())) == ["z", "format", "a"]
    loaded, meta = load_artifact(path, "demo/1", lambda m: nn.Linear(3, 2), messages=DEMO)
    assert meta == {"z": 1, "format": "demo/1", "a": [1, 2]}
    assert torch.equal(loaded.weight, net.weight) and not loaded.weight.is_inference()
    # overwrite in place, no temporary folder left behind
    save_artifact(path, net.state_dict(), {"format": "demo/1"})
    assert os.listdir(tmp_path) == ["a"]


def test_save_needs_a_format_and_json_default_none_raises_before_writing(tmp_path):
    with pytest.raises(ValueError, match="'format' tag"):
        save_artifact(tmp_path / "a", {}, {"x": 1})
    with pytest.raises(TypeError, match="not JSON serializable"):
        save_artifact(tmp_path / "b", {}, {"format": "demo/1", "x": {1}}, json_default=None)
    assert os.listdir(tmp_path) == []
    save_artifact(tmp_path / "c", {}, {"format": "demo/1", "x": {1}})
    assert json.loads((tmp_path / "c" / CONFIG_FILE).read_text())["x"] == "{1}"


def test_load_errors_follow_the_messages(tmp_path):
    build = lambda m: nn.Linear(3, 2)  # noqa: E731
    with pytest.raises(FileNotFoundError, match=re.escape(f"no demo artifact at {tmp_path / 'x'} (missing config.json)")):
        load_artifact(tmp_path / "x", "demo/1", build, messages=DEMO)
    path = save_artifact(tmp_path / "a", nn.Linear(3, 2).state_dict(), {"format": "demo/1"})
    with pytest.raises(ValueError, match=re.escape("bad config.json (config.json is not a demo/2 config)")):
        load_artifact(path, "demo/2", build, messages=DEMO)
    def refuse(meta: dict) -> nn.Module:
        raise TypeError("boom")

    with pytest.raises(ValueError, match=r"corrupt demo artifact at .*: bad config.json \(boom\)"):
        load_artifact(path, "demo/1", refuse, messages=DEMO)
    with pytest.raises(ValueError, match=r"(?s)corrupt demo artifact at .*: bad weights.pt \(.*size mismatch"):
        load_artifact(path, "demo/1", lambda m: nn.Linear(4, 2), messages=DEMO)
    Path(path, WEIGHTS_FILE).write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"corrupt demo artifact at .*: bad weights.pt"):
        load_artifact(path, "demo/1", build, messages=DEMO)
    os.remove(Path(path, WEIGHTS_FILE))
    with pytest.raises(FileNotFoundError, match=r"\(missing weights.pt\)"):
        load_artifact(path, "demo/1", build, messages=DEMO)


def test_the_three_kinds_keep_their_messages(tmp_path):
    missing = tmp_path / "none"
    with pytest.raises(FileNotFoundError, match=re.escape(f"no proxy-value artifact at {missing} (missing config.json)")):
        load_proxy_value(missing)
    with pytest.raises(FileNotFoundError, match=re.escape(f"no recovery-policy artifact at {missing} (missing config.json)")):
        load_recovery_policy(missing)
    with pytest.raises(FileNotFoundError, match=re.escape(f"intervention artifact {str(missing)!r} lacks config.json")):
        load_intervention(missing)
    net = InterventionNet(InterventionConfig(state_dim=3, hidden=(8,), latent_dim=4, head_hidden=4))
    path = save_intervention(net, tmp_path / "i")
    Path(path, WEIGHTS_FILE).write_bytes(b"x")
    with pytest.raises(ValueError, match=re.escape(f"corrupt intervention artifact {path!r}: unreadable weights.pt")):
        load_intervention(path)
    # another format tag is refused (the intervention loader did not check it before)
    path = save_intervention(net, tmp_path / "j")
    meta = json.loads(Path(path, CONFIG_FILE).read_text())
    Path(path, CONFIG_FILE).write_text(json.dumps({**meta, "format": "uniintervene_trl.proxy_value/1"}))
    with pytest.raises(ValueError, match="is not a uniintervene_trl.intervention/1 config"):
        load_intervention(path)
    # a proxy-value folder is not a recovery policy
    v = save_proxy_value(ProxyValue(3, hidden=(8,), latent_dim=4), tmp_path / "v")
    with pytest.raises(ValueError, match=re.escape(f"corrupt recovery-policy artifact at {v}: bad config.json")):
        load_recovery_policy(v)
    with pytest.raises(ValueError, match="reserved"):
        save_recovery_policy(RecoveryPolicy(RecoveryPolicyConfig(obs_dim=3, goal=False, vocab_size=4, width=16,
                                                                 ff_dim=32, context_hidden=(16,))), tmp_path / "r",
                             {"model": 1})


def test_legacy_recovery_policy_artifact_decodes_the_same():
    """``recovery_policy_v1`` was written by the code before the shared helper (see the README there)."""
    policy, meta = load_recovery_policy(ART / "recovery_policy_v1")
    assert meta["task"] == "Reach" and meta["format"] == "uniintervene_trl.recovery_policy/1" and not policy.training
    ref = json.loads((ART / "reference_recovery.json").read_text())
    inputs = torch.load(ART / "recovery_inputs.pt", weights_only=True)["inputs"]
    tokens, logits = policy.generate(*inputs, return_logits=True)
    # the greedy tokens are compared exactly: every argmax wins by >= 2e-3 (measured 2.4e-3), ~1000x the float32
    # noise other CPU kernels add, so no machine can flip one; the logits with a tolerance (rtol 1e-5)
    decoded = logits.abs().sum(-1) > 0
    top2 = logits[decoded].topk(2, -1).values
    assert float((top2[:, 0] - top2[:, 1]).min()) > 1e-3
    assert tokens.tolist() == ref["tokens"]
    fin = torch.isfinite(logits)
    lf = torch.where(fin, logits, torch.zeros_like(logits)).double()
    assert int(fin.sum()) == ref["logits_finite"]
    assert float(lf.sum()) == pytest.approx(float.fromhex(ref["logits_sum"]), rel=1e-5)
    assert float(lf.pow(2).sum()) == pytest.approx(float.fromhex(ref["logits_sq"]), rel=1e-5)
