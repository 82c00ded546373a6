"""Convert episode logs of the former state layout (TCP quaternion) to the current one.

    python recipes/upgrade_episodes.py runs/rollouts_quat/PickEggplant runs/rollouts/PickEggplant

Before the TCP orientation entered the state as two rotation-matrix columns, it was a
``w >= 0`` quaternion that flipped sign every few steps for a tool pointing down. The conversion
is exact (``q`` and ``-q`` give the same matrix): the upgraded log reads as if the current env
had produced it. The source folder is only read; the destination must not exist.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from uniintervene_trl.data import upgrade_episode_log  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src", help="run / rollout / demo folder holding episodes/ (read only)")
    p.add_argument("dst", help="new folder for the upgraded copy")
    args = p.parse_args()
    try:
        n = upgrade_episode_log(args.src, args.dst)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        raise SystemExit(str(e)) from None
    print(f"{n} episodes: {args.src} -> {args.dst}")


if __name__ == "__main__":
    main()
