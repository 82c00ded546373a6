"""Tests of the recovery policy pi_rec: token layout, causality, goal conditioning, greedy
decoding, artifacts and the TensorDict actor."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl._keys import (
    GOAL_OBSERVATION_KEY,
    GOAL_STATE_KEY,
    INSTRUCTION_EMBEDDING_KEY,
    RECOVERY_CHUNK_KEY,
    RECOVERY_CHUNK_VALID_KEY,
    RECOVERY_LOGITS_KEY,
    RECOVERY_TOKENS_KEY,
)
from uniintervene_trl.modules import (
    RecoveryActor,
    RecoveryPolicy,
    RecoveryPolicyConfig,
    load_recovery_policy,
    pad_token_sequences,
    recovery_in_keys,
    recovery_vocab_size,
    save_recovery_policy,
    special_token_ids,
    strip_token_sequences,
    teacher_forcing_inputs,
    tokenize_chunks,
)

torch.set_num_threads(1)

V = 20
OBS, GOBS, GSTATE, INSTR = 6, 6, 3, 4


def _config(**kw) -> RecoveryPolicyConfig:
    base = dict(obs_dim=OBS, goal_obs_dim=GOBS, goal_state_dim=GSTATE, instruction_dim=INSTR, vocab_size=V,
                max_len=10, width=32, heads=4, ff_dim=64, context_hidden=(32,))
    base.update(kw)
    return RecoveryPolicyConfig(**base)


def _policy(seed: int = 0, **kw) -> RecoveryPolicy:
    torch.manual_seed(seed)
    return RecoveryPolicy(_config(**kw)).eval()


def _inputs(n: int = 4, seed: int = 1) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, OBS, generator=g), torch.randn(n, GOBS, generator=g),
            torch.randn(n, GSTATE, generator=g), torch.randn(n, INSTR, generator=g))


class FakeTokenizer:
    """Stand-in for FASTTokenizer: a chunk is 8 x 7 = 56 tokens, token k decodes to value k / 10."""

    def __init__(self, vocab_size: int = V):
        self.vocab_size = vocab_size

    def encode(self, chunks):
        return [list(np.clip(np.rint(np.asarray(c) * 10), 0, self.vocab_size - 1).astype(int).ravel())
                for c in np.asarray(chunks).reshape(-1, 8, 7)]

    def decode(self, seqs):
        out, valid = np.zeros((len(seqs), 8, 7)), np.zeros(len(seqs), dtype=bool)
        for j, s in enumerate(seqs):
            valid[j] = len(s) == 56
            out[j].flat[: min(len(s), 56)] = np.asarray(s[:56]) / 10
        return out, valid


# ------------------------------------------------------------------------------ token layout
def test_special_ids_and_teacher_forcing():
    assert special_token_ids(V) == (V, V + 1, V + 2)
    tokens, _ = pad_token_sequences([[1, 2, 3]], V, max_len=6)
    assert tokens.tolist() == [[1, 2, 3, V + 2, V, V]]
    assert teacher_forcing_inputs(tokens, V).tolist() == [[V + 1, 1, 2, 3, V + 2, V]]
    with pytest.raises(ValueError):
        special_token_ids(0)


def test_pad_strip_round_trip():
    rng = np.random.default_rng(0)
    seqs = [list(rng.integers(0, V, size=int(n))) for n in rng.integers(0, 10, size=50)] + [[]]
    tokens, truncated = pad_token_sequences(seqs, V, max_len=10)
    assert tokens.shape == (51, 10) and tokens.dtype == torch.long and not truncated.any()
    assert strip_token_sequences(tokens, V) == [[int(i) for i in s] for s in seqs]
    # every row: content, exactly one EOS, then PAD
    for row, s in zip(tokens.tolist(), seqs):
        assert row[len(s)] == V + 2 and all(t == V for t in row[len(s) + 1:])
    # with a leading BOS (strip drops it) and as numpy / nested lists
    bos = torch.cat([torch.full((51, 1), V + 1), tokens], 1)
    assert strip_token_sequences(bos.numpy(), V) == strip_token_sequences(tokens.tolist(), V)


def test_pad_truncates_and_flags(caplog):
    with caplog.at_level("WARNING"):
        tokens, truncated = pad_token_sequences([list(range(12)), [1]], V, max_len=8)
    assert truncated.tolist() == [True, False]
    assert tokens[0].tolist() == list(range(7)) + [V + 2]
    assert "truncated" in caplog.text
    with pytest.raises(ValueError, match="outside"):
        pad_token_sequences([[V]], V)


def test_tokenize_chunks_with_fake_tokenizer():
    tok = FakeTokenizer()
    chunks = np.full((2, 8, 7), 0.3)
    tokens, truncated = tokenize_chunks(tok, chunks, max_len=60)
    assert recovery_vocab_size(tok) == V and tokens.shape == (2, 60) and not truncated.any()
    assert strip_token_sequences(tokens, V)[0] == [3] * 56


# ------------------------------------------------------------------------------ network
def test_forward_shapes_and_leading_dims():
    pi = _policy()
    obs, gobs, gst, ins = _inputs(6)
    tokens_in = torch.randint(0, V, (6, 7))
    logits = pi(obs, gobs, gst, ins, tokens_in)
    assert logits.shape == (6, 7, V + 3)
    logits2 = pi(obs.view(2, 3, OBS), gobs.view(2, 3, GOBS), gst.view(2, 3, GSTATE), ins.view(2, 3, INSTR),
                 tokens_in.view(2, 3, 7))
    torch.testing.assert_close(logits2.reshape(6, 7, V + 3), logits)
    with pytest.raises(ValueError, match="max_len"):
        pi(obs, gobs, gst, ins, torch.zeros(6, 11, dtype=torch.long))


def test_causal_mask():
    pi = _policy()
    obs, gobs, gst, ins = _inputs(3)
    a = torch.randint(0, V, (3, 9))
    for k in (1, 4, 8):
        b = a.clone()
        b[:, k] = (b[:, k] + 1) % V
        la, lb = pi(obs, gobs, gst, ins, a), pi(obs, gobs, gst, ins, b)
        torch.testing.assert_close(la[:, :k], lb[:, :k])      # earlier positions unchanged
        assert not torch.allclose(la[:, k], lb[:, k])          # the changed one sees its input


def test_goal_conditioning():
    pi = _policy()
    obs, gobs, gst, ins = _inputs(3)
    tokens_in = torch.randint(0, V, (3, 5))
    base = pi(obs, gobs, gst, ins, tokens_in)
    assert not torch.allclose(base, pi(obs, gobs + 1.0, gst, ins, tokens_in))
    assert not torch.allclose(base, pi(obs, gobs, gst + 1.0, ins, tokens_in))
    assert not torch.allclose(base, pi(obs, gobs, gst, ins + 1.0, tokens_in))
    with pytest.raises(ValueError, match="goal"):
        pi(obs, None, None, ins, tokens_in)


def test_no_goal_ablation_ignores_goal():
    pi = _policy(goal=False, goal_obs_dim=0, goal_state_dim=0)
    obs, gobs, gst, ins = _inputs(3)
    tokens_in = torch.randint(0, V, (3, 5))
    base = pi(obs, None, None, ins, tokens_in)
    torch.testing.assert_close(base, pi(obs, gobs + 5.0, gst - 3.0, ins, tokens_in))
    assert not any("goal" in k for k in pi.state_dict())
    pi.set_normalization(obs=(torch.zeros(OBS), torch.ones(OBS)), goal_obs=(torch.ones(GOBS), torch.ones(GOBS)))
    assert recovery_in_keys(goal=False, instruction=True) == ["observation", INSTRUCTION_EMBEDDING_KEY]
    with pytest.raises(ValueError):
        RecoveryPolicyConfig(obs_dim=3, goal=True)  # goal dims needed


def test_normalization_is_applied_and_saved():
    pi = _policy()
    shifted = copy.deepcopy(pi)
    obs, gobs, gst, ins = _inputs(8)
    tokens_in = torch.randint(0, V, (8, 4))
    g = torch.Generator().manual_seed(5)
    stats = [(torch.randn(d, generator=g), torch.rand(d, generator=g) + 0.5) for d in (OBS, GOBS, GSTATE)]
    shifted.set_normalization(*stats)
    (mo, so), (mg, sg), (ms, ss) = stats
    torch.testing.assert_close(shifted(obs * so + mo, gobs * sg + mg, gst * ss + ms, ins, tokens_in),
                               pi(obs, gobs, gst, ins, tokens_in))
    assert {"obs_loc", "obs_scale", "goal_obs_loc", "goal_obs_scale", "goal_state_loc",
            "goal_state_scale"} <= set(pi.state_dict())
    data = torch.randn(100, OBS) * 3 + 2
    pi.fit_normalization(data)
    torch.testing.assert_close(pi.obs_loc, data.mean(0))
    torch.testing.assert_close(pi.obs_scale, data.std(0, unbiased=False))
    pi.set_normalization(obs=(torch.zeros(OBS), torch.zeros(OBS)))
    assert (pi.obs_scale == 1e-3).all()     # the scale floor


# ------------------------------------------------------------------------------ decoding
def _check_rows(tokens: torch.Tensor, vocab: int = V) -> None:
    pad, bos, eos = special_token_ids(vocab)
    for row in tokens.reshape(-1, tokens.shape[-1]).tolist():
        assert eos in row, row
        e = row.index(eos)
        assert all(0 <= t < vocab for t in row[:e]), row          # no BOS / PAD before EOS
        assert all(t == pad for t in row[e + 1:]), row             # PAD after EOS


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_generate_matches_reference_and_is_well_formed(seed):
    pi = _policy(seed)
    obs, gobs, gst, ins = _inputs(5, seed)
    fast = pi.generate(obs, gobs, gst, ins)
    ref = pi.generate(obs, gobs, gst, ins, use_cache=False)
    assert fast.shape == (5, 10) and fast.dtype == torch.long
    assert torch.equal(fast, ref)
    _check_rows(fast)
    # the cached step logits equal teacher-forced logits on the generated prefix
    tokens, logits = pi.generate(obs, gobs, gst, ins, return_logits=True)
    tf = pi.mask_logits(pi(obs, gobs, gst, ins, teacher_forcing_inputs(tokens, V)))
    first_eos = (tokens == V + 2).int().argmax(-1)
    for r in range(5):
        n = int(first_eos[r])
        torch.testing.assert_close(logits[r, :n + 1], tf[r, :n + 1], atol=1e-4, rtol=1e-4)


def test_generate_masks_specials_and_forces_eos():
    pi = _policy()
    obs, gobs, gst, ins = _inputs(3)
    with torch.no_grad():  # make BOS / PAD the most likely classes and EOS impossible
        pi.head.bias[V] = pi.head.bias[V + 1] = 1e3
        pi.head.bias[V + 2] = -1e3
    tokens = pi.generate(obs, gobs, gst, ins)
    _check_rows(tokens)
    assert (tokens[:, -1] == V + 2).all() and (tokens[:, :-1] < V).all()   # full length, EOS forced
    assert torch.equal(tokens, pi.generate(obs, gobs, gst, ins, use_cache=False))
    with torch.no_grad():  # EOS first: every row ends at once, PAD after
        pi.head.bias[V + 2] = 1e4
    tokens = pi.generate(obs, gobs, gst, ins, max_len=6)
    assert tokens.shape == (3, 6) and tokens[:, 0].eq(V + 2).all() and tokens[:, 1:].eq(V).all()


def test_generate_batch_shapes_and_training_mode_restored():
    pi = _policy(dropout=0.5).train()
    obs, gobs, gst, ins = _inputs(6)
    single = pi.generate(obs[0], gobs[0], gst[0], ins[0])
    assert single.shape == (10,) and pi.training
    grid = pi.generate(obs.view(2, 3, OBS), gobs.view(2, 3, GOBS), gst.view(2, 3, GSTATE), ins.view(2, 3, INSTR))
    assert grid.shape == (2, 3, 10)
    assert torch.equal(grid.reshape(6, 10)[0], single)               # deterministic, batch-independent
    single[0] = 0                                                     # a normal (not inference) tensor
    with pytest.raises(ValueError):
        pi.generate(obs, gobs, gst, ins, max_len=11)


# ------------------------------------------------------------------------------ artifacts
def test_save_load_exact(tmp_path):
    pi = _policy(3)
    obs, gobs, gst, ins = _inputs(4)
    pi.fit_normalization(obs, gobs, gst)
    tokens_in = torch.randint(0, V, (4, 6))
    path = save_recovery_policy(pi, tmp_path / "rec", {"task": "PickEggplant", "epochs": 3})
    loaded, meta = load_recovery_policy(path)
    assert meta["task"] == "PickEggplant" and meta["model"] == pi.config.to_dict() and not loaded.training
    assert loaded.config == pi.config
    assert torch.equal(loaded(obs, gobs, gst, ins, tokens_in), pi(obs, gobs, gst, ins, tokens_in))
    assert torch.equal(loaded.generate(obs, gobs, gst, ins), pi.generate(obs, gobs, gst, ins))
    assert sorted(os.listdir(path)) == ["config.json", "weights.pt"]
    with pytest.raises(ValueError, match="reserved"):
        save_recovery_policy(pi, tmp_path / "x", {"model": 1})


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_recovery_policy(tmp_path / "missing")
    path = save_recovery_policy(_policy(), tmp_path / "rec")
    with open(os.path.join(path, "weights.pt"), "wb") as f:
        f.write(b"not a checkpoint")
    with pytest.raises(ValueError, match="weights.pt"):
        load_recovery_policy(path)
    path = save_recovery_policy(_policy(), tmp_path / "rec2")
    with open(os.path.join(path, "config.json"), "w") as f:
        f.write("{broken")
    with pytest.raises(ValueError, match="config.json"):
        load_recovery_policy(path)
    # weights of another architecture
    path = save_recovery_policy(_policy(), tmp_path / "rec3")
    with open(os.path.join(path, "config.json")) as f:
        meta = json.load(f)
    meta["model"]["width"] = 64
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match="weights.pt"):
        load_recovery_policy(path)
    meta["format"] = "something/else"
    with open(os.path.join(path, "config.json"), "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match="config.json"):
        load_recovery_policy(path)


# ------------------------------------------------------------------------------ actor
def _td(batch: tuple[int, ...], goal: bool = True, instruction: bool = True) -> TensorDict:
    n = int(np.prod(batch)) if batch else 1
    obs, gobs, gst, ins = (x.reshape(*batch, -1) for x in _inputs(n))
    data = {"observation": obs}
    if goal:
        data["recovery_goal"] = {"observation": gobs, "state": gst}
    if instruction:
        data[INSTRUCTION_EMBEDDING_KEY] = ins
    return TensorDict(data, list(batch))


@pytest.mark.parametrize("batch", [(), (3,)])
def test_actor_shapes(batch):
    actor = RecoveryActor(_policy(max_len=60), FakeTokenizer())
    assert actor.in_keys == ["observation", GOAL_OBSERVATION_KEY, GOAL_STATE_KEY, INSTRUCTION_EMBEDDING_KEY]
    assert actor.out_keys == [RECOVERY_TOKENS_KEY, RECOVERY_CHUNK_KEY, RECOVERY_CHUNK_VALID_KEY]
    td = actor(_td(batch))
    assert td[RECOVERY_CHUNK_KEY].shape == (*batch, 8, 7) and td[RECOVERY_CHUNK_KEY].dtype == torch.float32
    assert td[RECOVERY_CHUNK_VALID_KEY].shape == (*batch, 1) and td[RECOVERY_CHUNK_VALID_KEY].dtype == torch.bool
    assert td[RECOVERY_TOKENS_KEY].shape == (*batch, 60)
    _check_rows(td[RECOVERY_TOKENS_KEY])


def test_actor_decodes_and_flags_validity():
    tok = FakeTokenizer()
    pi = _policy(max_len=60)
    actor = RecoveryActor(pi, tok, write_logits=True)
    good, _ = pad_token_sequences(tok.encode(np.full((1, 8, 7), 0.7)), V, max_len=60)
    bad, _ = pad_token_sequences([[1, 2, 3]], V, max_len=60)
    chunk, valid = actor.decode_tokens(torch.cat([good, bad]))
    assert valid.tolist() == [[True], [False]]
    torch.testing.assert_close(chunk[0], torch.full((8, 7), 0.7))
    td = actor(_td((2,)))
    assert td[RECOVERY_LOGITS_KEY].shape == (2, 60, V + 3)
    empty = actor.decode_tokens(torch.zeros(0, 60, dtype=torch.long))
    assert empty[0].shape == (0, 8, 7) and empty[1].shape == (0, 1)
    with pytest.raises(ValueError, match="vocabulary"):
        RecoveryActor(pi, FakeTokenizer(vocab_size=V + 1))


def test_actor_without_goal_or_instruction_keys():
    pi = _policy(goal=False, goal_obs_dim=0, goal_state_dim=0, instruction_dim=0)
    actor = RecoveryActor(pi, FakeTokenizer())
    assert actor.in_keys == ["observation"]
    td = actor(_td((3,), goal=False, instruction=False))
    assert td[RECOVERY_CHUNK_KEY].shape == (3, 8, 7)


def test_actor_with_fast_tokenizer():
    fast = pytest.importorskip("uniintervene_trl.tokenizers.fast")
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 8)[None, :, None]
    chunks = rng.uniform(-0.5, 0.5, (300, 1, 7)) + rng.uniform(-0.5, 0.5, (300, 1, 7)) * t
    tok = fast.FASTTokenizer(fast.FASTConfig(vocab_size=256)).fit(chunks)
    v = recovery_vocab_size(tok)
    assert v == tok.pad_id and v >= tok.vocab_size
    tokens, truncated = tokenize_chunks(tok, chunks[:4], max_len=32)
    assert not truncated.any()
    # our rows and the tokenizer's own padding agree; the actor decodes them back
    rows, fits = tok.pad(tok.encode(chunks[:4]))
    assert fits.all() and np.array_equal(rows, tokens.numpy())
    pi = _policy(vocab_size=v, max_len=32)
    actor = RecoveryActor(pi, tok)
    chunk, valid = actor.decode_tokens(tokens)
    expected, _ = tok.decode(tok.encode(chunks[:4]))
    assert valid.all() and torch.equal(chunk, torch.as_tensor(expected, dtype=torch.float32))
    assert (chunk - torch.as_tensor(chunks[:4], dtype=torch.float32)).abs().max() < 0.15   # FAST quantization
    for batch in [(), (3,)]:
        td = actor(_td(batch))
        assert td[RECOVERY_CHUNK_KEY].shape == (*batch, 8, 7)
        assert td[RECOVERY_CHUNK_VALID_KEY].shape == (*batch, 1)


# ------------------------------------------------------------------------------ layout
def test_modules_recovery_reexports_the_split_modules():
    import uniintervene_trl.modules.recovery as facade
    from uniintervene_trl.modules import (
        recovery_actor,
        recovery_config,
        recovery_heads,
        recovery_policy,
        recovery_tokens,
    )

    homes = {name: mod for mod in (recovery_tokens, recovery_config, recovery_policy, recovery_heads, recovery_actor)
             for name in mod.__all__}
    assert sorted(facade.__all__) == sorted(homes)
    for name in facade.__all__:
        assert getattr(facade, name) is getattr(homes[name], name), name
