"""AgenticIntervention: precedence human > agentic > policy, open-loop chunks, per-env state, specs.

Follows TorchRL's transform checklist (``TransformBase`` in ``test/transforms/_transforms_common.py``):
single / serial env with ``check_env_specs``, no env, compose, model, replay buffer. The
components are tiny fresh networks or scripted callables (no trained artifacts).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule as Mod
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    InitTracker,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.libs.gym import GymWrapper
from torchrl.envs.utils import check_env_specs

from uniintervene_trl._keys import Intervener
from uniintervene_trl.data import InterventionReplayBuffer
from uniintervene_trl.data.replay import tag_transitions
from uniintervene_trl.data.targets import running_normalize_history, value_history
from uniintervene_trl.envs import InfoReader, make_env
from uniintervene_trl.transforms import AgenticIntervention

torch.set_num_threads(1)

H, A = 8, 7
POLICY_VALUE = -0.3
HUMAN_VALUE = -0.7
#: the scripted chunk: action k of a chunk is 0.1 * (k + 1) in every dimension
CHUNK = (0.1 * torch.arange(1, H + 1, dtype=torch.float32))[:, None].expand(H, A)


def score_module(value: float) -> Mod:
    """A scripted trigger: s_int = value on every scored row."""
    return Mod(lambda o: torch.full((*o.shape[:-1], 1), float(value)), ["observation"], ["intervention_score"])


def chunk_module() -> Mod:
    return Mod(lambda o: CHUNK.expand(*o.shape[:-1], H, A).clone(), ["observation"], ["recovery_chunk"])


def obs_value(td):
    return td["observation"][..., :1]


def policy(td):
    td["action"] = torch.full((*td.batch_size, A), POLICY_VALUE)
    return td


def agentic(score: float = 1.0, **kwargs) -> AgenticIntervention:
    return AgenticIntervention(obs_value, score_module(score), chunk_module(), **kwargs)


def scripted_env(human_steps=(), transform=None, seed=0):
    """Reach with a scripted "human" who takes over on the given step indices (0-based)."""
    import ur7e_envs
    from ur7e_envs.control import validate_action
    from ur7e_envs.operator import HUMAN, POLICY, InterventionInfoWrapper

    class ScriptedHuman(InterventionInfoWrapper):
        def reset(self, **kw):
            self.t = 0
            return super().reset(**kw)

        def step(self, action):
            a = validate_action(action)
            human = self.t in set(human_steps)
            executed = np.full(A, HUMAN_VALUE) if human else a
            self.t += 1
            obs, r, term, trunc, info = self.env.step(executed)
            return obs, r, term, trunc, self._tag(info, a, executed, HUMAN if human else POLICY)

    base = GymWrapper(ScriptedHuman(ur7e_envs.make("Reach")))
    base.set_info_dict_reader(InfoReader())
    ts = [InitTracker(), StepCounter(), DoubleToFloat()] + ([transform] if transform is not None else [])
    env = TransformedEnv(base, Compose(*ts))
    env.set_seed(seed)
    return env


def col(td, key):
    return td["next", key].squeeze(-1).tolist()


# ---------------------------------------------------------------------- behaviour
def test_never_fire_changes_nothing():
    plain = scripted_env()
    with_t = scripted_env(transform=agentic(score=0.0))
    a, b = plain.rollout(12, policy), with_t.rollout(12, policy)
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["action"], b["action"])
    assert col(b, "intervener") == [0] * 12
    assert torch.equal(b["next", "policy_action"], b["action"])
    assert torch.equal(b["next", "executed_action"], a["next", "executed_action"])
    assert col(b, "intervention_score") == [0.0] * 12
    assert not b["next", "agentic_fired"].any()
    assert (b["next", "recovery_goal", "index"] == -1).all()


def test_always_fire_runs_chunks_of_8_open_loop():
    env = scripted_env(transform=agentic(score=1.0))
    td = env.rollout(20, policy)
    assert col(td, "intervener") == [Intervener.AGENT] * 20
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 8, 16]
    for t in range(20):
        assert torch.allclose(td["action"][t], CHUNK[t % H]), t  # root action = executed
        assert torch.allclose(td["next", "executed_action"][t], CHUNK[t % H]), t
    assert torch.allclose(td["next", "policy_action"], torch.full((20, A), POLICY_VALUE))
    score = td["next", "intervention_score"].squeeze(-1)
    assert score[[0, 8, 16]].tolist() == [1.0] * 3
    assert torch.isnan(score[[1, 7, 9, 15]]).all()  # not scored inside a chunk


def test_cooldown_delays_the_next_trigger():
    env = scripted_env(transform=agentic(score=1.0, cooldown=2))
    td = env.rollout(20, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 10]
    assert col(td, "intervener")[8:10] == [0, 0]


def _scores(first: float, rest: float) -> Mod:
    """A scripted trigger: ``first`` on its first call, ``rest`` afterwards."""
    calls = []

    def score(o):
        calls.append(1)
        return torch.full((*o.shape[:-1], 1), first if len(calls) == 1 else rest)

    return Mod(score, ["observation"], ["intervention_score"])


def test_rechunk_threshold_gives_a_stall_back_to_back_chunks():
    fired = {}
    for rechunk in (None, 0.3):
        t = AgenticIntervention(obs_value, _scores(0.6, 0.4), chunk_module(), rechunk_threshold=rechunk)
        td = scripted_env(transform=t).rollout(20, policy)
        fired[rechunk] = td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist()
    assert fired[None] == [0] and fired[0.3] == [0, 8, 16]
    # only right after a chunk: the policy's own steps keep the full threshold
    t = AgenticIntervention(obs_value, _scores(0.6, 0.4), chunk_module(), rechunk_threshold=0.3, cooldown=1)
    td = scripted_env(transform=t).rollout(20, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0]


class Rising:
    """A value that rises by 1 per call: V = 1 at the reset, then V_t = t + 1."""

    def __init__(self):
        self.calls = 0

    def __call__(self, td):
        self.calls += 1
        return torch.full((*td.batch_size, 1), float(self.calls))


def test_hold_chunks_runs_one_intervention_to_its_limit_or_until_the_value_rose():
    # the trigger fires once (0.6, then 0.4 < tau): the intervention holds 3 chunks back-to-back, unscored
    t = AgenticIntervention(lambda td: torch.zeros(*td.batch_size, 1), _scores(0.6, 0.4), chunk_module(),
                            hold_chunks=3)
    td = scripted_env(transform=t).rollout(30, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 8, 16]
    assert col(td, "intervener")[:25] == [1] * 24 + [0]
    score = td["next", "intervention_score"].squeeze(-1)
    assert score[0] == 0.6 and torch.isnan(score[1:24]).all() and not torch.isnan(score[24:]).any()  # re-scored after

    # V rises by 1 per step: past hold_rise 5 after the first chunk, so the intervention hands back
    t = AgenticIntervention(Rising(), _scores(0.6, 0.4), chunk_module(), hold_chunks=3, hold_rise=5.0)
    td = scripted_env(transform=t).rollout(30, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0]
    t = AgenticIntervention(Rising(), _scores(0.6, 0.4), chunk_module(), hold_chunks=3, hold_rise=12.0)
    td = scripted_env(transform=t).rollout(30, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 8]
    # a human takeover ends the intervention: no held chunk after it
    t = AgenticIntervention(lambda td: torch.zeros(*td.batch_size, 1), _scores(0.6, 0.4), chunk_module(),
                            hold_chunks=3)
    td = scripted_env(human_steps=(10,), transform=t).rollout(30, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 8]
    for bad in ({"hold_chunks": 0}, {"hold_rise": 0.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            AgenticIntervention(obs_value, score_module(0.4), chunk_module(), **bad)


def test_fade_steps_hands_whole_episodes_back_to_the_policy():
    # always firing; the share of agent episodes falls 1 -> 0 over 40 executed steps (10-step episodes)
    t = agentic(1.0, fade_steps=(0, 40))
    env = scripted_env(transform=t)
    agent_episodes = []
    for _ in range(6):
        share = t.agent_share
        who = col(env.rollout(10, policy), "intervener")
        assert set(who) in ({0}, {1})  # whole episodes, with or without the agent
        agent_episodes.append((share, who[0] == 1))
    # shares 1, .75, .5, .25, 0, 0 allotted by error diffusion: on, off, on, off, off, off
    assert agent_episodes == [(1.0, True), (0.75, False), (0.5, True), (0.25, False), (0.0, False), (0.0, False)]
    assert t.steps_executed == 60
    assert set(col(scripted_env(transform=agentic(1.0)).rollout(10, policy), "intervener")) == {1}  # no fade
    for bad in ((10, 10), (-1, 5), (1, 2, 3)):
        with pytest.raises(ValueError, match="fade_steps"):
            agentic(1.0, fade_steps=bad)


def test_max_value_starts_no_chunk_near_the_goal():
    # always firing: the first chunk starts at V 1; after it V is 9 >= 5: neither a trigger nor a held chunk
    for max_value, hold, fired in ((5.0, 1, [0]), (5.0, 3, [0]), (12.0, 3, [0, 8]), (None, 3, [0, 8, 16])):
        t = AgenticIntervention(Rising(), score_module(1.0), chunk_module(), hold_chunks=hold, max_value=max_value)
        td = scripted_env(transform=t).rollout(30, policy)
        assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist()[:len(fired)] == fired
        if max_value is not None:
            assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == fired
            assert set(col(td, "intervener")[len(fired) * 8:]) == {0}  # the policy acts from there on


def test_execute_steps_redecodes_the_running_chunk_with_the_goal_of_its_start():
    from uniintervene_trl._keys import GOAL_INDEX_KEY

    class Memory:
        """One goal per retrieval: index 1, 2, ... (the chunk starts)."""

        calls = 0

        def retrieve(self, td, write=False):
            self.calls += 1
            return TensorDict({GOAL_INDEX_KEY: torch.full((*td.batch_size, 1), self.calls)}, td.batch_size)

    class Decoder:
        """Decode d of the goal g: action j of the chunk is 0.1 * g + 0.01 * d + 0.001 * j in every dimension."""

        calls = 0

        def __call__(self, td):
            self.calls += 1
            g = td.get(GOAL_INDEX_KEY).to(torch.float32)[..., None]  # [B, 1, 1]
            j = torch.arange(H, dtype=torch.float32)[:, None]
            td.set("recovery_chunk", (0.1 * g + 0.01 * self.calls + 0.001 * j).expand(*td.batch_size, H, A).clone())
            return td

    memory, decoder = Memory(), Decoder()
    t = AgenticIntervention(obs_value, score_module(1.0), decoder, memory, execute_steps=3)
    td = scripted_env(transform=t).rollout(16, policy)
    got = td["action"][:, 0].tolist()
    # chunk 1 (goal 1): decodes 1, 2, 3 at its steps 0, 3, 6, each new decode from its own step 0; chunk 2: goal 2
    want = [0.11, 0.111, 0.112, 0.12, 0.121, 0.122, 0.13, 0.131,
            0.24, 0.241, 0.242, 0.25, 0.251, 0.252, 0.26, 0.261]
    assert got == pytest.approx(want, abs=1e-6)
    assert memory.calls == 2 and decoder.calls == 6  # one goal per chunk, kept for its re-decodes
    assert col(td, "agentic_fired") == [True] + [False] * 7 + [True] + [False] * 7  # a chunk still lasts H steps
    for bad in (0, H + 1):
        with pytest.raises(ValueError, match="execute_steps"):
            agentic(execute_steps=bad)


def test_stall_patience_fires_whatever_the_score_once_a_stall_lasts():
    flat = AgenticIntervention(lambda td: torch.zeros(*td.batch_size, 1), score_module(0.0), chunk_module(),
                               stall_patience=5, stall_window=2)
    td = scripted_env(transform=flat).rollout(30, policy)
    # the 5th scored step in the stall fires (step 4), and again 5 scored steps after each chunk
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [4, 16, 28]

    class Rising:
        calls = 0

        def __call__(self, td):
            self.calls += 1
            return torch.full((*td.batch_size, 1), float(self.calls))

    up = AgenticIntervention(Rising(), score_module(0.0), chunk_module(), stall_patience=5, stall_window=2)
    td = scripted_env(transform=up).rollout(30, policy)
    assert not td["next", "agentic_fired"].any()  # V rises: never a stall, the score (0) decides
    with pytest.raises(ValueError, match="stall_patience"):
        AgenticIntervention(obs_value, score_module(0.4), chunk_module(), stall_patience=0)


def test_stall_threshold_fires_sooner_only_while_the_value_stalls():
    class Rising:
        """V = 0, 1, 2, ... on successive calls: never a stall once the window has filled."""

        calls = 0

        def __call__(self, td):
            self.calls += 1
            return torch.full((*td.batch_size, 1), float(self.calls))

    rising = Rising()
    flat = AgenticIntervention(lambda td: torch.zeros(*td.batch_size, 1), score_module(0.4), chunk_module(),
                               stall_threshold=0.3, stall_window=2)
    td = scripted_env(transform=flat).rollout(12, policy)
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 8]
    up = AgenticIntervention(rising, score_module(0.4), chunk_module(), stall_threshold=0.3, stall_window=2)
    td = scripted_env(transform=up).rollout(12, policy)
    fired = td["next", "agentic_fired"].squeeze(-1)
    assert not fired[2:].any()          # V rises by 1 per step: no stall once the window has filled
    with pytest.raises(ValueError, match="stall_window"):
        AgenticIntervention(obs_value, score_module(0.4), chunk_module(), stall_window=9)


def test_human_beats_agent_and_aborts_the_chunk():
    env = scripted_env(human_steps=(3, 4), transform=agentic(score=1.0))
    td = env.rollout(16, policy)
    who = col(td, "intervener")
    # agent 0-2, human 3-4 (chunk aborted), one policy step after the human, a fresh chunk from 6
    assert who[:7] == [1, 1, 1, 2, 2, 0, 1]
    assert torch.allclose(td["next", "executed_action"][3], torch.full((A,), HUMAN_VALUE))
    assert torch.allclose(td["action"][3], torch.full((A,), HUMAN_VALUE))  # executed, not the chunk's
    assert torch.allclose(td["next", "policy_action"], torch.full((16, A), POLICY_VALUE))
    assert torch.allclose(td["action"][6], CHUNK[0])  # restarted, not resumed
    assert td["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 6, 14]


def test_human_without_agent_keeps_the_wrapper_tags():
    env = scripted_env(human_steps=(2,), transform=agentic(score=0.0))
    td = env.rollout(5, policy)
    assert col(td, "intervener") == [0, 0, 2, 0, 0]


def test_real_operator_takeover_wins():
    from ur7e_envs.operator import OperatorConfig

    cfg = OperatorConfig(patience=2, reaction_delay=0, max_handbacks=0)
    env = make_env("Reach", operator=cfg, transforms=[agentic(score=1.0)], seed=0)
    td = env.rollout(12, policy)
    who = torch.tensor(col(td, "intervener"))
    assert set(who.tolist()) <= {1, 2} and (who == 2).any() and who[0] == 1
    human = who == 2
    assert not torch.allclose(td["next", "executed_action"][human], CHUNK[0].expand(int(human.sum()), A))
    assert torch.allclose(td["next", "policy_action"], torch.full((12, A), POLICY_VALUE))


def test_operator_clock_pauses_while_a_chunk_runs():
    """With pause_during_agentic the operator lets one chunk run before its stagnation clock goes on."""
    from ur7e_envs.operator import OperatorConfig

    first_human = {}
    for pause in (False, True):
        cfg = OperatorConfig(patience=3, reaction_delay=0, max_handbacks=0, pause_during_agentic=pause)
        env = make_env("PickEggplant", operator=cfg, transforms=[agentic(score=1.0)], seed=0)
        who = col(env.rollout(30, policy), "intervener")
        first_human[pause] = who.index(2)
    # the scripted chunks do nothing useful: without the pause the clock runs through the first chunk,
    # with it the operator's clock starts after the 8 agentic steps of its grace
    assert first_human[True] == first_human[False] + 8


def test_value_history_is_the_running_normalized_window():
    seen = []

    def record(td):
        seen.append(td["value_history"].clone())
        td["intervention_score"] = torch.zeros(*td.batch_size, 1)
        return td

    env = scripted_env(transform=AgenticIntervention(obs_value, record, chunk_module()))
    td = env.rollout(10, policy)
    v = torch.cat([td["value"][:1], td["next", "value"]]).squeeze(-1)  # V(o_0..o_10)
    assert torch.allclose(td["value"].squeeze(-1), v[:-1])
    expected = running_normalize_history(value_history(v[:-1], K=8), v[:-1])
    assert torch.allclose(torch.stack(seen).squeeze(1), expected, atol=1e-6)


def test_reset_clears_the_per_env_state():
    t = agentic(score=1.0)
    env = scripted_env(transform=t)
    env.rollout(3, policy)
    assert t.chunk_position.tolist() == [3]
    env.reset()
    assert t.chunk_position.tolist() == [H]
    assert bool((t._hist == t._hist[:, :1]).all()) and torch.equal(t._lo, t._hi)  # V_0 repeated
    td = env.rollout(2, policy)
    assert col(td, "agentic_fired") == [True, False]


def serial_env(transform, human_steps=((), ())):
    fns = [lambda h=h: scripted_env(human_steps=h).base_env for h in human_steps]
    base = SerialEnv(2, fns)
    env = TransformedEnv(base, Compose(InitTracker(), StepCounter(), DoubleToFloat(), transform))
    env.set_seed(0)
    return env


def test_serial_env_keeps_state_per_env():
    t = agentic(score=1.0)
    env = serial_env(t, human_steps=((2,), ()))
    td = env.rollout(10, policy)
    assert td["next", "intervener"].squeeze(-1).tolist() == [
        [1, 1, 2, 0, 1, 1, 1, 1, 1, 1, ],
        [1] * 10,
    ]
    assert torch.allclose(td["action"][1, 8], CHUNK[0]) and torch.allclose(td["action"][0, 8], CHUNK[4])
    # a partial reset clears env 0 only
    env.rollout(3, policy)
    before = t.chunk_position.clone()
    reset = TensorDict({"_reset": torch.tensor([[True], [False]])}, [2])
    env.reset(reset)
    assert t.chunk_position.tolist() == [H, int(before[1])]


# ---------------------------------------------------------------------- TorchRL transform checklist
def tiny_model_transform(obs_dim: int, rollout, router: bool = False, **kwargs) -> AgenticIntervention:
    """Fresh tiny networks: proxy value, intervention module, memory and recovery actor."""
    from uniintervene_trl.modules import (
        InterventionConfig,
        InterventionNet,
        ProxyValue,
        RecoveryActor,
        RecoveryPolicy,
        RecoveryPolicyConfig,
        make_intervention_module,
    )
    from uniintervene_trl.recovery import LatentEmbedder, MemoryRouter, RecoveryMemory

    class Tok:  # a stand-in tokenizer: tokens -> values, any length decodes (zero-padded)
        vocab_size = 4

        def decode(self, seqs):
            out = np.zeros((len(seqs), H, A))
            for j, s in enumerate(seqs):
                out[j].flat[: min(len(s), H * A)] = np.asarray(s[: H * A]) / 4.0
            return out, np.ones(len(seqs), dtype=bool)

    torch.manual_seed(0)
    value = ProxyValue(obs_dim, hidden=(16,), latent_dim=8)
    net = InterventionNet(InterventionConfig(state_dim=obs_dim, hidden=(16,), latent_dim=8, head_hidden=8,
                                             history_hidden=8, future_expansion=1))
    obs = rollout["observation"]
    fail = TensorDict({"observation": obs[:-2], "state": obs[:-2, :4]}, [obs.shape[0] - 2])
    goal = TensorDict({"observation": obs[2:], "state": obs[2:, :4]}, [obs.shape[0] - 2])
    memory = RecoveryMemory.from_segments(fail, goal, LatentEmbedder(value.encoder, ["observation"]), task="Reach",
                                          instruction="reach")
    if router:
        memory, kwargs = MemoryRouter([memory]), {"instruction": "reach", **kwargs}
    cfg = RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim, goal_state_dim=4, vocab_size=4, width=16,
                               ff_dim=32, context_hidden=(16,), max_len=8)
    actor = RecoveryActor(RecoveryPolicy(cfg), Tok(), chunk_shape=(H, A))
    return AgenticIntervention(value, make_intervention_module(net), actor, memory, threshold=0.0, **kwargs)


def test_single_env_check_with_fresh_networks():
    probe = make_env("Reach")
    rollout = probe.rollout(6)
    obs_dim = rollout["observation"].shape[-1]
    t = tiny_model_transform(obs_dim, rollout, record_keys=("risk", "trigger_score"))
    env = make_env("Reach", transforms=[t], seed=0)
    check_env_specs(env)
    td = env.rollout(9)
    assert td["next", "agentic_fired"].squeeze(-1).tolist()[:1] == [True]  # threshold 0: fires at once
    idx = td["next", "recovery_goal", "index"].squeeze(-1)
    assert (idx[:8] >= 0).all() and (idx[:8] == idx[0]).all()
    assert col(td, "intervener")[:8] == [1] * 8
    assert td["next", "value"].shape == (9, 1)
    # the score (here the trigger head's) and the recorded risk: scored at 0 and 8 only
    risk = td["next", "risk"].squeeze(-1)
    assert not torch.isnan(risk[[0, 8]]).any() and torch.isnan(risk[1:8]).all()
    score = td["next", "intervention_score"].squeeze(-1)
    assert torch.allclose(score[0], td["next", "trigger_score"][0, 0])


def test_memory_router_routes_by_instruction():
    probe = make_env("Reach")
    rollout = probe.rollout(6)
    t = tiny_model_transform(rollout["observation"].shape[-1], rollout, router=True)
    env = make_env("Reach", transforms=[t], seed=0)
    check_env_specs(env)
    assert (env.rollout(3)["next", "recovery_goal", "index"] >= 0).all()


def test_single_trans_env_check_scripted():
    check_env_specs(scripted_env(transform=agentic(score=1.0)))
    check_env_specs(scripted_env(transform=agentic(score=0.0)))


def test_serial_trans_env_check():
    env = serial_env(agentic(score=1.0))
    check_env_specs(env)
    env = make_env("Reach", num_envs=2, transforms=[agentic(score=1.0)], seed=0)
    check_env_specs(env)
    td = env.rollout(9, policy)
    assert td["next", "agentic_fired"].squeeze(-1)[:, [0, 8]].all()


def test_parallel_trans_env_check():
    env = make_env("Reach", num_envs=2, parallel=True, transforms=[agentic(score=1.0)], seed=0)
    try:
        check_env_specs(env)
        td = env.rollout(9, policy)
        assert td["next", "agentic_fired"].squeeze(-1)[:, [0, 8]].all()
        assert (td["next", "intervener"] == Intervener.AGENT).all()
    finally:
        env.close()


def test_collector_resets_the_chunk_at_episode_end():
    env = make_env("Reach", transforms=[agentic(score=1.0)], seed=0, max_episode_steps=12)
    collector = Collector(env, policy, frames_per_batch=20, total_frames=20)
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch["next", "done"].squeeze(-1).nonzero().squeeze(-1).tolist()[:1] == [11]
    # chunks at 0 and 8 (cut by the episode end at 11), a fresh one on the new episode's first step
    assert batch["next", "agentic_fired"].squeeze(-1).nonzero().squeeze(-1).tolist() == [0, 8, 12]
    assert torch.allclose(batch["action"][12], CHUNK[0])
    assert (batch["next", "intervener"] == Intervener.AGENT).all()


def test_transform_compose_and_repr():
    t = agentic(score=1.0)
    env = scripted_env(transform=None)
    env.append_transform(t)
    assert isinstance(env.transform, Compose) and env.transform[-1] is t
    td = env.rollout(3, policy)
    assert col(td, "intervener") == [1, 1, 1]
    assert "AgenticIntervention(threshold=0.5" in repr(t)


def test_transform_no_env_is_identity():
    t = agentic(score=1.0)
    td = TensorDict({"observation": torch.zeros(3, 4), "action": torch.zeros(3, A)}, [3])
    assert torch.equal(t(td.clone())["action"], td["action"])
    assert torch.equal(t.inv(td.clone())["action"], td["action"])


def test_transform_model_is_identity():
    t = agentic(score=1.0)
    model = nn.Sequential(t, nn.Identity())
    td = TensorDict({"observation": torch.ones(2, 4), "action": torch.ones(2, A)}, [2])
    assert torch.equal(model(td)["action"], torch.ones(2, A))


def test_transform_rb_is_identity():
    t = agentic(score=1.0)
    rb = ReplayBuffer(storage=LazyTensorStorage(10))
    rb.append_transform(t)
    td = TensorDict({"observation": torch.ones(4, 4), "action": torch.ones(4, A)}, [4])
    rb.extend(td)
    assert torch.equal(rb.sample(4)["action"], torch.ones(4, A))


def test_tags_survive_into_the_replay_buffer():
    env = scripted_env(human_steps=(3, 4, 5), transform=agentic(score=1.0))
    data = tag_transitions(env.rollout(20, policy))
    who = data["intervener"].squeeze(-1)
    human, agent = int((who == Intervener.HUMAN).sum()), int((who == Intervener.AGENT).sum())
    assert (human, agent) == (3, 16)
    assert torch.allclose(data["policy_action"], torch.full((20, A), POLICY_VALUE))
    assert torch.allclose(data["action"][0], CHUNK[0])
    rb = InterventionReplayBuffer(capacity=100, batch_size=4)
    rb.extend(data)
    assert len(rb.online) == 20 and len(rb.demo) == 3  # only human steps are routed to the demos
    stored = rb.online[:20]["intervener"].squeeze(-1)
    assert int((stored == Intervener.AGENT).sum()) == 16
    assert human / len(stored) == pytest.approx(0.15)  # IR = human / all; agent steps in the denominator


def test_hil_trainer_counts_agent_steps(monkeypatch, tmp_path):
    """The existing trainer, unchanged: a method whose env carries the transform stores its tags."""
    from uniintervene_trl.objectives.sac import SACConfig
    from uniintervene_trl.trainers.config import METHODS, HILConfig, MethodSpec
    from uniintervene_trl.trainers.hil import HILTrainer

    monkeypatch.setitem(METHODS, "agentic_test", MethodSpec(operator=True, transforms=lambda tr: [agentic(1.0)]))
    cfg = HILConfig(task="Reach", method="agentic_test", total_steps=40, training_starts=20, checkpoint_every=0,
                    progress_bar=False, hidden=(16, 16), sac=SACConfig(batch_size=8),
                    operator={"patience": 2, "reaction_delay": 0, "max_handbacks": 0},
                    env_kwargs={"max_episode_steps": 20})
    trainer = HILTrainer(cfg, str(tmp_path / "run"))
    episode = trainer.collect_episode()
    who = episode["intervener"].squeeze(-1)
    assert trainer.agent_steps == int((who == 1).sum()) > 0 and trainer.human_steps == int((who == 2).sum()) > 0
    assert trainer.agent_steps + trainer.human_steps == trainer.env_steps == 20  # always firing: no policy step
    assert torch.allclose(episode["action"][0], CHUNK[0])  # stored action = executed (the chunk's)
    assert not torch.allclose(episode["policy_action"][0], CHUNK[0])  # the SAC actor's proposal
    online = trainer.buffer.online[: len(trainer.buffer.online)]
    assert len(online) > 0 and set(online["intervener"].unique().tolist()) <= {1, 2}
    assert len(trainer.buffer.demo) == trainer.human_steps  # no demos loaded: only the routed human steps

if __name__ == "__main__":
    import sys

    pytest.main([__file__, "--capture", "no", "--exitfirst"] + sys.argv[1:])


def test_a_persons_viewer_shows_the_trigger():
    """The transform pushes who acts, V and s_int to the viewer of a person in the loop."""
    from ur7e_envs.teleop import HumanOperator, ScriptedDevice, TeleopViewer

    shown = []

    class Handle:
        def lock(self):
            import threading

            return threading.Lock()

        def set_texts(self, texts):
            shown.append(texts[0][3].splitlines())

        def sync(self):
            pass

        def is_running(self):
            return True

        def close(self):
            pass

    device = ScriptedDevice([{}, {}, {"twist": [0, 0, 1, 0, 0, 0]}])
    viewer = lambda e: TeleopViewer(e, device, launch=lambda *a, **k: Handle())  # noqa: E731
    env = make_env("Reach", operator=HumanOperator(device), gym_wrappers=[viewer], transforms=[agentic(score=1.0)],
                   seed=0)
    shown.clear()  # the resets of make_env's seeding
    td = env.rollout(3, policy)
    assert col(td, "intervener") == [1, 1, 2]
    # shown after the reset and each step: agentic steps with s_int (the trigger fired on the first), then the person
    assert shown[1][0] == "AGENTIC" and shown[1][-1] == "1.00  FIRED" and shown[2][-1] == "-"
    assert shown[3][0] == "HUMAN"
