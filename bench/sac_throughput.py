"""SAC update throughput: our learner step vs a bare TorchRL SACLoss loop, side by side.

Both use the same networks (LayerNorm MLPs 256x2), batch (256) and replay buffer; the bare
loop is the sota-implementations pattern (``loss(batch)`` -> summed backward -> three Adam
steps -> ``SoftUpdate``). ``ratio`` = bare time / ours (target >= 0.9). With ``--env-steps``
it also times a short full HIL-SERL run in state mode and reports wall-clock per 10k env steps.

    python bench/sac_throughput.py --updates 200 --env-steps 1000
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.data import Bounded  # noqa: E402
from torchrl.objectives import SACLoss, SoftUpdate  # noqa: E402

from uniintervene_trl.data import InterventionReplayBuffer  # noqa: E402
from uniintervene_trl.modules import make_sac_modules  # noqa: E402
from uniintervene_trl.objectives import SACConfig, SACLearner  # noqa: E402


def _buffer(state_dim: int, n: int = 20_000) -> InterventionReplayBuffer:
    td = TensorDict({
        "observation": torch.randn(n, state_dim), "action": torch.rand(n, 7) * 2 - 1,
        "intervener": torch.zeros(n, 1, dtype=torch.long),
        "next": {"observation": torch.randn(n, state_dim), "reward": torch.zeros(n, 1),
                 "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])
    rb = InterventionReplayBuffer(capacity=n, batch_size=256)
    rb.add_demos(td[: n // 4])
    rb.extend(td)
    return rb


def bare_loop(rb, state_dim: int, updates: int) -> float:
    actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (7,)), state_dim)
    loss = SACLoss(actor, critic, num_qvalue_nets=2, loss_function="l2", alpha_init=1e-2, delay_qvalue=True)
    loss.make_value_estimator(gamma=0.97)
    upd = SoftUpdate(loss, tau=0.005)
    opts = [torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=3e-4),
            torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=3e-4),
            torch.optim.Adam([loss.log_alpha], lr=3e-4)]
    t0 = time.perf_counter()
    for _ in range(updates):
        out = loss(rb.sample())
        for o in opts:
            o.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        for o in opts:
            o.step()
        upd.step()
    return (time.perf_counter() - t0) / updates


def ours(rb, state_dim: int, updates: int) -> float:
    actor, critic = make_sac_modules(Bounded(-1.0, 1.0, (7,)), state_dim)
    learner = SACLearner(actor, critic, SACConfig(cta_ratio=1))
    t0 = time.perf_counter()
    for _ in range(updates):
        learner.update(rb.sample)
    return (time.perf_counter() - t0) / updates


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--state-dim", type=int, default=44)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--env-steps", type=int, default=0, help="also time a HIL-SERL run of this many env steps")
    p.add_argument("--task", default="PickEggplant")
    args = p.parse_args()
    torch.set_num_threads(1)
    rb = _buffer(args.state_dim)
    bare, mine = [], []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        bare.append(bare_loop(rb, args.state_dim, args.updates))
        mine.append(ours(rb, args.state_dim, args.updates))
    b, m = min(bare), min(mine)
    print(f"bare SACLoss loop : {1e3 * b:7.2f} ms/update")
    print(f"SACLearner.update : {1e3 * m:7.2f} ms/update   ratio (bare/ours) = {b / m:.2f}  (target >= 0.9)")
    if args.env_steps:
        from uniintervene_trl.trainers import HILConfig, HILTrainer

        cfg = HILConfig(task=args.task, total_steps=args.env_steps, checkpoint_every=0, eval_episodes=1,
                        progress_bar=False)
        t0 = time.perf_counter()
        HILTrainer(cfg, tempfile.mkdtemp()).train()
        dt = time.perf_counter() - t0
        print(f"HIL-SERL {args.task} (state, utd 1, cta 2): {dt:.0f} s for {args.env_steps} env steps "
              f"= {dt * 10_000 / args.env_steps / 60:.1f} min per 10k env steps")


if __name__ == "__main__":
    main()
