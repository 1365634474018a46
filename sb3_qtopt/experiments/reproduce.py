"""Rerun complete runs of a committed dataset whose run folders are not on this machine, and check that each
rerun reproduces its run.

A dataset (:mod:`sb3_qtopt.experiments.dataset`) keeps a run's evaluations, not its model: the model lives in
the sweep folder, on the machine that ran it. When a later session gets another machine, the folders of the
runs completed before are gone, and with them the models that :mod:`sb3_qtopt.trained_agents` ships. Training
is deterministic for a seed, a code version, the library versions and a CPU type, with one torch thread
(``test_same_seed_same_learning_curve``; a sweep's resumed runs continue bit-identically; the when_qtopt tuning
runs restarted on another machine of the same CPU type repeated their first evaluations to the last digit), so
such a run can be made again:

- each run is rerun from its own :class:`~sb3_qtopt.experiments.trial.TrialSpec` (the dataset's ``spec``) by
  the sweep's workers (:func:`~sb3_qtopt.experiments.sweep.run_workers`), in a sweep folder of its own, on a
  code snapshot of the dataset's code commit (:func:`~sb3_qtopt.experiments.sweep.snapshot_code`), and only
  on the run's CPU type and torch version;
- a rerun counts as a reproduction only if every evaluation episode it wrote (the periodic ones, the fixed
  Q states' and the final evaluation's) equals the dataset's, cell for cell as the CSV text
  (:func:`check_reproduction`); else it is refused, and nothing is exported from it.

The reruns checkpoint as sweep trials do: the same call again resumes them, and reruns nothing complete.
Runs from before registrations (``TrialSpec`` format 1) cannot be rerun.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from sb3_qtopt.experiments import sweep
from sb3_qtopt.experiments.dataset import Dataset, csv_text
from sb3_qtopt.experiments.trial import RunLayout, TrialSpec, cpu_type, machine_info

#: The study of a reproduction sweep folder.
STUDY = "reproduce"
#: Columns of an evaluation episode in ``episodes.csv`` that tag it, not what the run computed.
_TAG_COLUMNS = ("method", "seed", "status", "trial", "run_id")


@dataclass(frozen=True)
class Reproduction:
    """A complete run of a dataset made again (:func:`reproduce`)."""

    run_id: str
    #: the rerun's Zoo run folder (its final model is ``<folder>/<env>.zip``)
    folder: str
    #: the dataset's folder of the run (not on this machine)
    original: str
    code_commit: str
    #: evaluation episodes compared, every one equal to the dataset's
    episodes: int

    def describe(self) -> str:
        return (
            f"a rerun of the dataset's run {self.original} (code {self.code_commit[:12]}, same seed, CPU type and "
            f"torch version): its {self.episodes} evaluation episodes equal the run's"
        )


def check_reproduction(expected: pd.DataFrame, rerun: pd.DataFrame, run_id: str) -> int:
    """Compare a rerun's evaluation episodes with the dataset's rows of the run, cell for cell as text (both
    read with :func:`~sb3_qtopt.experiments.dataset.csv_text`, so equal text is equal value); return how many
    were compared.

    :param expected: the dataset's episode rows of the run (``episodes.csv``, ``reset_seed`` column). Columns that
        the rerun lacks must be empty for the run (``episodes.csv`` has the columns of all its runs).
    :param rerun: the rerun's ``task_eval_episodes.csv`` (``seed`` column).
    :raises ValueError: no rows, other rows or columns, or a cell that differs.
    """
    expected = expected.drop(columns=[c for c in _TAG_COLUMNS if c in expected]).reset_index(drop=True)
    rerun = rerun.rename(columns={"seed": "reset_seed"}).reset_index(drop=True)
    if expected.empty:
        raise ValueError(f"{run_id}: the dataset has no evaluation episodes of the run to compare the rerun with")
    extra = [c for c in expected.columns if c not in rerun.columns]
    if any((expected[c] != "").any() for c in extra) or len(rerun) != len(expected) or set(rerun) - set(expected):
        raise ValueError(
            f"{run_id}: the rerun wrote {len(rerun)} episodes with columns {list(rerun.columns)}, the dataset has "
            f"{len(expected)} with {list(expected.columns)}: not exported"
        )
    expected = expected[list(rerun.columns)]
    differ = expected.to_numpy() != rerun.to_numpy()
    if differ.any():
        row, column = (int(i[0]) for i in differ.nonzero())
        name = rerun.columns[column]
        raise ValueError(
            f"{run_id}: the rerun does not reproduce the run: {name} of episode row {row} is {rerun[name][row]!r}, "
            f"the dataset's {expected[name][row]!r} (another CPU type, code or library version?): not exported"
        )
    return len(expected)


def _check_rerunnable(rows: pd.DataFrame, run_ids: Sequence[str], folder: str) -> str:
    """The one code commit of the runs ``rows``; refuse runs that this machine cannot rerun exactly."""
    missing = sorted(set(run_ids) - set(rows.run_id))
    if missing:
        raise ValueError(f"not complete runs of {folder}: {missing}")
    commits = set(rows.code_commit)
    if len(commits) != 1 or not re.fullmatch(r"[0-9a-f]{40}", next(iter(commits))):
        raise ValueError(
            f"the runs to reproduce have code commits {sorted(commits)}: a rerun needs one commit that the runs' "
            "code was (not 'uncommitted' or '<commit>-dirty')"
        )
    here = cpu_type(machine_info())
    for row in rows.itertuples():
        types = [t for t in str(row.cpu_types).split(" | ") if t]
        if types != [here]:
            raise RuntimeError(
                f"{row.run_id} ran on the CPU type(s) {types or 'unknown'}, this machine is {here!r}: another "
                "instruction set rounds differently, so a rerun here would not reproduce it; rerun it on such a machine"
            )
    torch = importlib.metadata.version("torch")
    versions = set(rows.torch) - {""}
    if versions and versions != {torch}:
        raise RuntimeError(f"the runs ran with torch {sorted(versions)}, this environment has {torch}: install that version")
    return str(next(iter(commits)))


def reproduce(
    data: Dataset, run_ids: Sequence[str], sweep_dir: str, n_workers: int = 2, command_template: str = sweep.DEFAULT_COMMAND
) -> list[Reproduction]:
    """Rerun the complete runs ``run_ids`` of the dataset ``data`` in ``sweep_dir`` (see the module docstring)
    and check each rerun against the dataset.

    :param command_template: the trials' command, as the sweep's ``--command-template`` (default: the RL Zoo).
    :raises ValueError: a run that is not complete in the dataset, runs without one recorded commit, a spec
        this code does not read as the dataset wrote it, or a rerun that does not reproduce its run.
    :raises RuntimeError: this machine's CPU type or torch version is not the runs', the sweep folder holds a
        rerun of another spec, or a rerun failed.
    """
    table = data.run_table
    rows = table[table.run_id.isin(run_ids) & (table.status == "complete")]
    commit = _check_rerunnable(rows, run_ids, data.folder)
    specs = []
    for text in rows.spec:
        spec = TrialSpec.from_json(text)
        if spec.to_dict() != json.loads(text):  # the workers get this code's serialisation of it
            raise ValueError(f"{spec.run_id}: this code does not write the dataset's spec back as it was: {text}")
        specs.append(spec)
    os.makedirs(sweep_dir, exist_ok=True)
    sweep.snapshot_code(sweep_dir, commit)
    for spec in specs:
        record = RunLayout(sweep_dir, spec.run_id).read_record()
        if record is not None and record.spec.to_dict() != spec.to_dict():
            raise RuntimeError(
                f"{sweep_dir} holds a rerun of {spec.run_id} with another spec (of another dataset?): use another "
                f"folder, or delete {RunLayout(sweep_dir, spec.run_id).folder}"
            )
    study = sweep.open_study(sweep.make_storage(None, sweep_dir), STUDY)
    sweep.fail_left_running(study, sweep.Heartbeat())
    todo = [spec for spec in specs if not os.path.exists(RunLayout(sweep_dir, spec.run_id).record_path)]
    if todo:
        sweep.enqueue(study, todo)
        print(f"[reproduce] rerunning {len(todo)} run(s) in {sweep_dir} on code {commit[:12]}", flush=True)
        options = ["--checkpoint-dir", os.path.join(sweep_dir, "checkpoints"), "--command-template", command_template]
        code = sweep.run_workers(sweep_dir, STUDY, n_workers, options)
        if code != 0:
            raise RuntimeError(f"a reproduction worker exited with {code}: see {sweep_dir}")
    episodes = csv_text(os.path.join(data.folder, "episodes.csv"))
    reproductions = []
    for spec, original in zip(specs, rows.folder, strict=True):
        layout = RunLayout(sweep_dir, spec.run_id)
        record = layout.read_record()
        csv = layout.eval_csv(layout.attempt_dir(record.trial)) if record else None
        if record is None or csv is None:
            raise RuntimeError(f"the rerun of {spec.run_id} did not complete: see {layout.folder}")
        folder = os.path.dirname(csv)
        rerun = csv_text(os.path.join(folder, "task_eval_episodes.csv"))
        expected = episodes[episodes.run_id == spec.run_id] if episodes is not None else pd.DataFrame()
        try:
            count = check_reproduction(expected, rerun if rerun is not None else pd.DataFrame(), spec.run_id)
        except ValueError as error:
            raise ValueError(f"{error} (the rerun stays in {layout.folder}: delete it to rerun)") from error
        reproductions.append(Reproduction(spec.run_id, folder, str(original), commit, count))
    return reproductions
