"""Write the paper's Table 1 layout and the per-seed table from the run records, the paper's numbers beside ours.

    python recipes/make_table.py --results docs/results/runs.json --readme README.md --curves docs/results

Table 1 (SR mean over seeds, IR pooled over seeds, ours / paper per task) and the per-seed
details of ``--seed-method`` (SR, IR by thirds, training success, best progress of failed
evaluation episodes, wall-clock) are generated from ``--results`` (the JSON list every training
run appends to, see :mod:`uniintervene_trl.results`). The latest record per (method, task, seed)
wins; ``--filter key=value`` (a record field or a flattened config key, e.g. ``sac.n_step=3``;
repeatable) and ``--since-commit C`` select the records first.

``--readme README.md`` replaces the text between ``<!-- table1:begin -->`` and
``<!-- table1:end -->`` (Table 1) and between ``<!-- <seed-method>_seeds:begin -->`` and
``<!-- <seed-method>_seeds:end -->`` (the per-seed table) in that file, atomically.

``--curves DIR`` also writes learning curves (training success, IR, evaluation SR vs env steps)
of every ``<runs>/<method>/<task>`` run folder to ``DIR/<method>_<task>.png``.

    python recipes/make_table.py --critic --runs runs --out runs/critic.md

The agentic runs (UniIntervene, its ablations, FA-RL) also get the agentic table (SR alone /
with the module, IR and its ratio to HIL-SERL, triggers, online recovery rate; README marker
``agentic``) and Table 2 (the ablations on PickEggplant + RAMInsertion; marker ``table2``), whose
offline Q-loss / Int. F1 columns come from ``--critic-variants`` (written from
``<runs>/intervention`` by ``--export-critic``); ``--agentic-diagnosis`` (from
``recipes/diagnose_agentic.py``) fills the ``agentic_diagnosis`` section: where the human steps
still come from.

The README figures are data too, drawn in two steps so that a clone without ``runs/`` (CI)
can redraw them:

    python recipes/make_table.py --export-figures --runs runs --figures docs/figures
    python recipes/make_table.py --export-figures --runs runs/screen/bc10 --methods hil_serl --figures docs/figures

``--export-figures`` reads ``--runs`` (:mod:`uniintervene_trl.viz.figure_data`) and writes
``--figure-data`` (default ``docs/results/figure_data/``): ``learning_curves.json`` (IR and
training success per env-step bin, evaluation SR, mean / min / max / std over the finished
seeds), ``value_overlays.json`` (the proxy value over normalized time of held-out successful
and failed rollouts), ``trigger_cases.json`` (``V``, ``s_int`` and the firing step on one failed
RAMInsertion and one FoldTowel rollout) and ``memory_map.json`` (recovery-memory items per
progress bin, goal-minus-query lift). ``--figures DIR`` draws, from those JSON files alone,
``DIR/learning_curves.png`` (Table 1's methods, SR and IR per task),
``DIR/learning_curves_ablations.png`` (every method on PickEggplant), ``DIR/value_overlays.png``,
``DIR/trigger_cases.png`` and ``DIR/memory_map.png``; a missing JSON skips its figure with a
note. ``--methods`` with ``--export-figures`` (the second line) replaces only those methods'
learning curves (a folder of one method's reruns), keeping the others'. When ``--results`` does not exist, the figure steps still run and the tables are skipped.

``--critic`` writes the value-risk critic table instead (``<runs>/value/<task>/quality.json``
and ``<runs>/intervention/<task>/metrics.json``, see ``recipes/train_value.py`` and
``recipes/train_intervention.py``).
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import sys
from collections.abc import Callable

from uniintervene_trl.metrics import TASK_ORDER, format_critic_table
from uniintervene_trl.results import (
    DEFAULT_RECOVERY_RESULTS,
    DEFAULT_RESULTS,
    ResultsError,
    atomic_write_text,
    config_diff,
    flatten_dict,
    load_recovery_results,
    load_runs,
    replace_marked_section,
    select_runs,
    strip_defaults,
)
from uniintervene_trl.tables import (
    METHOD_ORDER,
    TABLE2_TASKS,
    critic_variant_metrics,
    format_agentic_diagnosis,
    format_agentic_table,
    format_collection_table,
    format_expert_noise_table,
    format_lever_seeds_table,
    format_policy_modes_table,
    format_recovery_tables,
    format_screening_table,
    format_seed_table,
    format_table1_runs,
    format_table2,
    format_variant_runs_table,
    format_variant_summary_table,
    format_variant_table2,
)
from uniintervene_trl.trainers.methods import AGENTIC_METHODS

DEFAULT_CRITIC_VARIANTS = "docs/results/critic_variants.json"
DEFAULT_AGENTIC_DIAGNOSIS = "docs/results/agentic_diagnosis.json"
DEFAULT_FIGURE_DATA = "docs/results/figure_data"
#: Table 1's methods (the learning-curve figure); the ablations get their own PickEggplant figure
FIGURE_METHODS = ("bc", "hil_serl", "fa_rl", "uniintervene")
ABLATION_TASK = "PickEggplant"


def export_figures(runs: str, out_dir: str, methods: list[str] | None = None) -> list[str]:
    """Write the figure data of ``runs`` to ``out_dir/<name>.json`` (atomically); a figure whose inputs are missing is skipped.

    With ``methods``, only the learning curves of those methods are exported and merged into
    the existing ``learning_curves.json`` (the other methods' curves are kept): a folder that
    holds one method's reruns redraws that method alone.
    """
    from uniintervene_trl.viz import (
        export_learning_curves,
        export_memory_map,
        export_trigger_cases,
        export_value_overlays,
        merge_learning_curves,
    )

    exports = (("learning_curves", export_learning_curves), ("value_overlays", export_value_overlays),
               ("trigger_cases", export_trigger_cases), ("memory_map", export_memory_map))
    source = f"recipes/make_table.py --export-figures --runs {runs}"
    if methods:
        exports = (("learning_curves", lambda r: export_learning_curves(r, methods=methods)),)
        source += " --methods " + " ".join(methods)
    written = []
    for name, fn in exports:
        try:
            data = fn(runs)
        except (FileNotFoundError, ValueError) as e:
            print(f"--export-figures: skipped {name}: {e}")
            continue
        if not data.get("methods", data.get("cases", data.get("tasks"))):
            print(f"--export-figures: skipped {name}: nothing of it under {runs}")
            continue
        path = os.path.join(out_dir, f"{name}.json")
        data = {"source": source, **data}
        if methods and os.path.isfile(path):
            with open(path) as f:
                data = merge_learning_curves(json.load(f), data)
        text = json.dumps(data, separators=(",", ":"))
        atomic_write_text(path, text + "\n")
        print(f"wrote {path} ({len(text) / 1024:.0f} KB)" + (f": {', '.join(methods)} replaced" if methods else ""))
        written.append(path)
    return written


def draw_figures(data_dir: str, out_dir: str) -> list[str]:
    """Draw the README figures from the JSON files of ``data_dir`` into ``out_dir``; a missing JSON skips its figures."""
    from uniintervene_trl.viz import (
        plot_memory_map,
        plot_method_curves,
        plot_trigger_cases,
        plot_value_overlays,
    )

    def lc_main(d: dict, out: str) -> str:
        return plot_method_curves(d, out, methods=[m for m in FIGURE_METHODS if m in d["methods"]])

    def lc_ablations(d: dict, out: str) -> str:
        return plot_method_curves(d, out, tasks=[ABLATION_TASK],
                                  title=f"{ABLATION_TASK}: every method and ablation (mean, min-max band over seeds)")

    plots = (("learning_curves", "learning_curves.png", lc_main),
             ("learning_curves", "learning_curves_ablations.png", lc_ablations),
             ("value_overlays", "value_overlays.png", plot_value_overlays),
             ("trigger_cases", "trigger_cases.png", plot_trigger_cases),
             ("memory_map", "memory_map.png", plot_memory_map))
    written = []
    for name, png, fn in plots:
        path = os.path.join(data_dir, f"{name}.json")
        if not os.path.isfile(path):
            print(f"--figures: skipped {png}: no {path} (run --export-figures where runs/ exists)")
            continue
        with open(path) as f:
            data = json.load(f)
        try:
            written.append(fn(data, os.path.join(out_dir, png)))
        except (KeyError, ValueError) as e:
            print(f"--figures: skipped {png}: {path}: {e!r}")
            continue
        print(f"wrote {written[-1]}")
    return written


def note_curve_coverage(data_dir: str, results: str) -> list[tuple[str, str, int]]:
    """Print the run records that the learning curves do not hold (their folders were gone at export)."""
    from uniintervene_trl.viz.figure_data import records_without_curves

    path = os.path.join(data_dir, "learning_curves.json")
    if not os.path.isfile(path):
        return []
    with open(path) as f:
        curves = json.load(f)
    try:
        records = load_runs(results)
    except ResultsError:
        return []  # the tables report a bad results file
    missing = records_without_curves(curves, records)
    if missing:
        runs = ", ".join(f"{m} {t} seed {s}" for m, t, s in missing)
        print(f"--figures: {len(missing)} record(s) of {results} have no learning curve "
              f"(no finished run folder at the last --export-figures): {runs}")
    return missing


def _defaults_by_kind() -> tuple[dict, dict]:
    """Flattened defaults of a BC run (``BCConfig``) and of a HIL run (``HILConfig``)."""
    import dataclasses

    from uniintervene_trl.objectives import BCConfig
    from uniintervene_trl.trainers import HILConfig

    return flatten_dict(dataclasses.asdict(BCConfig())), flatten_dict(HILConfig().to_dict())


def load_current_runs(path: str) -> list[dict]:
    """The records of ``path``, each ``config`` read against today's defaults (:func:`strip_defaults`).

    A record that states a value which is now the default (a lever's run made before the lever
    was adopted) then reads like a run at the defaults; BC records against ``BCConfig``.
    """
    bc, hil = _defaults_by_kind()
    return [strip_defaults(r, bc if r["method"] == "bc" else hil) for r in load_runs(path)]


def _default_settings() -> dict:
    """Flattened defaults a filter on a config key falls back to (HIL runs: HILConfig; BC: BCConfig)."""
    bc, hil = _defaults_by_kind()
    return {**bc, **hil}


def variant_label(record: dict) -> str:
    """A recovery record's training variant in words, from its ``recovery_config``."""
    c = record.get("recovery_config", {})
    segments = c.get("segments", "all")
    if segments == "expert_windows":
        segments += f" (stride {c.get('window_stride', 2)})"
    parts = [f"segments {segments}", f"goal {c.get('goal_source', 'hindsight')}"]
    if c.get("goal_frame", "world") != "world":
        parts.append(f"goal frame {c['goal_frame']}")
    if c.get("weighting", "uniform") != "uniform":
        parts.append(f"{c['weighting']} (beta {c.get('awr_beta')})")
    if c.get("execute_steps") not in (None, 8):
        parts.append(f"re-decoded every {c['execute_steps']} steps")
    if list(c.get("head_hidden") or (256, 256)) != [256, 256]:
        parts.append(f"head MLP {'x'.join(str(w) for w in c['head_hidden'])}, {c.get('epochs')} epochs")
    if c.get("seed", 0) != 0:
        parts.append(f"training seed {c['seed']}")
    if c.get("states_seed") is not None and c["states_seed"] != c.get("seed", 0):
        parts.append(f"states of seed {c['states_seed']}")
    if c.get("states_memory"):
        parts.append(f"held-out states of {c['states_memory']}")
    prior = record.get("prior_episodes") or {}
    if prior.get("hil_logs", 0):
        parts.append(f"memory: {prior.get('scripted', 0)} scripted + {prior['hil_logs']} HIL-SERL log episodes")
    return ", ".join(parts)


def merge_recovery_variants(files: list[str]) -> list[dict]:
    """The records of several recovery results files, each with a ``variant`` label (sorted by label, task, head)."""
    out = []
    for path in files:
        for rec in load_recovery_results(path):
            out.append({**rec, "variant": variant_label(rec), "source_file": os.path.normpath(path)})
    out.sort(key=lambda r: (r["variant"], r["task"], r.get("head", "fast")))
    return out


def fill_sections(path: str, build: Callable[[str], dict[str, str]]) -> None:
    """Replace the marked sections of the doc at ``path`` with the tables ``build(doc_text)`` returns
    (``{marker: table}``), atomically; on a missing or bad input or marker exit naming it, nothing written."""
    try:
        with open(path) as f:
            doc = f.read()
        tables = build(doc)
        for marker, table in tables.items():
            doc = replace_marked_section(doc, marker, table)
    except (OSError, ValueError, KeyError) as e:  # ResultsError and JSON errors are ValueErrors
        sys.exit(f"make_table.py: {path}: {e} (nothing was written)")
    atomic_write_text(path, doc)
    for marker, table in tables.items():
        print(table)
        print(f"updated {path} ({marker})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--results", default=DEFAULT_RESULTS, help="the run records (default %(default)s)")
    p.add_argument("--runs", default="runs", help="run folders (for --curves and --critic)")
    p.add_argument("--methods", nargs="+", default=None,
                   help="Table 1 rows and --curves methods (default: the methods in the records); with "
                        "--export-figures: only these methods' learning curves, merged into the existing data")
    p.add_argument("--seed-method", default="hil_serl", help="the method of the per-seed table")
    p.add_argument("--filter", action="append", default=[], metavar="KEY=VALUE",
                   help="keep records whose field or config key equals VALUE (repeatable)")
    p.add_argument("--since-commit", default=None, help="keep records of this commit or later ones")
    p.add_argument("--out", default=None, help="also write the tables to this markdown file")
    p.add_argument("--readme", default=None, help="replace the marked tables in this file (e.g. README.md)")
    p.add_argument("--curves", default=None, help="folder for learning-curve PNGs")
    p.add_argument("--export-figures", action="store_true",
                   help="first write the figure data of --runs to --figure-data (JSON)")
    p.add_argument("--figure-data", default=DEFAULT_FIGURE_DATA,
                   help="folder of the figure data JSON files (default %(default)s)")
    p.add_argument("--figures", default=None, metavar="DIR",
                   help="draw the README figures from --figure-data into DIR (e.g. docs/figures)")
    p.add_argument("--critic", action="store_true", help="the value-risk critic table instead of Table 1")
    p.add_argument("--recovery", default=DEFAULT_RECOVERY_RESULTS,
                   help="recovery records (recipes/build_memory.py, train_recovery.py); with --readme they fill "
                        "the recovery section when the file exists (default %(default)s)")
    p.add_argument("--recovery-variant", nargs=3, action="append", default=[], metavar=("RESULTS", "DOC", "MARKER"),
                   help="also fill the MARKER section of DOC with the recovery tables of RESULTS (a variant's "
                        "records, e.g. docs/results/recovery_retrieved.json docs/recovery.md recovery_retrieved)")
    p.add_argument("--screening", default=None, metavar="DOC",
                   help="fill the hil_serl_screening section of DOC (docs/hil_serl.md) with the lever screening of "
                        "HIL-SERL on the failing seeds (tables.SCREENING_SEEDS): the default runs of --results beside "
                        "the screening runs of --screening-results")
    p.add_argument("--screening-results", default=os.path.join("docs", "results", "screening.json"),
                   help="the screening runs (train_hil.py --results FILE; kept apart so that Table 1's latest record "
                        "per task and seed stays the default-config one; default %(default)s)")
    p.add_argument("--merge-recovery-variants", nargs="+", default=None, metavar=("OUT", "RESULTS"),
                   help="collect the records of recovery-variant runs (train_recovery.py --results FILE, one file per "
                        "variant) into OUT, each labelled 'variant' by its head and training config (a sweep table "
                        "with --recovery-variant OUT DOC MARKER)")
    p.add_argument("--critic-variants", default=DEFAULT_CRITIC_VARIANTS,
                   help="the critic variants' offline Q-loss / F1 for Table 2 (default %(default)s)")
    p.add_argument("--agentic-diagnosis", default=DEFAULT_AGENTIC_DIAGNOSIS,
                   help="recipes/diagnose_agentic.py output; with --readme it fills the agentic_diagnosis section "
                        "when the file exists (default %(default)s)")
    p.add_argument("--online-variants", default=None, metavar="DOC",
                   help="fill the online_variants section of DOC (docs/online.md) with the agentic runs of "
                        "--online-variants-results beside the protocol's rows of --results")
    p.add_argument("--online-variants-results", default=os.path.join("docs", "results", "online_variants.json"),
                   help="agentic runs of a variant (train_hil.py --results FILE: another recovery artifact, an operator "
                        "variant), kept apart so they never replace Table 1's rows (default %(default)s)")
    p.add_argument("--collection", default=None, metavar="DOC",
                   help="fill the collection section of DOC (README.md) with sync vs async vs ray collection "
                        "(HIL-SERL runs of --collection-results side by side)")
    p.add_argument("--collection-results", default=os.path.join("docs", "results", "collection.json"),
                   help="the collection comparison runs (train_hil.py --collection C --results FILE; kept apart so "
                        "that Table 1's latest record per task and seed stays a protocol one; default %(default)s)")
    p.add_argument("--expert-noise", default=None, metavar="DOC",
                   help="fill the expert_noise section of DOC (docs/hil_serl.md) with the scripted experts' success "
                        "under action noise (--expert-noise-results, from recipes/expert_eval.py --action-noise ... --out)")
    p.add_argument("--expert-noise-results", default=os.path.join("docs", "results", "expert_noise.json"))
    p.add_argument("--policy-modes", default=None, metavar="DOC",
                   help="fill the policy_modes section of DOC (docs/hil_serl.md) with each run's success acting with its "
                        "mode and with sampled actions (--policy-modes-results, from recipes/diagnose_run.py --rollouts N "
                        "--json FILE)")
    p.add_argument("--policy-modes-results", default=os.path.join("docs", "results", "policy_modes.json"))
    p.add_argument("--export-critic", action="store_true",
                   help="first write --critic-variants from <runs>/intervention/<task>/metrics.json (the tasks of "
                        "--export-critic-tasks; every other task keeps its saved entry)")
    p.add_argument("--export-critic-tasks", nargs="+", default=list(TABLE2_TASKS), metavar="TASK",
                   help="with --export-critic: the tasks to export (default: the Table 2 tasks)")
    p.add_argument("--intervention-dirs", nargs="+", default=None,
                   help="with --critic: intervention roots, one per training seed (default <runs>/intervention)")
    args = p.parse_args()
    methods = args.methods
    if args.screening:
        def screening(doc: str) -> dict[str, str]:
            runs = load_current_runs(args.results)
            if os.path.exists(args.screening_results):
                runs += load_current_runs(args.screening_results)
            note = (f"\n\nGenerated by `recipes/make_table.py --screening` from `{args.results}` (the defaults) and "
                    f"`{args.screening_results}` (the levers).")
            out = {}  # the screening and lever-seeds sections the doc has (README: the lever seeds only)
            if "<!-- hil_serl_screening:begin -->" in doc:
                out["hil_serl_screening"] = format_screening_table(runs) + note
            if "<!-- hil_serl_lever_seeds:begin -->" in doc:
                out["hil_serl_lever_seeds"] = format_lever_seeds_table(runs) + note
            if not out:
                raise KeyError("no '<!-- hil_serl_screening:begin -->' or '<!-- hil_serl_lever_seeds:begin -->' marker")
            return out

        fill_sections(args.screening, screening)
    if args.collection:
        fill_sections(args.collection, lambda doc: {"collection": format_collection_table(
            load_current_runs(args.collection_results)) + f"\n\nGenerated by `recipes/make_table.py --collection` from "
            f"`{args.collection_results}`."})
    if args.expert_noise:
        def expert_noise(doc: str) -> dict[str, str]:
            with open(args.expert_noise_results) as f:
                table = format_expert_noise_table(json.load(f))
            return {"expert_noise": table + (
                f"\n\nGenerated by `recipes/make_table.py --expert-noise` from `{args.expert_noise_results}` "
                "(`recipes/expert_eval.py --seeds 20 --action-noise 0 0.1 0.3 0.5 1.0 --out ...`); cells: "
                "success (%) and, in brackets, the mean steps of the successful episodes.")}

        fill_sections(args.expert_noise, expert_noise)
    if args.policy_modes:
        def policy_modes(doc: str) -> dict[str, str]:
            with open(args.policy_modes_results) as f:
                diagnoses = json.load(f)
            defaults = _defaults_by_kind()[1]  # each run's settings read against today's defaults
            table = format_policy_modes_table([{**d, "config": config_diff(d["run_config"], defaults)}
                                               for d in diagnoses])
            return {"policy_modes": table + (
                f"\n\nGenerated by `recipes/make_table.py --policy-modes` from `{args.policy_modes_results}` "
                "(`recipes/diagnose_run.py <run folders> --rollouts 10 --json ...`: the latest checkpoint of each run, "
                "10 held-out seeds per mode, no operator).")}

        fill_sections(args.policy_modes, policy_modes)
    if args.online_variants:
        def online_variants(doc: str) -> dict[str, str]:
            out = {"online_variants": format_variant_runs_table(
                load_current_runs(args.online_variants_results), load_current_runs(args.results)) + (
                f"\n\nGenerated by `recipes/make_table.py --online-variants` from `{args.online_variants_results}` "
                f"(the variants) and `{args.results}` (the protocol's rows).")}
            if "<!-- online_variants_summary:begin -->" in doc:
                out["online_variants_summary"] = format_variant_summary_table(
                    load_current_runs(args.online_variants_results), load_current_runs(args.results)) + (
                    f"\n\nGenerated by `recipes/make_table.py --online-variants` from `{args.online_variants_results}` "
                    f"and `{args.results}` (the HIL-SERL run of each seed at the row's SAC settings).")
            if "<!-- online_variants_table2:begin -->" in doc:
                critic = {}
                if os.path.exists(args.critic_variants):
                    with open(args.critic_variants) as f:
                        critic = json.load(f)
                out["online_variants_table2"] = format_variant_table2(
                    load_current_runs(args.online_variants_results), critic) + (
                    f"\n\nGenerated by `recipes/make_table.py --online-variants` from `{args.online_variants_results}`; "
                    f"offline columns: `{args.critic_variants}`.")
            diagnosis = os.path.splitext(args.online_variants_results)[0] + "_diagnosis.json"
            if os.path.exists(diagnosis) and "<!-- online_variants_diagnosis:begin -->" in doc:
                with open(diagnosis) as f:
                    out["online_variants_diagnosis"] = format_agentic_diagnosis(json.load(f)) + (
                        f"\n\nGenerated by `recipes/make_table.py --online-variants` from `{diagnosis}` "
                        "(`recipes/diagnose_agentic.py --runs <variant runs> [--variant LABEL]`).")
            return out

        fill_sections(args.online_variants, online_variants)
    if args.merge_recovery_variants:
        out, *files = args.merge_recovery_variants
        if not files:
            p.error("--merge-recovery-variants OUT RESULTS [RESULTS ...]")
        merged = merge_recovery_variants(files)
        atomic_write_text(out, json.dumps(merged, indent=1) + "\n")
        print(f"wrote {len(merged)} variant records to {out}")
    if args.export_figures:
        export_figures(args.runs, args.figure_data, args.methods)
    if args.figures:
        draw_figures(args.figure_data, args.figures)
    if args.figures and os.path.exists(args.results):
        note_curve_coverage(args.figure_data, args.results)
    if (args.export_figures or args.figures) and not args.critic and not os.path.exists(args.results):
        print(f"make_table.py: no {args.results}: tables skipped")
        return
    if args.export_critic:
        critic = critic_variant_metrics(os.path.join(args.runs, "intervention"), args.export_critic_tasks)
        if not critic:
            p.error(f"--export-critic: no {args.runs}/intervention/<task>/metrics.json of "
                    f"{', '.join(args.export_critic_tasks)}")
        kept = {}
        if os.path.exists(args.critic_variants):  # a task this machine has no metrics of keeps its saved entry
            with open(args.critic_variants) as f:
                kept = {t: v for t, v in json.load(f).items() if t not in critic}
        atomic_write_text(args.critic_variants, json.dumps({**kept, **critic}, indent=1) + "\n")
        print(f"wrote {args.critic_variants} ({', '.join(critic)}; kept {', '.join(kept) or 'none'})")
    if args.critic:
        if args.readme:
            p.error("--readme fills Table 1 and the per-seed table; it does not take --critic")
        text = format_critic_table(os.path.join(args.runs, "value"),
                                   args.intervention_dirs or [os.path.join(args.runs, "intervention")])
        print(text)
    else:
        try:
            defaults = _default_settings() if args.filter else None
            every_run = load_current_runs(args.results)  # the agentic table's baselines: the same SAC settings, any age
            runs = select_runs(every_run, args.filter, since_commit=args.since_commit, defaults=defaults)
        except ResultsError as e:
            sys.exit(f"make_table.py: {e}")
        if not runs:
            sys.exit(f"make_table.py: no record of {args.results} matches the selection "
                     f"(--filter {args.filter}, --since-commit {args.since_commit})")
        commits = sorted({r["commit"] for r in runs if r.get("commit")})
        provenance = (f"Generated by `recipes/make_table.py` from `{args.results}`: {len(runs)} runs"
                      + (f", commits {', '.join(commits)}" if commits else "") + ".")
        # Table 1's rows: the paper's four methods (the ablations are Table 2's)
        table1 = format_table1_runs(runs, methods or [m for m in METHOD_ORDER if any(r["method"] == m for r in runs)]
                                    ) + "\n\n" + provenance
        seeds = format_seed_table(runs, args.seed_method) if any(r["method"] == args.seed_method for r in runs) \
            else None
        text = table1 + ("\n\n" + seeds if seeds else "")
        agentic = table2 = None
        if any(r["method"] in AGENTIC_METHODS for r in runs):
            agentic = format_agentic_table(runs, baselines=every_run) + "\n\n" + provenance
            critic = {}
            if os.path.exists(args.critic_variants):
                with open(args.critic_variants) as f:
                    critic = json.load(f)
            table2 = format_table2(runs, critic) + "\n\n" + provenance + (
                f" Offline columns: `{args.critic_variants}`." if critic else "")
            text += "\n\n" + agentic + "\n\n" + table2
        print(text)
        if args.readme:
            try:
                with open(args.readme) as f:
                    doc = f.read()
                doc = replace_marked_section(doc, "table1", table1)
                if seeds:
                    doc = replace_marked_section(doc, f"{args.seed_method}_seeds", seeds)
                if agentic:
                    doc = replace_marked_section(doc, "agentic", agentic)
                    doc = replace_marked_section(doc, "table2", table2)
                if args.agentic_diagnosis and os.path.exists(args.agentic_diagnosis):
                    with open(args.agentic_diagnosis) as f:
                        diag = format_agentic_diagnosis(json.load(f))
                    diag += f"\n\nGenerated by `recipes/make_table.py` from `{args.agentic_diagnosis}`."
                    print(diag)
                    doc = replace_marked_section(doc, "agentic_diagnosis", diag)
                if args.recovery and os.path.exists(args.recovery):
                    rec = format_recovery_tables(load_recovery_results(args.recovery))
                    rec += f"\n\nGenerated by `recipes/make_table.py` from `{args.recovery}`."
                    print(rec)
                    doc = replace_marked_section(doc, "recovery", rec)
            except (OSError, ResultsError) as e:
                sys.exit(f"make_table.py: {args.readme}: {e} (nothing was written)")
            atomic_write_text(args.readme, doc)
            print(f"updated {args.readme}")
        for results_path, doc_path, marker in args.recovery_variant:
            try:
                rec = format_recovery_tables(load_recovery_results(results_path))
                rec += f"\n\nGenerated by `recipes/make_table.py` from `{results_path}`."
                with open(doc_path) as f:
                    doc = replace_marked_section(f.read(), marker, rec)
            except (OSError, ResultsError) as e:
                sys.exit(f"make_table.py: {doc_path}: {e} (nothing was written)")
            atomic_write_text(doc_path, doc)
            print(rec)
            print(f"updated {doc_path} ({marker})")
        methods = methods or [m for m in METHOD_ORDER if any(r["method"] == m for r in runs)] + sorted(
            {r["method"] for r in runs} - set(METHOD_ORDER))
    if args.out:
        atomic_write_text(args.out, text + "\n")
    if args.curves:
        from uniintervene_trl.viz import plot_learning_curves

        for method in methods or ["bc", "hil_serl"]:
            for task in TASK_ORDER:
                run_dirs = sorted(d for d in glob.glob(os.path.join(args.runs, method, task, "seed_*"))
                                  if os.path.isdir(os.path.join(d, "episodes")))
                if run_dirs:
                    print(plot_learning_curves(run_dirs, os.path.join(args.curves, f"{method}_{task}.png")))


if __name__ == "__main__":
    main()
