"""Turn a sweep's logs into ``docs/results/``: CSV, Table-1 analog, learning curves, Q curves, paper beside ours.

Usage::

    python -m sb3_qtopt.experiments.report logs/sweeps/cpu --out docs/results/

The command line of the report; the work is done by :mod:`~sb3_qtopt.experiments.runs` (finding the runs
and loading their CSVs: complete, partial and missing runs, the finishing attempt of resumed ones),
:mod:`~sb3_qtopt.experiments.stats` (tables and intervals), :mod:`~sb3_qtopt.experiments.plots` (figures),
:mod:`~sb3_qtopt.experiments.reevaluate` (reference policies, final models) and
:mod:`~sb3_qtopt.experiments.markdown` (the page). Partial runs are drawn in the learning curves but left
out of the tables.

Writes, under ``--out`` (and prints the path of every file):

- ``evaluations.csv``: every evaluation point of every run (complete and partial);
- ``runs.csv``: one row per run (status, last and final evaluation, training wall-clock time);
- ``table1.csv`` and ``README.md``: the Table-1 analog (mean +- std over seeds of the last evaluation;
  IQM with 95% stratified-bootstrap intervals over its episodes, rliable), the paper's table beside it,
  training time per method, missing and partial runs, reference policies;
- ``final.csv``, where the runs have a final evaluation (protocol ``cpu_long``): return, task progress and
  success rate on the unseen landscapes with 95% intervals, beside the scripted, greedy and random
  reference policies on the same landscapes (and, with ``--planner``, the rollout planner, each method's
  task progress and success as a fraction of the planner's);
- ``progress_times.csv``: environment steps, wall-clock and CPU hours to first reach 50% and 80% task progress;
- ``q_gaps.csv``: Q estimate of the fixed initial states minus the return obtained from them;
- ``curves_<figure>.png``: return and task progress vs steps for the Fig. 6/7 (``table1``), Fig. 8, 9 and
  10 analogs and the ablations of issue #10 (``ablations``; a figure whose runs an earlier one already
  shows is not drawn), with the env's reference policies (:func:`excavation_env.policies.evaluate_excavation` on the
  evaluation landscapes, cached in ``reference_policies.json``) as horizontal lines;
- ``q_estimates.png``: the Fig. 11 analog for every method, Q of the fixed initial states vs the return
  obtained from them;
- ``qmap_<method>.png``: the Fig. 13 analog for the first complete run of the proposed method
  (:mod:`sb3_qtopt.experiments.qmap`), unless ``--no-qmap``.

Model files (``*.zip``) are not in git: where a checkout has none, the action diagnostics
(``actions.csv``) and the Fig. 13 analog that an earlier report made in ``--out`` are kept, and the page
says so.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings

import numpy as np
import pandas as pd

from sb3_qtopt.experiments import dataset, git, plots, stats
from sb3_qtopt.experiments.markdown import ReportContent, write_markdown
from sb3_qtopt.experiments.protocols import FIGURES, METHODS, expand_methods, register_methods
from sb3_qtopt.experiments.reevaluate import (
    PLANNER,
    REFERENCE_POLICIES,
    action_diagnostics,
    reference_policies,
)
from sb3_qtopt.experiments.registration import Registration, load_registration
from sb3_qtopt.experiments.runs import Run, env_id_of, env_kwargs_of

CURVE_FIGURES = ("table1", "fig8", "fig9", "fig10", "ablations")
#: a registration's metric (sb3_qtopt.experiments.registration.METRICS) -> its column of stats.run_table
RUN_COLUMN_OF = {
    "last_return": "return",
    "last_task_progress": "task_progress",
    "last_success_rate": "success_rate",
    "final_return": "final_return",
    "final_task_progress": "final_task_progress",
    "final_success_rate": "final_success_rate",
}
QMAP_NAME = "qmap_qtopt_maxmin_cat.png"
QMAP_COMMAND = "qmap_qtopt_maxmin_cat.json"  # the command that drew QMAP_NAME, kept beside it


def _qmap(runs: list[Run], env_id: str, out: str, figures: list[tuple[str, str]], notes: list[str]) -> bool:
    """The Fig. 13 analog from the first complete run of the proposed method with a saved model; True if drawn now."""
    from sb3_qtopt.experiments import qmap

    title = "Fig. 13 analog: max over a3 of min_i Q_i(s, a) over (a1, a2), proposed method, seed {seed} | {command}"
    proposed = next((r for r in runs if r.method == "qtopt_maxmin_cat" and r.status == "complete" and r.model_path), None)
    sidecar = os.path.join(out, QMAP_COMMAND)
    if proposed is None:
        if os.path.exists(os.path.join(out, QMAP_NAME)) and os.path.exists(sidecar):
            with open(sidecar) as file:
                made = json.load(file)
            figures.append((title.format(**made), QMAP_NAME))
            notes.append("The Fig. 13 analog is kept from an earlier report: the model files are not in this checkout.")
        else:
            notes.append("No complete run of qtopt_maxmin_cat with a saved model: no Fig. 13 analog.")
        return False
    qmap_argv = [str(proposed.model_path), "--algo", "qtopt", "--env", env_id]
    qmap_argv += ["--states", "1000000:0", "1000000:4", "1000001:8"]
    try:
        qmap.main([*qmap_argv, "--out", os.path.join(out, QMAP_NAME)])
    except Exception as error:  # a broken model must not lose the rest of the report
        notes.append(f"The Fig. 13 analog could not be drawn from {proposed.model_path}: {error!r}")
        return False
    made = {"seed": proposed.seed, "command": "python -m sb3_qtopt.experiments.qmap " + " ".join(qmap_argv)}
    with open(sidecar, "w") as file:
        json.dump(made, file, indent=2)
    figures.append((title.format(**made), QMAP_NAME))
    return True


def _env_version_notes(runs: list[Run], env_id: str) -> list[str]:
    """What the report says when the installed env, which plays the reference policies, is not the version
    that played the runs: levels are versioned Gymnasium ids (a level's id is its version), so the runs'
    id must be registered here and the ``excavation_env`` version the runs recorded must be the installed one."""
    import gymnasium as gym

    import excavation_env

    if env_id not in gym.registry:
        raise ValueError(
            f"The runs' level {env_id!r} is not registered by the installed excavation_env: no reference policies"
        )
    installed = getattr(excavation_env, "__version__", "unversioned")
    recorded = sorted({r.provenance.get("excavation_env_version", "") for r in runs} - {""})
    if recorded and recorded != [installed]:
        return [
            f"**Warning:** the runs recorded excavation_env {', '.join(recorded)}; the reference policies ran on "
            f"the installed {installed}. Same level id ({env_id}), but the reference numbers are not the runs' version's."
        ]
    return []


def comparison_provenance(runs: list[Run], allow_mixed: bool = False) -> tuple[list[str], list[str]]:
    """The page's lines on where a comparison's complete runs come from, and its warnings.

    One code version and one CPU type per comparison (issue #24): the runs of a registered comparison that
    mix code commits or CPU types are refused (``ValueError``) unless ``allow_mixed``, in which case the
    page says so loudly. Runs of the sweeps made before registrations record neither reliably: for them a
    warning goes to stderr only, and their pages stay as they were.

    :return: ``(header lines, warning notes)``.
    """
    complete = [r for r in runs if r.status == "complete"]
    registered = [r for r in complete if r.provenance.get("registration")]
    codes = sorted({r.provenance.get("code_commit", "") or "unknown" for r in complete})
    cpus = sorted({t for r in complete for t in (r.provenance.get("cpu_types", "") or "unknown").split(" | ")})
    mixed = [f"{len(codes)} code versions ({', '.join(codes)})"] if len(codes) > 1 else []
    mixed += [f"{len(cpus)} CPU types ({'; '.join(cpus)})"] if len(cpus) > 1 else []
    if not registered:
        if mixed:
            print(f"[report] warning: this comparison mixes {' and '.join(mixed)}", file=sys.stderr)
        return [], []
    registrations = sorted({(r.provenance["registration_path"], r.provenance["registration_commit"]) for r in registered})
    header = [
        "Registration: " + "; ".join(f"`{path}` at commit `{commit}`" for path, commit in registrations)
        + (f" (selected settings: commit `{registered[0].provenance['selection_commit']}`)"
           if registered[0].provenance.get("selection_commit") else "")
        + f". Code: commit `{', '.join(codes)}`. CPU type: {'; '.join(cpus)}.",
        "",
    ]  # fmt: skip
    if len(registered) < len(complete):
        mixed.append(f"{len(complete) - len(registered)} unregistered run(s)")
    if len(registrations) > 1:
        mixed.append(f"{len(registrations)} registrations")
    unrecorded = [c for c in codes if c in ("unknown", "uncommitted") or c.endswith("-dirty")]
    if not mixed:
        if unrecorded:  # one code version, but not one that a commit holds: it cannot be rebuilt
            return header, [f"**Warning: the runs' code ({', '.join(unrecorded)}) is not a commit.** It cannot be rebuilt."]
        return header, []
    message = f"this comparison mixes {' and '.join(mixed)}"
    if not allow_mixed:
        raise ValueError(f"Refusing to report: {message}. One code version and one CPU type per comparison; "
                         "rerun the odd runs, or pass --allow-mixed to report them with a warning")  # fmt: skip
    return header, [f"**Warning: {message}.** Its differences may come from the code or the CPU, not the methods."]


def _earlier_actions(path: str, notes: list[str]) -> pd.DataFrame:
    """The rows of an earlier report's ``actions.csv`` (empty if there is none or it cannot be used)."""
    if not os.path.exists(path) or os.path.getsize(path) <= 1:
        return pd.DataFrame()
    try:
        earlier = pd.read_csv(path, float_precision="round_trip")  # kept rows are rewritten unchanged
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as error:
        notes.append(f"The earlier actions.csv could not be read, so none of its rows are kept: {error!r}")
        return pd.DataFrame()
    if not {"method", "seed"} <= set(earlier.columns):
        notes.append("The earlier actions.csv has no method and seed columns, so none of its rows are kept.")
        return pd.DataFrame()
    return earlier


def _actions(
    runs: list[Run], env_id: str, env_kwargs: dict, n_states: int, eval_seed: int, out: str, notes: list[str]
) -> pd.DataFrame:
    """The action diagnostics of the complete runs: computed from the models in this checkout, and kept from
    an earlier report's ``actions.csv`` for the runs they could not be computed for (model files are not in
    git, so a report that adds the runs of a later sweep must not lose the diagnostics of the earlier ones).
    An earlier row is kept for the same method and seed, and the same trial where the row records it."""
    path = os.path.join(out, "actions.csv")
    earlier = _earlier_actions(path, notes)
    try:
        actions = action_diagnostics(runs, env_kwargs, n_states, eval_seed, env_id)
    except Exception as error:  # diagnostics must not lose the rest of the report
        notes.append(f"Action diagnostics failed: {error!r}")
        actions = pd.DataFrame()
    computed = set(zip(actions.method, actions.seed, strict=True)) if len(actions) else set()
    complete = [r for r in runs if r.status == "complete"]
    missing = {(r.method, r.seed): r.trial for r in complete if (r.method, r.seed) not in computed}
    if len(earlier) and missing:
        trials = earlier["trial"] if "trial" in earlier.columns else pd.Series(np.nan, index=earlier.index)
        same_run = [
            (m, s) in missing and (pd.isna(t) or int(t) == missing[(m, s)])
            for m, s, t in zip(earlier.method, earlier.seed, trials, strict=True)
        ]
        kept = earlier[same_run]
        if len(kept):
            notes.append(
                f"The action diagnostics of {len(kept)} run(s) are kept from an earlier report (actions.csv): "
                "they could not be computed in this checkout (model files are not in git)."
            )
            actions = pd.concat([actions, kept], ignore_index=True)
            for key in zip(kept.method, kept.seed, strict=True):
                missing.pop(key, None)
    if missing:
        runs_text = ", ".join(f"{m}/seed{s}" for m, s in missing)
        notes.append(f"No action diagnostics for {runs_text}: not computed here, and not in an earlier actions.csv.")
    if len(actions):
        actions = actions.sort_values(["method", "seed"], kind="stable").reset_index(drop=True)
        if "trial" in actions.columns:  # kept rows without a trial would make the column float
            actions["trial"] = actions["trial"].astype("Int64")
    actions.to_csv(path, index=False)
    return actions


def _curves(
    evaluations: pd.DataFrame,
    references: dict,
    out: str,
    figures: list[tuple[str, str]],
    notes: list[str],
    written: list[str],
    expected_methods: list[str],
    curve_figures: tuple[str, ...] = CURVE_FIGURES,
) -> None:
    """The learning curves of the Fig. 6-10 analogs and the ablations, for figures with runs of at least two
    of their methods and with a method that no earlier figure shows; a figure that cannot be drawn is noted
    when a method it lacks is expected (``--methods``)."""
    shown: list[set[str]] = []  # the methods of each figure drawn so far
    for figure in curve_figures:
        name = f"curves_{figure}.png"
        wanted = FIGURES[figure]["methods"]
        present = [m for m in wanted if not evaluations.empty and (evaluations.method == m).any()]
        absent = [m for m in wanted if m not in present]
        # fewer than two methods compare nothing; methods an earlier figure shows (e.g. Fig. 8 of a
        # Table-1-only sweep) repeat it
        if len(present) < 2 or any(set(present) <= methods for methods in shown):
            if set(absent) & set(expected_methods):
                notes.append(f"{FIGURES[figure]['title']}: not drawn, no runs of {', '.join(absent)}.")
            if os.path.exists(os.path.join(out, name)):  # an earlier report's figure would be stale
                os.remove(os.path.join(out, name))
            continue
        if plots.plot_curves(evaluations, figure, references, os.path.join(out, name)):
            shown.append(set(present))
            written.append(os.path.join(out, name))
            suffix = f" (no runs of {', '.join(absent)})" if absent else ""
            figures.append((FIGURES[figure]["title"] + suffix, name))


def registration_of(runs: list[Run], folder: str) -> Registration | None:
    """The registration of a registered comparison, as committed (``git show <commit>:<path>``), or None.

    :param runs: the runs (their provenance names the registration's path and commit).
    :param folder: a folder inside the repository that holds the registration (the dataset's).
    """
    import tempfile

    refs = {
        (r.provenance["registration_path"], r.provenance["registration_commit"])
        for r in runs
        if r.provenance.get("registration")
    }
    if len(refs) != 1:
        return None
    (path, commit), *_ = refs
    top = git.toplevel(folder)
    shown = git.show(top, commit, path) if top is not None else None
    if shown is None:
        print(f"[report] the registration {path} at {commit} is not in this repository", file=sys.stderr)
        return None
    with tempfile.TemporaryDirectory() as tmp:
        copy = os.path.join(tmp, os.path.basename(path))
        with open(copy, "w") as file:
            file.write(shown)
        return load_registration(copy)


def _comparison(main_dataset: dataset.Dataset, others: list[str], level: str | None) -> list[tuple[dataset.Dataset, Run]]:
    """The runs of one level's comparison: those of ``main_dataset``, then those of the other datasets that it
    lacks (a run the first dataset has wins); a dataset of several levels needs ``level``."""
    taken = [(main_dataset, run) for run in main_dataset.runs]
    for extra in others:
        seen = {(run.method, run.seed, run.provenance.get("env_id")) for _, run in taken}
        other = dataset.load(extra)
        taken += [(other, run) for run in other.runs if (run.method, run.seed, run.provenance.get("env_id")) not in seen]
    levels = sorted({run.provenance.get("env_id", "") for _, run in taken} - {""})
    if level is not None:
        if level not in levels:
            raise ValueError(f"--level {level!r}: the datasets' runs are on {levels}")
        return [(d, run) for d, run in taken if run.provenance.get("env_id") == level]
    if len(levels) > 1:
        raise ValueError(f"The datasets hold runs on {len(levels)} levels {levels}: choose one with --level")
    return taken


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.report", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", help="a sweep's dataset (results/<name>, sb3_qtopt.experiments.dataset)")
    parser.add_argument("--out", default="docs/results")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=None,
        help="expected methods (names, figure groups, 'all'); default: a registered comparison's, else table1",
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=None, help="expected seeds (default: the protocol's)")
    parser.add_argument("--protocol", default=None, help="default: read from the complete runs, else 'cpu'")
    parser.add_argument("--reference-episodes", type=int, default=20, help="episodes per reference policy (0: none)")
    parser.add_argument(
        "--planner",
        action="store_true",
        help="also run the rollout planner (excavation_env.planning.RolloutPlanner, the level's practical ceiling) on "
        "the final evaluation's landscapes: seconds per episode, cached in reference_policies.json",
    )
    parser.add_argument(
        "--with-datasets",
        nargs="*",
        default=[],
        help="more datasets of the same protocol whose runs join the report (e.g. ablations run later on "
        "their own code snapshot); a (method, seed) already in the first dataset is taken from it",
    )
    parser.add_argument(
        "--bootstrap-reps", type=int, default=2000, help="bootstrap replicates of every 95%% interval (rliable)"
    )
    parser.add_argument("--no-qmap", action="store_true")
    parser.add_argument(
        "--action-states", type=int, default=10, help="evaluation landscapes for the action diagnostics (0: none)"
    )
    parser.add_argument(
        "--level",
        default=None,
        help="the level (Gymnasium id) to report, for a dataset of several levels (a report is one level's comparison)",
    )
    parser.add_argument(
        "--allow-mixed",
        action="store_true",
        help="report a registered comparison whose runs mix code versions or CPU types (with a warning)",
    )
    args = parser.parse_args(argv)

    if args.reference_episodes < 0 or args.action_states < 0:
        raise ValueError("--reference-episodes and --action-states must be >= 0")
    if args.bootstrap_reps < 1:
        raise ValueError(f"--bootstrap-reps must be >= 1, got {args.bootstrap_reps}")
    os.makedirs(args.out, exist_ok=True)
    written: list[str] = []

    def out(name: str) -> str:
        written.append(os.path.join(args.out, name))
        return written[-1]

    main_dataset = dataset.load(args.dataset)
    taken = _comparison(main_dataset, args.with_datasets, args.level)
    runs = [run for _, run in taken]
    evaluations, episodes, finals = dataset.frames_of(taken)
    protocol_name, protocol = args.protocol or main_dataset.meta["protocol_name"], main_dataset.meta["protocol"]
    provenance, mixed_notes = comparison_provenance(runs, args.allow_mixed)
    registration = registration_of(runs, args.dataset) if provenance else None
    curve_figures: tuple[str, ...] = CURVE_FIGURES
    if registration is not None:  # its methods, labels and seeds, as committed
        register_methods(registration.name, {n: vars(m) for n, m in registration.methods.items()})
        protocol = {**protocol, "seeds": list(registration.seeds)}
        args.methods = args.methods or list(registration.methods)
        curve_figures = ("registered", *CURVE_FIGURES)
    seeds = args.seeds if args.seeds is not None else protocol["seeds"]
    methods = expand_methods(args.methods or ["table1"])
    expected = [(m, s) for m in methods for s in seeds]
    table_methods = [m for m in dict.fromkeys(methods + sorted({r.method for r in runs})) if m in METHODS]

    evaluations.to_csv(out("evaluations.csv"), index=False)
    run_df = stats.run_table(runs, evaluations, finals) if runs else pd.DataFrame()
    run_df.to_csv(out("runs.csv"), index=False)
    table, iqm_how = stats.table1(
        run_df if not run_df.empty else pd.DataFrame(columns=["status", "method"]),
        episodes,
        table_methods,
        args.bootstrap_reps,
    )
    table.to_csv(out("table1.csv"), index=False)
    progress_times = stats.time_to_progress(run_df, evaluations, table_methods) if not run_df.empty else pd.DataFrame()
    progress_times.to_csv(out("progress_times.csv"), index=False)

    from sb3_qtopt.experiments.callbacks import EVAL_SEED

    env_kwargs = env_kwargs_of(runs, protocol)
    env_id = env_id_of(runs, protocol)
    notes: list[str] = list(mixed_notes)
    cache = os.path.join(args.out, "reference_policies.json")
    references = {}
    if args.reference_episodes > 0:
        references = reference_policies(env_kwargs, args.reference_episodes, EVAL_SEED, cache, env_id=env_id)
    final, final_seed = pd.DataFrame(), None
    final_episodes = episodes[episodes.kind == "final"] if len(episodes) else episodes
    if len(final_episodes):
        # the landscapes of the runs' final evaluation (the reference policies run on the same ones)
        final_seed = int(final_episodes.reset_seed.min())
        n_final = int(final_episodes.reset_seed.max()) - final_seed + 1
        names = (*REFERENCE_POLICIES, PLANNER) if args.planner else REFERENCE_POLICIES
        final_references = reference_policies(
            env_kwargs, n_final, final_seed, cache, episodes=True, env_id=env_id, policies=names
        )
        final = stats.final_table(run_df, episodes, table_methods, final_references, args.bootstrap_reps)
        final.to_csv(out("final.csv"), index=False)
    seed_level = pd.DataFrame()
    if provenance and not run_df.empty:  # a registered comparison: its metrics, seed by seed (issue #24 item 5)
        metrics = registration.metrics if registration is not None else ("final_task_progress",)
        tables = [stats.seed_level_final(run_df, table_methods, RUN_COLUMN_OF[m], args.bootstrap_reps) for m in metrics]
        tables = [t.assign(metric=m) for t, m in zip(tables, metrics, strict=True) if not t.empty]
        if tables:
            seed_level = pd.concat(tables, ignore_index=True)
            seed_level.to_csv(out("seed_level.csv"), index=False)
    if references or not final.empty:
        out("reference_policies.json")
        notes += _env_version_notes(runs, env_id)
    # complete runs only, like every table: a partial run would move "the last step every seed reached" back
    complete = evaluations[evaluations.status == "complete"] if len(evaluations) else evaluations
    q_gaps = stats.q_gaps(complete, plots.q_estimate_methods(complete))
    q_gaps.to_csv(out("q_gaps.csv"), index=False)

    figures: list[tuple[str, str]] = []
    actions = pd.DataFrame()
    if args.action_states > 0 and runs:
        actions = _actions(runs, env_id, env_kwargs, args.action_states, EVAL_SEED, args.out, notes)
        written.append(os.path.join(args.out, "actions.csv"))
    _curves(evaluations, references, args.out, figures, notes, written, methods, curve_figures)
    if plots.plot_q_estimates(evaluations, os.path.join(args.out, "q_estimates.png")):
        written.append(os.path.join(args.out, "q_estimates.png"))
        figures.append((FIGURES["fig11"]["title"] + " (every method)", "q_estimates.png"))
    if not args.no_qmap and _qmap(runs, env_id, args.out, figures, notes):
        written += [os.path.join(args.out, QMAP_NAME), os.path.join(args.out, QMAP_COMMAND)]

    command = "python -m sb3_qtopt.experiments.report " + " ".join(argv if argv is not None else sys.argv[1:])
    content = ReportContent(
        sweep_dir=args.dataset,
        provenance=provenance,
        seed_level=seed_level,
        command=command,
        protocol_name=protocol_name,
        env_id=env_id,
        protocol=protocol,
        table=table,
        iqm_how=iqm_how,
        run_df=run_df,
        expected=expected,
        references=references,
        figures=figures,
        notes=notes,
        actions=actions,
        final=final,
        final_seed=final_seed,
        progress_times=progress_times,
        q_gaps=q_gaps,
    )
    write_markdown(out("README.md"), content)
    for path in written:
        print(f"Wrote {path}")
    print(f"{len(runs)} runs found, {len(expected)} expected")
    return 0


if __name__ == "__main__":
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        sys.exit(main())
