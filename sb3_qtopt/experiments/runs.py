"""Find the runs of a sweep folder and load their evaluation CSVs (what :mod:`~sb3_qtopt.experiments.dataset` exports).

A sweep (:mod:`sb3_qtopt.experiments.sweep`) writes one folder per run
(:class:`~sb3_qtopt.experiments.trial.RunLayout`): ``spec.json`` when its first attempt starts, an RL Zoo
log folder ``trial<N>/`` per attempt, and ``run.json`` (:class:`~sb3_qtopt.experiments.trial.RunRecord`)
when the run is complete: it names the attempt that finished, and only that attempt's CSV files are read.
Attempts that were killed and resumed from a checkpoint (:mod:`sb3_qtopt.experiments.checkpoint`) leave
earlier ``trial<N>/`` folders with partial CSVs; they are ignored, because the resumed attempt's CSVs hold
every row (the checkpoint carries the rows written until then). Without ``run.json`` the run is *partial*
(running, or killed and waiting for its retry): its newest attempt with evaluation rows is read.

Each attempt folder holds the CSVs of :class:`~sb3_qtopt.experiments.callbacks.TaskEvalCallback`:
``task_eval.csv`` (one row per evaluation), ``task_eval_episodes.csv`` (one row per episode: kinds
``eval``, ``q_state`` and ``final``) and, with a final evaluation, ``task_eval_final.csv``.
"""

from __future__ import annotations

import glob
import os
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from sb3_qtopt.experiments.protocols import PROTOCOLS
from sb3_qtopt.experiments.trial import RunLayout, RunRecord, TrialSpec

TAGS = ["method", "seed", "status", "trial"]


@dataclass
class Run:
    """One (method, seed) of a sweep and where its files are.

    :param method: the method name (:data:`sb3_qtopt.experiments.protocols.METHODS`).
    :param seed: the training seed.
    :param status: ``"complete"`` or ``"partial"``.
    :param trial: the Optuna trial number of the attempt read.
    :param folder: the folder holding that attempt's ``task_eval.csv``.
    :param wall_time_s: the wall-clock time of the finishing attempt (complete runs).
    :param spec: the run's specification (:meth:`~sb3_qtopt.experiments.trial.TrialSpec.to_dict`; a
        dataset's earlier runs: their ``"format": 1`` spec, see :mod:`~sb3_qtopt.experiments.dataset`).
    :param machine: the CPU that finished the run (:func:`sb3_qtopt.experiments.trial.machine_info`), where
        recorded.
    :param record: a registered run's :class:`~sb3_qtopt.experiments.trial.RunRecord` (its spec,
        registration, code commit and the CPU of every attempt).
    :param provenance: where the run comes from, as a dataset records it (:data:`sb3_qtopt.experiments.dataset.RUN_COLUMNS`:
        ``code_commit``, ``cpu_types``, ``registration_commit``, ...).
    """

    method: str
    seed: int
    status: str
    trial: int
    folder: str
    wall_time_s: float | None = None
    spec: dict[str, Any] = field(default_factory=dict)
    machine: dict[str, str] = field(default_factory=dict)
    record: RunRecord | None = None
    provenance: dict[str, str] = field(default_factory=dict)

    @property
    def model_path(self) -> str | None:
        """The saved model of the run, if it is in this checkout (``*.zip`` files are not in git)."""
        if not self.folder or not os.path.isdir(self.folder):
            return None
        paths = sorted(glob.glob(os.path.join(self.folder, "*.zip")))
        return paths[0] if paths else None


def _trial_number(folder: str) -> int:
    return int(os.path.basename(folder)[len("trial") :])


def discover_runs(sweep_dir: str) -> list[Run]:
    """Complete and partial runs under ``<sweep_dir>/runs``.

    :param sweep_dir: the sweep folder.
    :return: one :class:`Run` per run that has evaluation rows, sorted by method and seed.
    """
    runs = []
    for spec_path in sorted(glob.glob(os.path.join(sweep_dir, "runs", "**", "spec.json"), recursive=True)):
        with open(spec_path) as file:
            spec = TrialSpec.from_json(file.read())
        layout = RunLayout(sweep_dir, spec.run_id)
        record = layout.read_record()
        spec_data = spec.to_dict()
        if record is not None:
            csv = layout.eval_csv(layout.attempt_dir(record.trial))
            if csv is not None:
                runs.append(
                    Run(spec.method, spec.seed, "complete", record.trial, os.path.dirname(csv), record.wall_time_s,
                        spec=spec_data, machine=record.machine, record=record)
                )  # fmt: skip
                continue
        for attempt in reversed(layout.attempts()):
            csv = layout.eval_csv(attempt)
            if csv is not None and os.path.getsize(csv) > 0:
                runs.append(
                    Run(spec.method, spec.seed, "partial", _trial_number(attempt), os.path.dirname(csv), spec=spec_data)
                )
                break
    return sorted(runs, key=lambda run: (run.method, run.seed))


def load_evaluations(runs: list[Run]) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """Every evaluation point, every evaluation episode and every final evaluation of the runs.

    :param runs: the runs (:func:`discover_runs`).
    :return: ``(summaries, episodes, finals)``: the rows of ``task_eval.csv``, ``task_eval_episodes.csv`` and
        ``task_eval_final.csv`` of all runs, each tagged with ``method``, ``seed``, ``status``, ``trial``
        (CSVs written before ``cpu_time_s`` existed lack it: NaN where others have it). The episodes' reset
        seed is the column ``reset_seed``.
    """
    summaries: list[pd.DataFrame] = []
    episodes: list[pd.DataFrame] = []
    finals: list[pd.DataFrame] = []
    for run in runs:
        tags = {"method": run.method, "seed": run.seed, "status": run.status, "trial": run.trial}
        summaries.append(pd.read_csv(os.path.join(run.folder, "task_eval.csv")).assign(**tags))
        for name, frames in (("task_eval_episodes.csv", episodes), ("task_eval_final.csv", finals)):
            path = os.path.join(run.folder, name)
            if os.path.exists(path) and os.path.getsize(path) > 0:
                # an episode's reset seed becomes reset_seed: "seed" is the run's training seed
                frames.append(pd.read_csv(path).rename(columns={"seed": "reset_seed"}).assign(**tags))

    def frame(frames: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=[*TAGS, *columns])

    return frame(summaries, ["timesteps"]), frame(episodes, ["timesteps", "kind"]), frame(finals, ["timesteps"])


def load_protocol(runs: list[Run]) -> tuple[str, dict[str, Any]]:
    """The protocol of a sweep's runs: the run settings their specs record (a registration's), else ``cpu``'s.

    :param runs: the runs.
    :return: ``(name, protocol)``: what the report needs of it (description, seeds, evaluation episodes,
        env id and kwargs); the seeds are those of the complete runs.
    """
    registered = next((r.record.spec for r in runs if r.record is not None), None)
    if registered is None or registered.registration is None:
        return "cpu", PROTOCOLS["cpu"]
    seeds = sorted({r.seed for r in runs if r.record is not None})
    return registered.protocol, {
        "description": f"the run settings of registration `{registered.registration.path}` "
        f"(commit {registered.registration.commit[:12]})",
        "env_id": registered.env_id,
        "seeds": seeds,
        "n_timesteps": registered.n_timesteps,
        "n_eval_episodes": registered.evaluation.n_eval_episodes,
        "env_kwargs": registered.env_kwargs,
    }


def env_kwargs_of(runs: list[Run], protocol: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs the runs were trained and evaluated with (from their specs, else the protocol's).

    :param runs: the runs.
    :param protocol: the sweep's protocol.
    :return: the kwargs, with JSON's lists turned back into the tuples the runs had.
    """
    spec = next((r.spec for r in runs if r.spec), {})
    kwargs = dict(spec["env_kwargs"]) if "env_kwargs" in spec else dict(protocol["env_kwargs"])
    return {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}


def env_id_of(runs: list[Run], protocol: dict[str, Any]) -> str:
    """The env id the runs were trained and evaluated on (from their specs, else the protocol's).

    The report re-runs policies on the runs' landscapes; on ``ExcavationOrder-v0`` those come from the
    id's registered kwargs (its pile), which :func:`env_kwargs_of` does not hold.

    :param runs: the runs.
    :param protocol: the sweep's protocol.
    :return: the Gymnasium id, e.g. ``"Excavation-v0"``.
    """
    return str(next((r.spec["env_id"] for r in runs if r.spec.get("env_id")), protocol.get("env_id", "Excavation-v0")))
