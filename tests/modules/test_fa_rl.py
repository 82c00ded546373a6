"""The FA-RL baseline's networks, TensorDict wrappers, artifact round trip and losses."""

from __future__ import annotations

import json
import os

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.modules.fa_rl import (
    ChunkRegressor,
    FailurePredictor,
    load_fa_rl,
    load_fa_rl_networks,
    make_fa_rl_modules,
    save_fa_rl,
)
from uniintervene_trl.objectives.fa_rl import ChunkRegressionLoss, FailurePredictionLoss


def _td(B: int, D: int = 5) -> TensorDict:
    return TensorDict({"observation": torch.randn(B, D), "previous_observation": torch.randn(B, D),
                       "value_history": torch.rand(B, 9)}, [B])


@pytest.mark.parametrize("B", [1, 4])
def test_modules_keys_and_shapes(B):
    pred, rec = make_fa_rl_modules(FailurePredictor(5, hidden=(16,)), ChunkRegressor(5, hidden=(16,)))
    assert pred.in_keys == ["observation", "previous_observation", "value_history"]
    assert rec.in_keys == ["observation"]
    td = rec(pred(_td(B)))
    assert td["intervention_score"].shape == (B, 1) and td["failure_logit"].shape == (B, 1)
    assert ((td["intervention_score"] >= 0) & (td["intervention_score"] <= 1)).all()
    torch.testing.assert_close(td["intervention_score"], torch.sigmoid(td["failure_logit"]))
    chunk = td["recovery_chunk"]
    assert chunk.shape == (B, 8, 7) and chunk.dtype == torch.float32
    assert chunk.abs().max() <= 1.0


def test_pixel_modes_raise():
    with pytest.raises(ValueError, match="obs_mode"):
        FailurePredictor(5, obs_mode="pixels")
    with pytest.raises(ValueError, match="obs_mode"):
        ChunkRegressor(5, obs_mode="state+pixels")


def test_save_load_round_trip(tmp_path):
    p, r = FailurePredictor(5, hidden=(16,)), ChunkRegressor(5, hidden=(16,))
    p.fit_normalization(torch.randn(50, 5) * 3 + 1)
    r.fit_normalization(torch.randn(50, 5) * 2)
    path = save_fa_rl(tmp_path / "fa", p, r, {"task": "Reach"})
    pred, rec = load_fa_rl(path)
    td = _td(3)
    a, b = make_fa_rl_modules(p.eval(), r.eval())
    torch.testing.assert_close(pred(td.clone())["intervention_score"], a(td.clone())["intervention_score"])
    torch.testing.assert_close(rec(td.clone())["recovery_chunk"], b(td.clone())["recovery_chunk"])
    _, _, meta = load_fa_rl_networks(path)
    assert meta["task"] == "Reach" and meta["model"]["obs_dim"] == 5
    torch.testing.assert_close(pred.module.net.norm.mean, p.norm.mean)


def test_load_errors_name_the_path(tmp_path):
    missing = str(tmp_path / "nothing")
    with pytest.raises(FileNotFoundError, match="nothing"):
        load_fa_rl(missing)
    path = save_fa_rl(tmp_path / "fa", FailurePredictor(5, hidden=(16,)), ChunkRegressor(5, hidden=(16,)))
    os.remove(os.path.join(path, "recovery", "weights.pt"))
    with pytest.raises(FileNotFoundError, match="recovery"):
        load_fa_rl(path)
    path = save_fa_rl(tmp_path / "fa2", FailurePredictor(5, hidden=(16,)), ChunkRegressor(5, hidden=(16,)))
    with open(os.path.join(path, "predictor", "config.json"), "w") as f:
        f.write("{not json")
    with pytest.raises(ValueError, match="corrupt FA-RL failure-predictor artifact at .*fa2"):
        load_fa_rl(path)
    path = save_fa_rl(tmp_path / "fa3", FailurePredictor(5, hidden=(16,)), ChunkRegressor(5, hidden=(16,)))
    cfg = os.path.join(path, "recovery", "config.json")
    with open(cfg) as f:
        meta = json.load(f)
    meta["model"]["obs_dim"] = 6  # the weights no longer fit
    with open(cfg, "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match="corrupt FA-RL recovery-regressor artifact"):
        load_fa_rl(path)


def test_losses_fall_on_a_tiny_problem():
    torch.manual_seed(0)
    n, D = 128, 5
    obs = torch.randn(n, D)
    td = TensorDict({"observation": obs, "previous_observation": obs, "value_history": torch.rand(n, 9),
                     "failure_label": obs[:, :1] > 0.5,
                     "recovery_chunk": torch.tanh(obs[:, :1, None].expand(n, 8, 7))}, [n])
    p, r = FailurePredictor(D, hidden=(32,)), ChunkRegressor(D, hidden=(32,))
    for loss_fn, key in ((FailurePredictionLoss(p, pos_weight=2.0), "loss_failure"),
                         (ChunkRegressionLoss(r), "loss_chunk")):
        opt = torch.optim.Adam(loss_fn.parameters(), lr=1e-2)
        first = float(loss_fn(td)[key].detach())
        for _ in range(100):
            loss = loss_fn(td)[key]
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert float(loss_fn(td)[key].detach()) < 0.5 * first, key
    assert ChunkRegressionLoss(r).in_keys == ["observation", "recovery_chunk"]


def test_chunk_mask_drops_padded_steps():
    r = ChunkRegressor(3, hidden=(8,))
    obs = torch.randn(2, 3)
    with torch.no_grad():
        pred = r(obs)
    target = pred.clone()
    target[:, 4:] += 5.0  # wrong only where masked out
    mask = torch.zeros(2, 8, dtype=torch.bool)
    mask[:, :4] = True
    out = ChunkRegressionLoss(r)(TensorDict({"observation": obs, "recovery_chunk": target, "chunk_mask": mask}, [2]))
    assert float(out["loss_chunk"].detach()) < 1e-6 and float(out["rmse"]) < 1e-3


if __name__ == "__main__":
    pytest.main([__file__, "--capture", "no", "--exitfirst"])
