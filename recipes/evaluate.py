"""Evaluate a trained run's actor: SR over N held-out episodes, deterministic, no takeovers.

    python recipes/evaluate.py runs/hil_serl/PickEggplant/seed_0 --episodes 20
    python recipes/evaluate.py runs/hil_serl/PickEggplant/seed_0 --agentic uniintervene \\
        --agentic-config '{"score": "risk"}' --thresholds 0.5 0.7 0.9

With ``--agentic METHOD`` the actor runs "at deployment" with that method's agentic
intervention (``uniintervene_trl.trainers.methods``; its frozen artifacts, ``--agentic-config``
overrides), once per ``--thresholds`` value, and each result adds the chunks per episode and
the share of steps the recovery ran: e.g. the online score ``trigger`` vs the paper's
``sigmoid(R_hat)`` (``{"score": "risk"}``), or how often the trigger should fire. Any run's
actor can be evaluated with any agentic method (e.g. a HIL-SERL policy with UniIntervene).

``--rerun PATH`` writes the first ``--rerun-episodes`` evaluation episodes of each evaluation to
a rerun recording (both cameras rendered from the simulator, the TCP path and limits, the
value / ``s_int`` / ``R_hat`` / risk, who acted, privileged progress, retrieved goals and executed
chunks; ``uniintervene_trl.viz.EpisodeViews``) and its blueprint beside it (``PATH`` with
``.rbl``); open it with ``rerun PATH``.

Read-only: the run folder is not modified. One JSON line per evaluation.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

from uniintervene_trl.trainers import CheckpointError, evaluate_policy, load_actor  # noqa: E402
from uniintervene_trl.trainers.methods import (  # noqa: E402
    AGENTIC_METHODS,
    agentic_config_for,
    build_agentic_intervention,
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--agentic", default=None, choices=sorted(AGENTIC_METHODS),
                   help="evaluate with this method's agentic intervention on")
    p.add_argument("--agentic-config", default="{}", help="AgenticConfig overrides as JSON")
    p.add_argument("--thresholds", type=float, nargs="+", default=None, help="tau_int values (with --agentic)")
    p.add_argument("--rerun", default=None, metavar="PATH", help="write a rerun recording of evaluation episodes")
    p.add_argument("--rerun-episodes", type=int, default=3, help="episodes per evaluation in --rerun (default 3)")
    args = p.parse_args()
    if args.rerun_episodes < 1:
        p.error("--rerun-episodes must be >= 1")
    try:
        actor, cfg = load_actor(args.run_dir)
    except CheckpointError as e:
        raise SystemExit(str(e)) from None
    views = _views(args, cfg) if args.rerun else None
    try:
        if args.agentic is None:
            res = evaluate_policy(actor, cfg.task, cfg.obs_mode, args.episodes, image_size=cfg.image_size,
                                  env_kwargs=cfg.env_kwargs, **_recording(views, args, f"{cfg.task}/{cfg.method}"))
            print(json.dumps(res))
            return
        _evaluate_agentic(p, args, actor, cfg, views)
    finally:
        if views is not None:
            views.close()
            print(f"recording: {args.rerun}  (open with: rerun {args.rerun})")


def _views(args, cfg):
    from uniintervene_trl.viz import EpisodeViews

    return EpisodeViews.for_task(args.rerun, cfg.task, env_kwargs=cfg.env_kwargs, application_id="uniintervene_eval",
                                 threshold=None)


def _recording(views, args, prefix: str) -> dict:
    """``evaluate_policy`` arguments that log the first ``--rerun-episodes`` episodes under ``prefix``."""
    if views is None:
        return {}
    from uniintervene_trl.viz import WorkspaceLimits, episode_frames

    def log(i, td, cameras, env):
        views.log_episode(f"{prefix}/episode_{i}", episode_frames(td, cameras), limits=WorkspaceLimits.of_env(env))

    return {"on_episode": log, "record_episodes": args.rerun_episodes}


def _evaluate_agentic(p, args, actor, cfg, views) -> None:
    try:
        overrides = json.loads(args.agentic_config)
        base = agentic_config_for(args.agentic, overrides)
    except (json.JSONDecodeError, ValueError) as e:
        p.error(f"--agentic-config: {e}")
    for tau in args.thresholds or [base.threshold]:
        agentic = agentic_config_for(args.agentic, {**overrides, "threshold": tau})
        transform = build_agentic_intervention(cfg.task, agentic, cfg.obs_mode, seed=cfg.seed)
        if views is not None:
            from uniintervene_trl.viz import goal_images_of

            if views.memory is not transform.memory:
                views.goal_images = goal_images_of(agentic.path("memory", cfg.task, cfg.seed), transform.memory,
                                                   env_kwargs=cfg.env_kwargs)
            views.memory, views.threshold = transform.memory, tau
        res = evaluate_policy(actor, cfg.task, cfg.obs_mode, args.episodes, image_size=cfg.image_size,
                              env_kwargs=cfg.env_kwargs, transforms=[transform],
                              **_recording(views, args, f"{cfg.task}/{args.agentic}_tau{tau:g}"))
        print(json.dumps({"run": args.run_dir, "agentic": args.agentic, "threshold": tau, "score": agentic.score,
                          **res}))


if __name__ == "__main__":
    main()
