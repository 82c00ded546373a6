"""Record successful scripted-expert demonstrations (the paper's 20 teleoperated demos).

    python recipes/collect_demos.py --task PickEggplant --num 20 --out runs/demos/PickEggplant

Writes an episode log (``<out>/episodes/ep_*/`` memory-mapped TensorDicts + ``index.jsonl``)
with the same keys as online data and ``intervener = 2``; load it with
``uniintervene_trl.data.load_demo_dataset(out)``.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import ur7e_envs  # noqa: E402
from ur7e_envs.types import OBS_MODES  # noqa: E402

from uniintervene_trl.collectors import collect_demos  # noqa: E402
from uniintervene_trl.modules import obs_keys_for  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=list(ur7e_envs.TASKS))
    p.add_argument("--num", type=int, default=20)
    p.add_argument("--obs-mode", default="state", choices=OBS_MODES)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--out", default="runs/demos", help="folder; one sub-folder per task")
    args = p.parse_args()
    for task in args.task:
        out = os.path.join(args.out, task)
        if os.path.exists(os.path.join(out, "episodes")):
            raise SystemExit(f"{out} already holds demos; remove it or pick another --out (nothing was changed)")
        demos = collect_demos(task, args.num, out, obs_mode=args.obs_mode, image_size=args.image_size,
                              obs_keys=obs_keys_for(args.obs_mode))
        print(f"{task}: {len(demos)} demos, {sum(d.shape[0] for d in demos)} transitions -> {out}")


if __name__ == "__main__":
    main()
