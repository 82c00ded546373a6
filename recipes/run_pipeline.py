"""The whole UniIntervene pipeline, stage by stage, through the recipes; resumable.

    python recipes/run_pipeline.py --task PickEggplant --seeds 0 --root outputs/pipeline --scale small
    python recipes/run_pipeline.py --task PickEggplant TubeInsertion --seeds 0 1 2 --root runs --scale paper \\
        --methods hil_serl uniintervene fa_rl --results docs/results/runs.json

Stages, in order (each one a subprocess call of its recipe with ``sys.executable``):

1. ``demos``: ``collect_demos.py`` -> ``{root}/demos/{task}``;
2. ``bc``: ``train_bc.py`` (the BC baseline) -> ``{root}/bc/{task}/seed_<s>``;
3. ``hil_serl``: ``train_hil.py --method hil_serl`` -> ``{root}/hil_serl/{task}/seed_<s>``; its
   episode logs are the *prior rollouts* of the paper;
4. ``rollouts``: ``collect_rollouts.py`` (scripted expert with injected perturbations) ->
   ``{root}/rollouts/{task}``;
5. ``value``: ``train_value.py`` on the generated rollouts **plus the HIL-SERL logs of every
   seed** -> ``{root}/value/{task}``;
6. ``intervention``: ``train_intervention.py --ablation all`` (variants full / future / value /
   tvr) on the generated rollouts (as the artifacts in ``runs/`` were trained) ->
   ``{root}/intervention/{task}``;
7. ``memory``: ``build_memory.py`` on the generated rollouts **plus the HIL-SERL logs** ->
   ``{root}/memory/{task}``;
8. ``recovery``: ``train_recovery.py --goal-source retrieved`` (FAST + pi_rec) ->
   ``{root}/recovery_retrieved/{task}``;
9. ``fa_rl``: ``train_fa_rl.py`` on the generated rollouts plus the HIL-SERL logs ->
   ``{root}/fa_rl/{task}`` (optional: only with ``fa_rl`` in ``--methods`` and when the recipe
   exists; it gets those of its flags that its ``--help`` lists);
10. ``online``: ``train_hil.py --method <m>`` for every agentic method of ``--methods``
    (``uniintervene``, ``fa_rl`` when ``{root}/fa_rl/{task}`` exists) with ``--agentic
    '{"root": root}'`` (the layout of ``AgenticConfig``) -> ``{root}/<m>/{task}/seed_<s>``;
11. ``table``: ``make_table.py`` over the run records -> ``{root}/table.md``.

Every stage SKIPS when its artifact exists ("skip <stage>: <path> exists"); ``--force STAGE ...``
(or ``--force all``) removes and redoes the named stages. A stage whose folder exists without
its artifact (an interrupted stage) is removed and redone, except HIL runs with a complete
checkpoint, which continue with ``train_hil.py --resume``. So re-running the same command
resumes an interrupted pipeline.

Scales: ``small`` (the demo: one task and seed took 5.7 CPU minutes of recipe processes, 19
min wall-clock on a 2-core machine shared with two training runs; 3k-step online runs), ``paper`` (the settings of the artifacts in ``runs/``) and ``tiny`` (a smoke test
of the plumbing only). Run records go to ``--results`` (default ``{root}/runs.json``), the
recovery records to ``{root}/recovery*.json``, never to ``docs/results`` unless asked. At the
end the SR / IR table of the methods run is printed (from the runs' ``results.json``); the
stage wall-clocks and CPU times (of the recipe processes) go to ``{root}/pipeline_times.json``.
``--rerun DIR`` passes ``--rerun DIR/<method>_<task>_seed_<s>.rrd`` to every HIL run it trains
(rerun views of every ``--rerun-every``-th training episode, ``recipes/train_hil.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

HERE = os.path.dirname(os.path.abspath(__file__))
TASKS = ("PickEggplant", "TubeInsertion", "RAMInsertion", "WipeWhiteboard", "FoldTowel")
STAGES = ("demos", "bc", "hil_serl", "rollouts", "value", "intervention", "memory", "recovery", "fa_rl",
          "online", "table")
ONLINE_METHODS = ("hil_serl", "uniintervene", "fa_rl")

#: per scale, per stage, the recipe arguments (lists of strings)
SCALES: dict[str, dict[str, list[str]]] = {
    "tiny": {
        "demos": ["--num", "3"],
        "bc": ["--steps", "20", "--eval-episodes", "1"],
        "hil": ["--steps", "150", "--eval-every", "0", "--eval-episodes", "1", "--checkpoint-every", "100"],
        "rollouts": ["--episodes", "12"],
        "value": ["--max-epochs", "2", "--threads", "1"],
        "intervention": ["--epochs", "1", "--threads", "1"],
        "memory": ["--threads", "1"],
        "recovery": ["--epochs", "1", "--lr", "1e-3", "--max-len", "48", "--vocab-size", "64", "--states", "2",
                     "--chunks", "1", "--threads", "1"],
        "fa_rl": ["--predictor-steps", "20", "--recovery-steps", "20", "--max-episodes", "8", "--threads", "1"],
        "online": ["--steps", "150", "--eval-every", "0", "--eval-episodes", "1", "--checkpoint-every", "100"],
    },
    "small": {
        "demos": ["--num", "10"],
        "bc": ["--steps", "500", "--eval-episodes", "5"],
        "hil": ["--steps", "3000", "--eval-every", "0", "--eval-episodes", "10", "--checkpoint-every", "1000"],
        "rollouts": ["--episodes", "60"],
        "value": ["--max-epochs", "10", "--threads", "1"],
        "intervention": ["--epochs", "5", "--threads", "1"],
        "memory": ["--threads", "1"],
        "recovery": ["--epochs", "3", "--lr", "1e-3", "--max-len", "48", "--vocab-size", "256", "--states", "20",
                     "--threads", "1"],
        "fa_rl": ["--predictor-steps", "500", "--recovery-steps", "500", "--threads", "1"],
        "online": ["--steps", "3000", "--eval-every", "0", "--eval-episodes", "10", "--checkpoint-every", "1000"],
    },
    "paper": {  # the settings of the artifacts in runs/ (their config.json / metrics.json / report.json)
        "demos": ["--num", "20"],
        "bc": ["--steps", "5000", "--eval-episodes", "20"],
        "hil": ["--steps", "30000"],
        "rollouts": ["--episodes", "400"],
        "value": ["--threads", "1"],
        "intervention": ["--epochs", "30", "--threads", "1"],
        "memory": ["--threads", "1"],
        "recovery": ["--epochs", "6", "--lr", "1e-3", "--max-len", "48", "--vocab-size", "256", "--states", "60",
                     "--threads", "1"],
        "fa_rl": ["--threads", "1"],
        "online": ["--steps", "30000"],
    },
}


def _children_cpu() -> float:
    """User + system CPU seconds of the finished child processes so far."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def recipe(name: str) -> str:
    return os.path.join(HERE, name)


class Pipeline:
    """Runs the stages for the tasks and seeds of ``args``; records each stage's wall-clock."""

    def __init__(self, args: argparse.Namespace):
        self.args = args
        self.root = args.root
        self.scale = SCALES[args.scale]
        self.force = set(STAGES) if "all" in args.force else set(args.force)
        self.results = args.results if args.results is not None else os.path.join(self.root, "runs.json")
        self.times: list[dict] = []
        self.ran: list[str] = []
        self._forced: set[str] = set()  # the labels already removed for --force in this invocation

    # -- helpers ---------------------------------------------------------------------------
    def run(self, stage: str, label: str, cmd: list[str]) -> None:
        print(f"run  {label}: {' '.join(cmd[1:])}", flush=True)
        start, cpu0 = time.perf_counter(), _children_cpu()
        proc = subprocess.run([sys.executable, *cmd], stdout=None if self.args.verbose else subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True)
        wall, cpu = time.perf_counter() - start, _children_cpu() - cpu0
        if proc.returncode != 0:
            if proc.stdout:
                print(proc.stdout[-6000:])
            raise SystemExit(f"stage {label} failed (exit {proc.returncode}): {' '.join(cmd)}")
        if proc.stdout and not self.args.verbose:
            tail = [ln for ln in proc.stdout.splitlines() if ln.strip() and "\r" not in ln and "it/s" not in ln]
            for ln in tail[-3:]:
                print(f"     | {ln[:160]}")
        print(f"done {label} ({wall:.1f} s, {cpu:.1f} CPU s)", flush=True)
        self.times.append({"stage": stage, "label": label, "seconds": round(wall, 2), "cpu_seconds": round(cpu, 2)})
        self.ran.append(label)

    def needed(self, stage: str, label: str, artifact: str, folder: str | None = None) -> bool:
        """Whether to run ``label``: removes ``folder`` when forced or when it lacks ``artifact``."""
        folder = folder or os.path.dirname(artifact)
        if stage in self.force and label not in self._forced:
            self._forced.add(label)
            if os.path.exists(folder):
                print(f"force {label}: removing {folder}")
                shutil.rmtree(folder)
            return True
        if os.path.exists(artifact):
            print(f"skip {label}: {artifact} exists")
            return False
        if os.path.exists(folder):
            print(f"redo {label}: {folder} has no {os.path.basename(artifact)} (interrupted); removing it")
            shutil.rmtree(folder)
        return True

    def hil_run(self, stage: str, method: str, task: str, seed: int, extra: list[str]) -> None:
        run_dir = os.path.join(self.root, method, task, f"seed_{seed}")
        label = f"{stage}[{method}/{task}/seed_{seed}]"
        artifact = os.path.join(run_dir, "results.json")
        resume = (os.path.exists(os.path.join(run_dir, "checkpoints", "latest", "COMPLETE"))
                  and not os.path.exists(artifact) and stage not in self.force)
        if not resume and not self.needed(stage, label, artifact, run_dir):
            return
        if resume:
            print(f"resume {label}: {run_dir} has a checkpoint and no results.json")
        cmd = [recipe("train_hil.py"), "--task", task, "--method", method, "--seeds", str(seed),
               "--demos", os.path.join(self.root, "demos"), "--out", self.root, "--results", self.results, *extra]
        if method != "hil_serl" and os.path.normpath(self.root) != "runs":
            cmd += ["--agentic", json.dumps({"root": self.root})]
        if self.args.rerun:
            cmd += ["--rerun", os.path.join(self.args.rerun, f"{method}_{task}_seed_{seed}.rrd"),
                    "--rerun-every", str(self.args.rerun_every)]
        self.run(stage, label, cmd + (["--resume"] if resume else []))

    # -- stages ----------------------------------------------------------------------------
    def task(self, task: str) -> None:
        r, s, seeds = self.root, self.scale, self.args.seeds
        rollouts = os.path.join(r, "rollouts", task)
        hil_logs = [os.path.join(r, "hil_serl", task, f"seed_{x}") for x in seeds]
        value_dir = os.path.join(r, "value", task)
        methods = self.args.methods
        demo_dir = os.path.join(r, "demos", task)
        if self.needed("demos", f"demos[{task}]", os.path.join(demo_dir, "episodes"), demo_dir):
            self.run("demos", f"demos[{task}]", [recipe("collect_demos.py"), "--task", task,
                                                 "--out", os.path.join(r, "demos"), *s["demos"]])
        for seed in seeds:
            out = os.path.join(r, "bc", task, f"seed_{seed}")
            if self.needed("bc", f"bc[{task}/seed_{seed}]", os.path.join(out, "results.json"), out):
                self.run("bc", f"bc[{task}/seed_{seed}]", [
                    recipe("train_bc.py"), "--task", task, "--seeds", str(seed), "--demos", os.path.join(r, "demos"),
                    "--out", os.path.join(r, "bc"), "--results", self.results, *s["bc"]])
        for seed in seeds:
            self.hil_run("hil_serl", "hil_serl", task, seed, s["hil"])
        if self.needed("rollouts", f"rollouts[{task}]", os.path.join(rollouts, "rollout_config.jsonl"), rollouts):
            self.run("rollouts", f"rollouts[{task}]", [recipe("collect_rollouts.py"), "--task", task,
                                                       "--out", rollouts, *s["rollouts"]])
        if self.needed("value", f"value[{task}]", os.path.join(value_dir, "quality.json"), value_dir):
            self.run("value", f"value[{task}]", [recipe("train_value.py"), "--rollouts", rollouts, *hil_logs,
                                                 "--out", value_dir, *s["value"]])
        out = os.path.join(r, "intervention", task)
        if self.needed("intervention", f"intervention[{task}]", os.path.join(out, "metrics.json"), out):
            self.run("intervention", f"intervention[{task}]", [
                recipe("train_intervention.py"), "--rollouts", rollouts, "--value", os.path.join(value_dir, "value"),
                "--out", out, "--ablation", "all", *s["intervention"]])
        memory = os.path.join(r, "memory", task)
        if self.needed("memory", f"memory[{task}]", os.path.join(memory, "audit.json"), memory):
            self.run("memory", f"memory[{task}]", [
                recipe("build_memory.py"), "--task", task, "--rollouts", rollouts, *hil_logs,
                "--value", os.path.join(value_dir, "value"), "--out", memory,
                "--results", os.path.join(r, "recovery.json"), *s["memory"]])
        out = os.path.join(r, "recovery_retrieved", task)
        if self.needed("recovery", f"recovery[{task}]", os.path.join(out, "report.json"), out):
            self.run("recovery", f"recovery[{task}]", [
                recipe("train_recovery.py"), "--task", task, "--memory", memory, "--out", out,
                "--goal-source", "retrieved", "--results", os.path.join(r, "recovery_retrieved.json"),
                *s["recovery"]])
        if "fa_rl" in methods:
            self.fa_rl(task, rollouts, value_dir)
        for method in methods:
            if method == "hil_serl":
                continue
            if method == "fa_rl" and not os.path.exists(os.path.join(r, "fa_rl", task, "metrics.json")):
                print(f"skip online[fa_rl/{task}]: no FA-RL artifact at {os.path.join(r, 'fa_rl', task)}")
                continue
            for seed in seeds:
                self.hil_run("online", method, task, seed, s["online"])

    def fa_rl(self, task: str, rollouts: str, value_dir: str) -> None:
        script = recipe("train_fa_rl.py")
        if not os.path.exists(script):
            print(f"skip fa_rl[{task}]: {script} does not exist (yet)")
            return
        out = os.path.join(self.root, "fa_rl", task)
        label = f"fa_rl[{task}]"
        if not self.needed("fa_rl", label, os.path.join(out, "metrics.json"), out):
            return
        helptext = subprocess.run([sys.executable, script, "--help"], capture_output=True, text=True).stdout
        hil_glob = os.path.join(self.root, "hil_serl", task, "seed_*")
        args = {"--task": [task], "--rollouts": [rollouts], "--hil-logs": [hil_glob],
                "--value": [os.path.join(value_dir, "value")], "--out": [out],
                "--results": [os.path.join(self.root, "fa_rl.json")]}
        it = iter(self.scale["fa_rl"])
        for flag in it:
            args[flag] = [next(it)]
        cmd = [script]
        for flag, values in args.items():
            if f"{flag} " in helptext or f"{flag}\n" in helptext:  # only the flags this checkout's recipe has
                cmd += [flag, *values]
            else:
                print(f"     ({os.path.basename(script)} has no {flag}; left out)")
        self.run("fa_rl", label, cmd)

    def table(self) -> None:
        out = os.path.join(self.root, "table.md")
        fresh = (os.path.exists(out) and os.path.exists(self.results)
                 and os.path.getmtime(out) >= os.path.getmtime(self.results))
        if fresh and "table" not in self.force:
            print(f"skip table: {out} exists")
            return
        if not os.path.exists(self.results):
            print(f"skip table: no run records at {self.results}")
            return
        self.run("table", "table", [recipe("make_table.py"), "--results", self.results, "--out", out,
                                    "--runs", self.root])

    def main(self) -> None:
        start = time.perf_counter()
        for task in self.args.task:
            self.task(task)
        self.table()
        total = time.perf_counter() - start
        if self.times:
            os.makedirs(self.root, exist_ok=True)
            with open(os.path.join(self.root, "pipeline_times.json"), "w") as f:
                json.dump({"scale": self.args.scale, "total_s": round(total, 1),
                           "total_cpu_s": round(sum(t["cpu_seconds"] for t in self.times), 1), "stages": self.times},
                          f, indent=1)
        print(f"\nstage wall-clock / CPU time ({self.args.scale}):")
        for t in self.times:
            print(f"  {t['label']:<44}{t['seconds']:>8.1f} s{t['cpu_seconds']:>8.1f} CPU s")
        cpu = sum(t["cpu_seconds"] for t in self.times)
        print(f"  {'total':<44}{total:>8.1f} s{cpu:>8.1f} CPU s\n")
        print(format_sr_ir(self.root, self.args.task, self.args.seeds, ["bc", *self.args.methods]))


def read_results(root: str, method: str, task: str, seeds) -> list[dict]:
    """The ``results.json`` of ``{root}/{method}/{task}/seed_<s>`` that exist."""
    out = []
    for seed in seeds:
        path = os.path.join(root, method, task, f"seed_{seed}", "results.json")
        if os.path.exists(path):
            with open(path) as f:
                out.append(json.load(f))
    return out


def format_sr_ir(root: str, tasks, seeds, methods) -> str:
    """Per task and method: SR (final evaluation, no takeovers; mean over seeds), the SR with the
    agentic module on (agentic methods), training success, IR (human / all steps, pooled) and agent steps."""
    lines = ["| task | method | seeds | SR | SR (agentic on) | train success | IR | agent steps |",
             "|---|---|---|---|---|---|---|---|"]
    for task in tasks:
        for method in dict.fromkeys(methods):
            res = read_results(root, method, task, seeds)
            if not res:
                continue
            sr = sum(r["final_eval"]["success_rate"] for r in res) / len(res)
            agentic = [r["final_eval"]["agentic"]["success_rate"] for r in res if "agentic" in r["final_eval"]]
            sr_agentic = f"{sum(agentic) / len(agentic):.0%}" if agentic else "-"
            if method == "bc":
                ir, agent, train = "-", "-", "-"
            else:
                train = f"{sum(r.get('train_success', 0.0) for r in res) / len(res):.0%}"
                human = sum(r.get("human_steps", 0) for r in res)
                steps = sum(r.get("env_steps", 0) for r in res)
                ir = f"{human / max(steps, 1):.1%}"
                agent = str(sum(r.get("agent_steps", 0) for r in res))
            lines.append(f"| {task} | {method} | {len(res)} | {sr:.0%} | {sr_agentic} | {train} | {ir} | {agent} |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", nargs="+", choices=TASKS, default=["PickEggplant"])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--root", default="runs", help="artifact root (AgenticConfig.root of the online runs)")
    p.add_argument("--scale", default="small", choices=sorted(SCALES))
    p.add_argument("--methods", nargs="+", default=["hil_serl", "uniintervene"], choices=ONLINE_METHODS)
    p.add_argument("--force", nargs="+", default=[], choices=[*STAGES, "all"], metavar="STAGE",
                   help=f"redo these stages even if their artifacts exist ({', '.join(STAGES)}, all)")
    p.add_argument("--results", default=None, help="run records file (default {root}/runs.json)")
    p.add_argument("--verbose", action="store_true", help="show the recipes' own output")
    p.add_argument("--rerun", default=None, metavar="DIR",
                   help="rerun recordings of the HIL runs' training episodes: DIR/<method>_<task>_seed_<s>.rrd")
    p.add_argument("--rerun-every", type=int, default=25, help="with --rerun: episodes between recorded ones")
    return p


def main(argv: list[str] | None = None) -> None:
    p = build_parser()
    args = p.parse_args(argv)
    if args.rerun_every < 1:
        p.error("--rerun-every must be >= 1")
    if "hil_serl" not in args.methods:
        args.methods = ["hil_serl", *args.methods]  # its logs are prior rollouts of the offline stages
    Pipeline(args).main()


if __name__ == "__main__":
    main()
