"""report: tables, IQM, curves and the markdown page from a synthetic, partially finished sweep."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sb3_qtopt.experiments import report
from sb3_qtopt.experiments.callbacks import EPISODE_COLUMNS, SUMMARY_COLUMNS

N_EPISODES = 4
STEPS = (1000, 2000, 3000)


def _episode_returns(method_index: int, seed: int, step: int) -> np.ndarray:
    return np.arange(N_EPISODES) + 10.0 * method_index + seed + step / 1000.0


def _write_run(
    sweep: Path, method: str, method_index: int, seed: int, trial: int, complete: bool, steps: tuple[int, ...]
) -> None:
    seed_dir = sweep / "runs" / method / f"seed{seed}"
    folder = seed_dir / f"trial{trial}" / "algo" / "Excavation-v0_1"
    folder.mkdir(parents=True)
    summaries, episodes = [], []
    for k, step in enumerate(steps):
        returns = _episode_returns(method_index, seed, step)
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
    pd.DataFrame(summaries, columns=list(SUMMARY_COLUMNS)).to_csv(folder / "task_eval.csv", index=False)
    pd.DataFrame(episodes, columns=list(EPISODE_COLUMNS)).to_csv(folder / "task_eval_episodes.csv", index=False)
    if complete:
        marker = {
            "trial_number": trial,
            "key": f"{method}/seed{seed}",
            "run_dir": f"trial{trial}",
            "wall_time_s": 400.0,
            "final_return": summaries[-1]["mean_return"],
            "spec": {"protocol": "cpu", "env_kwargs_repr": {"image_size": "(36, 44)"}},
        }
        (seed_dir / "complete.json").write_text(json.dumps(marker))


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


def test_report_on_partial_sweep(sweep_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[str, int, int]] = []

    def fake_evaluate_policy(name: str, n_episodes: int, seed: int, **env_kwargs: object) -> dict:
        calls.append((name, n_episodes, seed))
        assert env_kwargs == {"image_size": (36, 44)}  # the sweep's env kwargs
        value = {"random": 1.0, "scripted": 20.0, "greedy": 12.0}[name]
        return {
            "policy": name,
            "n_episodes": n_episodes,
            "mean_return": value,
            "std_return": 0.5,
            "mean_task_progress": value / 25,
            "std_task_progress": 0.01,
            "success_rate": 0.0,
            "mean_length": 5.0,
        }

    import excavation_env.policies

    monkeypatch.setattr(excavation_env.policies, "evaluate_policy", fake_evaluate_policy)
    out = tmp_path / "results"
    argv = [str(sweep_dir), "--out", str(out), "--reference-episodes", "3", "--no-qmap"]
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

    text = (out / "README.md").read_text()
    assert "Runs: 5 of 12 expected complete" in text
    assert "partial: td3/seed2 (trial 9) reached 2000 steps" in text
    for key in ("qtopt/seed0", "sac/seed2", "td3/seed2"):
        assert key in text.split("missing:")[1].split("\n")[0]
    assert "94.8 ± 2.7" in text and "9.0 ± 6.6" in text  # the paper's table beside ours
    assert "| scripted | 3 | 20.00 ± 0.50" in text
    assert "not drawn, no runs of qtopt_maxmin_cat_cem_mean" in text

    # The reference policies are cached: a second report does not evaluate them again.
    n_calls = len(calls)
    assert n_calls == 3
    report.main(argv)
    assert len(calls) == n_calls


def test_report_on_empty_sweep_says_everything_is_missing(tmp_path: Path) -> None:
    (tmp_path / "sweep").mkdir()
    out = tmp_path / "out"
    assert report.main([str(tmp_path / "sweep"), "--out", str(out), "--reference-episodes", "0", "--no-qmap"]) == 0
    text = (out / "README.md").read_text()
    assert "Runs: 0 of 12 expected complete" in text
    with pytest.raises(ValueError, match="not a folder"):
        report.main([str(tmp_path / "nope"), "--out", str(out)])
