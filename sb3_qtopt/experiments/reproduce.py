"""Rerun complete runs of a committed dataset whose run folders are not on this machine, and check that each
rerun reproduces its run.

A dataset (:mod:`sb3_qtopt.experiments.dataset`) keeps a run's evaluations, not its model: the model lives in
the sweep folder, on the machine that ran it. When a later session gets another machine, the folders of the
runs completed before are gone, and with them the models that :mod:`sb3_qtopt.trained_agents` ships. Training
is deterministic for a seed, a code version and a CPU type (``test_same_seed_same_learning_curve``; a sweep's
resumed runs continue bit-identically), so such a run can be made again:

- each run is rerun from its own :class:`~sb3_qtopt.experiments.trial.TrialSpec` (the dataset's ``spec``) by
  the sweep's workers (:func:`~sb3_qtopt.experiments.sweep.run_workers`), in a sweep folder of its own, on a
  code snapshot of the dataset's code commit (:func:`~sb3_qtopt.experiments.sweep.snapshot_code`), and only
  on the runs' CPU type;
- a rerun counts as a reproduction only if every evaluation episode it wrote (the periodic ones, the fixed
  Q states' and the final evaluation's) equals the dataset's row for row (:func:`check_reproduction`); else
  it is refused, and nothing is exported from it.

The reruns checkpoint as sweep trials do: the same call again resumes them.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sb3_qtopt.experiments import sweep
from sb3_qtopt.experiments.dataset import Dataset
from sb3_qtopt.experiments.trial import RunLayout, TrialSpec

#: The study of a reproduction sweep folder.
STUDY = "reproduce"
#: Columns of an evaluation episode that tag it, not what the run computed.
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
            f"a rerun of the dataset's run {self.original} (code {self.code_commit[:12]}, same seed and CPU type): "
            f"its {self.episodes} evaluation episodes equal the run's"
        )


def check_reproduction(expected: pd.DataFrame, rerun: pd.DataFrame, run_id: str) -> int:
    """Compare a rerun's evaluation episodes with the dataset's rows of the run; return how many were compared.

    :param expected: the dataset's episode rows of the run (``episodes.csv``, ``reset_seed`` column).
    :param rerun: the rerun's ``task_eval_episodes.csv`` (``seed`` column), as read by pandas.
    :raises ValueError: no rows, other rows, or a value that differs (exactly: same code, seed and CPU type).
    """
    expected = expected.drop(columns=[c for c in _TAG_COLUMNS if c in expected]).reset_index(drop=True)
    rerun = rerun.rename(columns={"seed": "reset_seed"}).reset_index(drop=True)
    if expected.empty:
        raise ValueError(f"{run_id}: the dataset has no evaluation episodes of the run to compare the rerun with")
    if list(rerun.columns) != list(expected.columns) or len(rerun) != len(expected):
        raise ValueError(
            f"{run_id}: the rerun wrote {len(rerun)} episodes with columns {list(rerun.columns)}, the dataset has "
            f"{len(expected)} with {list(expected.columns)}"
        )
    for column in expected.columns:
        want, got = expected[column].to_numpy(), rerun[column].to_numpy()
        if want.dtype.kind in "fiu" and got.dtype.kind in "fiu":  # exact, NaN (no Q estimate) equal to NaN
            want, got = want.astype(float), got.astype(float)
            differ = (want != got) & ~(np.isnan(want) & np.isnan(got))
        else:
            differ = want.astype(str) != got.astype(str)
        if differ.any():
            row = int(np.flatnonzero(differ)[0])
            raise ValueError(
                f"{run_id}: the rerun does not reproduce the run: {column} of episode row {row} is {got[row]!r}, "
                f"the dataset's {want[row]!r} (another CPU type, code or library version?): not exported"
            )
    return len(expected)


def reproduce(
    data: Dataset, run_ids: Sequence[str], sweep_dir: str, n_workers: int = 2, command_template: str = sweep.DEFAULT_COMMAND
) -> list[Reproduction]:
    """Rerun the complete runs ``run_ids`` of the dataset ``data`` in ``sweep_dir`` (see the module docstring)
    and check each rerun against the dataset.

    :param command_template: the trials' command, as the sweep's ``--command-template`` (default: the RL Zoo).

    :raises ValueError: a run that is not complete in the dataset, runs of several code commits, or a rerun
        that does not reproduce its run.
    :raises RuntimeError: this machine's CPU type is not the runs' (:func:`~sb3_qtopt.experiments.sweep.check_cpu_type`),
        or a rerun failed.
    """
    table = data.run_table
    rows = table[table.run_id.isin(run_ids) & (table.status == "complete")]
    missing = sorted(set(run_ids) - set(rows.run_id))
    if missing:
        raise ValueError(f"not complete runs of {data.folder}: {missing}")
    commits = set(rows.code_commit)
    if len(commits) != 1 or "" in commits or "unknown" in commits:
        raise ValueError(f"the runs to reproduce have code commits {sorted(commits)}: a rerun needs one recorded commit")
    (commit,) = commits
    specs = [TrialSpec.from_json(spec) for spec in rows.spec]
    sweep.check_cpu_type(specs, sweep_dir, data.folder, allow_change=False)
    os.makedirs(sweep_dir, exist_ok=True)
    sweep.snapshot_code(sweep_dir, commit)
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
    reproductions = []
    for spec, original in zip(specs, rows.folder, strict=True):
        layout = RunLayout(sweep_dir, spec.run_id)
        record = layout.read_record()
        csv = layout.eval_csv(layout.attempt_dir(record.trial)) if record else None
        if record is None or csv is None:
            raise RuntimeError(f"the rerun of {spec.run_id} did not complete: see {layout.folder}")
        if record.code_commit != commit:  # the snapshot's commit, recorded by the worker
            raise RuntimeError(f"the rerun of {spec.run_id} ran code {record.code_commit}, not the run's {commit}")
        folder = os.path.dirname(csv)
        rerun = pd.read_csv(os.path.join(folder, "task_eval_episodes.csv"))
        expected = data.episodes[data.episodes.run_id == spec.run_id]
        episodes = check_reproduction(expected, rerun, spec.run_id)
        reproductions.append(Reproduction(spec.run_id, folder, str(original), commit, episodes))
    return reproductions
