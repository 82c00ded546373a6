"""Why does a HIL run learn or not? Critic ranking, value calibration, the policy's own steps.

    python recipes/diagnose_run.py runs/hil_serl/RAMInsertion/seed_0 --demos runs/demos
    python recipes/diagnose_run.py runs/hil_serl/*/seed_* --demos runs/demos --json runs/diagnosis.json
    python recipes/diagnose_run.py runs/hil_serl/WipeWhiteboard/seed_0 --rollouts 10

For the latest checkpoint of each run it measures, on the task's demonstrations:

* ``ranking``: the share of demo states where the critics' mean ranks the expert's action
  above the deterministic policy's (``Q(s, a_expert) > Q(s, pi(s))``);
* ``q_start`` vs ``return_start``: the critics' mean at the demos' first states against the
  demos' discounted return there (``gamma^(T-1)`` for a success at step T): overestimation;
* ``policy_expert_gap``: mean |pi(s) - a_expert| per action dimension on demo states;
* ``policy_scale``: the policy's mean pre-tanh scale per active action dimension on demo
  states (what its sampled actions add to the mode);

and, from the run's episode log (its last third of training):

* ``batch_operator_share``: expected share of operator data in a batch (``demo_fraction`` +
  the online buffer's human share when human steps also go online);
* ``policy_tilt_deg``: median tilt of the tool from its reset orientation on the policy's own
  steps (what the pose limits bound);
* ``policy_abs_action``: mean |a| per dimension on the policy's own steps;

``run_config`` is the run's whole config (tables diff it against the defaults of their day); and with
``--rollouts N``, the latest actor on the N first held-out evaluation seeds without
the operator, acting with its mode (``sr_mode``, ``length_mode``: what the evaluations measure)
and with its sampled actions (``sr_sampled``, ``length_sampled``: how it acts in training,
where the operator judges it).
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from uniintervene_trl.data import HUMAN, POLICY, load_episodes  # noqa: E402
from uniintervene_trl.envs import active_action_dims  # noqa: E402
from uniintervene_trl.trainers.checkpoints import load_learner  # noqa: E402
from uniintervene_trl.trainers.evaluation import evaluate_policy  # noqa: E402


def _tool_axes(obs: torch.Tensor) -> torch.Tensor:
    """TCP rotation matrices ``[T, 3, 3]`` from the proprio's two rotation columns (``[3:9]``)."""
    x, y = obs[:, 3:6], obs[:, 6:9]
    return torch.stack([x, y, torch.linalg.cross(x, y)], -1)


def _rounded(x: torch.Tensor) -> list[float]:
    return [round(float(v), 3) for v in x]


def diagnose(run_dir: str, demo_dir: str, rollouts: int = 0) -> dict:
    """The measurements of the module docstring for one run (``rollouts``: episodes per action mode, 0: none)."""
    learner, cfg = load_learner(run_dir)
    torch.set_num_threads(1)
    demos = load_episodes(os.path.join(demo_dir, cfg.task))
    if not demos:
        raise FileNotFoundError(f"no demos of {cfg.task} in {demo_dir!r}")
    flat = torch.cat([d.to_tensordict() for d in demos])
    obs = flat["observation"].float()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out_pi = learner.actor(TensorDict({"observation": obs}, [obs.shape[0]]))
    pi, active = out_pi["action"], list(active_action_dims(cfg.task, cfg.env_kwargs))
    q_expert = learner.q_values({"observation": obs}, flat["action"].float()).mean(0)
    q_policy = learner.q_values({"observation": obs}, pi).mean(0)
    starts = torch.stack([d["observation"][0].float() for d in demos])
    q_start = learner.q_values({"observation": starts}, torch.stack([d["action"][0].float() for d in demos])).mean(0)
    ret = [cfg.sac.gamma ** (d.shape[0] - 1) if bool(d["next", "success"].any()) else 0.0 for d in demos]
    out = {"run_dir": run_dir, "task": cfg.task, "seed": cfg.seed,
           "run_config": cfg.to_dict(),
           "ranking": float((q_expert > q_policy).float().mean()),
           "q_start": float(q_start.mean()), "return_start": float(np.mean(ret)),
           "policy_expert_gap": _rounded((pi - flat["action"]).abs().mean(0)),
           "policy_scale": _rounded(out_pi["scale"][:, active].mean(0))}
    for mode in ("mode", "sampled") if rollouts else ():
        res = evaluate_policy(learner.actor, cfg.task, cfg.obs_mode, episodes=rollouts, image_size=cfg.image_size,
                              deterministic=mode == "mode", env_kwargs=cfg.env_kwargs)
        out[f"sr_{mode}"], out[f"length_{mode}"] = res["success_rate"], res["mean_length"]
    episodes = load_episodes(run_dir)
    last = episodes[2 * len(episodes) // 3:]
    if last:
        who = torch.cat([e["intervener"].reshape(-1) for e in last])
        steps = torch.cat([e["observation"].float() for e in last])
        actions = torch.cat([e["action"].float() for e in last])
        r0 = torch.cat([_tool_axes(e["observation"][:1].float()).expand(e.shape[0], 3, 3) for e in last])
        rel = r0.transpose(-1, -2) @ _tool_axes(steps)
        tilt = torch.rad2deg(torch.arccos(rel[:, 2, 2].clamp(-1, 1)))
        own = who == POLICY
        human_share = float((who == HUMAN).float().mean())
        online_human = human_share if cfg.human_to_online else 0.0
        out.update({
            "last_third_episodes": len(last),
            "batch_operator_share": cfg.demo_fraction + (1 - cfg.demo_fraction) * online_human,
            "policy_tilt_deg": float(tilt[own].median()) if own.any() else None,
            "policy_abs_action": _rounded(actions[own].abs().mean(0)) if own.any() else None,
        })
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (with checkpoints/latest)")
    p.add_argument("--demos", default="runs/demos")
    p.add_argument("--json", default=None, help="also write the results here")
    p.add_argument("--rollouts", type=int, default=0,
                   help="episodes per action mode (the mode, sampled) on held-out seeds without the operator")
    args = p.parse_args()
    results = []
    for run in args.runs:
        res = diagnose(run, args.demos, args.rollouts)
        results.append(res)
        print(json.dumps(res))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
