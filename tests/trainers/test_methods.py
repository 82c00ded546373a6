"""The agentic methods of the registry: configs as overrides, loading frozen artifacts, a tiny online run."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from uniintervene_trl.data.replay import AGENT, HUMAN
from uniintervene_trl.envs import make_env
from uniintervene_trl.trainers import METHODS, HILConfig, HILTrainer
from uniintervene_trl.trainers.methods import (
    AGENTIC_METHODS,
    AgenticConfig,
    agentic_config_for,
    build_agentic_intervention,
    route_to_demo,
)

torch.set_num_threads(1)
TASK = "Reach"


def test_every_agentic_method_is_registered_as_an_override():
    for name in ("uniintervene", "uniintervene_no_future", "uniintervene_no_value", "uniintervene_no_tvr",
                 "uniintervene_no_memory_goal", "fa_rl"):
        assert name in METHODS and METHODS[name].agentic and name in AGENTIC_METHODS
    assert not METHODS["hil_serl"].agentic
    assert agentic_config_for("uniintervene_no_value").variant == "value"
    assert agentic_config_for("uniintervene_no_memory_goal").goal is False
    assert agentic_config_for("fa_rl").kind == "fa_rl"
    assert agentic_config_for("uniintervene", {"threshold": 0.7}).threshold == 0.7


def test_bad_configs_name_the_problem():
    with pytest.raises(ValueError, match="unknown AgenticConfig field"):
        agentic_config_for("uniintervene", {"treshold": 0.7})
    with pytest.raises(ValueError, match="not an agentic method"):
        agentic_config_for("hil_serl")
    with pytest.raises(ValueError, match="variant"):
        AgenticConfig(variant="nope")
    with pytest.raises(ValueError, match="execute_steps"):
        AgenticConfig(execute_steps=9)  # past the chunk (H = 8)
    with pytest.raises(FileNotFoundError, match="train_value.py"):
        build_agentic_intervention(TASK, AgenticConfig(root="/nonexistent"))


def test_fade_steps_are_scaled_to_one_worker_and_left_out_of_the_evaluation(monkeypatch):
    from types import SimpleNamespace

    from uniintervene_trl.trainers import methods

    built = []
    monkeypatch.setattr(methods, "build_agentic_intervention",
                        lambda task, cfg, obs_mode, fade=None, seed=None: built.append((fade, seed)) or SimpleNamespace())
    trainer = SimpleNamespace(config=SimpleNamespace(agentic={"fade_steps": [1000, 3000]}, num_workers=2, task=TASK,
                                                     obs_mode="state", seed=7), env_steps=500)
    (train,) = METHODS["uniintervene"].transforms(trainer)
    METHODS["uniintervene"].transforms(trainer, training=False)
    # each of 2 workers sees half the env steps; eval: the agent on always; both get the run's seed ({seed} paths)
    assert built == [((500.0, 1500.0), 7), (None, 7)]
    assert train.steps_executed == 250  # a resumed run's fade goes on from its env steps
    with pytest.raises(ValueError, match="fade_steps"):
        AgenticConfig(fade_steps=[3000, 1000])


def test_route_to_demo_switch():
    spec = METHODS["uniintervene"]
    assert route_to_demo(spec, {}) == (HUMAN,)
    assert route_to_demo(spec, {"agent_to_demo": True}) == (AGENT, HUMAN)
    assert route_to_demo(METHODS["hil_serl"], {"agent_to_demo": True}) == (HUMAN,)


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory):
    """Tiny untrained artifacts in the layout of AgenticConfig: value, 4 critic variants, memory, pi_rec."""
    from uniintervene_trl.modules import InterventionConfig, InterventionNet, ProxyValue
    from uniintervene_trl.modules.intervention import save_intervention
    from uniintervene_trl.modules.recovery import (
        RecoveryPolicy,
        RecoveryPolicyConfig,
        recovery_vocab_size,
        save_recovery_policy,
    )
    from uniintervene_trl.modules.value import save_proxy_value
    from uniintervene_trl.recovery import LatentEmbedder, RecoveryMemory
    from uniintervene_trl.tokenizers import FASTConfig, FASTTokenizer
    from uniintervene_trl.trainers.methods import INSTRUCTION_DIM

    root = tmp_path_factory.mktemp("artifacts")
    torch.manual_seed(0)
    env = make_env(TASK)
    obs = env.rollout(20)["observation"]
    obs_dim = obs.shape[-1]
    value = ProxyValue(obs_dim, hidden=(16,), latent_dim=8)
    save_proxy_value(value, root / "value" / TASK / "value")
    for variant, flags in {"full": {}, "future": {"future": False}, "value": {"value": False},
                           "tvr": {"tvr": False}}.items():
        net = InterventionNet(InterventionConfig(state_dim=obs_dim, hidden=(16,), latent_dim=8, head_hidden=8,
                                                 history_hidden=8, future_expansion=1, **flags))
        save_intervention(net, str(root / "intervention" / TASK / variant))
    n = obs.shape[0] - 2
    memory = RecoveryMemory.from_segments(TensorDict({"observation": obs[:n], "state": obs[:n, :4]}, [n]),
                                          TensorDict({"observation": obs[2:], "state": obs[2:, :4]}, [n]),
                                          LatentEmbedder(value.encoder, ["observation"]), task=TASK)
    memory.save(root / "memory" / TASK / "memory")
    rec = root / "recovery_retrieved" / TASK
    tok = FASTTokenizer(FASTConfig(vocab_size=64, max_len=24)).fit(np.random.default_rng(0).uniform(-1, 1, (64, 8, 7)))
    tok.save(str(rec / "tokenizer"))
    for name, goal in (("goal", True), ("no_goal", False)):
        cfg = RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim if goal else 0,
                                   goal_state_dim=4 if goal else 0, instruction_dim=INSTRUCTION_DIM,
                                   vocab_size=recovery_vocab_size(tok), max_len=24, goal=goal, width=16, ff_dim=32,
                                   context_hidden=(16,))
        save_recovery_policy(RecoveryPolicy(cfg), rec / f"policy_{name}")
    return str(root)


def test_a_seed_path_loads_the_runs_own_artifact(artifacts):
    import shutil

    shutil.copytree(os.path.join(artifacts, "recovery_retrieved", TASK), os.path.join(artifacts, "heads", TASK, "seed_3"))
    cfg = agentic_config_for("uniintervene", {"root": artifacts, "recovery": "{root}/heads/{task}/seed_{seed}"})
    assert build_agentic_intervention(TASK, cfg, seed=3).recovery is not None
    with pytest.raises(FileNotFoundError, match="seed_4"):  # another seed: its own head, which is not there
        build_agentic_intervention(TASK, cfg, seed=4)
    with pytest.raises(ValueError, match="names {seed}"):
        build_agentic_intervention(TASK, cfg)


@pytest.mark.parametrize("method", ["uniintervene", "uniintervene_no_tvr", "uniintervene_no_memory_goal"])
def test_build_from_artifacts_and_step(artifacts, method):
    cfg = agentic_config_for(method, {"root": artifacts, "threshold": 0.0})  # fires whenever it may
    transform = build_agentic_intervention(TASK, cfg)
    assert (transform.memory is None) == (method == "uniintervene_no_memory_goal")
    env = make_env(TASK, transforms=[transform])
    td = env.rollout(12)
    who = td["next", "intervener"].reshape(-1)
    assert bool(td["next", "agentic_fired"][0]) and bool((who == AGENT).all())  # no policy step
    goal = td["next", "recovery_goal", "index"].reshape(-1)
    assert bool((goal >= 0).all()) if transform.memory is not None else bool((goal == -1).all())
    assert torch.isfinite(td["next", "trigger_score"][0]).all()  # both scores are recorded


def test_score_switch_follows_the_config(artifacts):
    paper = build_agentic_intervention(TASK, agentic_config_for("uniintervene", {"root": artifacts, "score": "risk"}))
    env = make_env(TASK, transforms=[paper])
    td = env.rollout(3)
    s, risk = td["next", "intervention_score"][0], td["next", "risk"][0]
    assert torch.allclose(s, torch.sigmoid(risk))  # paper Eq. 6: s_int = sigmoid(R_hat)


def test_uniintervene_run_records_agentic_numbers(artifacts, tmp_path):
    from uniintervene_trl.objectives.sac import SACConfig
    from uniintervene_trl.results import run_record

    cfg = HILConfig(task=TASK, method="uniintervene", total_steps=40, training_starts=20, checkpoint_every=0,
                    progress_bar=False, hidden=(16, 16), sac=SACConfig(batch_size=8), eval_episodes=1,
                    operator={"patience": 2, "reaction_delay": 0, "max_handbacks": 0},
                    env_kwargs={"max_episode_steps": 20}, agentic={"root": artifacts, "threshold": 0.0})
    trainer = HILTrainer(cfg, str(tmp_path / "run"))
    summary = trainer.train()
    assert summary["agent_steps"] > 0 and summary["agentic_chunks"] >= 1
    assert summary["triggers_per_episode"] == summary["agentic_chunks"] / summary["episodes"]
    assert "agentic" in summary["final_eval"] and summary["final_eval"]["agentic"]["agentic_chunks"] > 0
    record = run_record(summary, config=cfg.to_dict(), default_config=HILConfig().to_dict(), wall_clock_s=1.0,
                        commit=None)
    assert record["agentic_steps"] == summary["agent_steps"] and 0.0 <= record["sr_agentic"] <= 1.0
    assert record["config"]["agentic.threshold"] == 0.0  # flattened non-default settings
    with open(os.path.join(tmp_path, "run", "config.json")) as f:
        assert json.load(f)["agentic"]["root"] == artifacts  # resumable: the overrides are in the run config


def test_evaluate_recipe_runs_a_policy_with_an_agentic_method(artifacts, tmp_path):
    import subprocess
    import sys

    from uniintervene_trl.objectives.sac import SACConfig

    cfg = HILConfig(task=TASK, method="hil_serl", total_steps=20, training_starts=10, checkpoint_every=0,
                    progress_bar=False, hidden=(16, 16), sac=SACConfig(batch_size=8, compile=False), eval_episodes=1,
                    env_kwargs={"max_episode_steps": 20})
    HILTrainer(cfg, str(tmp_path / "run")).train()
    root = os.path.join(os.path.dirname(__file__), "..", "..")
    out = subprocess.run([sys.executable, os.path.join(root, "recipes", "evaluate.py"), str(tmp_path / "run"),
                          "--episodes", "1", "--agentic", "uniintervene", "--thresholds", "0.0", "2.0",
                          "--agentic-config", json.dumps({"root": artifacts})],
                         capture_output=True, text=True, check=True, timeout=300)
    lines = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert [r["threshold"] for r in lines] == [0.0, 2.0]
    assert lines[0]["agentic_steps"] == 1.0 and lines[1]["agentic_steps"] == 0.0  # always / never fires
    bad = subprocess.run([sys.executable, os.path.join(root, "recipes", "evaluate.py"), str(tmp_path / "run"),
                          "--agentic", "uniintervene", "--agentic-config", '{"treshold": 1}'],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "unknown AgenticConfig field" in bad.stderr


def test_expert_recovery_diagnostic_replays_the_expert_open_loop(artifacts):
    """The privileged ExpertChunk: the sim is rewound after the look-ahead, the chunk solves Reach."""
    from uniintervene_trl.envs import gym_env_of

    cfg = agentic_config_for("uniintervene_expert_recovery", {"root": artifacts, "threshold": 0.0})
    transform = build_agentic_intervention(TASK, cfg)
    env = make_env(TASK, transforms=[transform])
    td = env.rollout(200, break_when_any_done=True)
    assert bool(td["next", "success"].any()) and bool((td["next", "intervener"] == AGENT).all())
    expert = make_env(TASK)
    base = gym_env_of(expert).unwrapped
    expert.set_seed(0)
    env.set_seed(0)
    first = env.reset()
    start = expert.reset()
    assert torch.equal(first["observation"], start["observation"])
    step = env.rand_step(first)  # the chunk's first action is the expert's, and the sim was rewound
    assert torch.allclose(step["action"], torch.as_tensor(base.expert_action(), dtype=torch.float32), atol=1e-6)
