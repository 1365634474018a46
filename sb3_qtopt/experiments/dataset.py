"""A sweep's durable output: a small table set with a documented schema, from which reports regenerate.

A sweep folder (``logs/sweeps/<name>``, not in git) holds process output: the Optuna journal, checkpoints,
the Zoo's log folders, models. Its results are exported into a *dataset*, a folder under ``results/`` that
is committed::

    python -m sb3_qtopt.experiments.dataset export logs/sweeps/<name> results/<name>

Schema (CSV, one header line; floats as the run wrote them, so a report reads the same numbers):

``sweep.json``
    ``name``; ``source`` (the sweep folder it was exported from); ``protocol_name`` and ``protocol`` (the
    protocol's settings as the sweep enqueued them); ``code_commit`` (the sweep's code snapshot, "unknown"
    where it was not recorded); ``format``.
``runs.csv``: one row per run (``method``, ``seed``)
    ``status`` (``complete``; ``partial``: running or interrupted, drawn in the curves only), ``trial``
    (the Optuna trial of the attempt whose rows are kept), ``run_id`` (the run's key in its sweep,
    :attr:`~sb3_qtopt.experiments.trial.TrialSpec.run_id`), ``folder`` (that attempt's Zoo folder in the
    sweep folder: where its model is, if this checkout has it), ``wall_time_s`` (of the finishing attempt),
    ``env_id``, ``cpu``, ``isa``, ``torch`` (the finishing attempt's machine, empty where not recorded),
    ``cpu_types`` (of every attempt that contributed, ``" | "``-separated), ``code_commit``,
    ``excavation_env_version``, ``registration``, ``registration_path``, ``registration_commit``,
    ``selection_commit`` (empty for the sweeps made before registrations), ``spec`` (the run's
    :class:`~sb3_qtopt.experiments.trial.TrialSpec` as JSON; for the sweeps made before it, converted once
    from their logs, a ``"format": 1`` object whose ``hyperparams`` are the overrides on top of the RL Zoo
    YAML of ``code_commit``).
``evaluations.csv``: one row per evaluation
    the columns of :data:`~sb3_qtopt.experiments.callbacks.SUMMARY_COLUMNS` (``cpu_time_s`` missing in the
    earliest sweep), then ``method``, ``seed``, ``status``, ``trial``, ``run_id``, and ``kind``: ``periodic``
    (every ``eval_freq`` steps) or ``final`` (the final evaluation on unseen landscapes).
``episodes.csv``: one row per evaluation episode
    :data:`~sb3_qtopt.experiments.callbacks.EPISODE_COLUMNS` with the episode's reset seed as
    ``reset_seed`` (kinds ``eval``, ``q_state``, ``final``), then ``method``, ``seed``, ``status``, ``trial``,
    ``run_id``.

:func:`load` gives back the runs and the frames that :func:`sb3_qtopt.experiments.runs.load_evaluations`
gives for the sweep folder itself, value for value.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_qtopt.experiments.runs import Run, discover_runs, load_protocol
from sb3_qtopt.experiments.trial import TrialSpec

FORMAT = 1
TAGS = ["method", "seed", "status", "trial"]
RUN_COLUMNS = [
    *TAGS, "run_id", "folder", "wall_time_s", "env_id", "cpu", "isa", "torch", "cpu_types", "code_commit",
    "excavation_env_version", "registration", "registration_path", "registration_commit", "selection_commit", "spec",
]  # fmt: skip


def csv_text(path: str) -> pd.DataFrame | None:
    """A CSV's cells as the text the run wrote (so that they parse the same way again), None if empty."""
    if not os.path.exists(path) or os.path.getsize(path) == 0:
        return None
    return pd.read_csv(path, dtype=str, keep_default_na=False, na_values=[])


def _run_row(run: Run) -> dict[str, Any]:
    record = run.record
    if record is None:  # a partial run
        spec = json.dumps(run.spec, sort_keys=True)
        return {**dict.fromkeys(RUN_COLUMNS, ""), **_tags(run), "folder": run.folder, "spec": spec}
    registration = record.spec.registration
    return {
        "method": run.method,
        "seed": run.seed,
        "status": run.status,
        "trial": run.trial,
        "run_id": record.spec.run_id,
        "folder": run.folder,
        "wall_time_s": repr(float(record.wall_time_s)),
        "env_id": record.spec.env_id,
        "cpu": run.machine.get("cpu", ""),
        "isa": run.machine.get("isa", ""),
        "torch": run.machine.get("torch", ""),
        "cpu_types": " | ".join(record.cpu_types),
        "code_commit": record.code_commit,
        "excavation_env_version": record.excavation_env_version,
        "registration": registration.name if registration else "",
        "registration_path": registration.path if registration else "",
        "registration_commit": registration.commit if registration else "",
        "selection_commit": registration.selection_commit if registration else "",
        "spec": json.dumps(record.spec.to_dict(), sort_keys=True),
    }


def _tags(run: Run) -> dict[str, str]:
    run_id = TrialSpec.from_dict(run.spec).run_id
    return {"method": run.method, "seed": str(run.seed), "status": run.status, "trial": str(run.trial), "run_id": run_id}


def export(sweep_dir: str, out: str, name: str | None = None) -> list[str]:
    """Write the dataset of ``sweep_dir`` to ``out``; return the files written.

    Runs already in ``out`` that the sweep folder does not have (a sweep continued in a fresh clone, whose
    earlier runs live only in the committed dataset) are kept; a run the sweep folder has replaces its row.
    """
    runs = discover_runs(sweep_dir)
    code_source = os.path.join(sweep_dir, "code", "SOURCE")
    code_commit = Path(code_source).read_text().strip() if os.path.exists(code_source) else "unknown"
    protocol_name, protocol = load_protocol(runs)
    evaluations, episodes = [], []
    for run in runs:
        tags = _tags(run)
        for file, kind in (("task_eval.csv", "periodic"), ("task_eval_final.csv", "final")):
            rows = csv_text(os.path.join(run.folder, file))
            if rows is not None:
                evaluations.append(rows.assign(**tags, kind=kind))
        rows = csv_text(os.path.join(run.folder, "task_eval_episodes.csv"))
        if rows is not None:
            episodes.append(rows.rename(columns={"seed": "reset_seed"}).assign(**tags))
    empty = pd.DataFrame(columns=[*TAGS, "run_id"])  # with the run_id by which a later export keeps its rows
    tables = {
        "runs.csv": pd.DataFrame([_run_row(run) for run in runs], columns=RUN_COLUMNS),
        "evaluations.csv": pd.concat(evaluations, ignore_index=True) if evaluations else empty,
        "episodes.csv": pd.concat(episodes, ignore_index=True) if episodes else empty,
    }
    if read_run_table(out) is not None:  # keep the committed runs this folder lacks
        have = {_tags(run)["run_id"] for run in runs}
        for table, frame in list(tables.items()):
            earlier = csv_text(os.path.join(out, table))
            if earlier is None:  # a committed dataset always has all three tables
                raise FileNotFoundError(f"{out} has runs.csv but no {table}: the dataset is damaged, restore it first")
            kept = earlier[[run_id not in have for run_id in earlier.run_id]]
            tables[table] = pd.concat([kept, frame], ignore_index=True)
    os.makedirs(out, exist_ok=True)
    written = []
    for table, frame in tables.items():
        frame.to_csv(os.path.join(out, table), index=False)
        written.append(os.path.join(out, table))
    meta = {
        "format": FORMAT,
        "name": name or os.path.basename(os.path.normpath(sweep_dir)),
        "source": sweep_dir,
        "protocol_name": protocol_name,
        "protocol": protocol,
        "code_commit": code_commit,
    }
    with open(os.path.join(out, "sweep.json"), "w") as meta_file:
        json.dump(meta, meta_file, indent=2, sort_keys=True)
        meta_file.write("\n")
    written.append(os.path.join(out, "sweep.json"))
    return written


@dataclass
class Dataset:
    """A loaded dataset: its runs (as :func:`~sb3_qtopt.experiments.runs.discover_runs` gives them) and tables."""

    folder: str
    meta: dict[str, Any]
    runs: list[Run]
    run_table: pd.DataFrame
    evaluations: pd.DataFrame
    episodes: pd.DataFrame

    def frames(self, runs: list[Run]) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
        """``(summaries, episodes, finals)`` of ``runs``, in their order, as
        :func:`~sb3_qtopt.experiments.runs.load_evaluations` reads them from the sweep folder."""
        return frames_of([(self, run) for run in runs])


def frames_of(runs: list[tuple[Dataset, Run]]) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """The evaluation frames of runs taken from one or more datasets, in the order given."""
    summaries, episodes, finals = [], [], []
    for dataset, run in runs:
        evaluations = dataset.evaluations
        mine = evaluations[evaluations.run_id == run.provenance["run_id"]].drop(columns="run_id")
        periodic, final = mine[mine.kind == "periodic"], mine[mine.kind == "final"]
        summaries.append(periodic.drop(columns="kind"))
        if len(final):
            finals.append(final.drop(columns="kind"))
        eps = dataset.episodes
        run_episodes = eps[eps.run_id == run.provenance["run_id"]].drop(columns="run_id")
        if len(run_episodes):
            episodes.append(run_episodes)

    def frame(parts: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
        if not parts:
            return pd.DataFrame(columns=[*TAGS, *columns])
        return pd.concat([p.reset_index(drop=True) for p in parts], ignore_index=True)

    return frame(summaries, ["timesteps"]), frame(episodes, ["timesteps", "kind"]), frame(finals, ["timesteps"])


def _run(row: pd.Series) -> Run:
    machine = {key: row[key] for key in ("cpu", "isa", "torch") if row[key]}
    provenance = {key: row[key] for key in ["run_id", *RUN_COLUMNS[RUN_COLUMNS.index("env_id") : -1]]}
    return Run(
        str(row.method),
        int(row.seed),
        str(row.status),
        int(row.trial),
        str(row.folder),
        float(row.wall_time_s) if row.wall_time_s else None,
        spec=json.loads(row.spec) if row.spec else {},
        machine=machine,
        provenance=provenance,
    )


def read_run_table(folder: str) -> pd.DataFrame | None:
    """A dataset's ``runs.csv`` (the columns of :data:`RUN_COLUMNS`, every cell the text it holds, an empty
    cell ``""``); None where ``folder`` has none (no dataset there yet)."""
    return csv_text(os.path.join(folder, "runs.csv"))


def complete_runs(folder: str, run_ids: set[str] | None = None) -> pd.DataFrame:
    """The rows of :func:`read_run_table` of the complete runs (of ``run_ids`` only, if given); no rows
    where ``folder`` has no ``runs.csv``."""
    runs = read_run_table(folder)
    if runs is None:
        return pd.DataFrame(columns=RUN_COLUMNS, dtype=str)
    keep = runs.status == "complete"
    if run_ids is not None:
        keep &= runs.run_id.isin(run_ids)
    return runs[keep]


def complete_run_ids(folder: str) -> set[str]:
    """The run_ids of the complete runs in a dataset (empty if there is none yet)."""
    return set(complete_runs(folder).run_id)


def load(folder: str) -> Dataset:
    """Read a dataset written by :func:`export`.

    :raises ValueError: ``folder`` is not a dataset (no ``sweep.json`` / ``runs.csv``).
    """
    meta_path = os.path.join(folder, "sweep.json")
    run_table = read_run_table(folder)
    if not os.path.exists(meta_path) or run_table is None:
        raise ValueError(f"{folder!r} is not a dataset (no sweep.json and runs.csv): export a sweep with "
                         "`python -m sb3_qtopt.experiments.dataset export SWEEP_DIR OUT`")  # fmt: skip
    with open(meta_path) as file:
        meta = json.load(file)
    runs = [_run(row) for _, row in run_table.iterrows()]
    evaluations = pd.read_csv(os.path.join(folder, "evaluations.csv"))
    episodes = pd.read_csv(os.path.join(folder, "episodes.csv"))
    return Dataset(folder, meta, runs, run_table, evaluations, episodes)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.dataset", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    exporter = commands.add_parser("export", help="write a sweep folder's dataset")
    exporter.add_argument("sweep_dir")
    exporter.add_argument("out")
    exporter.add_argument("--name", default=None, help="the dataset's name (default: the sweep folder's)")
    args = parser.parse_args(argv)
    for path in export(args.sweep_dir, args.out, args.name):
        print(f"Wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
