"""stats: time to a task progress, the bootstrap intervals (rliable, reproducible), seed-level IQM and P(X > Y)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import pandas as pd
import pytest

from sb3_qtopt.experiments import stats


def test_time_to_progress_takes_the_first_evaluation_at_the_level_and_says_never() -> None:
    rows = []
    for seed, progress in ((0, [0.3, 0.55, 0.85, 0.7]), (1, [0.6, 0.4, 0.6, 0.8]), (2, [0.1, 0.2, 0.3, 0.4])):
        for k, value in enumerate(progress):
            rows.append(
                {"method": "qtopt", "seed": seed, "timesteps": 100 * (k + 1), "mean_task_progress": value}
                | {"wall_time_s": 36.0 * (k + 1) * (seed + 1), "cpu_time_s": 18.0 * (k + 1)}
            )
    evaluations = pd.DataFrame(rows)
    run_df = pd.DataFrame({"method": ["qtopt"] * 3, "seed": [0, 1, 2], "status": ["complete"] * 3})
    table = stats.time_to_progress(run_df, evaluations, ["qtopt", "sac"]).set_index(["method", "threshold"])
    half = table.loc[("qtopt", 0.5)]
    # seed 0 at 200 steps, seed 1 at 100 (not its later dip), seed 2 never
    assert (half.n_seeds, half.n_reached) == (3, 2)
    assert half.steps == pytest.approx(150.0)
    assert half.wall_h == pytest.approx((72.0 + 72.0) / 2 / 3600) and half.cpu_h == pytest.approx((36.0 + 18.0) / 2 / 3600)
    high = table.loc[("qtopt", 0.8)]
    assert (high.n_reached, high.steps) == (2, 350.0)  # seed 1 reaches 0.8 exactly at 400 steps
    assert table.loc[("sac", 0.5)].n_seeds == 0 and np.isnan(table.loc[("sac", 0.5)].steps)
    with pytest.raises(ValueError, match="thresholds"):
        stats.time_to_progress(run_df, evaluations, ["qtopt"], thresholds=(80.0,))


def test_interval_estimates_are_reproducible_and_leave_the_global_rng_alone() -> None:
    scores = np.random.default_rng(0).normal(10.0, 2.0, size=(3, 40))
    np.random.seed(123)  # noqa: NPY002
    # numpy's stubs type get_state() as a dict; the default (legacy=True) call returns the legacy tuple
    before = cast("tuple[Any, ...]", np.random.get_state())[1].copy()  # noqa: NPY002
    first = stats.interval_estimate(scores, "mean", task_bootstrap=True)
    assert np.array_equal(cast("tuple[Any, ...]", np.random.get_state())[1], before)  # noqa: NPY002
    np.random.rand()  # noqa: NPY002 - another global state: the interval must not change
    assert stats.interval_estimate(scores, "mean", task_bootstrap=True) == first
    point, low, high, how = first
    assert how == "rliable" and point == pytest.approx(scores.mean()) and low < point < high
    # resampling the landscapes too widens the interval of the mean over runs only
    _, run_low, run_high, _ = stats.interval_estimate(scores, "mean", task_bootstrap=False)
    assert high - low > run_high - run_low
    iqm = stats.interval_estimate(scores, "iqm")
    assert iqm[0] == pytest.approx(np.sort(scores.ravel())[30:90].mean())
    with pytest.raises(ValueError, match="aggregate"):
        stats.interval_estimate(scores, "median")
    with pytest.raises(ValueError, match="scores"):
        stats.interval_estimate(np.zeros(5))


def test_seed_level_iqm_and_probability_of_improvement_come_from_rliable() -> None:
    rng = np.random.default_rng(1)
    outlier = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0], [100.0, 13.0]])  # 4 seeds x 2 levels
    table = stats.seed_level_table({"a": outlier, "b": outlier + 50.0}, reps=300).set_index("method")
    # the IQM of the 8 scores leaves out the 2 lowest and the 2 highest: (2 + 10 + 11 + 12) / 4
    assert table.loc["a", "iqm"] == pytest.approx(8.75) and table.loc["a", "mean"] == pytest.approx(outlier.mean())
    assert table.loc["b", "iqm"] == pytest.approx(58.75) and table.loc["a", "n_seeds"] == 4
    assert table.loc["a", "iqm_low"] <= 8.75 <= table.loc["a", "iqm_high"] < table.loc["b", "iqm_low"]
    assert stats.seed_level_table({"a": outlier}, reps=300).equals(stats.seed_level_table({"a": outlier}, reps=300))
    better, worse = rng.normal(10.0, 1.0, (5, 3)), rng.normal(0.0, 1.0, (5, 3))
    point, low, high = stats.probability_of_improvement(better, worse, reps=300)
    assert (point, low, high) == (1.0, 1.0, 1.0)  # every run of X above every run of Y, on every level
    assert stats.probability_of_improvement(worse, better, reps=300)[0] == 0.0
    assert stats.probability_of_improvement(worse, worse, reps=300)[0] == pytest.approx(0.5)  # ties count half
    mixed = stats.probability_of_improvement(better[:, :1], np.array([[9.0], [11.0], [30.0]]), reps=300)
    assert mixed[1] <= mixed[0] <= mixed[2] and 0.0 < mixed[0] < 1.0
    with pytest.raises(ValueError, match="same levels"):
        stats.probability_of_improvement(better, worse[:, :2])
    with pytest.raises(ValueError, match="seeds x levels"):
        stats.seed_level_table({"a": np.zeros(3)})
