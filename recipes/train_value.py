"""Train the proxy value function on prior rollouts and write its quality report.

    python recipes/collect_rollouts.py --task PickEggplant --episodes 150 --out runs/rollouts/PickEggplant
    python recipes/train_value.py --rollouts runs/rollouts/PickEggplant --out runs/value/PickEggplant

Trains :class:`~uniintervene_trl.modules.ProxyValue` with the objective of Eq. (vf_proxy)
(:func:`~uniintervene_trl.trainers.value.train_proxy_value`), saves the artifact under
``<out>/value`` (``weights.pt`` + ``config.json``, reload with
:func:`~uniintervene_trl.modules.load_proxy_value`) and writes the quality report of Appendix
"Value Function Quality" on the validation split: ``<out>/quality.json`` (mean value on
successful vs failed episodes and their difference, the value separation; head disagreement
``|V1 - V2|``; Spearman rank correlation of V with the true privileged progress), the training
history ``<out>/history.json`` and the overlay figure ``<out>/value_overlay.png`` (value vs
normalized episode time; successful episodes top, failed bottom; mean in bold).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from uniintervene_trl._keys import OBS_MODES  # noqa: E402
from uniintervene_trl.data import RolloutDataset  # noqa: E402
from uniintervene_trl.metrics import episode_values, value_quality  # noqa: E402
from uniintervene_trl.modules import save_proxy_value  # noqa: E402
from uniintervene_trl.objectives import ProxyValueLossConfig  # noqa: E402
from uniintervene_trl.trainers.value import ProxyValueTrainConfig, train_proxy_value  # noqa: E402


def plot_overlay(episodes: list[dict], path: str, title: str = "", grid: int = 50) -> None:
    """Value vs normalized episode time, successes (top) and failures (bottom), mean in bold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(6, 5), sharex=True, sharey=True)
    xs = np.linspace(0, 1, grid)
    for ax, ok, color, name in ((axes[0], True, "tab:green", "successful"), (axes[1], False, "tab:red", "failed")):
        curves = []
        for e in episodes:
            if e["success"] != ok:
                continue
            v = e["values"]
            x = np.linspace(0, 1, len(v)) if len(v) > 1 else np.zeros(1)
            ax.plot(x, v, color=color, alpha=0.2, lw=0.8)
            curves.append(np.interp(xs, x, v))
        if curves:
            ax.plot(xs, np.mean(curves, 0), color=color, lw=2.5, label=f"mean ({len(curves)} {name})")
            ax.legend(loc="upper left")
        ax.set_ylabel("V(o_t)")
        ax.grid(alpha=0.3)
    axes[1].set_xlabel("normalized episode time t / (T - 1)")
    axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rollouts", nargs="+", required=True, help="run folders holding episodes/")
    p.add_argument("--out", required=True, help="output folder (value/, quality.json, history.json, PNG)")
    p.add_argument("--obs-mode", default="state", choices=OBS_MODES)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--max-epochs", type=int, default=ProxyValueTrainConfig.max_epochs)
    p.add_argument("--batch-size", type=int, default=ProxyValueTrainConfig.batch_size)
    p.add_argument("--lr", type=float, default=ProxyValueTrainConfig.lr)
    p.add_argument("--instruction-dim", type=int, default=0, help="instruction embedding size (0: off)")
    p.add_argument("--failure-reward", type=float, default=None,
                   help="make the end of a failed episode terminal with this reward (default: bootstrap)")
    p.add_argument("--label-on-failures", action=argparse.BooleanOptionalAction,
                   default=ProxyValueLossConfig.label_on_failures,
                   help="also regress V onto v_t = 0 on failures (Appendix 'Progress Labeling')")
    p.add_argument("--value-output", default=ProxyValueTrainConfig.value_output, choices=["linear", "sigmoid"],
                   help="value heads: unbounded, or squashed into (0, 1)")
    p.add_argument("--cql-weight", type=float, default=ProxyValueLossConfig.cql_weight)
    p.add_argument("--target-tau", type=float, default=None, help="Polyak target copy for the TD bootstrap")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)

    ds = RolloutDataset(args.rollouts)
    loss = ProxyValueLossConfig(failure_reward=args.failure_reward, label_on_failures=args.label_on_failures,
                                cql_weight=args.cql_weight)
    cfg = ProxyValueTrainConfig(loss=loss, max_epochs=args.max_epochs, batch_size=args.batch_size, lr=args.lr,
                                instruction_dim=args.instruction_dim, target_tau=args.target_tau, seed=args.seed,
                                value_output=args.value_output)
    t0 = time.perf_counter()
    net, history = train_proxy_value(ds, cfg, obs_mode=args.obs_mode, image_size=args.image_size)
    seconds = time.perf_counter() - t0
    os.makedirs(args.out, exist_ok=True)
    meta = {"tasks": ds.tasks, "rollouts": [os.path.abspath(r) for r in args.rollouts], "train": cfg.to_dict(),
            "summary": ds.summary(), "train_seconds": seconds, "epochs": len(history)}
    save_proxy_value(net, os.path.join(args.out, "value"), meta)
    eps = episode_values(net, ds, "val")
    quality = {**value_quality(eps), "tasks": ds.tasks, "train_seconds": seconds, "epochs": len(history),
               "val_episodes": len(eps)}
    with open(os.path.join(args.out, "quality.json"), "w") as f:
        json.dump(quality, f, indent=2)
    with open(os.path.join(args.out, "history.json"), "w") as f:
        json.dump(history, f, indent=1)
    plot_overlay(eps, os.path.join(args.out, "value_overlay.png"), title=", ".join(ds.tasks))
    print(json.dumps(quality, indent=2))


if __name__ == "__main__":
    main()
