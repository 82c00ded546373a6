"""Tests of the proxy value network, its TensorDict module and its artifact."""

from __future__ import annotations

import json
import os

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.modules import (
    INSTRUCTION_KEY,
    InstructionEmbedding,
    ProxyValue,
    load_proxy_value,
    make_proxy_value_module,
    save_proxy_value,
    value_in_keys,
)


def _net(**kw) -> ProxyValue:
    torch.manual_seed(0)
    return ProxyValue(6, hidden=(16, 16), latent_dim=8, **kw)


def test_state_shapes_and_min():
    net = _net()
    x = torch.randn(4, 3, 6)
    v1, v2 = net(x)
    assert v1.shape == v2.shape == (4, 3, 1)
    assert torch.equal(net.value(x), torch.minimum(v1, v2))
    assert net.encoder(x).shape == (4, 3, 8) and net.encoder.out_features == 8


def test_pixel_mode_with_instruction():
    net = ProxyValue(5, obs_mode="pixels", hidden=(16,), latent_dim=8, instruction_dim=4, image_size=32)
    imgs = torch.rand(2, 3, 32, 32)
    instr = InstructionEmbedding(4)(["pick", "place"])
    v1, v2 = net(imgs, imgs, torch.randn(2, 5), instr)
    assert v1.shape == (2, 1)
    with pytest.raises(ValueError, match="takes 4 inputs"):
        net(imgs, imgs, torch.randn(2, 5))
    assert value_in_keys("pixels", instruction=True)[-1] == INSTRUCTION_KEY


def test_instruction_conditioning_changes_value():
    net = _net(instruction_dim=8)
    emb = InstructionEmbedding(8)(["pick up the eggplant", "insert the RAM module"])
    x = torch.randn(1, 6).expand(2, 6)
    v = net.value(x, emb)
    assert not torch.allclose(v[0], v[1])


def test_instruction_embedding_deterministic():
    a = InstructionEmbedding(16, seed=3)(["Wipe the whiteboard"])
    b = InstructionEmbedding(16, seed=3)(["wipe the WHITEBOARD!"])
    c = InstructionEmbedding(16, seed=3)(["fold the towel"])
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    assert torch.equal(InstructionEmbedding(4)([""]), torch.zeros(1, 4))


def test_tensordict_module_writes_value_and_heads():
    net = _net()
    mod = make_proxy_value_module(net)
    td = mod(TensorDict({"observation": torch.randn(5, 6)}, [5]))
    assert td["value"].shape == (5, 1) and td["value_heads"].shape == (5, 2)
    assert torch.equal(td["value"], td["value_heads"].min(-1, keepdim=True).values)
    v1, _ = net(td["observation"])
    assert torch.equal(td["value_heads"][:, :1], v1)


def test_save_load_round_trip_exact(tmp_path):
    net = _net(instruction_dim=4)
    net.encoder.set_normalization(torch.arange(6.0), torch.full((6,), 2.0))
    path = save_proxy_value(net, tmp_path / "v", {"task": "PickEggplant", "epochs": 3})
    assert sorted(os.listdir(path)) == ["config.json", "weights.pt"]
    loaded, cfg = load_proxy_value(path)
    assert cfg["task"] == "PickEggplant" and cfg["model"] == net.hparams
    x, e = torch.randn(7, 6), torch.randn(7, 4)
    net.eval()
    for a, b in zip(net(x, e), loaded(x, e)):
        assert torch.equal(a, b)
    assert torch.equal(loaded.encoder.obs_loc, torch.arange(6.0))
    # overwrite in place, no temporary folder left behind
    save_proxy_value(_net(instruction_dim=4), path, {"task": "again"})
    assert load_proxy_value(path)[1]["task"] == "again"
    assert os.listdir(tmp_path) == ["v"]
    with pytest.raises(ValueError, match="reserved"):
        save_proxy_value(net, tmp_path / "w", {"model": 1})


def test_missing_and_corrupt_artifacts(tmp_path):
    with pytest.raises(FileNotFoundError, match="no proxy-value artifact"):
        load_proxy_value(tmp_path / "nothing")
    path = save_proxy_value(_net(), tmp_path / "v")
    (tmp_path / "v" / "weights.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt proxy-value artifact.*weights.pt"):
        load_proxy_value(path)
    path = save_proxy_value(_net(), tmp_path / "v")
    (tmp_path / "v" / "config.json").write_text("{broken")
    with pytest.raises(ValueError, match="corrupt proxy-value artifact.*config.json"):
        load_proxy_value(path)
    # weights that do not fit the architecture in config.json
    path = save_proxy_value(_net(), tmp_path / "v")
    cfg = json.loads((tmp_path / "v" / "config.json").read_text())
    cfg["model"]["latent_dim"] = 4
    (tmp_path / "v" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="corrupt"):
        load_proxy_value(path)
    os.remove(tmp_path / "v" / "weights.pt")
    with pytest.raises(FileNotFoundError, match="weights.pt"):
        load_proxy_value(path)
