"""Fit FAST, train the goal-conditioned recovery policy (and its w/o-goal ablation), measure recovery in sim.

    python recipes/train_recovery.py --task PickEggplant --memory runs/memory/PickEggplant \\
        --out runs/recovery/PickEggplant

Reads what ``recipes/build_memory.py`` wrote (``<memory>/audit.json`` names the rollouts and
the proxy value). Then:

1. **FAST**: fit on every 8-step chunk (stride 1) of the train-split episodes' executed
   actions; report round-trip RMSE and tokens per chunk on the chunks of the test split;
2. **pi_rec** (Eq. 8) by BC on ALL mined candidates of the train split (``segments_train``),
   validated on those of the validation split; the same for ``goal=False`` ("w/o Memory
   Goal"); held-out token accuracy and decoded-chunk RMSE (normalized units);
3. **recovery rate in simulation** from held-out failure states (the steps where the mined
   trigger labels fire on test-split rollouts, restored with the sim snapshot): up to 2
   chunks of retrieve -> decode -> 8 open-loop steps, a recovery when the privileged progress
   rises by >= 0.2 with no unsafe step, against doing nothing (``zero``), the logged actions
   (``logged``), the ``goal=False`` policy (``no_goal``) and, for scale, the scripted expert
   closed-loop (``expert``, privileged);
4. the task's record of this head in ``docs/results/recovery.json`` gets the tokenizer, policy
   and rate fields (``recipes/make_table.py --recovery`` renders them).

``--head`` picks the chunk head (``RecoveryPolicyConfig.head``): ``fast`` (the paper's FAST
tokens, decoded under the tokenizer's coefficient budget so every chunk is valid;
``--unconstrained`` for the plain greedy decode), ``l1`` (a direct chunk regression, ACT's L1
loss) or ``flow`` (flow matching, pi0). The continuous heads skip step 1 (no tokenizer) and
train on the segments' raw chunks.

``--encoder NAME --encoder-kwargs JSON`` put a registry encoder
(:func:`~uniintervene_trl.modules.backbones.make_obs_encoder`) in front of both policies'
context MLP (``RecoveryPolicyConfig.encoder``; default ``default``: today's policy). The
memory's segments and the recovery trials are state vectors, so this recipe takes the state
encoder ``mlp`` only; the camera encoders (``cnn``, ``qwen3_vl``, ``siglip_gemma``) need the
cameras of ``o_t`` and of the goal, which a state-mode memory does not store (see
``docs/backbones.md``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
import ur7e_envs  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from uniintervene_trl._keys import (  # noqa: E402
    ACTION_CHUNK_KEY,
    GOAL_OBSERVATION_KEY,
    GOAL_STATE_KEY,
    INSTRUCTION_EMBEDDING_KEY,
    OBSERVATION_KEY,
    RECOVERY_HEADS,
    RECOVERY_TOKENS_KEY,
    Intervener,
)
from uniintervene_trl.collectors import ROLLOUT_SOURCE  # noqa: E402
from uniintervene_trl.data import RolloutDataset  # noqa: E402
from uniintervene_trl.envs import task_frame_slice  # noqa: E402
from uniintervene_trl.modules.recovery import (  # noqa: E402
    GOAL_FRAMES,
    RecoveryActor,
    RecoveryPolicyConfig,
    recovery_vocab_size,
    save_recovery_policy,
    tokenize_chunks,
)
from uniintervene_trl.modules.value import InstructionEmbedding, load_proxy_value  # noqa: E402
from uniintervene_trl.recovery import load_recovery_memory, proprio_of, score_episodes  # noqa: E402
from uniintervene_trl.recovery.evaluation import failure_states, recovery_rates, run_recovery_trials  # noqa: E402
from uniintervene_trl.results import DEFAULT_RECOVERY_RESULTS, git_commit, upsert_recovery_result  # noqa: E402
from uniintervene_trl.tokenizers import FASTConfig, FASTTokenizer, action_chunks, tokenizer_report  # noqa: E402
from uniintervene_trl.trainers.recovery import evaluate_recovery_policy, train_recovery_policy  # noqa: E402

logger = logging.getLogger("train_recovery")

INSTRUCTION_DIM = 32


def _chunks(dataset: RolloutDataset, split: str, horizon: int) -> np.ndarray:
    out = [action_chunks(ep.get("action").numpy(), horizon) for ep in dataset.episodes(split)]
    out = [c for c in out if c.shape[0]]
    return np.concatenate(out, 0) if out else np.zeros((0, horizon, 7))


def _with_targets(seg: TensorDict, tok: FASTTokenizer | None, vocab: int, max_len: int, instruction: torch.Tensor
                  ) -> tuple[TensorDict, float]:
    """The segments with the instruction and, for the token head (``tok``), the target token rows."""
    seg = seg.to_tensordict() if hasattr(seg, "to_tensordict") else seg
    if seg.shape[0] == 0:  # an empty split (e.g. no validation windows): nothing to tokenize
        return seg, 0.0
    seg.set(INSTRUCTION_EMBEDDING_KEY, instruction.expand(seg.shape[0], -1).clone())
    if tok is None:
        return seg, 0.0
    tokens, truncated = tokenize_chunks(tok, seg[ACTION_CHUNK_KEY].numpy(), vocab, max_len)
    seg.set(RECOVERY_TOKENS_KEY, tokens)
    return seg, float(np.asarray(truncated, dtype=float).mean()) if len(truncated) else 0.0


def _select_segments(seg: TensorDict, ds: RolloutDataset, which: str, horizon: int = 8) -> TensorDict:
    """The segments to imitate: all, the unperturbed ones (no injected perturbation step in the chunk), or the human's.

    A rollout step's ``perturbation`` tag is the injected perturbation's kind (0: none); ``intervener``
    is 2 where the (simulated) operator acted.
    """
    if which == "all" or seg.shape[0] == 0:
        return seg
    keep = []
    for eid, t in zip(seg["episode_id"].tolist(), seg["t"].tolist()):
        ep = ds.episode(eid)
        if which == "unperturbed":
            keep.append(bool((ep["perturbation"][t:t + horizon] == 0).all()))
        else:
            keep.append(bool((ep["intervener"][t:t + horizon] == 2).all()))
    mask = torch.as_tensor(keep, dtype=torch.bool)
    logger.info("segments %s: %d of %d kept", which, int(mask.sum()), len(keep))
    return seg[mask]


def prior_episode_counts(metas: list[dict]) -> dict[str, int]:
    """How many of the memory's prior episodes are scripted rollouts and how many HIL-SERL log episodes."""
    scripted = sum(m.get("source") == ROLLOUT_SOURCE for m in metas)
    return {"scripted": scripted, "hil_logs": len(metas) - scripted}


def _expert_windows(ds: RolloutDataset, split: str, instruction: torch.Tensor, horizon: int = 8,
                    stride: int = 2) -> TensorDict:
    """Every ``horizon``-step window (stride ``stride``) of a split acted by the expert or the operator alone.

    The segment layout of :func:`~uniintervene_trl.recovery.build.recovery_segments` (``o_t``, the
    hindsight goal ``o_{t+L}`` / ``s_{t+L}``, ``action_chunk``, ``episode_id``, ``t``): the scripted
    expert's and the operator's own chunks, from wherever the episodes went (after a perturbation
    too), not only the windows where the value rose. In a scripted rollout (``source ==
    ROLLOUT_SOURCE``) a window is kept when none of its steps carries an injected perturbation;
    in a HIL-SERL log (the learner's own episodes) only when the human acted every step of it: the
    operator's takeovers from the learner's own states (DAgger's data), never the learner's actions.
    """
    rows = []
    for eid in ds.episode_ids(split):
        ep = ds.episode(eid)
        n = ep.shape[0]
        if n < horizon:
            continue
        obs = torch.cat([ep["observation"], ep["next", "observation"][-1:]], 0)
        clean = (ep["perturbation"].reshape(-1) == 0).numpy()
        if ds.metas[eid].get("source") != ROLLOUT_SOURCE:
            clean &= (ep["intervener"].reshape(-1) == int(Intervener.HUMAN)).numpy()
        for t in range(0, n - horizon + 1, stride):
            if clean[t:t + horizon].all():
                rows.append((eid, t, obs[t], obs[t + horizon], ep["action"][t:t + horizon]))
    if not rows:
        return TensorDict({}, [0])
    eids, ts, o, g, a = zip(*rows)
    goal = torch.stack(g)
    td = TensorDict({OBSERVATION_KEY: torch.stack(o), GOAL_OBSERVATION_KEY: goal, GOAL_STATE_KEY: proprio_of(goal),
                     ACTION_CHUNK_KEY: torch.stack(a).float(), "episode_id": torch.as_tensor(eids),
                     "t": torch.as_tensor(ts)}, [len(rows)])
    td.set(INSTRUCTION_EMBEDDING_KEY, instruction.expand(len(rows), -1).clone())
    logger.info("expert windows of %s: %d", split, len(rows))
    return td


@torch.no_grad()
def _value_gain_weights(net, seg: TensorDict, beta: float, max_weight: float = 20.0) -> torch.Tensor:
    """Advantage weights ``exp((V(o_{t+L}) - V(o_t)) / beta)`` (AWR, Peng et al. 2019), clipped, mean 1: ``[N, 1]``."""
    if seg.shape[0] == 0:
        return torch.zeros(0, 1)
    gain = net.value(seg[GOAL_OBSERVATION_KEY]) - net.value(seg[OBSERVATION_KEY])
    w = torch.exp((gain - gain.max()) / beta)
    w = (w / w.mean()).clamp_max(max_weight)
    return (w / w.mean()).reshape(-1, 1).float()


def _memory_audit(memory: str, task: str, value: str | None = None, flag: str = "--memory") -> dict:
    """The ``audit.json`` of a ``build_memory.py`` folder for ``task`` (and, given, scored by ``value``);
    exits naming the problem."""
    path = os.path.join(memory, "audit.json")
    try:
        with open(path) as f:
            audit = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"{flag} {memory}: cannot read {path}: {e}") from e
    if audit.get("task") != task:
        raise SystemExit(f"{memory} holds the memory of {audit.get('task')}, not {task}")
    if value is not None and os.path.normpath(audit.get("value", "")) != os.path.normpath(value):
        raise SystemExit(f"{flag} {memory} scores its episodes with {audit.get('value')}, not {value}: "
                         "its failure states would not be the ones this value picks")
    return audit


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--memory", required=True, help="output folder of recipes/build_memory.py")
    p.add_argument("--out", required=True)
    p.add_argument("--epochs", type=int, default=30, help="paper: 30")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-4, help="paper head LR")
    p.add_argument("--max-len", type=int, default=32, help="token positions per chunk, EOS included")
    p.add_argument("--vocab-size", type=int, default=1024, help="FAST BPE vocabulary (paper default 1024)")
    p.add_argument("--dropout", type=float, default=0.0, help="dropout of the policy's Transformer layers")
    p.add_argument("--head", default="fast", choices=list(RECOVERY_HEADS),
                   help="chunk head: FAST tokens (paper), l1 chunk regression (ACT) or flow matching (pi0)")
    p.add_argument("--head-hidden", type=int, nargs="+", default=[256, 256],
                   help="hidden widths of a continuous head's MLP")
    p.add_argument("--flow-steps", type=int, default=10, help="Euler steps of the flow head at inference (pi0: 10)")
    p.add_argument("--segments", default="all", choices=["all", "unperturbed", "human", "expert_windows"],
                   help="which segments to imitate: all mined ones, the mined ones whose chunk has no injected "
                        "perturbation step (the expert's / operator's own actions), the mined ones the (simulated) "
                        "human executed, or every unperturbed 8-step window of the split's episodes (not mined by "
                        "value rise; hindsight goal o_t+L, or the retrieved one with --goal-source retrieved)")
    p.add_argument("--window-stride", type=int, default=2, help="stride of --segments expert_windows")
    p.add_argument("--weighting", default="uniform", choices=["uniform", "value_gain"],
                   help="uniform BC, or advantage-weighted: each segment weighs exp((V(o_t+L) - V(o_t)) / beta)")
    p.add_argument("--awr-beta", type=float, default=0.1, help="temperature of --weighting value_gain")
    p.add_argument("--unconstrained", action="store_true",
                   help="FAST: decode without the coefficient budget (invalid decodes fall back to pad_truncate)")
    p.add_argument("--goal-source", default="hindsight", choices=["hindsight", "retrieved"],
                   help="the goal a training segment is conditioned on: its own o_{t+L} (the paper's BC pairs) or "
                        "the memory's top-1 goal from another episode (what the policy sees when deployed)")
    p.add_argument("--goal-frame", default="world", choices=list(GOAL_FRAMES),
                   help="the goal as stored (world, the paper's) or moved into this episode's task frame relative to "
                        "now (task: transfers across episodes whose objects lie elsewhere)")
    p.add_argument("--states", type=int, default=60, help="held-out failure states for the recovery rate")
    p.add_argument("--chunks", type=int, default=2)
    p.add_argument("--execute-steps", type=int, default=None,
                   help="steps run of each decoded chunk before the next is decoded (receding horizon); "
                        "default: the whole chunk, open-loop (the paper)")
    p.add_argument("--min-rise", type=float, default=0.2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--states-memory", default=None,
                   help="draw the held-out failure states from this memory's test episodes instead of --memory's "
                        "(the same value artifact): compare heads trained on different memories on the same states")
    p.add_argument("--states-seed", type=int, default=None,
                   help="sampling seed of the held-out failure states (default: --seed); fix it to compare "
                        "training seeds on the same states")
    p.add_argument("--results", default=DEFAULT_RECOVERY_RESULTS, help="recovery results file ('' to skip)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--encoder", default="default", choices=["default", "mlp", "cnn", "qwen3_vl", "siglip_gemma"],
                   help="observation encoder shared by o_t and o_g before the context MLP (state memories: "
                        "default or mlp)")
    p.add_argument("--encoder-kwargs", default=None, type=json.loads,
                   help='JSON arguments of the encoder, e.g. \'{"out_features": 128}\' (weights paths: local folders)')
    args = p.parse_args()
    if args.encoder_kwargs is not None and not isinstance(args.encoder_kwargs, dict):
        p.error("--encoder-kwargs must be a JSON object")
    if args.encoder_kwargs is not None and args.encoder == "default":
        p.error("--encoder-kwargs needs --encoder (mlp)")
    if args.encoder not in ("default", "mlp"):
        p.error(f"--encoder {args.encoder} reads cameras, but the recovery memory's segments and the sim trials are "
                "state vectors (no o_t / goal images): use --encoder mlp, or build the policy in code with "
                "RecoveryPolicyConfig(encoder=..., obs_mode='pixels') on data that holds the cameras")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t0 = time.perf_counter()
    audit = _memory_audit(args.memory, args.task)
    states_audit = (None if args.states_memory is None
                    else _memory_audit(args.states_memory, args.task, audit["value"], flag="--states-memory"))
    os.makedirs(args.out, exist_ok=True)
    ds = RolloutDataset(audit["rollouts"])
    net, _ = load_proxy_value(audit["value"])
    instruction_text = ds.instructions.get(args.task, "")
    instruction = InstructionEmbedding(INSTRUCTION_DIM)([instruction_text])[0]

    # 1. FAST on the train split's chunks, reported on the test split's (the token head only)
    fast_cfg = FASTConfig(max_len=args.max_len, vocab_size=args.vocab_size)
    train_chunks, test_chunks = _chunks(ds, "train", fast_cfg.horizon), _chunks(ds, "test", fast_cfg.horizon)
    tok, tok_report, vocab = None, {}, args.vocab_size
    if args.head == "fast":
        tok = FASTTokenizer(fast_cfg).fit(train_chunks, meta={"task": args.task})
        tok.save(os.path.join(args.out, "tokenizer"))
        tok_report = tokenizer_report(tok, test_chunks)
        logger.info("FAST: %d train / %d test chunks, vocab %d, RMSE %.4f, %.1f tokens per chunk", len(train_chunks),
                    len(test_chunks), tok.vocab_size, tok_report["rmse"], tok_report["tokens_per_chunk"])
        vocab = recovery_vocab_size(tok)

    # 2. pi_rec and its w/o-goal ablation on every candidate segment (or the chosen segments)
    if args.segments == "expert_windows":
        seg_train, seg_val = (_expert_windows(ds, split, instruction, stride=args.window_stride)
                              for split in ("train", "val"))
    else:
        seg_train, seg_val = (_select_segments(TensorDict.load_memmap(os.path.join(args.memory, f"segments_{split}"))
                                               .to_tensordict(), ds, args.segments) for split in ("train", "val"))
    seg_train, trunc_train = _with_targets(seg_train, tok, vocab, args.max_len, instruction)
    seg_val, trunc_val = _with_targets(seg_val, tok, vocab, args.max_len, instruction)
    if args.weighting == "value_gain":
        for seg in (seg_train, seg_val):
            seg.set("sample_weight", _value_gain_weights(net, seg, args.awr_beta))
    if args.goal_source == "retrieved":
        goal_memory = load_recovery_memory(os.path.join(args.memory, "memory"), net.encoder, task=args.task)
        for seg in (seg_train, seg_val):
            if seg.shape[0]:
                goal_memory.retrieve_excluding(seg)
    if seg_train.shape[0] == 0:
        raise SystemExit(f"{args.memory} holds no candidate segments of the train split: nothing to train on "
                         "(rebuild the memory with more rollouts or a smaller --delta, and say so)")
    obs_dim = seg_train["observation"].shape[-1]
    policies, evals, histories = {}, {}, {}
    for name, goal in (("goal", True), ("no_goal", False)):
        cfg = RecoveryPolicyConfig(obs_dim=obs_dim, goal_obs_dim=obs_dim if goal else 0,
                                   goal_state_dim=seg_train["recovery_goal", "state"].shape[-1] if goal else 0,
                                   instruction_dim=INSTRUCTION_DIM, vocab_size=vocab, max_len=args.max_len, goal=goal,
                                   dropout=args.dropout, encoder=args.encoder, encoder_kwargs=args.encoder_kwargs,
                                   head=args.head, head_hidden=tuple(args.head_hidden), flow_steps=args.flow_steps,
                                   goal_frame=args.goal_frame if goal else "world",
                                   task_frame=task_frame_slice(args.task) if goal and args.goal_frame == "task" else None)
        policy, history = train_recovery_policy(seg_train, seg_val if seg_val.shape[0] else None, cfg,
                                                epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                                                seed=args.seed)
        save_recovery_policy(policy, os.path.join(args.out, f"policy_{name}"),
                             {"task": args.task, "memory": os.path.normpath(args.memory), "epochs": args.epochs,
                              "goal_source": args.goal_source, "head": args.head})
        policies[name] = policy
        histories[name] = history
        evals[name] = (evaluate_recovery_policy(policy, tok, seg_val, constrained=not args.unconstrained, seed=args.seed)
                       if seg_val.shape[0] else {})
        logger.info("pi_rec %s: %s", name, evals[name])

    # 3. recovery rate from held-out failure states
    memory = load_recovery_memory(os.path.join(args.memory, "memory"), net.encoder, task=args.task)
    env = ur7e_envs.make(args.task, obs_mode="state")
    states_ds = ds if states_audit is None else RolloutDataset(states_audit["rollouts"])
    test_eps = score_episodes(net, states_ds, "test")
    states = failure_states(env, states_ds, test_eps, max_states=args.states, horizon=args.chunks * 8,
                            seed=args.seed if args.states_seed is None else args.states_seed)
    actors = {name: RecoveryActor(pol.eval(), tok, constrained=not args.unconstrained) for name, pol in policies.items()}

    decoded = {"chunks": 0, "valid": 0}  # the chunks the trials ran, and how many decoded well-formed

    class WithGoal:
        """The goal head: the goal retrieved at a chunk window's first decode is kept for the window's
        re-decodes (--execute-steps), as the online transform keeps one goal per trigger."""

        goal = None

        def reset(self):
            self.goal = None

        def __call__(self, td):
            if self.goal is None:
                before = set(td.keys(True, True))
                memory.retrieve(td)
                self.goal = td.select(*(k for k in td.keys(True, True) if k not in before))
            else:
                td.update(self.goal)
            td = actors["goal"](td)
            decoded["chunks"] += int(td["recovery_chunk_valid"].numel())
            decoded["valid"] += int(td["recovery_chunk_valid"].sum())
            return td["recovery_chunk"].numpy()

    with_goal = WithGoal()

    def without_goal(td):
        return actors["no_goal"](td)["recovery_chunk"].numpy()

    sources = {"recovery": with_goal, "no_goal": without_goal, "zero": "zero", "logged": "logged",
               "expert": "expert"}
    trials = {name: run_recovery_trials(env, states, src, chunks=args.chunks, min_rise=args.min_rise,
                                        instruction=instruction, execute=args.execute_steps)
              for name, src in sources.items()}
    rates = recovery_rates(trials)
    for name, r in rates.items():
        logger.info("recovery %-9s %.2f (unsafe %.2f, rise %.3f, %d states)", name, r["rate"], r["unsafe"], r["rise"],
                    r["states"])

    report = {"task": args.task, "fast": tok_report, "fast_chunks": {"train": len(train_chunks), "test": len(test_chunks)},
              "segments": {"train": seg_train.shape[0], "val": seg_val.shape[0]},
              "truncated": {"train": trunc_train, "val": trunc_val}, "policy": evals,
              "history": histories, "recovery": rates, "seconds": time.perf_counter() - t0, "args": vars(args)}
    with open(os.path.join(args.out, "report.json"), "w") as f:
        json.dump(report, f, indent=1, default=float)
    trial_valid = decoded["valid"] / decoded["chunks"] if decoded["chunks"] else None
    fast = (f"FAST RMSE {tok_report['rmse']:.4f}, {tok_report['tokens_per_chunk']:.1f} tokens/chunk, token acc "
            f"{evals['goal'].get('token_accuracy', float('nan')):.3f} | " if tok is not None else "")
    print(f"{args.task} [{args.head}]: {fast}chunk RMSE {evals['goal'].get('chunk_rmse', float('nan')):.3f}, valid "
          f"{evals['goal'].get('valid_rate', float('nan')):.2f} | recovery "
          + ", ".join(f"{k} {v['rate']:.2f}" for k, v in rates.items()) + f" ({len(states)} states)")
    if args.results:
        tok_fields = {"tokenizer_rmse": tok_report["rmse"], "tokenizer_rmse_raw": tok_report["rmse_raw"],
                      "tokens_per_chunk": tok_report["tokens_per_chunk"], "tokenizer_vocab": tok.vocab_size,
                      "token_accuracy": evals["goal"].get("token_accuracy"),
                      "greedy_exact": evals["goal"].get("greedy_exact"),
                      "unconstrained_valid_rate": evals["goal"].get("unconstrained_valid_rate"),
                      "no_goal_token_accuracy": evals["no_goal"].get("token_accuracy")} if tok is not None else {}
        upsert_recovery_result(args.results, args.task, {
            **tok_fields, "chunk_rmse_raw": evals["goal"].get("chunk_rmse"),
            "valid_rate": evals["goal"].get("valid_rate", trial_valid), "trial_valid_rate": trial_valid,
            "val_loss": evals["goal"].get("loss"),
            "recovery_rate": rates["recovery"]["rate"], "recovery_states": rates["recovery"]["states"],
            "recovery_unsafe": rates["recovery"]["unsafe"],
            "baselines": {k: rates[k]["rate"] for k in ("zero", "logged", "no_goal")},
            "expert_rate": rates["expert"]["rate"], "segments_train": seg_train.shape[0],
            "goal_source": args.goal_source, "recovery_config": {k: getattr(args, k) for k in (
                "epochs", "lr", "max_len", "vocab_size", "dropout", "goal_source", "chunks", "min_rise", "head",
                "head_hidden", "flow_steps", "unconstrained", "states", "seed", "segments", "weighting",
                "awr_beta", "window_stride", "goal_frame", "execute_steps", "states_seed")}
            | ({"states_memory": os.path.normpath(args.states_memory)} if args.states_memory else {}),
            "memory": os.path.normpath(args.memory), "prior_episodes": prior_episode_counts(ds.metas),
            "commit": git_commit(),
        }, head=args.head)


if __name__ == "__main__":
    main()
