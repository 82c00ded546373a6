"""Latency of one recovery chunk: retrieve a goal + decode an 8 x 7 chunk (batch 1, CPU).

    python bench/recovery_latency.py [--memory runs/memory/PickEggplant --recovery runs/recovery/PickEggplant]

Times, at batch 1 on the CPU (one thread by default), what the online transform does when the
trigger fires (paper Algorithm 1: retrieve g_t, decode A_rec):

* ``retrieve_ms``: phi(o_t) (the frozen value encoder), top-1 cosine over the memory keys and
  the goal gather (:meth:`RecoveryMemory.retrieve`);
* ``generate_ms``: greedy token decoding of the recovery policy (key/value cache);
* ``detokenize_ms``: FAST decode of the tokens into the chunk;
* ``chunk_ms``: all three through the TensorDict interfaces (``memory.retrieve(td)`` then
  ``RecoveryActor(td)``), the number the <= 5 ms target is about.

Without artifacts, a memory of 120 random entries (PickEggplant's state size, 44), a freshly
initialised policy of the default size (width 256, 2 layers) and a FAST tokenizer fitted on
synthetic smooth chunks are timed, with decoding forced to the full ``max_len`` (the worst
case: a trained policy stops at its EOS, after about 10-25 tokens). The JSON line is last.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch
from tensordict import TensorDict

from uniintervene_trl._keys import INSTRUCTION_EMBEDDING_KEY, OBSERVATION_KEY
from uniintervene_trl.modules.recovery import (
    RecoveryActor,
    RecoveryPolicy,
    RecoveryPolicyConfig,
    load_recovery_policy,
    recovery_vocab_size,
)
from uniintervene_trl.modules.value import ProxyValue, load_proxy_value
from uniintervene_trl.recovery import LatentEmbedder, RecoveryMemory, load_recovery_memory
from uniintervene_trl.tokenizers import FASTTokenizer


def _time(fn, repeats: int, warmup: int) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def _synthetic(obs_dim: int = 44, items: int = 120, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    net = ProxyValue(obs_dim, output="sigmoid")
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 8)[None, :, None]
    chunks = (rng.normal(0, 0.3, (4000, 1, 7)) + rng.normal(0, 0.3, (4000, 1, 7)) * t
              + 0.1 * np.sin(6 * t + rng.uniform(0, 6, (4000, 1, 7))))
    chunks[..., 6] = np.sign(rng.normal(size=(4000, 1)))
    tok = FASTTokenizer().fit(np.clip(chunks, -1, 1))
    fail = TensorDict({OBSERVATION_KEY: torch.randn(items, obs_dim, generator=g),
                       "state": torch.randn(items, 22, generator=g)}, [items])
    memory = RecoveryMemory.from_segments(fail, fail.clone(), LatentEmbedder(net.encoder, [OBSERVATION_KEY]),
                                          task="PickEggplant")
    cfg = RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim, goal_state_dim=22, instruction_dim=32,
                               vocab_size=recovery_vocab_size(tok))
    policy = RecoveryPolicy(cfg).eval()
    with torch.no_grad():  # the worst case: EOS never wins before the last position
        policy.head.bias[policy.eos_id] = -1e4
    return memory, policy, tok


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--memory", default=None, help="recipes/build_memory.py output folder")
    p.add_argument("--recovery", default=None, help="recipes/train_recovery.py output folder")
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    if args.memory and args.recovery:
        with open(os.path.join(args.memory, "audit.json")) as f:
            audit = json.load(f)
        net, _ = load_proxy_value(audit["value"])
        memory = load_recovery_memory(os.path.join(args.memory, "memory"), net.encoder, task=audit["task"])
        policy, _ = load_recovery_policy(os.path.join(args.recovery, "policy_goal"))
        tok = FASTTokenizer.load(os.path.join(args.recovery, "tokenizer"))
        source = f"artifacts ({audit['task']})"
    else:
        memory, policy, tok = _synthetic()
        source = "synthetic (random weights, full-length decode)"
    cfg = policy.config
    actor = RecoveryActor(policy, tok)
    obs_dim = cfg.obs_dim
    td0 = TensorDict({OBSERVATION_KEY: torch.randn(obs_dim)}, [])
    if cfg.instruction_dim:
        td0.set(INSTRUCTION_EMBEDDING_KEY, torch.randn(cfg.instruction_dim))
    memory.retrieve(td0)
    inputs = actor._inputs(td0)
    tokens = policy.generate(*inputs)

    full = source.startswith("synthetic")
    retrieve_ms = _time(lambda: memory.retrieve(td0.clone(recurse=False)), args.repeats, args.warmup)
    generate_ms = _time(lambda: policy.generate(*inputs), args.repeats, args.warmup)
    detok_ms = _time(lambda: actor.decode_tokens(tokens), args.repeats, args.warmup)

    def chunk():
        td = td0.select(OBSERVATION_KEY, *([INSTRUCTION_EMBEDDING_KEY] if cfg.instruction_dim else []))
        memory.retrieve(td)
        return actor(td)["recovery_chunk"]

    chunk_ms = _time(chunk, args.repeats, args.warmup)
    n_tokens = int((tokens != cfg.vocab_size).sum())
    result = {"retrieve_ms": round(retrieve_ms, 3), "generate_ms": round(generate_ms, 3),
              "detokenize_ms": round(detok_ms, 3), "chunk_ms": round(chunk_ms, 3), "tokens_decoded": n_tokens,
              "max_len": cfg.max_len, "memory_items": len(memory), "threads": args.threads, "source": source,
              "target_ms": 5.0, "full_length_decode": bool(full and n_tokens >= cfg.max_len)}
    print(f"recovery chunk latency ({source}, {args.threads} thread(s)): retrieve {retrieve_ms:.2f} ms, "
          f"generate {generate_ms:.2f} ms ({n_tokens} positions), detokenize {detok_ms:.2f} ms, "
          f"chunk {chunk_ms:.2f} ms (target <= 5 ms)")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
