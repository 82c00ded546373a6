"""Train the FA-RL baseline of one task: a failure predictor and an 8 x 7 chunk regressor (paper Appendix "Baseline Implementation Details").

    python recipes/train_fa_rl.py --task PickEggplant --out runs/fa_rl/PickEggplant \\
        --results docs/results/fa_rl.json

1. loads the logged episodes (``--rollouts``, default ``runs/rollouts/<Task>``, and the
   HIL-SERL logs matching ``--hil-logs``, default none) and replays each one in the simulator
   from its reset seed to read the task's discrete failure events (``info["failure"]``;
   episodes whose replay drifts are skipped and counted);
2. labels every step: a failure event starts within the next 40 steps;
3. builds the value window with the frozen proxy value (``--value``, default
   ``runs/value/<Task>/value``), normalized by the causal running min / max as online;
4. trains the predictor (BCE) and the regressor (Huber) on the 80/10/10 episode split
   (:mod:`uniintervene_trl.trainers.fa_rl`), writes the artifact
   (``--out``: ``predictor/``, ``recovery/``; what ``load_fa_rl`` and method ``fa_rl`` read)
   ``metrics.json`` and ``failure_labels.npz`` (``--labels`` reuses it: no replay); with ``--results``, upserts the task's record there.

Deviations from the paper: one model per task (the paper trains one multitask model), state
mode only (MLPs over the state vector instead of ResNet-18 / EfficientNet-B0 over images).
"""

from __future__ import annotations

import argparse
import glob
import json
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

from uniintervene_trl.data import RolloutDataset, SplitConfig  # noqa: E402
from uniintervene_trl.data.failure_events import FailureEvents, label_failure_events  # noqa: E402
from uniintervene_trl.modules.fa_rl import save_fa_rl  # noqa: E402
from uniintervene_trl.modules.value import load_proxy_value  # noqa: E402
from uniintervene_trl.results import upsert_recovery_result  # noqa: E402
from uniintervene_trl.trainers.fa_rl import FARLConfig, build_fa_rl_data, train_fa_rl  # noqa: E402

logger = logging.getLogger("train_fa_rl")


def main(argv: list[str] | None = None) -> dict:
    """Parse the arguments, train, write the artifact / metrics (and the results record); returns the record."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True)
    p.add_argument("--rollouts", nargs="*", default=None, help="run folders holding episodes/ "
                   "(default runs/rollouts/<Task>; pass none with --hil-logs to use only HIL logs)")
    p.add_argument("--hil-logs", default=None, help="glob of HIL-SERL run folders, e.g. 'runs/hil_serl/<Task>/seed_*'")
    p.add_argument("--value", default=None, help="proxy-value artifact (default runs/value/<Task>/value; "
                   "'none': zero value windows)")
    p.add_argument("--out", required=True, help="the FA-RL artifact folder (e.g. runs/fa_rl/<Task>)")
    p.add_argument("--results", default=None, help="JSON list to upsert the task's record into")
    p.add_argument("--max-episodes", type=int, default=None, help="replay at most this many episodes (seeded)")
    p.add_argument("--labels", default=None, help="reuse the failure labels a previous run wrote "
                   "(<out>/failure_labels.npz) instead of replaying")
    p.add_argument("--predictor-steps", type=int, default=FARLConfig.predictor_steps)
    p.add_argument("--recovery-steps", type=int, default=FARLConfig.recovery_steps)
    p.add_argument("--hidden", type=int, nargs="+", default=list(FARLConfig.predictor_hidden))
    p.add_argument("--batch-size", type=int, default=FARLConfig.batch_size)
    p.add_argument("--horizon", type=int, default=FARLConfig.horizon)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.threads:
        torch.set_num_threads(args.threads)
    task = args.task
    dirs = list(args.rollouts) if args.rollouts is not None else [os.path.join("runs", "rollouts", task)]
    if args.hil_logs:
        dirs += sorted(d for d in glob.glob(args.hil_logs) if os.path.isdir(os.path.join(d, "episodes")))
    if not dirs:
        p.error("no episode folders (--rollouts / --hil-logs)")
    dataset = RolloutDataset(dirs, SplitConfig())
    ids = None
    if args.max_episodes is not None and args.max_episodes < len(dataset):
        g = torch.Generator().manual_seed(args.seed)
        ids = sorted(torch.randperm(len(dataset), generator=g)[:args.max_episodes].tolist())
    keys = [f"{m.get('run', '')}/{m.get('episode', '')}/{m.get('seed')}" for m in dataset.metas]
    t0 = time.perf_counter()
    if args.labels:
        events = FailureEvents.load(args.labels, keys)
        if ids is not None:
            keep = set(ids)
            events.failure = {i: v for i, v in events.failure.items() if i in keep}
            events.labels = {i: v for i, v in events.labels.items() if i in keep}
            events.drifted = [i for i in events.drifted if i in keep]
    else:
        events = label_failure_events(dataset, task, horizon=args.horizon, episode_ids=ids)
    replay_s = time.perf_counter() - t0
    summary = events.summary()
    logger.info("%s: replayed %d episodes in %.0f s (%d drifted, %d without seed), label positive rate %.3f",
                task, summary["episodes"] + summary["drifted"], replay_s, summary["drifted"], summary["no_seed"],
                summary["positive_rate"])
    value_path = args.value or os.path.join("runs", "value", task, "value")
    value_net = None if value_path == "none" else load_proxy_value(value_path)[0]
    cfg = FARLConfig(horizon=args.horizon, predictor_hidden=tuple(args.hidden), recovery_hidden=tuple(args.hidden),
                     predictor_steps=args.predictor_steps, recovery_steps=args.recovery_steps,
                     batch_size=args.batch_size, seed=args.seed)
    data = build_fa_rl_data(dataset, events, value_net, cfg)
    result = train_fa_rl(data, cfg)
    m = result.metrics
    provenance = {"task": task, "episode_dirs": dirs, "value": value_path, "episodes_replayed": len(ids or dataset),
                  "labels": summary, "replay_seconds": replay_s}
    save_fa_rl(args.out, result.predictor, result.recovery, {**provenance, "config": m["config"]})
    events.save(os.path.join(args.out, "failure_labels.npz"), keys)
    with open(os.path.join(args.out, "metrics.json"), "w") as f:
        json.dump({**provenance, **m}, f, indent=1, default=str)
    val, test = m.get("val", {}), m.get("test", {})
    record = {
        "episodes": summary["episodes"], "drifted": summary["drifted"], "no_seed": summary["no_seed"],
        "label_positive_rate": summary["positive_rate"], "episodes_with_failure": summary["episodes_with_failure"],
        "val_f1": val.get("f1"), "val_precision": val.get("precision"), "val_recall": val.get("recall"),
        "val_positive_rate": val.get("positive_rate"), "val_predicted_rate": val.get("predicted_rate"),
        "test_f1": test.get("f1"), "val_rmse": val.get("rmse"), "val_huber": val.get("huber"),
        "recovery_rows_train": m.get("train", {}).get("recovery_rows"), "recovery_fallback": m["recovery_fallback"],
        "train_seconds": m["train_seconds"], "replay_seconds": replay_s, "artifact": args.out,
        "episode_dirs": dirs,
    }
    if args.results:
        upsert_recovery_result(args.results, task, record)
    logger.info("%s: val F1 %.3f (P %.3f, R %.3f), val RMSE %s, %.0f s training", task, val.get("f1", 0.0),
                val.get("precision", 0.0), val.get("recall", 0.0), val.get("rmse"), m["train_seconds"])
    return {"task": task, **record}


if __name__ == "__main__":
    main()
