"""Drive a UR7e task yourself and record demonstrations (SpaceMouse, gamepad or keyboard).

    pip install -e '.[teleop]'                     # hidapi (SpaceMouse), pygame (gamepad)
    python recipes/teleop.py --task PickEggplant --device keyboard --num 20 --out runs/teleop_demos
    python recipes/teleop.py --task TubeInsertion --device spacemouse --num 20 --out runs/teleop_demos

The MuJoCo viewer opens with an overlay (who acts, the task's progress, takeovers, pacing
overruns); steps run at the 10 Hz control rate. The arm holds still while you do not touch the
device. An episode is kept when the task succeeds, discarded when you reset it (the device's
reset button, or Home) or the horizon runs out; End (or the gamepad's Y, or closing the window)
ends the session after the current episode. Demos are written in the format of
``recipes/collect_demos.py`` (``<out>/<task>/episodes``, appended after any already there), so
``recipes/train_hil.py --demos <out>`` trains on them.

``--device scripted --script FILE`` replays a recorded input sequence (JSON lines of
``ur7e_envs.teleop.DeviceInput``) instead of a person, ``--no-view --no-realtime`` runs it
headless; ``--still PNG`` renders one frame of the task with the viewer's overlay text (the
README's picture) and exits.
"""

from __future__ import annotations

import argparse
import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import ur7e_envs  # noqa: E402
from ur7e_envs.teleop import DEVICES, TeleopDeviceError, make_device, overlay_text  # noqa: E402
from ur7e_envs.types import OBS_MODES  # noqa: E402

from uniintervene_trl.collectors.teleop import collect_teleop_demos  # noqa: E402
from uniintervene_trl.modules import obs_keys_for  # noqa: E402


def render_still(task: str, path: str, size: int = 480, seed: int = 0, steps: int = 20) -> None:
    """One frame of the task after a few expert steps driven as a person's, with the overlay text."""
    from PIL import Image, ImageDraw, ImageFont
    from ur7e_envs.operator import OperatorWrapper
    from ur7e_envs.teleop import HumanOperator, ScriptedDevice

    probe = ur7e_envs.make(task)
    probe.reset(seed=seed)
    script = []
    for _ in range(steps):  # the expert's first steps, replayed as device input
        a = probe.unwrapped.expert_action()
        script.append({"twist": np.clip(a[:6], -1, 1).tolist(),
                       "gripper": 1.0 if a[6] > 0.5 else (-1.0 if a[6] < -0.5 else 0.0)})
        probe.step(a)
    probe.close()
    env = OperatorWrapper(ur7e_envs.make(task, image_size=size), operator=HumanOperator(ScriptedDevice(script)))
    env.reset(seed=seed)
    info = {}
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros(7))
    frame = env.unwrapped.render_cameras()["pixels_scene"]
    env.close()
    left, right = overlay_text(info)  # a HIL-SERL session: no agentic readout
    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default(size=max(12, size // 30))
    lines = list(zip(left.splitlines(), right.splitlines()))
    pad, lh = 8, max(12, size // 30) + 4
    draw.rectangle([0, 0, size // 2, pad * 2 + lh * len(lines)], fill=(0, 0, 0))
    for k, (a, b) in enumerate(lines):
        draw.text((pad, pad + k * lh), a, fill=(255, 255, 255), font=font)
        draw.text((pad + size // 5, pad + k * lh), b, fill=(255, 220, 80), font=font)
    tmp = f"{path}.tmp.png"
    img.save(tmp)
    os.replace(tmp, path)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=ur7e_envs.TASKS, required=True)
    p.add_argument("--device", choices=DEVICES, default="keyboard")
    p.add_argument("--script", default=None, help="input sequence of --device scripted (JSON lines)")
    p.add_argument("--num", type=int, default=20, help="successful demos to keep")
    p.add_argument("--max-episodes", type=int, default=None, help="stop after this many episodes (default 3 x --num)")
    p.add_argument("--out", default="runs/teleop_demos", help="folder; one sub-folder per task")
    p.add_argument("--obs-mode", default="state", choices=OBS_MODES)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--view", action=argparse.BooleanOptionalAction, default=True, help="open the MuJoCo viewer")
    p.add_argument("--realtime", action=argparse.BooleanOptionalAction, default=True,
                   help="pace steps at the 10 Hz control rate")
    p.add_argument("--still", default=None, metavar="PNG", help="render one frame with the overlay text and exit")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.still:
        render_still(args.task, args.still)
        print(f"wrote {args.still}")
        return
    if args.num < 1:
        p.error("--num must be >= 1")
    try:
        device = make_device(args.device, script=args.script)
    except (TeleopDeviceError, ValueError, OSError) as e:
        raise SystemExit(f"teleop: {e}") from None
    out = os.path.join(args.out, args.task)
    with device:
        session = collect_teleop_demos(
            args.task, device, args.num, out, obs_mode=args.obs_mode, image_size=args.image_size,
            obs_keys=obs_keys_for(args.obs_mode), max_episodes=args.max_episodes, view=args.view,
            realtime=args.realtime, on_episode=lambda s: print(f"episode {s.accepted + s.discarded}: {s.summary()}"))
    print(f"{args.task}: {session.summary()}; demos {session.episode_ids} -> {out}"
          + ("  (stopped by you)" if session.stopped_by_person else ""))


if __name__ == "__main__":
    main()
