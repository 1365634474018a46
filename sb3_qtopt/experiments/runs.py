"""Find the runs of a sweep and load their evaluation CSVs (the loading part of the report, issue #11).

A sweep (:mod:`sb3_qtopt.experiments.sweep`) writes ``<sweep_dir>/runs/<method>/seed<k>/trial<N>/``, the
RL Zoo log folder of one attempt at (method, seed). A run is *complete* when ``complete.json`` exists
next to the attempts: it names the attempt that finished, and only that attempt's CSV files are read.
Attempts that were killed and resumed from a checkpoint (:mod:`sb3_qtopt.experiments.checkpoint`) leave
earlier ``trial<N>/`` folders with partial CSVs; they are ignored, because the resumed attempt's CSVs
hold every row (the checkpoint carries the rows written until then). Without ``complete.json`` the run
is *partial* (running, or killed and waiting for its retry): its newest attempt with evaluation rows is
read.

Each attempt folder holds the CSVs of :class:`~sb3_qtopt.experiments.callbacks.TaskEvalCallback`:
``task_eval.csv`` (one row per evaluation), ``task_eval_episodes.csv`` (one row per episode: kinds
``eval``, ``q_state`` and ``final``) and, with a final evaluation, ``task_eval_final.csv``.
"""

from __future__ import annotations

import ast
import glob
import json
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
    :param spec: the trial's specification, as stored in ``complete.json``.
    :param machine: the CPU that finished the run (:func:`sb3_qtopt.experiments.trial.machine_info`), where
        ``complete.json`` records it.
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


def _registered_runs(sweep_dir: str) -> list[Run]:
    """The runs of a registered sweep: ``run.json`` where complete, else the newest attempt with rows."""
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


def discover_runs(sweep_dir: str) -> list[Run]:
    """Complete and partial runs under ``<sweep_dir>/runs``.

    :param sweep_dir: the sweep folder.
    :return: one :class:`Run` per (method, seed) that has evaluation rows, sorted by method and seed.
    """
    registered = _registered_runs(sweep_dir)
    if registered:
        return registered
    runs = []
    for seed_dir in sorted(glob.glob(os.path.join(sweep_dir, "runs", "*", "seed*"))):
        method = os.path.basename(os.path.dirname(seed_dir))
        seed = int(os.path.basename(seed_dir)[len("seed") :])
        marker_path = os.path.join(seed_dir, "complete.json")
        if os.path.exists(marker_path):
            with open(marker_path) as file:
                marker = json.load(file)
            # only the attempt that finished: earlier (killed) attempts hold partial copies of its rows
            csvs = glob.glob(os.path.join(seed_dir, marker["run_dir"], "**", "task_eval.csv"), recursive=True)
            if csvs:
                runs.append(
                    Run(
                        method,
                        seed,
                        "complete",
                        int(marker["trial_number"]),
                        os.path.dirname(csvs[0]),
                        float(marker["wall_time_s"]),
                        marker.get("spec", {}),
                        marker.get("machine", {}),  # recorded since 2026-12-17
                    )
                )
                continue
        # No finished attempt: the newest attempt with evaluation rows, if any.
        for attempt in sorted(glob.glob(os.path.join(seed_dir, "trial*")), key=_trial_number, reverse=True):
            csvs = glob.glob(os.path.join(attempt, "**", "task_eval.csv"), recursive=True)
            if csvs and os.path.getsize(csvs[0]) > 0:
                runs.append(Run(method, seed, "partial", _trial_number(attempt), os.path.dirname(csvs[0])))
                break
    return runs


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


def load_protocol(sweep_dir: str, runs: list[Run], name: str | None = None) -> tuple[str, dict[str, Any]]:
    """The protocol of a sweep: the definition it was enqueued with (``protocol_<name>.json``), else today's.

    :param sweep_dir: the sweep folder.
    :param runs: its runs (their specs name the protocol).
    :param name: the protocol name; None: the one the complete runs name, else the sweep's stored one, else ``cpu``.
    :return: ``(name, protocol)``.
    """
    registered = next((r.record.spec for r in runs if r.record is not None), None)
    if registered is not None and registered.registration is not None:
        # a registered sweep's protocol is its registration's run settings, recorded in every spec
        seeds = sorted({r.seed for r in runs if r.record is not None})
        return registered.protocol, {
            "description": f"the run settings of registration `{registered.registration.path}` "
            f"(commit {registered.registration.commit[:12]})",
            "env_id": registered.env_id,
            "seeds": seeds,
            "n_eval_episodes": registered.evaluation.n_eval_episodes,
            "env_kwargs": registered.env_kwargs,
        }
    stored = sorted(glob.glob(os.path.join(sweep_dir, "protocol_*.json")))
    default_name = os.path.basename(stored[0])[len("protocol_") : -len(".json")] if stored else "cpu"
    name = name or next((str(r.spec["protocol"]) for r in runs if r.spec.get("protocol")), default_name)
    path = os.path.join(sweep_dir, f"protocol_{name}.json")
    if os.path.exists(path):  # the definition the sweep was enqueued with, not today's
        with open(path) as file:
            return name, json.load(file)
    return name, PROTOCOLS.get(name, PROTOCOLS["cpu"])


def env_kwargs_of(runs: list[Run], protocol: dict[str, Any]) -> dict[str, Any]:
    """The env kwargs the runs were trained and evaluated with (from their specs, else the protocol's).

    :param runs: the runs.
    :param protocol: the sweep's protocol.
    :return: the kwargs, with JSON's lists turned back into the tuples the runs had.
    """
    registered = next((r.record.spec for r in runs if r.record is not None), None)
    if registered is not None:
        return {k: tuple(v) if isinstance(v, list) else v for k, v in registered.env_kwargs.items()}
    spec = next((r.spec for r in runs if r.spec), {})
    if "env_kwargs" in spec:  # a dataset's spec: plain data
        kwargs = dict(spec["env_kwargs"])
    elif "env_kwargs_repr" in spec:  # read from a sweep folder of the earlier sweeps
        kwargs = {k: ast.literal_eval(v) for k, v in spec["env_kwargs_repr"].items()}
    else:
        kwargs = dict(protocol["env_kwargs"])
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
