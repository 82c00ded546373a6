"""The recovery head takes an encoder by config (issue 14, item 4): torch-only encoders.

``encoder="mlp"`` (state mode) and ``encoder="cnn"`` (pixel mode) need no ``transformers``,
so these tests run in CI; the Qwen3-VL / SigLIP + Gemma versions are in
``tests/modules/test_backbones.py`` (skipped without the ``[vlm]`` extra).
"""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl._keys import GOAL_KEY, INSTRUCTION_EMBEDDING_KEY
from uniintervene_trl.modules.recovery_actor import RecoveryActor
from uniintervene_trl.modules.recovery_config import RecoveryPolicyConfig, recovery_in_keys
from uniintervene_trl.modules.recovery_policy import (
    RecoveryPolicy,
    goal_in_task_frame,
    load_recovery_policy,
    save_recovery_policy,
)
from uniintervene_trl.modules.recovery_tokens import pad_token_sequences
from uniintervene_trl.objectives.recovery import RecoveryLoss
from uniintervene_trl.trainers.recovery import train_recovery_policy

OBS, GSTATE, INSTR, V, L, RES = 6, 3, 4, 12, 6, 32
SMALL = {"width": 16, "heads": 2, "ff_dim": 32, "context_hidden": (16,), "vocab_size": V, "max_len": L}


def _config(**kw) -> RecoveryPolicyConfig:
    base = {"obs_dim": OBS, "goal_obs_dim": OBS, "goal_state_dim": GSTATE, "instruction_dim": INSTR, **SMALL}
    return RecoveryPolicyConfig(**{**base, **kw})


def _examples(n: int = 16, pixels: bool = False, goal_pixels: bool = False) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    tokens, _ = pad_token_sequences([[i % V, (i + 1) % V] for i in range(n)], vocab_size=V, max_len=L)
    td = TensorDict({
        "observation": torch.randn(n, OBS, generator=g),
        GOAL_KEY: TensorDict({"observation": torch.randn(n, OBS, generator=g),
                              "state": torch.randn(n, GSTATE, generator=g)}, [n]),
        INSTRUCTION_EMBEDDING_KEY: torch.randn(n, INSTR, generator=g),
        "recovery_tokens": tokens,
    }, [n])
    cams = ("pixels_scene", "pixels_wrist")
    if pixels:
        for k in cams:
            td[k] = torch.rand(n, 3, RES, RES, generator=g)
    if goal_pixels:
        for k in cams:
            td[GOAL_KEY, k] = torch.rand(n, 3, RES, RES, generator=g)
    return td


def _train_step(policy: RecoveryPolicy, td: TensorDict) -> float:
    loss_fn = RecoveryLoss(policy)
    opt = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=1e-2)
    before = {n: p.detach().clone() for n, p in policy.named_parameters()}
    out = loss_fn(td)
    out["loss_recovery"].backward()
    opt.step()
    changed = {n for n, p in policy.named_parameters() if not torch.equal(p, before[n])}
    assert any(n.startswith("obs_encoder.") for n in changed), "the encoder did not train"
    assert any(n.startswith("context.") for n in changed) and any(n.startswith("head.") for n in changed)
    return float(out["loss_recovery"].detach())


def test_mlp_encoder_trains_and_roundtrips(tmp_path):
    """encoder="mlp": o_t and o_g go through one shared MLP encoder; one BC epoch trains it,
    the artifact records the encoder and loads to identical logits."""
    cfg = _config(encoder="mlp", encoder_kwargs={"out_features": 8, "hidden": (16,)})
    pi = RecoveryPolicy(cfg)
    assert pi.in_keys == recovery_in_keys(goal=True, instruction=True) and pi.cameras == []
    assert pi.context[0].in_features == 8 + 8 + GSTATE + INSTR  # the encoded o_t, o_g, then s_g, l
    td = _examples()
    assert _train_step(pi, td) > 0
    policy, history = train_recovery_policy(td, td[:4], cfg, epochs=1, batch_size=8, log_every=0)
    assert len(history) == 1 and history[0]["val_loss"] == history[0]["val_loss"]  # not nan
    path = save_recovery_policy(policy, tmp_path / "rec", {"task": "Reach"})
    with open(path + "/config.json") as f:
        model = json.load(f)["model"]
    assert model["encoder"] == "mlp" and model["encoder_kwargs"] == {"out_features": 8, "hidden": [16]}
    assert "obs_mode" not in model
    loaded, meta = load_recovery_policy(path)
    assert loaded.config == cfg and meta["task"] == "Reach"
    x = loaded.read_inputs(td[:3])
    tokens_in = torch.full((3, 2), loaded.bos_id)
    assert torch.equal(loaded(*x, tokens_in), policy(*policy.read_inputs(td[:3]), tokens_in))
    assert torch.equal(loaded.generate(*x), policy.generate(*x))


def test_default_config_format_unchanged(tmp_path):
    """The default encoder writes no new fields, and an old-format config dict (no encoder
    fields) builds the same policy."""
    cfg = _config()
    d = cfg.to_dict()
    assert not {"encoder", "encoder_kwargs", "obs_mode"} & set(d)
    old = {k: v for k, v in d.items()}
    assert RecoveryPolicyConfig(**old) == cfg and RecoveryPolicyConfig(**old).encoder == "default"
    path = save_recovery_policy(RecoveryPolicy(cfg), tmp_path / "rec")
    with open(path + "/config.json") as f:
        assert "encoder" not in json.load(f)["model"]
    loaded, _ = load_recovery_policy(path)
    assert loaded.obs_encoder is None and loaded.config == cfg


def test_encoder_config_errors():
    with pytest.raises(ValueError, match="goal_obs_dim .* must equal obs_dim"):
        _config(goal_obs_dim=OBS + 1, encoder="mlp")
    with pytest.raises(ValueError, match="default recovery encoder reads state vectors only"):
        _config(obs_mode="pixels")
    with pytest.raises(ValueError, match="reads cameras"):
        RecoveryPolicy(_config(encoder="cnn"))
    with pytest.raises(ValueError, match="unknown encoder"):
        RecoveryPolicy(_config(encoder="resnet"))


def test_cnn_encoder_reads_cameras_and_goal_images(tmp_path):
    """A camera encoder ("cnn", torch only) reads o_t's cameras and, with goal=True, the goal's
    cameras under recovery_goal; a missing goal image is a KeyError naming the key."""
    kw = {"image_size": RES, "camera_features": 8, "state_features": 8}
    pi = RecoveryPolicy(_config(encoder="cnn", obs_mode="pixels", encoder_kwargs=kw))
    assert pi.in_keys[:3] == ["pixels_scene", "pixels_wrist", "observation"]
    assert (GOAL_KEY, "pixels_wrist") in pi.in_keys
    with pytest.raises(KeyError, match=r"encodes the goal image \('recovery_goal', 'pixels_scene'\)"):
        RecoveryLoss(pi)(_examples(4, pixels=True))
    assert _train_step(pi, _examples(4, pixels=True, goal_pixels=True)) > 0

    no_goal = RecoveryPolicy(_config(encoder="cnn", obs_mode="pixels", encoder_kwargs=kw, goal=False,
                                     goal_obs_dim=0, goal_state_dim=0))
    assert no_goal.in_keys == ["pixels_scene", "pixels_wrist", "observation", INSTRUCTION_EMBEDDING_KEY]
    td = _examples(4, pixels=True)
    assert _train_step(no_goal, td) > 0

    class Tok:
        vocab_size = V

        def decode(self, seqs):
            import numpy as np

            return np.zeros((len(seqs), 8, 7)), np.ones(len(seqs), dtype=bool)

    out = RecoveryActor(no_goal.eval(), Tok())(td[0].clone())  # one unbatched step, as online
    assert out["recovery_chunk"].shape == (8, 7) and out["recovery_tokens"].shape == (L,)
    loaded, _ = load_recovery_policy(save_recovery_policy(no_goal, tmp_path / "rec"))
    assert loaded.config.obs_mode == "pixels" and loaded.config.encoder == "cnn"
    assert torch.equal(loaded.generate(*loaded.read_inputs(td)), no_goal.generate(*no_goal.read_inputs(td)))


# ------------------------------------------------------------------ goal in the task frame (issue 21 item 3d)
def _frame_states(n=16, dim=10, frame=(5, 8), seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, dim, generator=g), torch.randn(n, dim, generator=g), frame


def test_goal_in_task_frame_is_the_displacement_to_the_goals_object_offset():
    obs, goal, frame = _frame_states()
    moved = goal_in_task_frame(obs, goal, frame)
    a, b = frame
    want_tcp = (goal[:, :3] - goal[:, a:b]) - (obs[:, :3] - obs[:, a:b])
    torch.testing.assert_close(moved[:, :3], want_tcp)
    assert bool((moved[:, a:b] == 0).all())
    torch.testing.assert_close(moved[:, 3:a], goal[:, 3:a] - obs[:, 3:a])
    # the goal's episode moved as a whole (objects and arm elsewhere): the same goal in this frame
    shift = torch.tensor([0.3, -0.2, 0.05])
    other = goal.clone()
    other[:, :3] += shift
    other[:, a:b] += shift
    torch.testing.assert_close(goal_in_task_frame(obs, other, frame), moved)
    with pytest.raises(ValueError, match="task frame's origin"):
        goal_in_task_frame(obs, goal[:, :6], frame)


def test_task_frame_policy_is_invariant_to_where_the_goals_episode_lay(tmp_path):
    obs, goal, frame = _frame_states()
    cfg = RecoveryPolicyConfig(obs_dim=10, goal_obs_dim=10, goal_state_dim=4, goal=True, head="l1", width=16,
                               context_hidden=(16,), head_hidden=(16,), goal_frame="task", task_frame=frame)
    pi = RecoveryPolicy(cfg)
    pi.fit_normalization(obs, goal, goal[:, :4], actions=torch.randn(16, 8, 7))
    # the goal's statistics are those of the moved goal (its origin entries: 0 -> loc 0)
    assert bool((pi.goal_obs_loc[5:8] == 0).all())
    shift = torch.tensor([1.0, 2.0, -0.5])
    other = goal.clone()
    other[:, :3] += shift
    other[:, 5:8] += shift
    torch.testing.assert_close(pi.predict_chunk(obs, goal, goal[:, :4]), pi.predict_chunk(obs, other, other[:, :4]))
    world = RecoveryPolicy(RecoveryPolicyConfig(**{**cfg.to_dict(), "goal_frame": "world", "task_frame": None}))
    world.load_state_dict(pi.state_dict())
    assert not torch.allclose(world.predict_chunk(obs, goal, goal[:, :4]), world.predict_chunk(obs, other, other[:, :4]))
    save_recovery_policy(pi, tmp_path / "pi")
    loaded, _ = load_recovery_policy(tmp_path / "pi")
    assert loaded.config == cfg and loaded.config.task_frame == frame
    torch.testing.assert_close(loaded.predict_chunk(obs, other, other[:, :4]), pi.predict_chunk(obs, other, other[:, :4]))


def test_task_frame_config_errors():
    base = dict(obs_dim=10, goal_obs_dim=10, goal_state_dim=10, head="l1")
    with pytest.raises(ValueError, match="goal_frame"):
        RecoveryPolicyConfig(**base, goal_frame="object")
    with pytest.raises(ValueError, match="task_frame"):
        RecoveryPolicyConfig(**base, goal_frame="task")
    with pytest.raises(ValueError, match="task_frame"):
        RecoveryPolicyConfig(**base, goal_frame="task", task_frame=(5, 7))
    with pytest.raises(ValueError, match="goal=True"):
        RecoveryPolicyConfig(obs_dim=10, goal=False, goal_frame="task", task_frame=(5, 8))
    assert "goal_frame" not in RecoveryPolicyConfig(**base).to_dict()  # older artifacts' format
