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

Each chunk head is timed side by side in one run (``--heads``, default all three): ``fast``
(token decoding under the coefficient budget, then the FAST decode), ``l1`` (one MLP pass)
and ``flow`` (``flow_steps`` MLP passes of the velocity network); for the continuous heads
``generate_ms`` is :meth:`RecoveryPolicy.predict_chunk` and ``detokenize_ms`` is 0.

Without artifacts, a memory of 120 random entries (PickEggplant's state size, 44), freshly
initialised policies of the default size (width 256; FAST: 2 layers; l1 / flow: a 256 x 256
head) and a FAST tokenizer fitted on synthetic smooth chunks are timed, with token decoding
forced to the full ``max_len`` (the worst case: a trained policy stops at its EOS, after about
10-25 tokens). With ``--recovery DIR [DIR ...]`` (``recipes/train_recovery.py`` outputs, any
head) the trained policies are timed instead. The JSON line is last: ``heads`` maps each head
to its timings, and the top-level fields repeat the first head's.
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

from uniintervene_trl._keys import INSTRUCTION_EMBEDDING_KEY, OBSERVATION_KEY, RECOVERY_HEADS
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


def _synthetic_memory(obs_dim: int = 44, items: int = 120, seed: int = 0) -> RecoveryMemory:
    g = torch.Generator().manual_seed(seed)
    net = ProxyValue(obs_dim, output="sigmoid")
    fail = TensorDict({OBSERVATION_KEY: torch.randn(items, obs_dim, generator=g),
                       "state": torch.randn(items, 22, generator=g)}, [items])
    return RecoveryMemory.from_segments(fail, fail.clone(), LatentEmbedder(net.encoder, [OBSERVATION_KEY]),
                                        task="PickEggplant")


def _synthetic_policy(head: str, obs_dim: int = 44, seed: int = 0) -> tuple[RecoveryPolicy, FASTTokenizer | None]:
    torch.manual_seed(seed)
    if head != "fast":
        cfg = RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim, goal_state_dim=22, instruction_dim=32,
                                   head=head)
        return RecoveryPolicy(cfg).eval(), None
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, 8)[None, :, None]
    chunks = (rng.normal(0, 0.3, (4000, 1, 7)) + rng.normal(0, 0.3, (4000, 1, 7)) * t
              + 0.1 * np.sin(6 * t + rng.uniform(0, 6, (4000, 1, 7))))
    chunks[..., 6] = np.sign(rng.normal(size=(4000, 1)))
    tok = FASTTokenizer().fit(np.clip(chunks, -1, 1))
    cfg = RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim, goal_state_dim=22, instruction_dim=32,
                               vocab_size=recovery_vocab_size(tok))
    policy = RecoveryPolicy(cfg).eval()
    with torch.no_grad():  # the worst case: EOS never wins before the budget forces it
        policy.head.bias[policy.eos_id] = -1e4
    return policy, tok


def _time_head(policy: RecoveryPolicy, tok: FASTTokenizer | None, memory: RecoveryMemory, args) -> dict:
    """The timings of one policy behind ``memory`` (batch 1)."""
    cfg = policy.config
    actor = RecoveryActor(policy, tok)
    td0 = TensorDict({OBSERVATION_KEY: torch.randn(cfg.obs_dim)}, [])
    if cfg.instruction_dim:
        td0.set(INSTRUCTION_EMBEDDING_KEY, torch.randn(cfg.instruction_dim))
    memory.retrieve(td0)
    inputs = actor._inputs(td0)
    if cfg.continuous:
        generate_ms = _time(lambda: policy.predict_chunk(*inputs), args.repeats, args.warmup)
        detok_ms, n_tokens = 0.0, 0
    else:
        tokens = policy.generate(*inputs, budget=actor.budget)
        generate_ms = _time(lambda: policy.generate(*inputs, budget=actor.budget), args.repeats, args.warmup)
        detok_ms = _time(lambda: actor.decode_tokens(tokens), args.repeats, args.warmup)
        n_tokens = int((tokens != cfg.vocab_size).sum())

    def chunk():
        td = td0.select(OBSERVATION_KEY, *([INSTRUCTION_EMBEDDING_KEY] if cfg.instruction_dim else []))
        memory.retrieve(td)
        return actor(td)["recovery_chunk"]

    retrieve_ms = _time(lambda: memory.retrieve(td0.clone(recurse=False)), args.repeats, args.warmup)
    chunk_ms = _time(chunk, args.repeats, args.warmup)
    return {"retrieve_ms": round(retrieve_ms, 3), "generate_ms": round(generate_ms, 3),
            "detokenize_ms": round(detok_ms, 3), "chunk_ms": round(chunk_ms, 3), "tokens_decoded": n_tokens,
            "max_len": cfg.max_len if not cfg.continuous else None,
            "flow_steps": cfg.flow_steps if cfg.head == "flow" else None, "target_ms": 5.0,
            "meets_target": chunk_ms <= 5.0}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--memory", default=None, help="recipes/build_memory.py output folder")
    p.add_argument("--recovery", nargs="+", default=None, help="recipes/train_recovery.py output folder(s)")
    p.add_argument("--heads", nargs="+", default=list(RECOVERY_HEADS), choices=list(RECOVERY_HEADS),
                   help="heads to time without artifacts (synthetic policies)")
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="also write the JSON here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    policies: list[tuple[RecoveryPolicy, FASTTokenizer | None]] = []
    if args.memory and args.recovery:
        with open(os.path.join(args.memory, "audit.json")) as f:
            audit = json.load(f)
        net, _ = load_proxy_value(audit["value"])
        memory = load_recovery_memory(os.path.join(args.memory, "memory"), net.encoder, task=audit["task"])
        for folder in args.recovery:
            policy, _ = load_recovery_policy(os.path.join(folder, "policy_goal"))
            tok = None if policy.config.continuous else FASTTokenizer.load(os.path.join(folder, "tokenizer"))
            policies.append((policy, tok))
        source = f"artifacts ({audit['task']})"
    else:
        memory = _synthetic_memory()
        policies = [_synthetic_policy(head) for head in args.heads]
        source = "synthetic (random weights, full-length token decode)"
    heads: dict[str, dict] = {}
    for policy, tok in policies:
        r = _time_head(policy, tok, memory, args)
        heads[policy.config.head] = r
        extra = (f"{r['tokens_decoded']} positions, detokenize {r['detokenize_ms']:.2f} ms" if tok is not None
                 else f"{policy.config.flow_steps} Euler steps" if policy.config.head == "flow" else "one MLP pass")
        print(f"recovery chunk latency [{policy.config.head}] ({source}, {args.threads} thread(s)): retrieve "
              f"{r['retrieve_ms']:.2f} ms, generate {r['generate_ms']:.2f} ms ({extra}), chunk {r['chunk_ms']:.2f} ms "
              f"(target <= 5 ms)")
    first = next(iter(heads.values()))
    result = {**first, "heads": heads, "memory_items": len(memory), "threads": args.threads, "source": source}
    if "fast" in heads and "l1" in heads:
        result["fast_over_l1"] = round(heads["fast"]["chunk_ms"] / heads["l1"]["chunk_ms"], 2)
    if "fast" in heads and "flow" in heads:
        result["fast_over_flow"] = round(heads["fast"]["chunk_ms"] / heads["flow"]["chunk_ms"], 2)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
