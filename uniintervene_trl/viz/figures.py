"""Static figures (matplotlib, headless): learning curves, value overlays, trigger case studies, the memory map.

:func:`plot_learning_curves` and :func:`plot_value_trigger` read run folders / arrays; the
``plot_*`` functions below them draw the README figures from the dicts of
:mod:`uniintervene_trl.viz.figure_data` (as exported to ``docs/results/figure_data/``), so
they need no ``runs/`` folder.
"""

from __future__ import annotations

import os

import numpy as np

__all__ = ["plot_learning_curves", "plot_memory_map", "plot_method_curves", "plot_trigger_cases",
           "plot_value_overlays", "plot_value_trigger"]


def _moving_average(x: np.ndarray, k: int) -> np.ndarray:
    return np.convolve(x, np.ones(k) / k, mode="valid")


def plot_learning_curves(run_dirs: list[str], out_png: str, window: int = 10) -> str:
    """Learning curves of HIL runs: training success, IR and evaluation SR vs env steps.

    Reads each run's episode index (``episodes/index.jsonl``) and ``results.json``.

    Args:
        run_dirs: run folders (one line per run).
        out_png: output PNG path.
        window: moving-average window (episodes).
    """
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for run in run_dirs:
        index = os.path.join(run, "episodes", "index.jsonl")
        if not os.path.isfile(index):
            raise FileNotFoundError(f"{run!r} has no episode log ({index})")
        with open(index) as f:
            rows = [json.loads(line) for line in f if line.strip()]
        steps = np.array([r["env_step"] for r in rows])
        succ = np.array([float(r["success"]) for r in rows])
        ir = np.array([r["human_steps"] / max(r["length"], 1) for r in rows])
        k = max(1, min(window, len(rows)))
        label = os.path.relpath(run)
        axes[0].plot(steps[k - 1:], _moving_average(succ, k), label=label)
        axes[1].plot(steps[k - 1:], _moving_average(ir, k), label=label)
        res = os.path.join(run, "results.json")
        if os.path.isfile(res):
            with open(res) as f:
                evals = json.load(f).get("evals", [])
            if evals:
                axes[2].plot([e["env_step"] for e in evals], [e["success_rate"] for e in evals], "o-", label=label)
    for ax, title in zip(axes, ("training success (with takeovers)", "human intervention rate",
                                "evaluation SR (no takeovers)")):
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=90)
    plt.close(fig)
    return out_png


def plot_value_trigger(
    value: np.ndarray,
    score: np.ndarray,
    intervener: np.ndarray,
    out_png: str,
    *,
    threshold: float | None = 0.5,
    title: str = "",
) -> str:
    """The value and the intervention score over one episode, agentic chunks and human steps shaded.

    Args:
        value: ``V(o_t)`` per step ``[T]``.
        score: the intervention score ``s_int`` per step ``[T]`` (NaN where not scored).
        intervener: who acted per step ``[T]``: 0 policy, 1 agentic, 2 human.
        out_png: output PNG path.
        threshold: ``tau_int`` drawn as a dashed line (``None``: none).
        title: figure title.

    Examples:
        >>> import tempfile
        >>> with tempfile.TemporaryDirectory() as d:
        ...     path = plot_value_trigger(np.linspace(0, 1, 20), np.full(20, 0.3), np.r_[np.zeros(10), np.ones(8), [2, 2]],
        ...                               f"{d}/v.png")
        ...     os.path.getsize(path) > 0
        True
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    value, score = np.asarray(value, dtype=float), np.asarray(score, dtype=float)
    who = np.asarray(intervener).astype(int).reshape(-1)
    t = np.arange(len(value))
    fig, ax = plt.subplots(figsize=(10, 3.5))
    shades = {1: ("tab:orange", "agentic chunk"), 2: ("tab:red", "human")}
    for kind, (color, label) in shades.items():
        first = True
        for start, stop in _runs(who == kind):
            ax.axvspan(start - 0.5, stop - 0.5, color=color, alpha=0.2, lw=0, label=label if first else None)
            first = False
    ax.plot(t, value, color="tab:blue", label="value V(o_t)")
    ax.plot(t, score, ".-", color="tab:green", ms=3, label="intervention score")
    if threshold is not None:
        ax.axhline(threshold, color="tab:green", ls="--", lw=0.8, label="threshold")
    ax.set_xlabel("step")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", ncol=3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)
    return out_png


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of ``True`` in ``mask``."""
    edges = np.diff(np.r_[0, mask.astype(int), 0])
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))


#: a fixed colour per method, so every figure agrees
METHOD_COLORS = {"bc": "tab:gray", "hil_serl": "tab:blue", "fa_rl": "tab:orange", "uniintervene": "tab:red",
                 "uniintervene_no_future": "tab:green", "uniintervene_no_value": "tab:purple",
                 "uniintervene_no_tvr": "tab:brown", "uniintervene_no_memory_goal": "tab:pink",
                 "uniintervene_expert_recovery": "tab:olive"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out_png: str, dpi: int = 100) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(out_png)), exist_ok=True)
    fig.savefig(out_png, dpi=dpi)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return out_png


def _arr(xs) -> np.ndarray:
    """A JSON list (``None`` for NaN) as a float array."""
    return np.array([np.nan if x is None else x for x in xs], dtype=float)


def plot_method_curves(curves: dict, out_png: str, *, tasks: list[str] | None = None,
                       methods: list[str] | None = None, band: str = "minmax", title: str = "") -> str:
    """Evaluation SR and IR vs env steps, every method on one axis per task (mean line, band over seeds).

    Draws a ``2 x len(tasks)`` grid from :func:`~uniintervene_trl.viz.figure_data.export_learning_curves`:
    the top row the evaluation SR (no takeovers; a reference method such as BC as a dashed
    horizontal line at its final SR), the bottom row the IR per env-step bin. The legend
    gives each method's seed count.

    Args:
        curves: the exported learning curves.
        out_png: output PNG path.
        tasks: the panels (default: the tasks of ``curves`` some method has).
        methods: the methods drawn (default all of ``curves``).
        band: ``"minmax"`` (min to max over seeds) or ``"std"`` (mean +- one std); a single
            seed has none.
        title: figure title.

    Examples:
        >>> import tempfile
        >>> b = {"steps": [1000, 2000], "mean": [0.2, 0.4], "std": [0.1, 0.1], "min": [0.1, 0.3],
        ...      "max": [0.3, 0.5], "n": [2, 2]}
        >>> c = {"bin_steps": 1000, "tasks": ["A"], "methods": {"hil_serl": {"label": "HIL", "tasks": {
        ...     "A": {"seeds": [0, 1], "ir": b, "train_success": b, "eval_sr": b, "final_sr": 0.4}}}}}
        >>> with tempfile.TemporaryDirectory() as d:
        ...     os.path.getsize(plot_method_curves(c, f"{d}/c.png")) > 0
        True
    """
    if band not in ("minmax", "std"):
        raise ValueError(f"band must be 'minmax' or 'std', got {band!r}")
    plt = _pyplot()
    ms = {m: v for m, v in curves["methods"].items() if methods is None or m in methods}
    tasks = tasks or [t for t in curves.get("tasks", []) if any(t in v["tasks"] for v in ms.values())]
    if not tasks:
        raise ValueError("no task of the learning curves has a run of the chosen methods")
    if len(tasks) == 1:  # one task: SR and IR side by side
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.0 + 0.22 * -(-len(ms) // 2)), squeeze=False)
        pairs = [(axes[0, 0], axes[0, 1])]
    else:
        fig, axes = plt.subplots(2, len(tasks), figsize=(3.6 * len(tasks) + 0.6, 6.4), squeeze=False, sharex="col")
        pairs = [(axes[0, c], axes[1, c]) for c in range(len(tasks))]
    handles: dict[str, object] = {}
    labels = {}
    for m, v in ms.items():
        n = sorted({len(v["tasks"][t]["seeds"]) for t in tasks if t in v["tasks"]}) or [0]
        n_text = str(n[0]) if len(n) == 1 else f"{n[0]}-{n[-1]}"
        labels[m] = f"{v['label']} ({n_text} seed{'' if n == [1] else 's'})"
    for col, task in enumerate(tasks):
        ax_sr, ax_ir = pairs[col]
        for i, (m, v) in enumerate(ms.items()):
            e = v["tasks"].get(task)
            if e is None:
                continue
            color = METHOD_COLORS.get(m, f"C{i % 10}")
            label = labels[m]
            if e.get("reference"):
                if e.get("final_sr") is not None:
                    handles[label] = ax_sr.axhline(e["final_sr"], color=color, ls="--", lw=1.2)
                continue
            for ax, key, marker in ((ax_sr, "eval_sr", "o"), (ax_ir, "ir", None)):
                s = e[key]
                if not s["steps"]:
                    continue
                x, mean = np.asarray(s["steps"], dtype=float), _arr(s["mean"])
                line, = ax.plot(x, mean, color=color, marker=marker, ms=4, lw=1.5)
                if max(s["n"]) > 1:
                    lo, hi = ((_arr(s["min"]), _arr(s["max"])) if band == "minmax"
                              else (mean - _arr(s["std"]), mean + _arr(s["std"])))
                    ax.fill_between(x, lo, hi, color=color, alpha=0.18, lw=0)
                handles.setdefault(label, line)
        ax_sr.set_title(task if len(tasks) > 1 else f"{task}: evaluation SR")
        if len(tasks) == 1:
            ax_ir.set_title(f"{task}: IR")
        ax_sr.set_ylim(-0.03, 1.03)
        ax_ir.set_ylim(-0.02, max(0.6, ax_ir.get_ylim()[1]))
        ax_ir.set_xlabel("env steps")
        ax_sr.set_xlabel("env steps" if len(tasks) == 1 else "")
        for ax in (ax_sr, ax_ir):
            ax.grid(alpha=0.3)
            ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda x, _: f"{x / 1000:g}k"))
    pairs[0][0].set_ylabel("evaluation SR\n(no takeovers)")
    pairs[0][1].set_ylabel(f"IR (human / env steps)\nper {curves.get('bin_steps', '?')}-step bin")
    band_text = "min-max" if band == "minmax" else "mean +- std"
    ncol = 4 if len(tasks) > 1 else 2
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), ncol), fontsize=8,
               frameon=False)
    fig.suptitle(title or f"Learning curves: mean over seeds, band {band_text} over seeds", fontsize=11)
    rows = -(-len(handles) // ncol)
    fig.tight_layout(rect=(0, (0.1 + 0.22 * rows) / fig.get_figheight(), 1, 0.97))
    return _save(fig, out_png)


def plot_value_overlays(data: dict, out_png: str, *, tasks: list[str] | None = None, title: str = "") -> str:
    """Proxy value vs normalized time of successful and failed held-out rollouts, one panel per task.

    Thin lines: the exported episodes (:func:`~uniintervene_trl.viz.figure_data.export_value_overlays`);
    bold: the mean over every episode of the class.

    Args:
        data: the exported value overlays.
        out_png: output PNG path.
        tasks: the panels (default all of ``data``).
        title: figure title.

    Examples:
        >>> import tempfile
        >>> d = {"grid": 3, "splits": ["val"], "tasks": {"A": {
        ...     "success": {"n": 1, "curves": [[0.1, 0.5, 0.9]], "mean": [0.1, 0.5, 0.9]},
        ...     "failure": {"n": 1, "curves": [[0.1, 0.2, 0.1]], "mean": [0.1, 0.2, 0.1]}}}}
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     os.path.getsize(plot_value_overlays(d, f"{tmp}/v.png")) > 0
        True
    """
    plt = _pyplot()
    tasks = tasks or list(data["tasks"])
    if not tasks:
        raise ValueError("the value overlays hold no task")
    grid = np.linspace(0, 1, int(data["grid"]))
    fig, axes = plt.subplots(1, len(tasks), figsize=(3.4 * len(tasks) + 0.6, 3.6), squeeze=False, sharey=True)
    colors = {"success": "tab:green", "failure": "tab:red"}
    for ax, task in zip(axes[0], tasks):
        for cls, rec in data["tasks"].get(task, {}).items():
            c = colors.get(cls, "tab:gray")
            for y in rec["curves"]:
                ax.plot(grid, _arr(y), color=c, lw=0.6, alpha=0.45)
            ax.plot(grid, _arr(rec["mean"]), color=c, lw=2.4, label=f"{cls} (mean of {rec['n']})")
        ax.set_title(task)
        ax.set_xlabel("normalized time t / T")
        ax.set_xlim(0, 1)
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    axes[0, 0].set_ylabel("proxy value V(o_t)")
    splits = "+".join(data.get("splits", []))
    fig.suptitle(title or f"Proxy value on held-out prior rollouts ({splits} split): thin lines "
                 f"{data.get('n_per_class', '')} episodes per class, bold the class mean", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return _save(fig, out_png)


def plot_trigger_cases(data: dict, out_png: str, *, title: str = "") -> str:
    """Trigger case studies, one row per case: ``V(o_t)``, ``s_int``, the threshold and the firing step.

    From :func:`~uniintervene_trl.viz.figure_data.export_trigger_cases`: the value and the
    intervention score over the episode, ``tau_int`` dashed, the firing step (first
    ``s_int >= tau_int``) as a vertical line, the local value minimum as a marker, the mined
    trigger labels as ticks at the bottom and the perturbed steps shaded.

    Args:
        data: the exported trigger cases.
        out_png: output PNG path.
        title: figure title.

    Examples:
        >>> import tempfile
        >>> case = {"task": "A", "episode_id": 3, "split": "test", "value": [0.2, 0.5, 0.3, 0.2],
        ...         "score": [0.1, 0.2, 0.7, 0.9], "trigger_label": [0, 0, 1, 1], "perturbation": [0, 1, 1, 1],
        ...         "fire_step": 2, "local_min_step": 3, "onset_step": 1, "perturbations": [{"kind": "stall"}]}
        >>> with tempfile.TemporaryDirectory() as d:
        ...     os.path.getsize(plot_trigger_cases({"threshold": 0.5, "cases": [case]}, f"{d}/t.png")) > 0
        True
    """
    plt = _pyplot()
    cases = data["cases"]
    if not cases:
        raise ValueError("the trigger data holds no case")
    tau = data.get("threshold", 0.5)
    fig, axes = plt.subplots(len(cases), 1, figsize=(12.5, 3.1 * len(cases) + 0.4), squeeze=False)
    for ax, c in zip(axes[:, 0], cases):
        v, s = _arr(c["value"]), _arr(c["score"])
        t = np.arange(len(v))
        first = True
        for start, stop in _runs(np.asarray(c.get("perturbation", []), dtype=int) > 0):
            ax.axvspan(start - 0.5, stop - 0.5, color="tab:gray", alpha=0.15, lw=0,
                       label="perturbed steps" if first else None)
            first = False
        ax.plot(t, v, color="tab:blue", lw=1.8, label="proxy value V(o_t)")
        ax.plot(t, s, color="tab:green", lw=1.2, label="intervention score s_int")
        ax.axhline(tau, color="tab:green", ls="--", lw=0.8, label=f"threshold {tau:g}")
        labels = np.flatnonzero(np.asarray(c.get("trigger_label", []), dtype=int))
        if labels.size:
            ax.plot(labels, np.full(labels.size, -0.015), "|", color="tab:purple", ms=6, label="mined trigger label")
        if c.get("fire_step") is not None:
            ax.axvline(c["fire_step"], color="tab:red", lw=1.5, label=f"trigger fires (step {c['fire_step']})")
        if c.get("local_min_step") is not None:
            k = c["local_min_step"]
            ax.plot([k], [v[k]], "v", color="black", ms=8, label=f"local value minimum (step {k})")
        kinds = ", ".join(f"{p.get('kind')}@{p.get('start')}" for p in c.get("perturbations", []))
        ax.set_title(f"{c['task']}, failed {c.get('split', '')} rollout {c['episode_id']}"
                     + (f" (perturbations: {kinds})" if kinds else ""), fontsize=10)
        ax.set_xlim(-0.5, len(v) - 0.5)
        ax.set_ylim(-0.04, 1.03)
        ax.set_ylabel("V / s_int")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1, 0].set_xlabel("step")
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return _save(fig, out_png)


def plot_memory_map(data: dict, out_png: str, *, tasks: list[str] | None = None, title: str = "") -> str:
    """The recovery memory per task: items per progress bin (bars) and goal-minus-query lift per bin (boxes).

    From :func:`~uniintervene_trl.viz.figure_data.export_memory_map`; a ``2 x len(tasks)``
    grid, the dashed line in the bar row is the bin quota.

    Args:
        data: the exported memory map.
        out_png: output PNG path.
        tasks: the panels (default all of ``data``).
        title: figure title.

    Examples:
        >>> import tempfile
        >>> d = {"tasks": {"A": {"bins": 2, "quota": 2, "bin": [0, 0, 1], "lift": [0.5, 0.4, 0.3],
        ...                      "counts": [2, 1]}}}
        >>> with tempfile.TemporaryDirectory() as tmp:
        ...     os.path.getsize(plot_memory_map(d, f"{tmp}/m.png")) > 0
        True
    """
    plt = _pyplot()
    tasks = tasks or list(data["tasks"])
    if not tasks:
        raise ValueError("the memory map holds no task")
    fig, axes = plt.subplots(2, len(tasks), figsize=(3.4 * len(tasks) + 0.6, 6.0), squeeze=False)
    for col, task in enumerate(tasks):
        rec = data["tasks"][task]
        n_bins = int(rec["bins"])
        b, lift = np.asarray(rec["bin"], dtype=int), _arr(rec["lift"])
        ax_n, ax_l = axes[0, col], axes[1, col]
        ax_n.bar(np.arange(n_bins), rec["counts"], color="tab:blue", alpha=0.8)
        if rec.get("quota"):
            ax_n.axhline(rec["quota"], color="black", ls="--", lw=0.8)
        groups = [lift[b == k] for k in range(n_bins)]
        ax_l.boxplot([g if g.size else np.array([np.nan]) for g in groups], positions=np.arange(n_bins),
                     widths=0.6, showfliers=True, flierprops={"ms": 3})
        quota = f", quota {rec['quota']} / bin (dashed)" if rec.get("quota") else ""
        ax_n.set_title(f"{task}\n{rec.get('size', len(b))} items{quota}", fontsize=10)
        ticks = np.arange(0, n_bins, max(1, n_bins // 5))
        for ax in (ax_n, ax_l):
            ax.set_xticks(ticks, [str(k) for k in ticks])
            ax.set_xlim(-0.6, n_bins - 0.4)
            ax.grid(alpha=0.3, axis="y")
        ax_l.set_ylim(min(0.0, np.nanmin(lift) - 0.05) if lift.size else 0.0, 1.0)
        ax_l.set_xlabel("progress bin (normalized query value)")
    axes[0, 0].set_ylabel("memory items")
    axes[1, 0].set_ylabel("lift: value_goal - value_start")
    fig.suptitle(title or "Recovery memory: items per progress bin and the goal-minus-query value lift",
                 fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.95))
    return _save(fig, out_png)
