"""HIL trainer: resume equality, checkpoints, IR accounting, episode log."""

from __future__ import annotations

import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402

from uniintervene_trl.collectors import collect_demos  # noqa: E402
from uniintervene_trl.data import HUMAN, load_episodes, tag_transitions  # noqa: E402
from uniintervene_trl.envs import make_env  # noqa: E402
from uniintervene_trl.metrics import intervention_rate  # noqa: E402
from uniintervene_trl.objectives import SACConfig  # noqa: E402
from uniintervene_trl.trainers import CheckpointError, HILConfig, HILTrainer, load_actor  # noqa: E402


def _cfg(**kw):
    base = dict(task="Reach", total_steps=100, training_starts=20, checkpoint_every=50, eval_episodes=2,
                progress_bar=False, hidden=(32, 32), sac=SACConfig(batch_size=16), buffer_capacity=1000,
                operator={"patience": 5})
    base.update(kw)
    return HILConfig(**base)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    d = str(tmp_path_factory.mktemp("demos"))
    collect_demos("Reach", 3, d)
    return d


def _params(trainer):
    return {k: v.clone() for k, v in trainer.learner.state_dict().items()}


_RESUME_EQUALS_UNINTERRUPTED = """
import sys, torch
sys.path.insert(0, sys.argv[3])
from test_hil import _cfg, _params
from uniintervene_trl.data import load_episodes
from uniintervene_trl.trainers import HILTrainer
tmp, demos = sys.argv[1], sys.argv[2]
full = HILTrainer(_cfg(total_steps=150, demo_path=demos), tmp + "/full")
full_summary = full.train()
part = HILTrainer(_cfg(total_steps=100, demo_path=demos), tmp + "/part")
part.train()  # "interrupted" after the episode crossing 100 steps (its checkpoint is the resume point)
resumed = HILTrainer(_cfg(total_steps=150, demo_path=demos), tmp + "/part", resume=True)
assert resumed.env_steps == part.env_steps >= 100
assert resumed.env_steps < full.env_steps
res_summary = resumed.train()
a, b = _params(full), _params(resumed)
assert a.keys() == b.keys()
for k in a:
    torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
assert full_summary["human_steps"] == res_summary["human_steps"]
assert len(full.buffer.online) == len(resumed.buffer.online)
assert (full.buffer.online[:]["observation"] == resumed.buffer.online[:]["observation"]).all()
ep_a, ep_b = load_episodes(tmp + "/full"), load_episodes(tmp + "/part")
assert len(ep_a) == len(ep_b) == full.episodes
for x, y in zip(ep_a, ep_b):
    assert (x["action"] == y["action"]).all()
print("resume equals the uninterrupted run")
"""


def test_interrupted_and_resumed_run_equals_uninterrupted(tmp_path, demos):
    """Bit for bit, in a fresh interpreter: in the full suite's process an earlier test leaves some
    state that changes the learner's float results between runs (not found yet, see docs/lab_log.md)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _RESUME_EQUALS_UNINTERRUPTED, str(tmp_path), demos,
                          os.path.dirname(os.path.abspath(__file__))], capture_output=True, text=True, timeout=600,
                         env=dict(os.environ, MUJOCO_GL="egl"))
    assert out.returncode == 0 and "resume equals the uninterrupted run" in out.stdout, out.stderr[-3000:]


def test_missing_or_corrupt_checkpoint_errors_and_leaves_files(tmp_path):
    with pytest.raises(CheckpointError, match="no complete checkpoint"):
        HILTrainer(_cfg(), str(tmp_path / "empty"), resume=True)
    run = str(tmp_path / "run")
    HILTrainer(_cfg(total_steps=50), run).train()
    state = os.path.join(run, "checkpoints", "latest", "state.pt")
    with open(state, "wb") as f:
        f.write(b"not a checkpoint")
    before = sorted(os.listdir(os.path.join(run, "episodes")))
    with pytest.raises(CheckpointError, match="corrupt"):
        HILTrainer(_cfg(total_steps=100), run, resume=True)
    with pytest.raises(CheckpointError, match="corrupt"):
        load_actor(run)
    assert sorted(os.listdir(os.path.join(run, "episodes"))) == before
    with open(state, "rb") as f:
        assert f.read() == b"not a checkpoint"


def test_ir_accounting_on_scripted_takeovers():
    """Zero policy, slow operator, fixed-length takeovers: 5 policy / 4 human steps, repeating."""
    op = dict(patience=5, repeat_patience=5, reaction_delay=0, min_takeover=4, max_takeover=4, min_progress=0.5,
              recover_delta=1.0, speed_gain=(0.2, 0.2), noise_std=0.0, max_handbacks=None)
    from ur7e_envs.operator import OperatorConfig

    env = make_env("Reach", operator=OperatorConfig(**op), max_episode_steps=30, episode_seeding=(0, 0))
    zero = lambda td: td.set("action", torch.zeros(7))  # noqa: E731
    collector = Collector(env, zero, frames_per_batch=1, total_frames=-1, trajs_per_batch=1, traj_format="cat")
    it = iter(collector)
    humans, totals = [], []
    for _ in range(2):
        ep = tag_transitions(next(it).reshape(-1))
        who = ep["intervener"].squeeze(-1).tolist()
        assert who == ([0] * 5 + [2] * 4) * 3 + [0] * 3
        humans.append(sum(w == HUMAN for w in who))
        totals.append(len(who))
    collector.shutdown()
    assert humans == [12, 12]
    assert intervention_rate(humans, totals) == pytest.approx(0.4)


def test_trainer_counts_match_the_episode_log_and_results(tmp_path, demos):
    run = str(tmp_path / "run")
    summary = HILTrainer(_cfg(total_steps=120, demo_path=demos), run).train()
    eps, metas = load_episodes(run, with_meta=True)
    human = sum(int((e["intervener"] == HUMAN).sum()) for e in eps)
    steps = sum(e.shape[0] for e in eps)
    assert summary["human_steps"] == human and summary["env_steps"] == steps
    assert summary["ir"] == pytest.approx(human / steps)
    assert [m["episode"] for m in metas] == list(range(len(eps)))
    for e, m in zip(eps, metas):
        assert m["length"] == e.shape[0] and m["human_steps"] == int((e["intervener"] == HUMAN).sum())
        assert m["instruction"] and isinstance(m["seed"], int)
        for key in ("observation", "action", "policy_action", "intervener", ("next", "observation"),
                    ("next", "reward"), ("next", "success"), ("next", "progress")):
            assert key in e.keys(True, True)
        # executed action != policy action exactly where the human acted
        human_rows = e["intervener"].squeeze(-1) == HUMAN
        assert (e["action"][~human_rows] == e["policy_action"][~human_rows].clamp(-1, 1)).all()
    with open(os.path.join(run, "results.json")) as f:
        assert json.load(f)["env_steps"] == steps
    # the demo buffer holds the demos plus every human step
    trainer = HILTrainer(_cfg(total_steps=120, demo_path=demos), run, resume=True)
    demo_steps = sum(e.shape[0] for e in load_episodes(demos))
    assert len(trainer.buffer.demo) == demo_steps + human


def test_unknown_method_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="unknown method"):
        HILTrainer(_cfg(method="nope"), str(tmp_path))


def test_load_actor_round_trip(tmp_path):
    run = str(tmp_path / "run")
    trainer = HILTrainer(_cfg(total_steps=60), run)
    trainer.train()
    actor, cfg = load_actor(run)
    obs = torch.randn(4, trainer.state_dim)
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a = trainer.actor(TensorDict({"observation": obs}, [4]))["action"]
        b = actor(TensorDict({"observation": obs}, [4]))["action"]
    torch.testing.assert_close(a, b)
    assert cfg.task == "Reach" and np.isfinite(a.numpy()).all()


def test_new_run_refuses_an_existing_run_folder(tmp_path):
    run = str(tmp_path / "run")
    HILTrainer(_cfg(total_steps=50), run).train()
    before = sorted(os.listdir(os.path.join(run, "episodes")))
    with pytest.raises(FileExistsError, match="already holds a run"):
        HILTrainer(_cfg(total_steps=50), run)
    assert sorted(os.listdir(os.path.join(run, "episodes"))) == before


def test_resume_refuses_a_run_of_another_task_obs_mode_or_seed(tmp_path):
    run = str(tmp_path / "run")
    HILTrainer(_cfg(total_steps=50), run).train()
    files = {os.path.join(d, f): os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(run) for f in fs}
    for change, what in (({"task": "PickEggplant"}, "task: 'Reach' there, 'PickEggplant' asked"),
                         ({"obs_mode": "pixels"}, "obs_mode: 'state' there, 'pixels' asked"),
                         ({"seed": 3}, "seed: 0 there, 3 asked"), ({"hidden": (64, 64)}, "hidden")):
        with pytest.raises(ValueError, match=f"cannot resume .*{what}.*nothing was changed"):
            HILTrainer(_cfg(total_steps=80, **change), run, resume=True)
    after = {os.path.join(d, f): os.path.getmtime(os.path.join(d, f)) for d, _, fs in os.walk(run) for f in fs}
    assert after == files  # no file added, removed or touched
    assert HILTrainer(_cfg(total_steps=80), run, resume=True).env_steps >= 50  # the same run resumes


def test_evaluate_policy_reports_progress_of_failed_episodes():
    from tensordict.nn import TensorDictModule

    from uniintervene_trl.trainers import evaluate_policy

    class Still(torch.nn.Module):  # zero deflection: the arm never moves, every episode fails
        def forward(self, obs):
            return torch.zeros(*obs.shape[:-1], 7)

    res = evaluate_policy(TensorDictModule(Still(), ["observation"], ["action"]), "Reach", episodes=2)
    assert res["success_rate"] == 0.0 and res["episodes"] == 2
    assert 0.0 <= res["failed_final_progress"] <= res["failed_max_progress"] <= 1.0


def test_multi_worker_collection_stores_whole_episodes_with_their_seeds(tmp_path, demos):
    """Two MultiSyncCollector workers: episodes are cut per worker, seeded w, w + 2, ... and resumable."""
    from ur7e_envs.wrappers import episode_seed

    run = str(tmp_path / "run")
    cfg = dict(total_steps=60, checkpoint_every=0, demo_path=demos, num_workers=2, worker_frames=8,
               env_kwargs={"max_episode_steps": 12})
    trainer = HILTrainer(_cfg(**cfg), run)
    summary = trainer.train()
    assert trainer.learner.num_updates > 0
    eps, metas = load_episodes(run, with_meta=True)
    assert summary["env_steps"] == sum(e.shape[0] for e in eps) >= 60
    assert summary["human_steps"] == sum(int((e["intervener"] == HUMAN).sum()) for e in eps)
    assert all(e.shape[0] == 12 for e in eps)  # whole episodes, never a piece of one
    for e in eps:  # one episode: done only at its last step, each step continuing the previous one
        assert e["next", "done"].reshape(-1).nonzero().reshape(-1).tolist() == [11]
        assert (e["next", "observation"][:-1] == e["observation"][1:]).all()
    index = [m["episode_index"] for m in metas]
    assert len(set(index)) == len(index) and {i % 2 for i in index} == {0, 1}
    for e, m in zip(eps, metas):  # the logged start state is the one its logged seed gives
        assert m["seed"] == episode_seed(0, m["episode_index"])
        env = make_env("Reach", episode_seeding=(0, m["episode_index"]), max_episode_steps=12)
        torch.testing.assert_close(env.reset()["observation"], e["observation"][0], rtol=0, atol=0)
        env.close()
    # resume: continues with episode indices no earlier episode used
    resumed = HILTrainer(_cfg(**{**cfg, "total_steps": 90}), run, resume=True)
    assert resumed.env_steps == summary["env_steps"]
    resumed.train()
    metas = load_episodes(run, with_meta=True)[1]
    later = [m["episode_index"] for m in metas[len(index):]]
    assert later and not set(later) & set(index)


def test_multi_worker_collection_acts_with_the_synced_actor(tmp_path):
    """After ``update_policy_weights_`` the workers' policy actions are the learner's actor's."""
    trainer = HILTrainer(_cfg(num_workers=2, worker_frames=12, env_kwargs={"max_episode_steps": 12}),
                         str(tmp_path / "run"))
    try:
        first = trainer.collect_episodes()
        assert len(first) == 2 and (first[0]["policy_action"].abs() < 0.999).any()
        last = trainer.actor.module[0].module.head[-1]  # Linear -> (loc, scale) of the tanh-Gaussian
        with torch.no_grad():
            last.weight.zero_()
            last.bias[:7] = 8.0  # loc: tanh(8) ~ 1
            last.bias[7:] = -20.0  # scale at its lower bound
        trainer.collector.update_policy_weights_()
        after = trainer.collect_episodes()
        assert len(after) == 2
        for ep in after:
            assert (ep["policy_action"] > 0.999).all()
    finally:
        trainer.close()


def test_num_workers_must_be_positive():
    with pytest.raises(ValueError, match="num_workers"):
        HILConfig(num_workers=0)


def test_nstep_run_stores_nstep_demos_and_online_transitions(tmp_path, demos):
    trainer = HILTrainer(_cfg(total_steps=60, checkpoint_every=0, demo_path=demos,
                              sac=SACConfig(batch_size=16, n_step=3)), str(tmp_path / "run"))
    trainer.train()
    for rb in (trainer.buffer.demo, trainer.buffer.online):
        steps = rb[:]["steps_to_next_obs"].reshape(-1)
        assert steps.max() == 3 and steps.min() >= 1
        # a 1- or 2-step row is the tail of an episode: it ends there
        tail = steps < 3
        assert rb[:]["next", "done"].reshape(-1)[tail].all()


def test_human_steps_stay_out_of_the_online_buffer_when_asked(tmp_path):
    trainer = HILTrainer(_cfg(total_steps=60, checkpoint_every=0, human_to_online=False), str(tmp_path / "run"))
    trainer.train()
    assert trainer.human_steps > 0
    assert (trainer.buffer.online[:]["intervener"] != HUMAN).all()
    assert len(trainer.buffer.demo) == trainer.human_steps
    assert len(trainer.buffer.online) == trainer.env_steps - trainer.human_steps


def test_target_entropy_follows_the_tasks_active_dims(tmp_path):
    trainer = HILTrainer(_cfg(task="PickEggplant", total_steps=1), str(tmp_path / "run"))
    assert trainer.active_action_dims == (0, 1, 2, 5, 6)
    assert float(trainer.learner.target_entropy) == -2.5


def test_fixed_observation_scaling_from_demos_is_saved_with_the_actor(tmp_path, demos):
    run = str(tmp_path / "run")
    trainer = HILTrainer(_cfg(total_steps=40, demo_path=demos, obs_scaling="demos"), run)
    obs = trainer.buffer.demo[:]["observation"]
    enc = trainer.actor.module[0].module.encoder
    torch.testing.assert_close(enc.loc, obs.mean(0))
    torch.testing.assert_close(enc.scale, obs.std(0).clamp_min(0.05))
    trainer.train()
    actor, _ = load_actor(run)
    x = TensorDict({"observation": obs[:5]}, [5])
    from torchrl.envs.utils import ExplorationType, set_exploration_type
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(actor(x.clone())["action"], trainer.actor(x.clone())["action"])
    resumed = HILTrainer(_cfg(total_steps=80, demo_path=demos, obs_scaling="demos"), run, resume=True)
    torch.testing.assert_close(resumed.actor.module[0].module.encoder.loc, enc.loc)
    with pytest.raises(ValueError, match="needs demo_path"):
        HILConfig(obs_scaling="demos")


def test_progress_shaping_shapes_the_online_and_the_demo_rewards(tmp_path, demos):
    sparse = HILTrainer(_cfg(total_steps=60, demo_path=demos), str(tmp_path / "sparse"))
    shaped = HILTrainer(_cfg(total_steps=60, demo_path=demos, progress_shaping=1.0), str(tmp_path / "shaped"))
    demo_rewards = [t.buffer.demo.storage.get(list(range(len(t.buffer.demo))))["next", "reward"] for t in (sparse, shaped)]
    assert set(demo_rewards[0].unique().tolist()) <= {0.0, 1.0} and len(demo_rewards[1].unique()) > 2
    ep = shaped.collect_episode()
    assert len(ep["next", "reward"].unique()) > 2  # the training env's reward is shaped too
    sparse.close()
    shaped.close()
    with pytest.raises(ValueError, match="progress_shaping"):
        _cfg(progress_shaping=-1.0)
