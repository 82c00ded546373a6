"""SAC update throughput: our fused learner step vs a bare TorchRL SACLoss loop (and SB3's SAC).

All use the same networks (MLPs 256x2; ours and SACLoss with LayerNorm, SB3's stock
``MlpPolicy`` without), the same batch size (256) and, for ours and SACLoss, the same
pre-sampled batches from the same replay buffer. The bare loop is the sota-implementations
pattern (``loss(batch)`` -> summed backward -> three Adam steps -> ``SoftUpdate``) with the
same critic-to-actor schedule (``cta_ratio - 1`` critic-only steps, then a full one).
Timings are interleaved: blocks of updates A / B / C / A / B / C ..., medians over blocks,
so that all see the same machine load. ``speedup`` = SACLoss time / ours (target >= 2 at
``cta_ratio`` 2 on one thread). ``sb3_ms`` is one SB3 ``SAC.train`` gradient step
(critic + actor + temperature + Polyak, i.e. ``cta_ratio`` 1 semantics); dev-only: it is
``null`` when stable-baselines3 is not installed. With ``--env-steps`` it also times a
short full HIL-SERL run in state mode and reports wall-clock per 10k env steps.

    python bench/sac_throughput.py --updates 200 --env-steps 1000
    python bench/sac_throughput.py --json --cta-ratio 2 --threads 1
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.data import Bounded  # noqa: E402
from torchrl.objectives import SACLoss, SoftUpdate  # noqa: E402

from uniintervene_trl.data import InterventionReplayBuffer  # noqa: E402
from uniintervene_trl.modules import make_sac_modules  # noqa: E402
from uniintervene_trl.objectives import SACConfig, SACLearner  # noqa: E402

ACTION_DIM, BATCH = 7, 256


def _buffer(state_dim: int, n: int = 20_000) -> InterventionReplayBuffer:
    td = TensorDict({
        "observation": torch.randn(n, state_dim), "action": torch.rand(n, ACTION_DIM) * 2 - 1,
        "intervener": torch.zeros(n, 1, dtype=torch.long),
        "next": {"observation": torch.randn(n, state_dim), "reward": torch.zeros(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])
    rb = InterventionReplayBuffer(capacity=n, batch_size=BATCH)
    rb.add_demos(td[: n // 4])
    rb.extend(td)
    return rb


def sacloss_stepper(state_dim: int, cta_ratio: int, batches) -> Callable[[], None]:
    """One learner step of the bare SACLoss loop (``cta_ratio - 1`` critic-only steps, then a full one)."""
    actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (ACTION_DIM,)), state_dim)
    loss = SACLoss(actor, critic, num_qvalue_nets=2, loss_function="l2", alpha_init=1e-2, delay_qvalue=True)
    loss.make_value_estimator(gamma=0.97)
    upd = SoftUpdate(loss, tau=0.005)
    opt_a = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=3e-4)
    opt_c = torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=3e-4)
    opt_t = torch.optim.Adam([loss.log_alpha], lr=3e-4)

    def step() -> None:
        for _ in range(cta_ratio - 1):
            loss_q, _ = loss.qvalue_v2_loss(next(batches))
            opt_c.zero_grad(set_to_none=True)
            loss_q.mean().backward()
            opt_c.step()
            upd.step()
        out = loss(next(batches))
        for o in (opt_a, opt_c, opt_t):
            o.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        for o in (opt_a, opt_c, opt_t):
            o.step()
        upd.step()

    return step


def fused_stepper(state_dim: int, cta_ratio: int, batches, compile: bool = True, num_critics: int = 2,
                  num_min_qs: int | None = None) -> Callable[[], None]:
    """One :meth:`SACLearner.update` of the fused learner (HIL-SERL's SAC, RLPD's ensemble with ``num_critics``).

    ``bc_weight=0``: the math SACLoss runs, so the two are timed like for like (the BC term of the
    default adds one masked regression on the actor's output).
    """
    actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (ACTION_DIM,)), state_dim)
    learner = SACLearner(actor, critic, SACConfig(cta_ratio=cta_ratio, compile=compile, num_qvalue_nets=num_critics,
                                                  num_min_qs=num_min_qs, bc_weight=0.0))
    return lambda: learner.update(lambda n: next(batches))


def sb3_stepper(state_dim: int, n: int = 20_000) -> Callable[[], None] | None:
    """One SB3 ``SAC.train`` gradient step on a filled buffer, or ``None`` without stable-baselines3."""
    try:
        import gymnasium as gym
        from stable_baselines3 import SAC
        from stable_baselines3.common.logger import configure
    except ImportError:
        return None

    class _Spaces(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    model = SAC("MlpPolicy", _Spaces(), buffer_size=n, batch_size=BATCH, learning_starts=0, learning_rate=3e-4,
                tau=0.005, gamma=0.97, ent_coef="auto_0.01", policy_kwargs={"net_arch": [256, 256]}, device="cpu")
    model.set_logger(configure(None, []))
    rb = model.replay_buffer
    rb.observations[:] = np.random.randn(*rb.observations.shape).astype(np.float32)
    rb.next_observations[:] = np.random.randn(*rb.next_observations.shape).astype(np.float32)
    rb.actions[:] = np.random.uniform(-1, 1, rb.actions.shape).astype(np.float32)
    rb.full, rb.pos = True, 0
    return lambda: model.train(gradient_steps=1, batch_size=BATCH)


def interleaved(steppers: dict[str, Callable[[], None]], updates: int, blocks: int, warmup: int) -> dict[str, float]:
    """Median ms per step of each stepper over ``blocks`` interleaved blocks."""
    for step in steppers.values():
        for _ in range(warmup):
            step()
    per_block = max(1, updates // blocks)
    times: dict[str, list[float]] = {k: [] for k in steppers}
    for _ in range(blocks):
        for name, step in steppers.items():
            t0 = time.perf_counter()
            for _ in range(per_block):
                step()
            times[name].append(1e3 * (time.perf_counter() - t0) / per_block)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=200, help="timed learner steps per implementation")
    p.add_argument("--blocks", type=int, default=10, help="interleaved timing blocks (medians over blocks)")
    p.add_argument("--cta-ratio", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--state-dim", type=int, default=44)
    p.add_argument("--no-compile", action="store_true", help="time the fused learner eagerly")
    p.add_argument("--ensemble", type=int, nargs=2, default=None, metavar=("E", "K"),
                   help="also time the fused learner with RLPD's ensemble: E critics, min over K drawn per update")
    p.add_argument("--json", action="store_true", help="print one JSON object of the timings on the last line")
    p.add_argument("--env-steps", type=int, default=0, help="also time a HIL-SERL run of this many env steps")
    p.add_argument("--task", default="PickEggplant")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    rb = _buffer(args.state_dim)
    pool = [rb.sample() for _ in range(32)]  # the same batches for ours and SACLoss
    t0 = time.perf_counter()
    fused = fused_stepper(args.state_dim, args.cta_ratio, itertools.cycle(pool), compile=not args.no_compile)
    fused()  # compiles
    print(f"fused learner ready (first step incl. torch.compile: {time.perf_counter() - t0:.1f} s)")
    steppers = {"fused": fused, "sacloss": sacloss_stepper(args.state_dim, args.cta_ratio, itertools.cycle(pool))}
    if args.ensemble:
        e, k = args.ensemble
        ens = fused_stepper(args.state_dim, args.cta_ratio, itertools.cycle(pool), compile=not args.no_compile,
                            num_critics=e, num_min_qs=k)
        ens()  # compiles
        steppers["ensemble"] = ens
    sb3 = sb3_stepper(args.state_dim)
    if sb3 is None:
        print("stable-baselines3 not installed: sb3_ms skipped (dev-only: pip install stable-baselines3 --no-deps)")
    else:
        steppers["sb3"] = sb3
    ms = interleaved(steppers, args.updates, args.blocks, warmup=3)
    speedup = ms["sacloss"] / ms["fused"]
    print(f"bare SACLoss loop : {ms['sacloss']:7.2f} ms/update  (cta {args.cta_ratio}, {args.threads} thread(s))")
    print(f"SACLearner.update : {ms['fused']:7.2f} ms/update  speedup (SACLoss/ours) = {speedup:.2f}  (target >= 2)")
    if "ensemble" in ms:
        print(f"ensemble E={args.ensemble[0]} K={args.ensemble[1]} : {ms['ensemble']:7.2f} ms/update  "
              f"= {ms['ensemble'] / ms['fused']:.2f} x the twin critic")
    if "sb3" in ms:
        print(f"SB3 SAC.train     : {ms['sb3']:7.2f} ms/gradient step (cta 1 semantics, no LayerNorm)")
    if args.env_steps:
        from uniintervene_trl.trainers import HILConfig, HILTrainer

        cfg = HILConfig(task=args.task, total_steps=args.env_steps, checkpoint_every=0, eval_episodes=1,
                        progress_bar=False)
        t0 = time.perf_counter()
        HILTrainer(cfg, tempfile.mkdtemp()).train()
        dt = time.perf_counter() - t0
        print(f"HIL-SERL {args.task} (state, utd 1, cta 2): {dt:.0f} s for {args.env_steps} env steps "
              f"= {dt * 10_000 / args.env_steps / 60:.1f} min per 10k env steps")
    if args.json:
        print(json.dumps({"fused_ms": round(ms["fused"], 3), "torchrl_sacloss_ms": round(ms["sacloss"], 3),
                          "speedup": round(speedup, 3), "cta_ratio": args.cta_ratio, "threads": args.threads,
                          "sb3_ms": round(ms["sb3"], 3) if "sb3" in ms else None,
                          "ensemble_ms": round(ms["ensemble"], 3) if "ensemble" in ms else None,
                          "ensemble_over_twin": round(ms["ensemble"] / ms["fused"], 3) if "ensemble" in ms else None,
                          "ensemble": args.ensemble}))


if __name__ == "__main__":
    main()
