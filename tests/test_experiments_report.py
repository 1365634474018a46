"""report: tables, final evaluation, curves and the markdown page, from a synthetic, partially finished
sweep (the statistics and the plotting command have their own test modules)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

import excavation_env
from sb3_qtopt.experiments import dataset, report
from sb3_qtopt.experiments.callbacks import EPISODE_COLUMNS, SUMMARY_COLUMNS
from sb3_qtopt.experiments.runs import discover_runs, load_evaluations
from sb3_qtopt.experiments.trial import RegistrationRef, RunLayout, RunRecord, TrialSpec, spec_from_protocol

REF = RegistrationRef("test", "registrations/test.yml", "1" * 40)

N_EPISODES = 4
# Fewer bootstrap replicates than the report's 2,000: the intervals' arithmetic is what is under test here.
FAST = ["--bootstrap-reps", "200"]


def _read_page(path: Path) -> str:
    """The Markdown page with the tables' column padding collapsed (``to_markdown`` pads cells to equal widths)."""
    return re.sub(r" +", " ", path.read_text())


STEPS = (1000, 2000, 3000)


def _episode_returns(method_index: int, seed: int, step: int) -> np.ndarray:
    return np.arange(N_EPISODES) + 10.0 * method_index + seed + step / 1000.0


N_FINAL = 6
FINAL_SEED = 3_000_000


def _final_success(method_index: int, seed: int) -> np.ndarray:
    """Final-evaluation successes of a run: the first ``method_index + seed`` of the N_FINAL landscapes."""
    return (np.arange(N_FINAL) < method_index + seed).astype(float)


def _write_run(
    sweep: Path,
    method: str,
    method_index: int,
    seed: int,
    trial: int,
    complete: bool,
    steps: tuple[int, ...],
    final: bool = False,
    offset: float = 0.0,
    env_id: str = "Excavation-v0",
    code_commit: str = "c0de",
    env_version: str = excavation_env.__version__,
    spec: TrialSpec | None = None,
) -> None:
    """A run's CSVs as TaskEvalCallback writes them; ``offset`` shifts every return (a stale attempt's rows)."""
    if spec is None:
        spec = spec_from_protocol(
            method, seed, "cpu_long" if final else "cpu", read_yaml=False, registration=REF, env_id=env_id
        )
    layout = RunLayout(str(sweep), spec.run_id)
    folder = Path(layout.attempt_dir(trial)) / "algo" / "Excavation-v0_1"
    folder.mkdir(parents=True)
    Path(layout.spec_path).write_text(spec.to_json())
    summaries, episodes = [], []
    for k, step in enumerate(steps):
        returns = _episode_returns(method_index, seed, step) + offset
        progress = np.clip(returns / 40.0, 0, 1)
        for i, (ret, prog) in enumerate(zip(returns, progress, strict=True)):
            episodes.append(
                {
                    "timesteps": step,
                    "kind": "eval",
                    "episode": i,
                    "seed": 1_000_000 + i,
                    "return": ret,
                    "discounted_return": ret / 2,
                    "task_progress": prog,
                    "is_success": float(prog >= 0.9),
                    "length": 10,
                    "q_estimate": "",
                }
            )
        summaries.append(
            {
                "timesteps": step,
                "wall_time_s": 100.0 * (k + 1),
                "cpu_time_s": 90.0 * (k + 1),
                "eval_time_total_s": 10.0 * (k + 1),
                "n_episodes": N_EPISODES,
                "mean_return": returns.mean(),
                "std_return": returns.std(),
                "mean_task_progress": progress.mean(),
                "std_task_progress": progress.std(),
                "success_rate": float((progress >= 0.9).mean()),
                "mean_ep_length": 10.0,
                "n_q_states": 2,
                "q_estimate": 5.0 + k,
                "q_min": 5.0 + k,
                "q1": 5.5 + k,
                "q_states_return": 8.0,
                "q_states_discounted_return": 4.0,
            }
        )
    if final:
        successes = _final_success(method_index, seed)
        for i, success in enumerate(successes):
            episodes.append(
                {
                    "timesteps": steps[-1],
                    "kind": "final",
                    "episode": i,
                    "seed": FINAL_SEED + i,
                    "return": 10.0 + 10.0 * success,
                    "discounted_return": 5.0,
                    "task_progress": 0.5 + 0.45 * success,
                    "is_success": success,
                    "length": 20,
                    "q_estimate": "",
                }
            )
        final_row = {**summaries[-1], "n_episodes": N_FINAL, "success_rate": successes.mean()}
        final_row.update(
            mean_return=float(np.mean(10.0 + 10.0 * successes)), mean_task_progress=float(np.mean(0.5 + 0.45 * successes))
        )
        pd.DataFrame([final_row], columns=list(SUMMARY_COLUMNS)).to_csv(folder / "task_eval_final.csv", index=False)
    pd.DataFrame(summaries, columns=list(SUMMARY_COLUMNS)).to_csv(folder / "task_eval.csv", index=False)
    pd.DataFrame(episodes, columns=list(EPISODE_COLUMNS)).to_csv(folder / "task_eval_episodes.csv", index=False)
    if complete:
        machine = {"cpu": "Test CPU", "isa": "avx2"}
        record = RunRecord(spec, trial, 400.0, summaries[-1]["mean_return"], machine, [], code_commit, env_version)
        layout.write_record(record)


def _dataset(sweep: Path) -> str:
    """The dataset of a sweep folder (the report reads datasets only), next to it."""
    out = sweep.parent / f"{sweep.name}_dataset"
    dataset.export(str(sweep), str(out))
    return str(out)


@pytest.fixture
def sweep_dir(tmp_path: Path) -> Path:
    sweep = tmp_path / "sweep"
    for seed in (0, 1, 2):
        _write_run(sweep, "qtopt_maxmin_cat", 2, seed, trial=seed, complete=True, steps=STEPS)
    _write_run(sweep, "td3", 0, 0, trial=3, complete=True, steps=STEPS)
    _write_run(sweep, "td3", 0, 1, trial=4, complete=True, steps=STEPS)
    # td3/seed2: first attempt killed (trial 5, no marker), retry (trial 9) running: partial, newest attempt used
    _write_run(sweep, "td3", 0, 2, trial=5, complete=False, steps=STEPS[:1])
    _write_run(sweep, "td3", 0, 2, trial=9, complete=False, steps=STEPS[:2])
    # qtopt: nothing yet; sac: nothing at all
    return sweep


#: success per final-evaluation landscape of the fake reference policies
REFERENCE_SUCCESS = {
    "random": np.zeros(N_FINAL),
    "scripted": np.ones(N_FINAL),
    "greedy": np.arange(N_FINAL) % 2.0,
    "planner": np.ones(N_FINAL),
}


def _fake_reference_policies(
    monkeypatch: pytest.MonkeyPatch, env_kwargs_expected: dict[str, Any] | None = None
) -> list[tuple[str, int, int]]:
    """Record the reference-policy evaluations instead of running them (the planner is a factory, not a name)."""
    from excavation_env.planning import RolloutPlanner

    calls: list[tuple[str, int, int]] = []

    def fake_evaluate_excavation(
        policy: Any, n_episodes: int, seed: int, return_episodes: bool = False, **env_kwargs: object
    ) -> dict:
        name = "planner" if policy is RolloutPlanner else policy
        calls.append((name, n_episodes, seed))
        assert env_kwargs == (env_kwargs_expected or {"image_size": (36, 44)})  # the sweep's env kwargs
        value = {"random": 1.0, "scripted": 20.0, "greedy": 12.0, "planner": 22.0}[name]
        result = {
            "policy": "RolloutPlanner" if name == "planner" else name,
            "n_episodes": n_episodes,
            "mean_return": value,
            "std_return": 0.5,
            "mean_task_progress": value / 25,
            "std_task_progress": 0.01,
            "success_rate": 0.0,
            "mean_ep_length": 5.0,
        }
        if return_episodes:
            success = REFERENCE_SUCCESS[name][:n_episodes]
            result["episodes"] = [
                {
                    "seed": seed + i,
                    "return": value,
                    "discounted_return": value,
                    "task_progress": 0.9,
                    "is_success": ok,
                    "length": 5,
                }
                for i, ok in enumerate(success)
            ]
        return result

    import excavation_env.policies

    monkeypatch.setattr(excavation_env.policies, "evaluate_excavation", fake_evaluate_excavation)
    return calls


def test_report_on_partial_sweep(sweep_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:

    calls = _fake_reference_policies(monkeypatch)
    out = tmp_path / "results"
    argv = [_dataset(sweep_dir), "--out", str(out), *FAST, "--reference-episodes", "3", "--no-qmap"]
    assert report.main(argv) == 0

    evaluations = pd.read_csv(out / "evaluations.csv")
    assert len(evaluations) == 5 * len(STEPS) + 2  # every point of the 5 full runs + the partial retry's 2
    assert set(evaluations[evaluations.method == "td3"].trial) == {3, 4, 9}

    table = pd.read_csv(out / "table1.csv").set_index("method")
    assert table.loc["qtopt_maxmin_cat", "n_seeds"] == 3
    assert table.loc["td3", "n_seeds"] == 2  # the partial run is not in the table
    assert table.loc["sac", "n_seeds"] == 0 and table.loc["qtopt", "n_seeds"] == 0
    finals = np.array([_episode_returns(2, seed, 3000).mean() for seed in (0, 1, 2)])
    assert table.loc["qtopt_maxmin_cat", "return_mean"] == pytest.approx(finals.mean())
    assert table.loc["qtopt_maxmin_cat", "return_std"] == pytest.approx(finals.std())
    assert table.loc["qtopt_maxmin_cat", "train_time_h"] == pytest.approx((300.0 - 30.0) / 3600)
    # IQM over seeds x final episodes: the middle half of the 12 scores, with an interval around it.
    scores = np.sort(np.concatenate([_episode_returns(2, seed, 3000) for seed in (0, 1, 2)]))
    assert table.loc["qtopt_maxmin_cat", "return_iqm"] == pytest.approx(scores[3:9].mean())
    low, high = table.loc["qtopt_maxmin_cat", ["return_iqm_low", "return_iqm_high"]]
    assert low <= scores[3:9].mean() <= high and low < high

    for name in ("curves_table1.png", "q_estimates.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    # Fig. 8-10 compare Qt-Opt variants of which only one has runs: not drawn, and said so.
    assert not [p for p in out.glob("curves_fig*.png")]

    text = _read_page(out / "README.md")
    assert "Runs: 5 of 12 expected complete" in text
    assert "partial: td3/seed2 (trial 9) reached 2000 steps" in text
    for key in ("qtopt/seed0", "sac/seed2", "td3/seed2"):
        assert key in text.split("missing:")[1].split("\n")[0]
    assert "94.8 ± 2.7" in text and "9.0 ± 6.6" in text  # the paper's table beside ours
    assert "| scripted | 3 | 20.00 ± 0.50" in text
    # Fig. 9 was not asked for (--methods table1): no note about it
    assert "Fig. 10" not in text and "not drawn, no runs of qtopt_maxmin_cat_cem_mean" not in text

    # The reference policies are cached: a second report does not evaluate them again.
    n_calls = len(calls)
    assert n_calls == 3
    report.main(argv)
    assert len(calls) == n_calls
    # asked for, a figure that cannot be drawn is noted
    report.main([*argv, "--methods", "table1", "fig9"])
    text = _read_page(out / "README.md")
    assert "not drawn, no runs of qtopt_maxmin_cat_cem_mean" in text and "Fig. 10" not in text


def test_report_on_empty_sweep_says_everything_is_missing(tmp_path: Path) -> None:
    (tmp_path / "sweep").mkdir()
    out = tmp_path / "out"
    empty = _dataset(tmp_path / "sweep")
    assert report.main([empty, "--out", str(out), *FAST, "--reference-episodes", "0", "--no-qmap"]) == 0
    text = _read_page(out / "README.md")
    assert "Runs: 0 of 12 expected complete" in text
    with pytest.raises(ValueError, match="is not a dataset"):
        report.main([str(tmp_path / "nope"), "--out", str(out), *FAST])
    with pytest.raises(ValueError, match="--bootstrap-reps must be >= 1, got 0"):
        report.main([empty, "--out", str(out), "--bootstrap-reps", "0"])


def test_a_complete_run_is_read_from_its_finishing_attempt_only(tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    # trial 2 was killed after two evaluations and resumed as trial 6, which finished: its CSVs hold every row;
    # trial 2's rows (shifted by +100 here) must not be read
    _write_run(sweep, "qtopt", 1, 0, trial=2, complete=False, steps=STEPS[:2], offset=100.0)
    _write_run(sweep, "qtopt", 1, 0, trial=6, complete=True, steps=STEPS)
    # and a later attempt that did not finish (e.g. failed as stale while trial 6 still ran): complete.json decides
    _write_run(sweep, "qtopt", 1, 0, trial=9, complete=False, steps=STEPS[:1], offset=200.0)
    # partial: killed (trial 3, two evaluations), retry running (trial 8, one evaluation so far): the newest is read
    _write_run(sweep, "sac", 3, 1, trial=3, complete=False, steps=STEPS[:2])
    _write_run(sweep, "sac", 3, 1, trial=8, complete=False, steps=STEPS[:1], offset=100.0)
    runs = discover_runs(str(sweep))
    assert [(r.method, r.status, r.trial) for r in runs] == [("qtopt", "complete", 6), ("sac", "partial", 8)]
    evaluations, episodes, finals = load_evaluations(runs)
    qtopt = evaluations[evaluations.method == "qtopt"]
    assert list(qtopt.timesteps) == list(STEPS)
    np.testing.assert_allclose(qtopt.mean_return, [_episode_returns(1, 0, s).mean() for s in STEPS])
    assert len(episodes[episodes.method == "qtopt"]) == len(STEPS) * N_EPISODES and finals.empty
    # the dataset gives the report the same frames, value for value (the CSV cells are kept as written: a
    # float that pandas' default parser reads 1 ulp off must be read off by the same ulp again)
    csv_path = next((sweep / "runs").rglob("trial6/**/task_eval.csv"))
    csv_path.write_text(csv_path.read_text().replace(",8.0,", ",0.36666666666666664,"))
    evaluations, episodes, finals = load_evaluations(runs)
    loaded = dataset.load(_dataset(sweep))
    assert [(r.method, r.status, r.trial) for r in loaded.runs] == [("qtopt", "complete", 6), ("sac", "partial", 8)]
    for from_dataset, from_sweep in zip(loaded.frames(loaded.runs), (evaluations, episodes, finals), strict=True):
        pd.testing.assert_frame_equal(from_dataset, from_sweep)
    # a sweep continued in a fresh clone (its earlier runs only in the dataset) keeps them on export
    fresh = tmp_path / "fresh"
    _write_run(fresh, "td3", 0, 0, trial=1, complete=True, steps=STEPS)
    dataset.export(str(fresh), str(tmp_path / "sweep_dataset"))
    merged = dataset.load(str(tmp_path / "sweep_dataset"))
    assert sorted((r.method, r.status) for r in merged.runs) == [
        ("qtopt", "complete"),
        ("sac", "partial"),
        ("td3", "complete"),
    ]
    assert set(merged.evaluations.method) == {"qtopt", "sac", "td3"}


def test_report_of_a_long_sweep_shows_the_final_evaluation_beside_the_reference_policies(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep = tmp_path / "sweep"
    for index, method in enumerate(("qtopt_maxmin_cat", "qtopt", "td3", "sac")):
        for seed in (0, 1):
            _write_run(sweep, method, index, seed, trial=10 * index + seed, complete=True, steps=STEPS, final=True)
    calls = _fake_reference_policies(monkeypatch)
    out = tmp_path / "results"
    argv = [_dataset(sweep), "--out", str(out), *FAST, "--reference-episodes", "3", "--no-qmap", "--seeds", "0", "1"]
    assert report.main(argv) == 0
    # the reference policies ran on the final evaluation's landscapes (and on the periodic ones, 3 episodes)
    assert {(n, e, s) for n, e, s in calls} == {
        (n, e, s) for n in ("random", "scripted", "greedy") for e, s in ((3, 1_000_000), (N_FINAL, FINAL_SEED))
    }

    final = pd.read_csv(out / "final.csv").set_index("method")
    for index, method in enumerate(("qtopt_maxmin_cat", "qtopt", "td3", "sac")):
        successes = np.stack([_final_success(index, seed) for seed in (0, 1)]) * 100
        row = final.loc[method]
        assert (row.n_seeds, row.n_episodes) == (2, N_FINAL)
        assert row.success == pytest.approx(successes.mean())
        assert row.success_low <= row.success <= row.success_high
        assert row["return"] == pytest.approx(np.mean(10.0 + 10.0 * successes / 100))
    assert final.loc["scripted", "success"] == 100.0 and final.loc["random", "success"] == 0.0
    assert final.loc["greedy", "success"] == pytest.approx(50.0) and final.loc["greedy", "n_seeds"] == 1
    assert final.loc["greedy", "success_low"] < 50.0 < final.loc["greedy", "success_high"]  # landscapes resampled

    runs = pd.read_csv(out / "runs.csv").set_index(["method", "seed"])
    assert runs.loc[("sac", 1), "final_success_rate"] == pytest.approx(_final_success(3, 1).mean())

    text = _read_page(out / "README.md")
    assert "Protocol `cpu_long`" in text
    assert "## Final evaluation on unseen landscapes" in text and "seeds 3,000,000 to 3,000,005" in text
    assert "| scripted policy" in text and "100.0 [100.0, 100.0]" in text
    assert "| 33 / 50 " in text and "| 50 / 67 " in text  # td3's and sac's success per seed
    # time to a progress: td3's synthetic progress (0.56) is at 50% from the first evaluation, sac's (0.81) at
    # 80%; qtopt_maxmin_cat's (0.06) never gets there
    times = pd.read_csv(out / "progress_times.csv").set_index(["method", "threshold"])
    assert times.loc[("td3", 0.5), "steps"] == 1000.0 and times.loc[("td3", 0.5), "cpu_h"] == pytest.approx(90.0 / 3600)
    assert times.loc[("td3", 0.8), "n_reached"] == 0 and times.loc[("sac", 0.8), "n_reached"] == 2
    assert times.loc[("qtopt_maxmin_cat", 0.5), "n_reached"] == 0
    assert "## Time to reach a task progress" in text and "never" in text
    # Fig. 11 for every method with Q estimates, and its numbers
    assert (out / "q_estimates.png").read_bytes()[:4] == b"\x89PNG"
    gaps = pd.read_csv(out / "q_gaps.csv").set_index("method")
    assert set(gaps.index) == {"qtopt_maxmin_cat", "qtopt", "td3", "sac"}
    assert gaps.loc["qtopt", "gap"] == pytest.approx((5.0 + 2) - 4.0)  # Q of the last evaluation - discounted return
    assert (gaps.n_seeds == 2).all() and (gaps.timesteps == STEPS[-1]).all()


def test_report_with_sweeps_merges_ablation_runs_and_the_main_sweep_wins(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    main_sweep, ablations = tmp_path / "sweep", tmp_path / "ablations"
    for index, method in enumerate(("qtopt_maxmin_cat", "qtopt")):
        for seed in (0, 1):
            _write_run(main_sweep, method, index, seed, trial=10 * index + seed, complete=True, steps=STEPS, final=True)
    for seed in (0, 1):
        _write_run(ablations, "qtopt_maxmin_cat_eps_scaled", 2, seed, trial=seed, complete=True, steps=STEPS, final=True)
    # a (method, seed) that the main sweep has too: the main sweep's run is the one reported
    _write_run(ablations, "qtopt_maxmin_cat", 0, 0, trial=7, complete=True, steps=STEPS, final=True, offset=100.0)
    _fake_reference_policies(monkeypatch)
    # Only the ablations' models are in this checkout: the main sweep's diagnostics come from an earlier report.
    for run in discover_runs(str(ablations)):
        (Path(run.folder) / "Excavation-v0.zip").touch()
    out = tmp_path / "results"
    out.mkdir()
    # qtopt seed 0's row is of its trial (10); seed 1's is of another attempt (trial 99), which is not this run
    earlier = [
        {"method": "qtopt", "seed": s, "trial": t, "at_bounds": 0.5, "action_std_over_states": 0.1, "first_action": "[0]"}
        for s, t in ((0, 10), (1, 99))
    ]
    earlier[0]["action_std_over_states"] = 0.36666666666666664  # pandas' default parser reads it 1 ulp off
    pd.DataFrame(earlier).to_csv(out / "actions.csv", index=False)

    def fake_action_diagnostics(runs: list, *args: object) -> pd.DataFrame:
        rows = [(r.method, r.seed) for r in runs if r.status == "complete" and r.model_path]
        return pd.DataFrame(
            [{"method": m, "seed": s, "at_bounds": 1.0, "action_std_over_states": 0.0, "first_action": "[1]"} for m, s in rows]
        )

    monkeypatch.setattr(report, "action_diagnostics", fake_action_diagnostics)
    argv = [
        _dataset(main_sweep),
        "--with-datasets",
        _dataset(ablations),
        "--out",
        str(out),
        *FAST,
        "--reference-episodes",
        "3",
    ]
    argv += ["--no-qmap", "--seeds", "0", "1", "--methods", "table1", "ablations"]
    assert report.main(argv) == 0
    actions = pd.read_csv(out / "actions.csv")
    assert list(zip(actions.method, actions.seed, strict=True)) == [
        ("qtopt", 0),
        ("qtopt_maxmin_cat_eps_scaled", 0),
        ("qtopt_maxmin_cat_eps_scaled", 1),
    ]  # by method and seed; qtopt_maxmin_cat has neither a model nor an earlier row
    assert actions.loc[0, "at_bounds"] == 0.5 and (actions.loc[1:, "at_bounds"] == 1.0).all()
    # the kept row is rewritten unchanged: its float to the last digit, its trial as an integer
    kept = next(csv.DictReader((out / "actions.csv").read_text().splitlines()))
    assert (kept["action_std_over_states"], kept["trial"]) == ("0.36666666666666664", "10")

    runs = pd.read_csv(out / "runs.csv").set_index(["method", "seed"])
    assert set(runs.index) == {(m, s) for m in ("qtopt_maxmin_cat", "qtopt", "qtopt_maxmin_cat_eps_scaled") for s in (0, 1)}
    assert runs.loc[("qtopt_maxmin_cat", 0), "trial"] == 0  # not the ablation sweep's trial 7
    evaluations = pd.read_csv(out / "evaluations.csv")
    proposed = evaluations[(evaluations.method == "qtopt_maxmin_cat") & (evaluations.seed == 0)]
    assert proposed.mean_return.max() < 100.0  # none of the duplicate's shifted rows
    final = pd.read_csv(out / "final.csv").set_index("method")
    eps_scaled = np.stack([_final_success(2, seed) for seed in (0, 1)]).mean() * 100
    assert final.loc["qtopt_maxmin_cat_eps_scaled", "success"] == pytest.approx(eps_scaled)
    # the ablations' curves are drawn; Fig. 8 would only repeat the Table 1 figure's two methods
    assert (out / "curves_ablations.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "curves_table1.png").exists() and not (out / "curves_fig8.png").exists()
    text = _read_page(out / "README.md")
    assert "epsilon scaled to the image" in text and "curves_ablations.png" in text
    assert "separate critic networks: not drawn" not in text  # a missing ablation is in the missing list
    note = text.split("No action diagnostics for ")[1].split(":")[0]
    assert sorted(note.split(", ")) == ["qtopt/seed1", "qtopt_maxmin_cat/seed0", "qtopt_maxmin_cat/seed1"]
    # an unreadable earlier actions.csv loses nothing else: it is noted, and the computed rows are written
    (out / "actions.csv").write_text('method,seed\n"unclosed')
    assert report.main(argv) == 0
    assert "could not be read" in _read_page(out / "README.md")
    assert len(pd.read_csv(out / "actions.csv")) == 2
    assert "qtopt_maxmin_cat_separate/seed0" in text.split("missing:")[1].split("\n")[0]

    with pytest.raises(ValueError, match="no-such-folder"):
        report.main([_dataset(main_sweep), "--with-datasets", str(tmp_path / "no-such-folder"), "--out", str(out), *FAST])


def test_q_gaps_leave_out_partial_runs(sweep_dir: Path, tmp_path: Path) -> None:
    # td3 seed 2 is partial (2 of 3 evaluations): with it, "the last step every seed reached" would be 2,000
    out = tmp_path / "results"
    assert report.main([_dataset(sweep_dir), "--out", str(out), *FAST, "--reference-episodes", "0", "--no-qmap"]) == 0
    gaps = pd.read_csv(out / "q_gaps.csv").set_index("method")
    assert gaps.loc["td3", "n_seeds"] == 2 and gaps.loc["td3", "timesteps"] == STEPS[-1]


def test_report_of_an_order_sweep_reruns_references_on_its_level_beside_the_planner(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep = tmp_path / "sweep"
    for index, method in enumerate(("qtopt_maxmin_cat", "td3")):
        for seed in (0, 1):
            _write_run(sweep, method, index, seed, 10 * index + seed, True, STEPS, final=True, env_id="ExcavationOrder-v0")
    # the references must run on ExcavationOrder-v0's pile, which the runs' own env kwargs do not hold
    calls = _fake_reference_policies(monkeypatch, {"pile_shape": "trenches", "image_size": (36, 44)})
    out = tmp_path / "results"
    argv = [
        _dataset(sweep),
        "--out",
        str(out),
        *FAST,
        "--reference-episodes",
        "3",
        "--no-qmap",
        "--seeds",
        "0",
        "1",
        "--planner",
    ]
    assert report.main(argv) == 0
    # the planner runs on the final evaluation's landscapes only (it takes seconds per episode)
    assert ("planner", N_FINAL, FINAL_SEED) in calls and ("planner", 3, 1_000_000) not in calls

    final = pd.read_csv(out / "final.csv").set_index("method")
    assert final.loc["planner", "label"] == "planner policy" and final.loc["planner", "success"] == 100.0
    td3_success = np.stack([_final_success(1, seed) for seed in (0, 1)]).mean()
    assert final.loc["td3", "success_of_planner"] == pytest.approx(100.0 * td3_success)
    # the synthetic final progress is 0.5 + 0.45 * success; every fake reference episode has 0.9
    assert final.loc["td3", "task_progress_of_planner"] == pytest.approx(100.0 * (0.5 + 0.45 * td3_success) / 0.9)
    assert final.loc["greedy", "success_of_planner"] == pytest.approx(50.0)
    text = _read_page(out / "README.md")
    assert text.startswith("# Results: the paper's comparison on ExcavationOrder-v0")
    assert "| planner policy " in text and "task progress / planner's [%]" in text

    calls.clear()  # cached per policy: a second report evaluates nothing again
    assert report.main(argv) == 0 and calls == []


def test_report_prints_the_registration_and_refuses_mixed_code_or_cpus(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep = tmp_path / "sweep"
    for seed in (0, 1):
        _write_run(sweep, "qtopt", 1, seed, trial=seed, complete=True, steps=STEPS, final=True)
    _fake_reference_policies(monkeypatch)
    out = tmp_path / "results"
    argv = ["--out", str(out), *FAST, "--reference-episodes", "3", "--no-qmap"]
    assert report.main([_dataset(sweep), *argv]) == 0
    text = _read_page(out / "README.md")
    assert (
        f"Registration: `registrations/test.yml` at commit `{REF.commit}`. Code: commit `c0de`. CPU type: Test CPU / avx2."
        in text
    )
    assert "Warning" not in text
    # a registered comparison gets the seed-level statistics: one method here, so no P(X > Y) column
    seed_level = pd.read_csv(out / "seed_level.csv")
    progress = [0.5 + 0.45 * _final_success(1, seed).mean() for seed in (0, 1)]
    assert seed_level.loc[0, "mean"] == pytest.approx(np.mean(progress)) and seed_level.loc[0, "n_seeds"] == 2
    assert "## Seed-level statistics (rliable)" in text
    # code that no commit holds is said loudly
    dirty = tmp_path / "dirty"
    for seed in (0, 1):
        _write_run(dirty, "qtopt", 1, seed, trial=seed, complete=True, steps=STEPS, final=True, code_commit="c0de-dirty")
    assert report.main([_dataset(dirty), *argv]) == 0
    assert "**Warning: the runs' code (c0de-dirty) is not a commit.**" in _read_page(out / "README.md")
    # a run of the same comparison on other code: refused, or reported with a loud warning
    _write_run(sweep, "qtopt", 1, 2, trial=2, complete=True, steps=STEPS, final=True, code_commit="beef")
    with pytest.raises(ValueError, match="mixes 2 code versions \\(beef, c0de\\)"):
        report.main([_dataset(sweep), *argv])
    assert report.main([_dataset(sweep), *argv, "--allow-mixed"]) == 0
    assert "**Warning: this comparison mixes 2 code versions (beef, c0de).**" in _read_page(out / "README.md")


def test_report_of_a_registration_takes_its_methods_labels_and_seeds_as_committed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import yaml
    from test_experiments_registration import EXAMPLE, committed_registration

    from sb3_qtopt.experiments import protocols
    from sb3_qtopt.experiments.registration import load_registration

    for name in ("qtopt_maxmin_cat", "sac"):  # the report's registry gets the registration's methods
        monkeypatch.setitem(protocols.METHODS, name, protocols.METHODS[name])
    monkeypatch.setitem(protocols.FIGURES, "registered", {})
    content = yaml.safe_load(EXAMPLE.read_text())
    del content["tuning"]
    content["methods"]["sac"]["label"] = "SAC, registered"
    content["seeds"] = [0, 1, 2]
    path = committed_registration(tmp_path, content)
    specs = load_registration(str(path)).trials()
    sweep = tmp_path / "sweep"
    for spec in specs[:-1]:  # sac seed 2 is missing
        _write_run(sweep, spec.method, 1, spec.seed, spec.seed, True, STEPS, final=True, spec=spec)
    results = path.parent.parent / "results" / "example"  # the dataset lives in the registration's repository
    dataset.export(str(sweep), str(results))
    _fake_reference_policies(monkeypatch)
    out = tmp_path / "out"
    assert report.main([str(results), "--out", str(out), *FAST, "--reference-episodes", "3", "--no-qmap"]) == 0
    text = _read_page(out / "README.md")
    assert "Runs: 5 of 6 expected complete; missing: sac/seed2." in text  # the registration's seeds and methods
    assert "| SAC, registered " in text and (out / "curves_registered.png").read_bytes()[:4] == b"\x89PNG"
    assert "Registration: `registrations/example.yml` at commit" in text
    assert "P(> sac)" in text and "P(> qtopt_maxmin_cat)" in text
    # one table per registered metric (the example registers last_task_progress and last_success_rate)
    assert "`last_task_progress` [%]:" in text and "`last_success_rate` [%]:" in text
    seed_level = pd.read_csv(out / "seed_level.csv")
    assert list(dict.fromkeys(seed_level.metric)) == ["last_task_progress", "last_success_rate"]


def test_a_report_is_one_level_of_a_dataset_of_several(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    sweep = tmp_path / "sweep"
    for env_id, offset in (("Excavation-v0", 0.0), ("ExcavationOrder-v0", 100.0)):
        for seed in (0, 1):
            _write_run(sweep, "qtopt", 1, seed, trial=seed, complete=True, steps=STEPS, env_id=env_id, offset=offset)
    out = tmp_path / "results"
    argv = [_dataset(sweep), "--out", str(out), *FAST, "--reference-episodes", "0", "--no-qmap", "--action-states", "0"]
    with pytest.raises(ValueError, match="2 levels \\['Excavation-v0', 'ExcavationOrder-v0'\\]: choose one with --level"):
        report.main(argv)
    assert report.main([*argv, "--level", "ExcavationOrder-v0"]) == 0
    evaluations = pd.read_csv(out / "evaluations.csv")
    assert len(evaluations) == 2 * len(STEPS) and evaluations.mean_return.min() > 100.0  # that level's runs only
    assert _read_page(out / "README.md").startswith("# Results: the paper's comparison on ExcavationOrder-v0")
    with pytest.raises(ValueError, match="--level 'Excavation-v1'"):
        report.main([*argv, "--level", "Excavation-v1"])


def test_report_warns_when_the_installed_env_is_another_version_than_the_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sweep = tmp_path / "sweep"
    for seed in (0, 1):
        _write_run(sweep, "qtopt", 1, seed, trial=seed, complete=True, steps=STEPS, final=True, env_version="0.9")
    _fake_reference_policies(monkeypatch)
    out = tmp_path / "results"
    assert report.main([_dataset(sweep), "--out", str(out), *FAST, "--reference-episodes", "3", "--no-qmap"]) == 0
    text = _read_page(out / "README.md")
    installed = excavation_env.__version__
    assert (
        f"**Warning:** the runs recorded excavation_env 0.9; the reference policies ran on the installed {installed}" in text
    )
    with pytest.raises(ValueError, match="'ExcavationNope-v3' is not registered"):
        report._env_version_notes([], "ExcavationNope-v3")


def test_report_keeps_earlier_diagnostics_when_the_models_are_not_in_the_checkout(sweep_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "results"
    out.mkdir()
    pd.DataFrame(
        [{"method": "td3", "seed": 0, "at_bounds": 1.0, "action_std_over_states": 0.0, "first_action": "[-1. 1. 1.]"}]
    ).to_csv(out / "actions.csv", index=False)
    (out / report.QMAP_NAME).write_bytes(b"\x89PNG fake")
    (out / report.QMAP_COMMAND).write_text(json.dumps({"seed": 0, "command": "python -m sb3_qtopt.experiments.qmap m.zip"}))
    assert report.main([_dataset(sweep_dir), "--out", str(out), *FAST, "--reference-episodes", "0"]) == 0
    text = _read_page(out / "README.md")
    assert "| td3 " in text.split("## Actions of the final policies")[1] and "kept from an earlier report" in text
    assert f"]({report.QMAP_NAME})" in text and "Made by `python -m sb3_qtopt.experiments.qmap m.zip`" in text
