"""Registrations: a comparison's plan, committed before its first run, that the sweep enforces (issue #24).

A registration is a YAML file under ``registrations/`` (schema below), loaded into a :class:`Registration`.
It fixes, before any run: the hypotheses, the methods and their settings, the levels (versioned Gymnasium
ids), the seeds and the run length (``run``, the protocol settings), the metrics and the reading rule,
and the compute plan. The trial set it defines is methods x levels x seeds (:meth:`Registration.trials`).
The sweep (:mod:`sb3_qtopt.experiments.sweep`) refuses to enqueue unless the file is committed in git and
unmodified in the working tree (:func:`committed_file`), and records the file's commit in every trial's
spec (:class:`~sb3_qtopt.experiments.trial.RegistrationRef`); the report prints it.

A registration may also define a **tuning phase**: per method, the same number of settings (hyperparameter
overrides), each run on the tuning seeds (disjoint from the evaluation seeds) at the tuning levels, and a
mechanical selection rule. ``python -m sb3_qtopt.experiments.registration select REGISTRATION RESULTS``
applies the rule to the complete tuning runs of the tuning phase's dataset (``results/<name>-tuning``) and
writes ``<registration>.selected.yml``; the evaluation phase of a tuned registration refuses to start until
that file is committed too.

Schema (every key required unless marked optional)::

    name: h1_equal_critics              # the file's name (registrations/h1_equal_critics.yml) and the sweep's
    description: ...                    # optional
    hypotheses:                         # a list of {id, statement}
      - {id: H1, statement: "..."}
    methods:                            # name -> {algo, label (optional), hyperparams (plain data), levels (optional)}
      qtopt_maxmin_cat: {algo: qtopt, label: "Qt-Opt + maxmin + CAT", hyperparams: {policy_kwargs: {action_selection: maxmin}}}
      td3: {algo: td3, hyperparams: {}, levels: [Excavation-v0]}   # a method run on some of the levels only
    levels: [Excavation-v0]             # registered Gymnasium ids
    seeds: [0, 1, 2, 3, 4]
    run:                                # the protocol settings of every trial
      n_timesteps: 37500
      eval_freq: 2500
      n_eval_episodes: 10
      n_q_states: 20                    # optional (default 0)
      final_n_eval_episodes: 100        # optional
      env_kwargs: {image_size: [36, 44]}          # optional
      hyperparams: {batch_size: 64}               # optional, every method
      algo_hyperparams: {qtopt: {exploration_fraction: 0.4}}   # optional, per algorithm
      num_threads: 1                    # optional
      checkpoint_freq: 2500             # optional
      final_eval_seed: 3000000          # optional: first landscape seed of the final evaluation
    metrics: [final_task_progress, final_success_rate]
    reading_rule: "..."                 # how the results are read, in words
    compute_plan: "..."                 # the runs' cost and the machines, in words
    tuning:                             # optional
      seeds: [100, 101]
      levels: [Excavation-v0]           # optional (default: the first level)
      settings:                         # method -> a list of overrides; the same length for every method
        qtopt_maxmin_cat: [{exploration_fraction: 0.1}, {exploration_fraction: 0.4}]
      selection_rule: {metric: final_task_progress, aggregate: mean}
      final_eval_seed: 5000000          # optional: the tuning runs' final evaluation landscapes (keep them
                                        # apart from the evaluation phase's, so selection never sees its test set)

The selection rule picks, per method, the setting with the highest ``aggregate`` (``mean`` or ``median``)
of ``metric`` over its tuning runs (seeds x tuning levels); ties go to the setting listed first.
"""

from __future__ import annotations

import argparse
import difflib
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_qtopt.experiments import git
from sb3_qtopt.experiments.trial import RegistrationRef, RunLayout, TrialSpec, spec_from_protocol

#: The metrics a registration may name: columns of a run's record (see :func:`run_metrics`)
METRICS = (
    "last_return",
    "last_task_progress",
    "last_success_rate",
    "final_return",
    "final_task_progress",
    "final_success_rate",
    # Fig. 11's overestimation at the last evaluation: the Q estimate of the fixed initial states minus the
    # discounted return the policy obtained from them (needs run.n_q_states > 0)
    "last_q_gap",
)
KNOWN_ALGOS = ("qtopt", "td3", "sac", "ddpg", "tqc")
AGGREGATES = ("mean", "median")
_TOP_KEYS = ("name", "hypotheses", "methods", "levels", "seeds", "run", "metrics", "reading_rule", "compute_plan")
_OPTIONAL_TOP_KEYS = ("description", "tuning")
_RUN_REQUIRED = ("n_timesteps", "eval_freq", "n_eval_episodes")
_RUN_OPTIONAL = (
    "description", "n_q_states", "final_n_eval_episodes", "env_kwargs", "hyperparams", "algo_hyperparams",
    "num_threads", "checkpoint_freq", "final_eval_seed",
)  # fmt: skip


class RegistrationError(ValueError):
    """A registration file that cannot be used, with what is wrong and where."""


def _fail(path: str, where: str, message: str) -> RegistrationError:
    return RegistrationError(f"{path}: {where}: {message}")


def _check_keys(path: str, where: str, data: Any, required: tuple[str, ...], optional: tuple[str, ...]) -> None:
    if not isinstance(data, dict):
        raise _fail(path, where, f"must be a mapping, got {data!r}")
    for key in data:
        if key not in required + optional:
            close = difflib.get_close_matches(str(key), required + optional, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise _fail(path, where, f"unknown key {key!r}{hint}; allowed: {sorted(required + optional)}")
    missing = [key for key in required if key not in data]
    if missing:
        raise _fail(path, where, f"missing key(s) {missing}")


def _seeds(path: str, where: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list) or not value:
        raise _fail(path, where, f"must be a non-empty list of seeds, got {value!r}")
    for seed in value:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise _fail(path, where, f"seeds must be non-negative integers, got {seed!r}")
    if len(set(value)) != len(value):
        raise _fail(path, where, f"seeds must be distinct, got {value}")
    return tuple(value)


def _text(path: str, where: str, value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _fail(path, where, f"must be a non-empty text, got {value!r}")
    return value.strip()


def _plain_data(path: str, where: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _fail(path, where, f"must be a mapping of hyperparameters, got {value!r}")
    if isinstance(value.get("policy_kwargs"), str):
        raise _fail(
            path, f"{where}.policy_kwargs", f"must be a mapping (plain data), not the string {value['policy_kwargs']!r}"
        )
    return dict(value)


@dataclass(frozen=True)
class Hypothesis:
    id: str
    statement: str


@dataclass(frozen=True)
class Method:
    name: str
    algo: str
    label: str
    hyperparams: dict[str, Any]
    #: the levels this method runs on in the evaluation phase (None: all of the registration's levels)
    levels: tuple[str, ...] | None = None


@dataclass(frozen=True)
class SelectionRule:
    metric: str
    aggregate: str = "mean"

    def aggregate_of(self, values: Sequence[float]) -> float:
        """The rule's aggregate (mean or median) of one setting's scores."""
        return float(np.mean(values) if self.aggregate == "mean" else np.median(values))

    def select(self, scores: dict[int, list[float]]) -> int:
        """The setting index with the highest aggregate score; ties go to the smallest index."""
        values = {index: self.aggregate_of(values) for index, values in sorted(scores.items())}
        best = max(values.values())
        return next(index for index, value in values.items() if value == best)


@dataclass(frozen=True)
class Tuning:
    seeds: tuple[int, ...]
    levels: tuple[str, ...]
    settings: dict[str, list[dict[str, Any]]]
    selection_rule: SelectionRule
    final_eval_seed: int | None = None


@dataclass(frozen=True)
class Registration:
    """A loaded, validated registration file (see the module docstring for the schema)."""

    path: str
    name: str
    hypotheses: tuple[Hypothesis, ...]
    methods: dict[str, Method]
    levels: tuple[str, ...]
    seeds: tuple[int, ...]
    run: dict[str, Any]
    metrics: tuple[str, ...]
    reading_rule: str
    compute_plan: str
    description: str = ""
    tuning: Tuning | None = None
    _ref: list[RegistrationRef] = field(default_factory=list, compare=False, repr=False)

    @property
    def selection_path(self) -> str:
        """Where ``select`` writes the selected settings: ``<registration>.selected.yml``."""
        root, _ = os.path.splitext(self.path)
        return f"{root}.selected.yml"

    def reference(self) -> RegistrationRef:
        """The registration's commit, once the file is committed and unmodified (:func:`committed_file`)."""
        if not self._ref:
            _, relative, commit = committed_file(self.path)
            self._ref.append(RegistrationRef(self.name, relative, commit))
        return self._ref[0]

    def check_yaml_unchanged(self) -> None:
        """Refuse if this package's RL Zoo YAML entries that the trials start from (``hyperparams/<algo>.yml``, the
        entries of the registration's levels) differ from those at the registration's commit: the settings a
        method inherits from them are part of what was registered.

        :raises RegistrationError: naming the algorithm and level whose entry changed.
        """
        import yaml

        from sb3_qtopt.zoo import config_for

        root, _, commit = committed_file(self.path)
        levels = set(self.levels) | set(self.tuning.levels if self.tuning else ())
        for algo in sorted({method.algo for method in self.methods.values()}):
            for level in sorted(levels):
                path = config_for(algo, level)
                if path is None:
                    continue
                # the registration's repository keeps the YAML at hyperparams/ (installed, it is inside the package)
                relative = f"hyperparams/{algo}.yml"
                old = git.show(root, commit, relative)
                if old is None:
                    continue  # a repository without the package's YAML (the tests' own): nothing to compare
                with open(path) as file:
                    now = (yaml.safe_load(file) or {}).get(level)
                then = (yaml.safe_load(old) or {}).get(level)
                if now != then:
                    raise RegistrationError(
                        f"{relative}'s entry for {level} differs from the one at the registration's commit {commit[:10]}: "
                        f"the {algo} trials of {self.name} would inherit settings that were not registered"
                    )

    def trials(self, phase: str = "evaluation", selected: dict[str, dict[str, Any]] | None = None) -> list[TrialSpec]:
        """The trial set of a phase, seed-major (a sweep stopped early has every method at the first seeds).

        :param phase: ``"evaluation"`` (methods x levels x seeds) or ``"tuning"`` (methods x settings x tuning
            levels x tuning seeds).
        :param selected: evaluation of a tuned registration: method -> the selected setting's overrides
            (:func:`load_selection`).
        """
        methods = {name: {"algo": m.algo, "hyperparams": m.hyperparams} for name, m in self.methods.items()}
        ref = self.reference()
        if phase == "tuning":
            return self._tuning_trials(methods, ref)
        if phase != "evaluation":
            raise RegistrationError(f"phase must be 'evaluation' or 'tuning', got {phase!r}")
        if self.tuning is not None:
            if selected is None:
                raise RegistrationError(
                    f"{self.path} has a tuning phase: run it, then `python -m sb3_qtopt.experiments.registration "
                    f"select {self.path} results/{self.name}-tuning` and commit {self.selection_path} before the evaluation"
                )
            missing = sorted(set(self.methods) - set(selected))
            if missing:
                raise RegistrationError(f"{self.selection_path} selects no setting for {missing}")
        specs = []
        for seed in self.seeds:
            for level in self.levels:
                for name, method in self.methods.items():
                    if method.levels is None or level in method.levels:
                        specs.append(self._spec(name, seed, level, methods, ref, (selected or {}).get(name)))
        return specs

    def _tuning_trials(self, methods: dict[str, Any], ref: RegistrationRef) -> list[TrialSpec]:
        if self.tuning is None:
            raise RegistrationError(f"{self.path}: has no tuning section, so no tuning phase")
        run = self.run
        if self.tuning.final_eval_seed is not None:
            run = {**self.run, "final_eval_seed": self.tuning.final_eval_seed}
        specs = []
        for seed in self.tuning.seeds:
            for level in self.tuning.levels:
                for name, settings in self.tuning.settings.items():
                    for index, overrides in enumerate(settings):
                        specs.append(
                            self._spec(name, seed, level, methods, ref, overrides, run, phase="tuning", setting=index)
                        )
        return specs

    def _spec(
        self,
        name: str,
        seed: int,
        level: str,
        methods: dict[str, Any],
        ref: RegistrationRef,
        overrides: dict[str, Any] | None = None,
        run: dict[str, Any] | None = None,
        **fields: Any,
    ) -> TrialSpec:
        return spec_from_protocol(
            name, seed, self.name, methods=methods, protocol=self.run if run is None else run, overrides=overrides,
            env_id=level, registration=ref, **fields,
        )  # fmt: skip


def _method(path: str, name: str, data: Any, levels: tuple[str, ...]) -> Method:
    where = f"methods.{name}"
    _check_keys(path, where, data, ("algo", "hyperparams"), ("label", "levels"))
    if data["algo"] not in KNOWN_ALGOS:
        raise _fail(path, f"{where}.algo", f"unknown algorithm {data['algo']!r}; choose from {list(KNOWN_ALGOS)}")
    method_levels = None
    if "levels" in data:
        method_levels = _levels(path, f"{where}.levels", data["levels"])
        outside = [level for level in method_levels if level not in levels]
        if outside:
            raise _fail(path, f"{where}.levels", f"{outside} are not among the registration's levels {list(levels)}")
    return Method(
        name,
        data["algo"],
        str(data.get("label", name)),
        _plain_data(path, f"{where}.hyperparams", data["hyperparams"]),
        method_levels,
    )


def _levels(path: str, where: str, value: Any) -> tuple[str, ...]:
    import gymnasium as gym

    import excavation_env  # noqa: F401  (registers the levels)

    if not isinstance(value, list) or not value:
        raise _fail(path, where, f"must be a non-empty list of Gymnasium ids, got {value!r}")
    for level in value:
        if not isinstance(level, str) or level not in gym.registry:
            known = sorted(k for k in gym.registry if k.startswith("Excavation"))
            raise _fail(path, where, f"{level!r} is not a registered Gymnasium id; registered levels: {known}")
    if len(set(value)) != len(value):
        raise _fail(path, where, f"levels must be distinct, got {value}")
    return tuple(value)


def _run(path: str, data: Any) -> dict[str, Any]:
    _check_keys(path, "run", data, _RUN_REQUIRED, _RUN_OPTIONAL)
    for key in (
        "n_timesteps", "eval_freq", "n_eval_episodes", "n_q_states", "final_n_eval_episodes", "checkpoint_freq",
        "final_eval_seed",
    ):  # fmt: skip
        value = data.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise _fail(path, f"run.{key}", f"must be a non-negative integer, got {value!r}")
    if data["n_timesteps"] < 1 or data["eval_freq"] < 1 or data["n_eval_episodes"] < 1:
        raise _fail(path, "run", "n_timesteps, eval_freq and n_eval_episodes must be >= 1")
    for key in ("env_kwargs", "hyperparams"):
        _plain_data(path, f"run.{key}", data.get(key, {}))
    algo = data.get("algo_hyperparams", {})
    if not isinstance(algo, dict):
        raise _fail(path, "run.algo_hyperparams", f"must map an algorithm to hyperparameters, got {algo!r}")
    for name, values in algo.items():
        _plain_data(path, f"run.algo_hyperparams.{name}", values)
    return {"n_q_states": 0, "env_kwargs": {}, "hyperparams": {}, "num_threads": -1, **data}


def _tuning(path: str, data: Any, methods: dict[str, Method], seeds: tuple[int, ...], levels: tuple[str, ...]) -> Tuning:
    _check_keys(path, "tuning", data, ("seeds", "settings", "selection_rule"), ("levels", "final_eval_seed"))
    tuning_seeds = _seeds(path, "tuning.seeds", data["seeds"])
    shared = sorted(set(tuning_seeds) & set(seeds))
    if shared:
        raise _fail(path, "tuning.seeds", f"must be disjoint from the evaluation seeds; both have {shared}")
    tuning_levels = _levels(path, "tuning.levels", data["levels"]) if "levels" in data else levels[:1]
    settings = data["settings"]
    if not isinstance(settings, dict):
        raise _fail(path, "tuning.settings", f"must map every method to a list of settings, got {settings!r}")
    unknown = sorted(set(settings) - set(methods))
    if unknown:
        raise _fail(path, "tuning.settings", f"unknown method(s) {unknown}; the methods are {sorted(methods)}")
    untuned = sorted(set(methods) - set(settings))
    if untuned:
        raise _fail(path, "tuning.settings", f"every method gets the same tuning budget; no settings for {untuned}")
    for name, values in settings.items():
        if not isinstance(values, list) or not values:
            raise _fail(path, f"tuning.settings.{name}", f"must be a non-empty list of overrides, got {values!r}")
        for index, value in enumerate(values):
            _plain_data(path, f"tuning.settings.{name}[{index}]", value)
    sizes = {name: len(values) for name, values in settings.items()}
    if len(set(sizes.values())) > 1:
        raise _fail(path, "tuning.settings", f"every method gets the same number of settings, got {sizes}")
    rule = data["selection_rule"]
    _check_keys(path, "tuning.selection_rule", rule, ("metric",), ("aggregate",))
    if rule["metric"] not in METRICS:
        raise _fail(path, "tuning.selection_rule.metric", f"unknown metric {rule['metric']!r}; choose from {list(METRICS)}")
    if rule.get("aggregate", "mean") not in AGGREGATES:
        raise _fail(path, "tuning.selection_rule.aggregate", f"choose from {list(AGGREGATES)}, got {rule['aggregate']!r}")
    final_eval_seed = data.get("final_eval_seed")
    if final_eval_seed is not None and (
        isinstance(final_eval_seed, bool) or not isinstance(final_eval_seed, int) or final_eval_seed < 0
    ):
        raise _fail(path, "tuning.final_eval_seed", f"must be a non-negative integer, got {final_eval_seed!r}")
    return Tuning(
        tuning_seeds, tuning_levels, {k: list(v) for k, v in settings.items()}, SelectionRule(**rule), final_eval_seed
    )


def load_registration(path: str) -> Registration:
    """Load and validate a registration file; every problem is a :class:`RegistrationError` naming key and value."""
    import yaml

    if not os.path.isfile(path):
        raise RegistrationError(f"Registration file {path!r} not found")
    with open(path) as file:
        data = yaml.safe_load(file)
    _check_keys(path, "top level", data, _TOP_KEYS, _OPTIONAL_TOP_KEYS)
    name = _text(path, "name", data["name"])
    if not all(c.isalnum() or c in "_-." for c in name):
        raise _fail(path, "name", f"use letters, digits, '_', '-' and '.' only (it names folders), got {name!r}")
    stem = os.path.splitext(os.path.basename(path))[0]
    if name != stem:  # registrations/<name>.yml -> logs/sweeps/<name>, results/<name>
        raise _fail(path, "name", f"must be the file's name, {stem!r}, got {name!r}")
    hypotheses = data["hypotheses"]
    if not isinstance(hypotheses, list) or not hypotheses:
        raise _fail(path, "hypotheses", f"must be a non-empty list of {{id, statement}}, got {hypotheses!r}")
    parsed_hypotheses = []
    for index, hypothesis in enumerate(hypotheses):
        _check_keys(path, f"hypotheses[{index}]", hypothesis, ("id", "statement"), ())
        parsed_hypotheses.append(
            Hypothesis(str(hypothesis["id"]), _text(path, f"hypotheses[{index}].statement", hypothesis["statement"]))
        )
    if not isinstance(data["methods"], dict) or not data["methods"]:
        raise _fail(path, "methods", f"must be a non-empty mapping of methods, got {data['methods']!r}")
    levels = _levels(path, "levels", data["levels"])
    methods = {str(name): _method(path, str(name), value, levels) for name, value in data["methods"].items()}
    seeds = _seeds(path, "seeds", data["seeds"])
    metrics = data["metrics"]
    if not isinstance(metrics, list) or not metrics:
        raise _fail(path, "metrics", f"must be a non-empty list, got {metrics!r}")
    for metric in metrics:
        if metric not in METRICS:
            raise _fail(path, "metrics", f"unknown metric {metric!r}; choose from {list(METRICS)}")
    registration = Registration(
        path=os.path.abspath(path),
        name=name,
        hypotheses=tuple(parsed_hypotheses),
        methods=methods,
        levels=levels,
        seeds=seeds,
        run=_run(path, data["run"]),
        metrics=tuple(metrics),
        reading_rule=_text(path, "reading_rule", data["reading_rule"]),
        compute_plan=_text(path, "compute_plan", data["compute_plan"]),
        description=str(data.get("description", "")),
        tuning=_tuning(path, data["tuning"], methods, seeds, levels) if "tuning" in data else None,
    )
    _check_final_landscapes(registration)
    return registration


def _check_final_landscapes(registration: Registration) -> None:
    """A tuning phase with its own final-evaluation landscapes must not share any with the evaluation phase."""
    from sb3_qtopt.experiments.callbacks import FINAL_EVAL_SEED

    tuning = registration.tuning
    if tuning is None or tuning.final_eval_seed is None:
        return
    n = int(registration.run.get("final_n_eval_episodes", 0))
    start = int(registration.run.get("final_eval_seed") or FINAL_EVAL_SEED)
    if n and tuning.final_eval_seed < start + n and start < tuning.final_eval_seed + n:
        raise _fail(
            registration.path,
            "tuning.final_eval_seed",
            f"the tuning landscapes {tuning.final_eval_seed}..{tuning.final_eval_seed + n - 1} overlap the evaluation's "
            f"{start}..{start + n - 1}",
        )


# ----------------------------------------------------------------------------------------------- git
def committed_file(path: str) -> tuple[str, str, str]:
    """``(repository root, path relative to it, commit)`` of a file that is committed and unmodified.

    :raises RegistrationError: the file is not in a git repository, not tracked, or differs from its last
        commit (in the index or the working tree): a sweep must not start on a plan that is not on record.
    """
    status = git.file_status(path)
    if status is None:
        where = os.path.abspath(path)
        raise RegistrationError(f"{where} is not in a git repository: commit the registration before the sweep")
    relative = status.relative
    if not status.tracked:
        raise RegistrationError(f"{relative} is not committed: `git add {relative} && git commit` before the sweep")
    if status.changes:
        raise RegistrationError(
            f"{relative} differs from its last commit ({status.changes}): commit the change (a new registration "
            "commit) or restore the file before the sweep"
        )
    if not status.commit:
        raise RegistrationError(f"{relative} is staged but not committed: commit it before the sweep")
    return status.root, relative, status.commit


# ---------------------------------------------------------------------------------------------- selection
def _metrics(last: Any, final: Any | None) -> dict[str, float]:
    """The :data:`METRICS` from a run's last periodic evaluation row and its final evaluation row (or None)."""
    columns = {"return": "mean_return", "task_progress": "mean_task_progress", "success_rate": "success_rate"}
    metrics = {f"last_{key}": float(last[column]) for key, column in columns.items()}
    if {"q_estimate", "q_states_discounted_return"} <= set(last.index) and np.isfinite(float(last["q_estimate"])):
        metrics["last_q_gap"] = float(last["q_estimate"]) - float(last["q_states_discounted_return"])
    if final is not None:
        metrics.update({f"final_{key}": float(final[column]) for key, column in columns.items()})
    return metrics


def run_metrics(layout: RunLayout) -> dict[str, float]:
    """The :data:`METRICS` of one complete run, from its finishing attempt's evaluation CSVs."""
    import pandas as pd

    record = layout.read_record()
    if record is None:
        raise RegistrationError(f"{layout.folder} is not a complete run (no run.json)")
    attempt = layout.attempt_dir(record.trial)
    csv = layout.eval_csv(attempt)
    if csv is None:
        raise RegistrationError(f"{attempt} has no task_eval.csv")
    final_csv = os.path.join(os.path.dirname(csv), "task_eval_final.csv")
    final = None
    if os.path.exists(final_csv) and os.path.getsize(final_csv) > 0:
        final = pd.read_csv(final_csv).iloc[-1]
    return _metrics(pd.read_csv(csv).iloc[-1], final)


def dataset_metrics(folder: str) -> dict[str, dict[str, float]]:
    """The :data:`METRICS` of every complete run of a dataset (:mod:`sb3_qtopt.experiments.dataset`), by
    ``run_id``: the same rows :func:`run_metrics` reads in the run's folder, as the dataset keeps them.

    :raises RegistrationError: ``folder`` is not a dataset, or a complete run has no periodic evaluation.
    """
    from sb3_qtopt.experiments import dataset

    try:
        data = dataset.load(folder)
    except ValueError as error:
        raise RegistrationError(str(error)) from None
    metrics = {}
    for run_id in dataset.complete_runs(folder).run_id:
        rows = data.evaluations[data.evaluations.run_id == run_id]
        periodic, final = rows[rows.kind == "periodic"], rows[rows.kind == "final"]
        if not len(periodic):
            raise RegistrationError(f"{folder}: the complete run {run_id} has no periodic evaluation")
        metrics[run_id] = _metrics(periodic.iloc[-1], final.iloc[-1] if len(final) else None)
    return metrics


def select(registration: Registration, results: str) -> dict[str, Any]:
    """Apply the registered selection rule to the complete tuning runs of the dataset ``results``.

    The selection reads the tuning phase's committed dataset (``results/<name>-tuning``), not its sweep folder:
    a sweep continued on another machine lacks the folders of the runs completed before (their rows live only
    in the dataset, which the sweep's export keeps).

    :return: the content of the selection file: the dataset it read, per method the selected setting's index,
        its overrides and every setting's scores.
    :raises RegistrationError: no tuning section, ``results`` not a dataset, a tuning run missing or
        incomplete, or the rule's metric missing from a run (e.g. a final metric without a final evaluation).
    """
    if registration.tuning is None:
        raise RegistrationError(f"{registration.path} has no tuning section")
    rule = registration.tuning.selection_rule
    if not os.path.exists(os.path.join(results, "runs.csv")) and os.path.isdir(os.path.join(results, "runs")):
        raise RegistrationError(
            f"{results} is a sweep folder: the selection reads its dataset; export it first "
            f"(python -m sb3_qtopt.experiments.dataset export {results} results/{registration.name}-tuning) "
            f"and pass results/{registration.name}-tuning"
        )
    complete = dataset_metrics(results)
    scores: dict[str, dict[int, list[float]]] = {}
    missing = []
    for spec in registration.trials("tuning"):
        if spec.run_id not in complete:
            missing.append(spec.run_id)
            continue
        metrics = complete[spec.run_id]
        if rule.metric not in metrics:
            raise RegistrationError(f"{results}: {spec.run_id} has no {rule.metric!r} (has {sorted(metrics)})")
        assert spec.setting is not None
        scores.setdefault(spec.method, {}).setdefault(spec.setting, []).append(metrics[rule.metric])
    if missing:
        raise RegistrationError(f"{len(missing)} tuning run(s) are not complete in {results}: {missing[:5]}...")
    selected = {}
    for method, by_setting in scores.items():
        index = rule.select(by_setting)
        selected[method] = {
            "setting": index,
            "hyperparams": registration.tuning.settings[method][index],
            "scores": {int(k): [float(v) for v in values] for k, values in sorted(by_setting.items())},
        }
    ref = registration.reference()
    return {
        "registration": ref.name,
        "registration_commit": ref.commit,
        "dataset": results,
        "rule": {"metric": rule.metric, "aggregate": rule.aggregate},
        "selected": selected,
    }


def load_selection(registration: Registration) -> tuple[dict[str, dict[str, Any]], str]:
    """The selected settings of a tuned registration, once their file is committed; and that file's commit.

    :raises RegistrationError: the file is missing, uncommitted or modified, or was made for another
        commit of the registration.
    """
    import yaml

    path = registration.selection_path
    if not os.path.exists(path):
        raise RegistrationError(
            f"{path} not found: the evaluation trials of a tuned registration need its selection; after the tuning "
            f"phase, run `python -m sb3_qtopt.experiments.registration select {registration.path} "
            f"results/{registration.name}-tuning` (the tuning phase's dataset) and commit its output"
        )
    _, _, commit = committed_file(path)
    with open(path) as file:
        data = yaml.safe_load(file)
    if data.get("registration_commit") != registration.reference().commit:
        raise RegistrationError(
            f"{path} was selected under registration commit {data.get('registration_commit')}, but the "
            f"registration is now at {registration.reference().commit}: run the selection again"
        )
    return {name: dict(entry["hyperparams"]) for name, entry in data["selected"].items()}, commit


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.registration", description=__doc__.split("\n\n")[0])
    commands = parser.add_subparsers(dest="command", required=True)
    check = commands.add_parser("check", help="validate a registration and list its trials")
    check.add_argument("registration")
    check.add_argument("--phase", choices=["evaluation", "tuning"], default="evaluation")
    chooser = commands.add_parser(
        "select", help="apply the selection rule to the tuning runs; write <registration>.selected.yml"
    )
    chooser.add_argument("registration")
    chooser.add_argument("results", help="the tuning phase's dataset (results/<name>-tuning)")
    args = parser.parse_args(argv)
    try:
        return _command(args)
    except RegistrationError as error:  # a plan or selection that is not ready: its message says what to do
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2


def _command(args: argparse.Namespace) -> int:
    registration = load_registration(args.registration)
    if args.command == "check":
        selected = load_selection(registration)[0] if args.phase == "evaluation" and registration.tuning else None
        trials = registration.trials(args.phase, selected)
        print(f"{registration.name} (commit {registration.reference().commit}): {len(trials)} {args.phase} trial(s)")
        for spec in trials:
            print(f"  {spec.run_id}")
        return 0
    import yaml

    content = select(registration, args.results)
    with open(registration.selection_path, "w") as file:
        yaml.safe_dump(content, file, sort_keys=False)
    for method, entry in content["selected"].items():
        print(f"{method}: setting {entry['setting']} {entry['hyperparams']}")
    print(f"Wrote {registration.selection_path}: commit it before the evaluation sweep")
    return 0


if __name__ == "__main__":
    sys.exit(main())
