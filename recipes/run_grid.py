"""The protocol grid (methods x tasks x seeds) as Ray tasks, one CPU each, then the tables.

    python recipes/run_grid.py --methods hil_serl uniintervene --tasks PickEggplant RAMInsertion --seeds 0 1 2
    python recipes/run_grid.py --methods hil_serl --seeds 0 1 2 --address ray://head:10001   # a cluster

Each run is ``recipes/train_hil.py``'s run (``<out>/<method>/<task>/seed_<s>``, its record appended
to ``--results``), its lines in ``<out>/logs/<method>_<task>_seed<s>.log``. Runs whose record is
already in ``--results`` for the same config and commit are skipped; runs with a checkpoint are
resumed; a failed run is retried once (``--retries``) and then reported with its log. So the
command can be stopped (even ``kill -9``) and started again: finished runs are not redone and
none is lost. Locally it starts a Ray cluster of ``--num-cpus`` CPUs (default 2, nothing to start
by hand); with ``--address`` it joins a running cluster (the package must be installed on its
nodes). At the end the README's tables are regenerated from ``--results`` (``--readme ''``: not).
``--config`` sets ``HILConfig`` fields for every run, as JSON (``{"utd": 2, "sac": {"actor_q_reduction": "min"}}``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import ur7e_envs  # noqa: E402

from uniintervene_trl.results import DEFAULT_RESULTS  # noqa: E402
from uniintervene_trl.trainers import METHODS, grid_runs, run_grid  # noqa: E402
from uniintervene_trl.trainers.grid import grid_config_from_json  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--methods", nargs="+", default=["hil_serl"], choices=sorted(METHODS))
    p.add_argument("--tasks", nargs="+", default=list(ur7e_envs.TASKS),
                   choices=(*ur7e_envs.TASKS, *ur7e_envs.EXTRA_TASKS), help="default: the five paper tasks")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--out", default="runs")
    p.add_argument("--demos", default="runs/demos", help="folder with one demo sub-folder per task ('' for none)")
    p.add_argument("--results", default=DEFAULT_RESULTS)
    p.add_argument("--config", default="{}", help="HILConfig overrides for every run (JSON)")
    p.add_argument("--address", default=None, help="a running Ray cluster (default: a local one)")
    p.add_argument("--num-cpus", type=int, default=2, help="CPUs of the local cluster (one per run)")
    p.add_argument("--retries", type=int, default=1, help="attempts after a run's first failure")
    p.add_argument("--readme", default="README.md", help="regenerate its tables at the end ('' for none)")
    args = p.parse_args()
    try:
        config = grid_config_from_json(args.config)
    except ValueError as e:  # JSONDecodeError is a ValueError
        p.error(f"--config: {e}")
    if args.num_cpus < 1 or args.retries < 0:
        p.error("--num-cpus must be >= 1 and --retries >= 0")
    runs = grid_runs(args.methods, args.tasks, args.seeds, out=args.out, demos=args.demos or None,
                     results=args.results or None, config=config)
    try:
        for run in runs:
            run.hil_config()  # validate every run's config before any starts
    except (TypeError, ValueError) as e:
        p.error(str(e))

    def finished(run, record):
        print(f"{run.name}: SR {record['sr']:.0%}  IR {record['ir']:.1%}  ({record['wall_clock_s'] / 60:.1f} min)"
              + ("  resumed" if record.get("resumed") else ""), flush=True)

    result = run_grid(runs, address=args.address, num_cpus=args.num_cpus, retries=args.retries, on_finish=finished)
    for name in result.skipped:
        print(f"{name}: already recorded for this config and commit, skipped")
    for name, error, log in result.failed:
        print(f"{name}: FAILED after {args.retries + 1} attempt(s): {error}  (log: {log})", file=sys.stderr)
    print(json.dumps({"finished": len(result.finished), "skipped": len(result.skipped), "failed": len(result.failed)}))
    if args.readme and args.results and result.finished:
        here = os.path.dirname(os.path.abspath(__file__))
        subprocess.run([sys.executable, os.path.join(here, "make_table.py"), "--results", args.results,
                        "--readme", args.readme], check=True)
    if result.failed:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
