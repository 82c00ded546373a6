"""Keep the run records true when a default setting changes, and promote a lever's runs to the protocol.

A run record's ``config`` lists the settings that differ from the defaults of its commit, so
a changed default must be written into the records of the commits before the change (they ran
the old value; ``uniintervene_trl.results.rebase_default``, idempotent):

    python recipes/rebase_results.py --key sac.bc_weight --old 0.0 --changed-in <commit> \\
        docs/results/runs.json docs/results/screening.json docs/results/collection.json

Only the records of the HIL training methods change (``--methods``, default every method of
``trainers.METHODS``: BC records ran ``BCConfig``, which has no SAC settings). With
``--promote SRC DST`` the records of SRC that ran today's defaults (a lever's screening runs,
once the lever is the default; ``results.strip_defaults``) move to the end of DST, where Table 1 takes them as the latest
records of their task and seed (``results.move_runs``: DST written first, nothing lost).
"""

from __future__ import annotations

import argparse
import json
import sys

from uniintervene_trl.results import (
    ResultsError,
    flatten_dict,
    move_runs,
    rebase_default,
    strip_defaults,
)
from uniintervene_trl.tables.hil_serl import run_levers
from uniintervene_trl.trainers import METHODS, HILConfig


def _value(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="*", help="run-record files to rebase")
    p.add_argument("--key", help="the flattened config key whose default changed, e.g. sac.bc_weight")
    p.add_argument("--old", type=_value, help="the old default (JSON: 0.0, true, \"min\")")
    p.add_argument("--changed-in", help="the commit that changed the default (records of earlier commits ran --old)")
    p.add_argument("--methods", nargs="+", default=None,
                   help="only these methods' records (default: the HIL training methods of trainers.METHODS)")
    p.add_argument("--promote", nargs=2, metavar=("SRC", "DST"), default=None,
                   help="then move SRC's records of --promote-method that run at the defaults to the end of DST")
    p.add_argument("--promote-method", default="hil_serl")
    args = p.parse_args(argv)
    if args.files and (args.key is None or args.old is None or args.changed_in is None):
        p.error("rebasing FILES needs --key, --old and --changed-in")
    if not args.files and args.promote is None:
        p.error("nothing to do: give FILES with --key/--old/--changed-in, or --promote SRC DST")
    methods = sorted(METHODS) if args.methods is None else args.methods
    defaults = flatten_dict(HILConfig().to_dict())

    def at_defaults(r: dict) -> bool:
        return r["method"] == args.promote_method and run_levers(strip_defaults(r, defaults)) == "defaults"

    try:
        for path in args.files:
            n = rebase_default(path, args.key, args.old, args.changed_in, methods)
            print(f"{path}: {n} record(s) of commits before {args.changed_in} now say {args.key}={args.old!r}")
        if args.promote:
            src, dst = args.promote
            n = move_runs(src, dst, at_defaults)
            print(f"{src} -> {dst}: {n} {args.promote_method} record(s) at the defaults moved")
    except (ResultsError, ValueError) as e:
        sys.exit(f"rebase_results.py: {e}")


if __name__ == "__main__":
    main()
