"""Diagnostic: is it the tokens or the data? A continuous chunk regressor on the recovery segments.

    python recipes/diagnose_recovery.py --task TubeInsertion --memory runs/memory/TubeInsertion \\
        --goal hindsight retrieved none

Trains, on the same BC segments as ``recipes/train_recovery.py`` (every mined candidate of the
train split; validation on the validation split's), a LayerNorm MLP that regresses the ``8 x 7``
chunk directly (Huber loss, the FA-RL recovery head's loss) from ``o_t`` and the goal, for each
goal source:

* ``hindsight``: the segment's own ``o_{t+L}`` / ``s_{t+L}`` (the paper's BC pairs);
* ``retrieved``: the memory's top-1 goal from another episode (what is retrieved when deployed);
* ``none``: no goal (the "w/o Memory Goal" ablation).

It reports the validation RMSE (beside predicting the mean chunk) and the sim recovery rate from
the same held-out failure states as ``train_recovery.py`` (same sampling seed), and writes
``<memory>/diagnosis_<goal>.json`` and the task's ``regressor`` entry of
``docs/results/recovery_diagnosis.json`` (``--results``). Not a method of the toolkit: a
yardstick for the token policy.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402
import ur7e_envs  # noqa: E402
from tensordict import TensorDict  # noqa: E402

from uniintervene_trl._keys import GOAL_OBSERVATION_KEY, GOAL_STATE_KEY, OBSERVATION_KEY  # noqa: E402
from uniintervene_trl.data import RolloutDataset  # noqa: E402
from uniintervene_trl.modules.encoders import mlp  # noqa: E402
from uniintervene_trl.modules.value import load_proxy_value  # noqa: E402
from uniintervene_trl.recovery import load_recovery_memory, score_episodes  # noqa: E402
from uniintervene_trl.recovery.evaluation import failure_states, recovery_rates, run_recovery_trials  # noqa: E402
from uniintervene_trl.results import upsert_recovery_result  # noqa: E402


def _inputs(td, goal: bool) -> torch.Tensor:
    parts = [td[OBSERVATION_KEY]] + ([td[GOAL_OBSERVATION_KEY], td[GOAL_STATE_KEY]] if goal else [])
    return torch.cat(parts, -1)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--memory", required=True, help="output folder of recipes/build_memory.py")
    p.add_argument("--goal", nargs="+", default=["hindsight", "retrieved", "none"],
                   choices=["hindsight", "retrieved", "none"])
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--states", type=int, default=60)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--results", default="docs/results/recovery_diagnosis.json", help="'' to skip")
    args = p.parse_args()
    torch.set_num_threads(1)
    with open(os.path.join(args.memory, "audit.json")) as f:
        audit = json.load(f)
    ds = RolloutDataset(audit["rollouts"])
    net, _ = load_proxy_value(audit["value"])
    memory = load_recovery_memory(os.path.join(args.memory, "memory"), net.encoder, task=args.task)
    env = ur7e_envs.make(args.task, obs_mode="state")
    states = failure_states(env, ds, score_episodes(net, ds, "test"), max_states=args.states, seed=args.seed)

    for mode in args.goal:
        torch.manual_seed(args.seed)
        train, val = (TensorDict.load_memmap(os.path.join(args.memory, n)).to_tensordict()
                      for n in ("segments_train", "segments_val"))
        if mode == "retrieved":
            for td in (train, val):
                memory.retrieve_excluding(td)
        goal = mode != "none"
        x, y = _inputs(train, goal), train["action_chunk"].flatten(1)
        xv, yv = _inputs(val, goal), val["action_chunk"].flatten(1)
        loc, scale = x.mean(0), x.std(0).clamp_min(1e-3)
        head = mlp(x.shape[-1], (256, 256), y.shape[-1])
        opt = torch.optim.AdamW(head.parameters(), 1e-3)
        best, best_state = float("inf"), None
        for _ in range(args.epochs):
            head.train()
            perm = torch.randperm(len(x))
            for i in range(0, len(x), 64):
                j = perm[i:i + 64]
                loss = torch.nn.functional.huber_loss(head((x[j] - loc) / scale), y[j])
                opt.zero_grad()
                loss.backward()
                opt.step()
            head.eval()
            with torch.no_grad():
                rmse = float(((head((xv - loc) / scale) - yv) ** 2).mean().sqrt())
            if rmse < best:
                best, best_state = rmse, {k: v.clone() for k, v in head.state_dict().items()}
        head.load_state_dict(best_state)

        def chunk(td, goal=goal, head=head, loc=loc, scale=scale):
            if goal:
                memory.retrieve(td)
            with torch.no_grad():
                return head((_inputs(td, goal) - loc) / scale).reshape(8, 7).numpy()

        rates = recovery_rates({"regressor": run_recovery_trials(env, states, chunk)})["regressor"]
        out = {"task": args.task, "goal": mode, "val_rmse": best,
               "mean_chunk_rmse": float(((y.mean(0) - yv) ** 2).mean().sqrt()), "recovery": rates,
               "segments": {"train": len(x), "val": len(xv)}, "epochs": args.epochs, "seed": args.seed}
        with open(os.path.join(args.memory, f"diagnosis_{mode}.json"), "w") as f:
            json.dump(out, f, indent=1)
        if args.results:
            upsert_recovery_result(args.results, args.task, {"regressor": {mode: {
                "val_rmse": best, "mean_chunk_rmse": out["mean_chunk_rmse"], "recovery_rate": rates["rate"],
                "states": rates["states"], "unsafe": rates["unsafe"]}}})
        print(f"{args.task} goal={mode}: val RMSE {best:.3f} (mean chunk {out['mean_chunk_rmse']:.3f}), "
              f"recovery {rates['rate']:.2f} over {rates['states']} states (unsafe {rates['unsafe']:.2f})")


if __name__ == "__main__":
    main()
