"""Episode log: upgrading logs of the former state layout."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from ur7e_envs.base import upgrade_quaternion_state  # noqa: E402

from uniintervene_trl.data import EpisodeLog, load_episodes, upgrade_episode_log  # noqa: E402


def _old_episode(t: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    def states():
        s = torch.randn(t, 24, generator=g)
        q = torch.randn(t, 4, generator=g)
        s[:, 3:7] = q / q.norm(dim=-1, keepdim=True)
        return s
    return TensorDict({
        "observation": states(), "action": torch.rand(t, 7), "policy_action": torch.rand(t, 7),
        "intervener": torch.zeros(t, 1, dtype=torch.long),
        "next": {"observation": states(), "reward": torch.zeros(t, 1), "done": torch.zeros(t, 1, dtype=torch.bool),
                 "terminated": torch.zeros(t, 1, dtype=torch.bool), "truncated": torch.zeros(t, 1, dtype=torch.bool),
                 "success": torch.zeros(t, 1, dtype=torch.bool), "progress": torch.rand(t, 1)},
    }, [t])


def test_upgrade_episode_log_converts_states_and_keeps_the_source(tmp_path):
    src, dst = str(tmp_path / "old"), str(tmp_path / "new")
    log = EpisodeLog(src)
    originals = [_old_episode(5 + i, i) for i in range(3)]
    for i, ep in enumerate(originals):
        log.append(ep, {"episode": i, "task": "Reach", "success": False})
    with open(os.path.join(src, "rollout_config.jsonl"), "w") as f:
        f.write("{}\n")
    assert upgrade_episode_log(src, dst) == 3
    new, metas = load_episodes(dst, with_meta=True)
    old = load_episodes(src)
    for ep_new, ep_old, ep_orig in zip(new, old, originals):
        assert torch.equal(ep_old["observation"], ep_orig["observation"])  # source untouched
        for key in ("observation", ("next", "observation")):
            want = upgrade_quaternion_state(ep_orig.get(key).numpy())
            np.testing.assert_allclose(ep_new.get(key).numpy(), want, rtol=0, atol=0)
            assert ep_new.get(key).shape[-1] == 26
        assert torch.equal(ep_new["action"], ep_orig["action"])
    assert [m["episode"] for m in metas] == [0, 1, 2]
    assert os.path.isfile(os.path.join(dst, "rollout_config.jsonl"))
    assert os.path.isfile(os.path.join(dst, "episodes", "index.jsonl"))
    with pytest.raises(FileExistsError):
        upgrade_episode_log(src, dst)
    with pytest.raises(ValueError, match="already"):
        upgrade_episode_log(dst, str(tmp_path / "again"))


def test_upgrade_refuses_a_log_that_is_not_of_the_former_layout(tmp_path):
    src = str(tmp_path / "bad")
    ep = _old_episode(4, 0)
    ep["observation"][:, 3:7] = 3.0  # not a unit quaternion
    EpisodeLog(src).append(ep, {"episode": 0})
    with pytest.raises(ValueError, match="unit quaternion"):
        upgrade_episode_log(src, str(tmp_path / "out"))
    assert not os.path.exists(str(tmp_path / "out")) and not os.path.exists(str(tmp_path / "out.tmp"))
    assert len(load_episodes(src)) == 1


def test_upgrade_refuses_states_already_in_the_current_layout(tmp_path):
    src = str(tmp_path / "current")
    ep = _old_episode(4, 0)
    for key in ("observation", ("next", "observation")):  # tool down, yaw 0: [3:7] is unit too
        ep.get(key)[:, 3:9] = torch.tensor([1.0, 0.0, 0.0, 0.0, -1.0, 0.0])
    EpisodeLog(src).append(ep, {"episode": 0})
    with pytest.raises(ValueError, match="current layout"):
        upgrade_episode_log(src, str(tmp_path / "out"))


def test_load_episodes_reads_into_memory_and_keeps_no_file_mapped(tmp_path):
    from tensordict import MemoryMappedTensor

    run = str(tmp_path / "run")
    log = EpisodeLog(run)
    originals = [_old_episode(4 + i, i) for i in range(3)]
    for i, ep in enumerate(originals):
        log.append(ep, {"episode": i, "task": "Reach", "success": False})
    eps = load_episodes(run)
    for ep, orig in zip(eps, originals):
        assert torch.equal(ep["observation"], orig["observation"])
        assert not any(isinstance(v, MemoryMappedTensor) for v in ep.values(True, True))
    maps = "/proc/self/maps"
    if os.path.isfile(maps):  # Linux: none of the log's files is still mapped
        with open(maps) as f:
            assert run not in f.read()
