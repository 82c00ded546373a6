"""Per-step cost of the AgenticIntervention transform outside chunks (batch 1, CPU, state mode).

    python bench/agentic_step.py [--task PickEggplant] [--steps 300]

Times ``env.step`` of the same TorchRL env (``make_env(task)``) side by side:

* ``plain_ms``: without the transform;
* ``agentic_ms``: with :class:`~uniintervene_trl.transforms.AgenticIntervention` placed last and
  a threshold of 2.0, so the trigger is scored every step but never fires: the cost the online
  loop pays on every step outside a chunk (proxy value, value history, intervention module);
* ``overhead_ms``: their difference (target <= 3 ms on one core, issue 13).

Networks are freshly initialised at the default sizes (the cost does not depend on the
weights); the recovery side (memory, policy) is built but not called, its per-chunk cost is
``bench/recovery_latency.py``. The JSON line is last.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import torch
from tensordict import TensorDict
from torchrl.envs.utils import step_mdp

from uniintervene_trl._keys import OBSERVATION_KEY
from uniintervene_trl.envs import make_env
from uniintervene_trl.modules import (
    InterventionConfig,
    InterventionNet,
    ProxyValue,
    RecoveryActor,
    RecoveryPolicy,
    RecoveryPolicyConfig,
    make_intervention_module,
)
from uniintervene_trl.recovery import LatentEmbedder, RecoveryMemory
from uniintervene_trl.transforms import AgenticIntervention


class _IdTokenizer:
    """A stand-in tokenizer for the (never called) recovery actor."""

    vocab_size = 8

    def decode(self, seqs):  # pragma: no cover - never fires in this bench
        import numpy as np

        return np.zeros((len(seqs), 8, 7)), np.ones(len(seqs), dtype=bool)


def _time_steps(env, steps: int) -> float:
    td = env.reset()
    times = []
    for _ in range(steps):
        td["action"] = env.action_spec.rand()
        t = time.perf_counter()
        out = env.step(td)
        times.append(time.perf_counter() - t)
        td = step_mdp(out)
        if bool(out["next", "done"].any()):
            td = env.reset()
    return 1e3 * statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="PickEggplant")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    probe = make_env(args.task)
    obs_dim = probe.observation_spec[OBSERVATION_KEY].shape[-1]
    rollout = probe.rollout(20)
    value = ProxyValue(obs_dim, output="sigmoid")
    net = InterventionNet(InterventionConfig(state_dim=obs_dim, latent_dim=value.encoder.out_features))
    obs = rollout[OBSERVATION_KEY]
    n = obs.shape[0] - 8
    fail = TensorDict({"observation": obs[:n], "state": obs[:n, :22]}, [n])
    goal = TensorDict({"observation": obs[8:], "state": obs[8:, :22]}, [n])
    memory = RecoveryMemory.from_segments(fail, goal, LatentEmbedder(value.encoder, ["observation"]), task=args.task)
    policy = RecoveryPolicy(RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim, goal_state_dim=22,
                                                 vocab_size=8))
    transform = AgenticIntervention(value, make_intervention_module(net), RecoveryActor(policy, _IdTokenizer()),
                                    memory, threshold=2.0)

    plain = make_env(args.task)
    agentic = make_env(args.task, transforms=[transform])
    _time_steps(plain, 20)
    _time_steps(agentic, 20)  # warm-up
    plain_ms = _time_steps(plain, args.steps)
    agentic_ms = _time_steps(agentic, args.steps)
    result = {"task": args.task, "plain_ms": round(plain_ms, 3), "agentic_ms": round(agentic_ms, 3),
              "overhead_ms": round(agentic_ms - plain_ms, 3), "target_overhead_ms": 3.0, "threads": args.threads,
              "steps": args.steps}
    print(f"{args.task}: env.step {plain_ms:.2f} ms plain, {agentic_ms:.2f} ms with AgenticIntervention "
          f"(overhead {agentic_ms - plain_ms:.2f} ms outside chunks; target <= 3 ms)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
