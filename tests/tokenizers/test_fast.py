"""FAST action tokenizer: round-trip quality, DCT, save/load, malformed sequences, guards."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import scipy.fft
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from uniintervene_trl.tokenizers import (
    CONFIG_FILE,
    TOKENIZER_FILE,
    FASTConfig,
    FASTTokenizer,
    action_chunks,
    dct_matrix,
    tokenizer_report,
)

H, D = 8, 7


def smooth_chunks(n: int, seed: int, constant_gripper: bool = False) -> np.ndarray:
    """Offset + slope + one low-frequency sine + noise (sigma 0.01), scaled per dim; binary gripper.

    Arm dims are scaled by 0.6 (position) or 0.2 (rotation), noise included; the gripper is
    +-1, switching once inside 20 % of the chunks (the worst case for the DCT).
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, H)[None, :, None]
    amp = np.array([0.6, 0.6, 0.6, 0.2, 0.2, 0.2])[None, None, :]
    offset = rng.uniform(-0.6, 0.6, (n, 1, 6))
    slope = rng.uniform(-0.5, 0.5, (n, 1, 6))
    freq = rng.uniform(0.0, 1.0, (n, 1, 6))
    phase = rng.uniform(0.0, 2 * np.pi, (n, 1, 6))
    sine = rng.uniform(0.0, 0.3, (n, 1, 6)) * np.sin(2 * np.pi * freq * t + phase)
    arm = amp * (offset + slope * t + sine + rng.normal(0.0, 0.01, (n, H, 6)))
    if constant_gripper:
        grip = np.ones((n, H, 1))
    else:
        start = rng.choice([-1.0, 1.0], (n, 1, 1))
        switch = rng.uniform(size=(n, 1, 1)) < 0.2
        step = rng.integers(1, H, (n, 1, 1))
        grip = np.where(switch & (np.arange(H)[None, :, None] >= step), -start, start)
        grip = np.broadcast_to(grip, (n, H, 1))
    return np.concatenate([arm, grip], axis=-1)


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray]:
    return smooth_chunks(5000, seed=0), smooth_chunks(500, seed=1)


@pytest.fixture(scope="module")
def tok(data) -> FASTTokenizer:
    return FASTTokenizer().fit(data[0], meta={"task": "synthetic"})


def test_round_trip_quality(tok, data):
    r = tokenizer_report(tok, data[1])
    assert r["valid_rate"] == 1.0
    assert r["rmse"] <= 0.03, r
    assert r["rmse_total"] >= r["rmse"] and r["clip_rate"] < 0.05
    assert r["tokens_per_chunk"] <= 16, r
    assert r["tokens_p95"] <= tok.config.max_len - 1 and r["within_max_len"] == 1.0
    assert r["n_chunks"] == 500 and len(r["rmse_per_dim"]) == D
    assert np.isfinite(r["rmse_raw"]) and r["max_abs_err"] < 0.6
    assert tok.vocab_size <= tok.config.vocab_size
    assert tok.alphabet_size <= 2 * round(tok.config.scale * np.sqrt(H)) + 1  # inputs clipped


def test_dct_matches_scipy(tok, data):
    m = dct_matrix(H)
    x = np.random.default_rng(3).normal(size=(5, H, D))
    np.testing.assert_allclose(m @ x, scipy.fft.dct(x, type=2, axis=1, norm="ortho"), atol=1e-12)
    np.testing.assert_allclose(m.T @ (m @ x), x, atol=1e-12)
    # the tokenizer's quantized coefficients: round(scale * dct(normalized)), low frequency first
    chunks = data[1][:20]
    norm = np.clip(tok.normalize(chunks), -1, 1)
    ref = np.around(10.0 * scipy.fft.dct(norm, type=2, axis=1, norm="ortho")).astype(np.int64)
    np.testing.assert_array_equal(tok._quantize(chunks), ref.reshape(20, -1))
    assert tok._quantize(chunks)[0, :D].tolist() == ref[0, 0].tolist()  # all DC terms first


def test_normalize_denormalize(tok, data):
    x = data[1]
    np.testing.assert_allclose(tok.denormalize(tok.normalize(x)), x, atol=1e-12)
    n = tok.normalize(data[0])
    inside = np.mean((n >= -1) & (n <= 1), axis=(0, 1))
    assert (inside[:6] > 0.97).all()


def test_encode_single_and_batch(tok, data):
    ids = tok.encode(data[1][:4])
    assert len(ids) == 4 and all(isinstance(i, int) for s in ids for i in s)
    assert tok.encode(data[1][0]) == ids[:1]
    assert tok.encode(torch.as_tensor(data[1][:4])) == ids
    assert all(0 <= i < tok.vocab_size for s in ids for i in s)
    assert tok.encode(np.zeros((0, H, D))) == []


def test_save_load_exact(tok, data, tmp_path):
    path = tok.save(str(tmp_path / "fast"))
    assert sorted(os.listdir(path)) == [CONFIG_FILE, TOKENIZER_FILE]
    again = FASTTokenizer.load(path)
    ids = tok.encode(data[1])
    assert again.encode(data[1]) == ids
    a0, v0 = tok.decode(ids)
    a1, v1 = again.decode(ids)
    np.testing.assert_array_equal(a0, a1)
    np.testing.assert_array_equal(v0, v1)
    np.testing.assert_array_equal(again.q01, tok.q01)
    np.testing.assert_array_equal(again.q99, tok.q99)
    assert again.config == tok.config and again.meta == {"task": "synthetic"}
    assert (again.min_token, again.max_token, again.vocab_size) == (tok.min_token, tok.max_token, tok.vocab_size)
    # saving again over the folder replaces it atomically
    tok.save(path)
    assert FASTTokenizer.load(path).encode(data[1][:5]) == ids[:5]


def test_load_missing_or_corrupt(tok, tmp_path):
    with pytest.raises(FileNotFoundError, match="no FAST tokenizer folder"):
        FASTTokenizer.load(str(tmp_path / "nothing"))
    path = tok.save(str(tmp_path / "fast"))
    os.remove(os.path.join(path, TOKENIZER_FILE))
    with pytest.raises(FileNotFoundError, match="lacks tokenizer.json"):
        FASTTokenizer.load(path)

    path = tok.save(str(tmp_path / "fast2"))
    with open(os.path.join(path, CONFIG_FILE), "w") as f:
        f.write("{not json")
    with pytest.raises(ValueError, match="corrupt FAST config"):
        FASTTokenizer.load(path)

    path = tok.save(str(tmp_path / "fast3"))
    with open(os.path.join(path, TOKENIZER_FILE), "w") as f:
        f.write('{"model": 3}')
    with pytest.raises(ValueError, match="corrupt FAST tokenizer file"):
        FASTTokenizer.load(path)

    path = tok.save(str(tmp_path / "fast4"))
    with open(os.path.join(path, CONFIG_FILE)) as f:
        state = json.load(f)
    state["q01"] = state["q01"][:3]
    with open(os.path.join(path, CONFIG_FILE), "w") as f:
        json.dump(state, f)
    with pytest.raises(ValueError, match="q01/q99"):
        FASTTokenizer.load(path)

    path = tok.save(str(tmp_path / "fast5"))
    with open(os.path.join(path, CONFIG_FILE)) as f:
        state = json.load(f)
    state["max_token"] += 50  # alphabet no longer in the BPE vocabulary
    with open(os.path.join(path, CONFIG_FILE), "w") as f:
        json.dump(state, f)
    with pytest.raises(ValueError, match="does not match"):
        FASTTokenizer.load(path)


def malformed(tok: FASTTokenizer, ids: list[int]) -> dict[str, list]:
    rng = np.random.default_rng(0)
    return {
        "drop_last": ids[:-1],
        "random": rng.integers(0, tok.vocab_size, 9).tolist(),
        "empty": [],
        "out_of_range": [-5, 10**12, tok.vocab_size, 2**70],
        "too_long": ids + ids,
    }


@pytest.mark.parametrize("fallback", ["pad_truncate", "zeros", "hold"])
def test_decode_malformed(tok, data, fallback):
    ids = tok.encode(data[1][0])[0]
    cases = malformed(tok, ids)
    batch = list(cases.values())
    actions, valid = tok.decode(batch, fallback=fallback)
    assert actions.shape == (len(batch), H, D) and valid.shape == (len(batch),)
    for name, seq in cases.items():
        a, v = tok.decode(seq, fallback=fallback)  # one flat sequence
        assert a.shape == (1, H, D)
        length = len("".join(tok._id_to_str[i] for i in tok._clean(seq)))
        assert bool(v[0]) == (length == H * D), name
        if not v[0]:
            if fallback == "hold":
                assert np.isnan(a).all(), name
            else:
                assert np.isfinite(a).all(), name
                assert (a >= tok.q01 - 1e-9).all() and (a <= tok.q99 + 1e-9).all(), name
    for name in ("drop_last", "empty", "out_of_range", "too_long"):
        assert not tok.decode(cases[name])[1][0], name
    if fallback == "zeros":
        np.testing.assert_allclose(tok.decode([], fallback="zeros")[0][0], np.broadcast_to((tok.q01 + tok.q99) / 2, (H, D)))
    if fallback == "pad_truncate":
        # truncating a doubled sequence keeps the first chunk's coefficients
        np.testing.assert_allclose(tok.decode(cases["too_long"])[0], tok.decode([ids])[0])


def test_decode_drops_specials_and_odd_inputs(tok, data):
    ids = tok.encode(data[1][:3])
    ref, _ = tok.decode(ids)
    rows, fits = tok.pad(ids, bos=True)
    assert rows.shape == (3, tok.config.max_len) and fits.all()
    assert (rows[:, 0] == tok.bos_id).all()
    # EOS ends the sequence: garbage after it is ignored; PAD and BOS are dropped
    rows[:, -1] = 5
    a, v = tok.decode(rows)
    assert v.all()
    np.testing.assert_array_equal(a, ref)
    a, v = tok.decode(torch.as_tensor(rows))
    assert v.all()
    np.testing.assert_array_equal(a, ref)
    # non-integer entries are dropped, never raise
    a, v = tok.decode([[1.5, None, "x", *ids[0]]])
    assert v[0]
    a, v = tok.decode("nonsense")
    assert a.shape == (1, H, D) and not v[0]
    a, v = tok.decode([np.asarray(s) for s in ids] + [torch.as_tensor(ids[0])])
    assert v.all()
    np.testing.assert_array_equal(a[:3], ref)
    a, v = tok.decode(np.zeros((0, 32), dtype=np.int64))
    assert a.shape == (0, H, D) and v.shape == (0,)
    a, v = tok.decode(7)
    assert a.shape == (1, H, D) and not v[0]
    # a too-long sequence does not fit max_len and is flagged
    rows, fits = tok.pad([list(range(40))])
    assert not fits[0] and rows.shape == (1, 32)
    assert tok.n_decoded > 0 and 0 <= tok.invalid_rate <= 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.integers(min_value=-(2**40), max_value=2**40), max_size=70), min_size=1, max_size=4))
def test_decode_never_raises(tok, ids):
    for fallback in ("pad_truncate", "zeros", "hold"):
        a, v = tok.decode(ids, fallback=fallback)
        assert a.shape == (len(ids), H, D) and v.shape == (len(ids),)
        ok = ~np.isnan(a).any(axis=(1, 2))
        assert np.isfinite(a[ok]).all()
        if fallback != "hold":
            assert ok.all()
        else:
            assert (ok == v).all()


def test_constant_gripper_range_guard():
    chunks = smooth_chunks(1000, seed=2, constant_gripper=True)
    tok = FASTTokenizer().fit(chunks)
    assert tok.q99[6] - tok.q01[6] == pytest.approx(tok.config.min_range)
    assert (tok.q01[6] + tok.q99[6]) / 2 == pytest.approx(1.0)
    assert np.isfinite(tok.normalize(chunks)).all()
    r = tokenizer_report(tok, smooth_chunks(200, seed=3, constant_gripper=True))
    assert r["valid_rate"] == 1.0 and r["rmse"] <= 0.03
    a, _ = tok.decode(tok.encode(chunks[:50]))
    np.testing.assert_allclose(a[..., 6], 1.0, atol=1e-9)
    # the gripper costs no extra tokens beyond the arm's
    assert r["tokens_per_chunk"] <= 16


def test_out_of_range_chunk_is_clipped(tok, data):
    chunk = data[1][:1].copy()
    chunk[..., :6] = 5.0 * tok.q99[:6] - 4.0 * tok.q01[:6]  # far above q99
    chunk[0, :4, 0] = -3.0                                    # far below q01 for half the chunk
    a, v = tok.decode(tok.encode(chunk))
    assert v[0] and np.isfinite(a).all()
    assert (a >= tok.q01 - 1e-9).all() and (a <= tok.q99 + 1e-9).all()
    np.testing.assert_allclose(a[0, :, 1:6], np.broadcast_to(tok.q99[1:6], (H, 5)), atol=0.03)


def test_unseen_values_clamped_without_input_clipping(data):
    tok = FASTTokenizer(FASTConfig(clip_input=False)).fit(data[0][:2000])
    chunk = data[1][:2].copy()
    chunk[0] = 100.0  # normalized ~ 200: coefficients far outside the fitted alphabet
    ids = tok.encode(chunk)
    assert all(0 <= i < tok.vocab_size for s in ids for i in s)
    a, v = tok.decode(ids)
    assert v.all() and (a <= tok.q99 + 1e-9).all()


def test_wrong_shape_is_value_error(tok):
    for bad in (np.zeros((4, 7, 8)), np.zeros((8,)), np.zeros((2, 8, 6)), np.zeros((1, 2, 8, 7))):
        with pytest.raises(ValueError, match=r"\[N, 8, 7\] or \[8, 7\]"):
            tok.encode(bad)
        with pytest.raises(ValueError, match=r"\[N, 8, 7\]"):
            FASTTokenizer().fit(bad)
        with pytest.raises(ValueError, match=r"\[N, 8, 7\]"):
            tokenizer_report(tok, bad)
    with pytest.raises(ValueError, match="NaN"):
        tok.encode(np.full((8, 7), np.nan))
    with pytest.raises(ValueError, match="at least one chunk"):
        FASTTokenizer().fit(np.zeros((0, 8, 7)))


def test_alphabet_larger_than_vocab_is_error(data):
    with pytest.raises(ValueError, match="exceeds vocab_size=32"):
        FASTTokenizer(FASTConfig(vocab_size=32, scale=50.0)).fit(data[0][:500])


def test_unfitted_and_config_errors():
    tok = FASTTokenizer()
    assert not tok.fitted and "unfitted" in repr(tok)
    for call in (lambda: tok.encode(np.zeros((8, 7))), lambda: tok.decode([[1]]), lambda: tok.vocab_size):
        with pytest.raises(RuntimeError, match="not fitted"):
            call()
    with pytest.raises(ValueError, match="fallback"):
        FASTConfig(fallback="stop")
    with pytest.raises(ValueError, match="min_range"):
        FASTConfig(min_range=0.0)
    with pytest.raises(ValueError, match="q_low"):
        FASTConfig(q_low=0.9, q_high=0.1)
    with pytest.raises(ValueError, match="horizon"):
        FASTConfig(horizon=0)


def test_other_shapes():
    cfg = FASTConfig(horizon=4, action_dim=2)
    chunks = smooth_chunks(300, seed=4)[:, :4, :2]
    tok = FASTTokenizer(cfg).fit(chunks)
    a, v = tok.decode(tok.encode(chunks))
    assert a.shape == (300, 4, 2) and v.all()
    with pytest.raises(ValueError, match=r"\[N, 4, 2\]"):
        tok.encode(np.zeros((8, 7)))


def test_action_chunks():
    actions = np.arange(30.0).reshape(15, 2)
    c = action_chunks(actions, horizon=8)
    assert c.shape == (8, 8, 2)
    np.testing.assert_array_equal(c[3], actions[3:11])
    c2 = action_chunks(torch.as_tensor(actions), horizon=8, stride=3)
    np.testing.assert_array_equal(c2[:, 0, 0], [0.0, 6.0, 12.0])
    assert action_chunks(actions[:7], horizon=8).shape == (0, 8, 2)
    assert action_chunks(actions, horizon=15).shape == (1, 15, 2)
    with pytest.raises(ValueError, match=r"\[T, D\]"):
        action_chunks(np.zeros((2, 8, 7)))


def test_speed(tok):
    chunks = smooth_chunks(1000, seed=5)
    t0 = time.perf_counter()
    ids = tok.encode(chunks)
    t1 = time.perf_counter()
    tok.decode(ids)
    t2 = time.perf_counter()
    # well under a second each on a quiet machine (about 0.02-0.05 s); generous for a loaded one
    assert t1 - t0 < 2.0 and t2 - t1 < 2.0, (t1 - t0, t2 - t1)


def test_token_lengths_count_each_tokens_coefficients(tok, data, tmp_path):
    lengths = tok.token_lengths
    assert lengths.shape == (tok.vocab_size,) and lengths.min() >= 1
    # every encoded chunk's tokens carry exactly H * D coefficients
    ids = tok.encode(data[1][:50])
    assert all(int(lengths[seq].sum()) == H * D for seq in ids)
    # the single-symbol alphabet comes first in the BPE vocabulary, merges are longer
    assert (lengths[: tok.alphabet_size] == 1).all() and (lengths[tok.alphabet_size:] >= 2).all()
    path = tok.save(str(tmp_path / "fast"))
    state = json.loads(open(os.path.join(path, CONFIG_FILE)).read())
    assert state["token_lengths"] == lengths.tolist()
    np.testing.assert_array_equal(FASTTokenizer.load(path).token_lengths, lengths)
    # a table that does not match the BPE model is refused; a file without one (older) still loads
    state["token_lengths"] = [1] * len(lengths)
    open(os.path.join(path, CONFIG_FILE), "w").write(json.dumps(state))
    with pytest.raises(ValueError, match="coefficient counts differ"):
        FASTTokenizer.load(path)
    del state["token_lengths"]
    open(os.path.join(path, CONFIG_FILE), "w").write(json.dumps(state))
    np.testing.assert_array_equal(FASTTokenizer.load(path).token_lengths, lengths)
