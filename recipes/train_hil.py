"""HIL training run(s): HIL-SERL (SAC + simulated human takeovers) and the method registry.

    python recipes/collect_demos.py --task PickEggplant
    python recipes/train_hil.py --task PickEggplant --method hil_serl --seeds 0 1 2 --steps 30000

Each run writes ``<out>/<method>/<task>/seed_<s>/``: ``config.json``, CSV logs, the episode log
(``episodes/``, the prior-rollouts dataset), ``checkpoints/latest`` and ``results.json``.
``--resume`` continues interrupted runs from their latest checkpoint. Agentic methods
(``uniintervene``, its ablations, ``fa_rl``) load their frozen components from the layout of
``AgenticConfig`` (``runs/value/<task>/value``, ...); ``--agentic '{"root": "outputs/demo"}'``
overrides its fields (``HILConfig.agentic``).

Every finished run appends its record (method, task, seed, steps, SR, IR, IR by thirds,
training success, wall-clock, non-default config, git commit) to ``--results``
(default ``docs/results/runs.json``, relative to the working directory; ``--results ''``: none),
from which ``recipes/make_table.py`` generates the README tables.

Settings left out keep the defaults of ``HILConfig`` / ``SACConfig`` (the dataclasses are the
one place defaults are defined; ``--help`` shows them). ``--num-workers N`` collects with a
TorchRL ``MultiSyncCollector`` over N env processes (``--worker-frames`` steps each per round,
then the learner steps and a weight sync); the default, 1, collects in this process and is
exactly resumable.

``--human-device spacemouse|gamepad|keyboard`` puts a person in the loop instead of the simulated
operator (HIL-SERL or UniIntervene alike; the MuJoCo viewer shows who acts, the progress and, for
agentic methods, the value and ``s_int``; steps run at the 10 Hz control rate); see the README's
"Drive it yourself".

``--rerun PATH`` writes every ``--rerun-every``-th training episode to a rerun recording (the
TCP path and limits, the value / ``s_int`` / ``R_hat`` / risk of agentic methods, who acted,
privileged progress, retrieved goals and executed chunks; cameras where the observation mode
has pixels) and its blueprint (``PATH`` with ``.rbl``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import ur7e_envs  # noqa: E402
from ur7e_envs.operator import OperatorConfig  # noqa: E402
from ur7e_envs.teleop import DEVICES  # noqa: E402
from ur7e_envs.types import OBS_MODES  # noqa: E402

from uniintervene_trl.objectives import SACConfig  # noqa: E402
from uniintervene_trl.results import DEFAULT_RESULTS, append_run, git_commit, run_record  # noqa: E402
from uniintervene_trl.trainers import METHODS, HILConfig, HILTrainer  # noqa: E402
from uniintervene_trl.trainers.config import COLLECTIONS  # noqa: E402
from uniintervene_trl.trainers.methods import AGENTIC_METHODS, agentic_config_for  # noqa: E402

BOOL = "bool"
#: (flag, dataclass, field, type or BOOL, choices, help); flags not given leave the field at its default
CONFIG_FLAGS: list[tuple[str, type, str, object, tuple | None, str]] = [
    ("--steps", HILConfig, "total_steps", int, None, "env steps of training"),
    ("--utd", HILConfig, "utd", float, None, "learner steps per env step"),
    ("--obs-mode", HILConfig, "obs_mode", str, OBS_MODES, "observation mode"),
    ("--eval-every", HILConfig, "eval_every", int, None, "env steps between evaluations (0: only at the end)"),
    ("--eval-episodes", HILConfig, "eval_episodes", int, None, "episodes per evaluation"),
    ("--checkpoint-every", HILConfig, "checkpoint_every", int, None, "env steps between checkpoints"),
    ("--num-workers", HILConfig, "num_workers", int, None, "collector processes (MultiSyncCollector if > 1)"),
    ("--worker-frames", HILConfig, "worker_frames", int, None,
     "env steps per worker per collection round (--num-workers > 1)"),
    ("--demo-fraction", HILConfig, "demo_fraction", float, None, "share of each batch drawn from the demo buffer"),
    ("--human-to-online", HILConfig, "human_to_online", BOOL, None,
     "human steps also go to the online buffer (not only the demo buffer)"),
    ("--progress-shaping", HILConfig, "progress_shaping", float, None,
     "potential-based shaping of the training reward with the privileged progress (a diagnostic; 0: sparse)"),
    ("--obs-scaling", HILConfig, "obs_scaling", str, ("none", "demos"),
     "fixed observation scaling in front of the heads (demos: their mean / std)"),
    ("--cta-ratio", SACConfig, "cta_ratio", int, None, "critic updates per actor update"),
    ("--batch-size", SACConfig, "batch_size", int, None, "batch size of each update"),
    ("--gamma", SACConfig, "gamma", float, None, "discount"),
    ("--target-entropy", SACConfig, "target_entropy", float, None, "SAC target entropy (default: -|active action dims| / 2)"),
    ("--backup-entropy", SACConfig, "backup_entropy", BOOL, None, "entropy bonus in the critic's target"),
    ("--actor-q-reduction", SACConfig, "actor_q_reduction", str, ("mean", "min"),
     "how the actor loss reduces the critic ensemble"),
    ("--bc-weight", SACConfig, "bc_weight", float, None,
     "behaviour-cloning term of the actor loss on the human's transitions (demos, takeovers); default 1.0, 0: plain SAC"),
    ("--bc-action", SACConfig, "bc_action", str, ("mode", "sample"),
     "what the BC term regresses on the human's action: the policy's mode, or its sample (also narrows its noise)"),
    ("--bc-agentic", SACConfig, "bc_agentic", BOOL, None,
     "the BC term also imitates the agentic recovery's transitions (not only the human's)"),
    ("--n-step", SACConfig, "n_step", int, None, "n-step return of the critic target"),
    ("--num-critics", SACConfig, "num_qvalue_nets", int, None, "critic ensemble size (RLPD: 10)"),
    ("--num-min-qs", SACConfig, "num_min_qs", int, None,
     "target members, drawn at random per update, whose min backs up (RLPD: 2; default all)"),
    ("--learner", SACConfig, "impl", str, ("fused", "torchrl"), "SAC learner implementation"),
    ("--collection", HILConfig, "collection", str, COLLECTIONS,
     "async: MultiAsyncCollector workers keep stepping while the learner updates (--num-workers of them); "
     "ray: the same as Ray actors (RayCollector; a local cluster, or --ray-address)"),
    ("--sync-every", HILConfig, "sync_every", int, None,
     "learner steps between weight pushes (--collection async / ray)"),
    ("--ray-address", HILConfig, "ray_address", str, None, "a running Ray cluster for --collection ray"),
    ("--human-device", HILConfig, "human_device", str, DEVICES,
     "a person is the operator, through this device (scripted: --human-script); default: the simulated operator"),
    ("--human-script", HILConfig, "human_script", str, None, "JSON-lines input sequence of --human-device scripted"),
    ("--human-view", HILConfig, "human_view", BOOL, None, "open the MuJoCo viewer with the overlay (a person)"),
    ("--human-realtime", HILConfig, "human_realtime", BOOL, None, "pace training at the 10 Hz control rate (a person)"),
]


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def _field_default(cls: type, name: str) -> str:
    for f in dataclasses.fields(cls):
        if f.name == name:
            return repr(f.default) if f.default is not dataclasses.MISSING else "see the dataclass"
    return f"not in this checkout's {cls.__name__}"


def build_parser() -> argparse.ArgumentParser:
    """The command line (config flags default to None: the dataclass default)."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=ur7e_envs.TASKS, default=list(ur7e_envs.TASKS))
    p.add_argument("--method", default="hil_serl", choices=sorted(METHODS))
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--demos", default="runs/demos", help="folder with one demo sub-folder per task ('' for none)")
    p.add_argument("--out", default="runs")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--env-kwargs", default="{}", help='task constructor arguments as JSON, e.g. \'{"allow_release": false}\'')
    p.add_argument("--operator", default=None,
                   help='OperatorConfig overrides as JSON (HILConfig.operator), e.g. \'{"patience": 10}\'')
    p.add_argument("--agentic", default=None,
                   help='AgenticConfig overrides as JSON (HILConfig.agentic; agentic methods), e.g. \'{"root": "outputs/demo"}\'')
    p.add_argument("--rerun", default=None, metavar="PATH",
                   help="write every --rerun-every-th training episode of every run to this rerun recording")
    p.add_argument("--rerun-every", type=int, default=25, help="episodes between recorded ones (default 25)")
    p.add_argument("--results", default=DEFAULT_RESULTS,
                   help="JSON list each finished run appends its record to ('' for none; default %(default)s)")
    for flag, cls, name, typ, choices, text in CONFIG_FLAGS:
        help_ = f"{text} ({cls.__name__}.{name}, default {_field_default(cls, name)})"
        if typ is BOOL:
            p.add_argument(flag, dest=_dest(flag), action=argparse.BooleanOptionalAction, default=None, help=help_)
        else:
            p.add_argument(flag, dest=_dest(flag), type=typ, choices=choices, default=None, help=help_)
    return p


def _json_dict(p: argparse.ArgumentParser, flag: str, text: str) -> dict:
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        p.error(f"{flag}: not valid JSON ({e}): {text!r}")
    if not isinstance(value, dict):
        p.error(f"{flag} must be a JSON object, got {text!r}")
    return value


def config_overrides(p: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[dict, dict]:
    """``(HILConfig kwargs, SACConfig kwargs)`` of the flags given; a clear error for unknown fields."""
    kwargs: dict[type, dict] = {HILConfig: {}, SACConfig: {}}
    for flag, cls, name, _, _, _ in CONFIG_FLAGS:
        value = getattr(args, _dest(flag))
        if value is None:
            continue
        names = [f.name for f in dataclasses.fields(cls)]
        if name not in names:
            p.error(f"{flag} sets {cls.__name__}.{name}, which this checkout's {cls.__name__} does not have "
                    f"(its fields: {', '.join(names)}); leave the flag out or update the code")
        kwargs[cls][name] = value
    return kwargs[HILConfig], kwargs[SACConfig]


def _training_views(args: argparse.Namespace, env_kwargs: dict, hil_kw: dict):
    """One recording for every run of this command (limits of the first task; goals of its memory, first seed)."""
    from uniintervene_trl.viz import EpisodeViews, goal_images_of

    memory = threshold = goal_images = None
    if args.method in AGENTIC_METHODS:
        from uniintervene_trl.trainers.methods import build_agentic_intervention

        acfg = agentic_config_for(args.method, hil_kw.get("agentic"))
        agentic = build_agentic_intervention(args.task[0], acfg, hil_kw.get("obs_mode", "state"), seed=args.seeds[0])
        memory, threshold = agentic.memory, acfg.threshold
        goal_images = goal_images_of(acfg.path("memory", args.task[0], args.seeds[0]), memory, env_kwargs=env_kwargs)
    return EpisodeViews.for_task(args.rerun, args.task[0], env_kwargs=env_kwargs, application_id="uniintervene_train",
                                 memory=memory, goal_images=goal_images, threshold=threshold)


def main() -> None:
    p = build_parser()
    args = p.parse_args()
    if args.human_device is not None:  # a person: show the device and pacing lines (overruns per episode)
        logging.basicConfig(format="%(message)s")
        logging.getLogger("ur7e_envs.teleop").setLevel(logging.INFO)
    hil_kw, sac_kw = config_overrides(p, args)
    env_kwargs = _json_dict(p, "--env-kwargs", args.env_kwargs)
    if args.operator is not None:
        operator = _json_dict(p, "--operator", args.operator)
        known = [f.name for f in dataclasses.fields(OperatorConfig)]
        unknown = sorted(set(operator) - set(known))
        if unknown:
            p.error(f"--operator: unknown OperatorConfig field(s) {', '.join(unknown)} (known: {', '.join(known)})")
        hil_kw["operator"] = operator
    if args.agentic is not None:
        agentic = _json_dict(p, "--agentic", args.agentic)
        if args.method in AGENTIC_METHODS:
            try:
                agentic_config_for(args.method, agentic)
            except (TypeError, ValueError) as e:
                p.error(f"--agentic: {e}")
        hil_kw["agentic"] = agentic
    try:
        sac = SACConfig(**sac_kw)
        HILConfig(sac=sac, env_kwargs=env_kwargs, **hil_kw)  # validate once, before any run starts
    except (TypeError, ValueError) as e:
        p.error(str(e))
    defaults = HILConfig().to_dict()
    if args.rerun_every < 1:
        p.error("--rerun-every must be >= 1")
    if args.rerun and len(args.task) > 1:
        p.error("--rerun records the runs of one task (its limits and memory); give one --task")
    views = _training_views(args, env_kwargs, hil_kw) if args.rerun else None
    try:
        for task in args.task:
            for seed in args.seeds:
                demo = os.path.join(args.demos, task) if args.demos else None
                cfg = HILConfig(task=task, method=args.method, seed=seed, demo_path=demo, sac=SACConfig(**sac_kw),
                                env_kwargs=dict(env_kwargs), **hil_kw)
                run_dir = os.path.join(args.out, args.method, task, f"seed_{seed}")
                commit, start = git_commit(), time.perf_counter()
                trainer = HILTrainer(cfg, run_dir, resume=args.resume)
                if views is not None:
                    views.record_training(trainer, args.rerun_every)
                summary = trainer.train()
                wall = time.perf_counter() - start
                print(f"{task} seed {seed}: SR {summary['final_eval']['success_rate']:.0%}  IR {summary['ir']:.1%}  "
                      f"IR by thirds {[round(x, 3) for x in summary['ir_thirds']]}  ({wall / 60:.1f} min)")
                if args.results:
                    extra = {"resumed": True} if args.resume else {}
                    record = run_record(summary, config=cfg.to_dict(), default_config=defaults, wall_clock_s=wall,
                                        commit=commit, run_dir=run_dir, **extra)
                    n = append_run(args.results, record)
                    print(f"appended run {n} to {args.results}")
    finally:
        if views is not None:
            views.close()
            print(f"recording: {args.rerun}  (open with: rerun {args.rerun})")


if __name__ == "__main__":
    main()
