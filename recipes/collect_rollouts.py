"""Generate success and failure episodes (the value critic's prior rollouts) from the expert.

    python recipes/collect_rollouts.py --task PickEggplant --episodes 40 --out runs/rollouts/PickEggplant

The scripted expert runs with injected perturbations (stall, jitter, jam, drop) and, in the
``corrected`` episodes, the simulated operator takes over after the stall (``intervener = 2``);
see :mod:`uniintervene_trl.data.rollouts`. The output is an episode log with the HIL-SERL
schema plus a per-step ``perturbation`` key (``<out>/episodes/ep_*/`` + ``index.jsonl``, and
``<out>/rollout_config.jsonl``), read by ``uniintervene_trl.data.RolloutDataset(out)`` together
with HIL-SERL run folders.

Mode / kind probabilities are given as ``name=p,...`` (normalized), e.g.
``--modes clean=0.1,transient=0.2,persistent=0.55,corrected=0.15`` (the default).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections import Counter
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import ur7e_envs  # noqa: E402
from ur7e_envs.types import OBS_MODES  # noqa: E402

from uniintervene_trl._keys import ROLLOUT_SEED_BASE  # noqa: E402
from uniintervene_trl.collectors import PerturbationConfig, RolloutConfig, collect_rollouts  # noqa: E402


def _probs(text: str) -> dict[str, float]:
    out = {}
    for part in text.split(","):
        name, _, p = part.partition("=")
        if not p:
            raise argparse.ArgumentTypeError(f"expected name=probability, got {part!r}")
        out[name.strip()] = float(p)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", required=True, choices=[*ur7e_envs.TASKS, *ur7e_envs.EXTRA_TASKS])
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--out", required=True, help="run folder (gets episodes/ and rollout_config.jsonl)")
    p.add_argument("--obs-mode", default="state", choices=OBS_MODES)
    p.add_argument("--image-size", type=int, default=128)
    p.add_argument("--seed", type=int, default=ROLLOUT_SEED_BASE,
                   help="reset seed of episode 0 (episode i: seed + i)")
    p.add_argument("--max-episode-steps", type=int, default=None, help="horizon override")
    p.add_argument("--modes", type=_probs, default=None, help="episode mode probabilities")
    p.add_argument("--kinds", type=_probs, default=None, help="perturbation kind probabilities")
    p.add_argument("--append", action="store_true", help="add episodes to an existing log (ids continue)")
    args = p.parse_args()
    if os.path.exists(os.path.join(args.out, "episodes")) and not args.append:
        raise SystemExit(f"{args.out} already holds episodes; pass --append or pick another --out")

    config = RolloutConfig(max_episode_steps=args.max_episode_steps)
    if args.modes:
        config = replace(config, modes=args.modes)
    if args.kinds:
        config = replace(config, perturbation=replace(PerturbationConfig(), kinds=args.kinds))
    t0 = time.perf_counter()
    _, metas = collect_rollouts(args.task, args.episodes, args.out, config=config, obs_mode=args.obs_mode,
                                image_size=args.image_size, seed=args.seed)
    dt = time.perf_counter() - t0

    steps = sum(m["length"] for m in metas)
    succ = sum(m["success"] for m in metas)
    print(f"{args.task}: {len(metas)} episodes ({succ} successes, {len(metas) - succ} failures), "
          f"{steps} steps in {dt:.1f} s ({len(metas) / dt:.2f} episodes/s, {steps / dt:.0f} steps/s) -> {args.out}")
    print(f"{'mode':<12}{'episodes':>9}{'success':>9}{'mean len':>10}{'human':>8}")
    for mode in ("clean", "transient", "persistent", "corrected"):
        ms = [m for m in metas if m["mode"] == mode]
        if ms:
            print(f"{mode:<12}{len(ms):>9}{sum(m['success'] for m in ms):>9}"
                  f"{sum(m['length'] for m in ms) / len(ms):>10.1f}{sum(m['human_steps'] for m in ms):>8}")
    kinds = Counter(e["kind"] for m in metas for e in m["perturbations"])
    print("perturbations:", dict(kinds), "| corrected by the operator:",
          sum(e["corrected"] for m in metas for e in m["perturbations"]))
    print(json.dumps({"task": args.task, "episodes": len(metas), "successes": succ, "steps": steps,
                      "seconds": round(dt, 2), "episodes_per_s": round(len(metas) / dt, 3)}))


if __name__ == "__main__":
    main()
