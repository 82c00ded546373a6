"""The encoder registry and the paper's backbones (needs the ``[vlm]`` extra; skipped without it).

Tiny random configs only (a couple of layers, hidden 32-64), built offline; full-size
parameter counts on the ``meta`` device.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch

os.environ.setdefault("HF_HUB_OFFLINE", "1")
transformers = pytest.importorskip("transformers")
pytest.importorskip("peft")

from uniintervene_trl.modules.backbones import (  # noqa: E402
    FrozenEncoder,
    make_encoder,
    make_obs_encoder,
    make_target_encoder,
)
from uniintervene_trl.modules.backbones.qwen3_vl import (  # noqa: E402
    Qwen3VLEncoder,
    qwen3_vl_2b_config,
    tiny_qwen3_vl_config,
)
from uniintervene_trl.modules.backbones.siglip_gemma import (  # noqa: E402
    gemma3_270m_config,
    siglip_so400m_config,
    tiny_gemma3_config,
    tiny_siglip_config,
)
from uniintervene_trl.modules.backbones.vjepa2 import tiny_vjepa2_config  # noqa: E402
from uniintervene_trl.modules.value import ProxyValue, load_proxy_value, save_proxy_value  # noqa: E402

STATE = 6
RES = 32


def _tiny_kwargs(name: str) -> dict:
    if name == "qwen3_vl":
        return {"config": tiny_qwen3_vl_config(), "resolution": RES, "out_features": 16}
    return {"vision_config": tiny_siglip_config(image_size=RES), "text_config": tiny_gemma3_config(),
            "out_features": 16}


def _batch(b: int = 2) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(0)
    return (torch.rand(b, 3, RES, RES, generator=g), torch.rand(b, 3, RES, RES, generator=g),
            torch.randn(b, STATE, generator=g))


def _backbone_prefix(name: str) -> tuple[str, ...]:
    b = "encoder.backbone."
    return (b + "model.",) if name == "qwen3_vl" else (b + "vision.", b + "text.")


@pytest.mark.parametrize("name", ["qwen3_vl", "siglip_gemma"])
def test_proxy_value_training_step(name):
    """One step (forward, loss, backward, Adam) of the proxy value on a tiny backbone: only
    the LoRA adapters and the heads train; the frozen backbone weights do not move."""
    torch.manual_seed(0)
    net = ProxyValue(STATE, obs_mode="pixels", hidden=(16,), latent_dim=8, encoder=name,
                     encoder_kwargs=_tiny_kwargs(name))
    prefixes = _backbone_prefix(name)
    trainable = {n for n, p in net.named_parameters() if p.requires_grad}
    in_backbone = {n for n in trainable if n.startswith(prefixes)}
    assert in_backbone and all("lora_" in n for n in in_backbone)
    assert all("lora_" in n or not n.startswith(prefixes) for n in trainable)
    assert any(n.startswith("heads.") for n in trainable)
    frozen_before = {n: p.detach().clone() for n, p in net.named_parameters() if not p.requires_grad}
    lora_before = {n: p.detach().clone() for n, p in net.named_parameters() if "lora_B" in n}
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-2)
    v1, v2 = net(*_batch())
    assert v1.shape == (2, 1) and v1.dtype == torch.float32
    loss = ((v1 - 1.0) ** 2 + (v2 - 1.0) ** 2).mean()
    loss.backward()
    assert all(p.grad is None for p in net.parameters() if not p.requires_grad)
    opt.step()
    assert all(torch.equal(p, frozen_before[n]) for n, p in net.named_parameters() if not p.requires_grad)
    assert any(not torch.equal(p, lora_before[n]) for n, p in net.named_parameters() if "lora_B" in n)


def test_intervention_training_step_qwen3_vl(tmp_path):
    """The intervention module takes the encoder by config too: one training step on a tiny
    Qwen3-VL (only LoRA + heads train), and its artifact round-trips."""
    from uniintervene_trl.modules.intervention import (
        InterventionConfig,
        InterventionNet,
        load_intervention,
        save_intervention,
    )

    torch.manual_seed(0)
    cfg = InterventionConfig(state_dim=STATE, obs_mode="pixels", hidden=(16,), latent_dim=8, head_hidden=8,
                             history_hidden=8, encoder="qwen3_vl", encoder_kwargs=_tiny_kwargs("qwen3_vl"))
    net = InterventionNet(cfg)
    trainable = [n for n, p in net.named_parameters() if p.requires_grad]
    assert all("lora_" in n for n in trainable if n.startswith("obs_encoder.model."))
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-2)
    out = net(*_batch(), torch.zeros(2, 7), torch.zeros(2, 9))
    loss = out["q"].pow(2).mean() + out["risk"].pow(2).mean() + out["trigger_logit"].pow(2).mean()
    loss.backward()
    opt.step()
    loaded, _ = load_intervention(save_intervention(net, str(tmp_path / "critic")))
    assert loaded.config == net.config and loaded.config.to_dict()["encoder"] == "qwen3_vl"
    assert "encoder" not in InterventionConfig(state_dim=3).to_dict()


def test_qwen3_vl_artifact_roundtrip(tmp_path):
    """A proxy value on a tiny Qwen3-VL saves and loads with identical outputs; its config
    records the encoder (configs as dicts)."""
    torch.manual_seed(0)
    net = ProxyValue(STATE, obs_mode="pixels", hidden=(16,), latent_dim=8, encoder="qwen3_vl",
                     encoder_kwargs=_tiny_kwargs("qwen3_vl")).eval()
    path = save_proxy_value(net, tmp_path / "v")
    loaded, cfg = load_proxy_value(path)
    assert cfg["model"]["encoder"] == "qwen3_vl" and isinstance(cfg["model"]["encoder_kwargs"]["config"], dict)
    x = _batch()
    with torch.no_grad():
        assert torch.allclose(net.value(*x), loaded.value(*x), atol=1e-6)


def test_default_encoder_unchanged(tmp_path):
    """``encoder="default"`` leaves hparams (and so saved configs) without the new fields; an
    old config without them loads."""
    net = ProxyValue(STATE, hidden=(16,), latent_dim=8)
    assert "encoder" not in net.hparams and net.encoder.backbone is None
    loaded, cfg = load_proxy_value(save_proxy_value(net, tmp_path / "v"))
    assert "encoder" not in cfg["model"] and loaded.encoder.backbone is None


def test_mlp_cnn_bit_identical():
    """The registry's "mlp" / "cnn" are the existing encoders, bit for bit, from the same seed."""
    from uniintervene_trl.modules.encoders import MLPEncoder, PixelStateEncoder

    torch.manual_seed(1)
    a = make_encoder("mlp", state_dim=STATE)
    torch.manual_seed(1)
    b = MLPEncoder(STATE)
    x = torch.randn(4, STATE)
    assert torch.equal(a(x), b(x))
    torch.manual_seed(2)
    c = make_obs_encoder("cnn", "pixels", STATE, image_size=RES)
    torch.manual_seed(2)
    d = PixelStateEncoder(2, STATE, image_size=RES)
    xs = _batch()
    assert torch.equal(c(*xs), d(*xs)) and c.out_features == d.out_features


def test_vjepa2_target_frozen():
    """The V-JEPA2 target is frozen (no trainable parameter, no gradient) and a predictor
    trains toward it for one step."""
    tgt = make_target_encoder("vjepa2", config=tiny_vjepa2_config(crop_size=RES))
    assert not any(p.requires_grad for p in tgt.parameters())
    imgs = _batch()[:2]
    z = tgt(*imgs)
    assert z.shape == (2, tgt.out_features) and not z.requires_grad
    pred = torch.nn.Linear(STATE, tgt.out_features)
    opt = torch.optim.SGD(pred.parameters(), lr=0.1)
    before = [p.detach().clone() for p in tgt.parameters()]
    loss = ((pred(_batch()[2]) - z) ** 2).mean()
    loss.backward()
    opt.step()
    assert all(torch.equal(p, q) for p, q in zip(tgt.parameters(), before))
    tgt.train()
    assert not tgt.model.training


def test_proxy_value_target_shared_and_frozen():
    net = ProxyValue(STATE, hidden=(16,), latent_dim=8)
    tgt = make_target_encoder("proxy_value", value=net)
    assert isinstance(tgt, FrozenEncoder) and tgt.target is net.encoder and not list(tgt.parameters())
    assert tgt(torch.randn(3, STATE)).shape == (3, 8)


@pytest.mark.parametrize("name,kw", [
    ("qwen3_vl", {"pretrained_path": "/nonexistent/Qwen3-VL-2B-Instruct"}),
    ("siglip_gemma", {"vision_path": "/nonexistent/siglip-so400m"}),
    ("siglip_gemma", {"vision_config": None, "text_path": "/nonexistent/gemma-3-270m"}),
])
def test_missing_weights_path(name, kw):
    path = next(v for v in kw.values() if v)
    if name == "siglip_gemma" and "text_path" in kw:
        kw = {**kw, "vision_config": tiny_siglip_config()}
    with pytest.raises(FileNotFoundError, match="no download happens") as e:
        make_encoder(name, **kw)
    assert path in str(e.value)


def test_missing_weights_path_vjepa2():
    with pytest.raises(FileNotFoundError, match="/nonexistent/vjepa2-vitl"):
        make_target_encoder("vjepa2", pretrained_path="/nonexistent/vjepa2-vitl")


def test_pixel_encoder_needs_pixel_mode():
    with pytest.raises(ValueError, match="reads cameras"):
        ProxyValue(STATE, encoder="qwen3_vl", encoder_kwargs=_tiny_kwargs("qwen3_vl"))


def _count(module: torch.nn.Module, trainable: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable)


def test_full_size_parameter_counts_meta():
    """Full-size configs on the meta device: Qwen3-VL-2B ~2.13 B (LoRA r16 on q/k/v/o of its
    28 language layers: 6,422,528 trainable), SigLIP-SO400M ~428 M, Gemma-3-270M ~268 M,
    V-JEPA2 ViT-L ~326 M."""
    with torch.device("meta"):
        enc = Qwen3VLEncoder(state_dim=STATE, out_features=256, config=qwen3_vl_2b_config())
        s = enc.trainable_summary()
        siglip = transformers.SiglipVisionModel(siglip_so400m_config())
        gemma = transformers.Gemma3TextModel(gemma3_270m_config())
        vjepa = transformers.VJEPA2Model(transformers.VJEPA2Config())
    tc = qwen3_vl_2b_config().text_config
    q_out, kv_out, h, r = tc.num_attention_heads * tc.head_dim, tc.num_key_value_heads * tc.head_dim, tc.hidden_size, 16
    lora_expected = tc.num_hidden_layers * r * ((h + q_out) + 2 * (h + kv_out) + (q_out + h))
    assert lora_expected == 6_422_528
    assert s["lora"] == lora_expected
    assert s["trainable"] == lora_expected + _count(enc.proj)
    assert abs(s["backbone"] - 2.1275e9) / 2.1275e9 < 0.005  # the card's 2.13 B
    assert abs(_count(siglip) - 428.2e6) / 428.2e6 < 0.005
    assert abs(_count(gemma) - 268.1e6) / 268.1e6 < 0.005
    assert abs(_count(vjepa) - 326.0e6) / 326.0e6 < 0.005


def test_no_transformers_at_import():
    """Importing the package, the registry and the value never imports transformers / peft."""
    code = ("import sys, uniintervene_trl, uniintervene_trl.modules, uniintervene_trl.modules.backbones, "
            "uniintervene_trl.modules.value; "
            "print(sorted(m for m in ('transformers', 'peft') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True)
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------------------ recovery head, future target
@pytest.mark.parametrize("name", ["qwen3_vl", "siglip_gemma"])
def test_recovery_policy_training_step(name, tmp_path):
    """The recovery head takes the encoder by config: one teacher-forced step (Eq. 8) on a tiny
    backbone that encodes o_t and the goal image o_g (one shared encoder); only LoRA, the
    projection, the context MLP, the decoder and the head train."""
    from tensordict import TensorDict

    from uniintervene_trl.modules.recovery_config import RecoveryPolicyConfig
    from uniintervene_trl.modules.recovery_policy import RecoveryPolicy
    from uniintervene_trl.modules.recovery_tokens import pad_token_sequences
    from uniintervene_trl.objectives.recovery import RecoveryLoss

    torch.manual_seed(0)
    cfg = RecoveryPolicyConfig(obs_dim=STATE, goal_obs_dim=STATE, goal_state_dim=3, vocab_size=10, max_len=4,
                               width=16, heads=2, ff_dim=32, context_hidden=(16,), encoder=name,
                               obs_mode="pixels", encoder_kwargs=_tiny_kwargs(name))
    pi = RecoveryPolicy(cfg)
    prefixes = tuple("obs_encoder." + p.removeprefix("encoder.backbone.") for p in _backbone_prefix(name))
    trainable = {n for n, p in pi.named_parameters() if p.requires_grad}
    in_backbone = {n for n in trainable if n.startswith(prefixes)}
    assert in_backbone and all("lora_" in n for n in in_backbone)
    assert {"head.weight", "obs_encoder.proj.weight"} <= trainable
    scene, wrist, state = _batch()
    goal_scene, goal_wrist, goal_obs = _batch()
    tokens, _ = pad_token_sequences([[1, 2], [3]], vocab_size=10, max_len=4)
    td = TensorDict({"pixels_scene": scene, "pixels_wrist": wrist, "observation": state,
                     "recovery_goal": {"pixels_scene": goal_scene, "pixels_wrist": goal_wrist,
                                       "observation": goal_obs, "state": torch.randn(2, 3)},
                     "recovery_tokens": tokens}, [2])
    frozen_before = {n: p.detach().clone() for n, p in pi.named_parameters() if not p.requires_grad}
    lora_before = {n: p.detach().clone() for n, p in pi.named_parameters() if "lora_B" in n}
    opt = torch.optim.Adam([p for p in pi.parameters() if p.requires_grad], lr=1e-2)
    loss = RecoveryLoss(pi)(td)["loss_recovery"]
    loss.backward()
    assert all(p.grad is None for p in pi.parameters() if not p.requires_grad)
    opt.step()
    assert all(torch.equal(p, frozen_before[n]) for n, p in pi.named_parameters() if not p.requires_grad)
    assert any(not torch.equal(p, lora_before[n]) for n, p in pi.named_parameters() if "lora_B" in n)
    assert pi.generate(*pi.read_inputs(td)).shape == (2, 4)
    with pytest.raises(KeyError, match="encodes the goal image"):
        pi.read_inputs(td.exclude(("recovery_goal", "pixels_scene")))


def test_recovery_config_roundtrip_qwen3_vl():
    """The encoder settings (a tiny transformers config as a dict) survive to_dict / from dict."""
    from uniintervene_trl.modules.recovery_config import RecoveryPolicyConfig

    cfg = RecoveryPolicyConfig(obs_dim=STATE, goal=False, encoder="qwen3_vl", obs_mode="pixels",
                               encoder_kwargs=_tiny_kwargs("qwen3_vl"))
    d = cfg.to_dict()
    assert d["encoder"] == "qwen3_vl" and isinstance(d["encoder_kwargs"]["config"], dict)
    assert RecoveryPolicyConfig(**d) == cfg


def test_vjepa2_target_in_prepare_intervention_data():
    """make_target_encoder("vjepa2") as the future target of prepare_intervention_data: it reads
    the cameras of o_{t+1} (its in_keys), the value reads the state; target_latent is
    num_cameras * hidden wide, which is the InterventionConfig.latent_dim to use."""
    from uniintervene_trl.data import prepare_intervention_data
    from uniintervene_trl.data.rollouts import _toy_episodes

    tgt = make_target_encoder("vjepa2", config=tiny_vjepa2_config(hidden=32, crop_size=RES))
    assert tgt.in_keys == ["pixels_scene", "pixels_wrist"] and tgt.out_features == 64
    eps, _ = _toy_episodes([5, 4], [True, False])
    g = torch.Generator().manual_seed(0)
    for ep in eps:
        T = ep.shape[0]
        for k in ("pixels_scene", "pixels_wrist"):
            ep[k] = torch.rand(T, 3, RES, RES, generator=g)
            ep["next", k] = torch.rand(T, 3, RES, RES, generator=g)
    td = prepare_intervention_data(eps, lambda o: o[:, :1] / 5, tgt)
    assert td["target_latent"].shape == (9, tgt.out_features)
    assert torch.allclose(td["target_latent"][:5], tgt(eps[0]["next", "pixels_scene"], eps[0]["next", "pixels_wrist"]),
                          atol=1e-5)
    with pytest.raises(KeyError, match="lack"):
        prepare_intervention_data(_toy_episodes([3], [True])[0], lambda o: o[:, :1], tgt)
