"""uniintervene_trl.envs.make_env: TorchRL specs, batching, info keys and operator tags."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402
import ur7e_envs  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402
from ur7e_envs.operator import OperatorConfig  # noqa: E402

from uniintervene_trl.envs import INFO_KEYS, make_env  # noqa: E402


@pytest.mark.parametrize("task", ur7e_envs.TASKS)
def test_check_env_specs_single_state(task):
    env = make_env(task, obs_mode="state")
    check_env_specs(env)
    td = env.rollout(4)
    for key in INFO_KEYS:
        assert ("next", key) in td.keys(True)
    assert td["observation"].dtype == torch.float32
    assert (td["next", "progress"] >= 0).all() and (td["next", "progress"] <= 1).all()
    env.close()


@pytest.mark.parametrize("obs_mode", ["pixels", "state+pixels"])
def test_check_env_specs_pixels(obs_mode):
    env = make_env("PickEggplant", obs_mode=obs_mode, image_size=32)
    check_env_specs(env)
    td = env.rollout(3)
    assert td["pixels_scene"].shape == (3, 3, 32, 32) and td["pixels_wrist"].dtype == torch.float32
    assert td["pixels_scene"].max() <= 1.0
    env.close()


def test_check_env_specs_serial_and_parallel():
    env = make_env("Reach", num_envs=2, operator=True)
    check_env_specs(env)
    assert env.rollout(5)["next", "intervener"].shape == (2, 5, 1)
    env.close()
    env = make_env("PickEggplant", num_envs=2, parallel=True, operator=True, seed=0)
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "policy_action"].shape == (2, 5, 7)
    env.close()


def test_operator_takeovers_land_in_the_tensordict():
    env = make_env("Reach", operator=OperatorConfig(patience=4, reaction_delay=1), seed=0)
    policy_zero = lambda td: td.set("action", torch.zeros(7))  # noqa: E731
    td = env.rollout(20, policy_zero, break_when_any_done=False)
    human = td["next", "intervener"].squeeze(-1) == 2
    assert human.any() and not human[:5].any()
    assert (td["next", "policy_action"] == 0).all()
    executed = td["next", "executed_action"]
    assert (executed[human].abs().sum(-1) > 0).all()
    assert (executed[~human] == 0).all()


def test_no_operator_means_no_takeover_and_policy_action_is_executed():
    env = make_env("Reach", seed=0)
    td = env.rollout(10)
    assert (td["next", "intervener"] == 0).all()
    torch.testing.assert_close(td["next", "executed_action"], td["action"].clamp(-1, 1))


def test_invalid_arguments():
    with pytest.raises(ValueError, match="num_envs"):
        make_env("Reach", num_envs=0)
    with pytest.raises(ValueError, match="unknown task"):
        make_env("NoSuchTask")
    with pytest.raises(ValueError, match="obs_mode"):
        make_env("Reach", obs_mode="depth")
    with pytest.raises(TypeError, match="operator"):
        make_env("Reach", operator="yes")
