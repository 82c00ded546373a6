"""nstep_transitions: n-step rewards, shifted next entries and steps_to_next_obs, by hand."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.data import nstep_transitions


def _episode(T=5, terminated=True):
    last = torch.zeros(T, 1, dtype=torch.bool)
    last[-1] = True
    return TensorDict({
        "observation": torch.arange(T, dtype=torch.float32).unsqueeze(-1),
        "action": torch.arange(T, dtype=torch.float32).unsqueeze(-1) * 10,
        "intervener": torch.tensor([[0], [2], [2], [0], [1]])[:T],
        "policy_action": -torch.arange(T, dtype=torch.float32).unsqueeze(-1),
        "next": {
            "observation": torch.arange(1, T + 1, dtype=torch.float32).unsqueeze(-1),
            "reward": torch.arange(1, T + 1, dtype=torch.float32).unsqueeze(-1),  # 1, 2, 3, 4, 5
            "done": last.clone(),
            "terminated": last.clone() if terminated else torch.zeros(T, 1, dtype=torch.bool),
            "truncated": torch.zeros(T, 1, dtype=torch.bool) if terminated else last.clone(),
            "success": last.clone(),
        },
    }, [T])


def test_three_step_transitions_of_a_five_step_episode_by_hand():
    ep = _episode()
    out = nstep_transitions(ep, 3, 0.5)
    assert out.shape == ep.shape
    # r_t + 0.5 r_{t+1} + 0.25 r_{t+2}, stopping at the episode's last transition
    assert out["next", "reward"].squeeze(-1).tolist() == [2.75, 4.5, 6.25, 6.5, 5.0]
    assert out["steps_to_next_obs"].squeeze(-1).tolist() == [3, 3, 3, 2, 1]
    assert out["steps_to_next_obs"].dtype == torch.int64 and out["steps_to_next_obs"].shape == (5, 1)
    # next entries of step min(t + 2, 4)
    assert out["next", "observation"].squeeze(-1).tolist() == [3.0, 4.0, 5.0, 5.0, 5.0]
    for key in ("done", "terminated", "success"):
        assert out["next", key].squeeze(-1).tolist() == [False, False, True, True, True]
    assert not out["next", "truncated"].any()
    # root entries unchanged
    for key in ("observation", "action", "intervener", "policy_action"):
        assert torch.equal(out[key], ep[key])
    # the input is left as it was
    assert ep["next", "reward"].squeeze(-1).tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert "steps_to_next_obs" not in ep.keys()


def test_truncated_episode_keeps_terminated_false():
    out = nstep_transitions(_episode(terminated=False), 2, 1.0)
    assert out["next", "reward"].squeeze(-1).tolist() == [3.0, 5.0, 7.0, 9.0, 5.0]
    assert not out["next", "terminated"].any()
    assert out["next", "truncated"].squeeze(-1).tolist() == [False, False, False, True, True]


def test_one_step_is_the_identity_plus_steps():
    ep = _episode()
    out = nstep_transitions(ep, 1, 0.9)
    assert (out.exclude("steps_to_next_obs") == ep).all()
    assert out["steps_to_next_obs"].squeeze(-1).tolist() == [1] * 5


def test_n_longer_than_the_episode():
    out = nstep_transitions(_episode(3), 10, 0.5)
    assert out["next", "reward"].squeeze(-1).tolist() == [1 + 1 + 0.75, 2 + 1.5, 3.0]
    assert out["steps_to_next_obs"].squeeze(-1).tolist() == [3, 2, 1]


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n must be"):
        nstep_transitions(_episode(), 0, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        nstep_transitions(_episode(), 2, 1.5)
    two = torch.cat([_episode(), _episode()])
    with pytest.raises(ValueError, match="one episode"):
        nstep_transitions(two, 2, 0.9)
    with pytest.raises(ValueError, match=r"batch shape \[T\]"):
        nstep_transitions(_episode().unsqueeze(0), 2, 0.9)
