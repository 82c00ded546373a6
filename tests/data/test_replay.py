"""Intervention-tagged replay: routing, sampling ratio, tags, save/load."""

from __future__ import annotations

import os

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.data import HUMAN, POLICY, InterventionReplayBuffer, tag_transitions


def _batch(n, intervener, value=0.0, source=0):
    return TensorDict({
        "observation": torch.full((n, 3), value),
        "source": torch.full((n, 1), source),
        "action": torch.randn(n, 7),
        "policy_action": torch.randn(n, 7),
        "intervener": torch.as_tensor(intervener).reshape(n, 1).long(),
        "next": {"observation": torch.full((n, 3), value + 1), "reward": torch.zeros(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def test_routing_all_online_and_human_to_demo():
    rb = InterventionReplayBuffer(capacity=1000, batch_size=10)
    rb.add_demos(_batch(20, [HUMAN] * 20, source=1))
    tags = [POLICY] * 7 + [HUMAN] * 3 + [1] * 2
    rb.extend(_batch(12, tags, source=2))
    assert len(rb.online) == 12 and len(rb.demo) == 23
    assert (rb.demo[20:23]["intervener"] == HUMAN).all()
    assert (rb.online[:]["intervener"].squeeze(-1) == torch.tensor(tags)).all()


def test_demo_only_keeps_human_steps_out_of_the_online_buffer():
    rb = InterventionReplayBuffer(capacity=100, demo_only=(HUMAN,))
    tags = [POLICY, HUMAN, HUMAN, 1, POLICY]
    rb.extend(_batch(5, tags))
    assert rb.online[:]["intervener"].squeeze(-1).tolist() == [POLICY, 1, POLICY]
    assert rb.demo[:]["intervener"].squeeze(-1).tolist() == [HUMAN, HUMAN]
    rb.extend(_batch(2, [HUMAN, HUMAN]))  # an all-human segment: nothing online
    assert len(rb.online) == 3 and len(rb.demo) == 4


def test_demo_only_must_be_routed_somewhere():
    with pytest.raises(ValueError, match="stored nowhere"):
        InterventionReplayBuffer(capacity=10, route_to_demo=(), demo_only=(HUMAN,))


def test_agentic_routing_is_configurable():
    rb = InterventionReplayBuffer(capacity=100, route_to_demo=(1, HUMAN))
    rb.extend(_batch(4, [0, 1, 2, 0]))
    assert len(rb.demo) == 2


@pytest.mark.parametrize("fraction,expected", [(0.5, 64), (0.25, 32), (0.75, 96)])
def test_sampling_ratio(fraction, expected):
    rb = InterventionReplayBuffer(capacity=1000, batch_size=128, demo_fraction=fraction)
    rb.add_demos(_batch(200, [HUMAN] * 200, source=1))
    rb.extend(_batch(300, [POLICY] * 300, source=2))
    for _ in range(5):
        s = rb.sample()
        assert s.shape == (128,)
        assert int((s["source"] == 1).sum()) == expected


def test_one_sided_fractions_and_empty_buffers():
    rb = InterventionReplayBuffer(capacity=100, batch_size=8, demo_fraction=0.0)
    rb.add_demos(_batch(5, [HUMAN] * 5, source=1))
    assert (rb.sample()["source"] == 1).all()  # falls back to the only non-empty buffer
    rb.extend(_batch(5, [POLICY] * 5, source=2))
    assert (rb.sample()["source"] == 2).all()
    with pytest.raises(RuntimeError, match="empty"):
        InterventionReplayBuffer(capacity=10).sample()
    with pytest.raises(ValueError, match="demo_fraction"):
        InterventionReplayBuffer(demo_fraction=1.5)
    with pytest.raises(KeyError, match="intervener"):
        rb.extend(_batch(2, [0, 0]).exclude("intervener"))


def test_tag_transitions_moves_next_tags_to_the_root():
    td = TensorDict({"action": torch.zeros(3, 7), "next": {
        "executed_action": torch.ones(3, 7), "policy_action": torch.full((3, 7), 0.5),
        "intervener": torch.tensor([[0], [2], [2]])}}, [3])
    tag_transitions(td)
    assert (td["action"] == 1).all() and (td["policy_action"] == 0.5).all()
    assert td["intervener"].squeeze(-1).tolist() == [0, 2, 2]


@pytest.mark.parametrize("storage", ["memory", "disk"])
def test_save_load_exact(tmp_path, storage):
    rb = InterventionReplayBuffer(capacity=100, batch_size=8, storage=storage, scratch_dir=str(tmp_path / "s"))
    rb.add_demos(_batch(10, [HUMAN] * 10, source=1))
    rb.extend(_batch(15, [POLICY] * 10 + [HUMAN] * 5, value=3.0, source=2))
    path = str(tmp_path / "ckpt")
    rb.dumps(path)
    rb2 = InterventionReplayBuffer(capacity=100, batch_size=8, storage=storage, scratch_dir=str(tmp_path / "s2"))
    rb2.loads(path)
    for a, b in ((rb.demo, rb2.demo), (rb.online, rb2.online)):
        assert len(a) == len(b)
        assert (a[:] == b[:]).all()
        assert b[:]["intervener"].dtype == torch.int64
    # a second dump replaces the first atomically
    rb.extend(_batch(1, [POLICY]))
    rb.dumps(path)
    rb3 = InterventionReplayBuffer(capacity=100)
    rb3.loads(path)
    assert len(rb3.online) == 16
    assert not os.path.exists(path + ".old")


def test_loads_missing_path_raises_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match="meta.json"):
        InterventionReplayBuffer().loads(str(tmp_path / "nothing"))
