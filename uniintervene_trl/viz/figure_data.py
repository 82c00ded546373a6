"""Export the data of the README figures from a local ``runs/`` folder into small JSON-ready dicts.

The figures are drawn in two steps so that a clone without ``runs/`` (CI) can redraw them:
the functions here read the run folders and return plain dicts (lists, floats, ints, strings;
``json.dumps`` takes them as they are), ``recipes/make_table.py --export-figures`` writes
them under ``docs/results/figure_data/``, and the ``plot_*`` functions of
:mod:`uniintervene_trl.viz.figures` draw the PNGs from those dicts alone.

* :func:`export_learning_curves`: IR, training success (per env-step bin) and evaluation SR
  of every finished HIL run, mean and band over seeds;
* :func:`export_value_overlays`: the proxy value ``V(o_t)`` over normalized time of held-out
  successful and failed prior rollouts;
* :func:`export_trigger_cases`: ``V(o_t)``, the intervention score ``s_int`` and the firing
  step on one failed rollout per task;
* :func:`export_memory_map`: the recovery-memory items per progress bin and their
  goal-minus-query value lift.

The last three load the trained artifacts (``torch``), imported only when called.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence

import numpy as np

__all__ = [
    "band_over_seeds",
    "bin_episode_log",
    "export_learning_curves",
    "export_memory_map",
    "export_trigger_cases",
    "export_value_overlays",
    "merge_learning_curves",
    "pick_trigger_episode",
    "records_without_curves",
]

_DIGITS = 4


def _r(x: float) -> float | None:
    """Round for the JSON (``None`` for NaN / inf, which JSON lacks)."""
    x = float(x)
    return round(x, _DIGITS) if math.isfinite(x) else None


def _rl(xs: Sequence[float] | np.ndarray) -> list[float | None]:
    return [_r(x) for x in np.asarray(xs, dtype=float).reshape(-1)]


def _read_jsonl(path: str) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def bin_episode_log(rows: Sequence[Mapping], bin_steps: int = 1000) -> dict[int, dict[str, float]]:
    """IR and training success per env-step bin of one run's episode log (``episodes/index.jsonl``).

    An episode belongs to the bin its last step falls in (``env_step`` is the run's step
    count at the episode's end); bin ``b`` covers steps ``((b - 1) * bin_steps, b * bin_steps]``
    and is keyed by its end ``b * bin_steps``. ``ir`` is ``sum(human_steps) / sum(length)`` over
    the bin's episodes and ``success`` their mean success.

    Args:
        rows: the log's lines (each with ``env_step``, ``success``, ``human_steps``, ``length``).
        bin_steps: bin width in env steps.

    Returns:
        ``{bin end: {"ir": ..., "success": ..., "episodes": ...}}``, bins in increasing order
        (only bins with an episode).

    Examples:
        >>> rows = [{"env_step": 400, "success": False, "human_steps": 100, "length": 400},
        ...         {"env_step": 1000, "success": True, "human_steps": 0, "length": 600},
        ...         {"env_step": 1500, "success": True, "human_steps": 50, "length": 500}]
        >>> bin_episode_log(rows, 1000)
        {1000: {'ir': 0.1, 'success': 0.5, 'episodes': 2}, 2000: {'ir': 0.1, 'success': 1.0, 'episodes': 1}}
    """
    if bin_steps <= 0:
        raise ValueError(f"bin_steps must be positive, got {bin_steps}")
    acc: dict[int, list[float]] = {}
    for r in rows:
        b = (max(int(r["env_step"]), 1) - 1) // bin_steps + 1
        a = acc.setdefault(b * bin_steps, [0.0, 0.0, 0.0, 0.0])
        a[0] += float(r["human_steps"])
        a[1] += float(r["length"])
        a[2] += float(bool(r["success"]))
        a[3] += 1
    return {k: {"ir": a[0] / max(a[1], 1.0), "success": a[2] / a[3], "episodes": int(a[3])}
            for k, a in sorted(acc.items())}


def band_over_seeds(series: Sequence[Mapping[int, float]]) -> dict[str, list]:
    """Mean and band over seeds of per-step series, at every step some seed has.

    Args:
        series: one ``{step: value}`` mapping per seed.

    Returns:
        ``{"steps", "mean", "std", "min", "max", "n"}`` (lists over the union of the steps;
        ``std`` is the population standard deviation, 0 for one seed; ``n`` the seeds at
        that step).

    Examples:
        >>> band = band_over_seeds([{1000: 0.2, 2000: 0.4}, {1000: 0.4}])
        >>> band["steps"], band["mean"], band["min"], band["max"], band["n"]
        ([1000, 2000], [0.3, 0.4], [0.2, 0.4], [0.4, 0.4], [2, 1])
    """
    steps = sorted({s for d in series for s in d})
    out: dict[str, list] = {"steps": steps, "mean": [], "std": [], "min": [], "max": [], "n": []}
    for s in steps:
        v = np.array([d[s] for d in series if s in d], dtype=float)
        out["mean"].append(_r(v.mean()))
        out["std"].append(_r(v.std()))
        out["min"].append(_r(v.min()))
        out["max"].append(_r(v.max()))
        out["n"].append(int(v.size))
    return out


def _finished_runs(runs_root: str, method: str, task: str) -> list[tuple[int, str, dict]]:
    """``(seed, run dir, results.json)`` of the finished seeds (those with a ``results.json``)."""
    root = os.path.join(runs_root, method, task)
    if not os.path.isdir(root):
        return []
    out = []
    for name in sorted(os.listdir(root)):
        res = os.path.join(root, name, "results.json")
        if name.startswith("seed_") and os.path.isfile(res):
            with open(res) as f:
                out.append((int(name[5:]), os.path.join(root, name), json.load(f)))
    return sorted(out)


def export_learning_curves(runs_root: str, methods: Sequence[str] | None = None,
                           tasks: Sequence[str] | None = None, bin_steps: int = 1000) -> dict:
    """Learning curves of the finished runs: IR, training success and evaluation SR, mean and band over seeds.

    Reads ``<runs_root>/<method>/<task>/seed_<n>/`` (``results.json``: a run without one is
    not finished and is left out; ``episodes/index.jsonl``: the training episodes). Per
    env-step bin (:func:`bin_episode_log`) the IR and training success of each seed, and the
    evaluation SR of ``results.json``'s ``evals`` (their ``env_step`` rounded to the nearest
    multiple of ``bin_steps``, so seeds line up), then :func:`band_over_seeds`. A method
    without episode logs (BC, trained offline) becomes a reference: its final evaluation SR
    per seed and their mean.

    Args:
        runs_root: the ``runs/`` folder.
        methods: methods to read (default: every method folder of ``runs_root`` that holds a
            finished run of ``tasks``, in :data:`~uniintervene_trl.tables.METHOD_ORDER` first).
        tasks: tasks (default :data:`~uniintervene_trl.metrics.TASK_ORDER`).
        bin_steps: bin width in env steps.

    Returns:
        ``{"bin_steps", "tasks", "methods": {method: {"label", "tasks": {task: curves}}}}``;
        ``curves`` of a HIL method: ``seeds``, ``runs`` (run folders relative to
        ``runs_root``), ``ir`` / ``train_success`` / ``eval_sr`` bands, ``final_sr``; of a
        reference: ``reference: True``, ``seeds``, ``final_sr`` and ``final_sr_seeds``.

    Raises:
        FileNotFoundError: ``runs_root`` is not a folder.
    """
    from uniintervene_trl.metrics import TASK_ORDER
    from uniintervene_trl.metrics.protocol import METHOD_NAMES
    from uniintervene_trl.tables import METHOD_ORDER

    if not os.path.isdir(runs_root):
        raise FileNotFoundError(f"no runs folder at {runs_root!r}")
    tasks = list(tasks or TASK_ORDER)
    if methods is None:
        found = [m for m in sorted(os.listdir(runs_root))
                 if any(_finished_runs(runs_root, m, t) for t in tasks)]
        methods = [m for m in METHOD_ORDER if m in found] + [m for m in found if m not in METHOD_ORDER]
    out: dict = {"bin_steps": bin_steps, "tasks": tasks, "methods": {}}
    for method in methods:
        per_task = {}
        for task in tasks:
            runs = _finished_runs(runs_root, method, task)
            if not runs:
                continue
            finals = [(res.get("final_eval") or {}).get("success_rate") for _, _, res in runs]
            finals = [f for f in finals if f is not None]
            logs = [os.path.join(d, "episodes", "index.jsonl") for _, d, _ in runs]
            entry: dict = {"seeds": [s for s, _, _ in runs],
                           "runs": [os.path.relpath(d, runs_root) for _, d, _ in runs],
                           "final_sr": _r(np.mean(finals)) if finals else None}
            if not any(os.path.isfile(p) for p in logs):
                entry.update(reference=True, final_sr_seeds=_rl(finals))
                per_task[task] = entry
                continue
            ir, succ, sr = [], [], []
            for (_, _, res), log in zip(runs, logs):
                if os.path.isfile(log):
                    bins = bin_episode_log(_read_jsonl(log), bin_steps)
                    ir.append({k: v["ir"] for k, v in bins.items()})
                    succ.append({k: v["success"] for k, v in bins.items()})
                evals = res.get("evals") or []
                sr.append({int(round(e["env_step"] / bin_steps)) * bin_steps: float(e["success_rate"])
                           for e in evals})
            entry.update(ir=band_over_seeds(ir), train_success=band_over_seeds(succ), eval_sr=band_over_seeds(sr))
            per_task[task] = entry
        if per_task:
            out["methods"][method] = {"label": METHOD_NAMES.get(method, method), "tasks": per_task}
    return out


def merge_learning_curves(existing: dict, update: dict) -> dict:
    """``existing`` learning-curve data with the methods of ``update`` replaced (the others kept).

    For redrawing one method's curves from a folder that holds only its runs (e.g. a rerun at
    new defaults under ``runs/screen/<name>``) without losing the other methods, whose folders
    may be gone. Each method keeps the ``source`` it was exported by (``method_sources``).

    Args:
        existing: learning-curve data (:func:`export_learning_curves`, or its JSON with ``source``).
        update: the new data for some methods (same ``bin_steps``), with its ``source``.

    Returns:
        A new dict: ``update``'s methods in place of ``existing``'s, tasks the union (existing's
        order first), ``method_sources`` per method.

    Raises:
        ValueError: the two have different ``bin_steps`` (their bins would not line up).

    Examples:
        >>> old = {"bin_steps": 1000, "tasks": ["A"], "source": "x",
        ...        "methods": {"bc": {"tasks": {}}, "hil": {"tasks": {"A": {"seeds": [0]}}}}}
        >>> new = {"bin_steps": 1000, "tasks": ["A"], "source": "y", "methods": {"hil": {"tasks": {"A": {"seeds": [1]}}}}}
        >>> m = merge_learning_curves(old, new)
        >>> m["methods"]["hil"]["tasks"]["A"]["seeds"], sorted(m["methods"]), m["method_sources"]["hil"]
        ([1], ['bc', 'hil'], 'y')
    """
    if existing.get("bin_steps") != update.get("bin_steps"):
        raise ValueError(f"learning curves with bin_steps {existing.get('bin_steps')} and "
                         f"{update.get('bin_steps')} cannot be merged (their bins do not line up)")
    sources = dict(existing.get("method_sources") or {})
    for method in existing.get("methods", {}):
        sources.setdefault(method, existing.get("source"))
    methods = dict(existing.get("methods", {}))
    for method, data in update.get("methods", {}).items():
        methods[method] = data
        sources[method] = update.get("source")
    tasks = list(existing.get("tasks") or [])
    tasks += [t for t in update.get("tasks") or [] if t not in tasks]
    return {**existing, "tasks": tasks, "methods": methods, "method_sources": sources}


def records_without_curves(curves: dict, records: Sequence[dict]) -> list[tuple[str, str, int]]:
    """The ``(method, task, seed)`` of run records that the learning-curve data does not hold.

    The curves come from the run folders present at export (:func:`export_learning_curves`),
    the tables from every record of ``runs.json``; a record whose folder was gone (or not yet
    finished) at export has a table entry and no curve. Only methods and tasks the curves
    could show are compared (the curves' ``tasks``).

    Args:
        curves: the output of :func:`export_learning_curves` (or its JSON).
        records: run records (``method``, ``task``, ``seed``), e.g. ``docs/results/runs.json``.

    Returns:
        The missing ``(method, task, seed)``, sorted, each once.

    Examples:
        >>> c = {"tasks": ["A"], "methods": {"hil": {"tasks": {"A": {"seeds": [0]}}}}}
        >>> records_without_curves(c, [{"method": "hil", "task": "A", "seed": s} for s in (0, 1)])
        [('hil', 'A', 1)]
    """
    tasks = set(curves.get("tasks") or [])
    held = {(m, t, int(s)) for m, v in curves.get("methods", {}).items()
            for t, c in v.get("tasks", {}).items() for s in c.get("seeds", [])}
    wanted = {(r["method"], r["task"], int(r["seed"])) for r in records
              if r.get("task") in tasks and r.get("seed") is not None}
    return sorted(wanted - held)


def _resample(y: np.ndarray, grid: int) -> np.ndarray:
    """``y`` over normalized time ``t / (T - 1)``, linearly interpolated onto ``grid`` points of ``[0, 1]``."""
    y = np.asarray(y, dtype=float)
    if y.size == 1:
        return np.full(grid, y[0])
    return np.interp(np.linspace(0, 1, grid), np.linspace(0, 1, y.size), y)


def export_value_overlays(runs_root: str, tasks: Sequence[str] | None = None, n_per_class: int = 10,
                          splits: Sequence[str] = ("val", "test"), grid: int = 51, seed: int = 0) -> dict:
    """The proxy value over normalized time of held-out successful and failed prior rollouts, per task.

    Loads ``<runs_root>/value/<task>/value`` (``recipes/train_value.py``) and scores the
    ``splits`` episodes of ``<runs_root>/rollouts/<task>`` (the value never trained on them)
    with :func:`~uniintervene_trl.metrics.episode_values`. Every curve is resampled onto
    ``grid`` points of ``t / (T - 1)``; ``n_per_class`` curves per class (a seeded random
    draw) are kept as they are, the mean is over ALL episodes of the class.

    Args:
        runs_root: the ``runs/`` folder.
        tasks: tasks (default :data:`~uniintervene_trl.metrics.TASK_ORDER`; a task without a
            value or rollouts is left out).
        n_per_class: curves kept per class and task.
        splits: the dataset splits scored.
        grid: points of the normalized time axis.
        seed: the draw of the kept curves.

    Returns:
        ``{"grid", "splits", "tasks": {task: {"success" / "failure": {"n", "episode_ids",
        "lengths", "curves", "mean"}}}}``.
    """
    import torch

    from uniintervene_trl.data import RolloutDataset
    from uniintervene_trl.metrics import TASK_ORDER, episode_values
    from uniintervene_trl.modules import load_proxy_value

    rng = np.random.default_rng(seed)
    out: dict = {"grid": grid, "splits": list(splits), "n_per_class": n_per_class, "tasks": {}}
    for task in tasks or TASK_ORDER:
        vdir, rdir = os.path.join(runs_root, "value", task, "value"), os.path.join(runs_root, "rollouts", task)
        if not (os.path.isdir(vdir) and os.path.isdir(os.path.join(rdir, "episodes"))):
            continue
        net, _ = load_proxy_value(vdir)
        ds = RolloutDataset(rdir)
        with torch.no_grad():
            eps = [e for s in splits for e in episode_values(net, ds, s)]
        rec = {}
        for cls, flag in (("success", True), ("failure", False)):
            sel = [e for e in eps if e["success"] == flag]
            if not sel:
                continue
            curves = np.stack([_resample(e["values"], grid) for e in sel])
            keep = np.sort(rng.choice(len(sel), size=min(n_per_class, len(sel)), replace=False))
            rec[cls] = {"n": len(sel), "episode_ids": [int(sel[i]["episode_id"]) for i in keep],
                        "lengths": [len(sel[i]["values"]) for i in keep],
                        "curves": [_rl(curves[i]) for i in keep], "mean": _rl(curves.mean(0))}
        out["tasks"][task] = rec
    return out


def pick_trigger_episode(values: np.ndarray, scores: np.ndarray, onset: int | None, threshold: float = 0.5,
                         window: int = 8) -> dict | None:
    """Score one failed episode as a trigger case study: where ``s_int`` fires against the value's local minimum.

    The firing step is the first with ``s_int >= threshold``; the local value minimum is the
    step of the lowest ``V`` between the value's peak before firing and ``window`` steps after
    the firing step, and ``drop`` is how far the value fell from that peak to that minimum. An episode is a clear case when the
    trigger fires at or after the perturbation onset (if it has one); the clearest has the
    largest ``drop``.

    Args:
        values: ``V(o_t)`` ``[T]``.
        scores: ``s_int`` ``[T]``.
        onset: the first perturbed step (``None``: none).
        threshold: ``tau_int``.
        window: steps after firing the local-minimum search reaches (``K``).

    Returns:
        ``{"fire_step", "local_min_step", "drop", "fires_after_onset"}``, or ``None`` when the
        trigger never fires.

    Examples:
        >>> v = np.array([0.1, 0.3, 0.5, 0.4, 0.2, 0.25, 0.3])
        >>> pick_trigger_episode(v, np.array([0, 0, 0, 0.2, 0.7, 0.9, 0.9]), onset=2)
        {'fire_step': 4, 'local_min_step': 4, 'drop': 0.3, 'fires_after_onset': True}
    """
    values, scores = np.asarray(values, dtype=float), np.asarray(scores, dtype=float)
    fired = np.flatnonzero(scores >= threshold)
    if not fired.size:
        return None
    fire = int(fired[0])
    peak = int(np.argmax(values[: fire + 1]))
    hi = min(len(values), fire + window + 1)
    local_min = peak + int(np.argmin(values[peak:hi]))
    drop = float(values[peak] - values[local_min])
    return {"fire_step": fire, "local_min_step": local_min, "drop": round(drop, _DIGITS),
            "fires_after_onset": onset is None or fire >= onset}


def export_trigger_cases(runs_root: str, cases: Sequence[tuple[str, int | None]] = (("RAMInsertion", None),
                                                                                    ("FoldTowel", None)),
                         split: str = "test", variant: str = "full", threshold: float = 0.5) -> dict:
    """Trigger case studies: ``V(o_t)``, ``s_int`` and the firing step over one failed prior rollout per task.

    Loads the proxy value ``<runs_root>/value/<task>/value`` and the intervention module
    ``<runs_root>/intervention/<task>/<variant>`` (``recipes/train_intervention.py``), builds the
    per-step inputs of the ``split`` episodes of ``<runs_root>/rollouts/<task>`` with
    :func:`~uniintervene_trl.data.prepare_intervention_data` (the value window, the mined
    ``trigger_label``) and scores them. An episode id of ``None`` picks the failed episode
    whose trigger fires after the perturbation onset with the largest value drop
    (:func:`pick_trigger_episode`); the choice and why are in the case's ``reason``.

    Args:
        runs_root: the ``runs/`` folder.
        cases: ``(task, dataset episode id or None)`` pairs.
        split: the split an automatic pick draws from (held out from both networks).
        variant: the intervention-module variant folder.
        threshold: ``tau_int``.

    Returns:
        ``{"threshold", "variant", "cases": [{"task", "episode_id", "split", "mode",
        "perturbations", "reason", "fire_step", "local_min_step", "onset_step", "value",
        "score", "trigger_label", "perturbation", ...}]}``.

    Raises:
        FileNotFoundError: a task's value, module or rollouts are missing.
        ValueError: an automatic pick finds no failed episode on which the trigger fires.
    """
    import torch

    from uniintervene_trl.data import RolloutDataset, prepare_intervention_data
    from uniintervene_trl.modules import (
        load_intervention,
        load_proxy_value,
        make_intervention_module,
    )
    from uniintervene_trl.modules.value import value_in_keys

    out: dict = {"threshold": threshold, "variant": variant, "cases": []}
    for task, episode_id in cases:
        vdir = os.path.join(runs_root, "value", task, "value")
        idir = os.path.join(runs_root, "intervention", task, variant)
        rdir = os.path.join(runs_root, "rollouts", task)
        for p in (vdir, idir, os.path.join(rdir, "episodes")):
            if not os.path.isdir(p):
                raise FileNotFoundError(f"trigger case {task}: missing {p}")
        value_net, _ = load_proxy_value(vdir)
        value_net.eval()
        net, _ = load_intervention(idir)
        module = make_intervention_module(net.eval())
        ds = RolloutDataset(rdir)
        hp = value_net.hparams
        if hp.get("instruction_dim", 0):
            raise ValueError(f"trigger case {task}: values with an instruction embedding are not supported here")
        ids = [episode_id] if episode_id is not None else [i for i in ds.episode_ids(split) if not ds.metas[i]["success"]]
        eps = [ds._episodes[i].to_tensordict() for i in ids]
        data = prepare_intervention_data(eps, value_net, obs_keys=value_in_keys(hp["obs_mode"]))
        with torch.no_grad():
            scored = module(data.clone())
        bounds = np.cumsum([0] + [int(e.shape[0]) for e in eps])
        best = None
        for j, i in enumerate(ids):
            sl = slice(int(bounds[j]), int(bounds[j + 1]))
            val = data["value_target"][sl, 0].numpy()
            score = scored["intervention_score"][sl, 0].numpy()
            pert = eps[j]["perturbation"].reshape(-1).numpy() if "perturbation" in eps[j].keys() else np.zeros(len(val))
            onset = int(np.flatnonzero(pert)[0]) if pert.any() else None
            pick = pick_trigger_episode(val, score, onset, threshold)
            if episode_id is None and (pick is None or not pick["fires_after_onset"]):
                continue
            if best is None or (pick and pick["drop"] > best[0]["drop"]):
                best = (pick or {"fire_step": None, "local_min_step": int(np.argmin(val)), "drop": None,
                                 "fires_after_onset": None}, i, val, score, pert, onset,
                        data["trigger_label"][sl, 0].numpy())
        if best is None:
            raise ValueError(f"trigger case {task}: no failed {split} episode on which s_int >= {threshold} "
                             "after the perturbation onset")
        pick, i, val, score, pert, onset, labels = best
        meta = ds.metas[i]
        if episode_id is None:
            reason = (f"of the {len(ids)} failed {split} episodes, the one whose trigger fires at or after the "
                      f"perturbation onset with the largest value drop (peak before firing minus the lowest "
                      f"value up to 8 steps after firing: {pick['drop']})")
        else:
            reason = f"episode {episode_id} as asked"
        out["cases"].append({
            "task": task, "episode_id": int(i), "split": meta.get("split", split), "seed": meta.get("seed"),
            "mode": meta.get("mode"), "success": bool(meta["success"]),
            "perturbations": meta.get("perturbations", []), "reason": reason, **pick, "onset_step": onset,
            "value": _rl(val), "score": _rl(score), "trigger_label": [int(x) for x in labels],
            "perturbation": [int(x) for x in pert]})
    return out


def export_memory_map(runs_root: str, tasks: Sequence[str] | None = None, memory: str = "memory") -> dict:
    """The recovery memory's items per progress bin and their goal-minus-query value lift, per task.

    Reads the entries of ``<runs_root>/<memory>/<task>/memory`` (a saved
    :class:`~uniintervene_trl.recovery.RecoveryMemory`, ``recipes/build_memory.py``) straight
    from their memmaps (no encoder needed): per item its progress ``bin`` (equal-width bins
    of the normalized start value), ``value_start`` (the query's normalized value),
    ``value_goal`` and their difference ``lift``.

    Args:
        runs_root: the ``runs/`` folder.
        tasks: tasks (default :data:`~uniintervene_trl.metrics.TASK_ORDER`; a task without a
            memory is left out).
        memory: the memory folder under ``runs_root``.

    Returns:
        ``{"tasks": {task: {"bins", "quota", "size", "bin", "value_start", "value_goal", "lift",
        "counts", "median_lift"}}}`` (``counts`` / ``median_lift`` per bin ``0..bins-1``).
    """
    from tensordict import TensorDict

    from uniintervene_trl.metrics import TASK_ORDER

    out: dict = {"memory": memory, "tasks": {}}
    for task in tasks or TASK_ORDER:
        path = os.path.join(runs_root, memory, task, "memory")
        if not os.path.isfile(os.path.join(path, "memory.json")):
            continue
        with open(os.path.join(path, "memory.json")) as f:
            meta = json.load(f)
        entries = TensorDict.load_memmap(os.path.join(path, "entries"))
        b = entries["bin"].numpy().astype(int)
        vs, vg = entries["value_start"].numpy().astype(float), entries["value_goal"].numpy().astype(float)
        n_bins = int(meta.get("config", {}).get("bins", b.max() + 1 if b.size else 0))
        lift = vg - vs
        out["tasks"][task] = {
            "bins": n_bins, "quota": meta.get("config", {}).get("quota"), "size": int(b.size),
            "bin": b.tolist(), "value_start": _rl(vs), "value_goal": _rl(vg), "lift": _rl(lift),
            "counts": [int((b == k).sum()) for k in range(n_bins)],
            "median_lift": [_r(np.median(lift[b == k])) if (b == k).any() else None for k in range(n_bins)]}
    return out
