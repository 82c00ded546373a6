"""Render a still of a rerun recording headless (no viewer, no display), from the recording's own data.

    python recipes/evaluate.py runs/uniintervene/PickEggplant/seed_0 --agentic uniintervene --episodes 2 \\
        --rerun outputs/views/pick_eval.rrd --rerun-episodes 2
    python recipes/render_recording.py outputs/views/pick_eval.rrd --out docs/figures/rerun_view.png \\
        --episode PickEggplant/uniintervene_tau0.5/episode_1 --step 30

Draws the layout of the recording's blueprint (``uniintervene_trl.viz.EpisodeViews``) with
matplotlib: the cameras at ``--step``, the TCP path with its limits and the retrieved goals in 3-D,
the value / ``s_int`` / risk / threshold / privileged progress with the agentic and human steps
shaded. ``--list`` prints the episodes the recording holds.
"""

from __future__ import annotations

import argparse
import sys

from uniintervene_trl.viz import read_recording
from uniintervene_trl.viz.snapshot import recording_episodes, render_snapshot


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", help="an .rrd file written by EpisodeViews (--rerun of the recipes)")
    p.add_argument("--out", default=None, help="output PNG (default: the recording's path with .png)")
    p.add_argument("--episode", default=None, help="episode prefix (default: the first with an agentic chunk)")
    p.add_argument("--step", type=int, default=None, help="step the cameras show (default: into the first chunk)")
    p.add_argument("--title", default=None)
    p.add_argument("--list", action="store_true", help="print the recording's episodes and exit")
    args = p.parse_args()
    try:
        if args.list:
            print("\n".join(e.strip("/") for e in recording_episodes(read_recording(args.recording))))
            return
        out = args.out or args.recording.removesuffix(".rrd") + ".png"
        print(render_snapshot(args.recording, out, episode=args.episode, step=args.step, title=args.title))
    except (FileNotFoundError, ValueError) as e:
        sys.exit(f"render_recording.py: {e}")


if __name__ == "__main__":
    main()
