"""Write the paper's Table 1 layout from run results, with the paper's numbers beside ours.

    python recipes/make_table.py --runs runs --out runs/table1.md
"""

from __future__ import annotations

import argparse

from uniintervene_trl.metrics import format_table1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", default="runs")
    p.add_argument("--methods", nargs="+", default=["bc", "hil_serl"])
    p.add_argument("--out", default=None)
    args = p.parse_args()
    table = format_table1(args.runs, args.methods)
    print(table)
    if args.out:
        with open(args.out, "w") as f:
            f.write(table + "\n")


if __name__ == "__main__":
    main()
