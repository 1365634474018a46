"""The report's statistics: per-run results, the Table-1 analog, intervals, time to a task progress, Q gaps.

Intervals are 95% stratified-bootstrap intervals computed with rliable (``get_interval_estimates``) over a
(runs x tasks) score matrix, a *task* being one evaluation landscape (one reset seed): resampling runs
within each landscape (``task_bootstrap=False``, for the IQM of the Table-1 analog) or runs and landscapes
(``task_bootstrap=True``, for the final evaluation, so that the interval also covers the choice of the 100
landscapes and applies to a reference policy's single run too).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pandas as pd

from sb3_qtopt.experiments.protocols import METHODS
from sb3_qtopt.experiments.reevaluate import PLANNER
from sb3_qtopt.experiments.runs import Run

#: Task-progress levels of the "time to reach" table (issue #10).
PROGRESS_THRESHOLDS = (0.5, 0.8)
#: (key, episodes-CSV column, scale) of the final evaluation table.
FINAL_SCORES = (("return", "return", 1.0), ("task_progress", "task_progress", 100.0), ("success", "is_success", 100.0))


def run_table(runs: list[Run], evaluations: pd.DataFrame, finals: pd.DataFrame | None = None) -> pd.DataFrame:
    """One row per run: its last evaluation, training time (wall clock minus evaluation time) and final evaluation.

    :param runs: the runs.
    :param evaluations: their evaluation points (:func:`sb3_qtopt.experiments.runs.load_evaluations`).
    :param finals: their final evaluations; the ``final_*`` columns are NaN for runs without one.
    :return: the table.
    """
    if not runs:
        return pd.DataFrame()
    # each run's last evaluation, and its final evaluation's summary
    last = evaluations.sort_values("timesteps", kind="stable").groupby(["method", "seed"]).tail(1)
    last = last.set_index(["method", "seed"])
    final_rows = None
    if finals is not None and not finals.empty:
        final_rows = finals.groupby(["method", "seed"]).tail(1).set_index(["method", "seed"])
    rows = []
    for run in runs:
        row = _run_row(run, last.loc[(run.method, run.seed)])
        if final_rows is not None:
            final = final_rows.loc[(run.method, run.seed)] if (run.method, run.seed) in final_rows.index else None
            for key, column in (
                ("final_n_episodes", "n_episodes"),
                ("final_return", "mean_return"),
                ("final_task_progress", "mean_task_progress"),
                ("final_success_rate", "success_rate"),
            ):
                row[key] = float(final[column]) if final is not None else float("nan")
        rows.append(row)
    return pd.DataFrame(rows)


def _run_row(run: Run, last: pd.Series) -> dict[str, Any]:
    train_time = float(last.wall_time_s - last.eval_time_total_s)
    return {
        "method": run.method,
        "seed": run.seed,
        "status": run.status,
        "trial": run.trial,
        "timesteps": int(last.timesteps),
        "return": float(last.mean_return),
        "task_progress": float(last.mean_task_progress),
        "success_rate": float(last.success_rate),
        "q_estimate": float(last.q_estimate),
        "train_time_s": train_time,
        "steps_per_s": float(last.timesteps / max(train_time, 1e-9)),
        "run_wall_time_s": run.wall_time_s if run.wall_time_s is not None else float("nan"),
        # the CPU that finished the run ("" where not recorded): runs are exact only on one kind of CPU
        "cpu": " / ".join(v for v in (run.machine.get("cpu", ""), run.machine.get("isa", "")) if v),
    }


def interval_estimate(
    scores: np.ndarray, aggregate: str = "iqm", task_bootstrap: bool = False, reps: int = 2000, seed: int = 0
) -> tuple[float, float, float, str]:
    """An aggregate over a (runs x tasks) score matrix with its 95% stratified-bootstrap interval.

    :param scores: the scores, shape ``(n_runs, n_tasks)``.
    :param aggregate: ``"iqm"`` (interquartile mean, ``rliable.metrics.aggregate_iqm``) or ``"mean"``.
    :param task_bootstrap: resample the tasks too (see the module docstring).
    :param reps: bootstrap replicates.
    :param seed: seed of the bootstrap.
    :return: ``(point, low, high, how)``; ``how`` says what computed the interval.
    """
    if aggregate not in ("iqm", "mean"):
        raise ValueError(f"aggregate must be 'iqm' or 'mean', got {aggregate!r}")
    scores = np.asarray(scores, dtype=float)
    if scores.ndim != 2 or scores.size == 0:
        raise ValueError(f"scores must be a non-empty (runs x tasks) matrix, got shape {scores.shape}")
    from rliable import library as rly
    from rliable import metrics

    func = metrics.aggregate_iqm if aggregate == "iqm" else metrics.aggregate_mean
    point = float(func(scores))
    interval = _rliable_intervals({"m": scores}, lambda x: np.array([func(x)]), reps, task_bootstrap, seed, rly)
    return point, float(interval["m"][0, 0]), float(interval["m"][1, 0]), "rliable"


def _rliable_intervals(
    scores: dict[str, Any], function: Any, reps: int, task_bootstrap: bool, seed: int, rly: Any, confidence: float = 0.95
) -> dict[str, np.ndarray]:
    """``rliable.library.get_interval_estimates``, reproducible: rliable draws its bootstrap indices from
    numpy's global RNG (not from ``random_state``), so it is seeded here and the caller's state given back."""
    global_state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # arch deprecates the RandomState rliable passes
            _, intervals = rly.get_interval_estimates(
                scores,
                function,
                reps=reps,
                task_bootstrap=task_bootstrap,
                confidence_interval_size=confidence,
                random_state=np.random.RandomState(seed),
            )
    finally:
        np.random.set_state(global_state)  # noqa: NPY002
    return dict(intervals)


def seed_level_table(scores: dict[str, np.ndarray], reps: int = 2000, seed: int = 0) -> pd.DataFrame:
    """IQM and mean over seeds with 95% stratified-bootstrap intervals (rliable), one score per seed and level.

    The seed-level analysis of a registered comparison (issue #24): a run's score is its mean over the final
    evaluation's episodes; the bootstrap resamples seeds within each level (rliable's stratified bootstrap).

    :param scores: method -> ``(n_seeds, n_levels)`` score matrix.
    :param reps: bootstrap replicates.
    :param seed: seed of the bootstrap.
    :return: one row per method: ``iqm``, ``iqm_low``, ``iqm_high``, ``mean``, ``mean_low``, ``mean_high``, ``n_seeds``.
    """
    from rliable import library as rly
    from rliable import metrics

    for method, matrix in scores.items():
        if np.ndim(matrix) != 2 or np.size(matrix) == 0:
            raise ValueError(f"scores[{method!r}] must be a non-empty (seeds x levels) matrix, got shape {np.shape(matrix)}")

    def aggregates(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    intervals = _rliable_intervals(scores, aggregates, reps, False, seed, rly)
    rows = []
    for method, matrix in scores.items():
        point = aggregates(np.asarray(matrix, dtype=float))
        low, high = intervals[method]
        rows.append(
            {"method": method, "n_seeds": int(np.shape(matrix)[0]), "iqm": float(point[0]), "iqm_low": float(low[0]),
             "iqm_high": float(high[0]), "mean": float(point[1]), "mean_low": float(low[1]), "mean_high": float(high[1])}
        )  # fmt: skip
    return pd.DataFrame(rows)


def probability_of_improvement(
    x: np.ndarray, y: np.ndarray, reps: int = 2000, seed: int = 0, confidence: float = 0.95
) -> tuple[float, float, float]:
    """P(X > Y): the probability that a run of X scores above a run of Y, averaged over levels (rliable's
    ``probability_of_improvement``, Agarwal et al. 2021), with its stratified-bootstrap percentile interval
    (``confidence``: its size, 95 % by default).

    :param x: ``(n_seeds_x, n_levels)`` scores of method X.
    :param y: ``(n_seeds_y, n_levels)`` scores of method Y, the same levels.
    :return: ``(point, low, high)``.
    """
    from rliable import library as rly
    from rliable import metrics

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1] or not x.size or not y.size:
        raise ValueError(f"x and y must be (seeds x levels) matrices with the same levels, got {x.shape} and {y.shape}")
    point = float(metrics.probability_of_improvement(x, y))
    interval = _rliable_intervals(
        {"pair": (x, y)}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps, False, seed, rly, confidence
    )
    return point, float(interval["pair"][0, 0]), float(interval["pair"][1, 0])


def interval_of(function: Any, scores: tuple[np.ndarray, ...], reps: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """A scalar statistic of several (runs x tasks) score matrices with its 95% percentile interval from
    rliable's stratified bootstrap, every matrix resampled independently, runs within each task
    (``rliable.library.StratifiedIndependentBootstrap``, which ``get_interval_estimates`` uses for a tuple).

    :param function: ``function(*scores) -> float``.
    :param scores: the matrices (their run counts may differ).
    :return: ``(point, low, high)``.
    """
    from rliable import library as rly

    matrices = tuple(np.asarray(m, dtype=float) for m in scores)
    if not matrices or any(m.ndim != 2 or not m.size for m in matrices):
        raise ValueError(f"scores must be non-empty (runs x tasks) matrices, got shapes {[m.shape for m in matrices]}")
    interval = _rliable_intervals({"s": matrices}, lambda *m: np.array([function(*m)]), reps, False, seed, rly)
    return float(function(*matrices)), float(interval["s"][0, 0]), float(interval["s"][1, 0])


def iqm_with_ci(scores: np.ndarray, reps: int = 2000, seed: int = 0) -> tuple[float, float, float, str]:
    """IQM over a (runs x tasks) score matrix with a 95% stratified-bootstrap interval over runs; and how."""
    return interval_estimate(scores, "iqm", task_bootstrap=False, reps=reps, seed=seed)


def table1(run_df: pd.DataFrame, episodes: pd.DataFrame, methods: list[str], reps: int = 2000) -> tuple[pd.DataFrame, str]:
    """The Table-1 analog over complete runs: mean +- std over seeds of the last evaluation, IQM [95% CI] over its episodes.

    :param run_df: :func:`run_table`.
    :param episodes: the evaluation episodes.
    :param methods: the methods, in the order of the table.
    :param reps: bootstrap replicates of each interval.
    :return: ``(table, how the intervals were computed)``.
    """
    rows, how = [], ""
    complete = run_df[run_df.status == "complete"] if len(run_df) else run_df
    for method in methods:
        runs = complete[complete.method == method] if len(complete) else complete
        row: dict[str, Any] = {"method": method, "label": METHODS[method]["label"], "n_seeds": len(runs)}
        if len(runs):
            for key, scale in (("task_progress", 100.0), ("return", 1.0), ("success_rate", 100.0)):
                values = runs[key].to_numpy() * scale
                row[f"{key}_mean"] = float(values.mean())
                row[f"{key}_std"] = float(values.std())
            row["train_time_h"] = float(runs.train_time_s.mean() / 3600)
            row["steps_per_s"] = float(runs.steps_per_s.mean())
            row["timesteps"] = int(runs.timesteps.min())
            final = []
            for _, run in runs.iterrows():
                eps = episodes[
                    (episodes.method == method)
                    & (episodes.seed == run.seed)
                    & (episodes.kind == "eval")
                    & (episodes.timesteps == run.timesteps)
                ].sort_values("episode")
                final.append(eps)
            n_tasks = min(len(e) for e in final)
            if n_tasks > 0:
                for key, column, scale in (("return", "return", 1.0), ("task_progress", "task_progress", 100.0)):
                    scores = np.stack([e[column].to_numpy(dtype=float)[:n_tasks] * scale for e in final])
                    point, low, high, how = iqm_with_ci(scores, reps=reps)
                    row[f"{key}_iqm"], row[f"{key}_iqm_low"], row[f"{key}_iqm_high"] = point, low, high
        rows.append(row)
    return pd.DataFrame(rows), how


def time_to_progress(
    run_df: pd.DataFrame,
    evaluations: pd.DataFrame,
    methods: list[str],
    thresholds: tuple[float, ...] = PROGRESS_THRESHOLDS,
) -> pd.DataFrame:
    """Environment steps, wall-clock and CPU hours at which each complete run first reached a task progress.

    A run reaches ``threshold`` at its first periodic evaluation whose mean task progress is at least
    ``threshold``; the times are the run's cumulative ``wall_time_s`` and ``cpu_time_s`` there (both include
    the evaluations run so far; a resumed run's include its earlier attempts). Means are over the seeds
    that reached it.

    :param run_df: :func:`run_table` (its complete runs are used).
    :param evaluations: the evaluation points.
    :param methods: the methods, in order.
    :param thresholds: task-progress levels in (0, 1].
    :return: one row per (method, threshold): ``n_seeds``, ``n_reached``, ``steps``, ``wall_h``, ``cpu_h``
        (means over the seeds that reached it; NaN if none did; ``cpu_h`` NaN for CSVs without ``cpu_time_s``).
    """
    for threshold in thresholds:
        if not 0.0 < threshold <= 1.0:
            raise ValueError(f"thresholds must be in (0, 1], got {threshold!r}")
    complete = run_df[run_df.status == "complete"] if len(run_df) else pd.DataFrame(columns=["method", "seed"])
    n_seeds = complete.groupby("method").size()
    # each complete run's evaluations, in the order of run_df, by step
    order = complete[["method", "seed"]].reset_index(drop=True).rename_axis("run_order").reset_index()
    points = evaluations.merge(order, on=["method", "seed"]) if len(order) else evaluations.iloc[:0]
    points = points.sort_values(["run_order", "timesteps"], kind="stable")
    if "cpu_time_s" not in points:
        points = points.assign(cpu_time_s=np.nan)
    rows = []
    for threshold in thresholds:
        # the first evaluation of each run at the level, then the means over the runs that reached it
        first = points[points.mean_task_progress >= threshold].groupby("run_order", sort=True).head(1)
        reached = first.groupby("method").agg(
            n_reached=("seed", "size"),
            steps=("timesteps", lambda v: float(v.mean())),
            wall_h=("wall_time_s", lambda v: float(v.mean() / 3600)),
            cpu_h=("cpu_time_s", lambda v: float(v.mean() / 3600)),
        )
        for method in methods:
            row = reached.loc[method] if method in reached.index else None
            rows.append(
                {
                    "method": method,
                    "threshold": threshold,
                    "n_seeds": int(n_seeds.get(method, 0)),
                    "n_reached": 0 if row is None else int(row.n_reached),
                    **{key: float("nan") if row is None else float(row[key]) for key in ("steps", "wall_h", "cpu_h")},
                }
            )
    order_of = {method: i for i, method in enumerate(methods)}
    return pd.DataFrame(rows).sort_values("method", key=lambda m: m.map(order_of), kind="stable").reset_index(drop=True)


def _final_row(
    label: str, n_seeds: int, matrices: dict[str, np.ndarray], per_seed_success: list[float], reps: int
) -> dict[str, Any]:
    row: dict[str, Any] = {"label": label, "n_seeds": n_seeds, "n_episodes": matrices["return"].shape[1]}
    for key, scores in matrices.items():
        point, low, high, how = interval_estimate(scores, "mean", task_bootstrap=True, reps=reps)
        row[key], row[f"{key}_low"], row[f"{key}_high"] = point, low, high
        row["how"] = how
    row["success_per_seed"] = per_seed_success
    return row


def final_table(
    run_df: pd.DataFrame,
    episodes: pd.DataFrame,
    methods: list[str],
    references: dict[str, dict[str, Any]] | None = None,
    reps: int = 2000,
) -> pd.DataFrame:
    """The final evaluation (kind ``"final"`` episodes) of the complete runs, beside the reference policies.

    Return, task progress [%] and success [%]: the mean over seeds x episodes with its 95% interval
    (stratified bootstrap over seeds and landscapes); the success rate of every seed too. Only the episodes
    (landscapes) that every run of a method has are used.

    :param run_df: :func:`run_table`.
    :param episodes: the evaluation episodes.
    :param methods: the methods, in order (those without final episodes are left out).
    :param references: reference policy name -> :func:`excavation_env.policies.evaluate_excavation` result
        with ``"episodes"``, evaluated on the same landscapes; added as rows ``<name> policy``. With the
        planner (``"planner"``) among them, columns ``task_progress_of_planner`` and ``success_of_planner``
        give every row's mean as a percentage of the planner's.
    :param reps: bootstrap replicates of each interval.
    :return: one row per method and reference policy (empty if no run has a final evaluation).
    """
    rows = []
    complete = run_df[run_df.status == "complete"] if len(run_df) else run_df
    final = episodes[episodes.kind == "final"] if len(episodes) else episodes
    for method in methods:
        per_run = []
        for seed in complete[complete.method == method].seed if len(complete) else []:
            eps = final[(final.method == method) & (final.seed == seed)].sort_values("episode")
            if len(eps):
                per_run.append(eps.set_index("reset_seed"))
        if not per_run:
            continue
        landscapes = sorted(set.intersection(*(set(e.index) for e in per_run)))
        matrices = {
            key: np.stack([e.loc[landscapes, column].to_numpy(dtype=float) * scale for e in per_run])
            for key, column, scale in FINAL_SCORES
        }
        per_seed = [float(m.mean()) for m in matrices["success"]]
        row = _final_row(METHODS[method]["label"], len(per_run), matrices, per_seed, reps)
        rows.append({"method": method, **row})
    if rows:
        for name, result in (references or {}).items():
            eps = pd.DataFrame(result["episodes"])
            matrices = {key: eps[column].to_numpy(dtype=float)[None] * scale for key, column, scale in FINAL_SCORES}
            reference = _final_row(f"{name} policy", 1, matrices, [float(matrices["success"].mean())], reps)
            rows.append({"method": name, **reference})
    table = pd.DataFrame(rows)
    planner = table[table.method == PLANNER] if len(table) else table
    if len(planner):  # the level's practical ceiling (#12): each row's means as a fraction of the planner's
        for key in ("task_progress", "success"):
            ceiling = float(planner[key].iloc[0])
            table[f"{key}_of_planner"] = 100.0 * table[key] / ceiling if ceiling > 0 else np.nan
    return table


def q_gaps(evaluations: pd.DataFrame, methods: list[str]) -> pd.DataFrame:
    """Fig. 11 in numbers: Q estimate of the fixed initial states minus the discounted return obtained from them.

    :param evaluations: the evaluation points (all runs: complete and partial).
    :param methods: the methods, in order (those without Q estimates are left out).
    :return: per method: seeds, the last evaluation step with every seed, Q and discounted return there
        (means over seeds), their difference, and the largest difference of the seed means over training
        with its step.
    """
    rows = []
    for method in methods:
        data = evaluations[(evaluations.method == method)].dropna(subset=["q_estimate", "q_states_discounted_return"])
        if data.empty:
            continue
        n_seeds = data.seed.nunique()
        grouped = data.groupby("timesteps")
        mean = grouped[["q_estimate", "q_states_discounted_return"]].mean()
        full = grouped.seed.nunique() == n_seeds
        gap = mean.q_estimate - mean.q_states_discounted_return
        last = mean[full].index.max()
        rows.append(
            {
                "method": method,
                "label": METHODS[method]["label"] if method in METHODS else method,
                "n_seeds": n_seeds,
                "timesteps": int(last),
                "q_estimate": float(mean.loc[last, "q_estimate"]),
                "discounted_return": float(mean.loc[last, "q_states_discounted_return"]),
                "gap": float(gap.loc[last]),
                "max_gap": float(gap[full].max()),
                "max_gap_timesteps": int(gap[full].idxmax()),
            }
        )
    return pd.DataFrame(rows)


def seed_level_final(
    run_df: pd.DataFrame, methods: list[str], metric: str = "final_task_progress", reps: int = 2000
) -> pd.DataFrame:
    """The seed-level statistics of a comparison's final evaluation: per method the IQM and mean over seeds
    of ``metric`` (one score per run, :func:`seed_level_table`) and the probability that a run of the
    method scores above a run of each other method (:func:`probability_of_improvement`).

    :param run_df: :func:`run_table` (its complete runs with a final evaluation are used).
    :param methods: the methods, in order.
    :param metric: a column of ``run_df`` (``final_task_progress``, ``success_rate``, ...).
    :param reps: bootstrap replicates.
    :return: one row per method, with ``p_over_<other>``, ``p_over_<other>_low`` and ``_high`` columns.
    """
    if run_df.empty or metric not in run_df:
        return pd.DataFrame()
    complete = run_df[(run_df.status == "complete") & run_df[metric].notna()]
    scores = {
        method: rows[metric].to_numpy(dtype=float)[:, None]
        for method, rows in complete.groupby("method", sort=False)
        if method in methods
    }
    scores = {method: scores[method] for method in methods if method in scores}
    if not scores:
        return pd.DataFrame()
    table = seed_level_table(scores, reps=reps)
    for other in scores:
        pairs = [
            probability_of_improvement(scores[m], scores[other], reps=reps) if m != other else (np.nan,) * 3 for m in scores
        ]
        for suffix, values in zip(("", "_low", "_high"), zip(*pairs, strict=True), strict=True):
            table[f"p_over_{other}{suffix}"] = list(values)
    return table
