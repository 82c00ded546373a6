"""Write the paper's Table 1 layout from run results, with the paper's numbers beside ours.

    python recipes/make_table.py --runs runs --out runs/table1.md --curves runs/curves

``--curves DIR`` also writes learning curves (training success, IR, evaluation SR vs env steps)
of every ``<runs>/<method>/<task>`` to ``DIR/<method>_<task>.png``.

    python recipes/make_table.py --critic --runs runs --out runs/critic.md

``--critic`` writes the value-risk critic table instead (``<runs>/value/<task>/quality.json``
and ``<runs>/intervention/<task>/metrics.json``, see ``recipes/train_value.py`` and
``recipes/train_intervention.py``).
"""

from __future__ import annotations

import argparse
import glob
import os

from uniintervene_trl.metrics import TASK_ORDER, format_critic_table, format_table1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", default="runs")
    p.add_argument("--methods", nargs="+", default=["bc", "hil_serl"])
    p.add_argument("--out", default=None)
    p.add_argument("--curves", default=None, help="folder for learning-curve PNGs")
    p.add_argument("--critic", action="store_true", help="the value-risk critic table instead of Table 1")
    p.add_argument("--intervention-dirs", nargs="+", default=None,
                   help="with --critic: intervention roots, one per training seed (default <runs>/intervention)")
    args = p.parse_args()
    if args.critic:
        table = format_critic_table(os.path.join(args.runs, "value"),
                                    args.intervention_dirs or [os.path.join(args.runs, "intervention")])
    else:
        table = format_table1(args.runs, args.methods)
    print(table)
    if args.out:
        with open(args.out, "w") as f:
            f.write(table + "\n")
    if args.curves:
        from uniintervene_trl.viz import plot_learning_curves

        for method in args.methods:
            for task in TASK_ORDER:
                runs = sorted(d for d in glob.glob(os.path.join(args.runs, method, task, "seed_*"))
                              if os.path.isdir(os.path.join(d, "episodes")))
                if runs:
                    print(plot_learning_curves(runs, os.path.join(args.curves, f"{method}_{task}.png")))


if __name__ == "__main__":
    main()
