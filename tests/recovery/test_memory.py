"""Recovery memory: mining rules, balancing, retrieval (Eq. 7), router, storage."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from uniintervene_trl.data.rollouts import RolloutDataset, SplitConfig, _toy_episodes
from uniintervene_trl.modules.value import ProxyValue
from uniintervene_trl.recovery import (
    LatentEmbedder,
    MemoryConfig,
    MemoryRouter,
    RecoveryCandidates,
    RecoveryMemory,
    build_recovery_memory,
    load_recovery_memory,
    memory_config_for,
    mine_recovery_segments,
    recovery_segments,
    retrieval_audit,
    score_episodes,
    select_memory_items,
)


def _cands(starts, episodes=None):
    starts = np.asarray(starts, dtype=float)
    n = starts.size
    ep = np.arange(n) if episodes is None else np.asarray(episodes)
    return RecoveryCandidates(ep, np.zeros(n, dtype=np.int64), starts, np.ones(n), np.ones(n), 8)


# ------------------------------------------------------------------ mining
def test_mining_known_answer():
    # a stall then a jump: only the windows that straddle the jump rise by >= delta
    v = np.concatenate([np.linspace(0.0, 0.3, 7), np.full(5, 0.3), np.linspace(0.8, 1.0, 5)])
    cfg = MemoryConfig(span=3, delta=0.4, start_min=0.2, goal_min=0.5)
    c = mine_recovery_segments([v], cfg)
    vn = (v - v.min()) / (v.max() - v.min())
    expect = [t for t in range(v.size - 3) if vn[t + 3] - vn[t] >= 0.4 and vn[t] >= 0.2 and v[t + 3] >= 0.5]
    assert c.t.tolist() == expect and expect  # non-empty and exactly the rule's windows
    assert np.allclose(c.value_goal - c.value_start, vn[c.t + 3] - vn[c.t])
    assert (c.episode == 0).all() and c.span == 3


def test_mining_each_rule_filters():
    v = np.array([0.0, 0.1, 0.5, 0.6, 1.0])
    base = dict(span=1, delta=0.3)
    assert mine_recovery_segments([v], MemoryConfig(**base, start_min=0.0, goal_min=0.0)).t.tolist() == [1, 3]
    # start_min removes the window starting at v = 0.1
    assert mine_recovery_segments([v], MemoryConfig(**base, start_min=0.2, goal_min=0.0)).t.tolist() == [3]
    # goal_min on the RAW value
    assert mine_recovery_segments([v * 0.5], MemoryConfig(**base, start_min=0.0, goal_min=0.4)).t.tolist() == [3]
    # too short episodes give nothing; episodes are indexed by position
    c = mine_recovery_segments([v[:1], v], MemoryConfig(**base, start_min=0.0, goal_min=0.0))
    assert c.episode.tolist() == [1, 1]


def test_paper_configs():
    assert memory_config_for("PickEggplant").items == 120
    fold = memory_config_for("FoldTowel")
    assert (fold.span, fold.delta, fold.items) == (16, 0.5, 240)
    with pytest.raises(ValueError, match="delta"):
        MemoryConfig(delta=0.0)


# --------------------------------------------------------------- balancing
def test_balancing_quota_per_bin():
    c = _cands(np.linspace(0.2, 0.8, 100))
    idx, bins = select_memory_items(c, MemoryConfig(bins=4, quota=5))
    assert len(idx) == 20 and np.bincount(bins).tolist() == [5, 5, 5, 5]
    assert len(set(idx.tolist())) == 20
    # every item sits in the bin its start value falls into
    edges = np.linspace(0.2, 0.8, 5)
    assert all(edges[b] - 1e-9 <= c.value_start[i] <= edges[b + 1] + 1e-9 for i, b in zip(idx, bins))


def test_balancing_deficit_carries_forward_and_last_bin_absorbs():
    # bin 0 has 1 candidate, bin 1 has 2, bin 2 has 20: deficits roll into the last bin
    starts = [0.0] + [0.5, 0.52] + list(np.linspace(0.9, 1.0, 20))
    c = _cands(starts)
    idx, bins = select_memory_items(c, MemoryConfig(bins=3, quota=4))
    assert np.bincount(bins, minlength=3).tolist() == [1, 2, 9]
    # a middle deficit passes to the next bin, not the last only
    starts = [0.0] * 10 + [0.5] + [1.0] * 10
    idx, bins = select_memory_items(_cands(starts), MemoryConfig(bins=3, quota=3))
    assert np.bincount(bins, minlength=3).tolist() == [3, 1, 5]


def test_balancing_per_episode_cap_and_shortfall():
    c = _cands(np.linspace(0.2, 0.9, 30), episodes=np.repeat(np.arange(3), 10))
    idx, _ = select_memory_items(c, MemoryConfig(bins=2, quota=10, per_episode_cap=2))
    assert len(idx) == 6  # 3 episodes x cap 2: short of 20, returned as is
    assert np.bincount(c.episode[idx]).tolist() == [2, 2, 2]


def test_balancing_is_seeded():
    c = _cands(np.linspace(0.2, 0.9, 200))
    a, _ = select_memory_items(c, MemoryConfig(seed=1))
    b, _ = select_memory_items(c, MemoryConfig(seed=1))
    d, _ = select_memory_items(c, MemoryConfig(seed=2))
    assert a.tolist() == b.tolist() and a.tolist() != d.tolist()
    assert select_memory_items(_cands([]), MemoryConfig())[0].size == 0


# --------------------------------------------------------------- retrieval
def _memory(center=False, n=6, d=4, task="Reach", instruction="reach"):
    g = torch.Generator().manual_seed(0)
    fail = TensorDict({"observation": torch.randn(n, d, generator=g), "state": torch.randn(n, 2, generator=g)}, [n])
    goal = TensorDict({"observation": torch.randn(n, d, generator=g), "state": torch.randn(n, 2, generator=g)}, [n])
    meta = TensorDict({"value_goal": torch.rand(n, generator=g)}, [n])
    emb = LatentEmbedder(nn.Identity(), ["observation"], center=center)
    return RecoveryMemory.from_segments(fail, goal, emb, task=task, instruction=instruction, metadata=meta)


def test_retrieval_is_exact_top1_cosine():
    mem = _memory()
    q = torch.randn(10, 4, generator=torch.Generator().manual_seed(3))
    td = TensorDict({"observation": q}, [10])
    out = mem.retrieve(td, write=False)
    fail = mem.entries["fail", "observation"]
    cos = torch.nn.functional.cosine_similarity(q[:, None], fail[None], dim=-1)
    assert torch.equal(out["recovery_goal", "index"].squeeze(-1), cos.argmax(-1))
    assert torch.allclose(out["recovery_goal", "similarity"].squeeze(-1), cos.max(-1).values, atol=1e-6)
    assert torch.equal(out["recovery_goal", "observation"], mem.entries["goal", "observation"][cos.argmax(-1)])
    assert torch.equal(out["recovery_goal", "state"], mem.entries["goal", "state"][cos.argmax(-1)])
    assert "recovery_goal" not in td.keys()  # write=False leaves the input alone
    # a failure state retrieves itself, single rows work, and write=True writes in place
    one = TensorDict({"observation": fail[2]}, [])
    mem.retrieve(one)
    assert int(one["recovery_goal", "index"]) == 2 and one["recovery_goal", "observation"].shape == (4,)


def test_centering_changes_keys_not_shape():
    plain, centered = _memory(center=False), _memory(center=True)
    assert torch.allclose(plain.keys.norm(dim=-1), torch.ones(len(plain)))
    assert torch.allclose(centered.keys.norm(dim=-1), torch.ones(len(centered)))
    assert not torch.allclose(plain.keys, centered.keys)
    assert torch.allclose(centered.embedder.center_vector, centered.entries["fail", "observation"].mean(0))


def test_retrieval_errors():
    with pytest.raises(KeyError, match="observation"):
        _memory().retrieve(TensorDict({"other": torch.zeros(4)}, []))


def test_router():
    a, b = _memory(task="A", instruction="do A"), _memory(task="B", instruction="Do B")
    router = MemoryRouter([a, b])
    assert router.route("do b") is b and router["A"] is a and len(router) == 2
    with pytest.raises(KeyError, match="no recovery memory for instruction"):
        router.route("fold the towel")
    with pytest.raises(ValueError, match="share the instruction"):
        MemoryRouter([a, _memory(task="C", instruction="do a")])
    td = TensorDict({"observation": torch.zeros(4)}, [])
    assert "recovery_goal" in router.retrieve(td, "do A").keys()


# ------------------------------------------------------------------ storage
def test_save_load_roundtrip_and_checks(tmp_path):
    enc = nn.Linear(4, 3)
    emb = LatentEmbedder(enc, ["observation"], center=True)
    n = 5
    fail = TensorDict({"observation": torch.randn(n, 4), "state": torch.randn(n, 2)}, [n])
    mem = RecoveryMemory.from_segments(fail, fail.clone(), emb, task="Reach", instruction="reach",
                                       config=MemoryConfig(span=4))
    path = mem.save(tmp_path / "mem")
    loaded = load_recovery_memory(path, enc, task="Reach", obs_mode="state")
    assert len(loaded) == n and loaded.meta.config["span"] == 4
    q = TensorDict({"observation": torch.randn(7, 4)}, [7])
    a, b = mem.retrieve(q, write=False), loaded.retrieve(q, write=False)
    assert torch.equal(a["recovery_goal", "index"], b["recovery_goal", "index"])
    with pytest.raises(ValueError, match="task 'Reach', not 'PickEggplant'"):
        load_recovery_memory(path, enc, task="PickEggplant")
    with pytest.raises(ValueError, match="obs_mode"):
        load_recovery_memory(path, enc, obs_mode="pixels")
    with pytest.raises(ValueError, match="another encoder"):
        load_recovery_memory(path, nn.Linear(4, 3))
    with pytest.raises(FileNotFoundError):
        load_recovery_memory(tmp_path / "nothing", enc)
    # a corrupt memory.json is reported, the folder is left as it was
    with open(os.path.join(path, "memory.json"), "w") as f:
        f.write("{not json")
    with pytest.raises(ValueError, match="corrupt"):
        load_recovery_memory(path, enc)
    assert os.path.isdir(os.path.join(path, "entries"))


def test_save_replaces_atomically(tmp_path):
    mem = _memory()
    path = mem.save(tmp_path / "m")
    mem.save(path)  # overwrite in place
    with open(os.path.join(path, "memory.json")) as f:
        assert json.load(f)["size"] == len(mem)
    assert sorted(os.listdir(tmp_path)) == ["m"]


# ------------------------------------------------------- from scored episodes
def test_build_from_scored_rollouts(tmp_path):
    eps, metas = _toy_episodes([30, 40, 35, 30], [True, True, False, True], obs_dim=25)
    for i, ep in enumerate(eps):  # distinct actions, so chunks can be checked against their episode
        ep.set("action", torch.randn(ep.shape[0], 7, generator=torch.Generator().manual_seed(i)))
    ds = RolloutDataset.from_episodes(eps, metas, SplitConfig(fractions=(1, 0, 0)))
    torch.manual_seed(0)
    net = ProxyValue(25, hidden=(16,), latent_dim=8, output="sigmoid")
    scored = score_episodes(net, ds, "train")
    assert [e.values.shape[0] for e in scored] == [31, 41, 36, 31]
    assert all(e.obs["state"].shape[-1] == 22 for e in scored)
    for e in scored:  # a designed value curve (a random net's is arbitrary): stall, then a jump
        T1 = e.values.shape[0]
        e.values = np.where(np.arange(T1) < T1 // 2, 0.3, 0.9) + 0.001 * np.arange(T1)
    cfg = MemoryConfig(span=4, delta=0.4, start_min=0.0, goal_min=0.5, bins=2, quota=2)
    mem, cand = build_recovery_memory(scored, net, cfg, task="Toy", instruction="toy")
    assert len(cand) > 0 and 0 < len(mem) <= 4
    e = mem.entries
    for j in range(len(mem)):  # each entry is its episode's (o_t, o_{t+L})
        ep = next(s for s in scored if s.episode_id == int(e["episode_id"][j]))
        t = int(e["t"][j])
        assert torch.equal(e["fail", "observation"][j], ep.obs["observation"][t])
        assert torch.equal(e["goal", "observation"][j], ep.obs["observation"][t + 4])
    seg = recovery_segments(scored, cand, horizon=4)
    assert seg["action_chunk"].shape[1:] == (4, 7) and seg.shape[0] <= len(cand)
    k = 0
    ep = next(s for s in scored if s.episode_id == int(seg["episode_id"][k]))
    t = int(seg["t"][k])
    assert torch.equal(seg["action_chunk"][k], ep.actions[t:t + 4].float())
    audit = retrieval_audit(mem, scored)
    assert audit["all"]["queries"] == sum(s.length for s in scored)
    assert -1.0 <= audit["all"]["top1"] <= 1.0 + 1e-6


def test_retrieve_excluding_never_returns_the_rows_own_episode():
    n = 6
    obs = torch.eye(n)
    fail = TensorDict({"observation": obs, "state": obs}, [n])
    goal = TensorDict({"observation": 2 * obs, "state": 2 * obs}, [n])
    meta = TensorDict({"episode_id": torch.tensor([0, 0, 1, 1, 2, 2])}, [n])
    mem = RecoveryMemory.from_segments(fail, goal, LatentEmbedder(nn.Identity(), ["observation"]), task="T",
                                       metadata=meta)
    # rows equal to entries 0 and 2: plain retrieval returns themselves, the excluding one another episode's
    td = TensorDict({"observation": obs[[0, 2]] + 0.1 * obs[[1, 3]], "episode_id": torch.tensor([[0], [1]])}, [2])
    assert mem.retrieve(td.clone(), write=False)["recovery_goal", "index"].squeeze(-1).tolist() == [0, 2]
    mem.retrieve_excluding(td)
    idx = td["recovery_goal", "index"].squeeze(-1)
    assert (meta["episode_id"][idx] != td["episode_id"].squeeze(-1)).all()
    assert torch.equal(td["recovery_goal", "observation"], goal["observation"][idx])
