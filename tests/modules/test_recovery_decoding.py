"""Valid FAST decoding by construction: the coefficient budget, masked greedy and sampled decoding."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.modules.recovery import (
    CoefficientBudget,
    RecoveryActor,
    RecoveryPolicy,
    RecoveryPolicyConfig,
    recovery_vocab_size,
    strip_token_sequences,
)
from uniintervene_trl.tokenizers import FASTConfig, FASTTokenizer

torch.set_num_threads(1)
H, D = 8, 7


@pytest.fixture(scope="module")
def tok() -> FASTTokenizer:
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, H)[None, :, None]
    chunks = np.clip(rng.normal(0, 0.3, (2000, 1, D)) + rng.normal(0, 0.3, (2000, 1, D)) * t, -1, 1)
    return FASTTokenizer(FASTConfig(vocab_size=256, max_len=48)).fit(chunks)


def _untrained(tok: FASTTokenizer, seed: int, max_len: int = 48) -> RecoveryPolicy:
    torch.manual_seed(seed)
    cfg = RecoveryPolicyConfig(obs_dim=5, goal=False, vocab_size=recovery_vocab_size(tok), max_len=max_len,
                               width=32, heads=4, ff_dim=64, context_hidden=(32,))
    return RecoveryPolicy(cfg).eval()


def test_min_tokens_is_the_fewest_tokens_summing_to_a_count():
    budget = CoefficientBudget([1, 3, 4], total=6, vocab_size=5)
    # 0; 1; 1+1; 3; 4; 4+1; 3+3
    assert budget.min_tokens.tolist() == [0, 1, 2, 1, 1, 2, 2]
    assert budget.positions_needed() == 3
    # only lengths 2 and 3 can never make 1: unreachable counts are marked total + 1
    assert CoefficientBudget([2, 3], total=4, vocab_size=2).min_tokens.tolist() == [0, 5, 1, 1, 2]


def test_allowed_closes_overflow_dead_ends_and_specials():
    budget = CoefficientBudget([1, 2, 3], total=5, vocab_size=6)   # ids 3, 4, 5 have no token
    pad, bos, eos = 6, 7, 8
    ok = budget.allowed(torch.tensor([0, 3, 5]), position=1, length=4)
    assert not ok[:, [3, 4, 5, pad, bos]].any()
    assert ok[0].nonzero().squeeze(-1).tolist() == [1, 2]    # 1 would leave 4 for 1 slot + EOS: a dead end
    assert ok[1].nonzero().squeeze(-1).tolist() == [0, 1]    # 3 used: a 1 (then a 1, EOS) or a 2 (then EOS)
    assert budget.allowed(torch.tensor([3]), position=2, length=4)[0].nonzero().squeeze(-1).tolist() == [1]
    assert ok[2].nonzero().squeeze(-1).tolist() == [eos]     # exactly 5: EOS only
    with pytest.raises(ValueError, match="exceed"):
        CoefficientBudget([1] * 7, total=5, vocab_size=6)
    with pytest.raises(ValueError, match=">= 1"):
        CoefficientBudget([0, 1], total=5, vocab_size=6)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_untrained_head_decodes_valid_chunks_only_with_the_budget(tok, seed):
    """Random logits: plain greedy decoding is (almost) never the right length; masked, always."""
    policy = _untrained(tok, seed)
    obs = torch.randn(64, 5, generator=torch.Generator().manual_seed(seed))
    td = TensorDict({"observation": obs}, [64])
    plain = RecoveryActor(policy, tok, constrained=False)(td.clone())
    masked_actor = RecoveryActor(policy, tok)
    assert masked_actor.budget is not None and masked_actor.budget.total == H * D
    masked = masked_actor(td.clone())
    assert plain["recovery_chunk_valid"].float().mean() < 0.2
    assert bool(masked["recovery_chunk_valid"].all())
    lengths = tok.token_lengths
    for seq in strip_token_sequences(masked["recovery_tokens"], policy.config.vocab_size):
        assert int(lengths[seq].sum()) == H * D
    # the tokenizer agrees: decoding the rows is valid and does not touch the fallback
    _, valid = tok.decode(masked["recovery_tokens"])
    assert valid.all()


def test_sampled_decoding_is_valid_and_seeded(tok):
    policy = _untrained(tok, 3)
    obs = torch.randn(32, 5, generator=torch.Generator().manual_seed(0))
    budget = RecoveryActor(policy, tok).budget
    a = policy.generate(obs, budget=budget, sample=True, temperature=2.0, generator=torch.Generator().manual_seed(1))
    b = policy.generate(obs, budget=budget, sample=True, temperature=2.0, generator=torch.Generator().manual_seed(1))
    greedy = policy.generate(obs, budget=budget)
    assert torch.equal(a, b) and not torch.equal(a, greedy)
    assert tok.decode(a)[1].all()
    actor = RecoveryActor(policy, tok, sample=True, temperature=1.5)
    assert bool(actor(TensorDict({"observation": obs}, [32]))["recovery_chunk_valid"].all())
    with pytest.raises(ValueError, match="temperature"):
        policy.generate(obs, budget=budget, sample=True, temperature=0.0)


def test_actor_decodes_unconstrained_when_the_rows_are_too_short(tok, caplog):
    short = _untrained(tok, 0, max_len=1)                 # only the forced EOS fits
    with caplog.at_level("WARNING"):
        actor = RecoveryActor(short, tok)
    assert actor.budget is None and "cannot hold 56 coefficients" in caplog.text
    td = actor(TensorDict({"observation": torch.zeros(2, 5)}, [2]))
    assert td["recovery_chunk"].shape == (2, H, D) and not td["recovery_chunk_valid"].any()


def test_budget_refuses_rows_too_short_and_foreign_vocabularies(tok):
    short = _untrained(tok, 0, max_len=1)
    budget = CoefficientBudget(tok.token_lengths, H * D, short.config.vocab_size)
    with pytest.raises(ValueError, match="cannot hold 56 coefficients"):
        short.generate(torch.zeros(1, 5), budget=budget)
    other = CoefficientBudget([1, 2], H * D, vocab_size=7)
    with pytest.raises(ValueError, match="vocab_size"):
        _untrained(tok, 0).generate(torch.zeros(1, 5), budget=other)


def test_fallback_still_serves_tokens_from_outside(tok):
    """decode_tokens keeps the tokenizer's contract for rows the budget did not produce."""
    actor = RecoveryActor(_untrained(tok, 0), tok)
    v = actor.policy.config.vocab_size
    rows = torch.full((2, 60), v, dtype=torch.long)                       # PAD everywhere
    rows[0, :3] = torch.tensor([0, 1, v + 2])                             # 2 coefficients, then EOS
    rows[1, :57] = 0
    rows[1, 56] = v + 2                                                   # 56 single-symbol tokens, EOS
    chunk, valid = actor.decode_tokens(rows)
    assert valid.squeeze(-1).tolist() == [False, True] and chunk.shape == (2, H, D)
    assert torch.isfinite(chunk).all()
