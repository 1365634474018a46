"""The report of the registered comparison ``when_qtopt`` (issue #24): its reading rule, applied mechanically.

Usage::

    python -m sb3_qtopt.experiments.comparison results/when_qtopt --registration registrations/when_qtopt.yml \\
        --out docs/results_when_qtopt [--tuning-dataset results/when_qtopt-tuning] \\
        [--method-failure RUN_ID ...] [--write-docs]

From the evaluation phase's dataset (:mod:`~sb3_qtopt.experiments.dataset`) it computes exactly what the
registration's ``reading_rule`` (committed in a47b112) names, and nothing else:

- a run's score: ``final_task_progress`` x 100 (%, the final evaluation's mean over its 100 episodes), and
  ``final_success_rate`` (%) and ``last_q_gap`` (the Q estimate of the fixed initial states minus the
  discounted return obtained from them, at the periodic evaluation at the last step), with the Q estimate
  and the return reported separately too. A run the lead names with ``--method-failure`` (it failed
  because of the method, reproduced on a rerun) scores the random policy's task progress and success on its
  level (:data:`LEVELS_JSON`) and is listed; other failed runs are missing (rerun them);
- per (level, method) cell: IQM and mean over runs with 95 % percentile intervals from rliable's stratified
  bootstrap (:func:`~sb3_qtopt.experiments.stats.seed_level_table`);
- P(X > Y) with its interval (:func:`~sb3_qtopt.experiments.stats.probability_of_improvement`) and the
  three-way verdict of :func:`verdict` for every pair the rule names, per level, and over the levels as
  rliable's tasks for H3 and H4: 99.4 % intervals (:data:`WHICH_WHEN_CONFIDENCE`, 95 % Bonferroni-corrected
  over 8) for the 8 "which algorithm when" verdicts, 95 % for everything else;
- H1's three outcomes ("holds", "reversed", "not shown"); H4's "reduces" only with CAT's IQM gap >= 0 on
  every level;
- H2's slope of D_l = IQM(QtOpt X) - IQM(SAC) on the registered multimodal-state fractions, with the interval
  from resampling every (level, method) cell independently (rliable's ``StratifiedIndependentBootstrap``,
  :func:`~sb3_qtopt.experiments.stats.interval_of`); its verdict (:func:`slope_verdict`) also needs the 4
  leave-one-level-out slopes and the value-measure slope (points) on the interval's side; the slope over
  the three trench levels is reported beside it, without a verdict;
- the P rule's false-positive rate and power at 5 vs 5 runs, simulated (:func:`simulate_rule`);
- the default configuration the rule selects from H3's verdict.

It refuses (unless ``--allow-mixed``, with a loud warning) runs of several code versions or CPU types, and
runs whose code commit is not the tuning phase's (``--tuning-dataset``'s ``runs.csv``).

Every bootstrap uses numpy seed 0 and is seeded on its own, so a statistic does not depend on which other
statistics were computed before it, and the same dataset gives a byte-identical report. By the registered
stopping rule (:func:`stopping_rule`) the report reads only the seeds complete for every method and level,
saying k; until the sweep is declared stopped (``--stopped``: the compute is spent) a report with k < 5 is
an interim one, and ``--write-docs`` refuses it. A verdict needs at least :data:`MIN_RUNS` runs in every
cell of its statistic, else it reads :data:`TOO_FEW`: a departure from the registered rule (which reads
any k), merged after the registration and before any evaluation run; it withholds verdicts where k < 3,
or where method failures, which have no Q values, leave H4's cells with fewer runs.

A tuned registration's report also prints its tuning phase (:func:`read_tuning`: every tuning run's score and the
setting the rule selects, derived again from ``--tuning-dataset`` and checked against the committed selection
file), and refuses evaluation runs that did not run their method's selected setting (:func:`runs_off_selection`).

Writes ``README.md`` (the report), ``cells.csv``, ``pairs.csv``, ``slopes.csv``, ``hypotheses.csv`` (and
``tuning.csv``) and the
figure ``qtopt_minus_sac.png`` under ``--out``; with ``--write-docs`` it also replaces (or adds) the
generated block ``<!-- begin generated: when-qtopt -->`` ... ``<!-- end generated: when-qtopt -->`` of the
README and ``docs/results.md`` with the "which algorithm when" paragraph.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from sb3_qtopt.experiments import dataset, stats
from sb3_qtopt.experiments.registration import Registration, load_registration
from sb3_qtopt.experiments.report import comparison_provenance

#: the registered number of bootstrap resamples and their numpy seed
REPS, SEED = 10_000, 0
#: the rule's interval sizes: 95 % for H1-H4 (and the linking arms, success), 95 % Bonferroni-corrected over the 8
#: per-level "which algorithm when" verdicts (1 - 0.05 / 8 = 99.375 %, the rule's "99.4 %") for those
CONFIDENCE, WHICH_WHEN_CONFIDENCE = 0.95, 1.0 - 0.05 / 8
WHICH_WHEN = "which algorithm when"
#: the random policy's scores per level, for runs that failed because of the method (the rule's
#: benchmarks/results/levels.json, now at this path)
LEVELS_JSON = "benchmarks/env_studies/results/levels.json"
#: a statistic gets a verdict once every cell it uses has this many runs
MIN_RUNS = 3
TOO_FEW = "too few runs yet"
NO_DIFFERENCE = "no difference shown"
PROPOSED, MAXMIN, SAC, TD3, SAC_SHARED = "qtopt_maxmin_cat", "qtopt_maxmin", "sac", "td3", "sac_shared_cnn"
QTOPT_VARIANTS = (PROPOSED, MAXMIN)
METHODS_OF_RULE = (PROPOSED, MAXMIN, SAC, TD3, SAC_SHARED)
H1_LEVEL = "Excavation-v0"
#: H2's x, registered in the reading rule (benchmarks/results/levels.json: multimodal.fill.all.fraction)
ONE_STEP_FRACTION = {
    "Excavation-v0": 0.020,
    "ExcavationTrench80cm-v0": 0.150,
    "ExcavationTrench100cm-v0": 0.390,
    "ExcavationOrder-v1": 0.473,
}
#: the check's x (multimodal.value.all.fraction), same levels
VALUE_FRACTION = {
    "Excavation-v0": 0.10,
    "ExcavationTrench80cm-v0": 0.36,
    "ExcavationTrench100cm-v0": 0.26,
    "ExcavationOrder-v1": 0.56,
}
#: the trench levels (H2's slope over them only is reported, with no verdict)
TRENCH_LEVELS = ("ExcavationTrench80cm-v0", "ExcavationTrench100cm-v0", "ExcavationOrder-v1")
_AGGREGATES = ("iqm", "iqm_low", "iqm_high", "mean", "mean_low", "mean_high")
METRICS = {
    "final_task_progress": "task progress",
    "final_success_rate": "success rate",
    "last_q_gap": "Q gap",
    "last_q_estimate": "Q estimate",
    "last_q_return": "discounted return",
}
BLOCK = "when-qtopt"
FIGURE = "qtopt_minus_sac.png"


def direction(low: float, high: float) -> int:
    """The rule's reading of P(X > Y)'s interval: 1 (X ahead) if its lower end is above 0.5, -1 (Y ahead) if
    its upper end is below 0.5, else 0."""
    return 1 if low > 0.5 else -1 if high < 0.5 else 0


def verdict(low: float, high: float, x: str, y: str) -> str:
    """The rule's verdict on P(X > Y) in its three words: ``"X ahead of Y"``, ``"Y ahead of X"`` or
    :data:`NO_DIFFERENCE`."""
    return {1: f"{x} ahead of {y}", -1: f"{y} ahead of {x}", 0: NO_DIFFERENCE}[direction(low, high)]


def _reading(pair: dict[str, Any], ahead: str, behind: str) -> str:
    """A hypothesis's words for its pair's verdict (:data:`TOO_FEW` passes through)."""
    if pair["verdict"] == TOO_FEW:
        return TOO_FEW
    return {1: ahead, -1: behind, 0: NO_DIFFERENCE}[direction(pair["p_low"], pair["p_high"])]


NOT_ROBUST = "not shown (not robust)"


def slope_verdict(low: float, high: float, checks: Sequence[float] = ()) -> str:
    """H2's verdict: "supported" only if the slope's interval is above 0 and every point estimate of
    ``checks`` (the 4 leave-one-level-out slopes and the value-measure slope) is above 0; "contradicted"
    symmetrically; else "not shown", :data:`NOT_ROBUST` where the interval alone would have decided."""
    sign = 1 if low > 0 else -1 if high < 0 else 0
    if sign == 0:
        return "not shown"
    if all(sign * float(c) > 0 for c in checks):
        return "supported" if sign > 0 else "contradicted"
    return NOT_ROBUST


# rliable's P(X > Y) interval of one task (stats.probability_of_improvement: rliable's probability_of_improvement
# with its stratified bootstrap, each method's runs redrawn independently, percentile interval), hand-rolled in
# three steps and vectorised over the resamples for simulate_rule, because rliable's bootstrap calls the statistic
# once per resample in Python: 1.6-1.8 s per interval at 2,000 resamples against 1.7 ms per simulated dataset
# (its four intervals) here, so simulate_rule's 4,000 intervals would take about two hours through rliable
# (benchmarks/speed/rule_simulation_speed.py measures both, on a loaded 2-core machine).
# tests/test_experiments_comparison.py ties each step to rliable.
def resample_runs(x: np.ndarray, y: np.ndarray, rng: np.random.Generator, reps: int) -> tuple[np.ndarray, np.ndarray]:
    """``reps`` bootstrap resamples of one task's runs ``x`` and ``y`` (1-d), each method's runs drawn with
    replacement independently of the other's: ``(reps, n_x)`` and ``(reps, n_y)``."""
    return x[rng.integers(0, len(x), (reps, len(x)))], y[rng.integers(0, len(y), (reps, len(y)))]


def p_of_resamples(bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """rliable's ``probability_of_improvement`` of one task (a Mann-Whitney U over n_x n_y: P(X > Y) +
    P(X = Y) / 2 over all pairs of runs) of each resample: ``(reps, n_x)`` and ``(reps, n_y)`` runs in,
    ``(reps,)`` out."""
    greater = bx[:, :, None] > by[:, None, :]
    equal = bx[:, :, None] == by[:, None, :]
    return greater.mean(axis=(1, 2)) + 0.5 * equal.mean(axis=(1, 2))


def p_intervals(p: np.ndarray, confidences: Sequence[float]) -> list[tuple[float, float]]:
    """The percentile interval of each size in ``confidences`` of the resampled statistics ``p``."""
    ends = [np.percentile(p, [100 * (1 - c) / 2, 100 * (1 + c) / 2]) for c in confidences]
    return [(float(low), float(high)) for low, high in ends]


def simulate_rule(
    n_runs: int = 5, n_datasets: int = 1000, reps: int = 2000, seed: int = 0, effect: float = 1.0
) -> dict[str, float]:
    """The P rule at ``n_runs`` vs ``n_runs`` runs of normal scores, simulated: per interval size (95 % and
    99.4 %), the false-positive rate (either "ahead" verdict when there is no true difference) and the power
    (X ahead when X's mean is ``effect`` seed standard deviations higher), over ``n_datasets`` seeded datasets
    with ``reps`` bootstrap resamples each (rliable's interval, hand-rolled for speed: :func:`resample_runs`,
    :func:`p_of_resamples`, :func:`p_intervals`).

    Its precision: a rate r has a binomial standard error sqrt(r (1 - r) / n_datasets).
    """
    rng = np.random.default_rng(seed)
    levels = {"95": CONFIDENCE, "99.4": WHICH_WHEN_CONFIDENCE}
    hits = {f"{kind}_{name}": 0 for kind in ("false_positive", "power") for name in levels}
    for _ in range(n_datasets):
        for kind, shift in (("false_positive", 0.0), ("power", effect)):
            x, y = rng.normal(shift, 1.0, n_runs), rng.normal(0.0, 1.0, n_runs)
            intervals = p_intervals(p_of_resamples(*resample_runs(x, y, rng, reps)), list(levels.values()))
            for name, (low, high) in zip(levels, intervals, strict=True):
                sign = direction(low, high)
                hits[f"{kind}_{name}"] += sign != 0 if kind == "false_positive" else sign == 1
    result = {key: value / n_datasets for key, value in hits.items()}
    result.update(n_runs=n_runs, n_datasets=n_datasets, reps=reps, seed=seed, effect=effect)
    return result


def _iqm(scores: np.ndarray) -> float:
    from rliable import metrics

    return float(metrics.aggregate_iqm(scores))


def slope(d: Sequence[float], m: Sequence[float]) -> float:
    """The least-squares slope of ``d`` on ``m``."""
    m_arr, d_arr = np.asarray(m, dtype=float), np.asarray(d, dtype=float)
    centred = m_arr - m_arr.mean()
    return float(centred @ (d_arr - d_arr.mean()) / (centred @ centred))


# ----------------------------------------------------------------------------------------------- scores
def _levels_of(registration: Registration, method: str) -> tuple[str, ...]:
    """The levels a method runs on in the evaluation phase, in the registration's order."""
    levels = registration.methods[method].levels
    return tuple(level for level in registration.levels if levels is None or level in levels)


def random_policy_scores(path: str = LEVELS_JSON) -> dict[str, dict[str, float]]:
    """Per level, the random policy's ``final_task_progress`` and ``final_success_rate`` (%) in ``path``
    (benchmarks/env_studies/levels.py's result): what a run that failed because of the method scores."""
    with open(path) as file:
        levels = json.load(file)["levels"]
    return {
        level: {
            "final_task_progress": 100.0 * float(entry["summary"]["policies"]["random"]["mean_task_progress"]),
            "final_success_rate": 100.0 * float(entry["summary"]["policies"]["random"]["success_rate"]),
        }
        for level, entry in levels.items()
    }


def run_scores(
    data: dataset.Dataset,
    registration: Registration,
    method_failures: Sequence[str] = (),
    random_scores: dict[str, dict[str, float]] | None = None,
) -> tuple[pd.DataFrame, list[Any], list[str]]:
    """One row per complete evaluation-phase run of the registration: ``method``, ``level``, ``seed``,
    ``failed`` and the :data:`METRICS` (in %, except the Q values); the runs used (for their provenance); and
    notes on runs left out.

    :param method_failures: run ids of runs that failed because of the method (the lead's judgement, after a
        rerun): each scores the random policy's task progress and success on its level (``random_scores``,
        default :func:`random_policy_scores`), without Q values. Other failed runs are missing (rerun them).
    :raises ValueError: a run's final evaluation is not the registered one (its number of episodes, its step count,
        and its landscapes where the dataset has its episodes); a named method failure is not a failed run of
        the dataset's evaluation phase.
    """
    from sb3_qtopt.experiments.callbacks import FINAL_EVAL_SEED

    notes: list[str] = []
    first = int(registration.run.get("final_eval_seed") or FINAL_EVAL_SEED)
    episodes = data.episodes
    landscapes = pd.Series(dtype=object)
    if {"kind", "reset_seed", "run_id"} <= set(episodes.columns):
        final_episodes = episodes[episodes.kind == "final"]
        landscapes = final_episodes.groupby("run_id").reset_seed.apply(lambda seeds: sorted(int(s) for s in seeds))
    table = data.run_table
    n_final = int(registration.run.get("final_n_eval_episodes", 0))
    n_timesteps = int(registration.run["n_timesteps"])
    evaluations = data.evaluations
    rows, used = [], []
    skipped: dict[str, int] = {}
    failures = set(method_failures)
    unknown = sorted(failures - set(table.run_id))
    if unknown:
        raise ValueError(f"--method-failure: {unknown} not run(s) of this dataset")
    for run, (_, row) in zip(data.runs, table.iterrows(), strict=True):
        phase = json.loads(row.spec).get("phase", "evaluation") if row.spec else "evaluation"
        failed = row.run_id in failures
        if failed and row.status == "complete":
            raise ValueError(f"--method-failure {row.run_id}: the run is complete, it did not fail")
        why = (
            "not complete" if row.status != "complete" and not failed
            else "of another registration" if row.registration != registration.name
            else "of the tuning phase" if phase != "evaluation"
            else "of a method the registration lacks" if row.method not in registration.methods
            else "on a level the registration lacks" if row.env_id not in registration.levels
            else "on a level its method does not run" if row.env_id not in _levels_of(registration, row.method)
            else "of a seed the registration lacks" if int(row.seed) not in registration.seeds
            else ""
        )  # fmt: skip
        if why and failed:
            raise ValueError(f"--method-failure {row.run_id}: the run is {why}")
        if why:
            skipped[why] = skipped.get(why, 0) + 1
            continue
        if failed:
            if random_scores is None:
                random_scores = random_policy_scores()
            rows.append({"method": row.method, "level": row.env_id, "seed": int(row.seed), "failed": True,
                         **random_scores[row.env_id], "last_q_gap": np.nan, "last_q_estimate": np.nan,
                         "last_q_return": np.nan})  # fmt: skip
            notes.append(
                f"Run {row.run_id} failed because of the method: it scores the random policy's task progress "
                f"on {row.env_id}, {random_scores[row.env_id]['final_task_progress']:.1f} % ({LEVELS_JSON})."
            )
            continue
        mine = evaluations[evaluations.run_id == row.run_id]
        final = mine[mine.kind == "final"]
        if len(final) != 1:
            skipped["without one final evaluation"] = skipped.get("without one final evaluation", 0) + 1
            continue
        final_row = final.iloc[0]
        if n_final and int(final_row.n_episodes) != n_final:
            raise ValueError(
                f"Run {row.run_id}: its final evaluation has {int(final_row.n_episodes)} episodes, the registration {n_final}"
            )
        if int(float(final_row.timesteps)) != n_timesteps:
            raise ValueError(
                f"Run {row.run_id}: its final evaluation is at {int(float(final_row.timesteps))} steps, the registration's "
                f"run length is {n_timesteps}"
            )
        if row.run_id in landscapes.index and landscapes[row.run_id] != list(range(first, first + n_final)):
            raise ValueError(
                f"Run {row.run_id}: its final evaluation is not on the registered landscapes {first}..{first + n_final - 1}"
            )
        last = mine[(mine.kind == "periodic") & (mine.timesteps == n_timesteps)]
        q = float(last.q_estimate.iloc[0]) if len(last) else np.nan
        discounted = float(last.q_states_discounted_return.iloc[0]) if len(last) else np.nan
        rows.append(
            {
                "method": row.method,
                "level": row.env_id,
                "seed": int(row.seed),
                "failed": False,
                "final_task_progress": 100.0 * float(final_row.mean_task_progress),
                "final_success_rate": 100.0 * float(final_row.success_rate),
                "last_q_gap": q - discounted,
                "last_q_estimate": q,
                "last_q_return": discounted,
            }
        )
        used.append(run)
    for why, count in sorted(skipped.items()):
        notes.append(f"{count} run(s) of the dataset left out: {why}.")
    columns = ["method", "level", "seed", "failed", *METRICS]
    frame = pd.DataFrame(rows, columns=columns).sort_values(["level", "method", "seed"], kind="stable")
    return frame.reset_index(drop=True), used, notes


def stopping_rule(scores: pd.DataFrame, registration: Registration) -> tuple[list[int], pd.DataFrame]:
    """The registered stopping rule: "the sweep is seed-major, so it stops at the last seed complete for every
    method and level, and the report reads the k < 5 seeds by the same rules, saying k".

    :return: the seeds read (the longest prefix of the registered seeds, in their order, each of which has a
        scored run, complete or failed because of the method, in every (method, level) cell) and the scored
        runs of the other seeds, which the report leaves out until their seed is complete everywhere.
    """
    read = []
    for seed in registration.seeds:
        present = set(zip(scores.method[scores.seed == seed], scores.level[scores.seed == seed], strict=True))
        if any((name, level) not in present for name in registration.methods for level in _levels_of(registration, name)):
            break
        read.append(int(seed))
    keep = scores.seed.isin(read)
    return read, scores[~keep]


def _cell(scores: pd.DataFrame, method: str, level: str, metric: str) -> pd.Series:
    """The finite scores of one (level, method) cell, indexed by seed."""
    rows = scores[(scores.method == method) & (scores.level == level)]
    return rows.set_index("seed")[metric].dropna().sort_index()


def _matrix(scores: pd.DataFrame, method: str, levels: Sequence[str], metric: str) -> tuple[np.ndarray, int]:
    """``(runs x levels)`` scores of a method, and the smallest cell's run count. rliable's tasks are the
    columns, so a matrix over several levels takes the seeds present on every one of them."""
    cells = [_cell(scores, method, level, metric) for level in levels]
    seeds = sorted(set.intersection(*(set(c.index) for c in cells)))
    matrix = np.array([[c.loc[s] for c in cells] for s in seeds], dtype=float).reshape(len(seeds), len(levels))
    return matrix, min(len(c) for c in cells)


# ------------------------------------------------------------------------------------------ statistics
@dataclass
class Comparison:
    """Everything the report says, as tables: what the rule computes from one dataset."""

    registration: Registration
    scores: pd.DataFrame
    cells: pd.DataFrame
    pairs: pd.DataFrame
    slopes: pd.DataFrame
    hypotheses: pd.DataFrame
    differences: pd.DataFrame
    floors: dict[str, str]
    default: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    header: list[str] = field(default_factory=list)
    simulation: dict[str, float] = field(default_factory=dict)
    #: the seeds the report reads (:func:`stopping_rule`), and the scored runs of the other seeds it leaves out
    seeds_read: list[int] = field(default_factory=list)
    left_out: list[str] = field(default_factory=list)
    #: the lead declared the sweep stopped (the compute is spent): a report with k < 5 is then final
    stopped: bool = False
    #: the tuning phase as the rule read it (:func:`read_tuning`); None: not given
    tuning: TuningReading | None = None
    #: the scored runs that did not run their method's selected setting (reported only with --allow-mixed)
    off_selection: list[str] = field(default_factory=list)

    @property
    def interim(self) -> bool:
        """Fewer seeds read than registered, and the sweep not declared stopped."""
        return len(self.seeds_read) < len(self.registration.seeds) and not self.stopped

    def label(self, method: str) -> str:
        return self.registration.methods[method].label

    def levels_of(self, method: str) -> tuple[str, ...]:
        return _levels_of(self.registration, method)


def _cells(scores: pd.DataFrame, registration: Registration, reps: int) -> pd.DataFrame:
    rows = []
    for level in registration.levels:
        for name, method in registration.methods.items():
            if method.levels is not None and level not in method.levels:
                continue
            row: dict[str, Any] = {"level": level, "method": name, "expected": len(registration.seeds)}
            for metric in METRICS:
                cell = _cell(scores, name, level, metric)
                row[f"{metric}_n"] = len(cell)
                row.update({f"{metric}_{key}": np.nan for key in _AGGREGATES})
                if len(cell):
                    # each cell seeded on its own (seed 0): its interval does not depend on the other cells
                    table = stats.seed_level_table({name: cell.to_numpy()[:, None]}, reps=reps, seed=SEED).iloc[0]
                    row.update({f"{metric}_{key}": float(table[key]) for key in _AGGREGATES})
            rows.append(row)
    return pd.DataFrame(rows)


def _pair(
    scores: pd.DataFrame,
    labels: Callable[[str], str],
    x: str,
    y: str,
    levels: Sequence[str],
    metric: str,
    role: str,
    judged: bool,
    reps: int,
    confidence: float = CONFIDENCE,
) -> dict[str, Any]:
    """P(X > Y) of ``metric`` over ``levels`` (rliable's tasks), its ``confidence`` interval and, where
    ``judged``, verdict."""
    mx, nx = _matrix(scores, x, levels, metric)
    my, ny = _matrix(scores, y, levels, metric)
    row: dict[str, Any] = {"level": levels[0] if len(levels) == 1 else "all levels", "metric": metric, "role": role}
    row.update({"x": x, "y": y, "n_x": len(mx), "n_y": len(my), "confidence": confidence})
    row.update({"p": np.nan, "p_low": np.nan, "p_high": np.nan})
    if len(mx) and len(my):
        row["p"], row["p_low"], row["p_high"] = stats.probability_of_improvement(
            mx, my, reps=reps, seed=SEED, confidence=confidence
        )
    if not judged:
        row["verdict"] = ""
    elif min(nx, ny, len(mx), len(my)) < MIN_RUNS:
        row["verdict"] = TOO_FEW
    else:
        row["verdict"] = verdict(row["p_low"], row["p_high"], labels(x), labels(y))
    return row


def success_floor(scores: pd.DataFrame, level: str) -> str:
    """``"floored"`` if every run of every method on ``level`` has 0 % success, ``"saturated"`` if 100 %,
    else ``""`` (success is then read by the P rule)."""
    values = scores[scores.level == level].final_success_rate.dropna()
    if len(values) and (values == 0.0).all():
        return "floored"
    if len(values) and (values == 100.0).all():
        return "saturated"
    return ""


def named_pairs(registration: Registration, level: str) -> list[tuple[str, str, str, bool]]:
    """The pairs the rule names on one level: ``(x, y, role, judged)``; judged pairs get a verdict."""
    pairs = [(v, SAC, WHICH_WHEN, True) for v in QTOPT_VARIANTS]
    pairs.append((PROPOSED, MAXMIN, "H3, per level (no verdict of its own)", False))
    if level == H1_LEVEL:
        pairs.append((SAC, PROPOSED, "H1", True))
        pairs.append((SAC, SAC_SHARED, "linking arm: separate critics for SAC", True))
        # "TD3's scores, reported with the same verdict rule": against each other method of the main ladder
        # (the rule names "TD3's scores"; these verdicts, at 95 %, are the report's reading of that line)
        role = "linking arm: TD3 (the rule names TD3's scores; verdict: the report's reading)"
        pairs += [(TD3, other, role, True) for other in (PROPOSED, MAXMIN, SAC)]
    methods = registration.methods
    present = [name for name, m in methods.items() if m.levels is None or level in m.levels]
    return [p for p in pairs if p[0] in present and p[1] in present]


def _slopes(scores: pd.DataFrame, registration: Registration, reps: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    """H2: per QtOpt variant, D_l per level with its interval, and the slope of D_l on each registered x."""
    levels = registration.levels
    differences, rows = [], []
    for variant in QTOPT_VARIANTS:
        cells = [_cell(scores, variant, level, "final_task_progress").to_numpy()[:, None] for level in levels]
        cells += [_cell(scores, SAC, level, "final_task_progress").to_numpy()[:, None] for level in levels]
        counts = [len(c) for c in cells]
        for index, level in enumerate(levels):
            row: dict[str, Any] = {"variant": variant, "level": level, "m_one_step": ONE_STEP_FRACTION[level],
                   "m_value": VALUE_FRACTION[level], "n_x": counts[index], "n_sac": counts[index + len(levels)]}  # fmt: skip
            row.update(d=np.nan, d_low=np.nan, d_high=np.nan)
            pair = (cells[index], cells[index + len(levels)])
            if min(len(c) for c in pair):
                row["d"], row["d_low"], row["d_high"] = stats.interval_of(
                    lambda a, b: _iqm(a) - _iqm(b), pair, reps=reps, seed=SEED
                )
            differences.append(row)
        # the one-step slope (judged), then its checks: the value-measure slope, the 4 leave-one-level-out
        # slopes (points only), and the slope over the three trench levels (reported, no verdict)
        fits: list[tuple[str, dict[str, float], tuple[str, ...], bool]] = [
            ("one-step", ONE_STEP_FRACTION, tuple(levels), True),
            ("value measure", VALUE_FRACTION, tuple(levels), True),
            *((f"one-step, without `{out}` (point)", ONE_STEP_FRACTION, tuple(lv for lv in levels if lv != out), False)
              for out in levels),
            ("one-step, trench levels only", ONE_STEP_FRACTION, TRENCH_LEVELS, True),
        ]  # fmt: skip
        for x_name, fractions, fit_levels, with_interval in fits:
            positions = [levels.index(level) for level in fit_levels]
            fit = [cells[i] for i in positions] + [cells[i + len(levels)] for i in positions]
            m = [fractions[level] for level in fit_levels]
            row = {"variant": variant, "x": x_name, "n_min": min(len(c) for c in fit)}
            row.update(b=np.nan, b_low=np.nan, b_high=np.nan, verdict="")

            def b_of(*c: np.ndarray, m: list[float] = m) -> float:
                half = len(c) // 2
                return slope([_iqm(c[i]) - _iqm(c[half + i]) for i in range(half)], m)

            if row["n_min"] and with_interval:
                # the rule's resampling: every (level, method) cell redrawn independently, which is rliable's
                # StratifiedIndependentBootstrap over the cells (rliable has no slope function; b_of is it)
                row["b"], row["b_low"], row["b_high"] = stats.interval_of(b_of, tuple(fit), reps=reps, seed=SEED)
            elif row["n_min"]:
                row["b"] = b_of(*fit)
            rows.append(row)
        first = len(rows) - len(fits)
        checks = [rows[i]["b"] for i in range(first + 1, first + 2 + len(levels))]  # value measure, leave-one-out
        rows[first]["verdict"] = (
            TOO_FEW if rows[first]["n_min"] < MIN_RUNS else slope_verdict(rows[first]["b_low"], rows[first]["b_high"], checks)
        )
    return pd.DataFrame(differences), pd.DataFrame(rows)


def _exploration_fraction(data: dataset.Dataset, scores: pd.DataFrame, method: str) -> str:
    """The exploration_fraction the evaluation runs of ``method`` used (its tuning's selection)."""
    table = data.run_table
    mine = scores[(scores.method == method) & ~scores.failed.astype(bool)]
    read = set(zip(mine.level, mine.seed.astype(int), strict=True))  # the runs the report reads
    values = set()
    for _, row in table[(table.method == method) & (table.status == "complete")].iterrows():
        spec = json.loads(row.spec) if row.spec else {}
        if spec.get("phase", "evaluation") == "evaluation" and (row.env_id, int(row.seed)) in read:
            values.add(spec.get("hyperparams", {}).get("exploration_fraction"))
    values.discard(None)
    return ", ".join(str(v) for v in sorted(values)) if values else "unknown"


def tuning_code_commits(tuning_dataset: str) -> set[str]:
    """The code commits of the complete runs in the tuning phase's dataset (its ``runs.csv``)."""
    runs = dataset.read_run_table(tuning_dataset)
    if runs is None:
        path = os.path.join(tuning_dataset, "runs.csv")
        state = "is empty" if os.path.exists(path) else "not found"
        raise ValueError(f"{path} {state}: the evaluation runs are checked against the tuning phase's code commit")
    return set(runs.code_commit[runs.status == "complete"]) - {""}


def check_tuning_commit(used: Sequence[Any], tuning_commits: set[str], allow_mixed: bool) -> list[str]:
    """Refuse (``ValueError``) evaluation runs whose code commit is not the tuning phase's one commit; with
    ``allow_mixed``, a loud warning instead."""
    evaluation = {run.provenance.get("code_commit", "") or "unknown" for run in used}
    if not evaluation or (len(tuning_commits) == 1 and evaluation == tuning_commits):
        return []
    message = (
        f"the evaluation runs' code commit(s) {sorted(evaluation)} are not the tuning phase's {sorted(tuning_commits)}: "
        "all runs of the evaluation phase come from the tuning phase's one commit"
    )
    if not allow_mixed:
        raise ValueError(f"Refusing to report: {message}. Rerun them there, or pass --allow-mixed")
    return [f"**Warning: {message}.** Reported with --allow-mixed; not the registered comparison."]


@dataclass(frozen=True)
class TuningReading:
    """A tuned registration's tuning phase as the report reads it (:func:`read_tuning`)."""

    #: one row per tuning run: method, setting, its overrides (JSON), level, seed, the rule's metric (the
    #: dataset's value) and whether the rule selects its setting
    table: pd.DataFrame
    #: per method, the selected setting's overrides
    selected: dict[str, dict[str, Any]]
    #: the commit of the selection file the evaluation ran on (each evaluation run's ``selection_commit``)
    selection_commit: str


def read_tuning(registration: Registration, tuning_dataset: str) -> TuningReading:
    """The tuning phase of ``registration`` from its dataset, with the selection the evaluation ran on.

    The selection is derived again from the dataset by the registration's own rule
    (:func:`~sb3_qtopt.experiments.registration.select`) and must equal the committed selection file
    (:func:`~sb3_qtopt.experiments.registration.load_selection`): a report never prints a selection that its
    runs did not use.

    :raises ValueError: the registration has no tuning phase, a tuning run is missing, the selection file is
        missing, uncommitted or of another registration commit, or it selects other settings than the rule does
        on this dataset.
    """
    from sb3_qtopt.experiments import registration as registering

    if registration.tuning is None:
        raise ValueError(f"{registration.path} has no tuning phase")
    settings = registration.tuning.settings
    try:
        derived = registering.select(registration, tuning_dataset)
        metrics = registering.dataset_metrics(tuning_dataset)
        committed, commit = registering.load_selection(registration)
    except registering.RegistrationError as error:
        raise ValueError(str(error)) from None
    chosen = {name: int(entry["setting"]) for name, entry in derived["selected"].items()}
    selected = {name: settings[name][index] for name, index in chosen.items()}
    if committed != selected:
        raise ValueError(
            f"{registration.selection_path} selects {committed}, but the registered rule on {tuning_dataset} selects "
            f"{selected}: the evaluation did not run the rule's selection"
        )
    metric = registration.tuning.selection_rule.metric
    rows = []
    for spec in registration.trials("tuning"):
        assert spec.setting is not None
        rows.append({
            "method": spec.method, "setting": spec.setting,
            "hyperparams": json.dumps(settings[spec.method][spec.setting], sort_keys=True),
            "level": spec.env_id, "seed": spec.seed, metric: metrics[spec.run_id][metric],
            "selected": spec.setting == chosen[spec.method],
        })  # fmt: skip
    return TuningReading(pd.DataFrame(rows), selected, commit)


def runs_off_selection(runs: Sequence[Any], tuning: TuningReading) -> list[str]:
    """The scored evaluation runs that did not run their method's selected setting: whose hyperparameters the
    setting would change (as the sweep applies it, :func:`~sb3_qtopt.experiments.trial.merge`), or whose
    selection commit is not the selection file's. Each as ``"<run>: <why>"``."""
    from sb3_qtopt.experiments.trial import merge

    off = []
    for run in runs:
        name = f"{run.spec.get('env_id')}/{run.method}/seed{run.seed}"
        used = run.spec.get("hyperparams", {})
        overrides = tuning.selected.get(run.method, {})
        if merge(used, overrides) != used:
            off.append(f"{name}: ran { {key: used.get(key) for key in overrides} }, selected {overrides}")
        elif (commit := run.provenance.get("selection_commit", "")) != tuning.selection_commit:
            off.append(f"{name}: selection commit {commit or 'none'}, the selection file's {tuning.selection_commit}")
    return off


def rule_inputs(registration: Registration, tuning_dataset: str | None) -> tuple[set[str], TuningReading | None]:
    """What :func:`analyse` checks the evaluation runs against, from the tuning phase's dataset (default
    ``results/<name>-tuning``): its code commits, and for a tuned registration its reading (:func:`read_tuning`).
    The report and ``python -m sb3_qtopt.trained_agents --comparison`` apply the rule with the same inputs."""
    folder = tuning_dataset or os.path.join("results", f"{registration.name}-tuning")
    return tuning_code_commits(folder), read_tuning(registration, folder) if registration.tuning is not None else None


def analyse(
    data: dataset.Dataset,
    registration: Registration,
    reps: int = REPS,
    allow_mixed: bool = False,
    tuning_commits: set[str] | None = None,
    method_failures: Sequence[str] = (),
    random_scores: dict[str, dict[str, float]] | None = None,
    simulation: dict[str, float] | None = None,
    stopped: bool = False,
    tuning: TuningReading | None = None,
) -> Comparison:
    """Apply the registered reading rule to a dataset.

    :param data: the evaluation phase's dataset (the complete runs of the seeds that :func:`stopping_rule` reads are
        used; partial ones are counted as missing).
    :param registration: the comparison's registration.
    :param reps: bootstrap resamples (the rule's :data:`REPS`; fewer only for tests).
    :param allow_mixed: report runs that mix code versions or CPU types, or whose code is not the tuning
        phase's, (with a warning) instead of refusing.
    :param tuning_commits: the tuning phase's code commits (:func:`tuning_code_commits`); None: not checked.
    :param method_failures: see :func:`run_scores`.
    :param simulation: :func:`simulate_rule`'s result, to print (None: not simulated).
    :param stopped: the sweep is declared stopped (the compute is spent), so a reading of k < 5 seeds is final.
    :param tuning: the tuning phase (:func:`read_tuning`), printed, with the scored runs checked against its
        selection (:func:`runs_off_selection`); None: neither.
    :raises ValueError: the registration is not this rule's, the runs mix code versions or CPU types or are
        not of the tuning phase's commit or setting, or a run's final evaluation is not the registered one.
    """
    check_registration(registration)
    if reps < 1:
        raise ValueError(f"reps must be >= 1, got {reps}")
    scores, used, notes = run_scores(data, registration, method_failures, random_scores)
    seeds_read, later = stopping_rule(scores, registration)
    scores = scores[scores.seed.isin(seeds_read)].reset_index(drop=True)
    left_out = [f"{r.method}/{r.level}/seed{r.seed}" + (" (method failure)" if r.failed else "") for r in later.itertuples()]
    header, warnings_ = comparison_provenance(used, allow_mixed)
    if tuning_commits is not None:
        warnings_ += check_tuning_commit(used, tuning_commits, allow_mixed)
    off_selection: list[str] = []
    if tuning is not None:
        failures = set(method_failures)  # scored as the random policy, but they ran the setting too
        failed_runs = [run for run in data.runs if run.provenance.get("run_id") in failures]
        off_selection = runs_off_selection([*used, *failed_runs], tuning)
    if off_selection:
        message = f"{len(off_selection)} evaluation run(s) did not run their method's selected tuning setting: " + "; ".join(
            off_selection[:3]
        )
        if not allow_mixed:
            raise ValueError(f"Refusing to report: {message}. Rerun them, or pass --allow-mixed")
        warnings_.append(f"**Warning: {message}.** Reported with --allow-mixed; not the registered comparison.")
    notes = [*warnings_, *notes]
    cells = _cells(scores, registration, reps)
    label = lambda method: registration.methods[method].label  # noqa: E731
    floors = {level: success_floor(scores, level) for level in registration.levels}
    pairs = []
    for level in registration.levels:
        for x, y, role, judged in named_pairs(registration, level):
            confidence = WHICH_WHEN_CONFIDENCE if role == WHICH_WHEN else CONFIDENCE
            pairs.append(_pair(scores, label, x, y, [level], "final_task_progress", role, judged, reps, confidence))
            if not floors[level]:  # success is read by the same rule where it is neither floored nor saturated
                role = f"success rate of the {role.split(' (')[0]} pair"
                pairs.append(_pair(scores, label, x, y, [level], "final_success_rate", role, judged, reps))
    differences, slopes = _slopes(scores, registration, reps)
    levels = list(registration.levels)
    h3 = _pair(scores, label, PROPOSED, MAXMIN, levels, "final_task_progress", "H3", True, reps)
    h4 = _pair(scores, label, MAXMIN, PROPOSED, levels, "last_q_gap", "H4", True, reps)
    pairs += [h3, h4]
    pair_table = pd.DataFrame(pairs)
    h1 = pair_table[(pair_table.role == "H1") & (pair_table.metric == "final_task_progress")].iloc[0].to_dict()
    # three registered outcomes; "not shown" is never read as equivalence
    h1_text = _reading(h1, "H1 holds", "H1 reversed").replace(NO_DIFFERENCE, "H1 not shown")
    h3_text = _reading(h3, "CAT improves", "CAT hurts")
    h4_text = _reading(h4, "CAT reduces the overestimation", "CAT increases it")
    # "reduces" also needs CAT's IQM gap >= 0 on every level; below 0 it has turned into underestimation
    cat_gap = cells[cells.method == PROPOSED].set_index("level").last_q_gap_iqm
    under = [level for level in levels if np.isfinite(cat_gap[level]) and cat_gap[level] < 0]
    if h4_text == "CAT reduces the overestimation" and under:
        h4_text = "CAT turns overestimation into underestimation there: " + ", ".join(f"`{lv}`" for lv in under)
    rows = [{"id": "H1", "statistic": f"P({label(SAC)} > {label(PROPOSED)}), {H1_LEVEL}", **_interval(h1, "p"),
             "verdict": h1["verdict"], "reading": h1_text}]  # fmt: skip
    for variant, hid in zip(QTOPT_VARIANTS, ("H2a", "H2b"), strict=True):
        for _, s in slopes[slopes.variant == variant].iterrows():
            check = s.x != "one-step"
            reading = (
                "reported beside it, no verdict" if s.x.endswith("trench levels only")
                else "check (its point estimate)" if check
                else f"{s.verdict}: an association across these four levels, not a causal claim"
                if s.verdict in ("supported", "contradicted") else s.verdict
            )  # fmt: skip
            rows.append({"id": hid + (" (check)" if check else ""),
                         "statistic": f"slope of D_l = IQM({label(variant)}) - IQM({label(SAC)}) [pp], x: {s.x}",
                         "value": s.b, "low": s.b_low, "high": s.b_high, "verdict": s.verdict,
                         "reading": reading})  # fmt: skip
    rows.append({"id": "H3", "statistic": f"P({label(PROPOSED)} > {label(MAXMIN)}), the 4 levels as tasks",
                 **_interval(h3, "p"), "verdict": h3["verdict"], "reading": h3_text})  # fmt: skip
    rows.append({"id": "H4", "statistic": f"P(gap of {label(MAXMIN)} > gap of {label(PROPOSED)}), the 4 levels as tasks",
                 **_interval(h4, "p"), "verdict": h4["verdict"], "reading": h4_text})  # fmt: skip
    hypotheses = pd.DataFrame(rows)
    default: dict[str, Any] = {"method": None, "because": h3_text, "exploration_fraction": None}
    if h3_text != TOO_FEW:
        default["method"] = PROPOSED if h3_text == "CAT improves" else MAXMIN
        default["exploration_fraction"] = _exploration_fraction(data, scores, default["method"])
    return Comparison(
        registration, scores, cells, pair_table, slopes, hypotheses, differences, floors, default, notes, header,
        simulation or {}, seeds_read, left_out, stopped, tuning, off_selection,
    )  # fmt: skip


def _interval(row: dict[str, Any], key: str) -> dict[str, float]:
    return {"value": row[key], "low": row[f"{key}_low"], "high": row[f"{key}_high"]}


def check_registration(registration: Registration) -> None:
    """Refuse a registration whose reading rule is not the one this module implements: its methods, its
    levels (those with registered fractions) and the fractions written in its rule must be this module's."""
    needed = set(METHODS_OF_RULE)
    missing = sorted(needed - set(registration.methods))
    if missing:
        raise ValueError(f"{registration.path}: the when_qtopt rule needs the methods {sorted(needed)}; missing {missing}")
    if tuple(registration.levels) != tuple(ONE_STEP_FRACTION):
        raise ValueError(f"{registration.path}: levels {list(registration.levels)}, the rule's are {list(ONE_STEP_FRACTION)}")
    if H1_LEVEL not in (registration.methods[TD3].levels or ()) or H1_LEVEL not in (
        registration.methods[SAC_SHARED].levels or ()
    ):
        raise ValueError(f"{registration.path}: the linking arms must run on {H1_LEVEL}")
    rule = " ".join(registration.reading_rule.split())
    for level, value in ONE_STEP_FRACTION.items():
        if f"{level} {value:.3f}" not in rule:
            raise ValueError(f"{registration.path}: its reading rule does not register {level} {value:.3f}")
    values = ", ".join(f"{VALUE_FRACTION[level]:.2f}" for level in ONE_STEP_FRACTION)
    # the registered rule writes "the value-measure fraction (0.10, ...; point estimate)"
    if f"value-measure fraction ({values}" not in rule:
        raise ValueError(f"{registration.path}: its reading rule does not register the value-measure fractions ({values})")


# --------------------------------------------------------------------------------------------- writing
def _stat(cell: pd.Series, metric: str, aggregate: str, unit: str = " %", digits: int = 1) -> str:
    """A cell's aggregate with its interval, as the report writes it."""
    value, low, high = (cell[f"{metric}_{aggregate}{end}"] for end in ("", "_low", "_high"))
    return "-" if not np.isfinite(value) else f"{value:.{digits}f}{unit} [{low:.{digits}f}, {high:.{digits}f}]"


def _p(value: float, low: float, high: float) -> str:
    return "-" if not np.isfinite(value) else f"{value:.2f} [{low:.2f}, {high:.2f}]"


def _cell_row(comparison: Comparison, level: str, method: str) -> pd.Series:
    cells = comparison.cells
    return cells[(cells.level == level) & (cells.method == method)].iloc[0]


def which_when(comparison: Comparison) -> list[str]:
    """The "which algorithm when" sentences: per level, each QtOpt variant's verdict on P(QtOpt > SAC) with
    the IQMs and P, nothing more."""
    lines = []
    pairs = comparison.pairs
    for level in comparison.registration.levels:
        sac = _cell_row(comparison, level, SAC)
        parts = []
        for variant in QTOPT_VARIANTS:
            row = pairs[
                (pairs.level == level) & (pairs.x == variant) & (pairs.y == SAC) & (pairs.metric == "final_task_progress")
            ]
            pair = row.iloc[0]
            cell = _cell_row(comparison, level, variant)
            p = _p(pair.p, pair.p_low, pair.p_high)
            parts.append(
                f"{comparison.label(variant)} against {comparison.label(SAC)}: {pair.verdict} "
                f"(IQM {_stat(cell, 'final_task_progress', 'iqm')} against {_stat(sac, 'final_task_progress', 'iqm')}, "
                f"P({comparison.label(variant)} > {comparison.label(SAC)}) = {p}; "
                f"{int(cell.final_task_progress_n)} and {int(sac.final_task_progress_n)} runs)"
            )
        lines.append(f"- On `{level}`, " + "; ".join(parts) + ".")
    return lines


def paragraph(comparison: Comparison, report_link: str) -> str:
    """The generated block's text for the README and docs/results.md."""
    reg = comparison.registration
    run = reg.run
    k = len(comparison.seeds_read)
    seeds = (
        f"{k} runs"
        if k == len(reg.seeds)
        else f"{k} runs (k = {k} of the {len(reg.seeds)} registered seeds: the stopping rule)"
    )
    text = [
        f"### Which algorithm when: the registered comparison `{reg.name}`",
        "",
        f"Final task progress on {run.get('final_n_eval_episodes', '?')} unseen landscapes after "
        f"{int(run['n_timesteps']):,} training steps, {seeds} per method and level; IQM over runs "
        f"with 95 % intervals and P(QtOpt > SAC) with its {100 * WHICH_WHEN_CONFIDENCE:.1f} % interval (95 % "
        "Bonferroni-corrected over the 8 verdicts; rliable), read by the registered rule "
        f"([full report]({report_link})):",
        "",
        *which_when(comparison),
        "",
        "These are the registered rule's verdicts. Any other reading of these runs is exploratory.",
    ]
    if comparison.interim:  # main() refuses to write it into the docs
        text[-1] = f"Interim: the sweep has not finished (k = {k}); these are not the comparison's verdicts yet."
    warnings_ = [note for note in comparison.notes if note.startswith("**Warning")]
    if warnings_:  # --allow-mixed: the docs must not present it as the registered comparison
        text[-1] = "Not the registered comparison (the warning above): these verdicts are exploratory."
        text[2:2] = [*warnings_, ""]
    return "\n".join(text)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]


def _tuning_section(comparison: Comparison) -> list[str]:
    """The report's tuning section: every tuning run's score, per method and setting, the selected one in bold."""
    tuning, reg = comparison.tuning, comparison.registration
    if tuning is None or reg.tuning is None:
        return []
    rule = reg.tuning.selection_rule
    percent = any(name in rule.metric for name in ("task_progress", "success_rate"))
    show = (lambda v: f"{100 * v:.1f} %") if percent else (lambda v: f"{v:.3f}")
    levels, seeds = list(reg.tuning.levels), list(reg.tuning.seeds)
    ran = (
        f"{len(comparison.off_selection)} evaluation run(s) did not run it (the warning above)"
        if comparison.off_selection else "every evaluation run ran its method's selected setting"
    )  # fmt: skip
    n_settings = len(next(iter(reg.tuning.settings.values())))
    out = ["## Tuning", "", f"The registered selection rule: per method, the setting with the highest {rule.aggregate} of "
           f"`{rule.metric}` over its tuning runs (levels {', '.join(f'`{lv}`' for lv in levels)}; seeds {seeds}, "
           f"disjoint from the evaluation seeds {list(reg.seeds)}); ties go to the setting listed first. The selection "
           "is derived again here from the tuning phase's dataset and equals the committed selection file "
           f"(commit `{tuning.selection_commit[:7]}`); {ran}. Every method had the same budget: {n_settings} settings x "
           f"{len(levels) * len(seeds)} runs. With {len(seeds)} run(s) per setting and level, these scores rank the "
           "settings by the rule and support no other reading (exploratory).", ""]  # fmt: skip
    rows = []
    table = tuning.table
    for method in reg.tuning.settings:
        for setting, runs in table[table.method == method].groupby("setting", sort=True):
            by_level = [
                ", ".join(show(v) for v in runs[runs.level == level].sort_values("seed")[rule.metric]) for level in levels
            ]
            cells = [comparison.label(method), str(setting), f"`{runs.hyperparams.iloc[0]}`", *by_level,
                     show(rule.aggregate_of(list(runs[rule.metric])))]  # fmt: skip
            if bool(runs.selected.iloc[0]):
                cells = [f"**{cell}**" for cell in cells]
            rows.append(cells)
    out += _table(["method", "setting", "overrides", *(f"`{lv}`" for lv in levels), rule.aggregate], rows)
    return [*out, ""]


def markdown(comparison: Comparison, command: str) -> str:
    """The full report."""
    reg = comparison.registration
    out = [f"# The registered comparison `{reg.name}`: which algorithm when", ""]
    out += [f"Generated by `{command}`; do not edit by hand.", ""]
    out += comparison.header or ["No registered runs yet.", ""]
    out += [line for note in comparison.notes if note.startswith("**Warning") for line in (note, "")]
    n_read, n_seeds = len(comparison.seeds_read), len(reg.seeds)
    if comparison.interim:
        out += [f"**Interim report: the sweep has not finished (k = {n_read} of {n_seeds} seeds complete for every "
                "method and level).** Its verdicts are the rule's reading of those seeds so far, not the comparison's "
                "result.", ""]  # fmt: skip
    out += ["## Runs", "", f"Runs read per cell (of the {n_seeds} registered seeds). By the registered stopping "
            f"rule the report reads the seeds complete for every method and level: {comparison.seeds_read} "
            f"(k = {n_read}).", ""]  # fmt: skip
    rows = []
    for name in reg.methods:
        rows.append([comparison.label(name)] + [
            f"{int(_cell_row(comparison, level, name).final_task_progress_n)} / {len(reg.seeds)}"
            if level in comparison.levels_of(name) else "" for level in reg.levels
        ])  # fmt: skip
    out += _table(["method", *(f"`{level}`" for level in reg.levels)], rows)
    missing = [
        f"{name}/{level}/seed{seed}"
        for name in reg.methods
        for level in comparison.levels_of(name)
        for seed in reg.seeds
        if seed not in set(comparison.scores.seed[(comparison.scores.method == name) & (comparison.scores.level == level)])
        and f"{name}/{level}/seed{seed}" not in {run.split(" ")[0] for run in comparison.left_out}
    ]
    out += ["", f"Missing runs ({len(missing)}): " + (", ".join(missing) if missing else "none") + ".", ""]
    failed = comparison.scores[comparison.scores.failed.astype(bool)]
    out += [f"Runs that failed because of the method ({len(failed)}, scored as the random policy on their level): "
            + (", ".join(f"{r.method}/{r.level}/seed{r.seed}" for r in failed.itertuples()) or "none") + ".", ""]  # fmt: skip
    if comparison.left_out:
        out += [f"Scored runs of later seeds, left out by the stopping rule until their seed is complete everywhere "
                f"({len(comparison.left_out)}): " + ", ".join(comparison.left_out) + ".", ""]  # fmt: skip
    out += [f'A verdict needs at least {MIN_RUNS} runs in every cell of its statistic (else "{TOO_FEW}"): a departure '
            "from the registered rule, which reads any k (merged after the registration, before any evaluation run); "
            "it withholds verdicts where k < 3, or where method failures, which have no Q values, leave a cell of H4 "
            "with fewer runs.", ""]  # fmt: skip
    out += _tuning_section(comparison)
    out += ["## Which algorithm when", "", f"P(QtOpt > SAC) with its {100 * WHICH_WHEN_CONFIDENCE:.3f} % interval "
            "(the rule's 99.4 %: 95 % Bonferroni-corrected over these 8 verdicts); IQMs with 95 % intervals.", ""]  # fmt: skip
    out += [*which_when(comparison), ""]
    sim = comparison.simulation
    if sim:
        se = max(np.sqrt(sim[k] * (1 - sim[k]) / sim["n_datasets"]) for k in sim if k.startswith(("false", "power")))
        out += ["## The P rule at 5 vs 5 runs, simulated", "",
                f"{int(sim['n_datasets'])} seeded datasets (numpy seed {int(sim['seed'])}) of {int(sim['n_runs'])} vs "
                f"{int(sim['n_runs'])} normal scores, {int(sim['reps'])} bootstrap resamples each "
                f"(`simulate_rule`); each rate to about +-{2 * se:.2f} (two binomial standard errors):", ""]  # fmt: skip
        out += _table(["interval", "false-positive rate (no true difference)",
                       f"power (true difference {sim['effect']:g} seed standard deviation)"],
                      [[f"{name} %", f"{sim['false_positive_' + name]:.3f}", f"{sim['power_' + name]:.3f}"]
                       for name in ("95", "99.4")])  # fmt: skip
        out += [""]
    out += ["## Hypotheses", ""]
    rows = [
        [h.id, h.statistic, _p(h.value, h.low, h.high) if not h.id.startswith("H2") else
         ("-" if not np.isfinite(h.value) else f"{h.value:.1f}" if not np.isfinite(h.low)
          else f"{h.value:.1f} [{h.low:.1f}, {h.high:.1f}]"), h.verdict or "-", h.reading]
        for h in comparison.hypotheses.itertuples()
    ]  # fmt: skip
    out += _table(["", "statistic", "value [95 % interval]", "verdict", "reading"], rows)
    default = comparison.default
    out += ["", "## QtOpt's default configuration", ""]
    if default["method"] is None:
        out += [f"Not decided: H3 has {TOO_FEW}.", ""]
    else:
        out += [
            f"{comparison.label(default['method'])} (H3: {default['because']}), with exploration_fraction "
            f"{default['exploration_fraction']} (its tuning's selection).",
            "",
        ]
    out += ["## Per level", ""]
    for level in reg.levels:
        fractions = f"{ONE_STEP_FRACTION[level]:.3f} (one-step), {VALUE_FRACTION[level]:.2f} (value measure)"
        out += [f"### `{level}`", "", f"Multimodal-state fraction: {fractions}.", ""]
        rows = []
        for name in reg.methods:
            if level not in comparison.levels_of(name):
                continue
            c = _cell_row(comparison, level, name)
            rows.append([
                comparison.label(name), str(int(c.final_task_progress_n)), _stat(c, "final_task_progress", "iqm"),
                _stat(c, "final_task_progress", "mean"), _stat(c, "final_success_rate", "mean"),
                _stat(c, "last_q_gap", "iqm", "", 2), _stat(c, "last_q_estimate", "iqm", "", 2),
                _stat(c, "last_q_return", "iqm", "", 2), str(int(c.last_q_gap_n)),
            ])  # fmt: skip
        out += _table(
            ["method", "runs", "task progress IQM", "task progress mean", "success mean", "Q gap IQM", "Q estimate IQM",
             "discounted return IQM", "runs with a gap"], rows
        )  # fmt: skip
        floor = comparison.floors[level]
        if floor:
            out += ["", f"Success is {floor} on this level ({'0' if floor == 'floored' else '100'} % in every run of "
                    "every method): no verdict on it.", ""]  # fmt: skip
        else:
            out += ["", 'Success is read by the same P rule on this level (rows "success rate" below), at 95 %: the '
                    "rule does not name the interval for success, so the level is the report's reading.", ""]  # fmt: skip
        pairs = comparison.pairs
        rows = [
            [f"P({comparison.label(p.x)} > {comparison.label(p.y)})", METRICS[p.metric], p.role,
             _p(p.p, p.p_low, p.p_high), f"{100 * p.confidence:.1f} %", f"{p.n_x}, {p.n_y}", p.verdict or "-"]
            for p in pairs[pairs.level == level].itertuples()
        ]  # fmt: skip
        out += [*_table(["pair", "metric", "role", "P [interval]", "interval", "runs", "verdict"], rows), ""]
    out += ["## QtOpt minus SAC against the multimodal-state fraction", "", f"![QtOpt minus SAC]({FIGURE})", ""]
    rows = [
        [comparison.label(d.variant), f"`{d.level}`", f"{d.m_one_step:.3f}",
         "-" if not np.isfinite(d.d) else f"{d.d:.1f} [{d.d_low:.1f}, {d.d_high:.1f}]"]
        for d in comparison.differences.itertuples()
    ]  # fmt: skip
    out += _table(["variant", "level", "one-step fraction", "D_l = IQM(QtOpt) - IQM(SAC), pp"], rows)
    out += ["", "D_l's intervals and the slopes' (in the hypotheses' table): rliable's stratified bootstrap, every "
            "(level, method) cell's runs redrawn independently, numpy seed 0.", ""]  # fmt: skip
    other = [note for note in comparison.notes if not note.startswith("**Warning")]
    if other:
        out += ["## Notes", "", *(f"- {note}" for note in other), ""]
    out += ["## The registered reading rule", "", "```text", reg.reading_rule, "```", ""]
    return "\n".join(out)


def plot(comparison: Comparison, path: str) -> None:
    """QtOpt minus SAC (IQM difference, pp) against the one-step multimodal-state fraction, both variants,
    with the per-level intervals of D_l and the fitted least-squares lines."""
    import matplotlib

    matplotlib.use("Agg")  # files only
    import matplotlib.pyplot as plt

    fig, axis = plt.subplots(figsize=(6.0, 4.0))
    differences = comparison.differences
    for (variant, marker), color in zip(((PROPOSED, "o"), (MAXMIN, "s")), ("tab:red", "tab:blue"), strict=True):
        d = differences[(differences.variant == variant) & np.isfinite(differences.d)]
        if d.empty:
            continue
        s = comparison.slopes[(comparison.slopes.variant == variant) & (comparison.slopes.x == "one-step")].iloc[0]
        label = comparison.label(variant)
        if np.isfinite(s.b):
            label += f": b = {s.b:.1f} [{s.b_low:.1f}, {s.b_high:.1f}] pp per unit fraction"
            m = np.array([min(ONE_STEP_FRACTION.values()), max(ONE_STEP_FRACTION.values())])
            all_d = differences[differences.variant == variant]
            intercept = float(all_d.d.mean() - s.b * all_d.m_one_step.mean())
            axis.plot(m, intercept + s.b * m, color=color, linewidth=1)
        axis.errorbar(d.m_one_step, d.d, yerr=[d.d - d.d_low, d.d_high - d.d], fmt=marker, color=color, capsize=3, label=label)
    axis.axhline(0.0, color="grey", linewidth=0.8)
    for level, fraction in ONE_STEP_FRACTION.items():  # which level each x is
        axis.annotate(level, (fraction, 0.0), xycoords=("data", "axes fraction"), xytext=(2, 3), textcoords="offset points",
                      rotation=90, fontsize=6, color="grey")  # fmt: skip
    axis.set_xlabel("multimodal-state fraction (one-step, registered)")
    axis.set_ylabel("IQM(QtOpt) - IQM(SAC), final task progress [pp]")
    axis.set_title(f"{comparison.registration.name}: QtOpt minus SAC (95 % intervals)", fontsize=10)
    if axis.get_legend_handles_labels()[0]:
        axis.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)


def write_block(path: str, text: str, before: str | None = None) -> None:
    """Replace the generated block of ``path`` with ``text``; add it (before the line ``before``, else at the
    end) where the file has none."""
    begin, end = f"<!-- begin generated: {BLOCK} -->", f"<!-- end generated: {BLOCK} -->"
    with open(path) as file:
        content = file.read()
    block = f"{begin}\n{text}\n{end}"
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.DOTALL)
    if pattern.search(content):
        content = pattern.sub(lambda _: block, content, count=1)
    elif before is not None and f"\n{before}\n" in content:
        content = content.replace(f"\n{before}\n", f"\n{block}\n\n{before}\n", 1)
    else:
        content = content.rstrip("\n") + f"\n\n{block}\n"
    with open(path, "w") as file:
        file.write(content)


def write(comparison: Comparison, out: str, command: str) -> list[str]:
    """Write the report's files under ``out``; return their paths."""
    os.makedirs(out, exist_ok=True)
    written = []
    tables = {"cells.csv": comparison.cells, "pairs.csv": comparison.pairs, "slopes.csv": comparison.slopes,
              "hypotheses.csv": comparison.hypotheses, "differences.csv": comparison.differences}  # fmt: skip
    if comparison.tuning is not None:
        tables["tuning.csv"] = comparison.tuning.table
    for name, table in tables.items():
        table.to_csv(os.path.join(out, name), index=False)
        written.append(os.path.join(out, name))
    plot(comparison, os.path.join(out, FIGURE))
    written.append(os.path.join(out, FIGURE))
    with open(os.path.join(out, "README.md"), "w") as file:
        file.write(markdown(comparison, command))
    written.append(os.path.join(out, "README.md"))
    return written


def add_rule_options(parser: argparse.ArgumentParser) -> None:
    """The options with which the rule is applied to a dataset: this report's, and every command that must
    apply it as the report did (``python -m sb3_qtopt.trained_agents --comparison``)."""
    parser.add_argument("--bootstrap-reps", type=int, default=REPS, help="bootstrap resamples (registered: 10,000)")
    parser.add_argument(
        "--allow-mixed",
        action="store_true",
        help="report (with a loud warning) runs of several code versions or CPU types, not of the tuning phase's commit, "
        "or not of their method's selected tuning setting",
    )
    parser.add_argument(
        "--tuning-dataset", default=None, help="the tuning phase's dataset, whose code commit the runs must have, "
        "and whose selection by the registered rule they must have run; the report prints it "
        "(default results/<name>-tuning)",
    )  # fmt: skip
    parser.add_argument(
        "--method-failure", action="append", default=[], metavar="RUN_ID",
        help="a failed run that failed because of the method (a NaN or an exception in the algorithm's own code, "
        f"reproduced on a rerun): it scores the random policy's task progress on its level ({LEVELS_JSON}); "
        "repeatable. Other failed runs are missing: rerun them",
    )  # fmt: skip
    parser.add_argument(
        "--stopped", action="store_true", help="the sweep is stopped for good (the compute is spent): a reading of "
        "k < 5 seeds is the result (the registered stopping rule), not an interim report",
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.comparison", description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", help="the evaluation phase's dataset (results/<name>)")
    parser.add_argument("--registration", required=True, help="the comparison's registration (registrations/<name>.yml)")
    parser.add_argument("--out", default="docs/results_when_qtopt")
    add_rule_options(parser)
    parser.add_argument("--write-docs", action="store_true", help="update the generated blocks of --readme and --results-doc")
    parser.add_argument("--readme", default="README.md")
    parser.add_argument("--results-doc", default="docs/results.md")
    args = parser.parse_args(argv)
    registration = load_registration(args.registration)
    data = dataset.load(args.dataset)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        commits, tuning = rule_inputs(registration, args.tuning_dataset)
        comparison = analyse(
            data, registration, args.bootstrap_reps, args.allow_mixed, commits, args.method_failure,
            simulation=simulate_rule(), stopped=args.stopped, tuning=tuning,
        )  # fmt: skip
    command = "python -m sb3_qtopt.experiments.comparison " + " ".join(argv if argv is not None else sys.argv[1:])
    written = write(comparison, args.out, command)
    if args.write_docs and not comparison.seeds_read:
        raise ValueError(
            f"--write-docs: {args.dataset} has no seed of {registration.name} complete for every method and level yet "
            "(k = 0); nothing to summarize"
        )
    if args.write_docs and comparison.interim:
        raise ValueError(
            f"--write-docs: an interim report (k = {len(comparison.seeds_read)} of {len(registration.seeds)} seeds "
            "complete for every method and level): the README and docs state the comparison's result only; pass "
            "--stopped once the compute is spent (the registered stopping rule)"
        )
    if args.write_docs:
        for doc, before in ((args.readme, "## Python"), (args.results_doc, "## The long CPU protocol")):
            link = os.path.relpath(os.path.join(args.out, "README.md"), os.path.dirname(os.path.abspath(doc)))
            write_block(doc, paragraph(comparison, link), before)
            written.append(doc)
    for path in written:
        print(f"Wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
