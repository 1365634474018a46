"""Tests of sb3_qtopt.experiments.comparison: the when_qtopt reading rule, on small synthetic datasets."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from sb3_qtopt.experiments import comparison, dataset, stats
from sb3_qtopt.experiments.callbacks import SUMMARY_COLUMNS
from sb3_qtopt.experiments.registration import load_registration

LEVELS = list(comparison.ONE_STEP_FRACTION)
REPS = 50  # the registered 10,000 only in the command's default
N_STEPS = 20_000

REGISTRATION = """\
name: when_qtopt
hypotheses:
  - {id: H1, statement: SAC beats QtOpt + maxmin + CAT on Excavation-v0.}
methods:
  qtopt_maxmin_cat: {algo: qtopt, label: QtOpt + maxmin + CAT, hyperparams: {critic_regularizer: cat}}
  qtopt_maxmin: {algo: qtopt, label: QtOpt + maxmin, hyperparams: {critic_regularizer: null}}
  sac: {algo: sac, label: SAC, hyperparams: {}}
  td3: {algo: td3, label: TD3, levels: [Excavation-v0], hyperparams: {}}
  sac_shared_cnn: {algo: sac, label: SAC shared, levels: [Excavation-v0], hyperparams: {}}
levels: [Excavation-v0, ExcavationTrench80cm-v0, ExcavationTrench100cm-v0, ExcavationOrder-v1]
seeds: [0, 1, 2, 3, 4]
run: {n_timesteps: 20000, eval_freq: 2500, n_eval_episodes: 10, n_q_states: 20, final_n_eval_episodes: 100}
metrics: [final_task_progress, final_success_rate, last_q_gap]
reading_rule: |
  (the registered fractions, as the rule writes them) Excavation-v0 0.020,
  ExcavationTrench80cm-v0 0.150, ExcavationTrench100cm-v0 0.390, ExcavationOrder-v1 0.473. The value-measure
  fraction (0.10, 0.36, 0.26, 0.56).
compute_plan: none
"""


def write_registration(folder: Path) -> str:
    """The test's registration text as ``folder/when_qtopt.yml``; its path."""
    path = folder / "when_qtopt.yml"
    path.write_text(REGISTRATION)
    return str(path)


@pytest.fixture
def registration_path(tmp_path: Path) -> str:
    return write_registration(tmp_path)


def _base(method: str, level: str) -> float:
    """Task progress (%) of a default synthetic cell: QtOpt ahead of SAC by 40 * m_l pp."""
    m = comparison.ONE_STEP_FRACTION[level]
    return {"sac": 60.0, "qtopt_maxmin_cat": 50.0 + 40.0 * m, "qtopt_maxmin": 45.0 + 40.0 * m}.get(method, 55.0)


def write_dataset(
    folder: Path,
    progress: dict[tuple[str, str], list[float]] | None = None,
    success: dict[tuple[str, str], list[float]] | None = None,
    gap: dict[tuple[str, str], list[float]] | None = None,
    drop: set[tuple[str, str, int]] = frozenset(),  # type: ignore[assignment]
    exploration: float = 0.4,
    hyperparams: dict[str, dict[str, Any]] | None = None,
    selection_commit: str = "",
) -> str:
    """A dataset with the schema of sb3_qtopt.experiments.dataset: every registered cell with 5 runs (unless
    dropped), scores given per (method, level) or the defaults (+- seed spread); ``hyperparams``: more of a
    method's hyperparameters in its runs' specs, and ``selection_commit`` theirs."""
    spread = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    runs, evaluations = [], []
    for method in ("qtopt_maxmin_cat", "qtopt_maxmin", "sac", "td3", "sac_shared_cnn"):
        for level in LEVELS if method not in ("td3", "sac_shared_cnn") else LEVELS[:1]:
            tp = (progress or {}).get((method, level), list(_base(method, level) + spread))
            sr = (success or {}).get((method, level), [50.0 + s for s in spread])
            qg = (gap or {}).get((method, level), [1.0 + 0.1 * s for s in spread])
            for seed in range(5):
                if (method, level, seed) in drop:
                    continue
                run_id = f"{level}/{method}/seed{seed}"
                spec = {
                    "phase": "evaluation",
                    "method": method,
                    "env_id": level,
                    "seed": seed,
                    "hyperparams": {
                        **({"exploration_fraction": exploration} if method.startswith("qtopt") else {}),
                        **(hyperparams or {}).get(method, {}),
                    },
                }
                runs.append({**dict.fromkeys(dataset.RUN_COLUMNS, ""), "method": method, "seed": seed,
                             "status": "complete", "trial": seed, "run_id": run_id, "folder": run_id,
                             "wall_time_s": "100.0", "env_id": level, "cpu": "Test CPU", "cpu_types": "Test CPU",
                             "code_commit": "c0de", "registration": "when_qtopt",
                             "registration_path": "registrations/when_qtopt.yml", "registration_commit": "4e9",
                             "selection_commit": selection_commit, "spec": json.dumps(spec, sort_keys=True)})  # fmt: skip
                row = dict.fromkeys(SUMMARY_COLUMNS, 0.0)
                tags = {"method": method, "seed": seed, "status": "complete", "trial": seed, "run_id": run_id}
                periodic = {**row, "timesteps": N_STEPS, "n_episodes": 10, "q_estimate": 5.0 + qg[seed],
                            "q_states_discounted_return": 5.0, **tags, "kind": "periodic"}  # fmt: skip
                final = {**row, "timesteps": N_STEPS, "n_episodes": 100, "mean_task_progress": tp[seed] / 100.0,
                         "success_rate": sr[seed] / 100.0, **tags, "kind": "final"}  # fmt: skip
                evaluations += [periodic, final]
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(runs, columns=dataset.RUN_COLUMNS).to_csv(folder / "runs.csv", index=False)
    columns = [*SUMMARY_COLUMNS, *dataset.TAGS, "run_id", "kind"]
    pd.DataFrame(evaluations, columns=columns).to_csv(folder / "evaluations.csv", index=False)
    pd.DataFrame(columns=[*dataset.TAGS, "run_id"]).to_csv(folder / "episodes.csv", index=False)
    meta = {"format": 1, "name": "when_qtopt", "source": "synthetic", "protocol_name": "when_qtopt",
            "protocol": {}, "code_commit": "c0de"}  # fmt: skip
    (folder / "sweep.json").write_text(json.dumps(meta))
    return str(folder)


def analyse(folder: str, registration_path: str, **kwargs: Any) -> comparison.Comparison:
    return comparison.analyse(dataset.load(folder), load_registration(registration_path), reps=REPS, **kwargs)


def _hypothesis(result: comparison.Comparison, hid: str) -> pd.Series:
    return result.hypotheses.set_index("id").loc[hid]


def _pair(result: comparison.Comparison, level: str, x: str, y: str, metric: str = "final_task_progress") -> pd.Series:
    p = result.pairs
    return p[(p.level == level) & (p.x == x) & (p.y == y) & (p.metric == metric)].iloc[0]


def _flat(value: float) -> list[float]:
    return [value] * 5


def test_verdict_reads_the_interval_at_the_right_end() -> None:
    # an interval straddling 0.5 is no difference, whichever side the point or either end is on
    # (fails if "ahead" is read from the upper end, or "behind" from the lower one)
    assert comparison.verdict(0.51, 0.9, "X", "Y") == "X ahead of Y"
    assert comparison.verdict(0.1, 0.49, "X", "Y") == "Y ahead of X"
    assert comparison.verdict(0.3, 0.9, "X", "Y") == comparison.NO_DIFFERENCE
    assert comparison.verdict(0.1, 0.7, "X", "Y") == comparison.NO_DIFFERENCE
    assert comparison.verdict(0.5, 0.8, "X", "Y") == comparison.NO_DIFFERENCE  # "above 0.5", strictly
    assert comparison.slope_verdict(0.1, 3.0) == "supported"
    assert comparison.slope_verdict(-3.0, -0.1) == "contradicted"
    assert comparison.slope_verdict(-1.0, 5.0) == "not shown"
    assert comparison.slope_verdict(-5.0, 1.0) == "not shown"
    # the robustness checks (leave-one-level-out and value-measure points) must share the interval's sign
    assert comparison.slope_verdict(0.1, 3.0, [1.0, 2.0, 0.5]) == "supported"
    assert comparison.slope_verdict(0.1, 3.0, [1.0, -0.1, 0.5]) == comparison.NOT_ROBUST
    assert comparison.slope_verdict(-3.0, -0.1, [-1.0, -2.0]) == "contradicted"
    assert comparison.slope_verdict(-3.0, -0.1, [-1.0, 0.0]) == comparison.NOT_ROBUST
    assert comparison.slope_verdict(-1.0, 3.0, [1.0, 2.0]) == "not shown"


def test_which_algorithm_when_ahead_behind_and_no_difference(tmp_path: Path, registration_path: str) -> None:
    # the default cells: SAC 60 %, QtOpt + maxmin + CAT 50 + 40 m_l, QtOpt + maxmin 45 + 40 m_l (+- 2 per seed)
    result = analyse(write_dataset(tmp_path / "d"), registration_path)
    behind = _pair(result, "Excavation-v0", "qtopt_maxmin_cat", "sac")  # 50.8 against 60
    assert behind.p < 0.5 and behind.verdict == "SAC ahead of QtOpt + maxmin + CAT"
    ahead = _pair(result, "ExcavationOrder-v1", "qtopt_maxmin_cat", "sac")  # 68.9 against 60
    assert ahead.p > 0.5 and ahead.verdict == "QtOpt + maxmin + CAT ahead of SAC"
    level = _pair(result, "ExcavationTrench100cm-v0", "qtopt_maxmin", "sac")  # 60.6 against 60: overlapping runs
    assert level.p_low < 0.5 < level.p_high and level.verdict == comparison.NO_DIFFERENCE
    # the cells: IQM of the 5 runs (rliable), intervals around it
    cell = result.cells.set_index(["level", "method"]).loc[("ExcavationOrder-v1", "qtopt_maxmin_cat")]
    assert cell.final_task_progress_iqm == pytest.approx(50.0 + 40.0 * 0.473)
    assert cell.final_task_progress_iqm_low < cell.final_task_progress_iqm < cell.final_task_progress_iqm_high
    lines = comparison.which_when(result)
    assert len(lines) == 4 and "SAC ahead of QtOpt + maxmin + CAT" in lines[0]
    assert "P(QtOpt + maxmin + CAT > SAC) = 0.00" in lines[0] and "5 and 5 runs" in lines[0]


def test_h1_h3_h4_branches(tmp_path: Path, registration_path: str) -> None:
    result = analyse(write_dataset(tmp_path / "default"), registration_path)
    assert _hypothesis(result, "H1").reading == "H1 holds"  # P(SAC > CAT) on Excavation-v0: SAC 60 against 50.8
    assert _hypothesis(result, "H1").value > 0.5
    assert _hypothesis(result, "H3").reading == "CAT improves"  # CAT 5 pp above maxmin on every level
    assert _hypothesis(result, "H4").reading == comparison.NO_DIFFERENCE  # the same gaps
    # CAT worse than maxmin on every level, CAT ahead of SAC on Excavation-v0, maxmin's gap larger
    progress = {("qtopt_maxmin_cat", level): [40.0, 41.0, 42.0, 43.0, 44.0] for level in LEVELS}
    progress[("qtopt_maxmin_cat", "Excavation-v0")] = [70.0, 71.0, 72.0, 73.0, 74.0]
    gap = {("qtopt_maxmin", level): [3.0, 3.1, 3.2, 3.3, 3.4] for level in LEVELS}
    result = analyse(write_dataset(tmp_path / "other", progress=progress, gap=gap), registration_path)
    assert _hypothesis(result, "H1").reading == "H1 reversed"
    assert _hypothesis(result, "H3").reading == "CAT hurts"
    assert _hypothesis(result, "H4").reading == "CAT reduces the overestimation"
    assert _hypothesis(result, "H4").value > 0.5  # P(gap of maxmin > gap of CAT)
    # no difference on Excavation-v0 between SAC and CAT: H1 not shown; CAT's gap the larger one
    progress = {("qtopt_maxmin_cat", "Excavation-v0"): [58.0, 59.0, 60.0, 61.0, 62.0]}
    gap = {("qtopt_maxmin_cat", level): [3.0, 3.1, 3.2, 3.3, 3.4] for level in LEVELS}
    result = analyse(write_dataset(tmp_path / "third", progress=progress, gap=gap), registration_path)
    assert _hypothesis(result, "H1").verdict == comparison.NO_DIFFERENCE
    assert _hypothesis(result, "H1").reading == "H1 not shown"
    assert _hypothesis(result, "H4").reading == "CAT increases it"
    # maxmin's gap larger, but CAT's IQM gap below 0 on Order-v1: not "reduces" (fails if the level check is
    # left out, or read from maxmin's gaps)
    gap = {("qtopt_maxmin", level): [3.0, 3.1, 3.2, 3.3, 3.4] for level in LEVELS}
    gap[("qtopt_maxmin_cat", "ExcavationOrder-v1")] = [-0.5, -0.4, -0.3, -0.2, -0.1]
    result = analyse(write_dataset(tmp_path / "under", gap=gap), registration_path)
    assert _hypothesis(result, "H4").value > 0.5
    assert _hypothesis(result, "H4").reading == ("CAT turns overestimation into underestimation there: `ExcavationOrder-v1`")
    cell = result.cells.set_index(["level", "method"]).loc[("ExcavationOrder-v1", "qtopt_maxmin_cat")]
    # the Q estimate and the return reported separately (q = 5 + gap, return 5)
    assert cell.last_q_estimate_iqm == pytest.approx(4.7) and cell.last_q_return_iqm == pytest.approx(5.0)


def test_the_slope_of_a_constructed_case(tmp_path: Path, registration_path: str) -> None:
    # every run of a cell scores the same: D_l = 25 m_l - 3 exactly for CAT, -10 m_l + 1 for maxmin, so the
    # slope is known, and an interval that resamples runs within cells has no width (one that resampled
    # runs across levels, or the levels themselves, would have)
    m = comparison.ONE_STEP_FRACTION
    progress = {("sac", level): _flat(50.0) for level in LEVELS}
    progress.update({("qtopt_maxmin_cat", level): _flat(47.0 + 25.0 * m[level]) for level in LEVELS})
    progress.update({("qtopt_maxmin", level): _flat(51.0 - 10.0 * m[level]) for level in LEVELS})
    result = analyse(write_dataset(tmp_path / "d", progress=progress), registration_path)
    slopes = result.slopes.set_index(["variant", "x"])
    h2a = slopes.loc[("qtopt_maxmin_cat", "one-step")]
    assert h2a.b == pytest.approx(25.0) and h2a.b_low == pytest.approx(25.0) and h2a.b_high == pytest.approx(25.0)
    assert h2a.verdict == "supported"
    h2b = slopes.loc[("qtopt_maxmin", "one-step")]
    assert h2b.b == pytest.approx(-10.0) and h2b.verdict == "contradicted"
    # the check: the same D_l on the value-measure fractions (fails if the one-step x is used for it, or
    # the value measure for H2)
    d = [25.0 * m[level] - 3.0 for level in LEVELS]
    expected = np.polyfit([comparison.VALUE_FRACTION[level] for level in LEVELS], d, 1)[0]
    check = slopes.loc[("qtopt_maxmin_cat", "value measure")]
    assert check.b == pytest.approx(expected) and abs(expected - 25.0) > 1.0 and check.verdict == ""
    differences = result.differences[result.differences.variant == "qtopt_maxmin_cat"]
    assert differences.d.to_numpy() == pytest.approx(d)
    assert differences.d_low.to_numpy() == pytest.approx(d) and differences.d_high.to_numpy() == pytest.approx(d)
    # with spread within the cells, the interval has width and holds the point; a flat D_l is "not shown"
    noisy = {("qtopt_maxmin_cat", level): [40.0, 50.0, 60.0, 70.0, 45.0] for level in LEVELS}
    result = analyse(write_dataset(tmp_path / "noisy", progress=noisy), registration_path)
    h2a = result.slopes.set_index(["variant", "x"]).loc[("qtopt_maxmin_cat", "one-step")]
    assert h2a.b_low < h2a.b < h2a.b_high and h2a.b == pytest.approx(0.0, abs=1e-9)
    assert h2a.verdict == "not shown"


def test_the_stopping_rule_reads_the_seeds_complete_everywhere(tmp_path: Path, registration_path: str) -> None:
    # seeds 0-2 complete in every cell; seed 3 only for SAC and CAT on Excavation-v0; seed 4 nowhere. SAC far
    # ahead in seeds 0-2, behind in seed 3: read with seed 3, H1 would not be shown
    progress = {("sac", "Excavation-v0"): [80.0, 81.0, 82.0, 10.0, 0.0],
                ("qtopt_maxmin_cat", "Excavation-v0"): [50.0, 51.0, 52.0, 90.0, 0.0]}  # fmt: skip
    drop = {(m, lv, s) for m in ("qtopt_maxmin_cat", "qtopt_maxmin", "sac") for lv in LEVELS for s in (3, 4)}
    drop |= {(m, "Excavation-v0", s) for m in ("td3", "sac_shared_cnn") for s in (3, 4)}
    drop -= {("sac", "Excavation-v0", 3), ("qtopt_maxmin_cat", "Excavation-v0", 3)}
    folder = write_dataset(tmp_path / "d", progress=progress, drop=drop)
    result = analyse(folder, registration_path)
    assert result.seeds_read == [0, 1, 2]
    assert result.left_out == ["qtopt_maxmin_cat/Excavation-v0/seed3", "sac/Excavation-v0/seed3"]
    assert set(result.scores.seed) == {0, 1, 2}
    assert _hypothesis(result, "H1").reading == "H1 holds"  # 3 vs 3 runs, SAC above every CAT run
    assert _pair(result, "Excavation-v0", "sac", "qtopt_maxmin_cat").n_x == 3
    out = tmp_path / "out"
    comparison.write(result, str(out), "cmd")
    text = (out / "README.md").read_text()
    assert "the seeds complete for every method and level: [0, 1, 2] (k = 3)" in text
    assert "| SAC | 3 / 5 | 3 / 5 | 3 / 5 | 3 / 5 |" in text
    left = "left out by the stopping rule until their seed is complete everywhere (2): "
    assert left + "qtopt_maxmin_cat/Excavation-v0/seed3, sac/Excavation-v0/seed3." in text
    assert "Missing runs (26):" in text and "sac/Excavation-v0/seed3" not in text.split("Missing runs")[1].split("\n")[0]
    assert "k = 3 of the 5 registered seeds" in comparison.paragraph(result, "r.md")


def test_a_partial_dataset_withholds_verdicts_below_three_seeds(tmp_path: Path, registration_path: str) -> None:
    # seed 2 missing in one cell: only seeds 0 and 1 are complete everywhere, too few for any verdict
    folder = write_dataset(tmp_path / "d", drop={("sac", "ExcavationOrder-v1", 2)})
    result = analyse(folder, registration_path)
    assert result.seeds_read == [0, 1] and len(result.left_out) == 70 - 2 * 14 - 1
    assert _pair(result, "Excavation-v0", "qtopt_maxmin_cat", "sac").verdict == comparison.TOO_FEW
    assert _pair(result, "Excavation-v0", "qtopt_maxmin_cat", "sac").n_y == 2
    for hid in ("H1", "H2a", "H2b", "H3", "H4"):
        assert _hypothesis(result, hid).verdict == comparison.TOO_FEW
    assert result.default["method"] is None
    out = tmp_path / "out"
    comparison.write(result, str(out), "cmd")
    text = (out / "README.md").read_text()
    assert "Missing runs (1): sac/ExcavationOrder-v1/seed2." in text
    assert "a departure from the registered rule, which reads any k" in text
    # seed 0 missing somewhere: nothing is read yet
    assert analyse(write_dataset(tmp_path / "e", drop={("td3", "Excavation-v0", 0)}), registration_path).seeds_read == []


def test_a_final_evaluation_at_another_step_count_is_refused(tmp_path: Path, registration_path: str) -> None:
    folder = write_dataset(tmp_path / "d")
    evaluations = pd.read_csv(Path(folder) / "evaluations.csv")
    evaluations.loc[(evaluations.kind == "final") & (evaluations.run_id == "Excavation-v0/sac/seed1"), "timesteps"] = 5000
    evaluations.to_csv(Path(folder) / "evaluations.csv", index=False)
    with pytest.raises(ValueError, match="Excavation-v0/sac/seed1: its final evaluation is at 5000 steps"):
        analyse(folder, registration_path)


def test_success_is_marked_floored_or_saturated_only_when_every_run_is(tmp_path: Path, registration_path: str) -> None:
    methods = ("qtopt_maxmin_cat", "qtopt_maxmin", "sac")
    success = {(m, "ExcavationTrench80cm-v0"): _flat(0.0) for m in methods}
    success.update({(m, "ExcavationTrench100cm-v0"): _flat(100.0) for m in methods})
    # on Order-v1 one method is at 0 % in every run but the others are not: read by the rule
    success.update({("sac", "ExcavationOrder-v1"): _flat(0.0)})
    result = analyse(write_dataset(tmp_path / "d", success=success), registration_path)
    assert result.floors == {"Excavation-v0": "", "ExcavationTrench80cm-v0": "floored",
                             "ExcavationTrench100cm-v0": "saturated", "ExcavationOrder-v1": ""}  # fmt: skip
    pairs = result.pairs[result.pairs.metric == "final_success_rate"]
    assert set(pairs.level) == {"Excavation-v0", "ExcavationOrder-v1"}
    assert _pair(result, "ExcavationOrder-v1", "qtopt_maxmin", "sac", "final_success_rate").verdict == (
        "QtOpt + maxmin ahead of SAC"
    )
    out = tmp_path / "out"
    comparison.write(result, str(out), "cmd")
    text = (out / "README.md").read_text()
    assert "Success is floored on this level (0 % in every run of every method): no verdict on it." in text
    assert "Success is saturated on this level (100 % in every run" in text


def test_default_configuration_follows_h3(tmp_path: Path, registration_path: str) -> None:
    result = analyse(write_dataset(tmp_path / "improves", exploration=0.1), registration_path)
    assert result.default == {"method": "qtopt_maxmin_cat", "because": "CAT improves", "exploration_fraction": "0.1"}
    # CAT no different from maxmin: the cheaper maxmin
    progress = {("qtopt_maxmin_cat", level): list(45.0 + 40.0 * comparison.ONE_STEP_FRACTION[level]
                                                  + np.array([-2.0, -1.0, 0.0, 1.0, 2.0])) for level in LEVELS}  # fmt: skip
    result = analyse(write_dataset(tmp_path / "same", progress=progress, exploration=1.0), registration_path)
    assert result.default == {"method": "qtopt_maxmin", "because": comparison.NO_DIFFERENCE, "exploration_fraction": "1.0"}


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


def test_the_command_regenerates_byte_identical_files_and_docs_blocks(
    tmp_path: Path, registration_path: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = write_dataset(tmp_path / "d")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("# Project\n\n## Where things stand\n\nOld.\n\n## Python\n\nCode.\n")
    (tmp_path / "docs" / "results.md").write_text("# Results\n\n## Summary\n\nText.\n")
    argv = [folder, "--registration", registration_path, "--out", "docs/results_when_qtopt",
            "--bootstrap-reps", str(REPS), "--write-docs", "--tuning-dataset", folder]  # fmt: skip
    assert comparison.main(argv) == 0
    first = _digests(tmp_path / "docs" / "results_when_qtopt")
    docs = [(tmp_path / "README.md").read_text(), (tmp_path / "docs" / "results.md").read_text()]
    assert comparison.main(argv) == 0
    assert _digests(tmp_path / "docs" / "results_when_qtopt") == first
    assert [(tmp_path / "README.md").read_text(), (tmp_path / "docs" / "results.md").read_text()] == docs
    readme = docs[0]
    assert readme.count("<!-- begin generated: when-qtopt -->") == 1
    assert readme.index("<!-- end generated: when-qtopt -->") < readme.index("## Python")
    assert "(docs/results_when_qtopt/README.md)" in readme and "(results_when_qtopt/README.md)" in docs[1]
    assert "SAC ahead of QtOpt + maxmin + CAT" in readme
    report = (tmp_path / "docs" / "results_when_qtopt" / "README.md").read_text()
    assert "Registration: `registrations/when_qtopt.yml` at commit `4e9`. Code: commit `c0de`. CPU type: Test CPU." in report
    assert {"README.md", "cells.csv", "pairs.csv", "slopes.csv", "hypotheses.csv", comparison.FIGURE} <= set(first)
    assert "These are the registered rule's verdicts." in readme and "Warning" not in readme
    # runs of another code commit than the tuning phase's, reported with --allow-mixed: the docs say so
    (tmp_path / "tuning").mkdir()
    runs = pd.read_csv(Path(folder) / "runs.csv", dtype=str, keep_default_na=False).assign(code_commit="beef")
    runs.to_csv(tmp_path / "tuning" / "runs.csv", index=False)
    assert comparison.main([*argv[:-1], str(tmp_path / "tuning"), "--allow-mixed"]) == 0
    readme = (tmp_path / "README.md").read_text()
    assert "**Warning: the evaluation runs' code commit(s) ['c0de'] are not the tuning phase's ['beef']" in readme
    assert "Not the registered comparison" in readme and "These are the registered rule's verdicts." not in readme


def test_refuses_mixed_cpu_types_and_another_rule(tmp_path: Path, registration_path: str) -> None:
    folder = write_dataset(tmp_path / "d")
    runs = pd.read_csv(Path(folder) / "runs.csv", dtype=str, keep_default_na=False)
    runs.loc[3, "cpu_types"] = "Other CPU"
    runs.to_csv(Path(folder) / "runs.csv", index=False)
    with pytest.raises(ValueError, match="CPU types"):
        analyse(folder, registration_path)
    assert any("Warning" in note for note in analyse(folder, registration_path, allow_mixed=True).notes)
    other = tmp_path / "rule" / "when_qtopt.yml"
    other.parent.mkdir()
    other.write_text(REGISTRATION.replace("ExcavationOrder-v1 0.473", "ExcavationOrder-v1 0.600"))
    with pytest.raises(ValueError, match=r"ExcavationOrder-v1 0\.473"):
        analyse(folder, str(other))


def test_refuses_final_evaluations_off_the_registered_landscapes(tmp_path: Path, registration_path: str) -> None:
    folder = Path(write_dataset(tmp_path / "d"))
    tags = {"method": "sac", "seed": 0, "status": "complete", "trial": 0, "run_id": "Excavation-v0/sac/seed0"}

    def episodes(start: int) -> None:
        rows = [{**tags, "kind": "final", "reset_seed": start + i, "task_progress": 0.6} for i in range(100)]
        pd.DataFrame(rows).to_csv(folder / "episodes.csv", index=False)

    episodes(3_000_000)  # the registered landscapes: accepted
    assert len(analyse(str(folder), registration_path).scores) == 70
    episodes(5_000_000)  # the tuning phase's
    with pytest.raises(ValueError, match=r"registered landscapes 3000000\.\.3000099"):
        analyse(str(folder), registration_path)


def test_write_docs_needs_runs(tmp_path: Path, registration_path: str) -> None:
    folder = write_dataset(
        tmp_path / "d", drop={(m, lv, s) for m in comparison.METHODS_OF_RULE for lv in LEVELS for s in range(5)}
    )
    readme = tmp_path / "README.md"
    readme.write_text("# Project\n")
    argv = [folder, "--registration", registration_path, "--out", str(tmp_path / "out"), "--bootstrap-reps", "5",
            "--write-docs", "--readme", str(readme), "--results-doc", str(readme), "--tuning-dataset", folder]  # fmt: skip
    with pytest.raises(ValueError, match=r"no seed of when_qtopt complete for every method and level yet \(k = 0\)"):
        comparison.main(argv)
    assert readme.read_text() == "# Project\n"
    assert "Missing runs (70)" in (tmp_path / "out" / "README.md").read_text()
    # seeds 0-3 complete everywhere, seed 4 not: an interim report, until the sweep is declared stopped
    folder = write_dataset(tmp_path / "e", drop={("td3", "Excavation-v0", 4)})
    argv[0], argv[-1] = folder, folder
    with pytest.raises(ValueError, match=r"an interim report \(k = 4 of 5"):
        comparison.main(argv)
    assert readme.read_text() == "# Project\n"
    assert "**Interim report: the sweep has not finished (k = 4 of 5" in (tmp_path / "out" / "README.md").read_text()
    assert comparison.main([*argv, "--stopped"]) == 0
    assert "k = 4 of the 5 registered seeds: the stopping rule" in readme.read_text()
    assert "Interim report" not in (tmp_path / "out" / "README.md").read_text()


def test_which_when_uses_the_bonferroni_interval(tmp_path: Path, registration_path: str) -> None:
    # the 8 which-when verdicts at 99.375 %, H1 (the same runs, reversed) at 95 % (fails if one size is used
    # for both)
    progress = {("qtopt_maxmin_cat", "Excavation-v0"): [55.0, 58.0, 61.0, 64.0, 67.0]}  # overlapping SAC's 58-62
    result = analyse(write_dataset(tmp_path / "d", progress=progress), registration_path)
    which = _pair(result, "Excavation-v0", "qtopt_maxmin_cat", "sac")
    h1 = _pair(result, "Excavation-v0", "sac", "qtopt_maxmin_cat")
    assert which.confidence == pytest.approx(1 - 0.05 / 8) and h1.confidence == 0.95
    cells = [
        comparison._matrix(result.scores, m, ["Excavation-v0"], "final_task_progress")[0] for m in ("sac", "qtopt_maxmin_cat")
    ]
    sac_scores, cat_scores = cells
    wide = comparison.stats.probability_of_improvement(sac_scores, cat_scores, reps=REPS, seed=0, confidence=1 - 0.05 / 8)
    narrow = comparison.stats.probability_of_improvement(sac_scores, cat_scores, reps=REPS, seed=0)
    assert (h1.p_low, h1.p_high) == pytest.approx(narrow[1:]) and wide[1] < narrow[1] < narrow[2] < wide[2]
    wide_which = comparison.stats.probability_of_improvement(
        cat_scores, sac_scores, reps=REPS, seed=0, confidence=1 - 0.05 / 8
    )
    assert (which.p_low, which.p_high) == pytest.approx(wide_which[1:])


def test_h2_not_robust_when_a_check_disagrees(tmp_path: Path, registration_path: str) -> None:
    # D_l rises with m_l on three levels, but Trench100cm (m 0.39) is far below: the interval over the within-cell
    # spread is above 0, yet the slope without Order-v1 is negative (fails if the checks are ignored)
    m = comparison.ONE_STEP_FRACTION
    d = {"Excavation-v0": 0.0, "ExcavationTrench80cm-v0": 5.0, "ExcavationTrench100cm-v0": -5.0, "ExcavationOrder-v1": 40.0}
    progress = {("sac", level): _flat(50.0) for level in LEVELS}
    progress.update({("qtopt_maxmin_cat", level): _flat(50.0 + d[level]) for level in LEVELS})
    result = analyse(write_dataset(tmp_path / "d", progress=progress), registration_path)
    slopes = result.slopes.set_index(["variant", "x"])
    assert slopes.loc[("qtopt_maxmin_cat", "one-step")].b_low > 0
    assert slopes.loc[("qtopt_maxmin_cat", "one-step, without `ExcavationOrder-v1` (point)")].b < 0
    assert _hypothesis(result, "H2a").verdict == comparison.NOT_ROBUST
    trench = slopes.loc[("qtopt_maxmin_cat", "one-step, trench levels only")]
    expected = np.polyfit([m[lv] for lv in comparison.TRENCH_LEVELS], [d[lv] for lv in comparison.TRENCH_LEVELS], 1)[0]
    assert trench.b == pytest.approx(expected) and trench.verdict == ""


def test_method_failures_score_the_random_policy(tmp_path: Path, registration_path: str) -> None:
    folder = Path(write_dataset(tmp_path / "d"))
    runs = pd.read_csv(folder / "runs.csv", dtype=str, keep_default_na=False)
    for run_id in ("Excavation-v0/sac/seed0", "Excavation-v0/sac/seed4", "Excavation-v0/td3/seed4"):
        runs.loc[runs.run_id == run_id, "status"] = "failed"
    runs.to_csv(folder / "runs.csv", index=False)
    failures = ["Excavation-v0/sac/seed0", "Excavation-v0/td3/seed4"]
    result = analyse(str(folder), registration_path, method_failures=failures)
    sac = result.scores[(result.scores.method == "sac") & (result.scores.level == "Excavation-v0")].set_index("seed")
    random = comparison.random_policy_scores()["Excavation-v0"]["final_task_progress"]
    # seed 0 (the method's failure) scores the random policy and counts as run; seed 4 (not named: the
    # infrastructure's) is missing, so by the stopping rule seeds 0-3 are read
    assert result.seeds_read == [0, 1, 2, 3]
    assert "td3/Excavation-v0/seed4 (method failure)" in result.left_out  # a later seed's, not a complete run
    assert list(sac.index) == [0, 1, 2, 3] and sac.final_task_progress[0] == pytest.approx(random) and sac.failed[0]
    assert 0 < random < 10 and any("Excavation-v0/sac/seed0 failed because of the method" in n for n in result.notes)
    out = tmp_path / "out"
    comparison.write(result, str(out), "cmd")
    assert "scored as the random policy on their level): sac/Excavation-v0/seed0." in (out / "README.md").read_text()
    with pytest.raises(ValueError, match="the run is complete"):
        analyse(str(folder), registration_path, method_failures=["Excavation-v0/sac/seed2"])
    with pytest.raises(ValueError, match="not run"):
        analyse(str(folder), registration_path, method_failures=["nope"])


def test_the_committed_registration_is_the_rule_this_module_applies(tmp_path: Path) -> None:
    # the report reads registrations/when_qtopt.yml itself: its methods, levels and the fractions its rule
    # writes out must pass check_registration (a check written against the test's text alone once refused it)
    committed = load_registration(str(Path(__file__).parents[1] / "registrations" / "when_qtopt.yml"))
    comparison.check_registration(committed)
    result = comparison.analyse(dataset.load(write_dataset(tmp_path / "d")), committed, reps=REPS)
    assert len(result.scores) == 70 and result.default["method"] == "qtopt_maxmin_cat"
    changed = committed.reading_rule.replace("0.10, 0.36, 0.26, 0.56", "0.10, 0.36, 0.26, 0.57")
    with pytest.raises(ValueError, match="value-measure fractions"):
        comparison.check_registration(dataclasses.replace(committed, reading_rule=changed))


#: the tuning section of a tuned variant of the test's registration
TUNING = """\
tuning:
  seeds: [100]
  levels: [Excavation-v0, ExcavationOrder-v1]
  settings:
    qtopt_maxmin_cat: [{exploration_fraction: 0.4}, {exploration_fraction: 0.1}]
    qtopt_maxmin: [{exploration_fraction: 0.4}, {exploration_fraction: 0.1}]
    sac: [{ent_coef: auto}, {ent_coef: auto_0.1}]
    td3: [{noise_std: 0.1}, {noise_std: 0.2}]
    sac_shared_cnn: [{ent_coef: auto}, {ent_coef: auto_0.1}]
  selection_rule: {metric: final_task_progress, aggregate: mean}
"""
#: tuning scores (task progress, %) per (method, setting): (Excavation-v0, ExcavationOrder-v1). The mean decides:
#: QtOpt + maxmin + CAT's setting 0 is best on Excavation-v0 alone and setting 1 on the mean; SAC's tie goes to
#: setting 0, listed first
TUNING_SCORES = {
    ("qtopt_maxmin_cat", 0): (80.0, 20.0), ("qtopt_maxmin_cat", 1): (70.0, 40.0),
    ("qtopt_maxmin", 0): (60.0, 30.0), ("qtopt_maxmin", 1): (50.0, 30.0),
    ("sac", 0): (90.0, 10.0), ("sac", 1): (10.0, 90.0),
    ("td3", 0): (4.0, 4.0), ("td3", 1): (78.0, 5.0),
    ("sac_shared_cnn", 0): (85.0, 20.0), ("sac_shared_cnn", 1): (88.0, 20.0),
}  # fmt: skip
SELECTED: dict[str, dict[str, Any]] = {
    "qtopt_maxmin_cat": {"exploration_fraction": 0.1}, "qtopt_maxmin": {"exploration_fraction": 0.4},
    "sac": {"ent_coef": "auto"}, "td3": {"noise_std": 0.2}, "sac_shared_cnn": {"ent_coef": "auto_0.1"},
}  # fmt: skip


def tuned_registration(tmp_path: Path) -> tuple[str, str]:
    """The test's registration with a tuning phase, committed in a new repository, and its complete tuning
    phase's dataset (:data:`TUNING_SCORES`): their paths."""
    from test_experiments_git import run_git as git

    repo = tmp_path / "repo"
    repo.mkdir()
    git(repo, "init", "-q")
    path = repo / "when_qtopt.yml"
    path.write_text(REGISTRATION + TUNING)
    git(repo, "add", "when_qtopt.yml")
    git(repo, "commit", "-q", "-m", "register")
    registration = load_registration(str(path))
    runs, evaluations = [], []
    for trial, spec in enumerate(registration.trials("tuning")):
        assert spec.setting is not None
        score = TUNING_SCORES[(spec.method, spec.setting)][registration.tuning.levels.index(spec.env_id)]  # type: ignore[union-attr]
        runs.append({**dict.fromkeys(dataset.RUN_COLUMNS, ""), "method": spec.method, "seed": spec.seed,
                     "status": "complete", "trial": trial, "run_id": spec.run_id, "folder": spec.run_id,
                     "env_id": spec.env_id, "cpu": "Test CPU", "cpu_types": "Test CPU", "code_commit": "c0de",
                     "spec": spec.to_json()})  # fmt: skip
        tags = {"method": spec.method, "seed": spec.seed, "status": "complete", "trial": trial, "run_id": spec.run_id}
        row = dict.fromkeys(SUMMARY_COLUMNS, 0.0)
        evaluations += [{**row, "timesteps": N_STEPS, "n_episodes": 10, **tags, "kind": "periodic"},
                        {**row, "timesteps": N_STEPS, "n_episodes": 100, "mean_task_progress": score / 100.0, **tags,
                         "kind": "final"}]  # fmt: skip
    folder = tmp_path / "when_qtopt-tuning"
    folder.mkdir()
    pd.DataFrame(runs, columns=dataset.RUN_COLUMNS).to_csv(folder / "runs.csv", index=False)
    pd.DataFrame(evaluations, columns=[*SUMMARY_COLUMNS, *dataset.TAGS, "run_id", "kind"]).to_csv(
        folder / "evaluations.csv", index=False
    )
    pd.DataFrame(columns=[*dataset.TAGS, "run_id"]).to_csv(folder / "episodes.csv", index=False)
    meta = {"format": 1, "name": "when_qtopt-tuning", "source": "synthetic", "code_commit": "c0de"}
    (folder / "sweep.json").write_text(json.dumps(meta))
    return str(path), str(folder)


def committed_selection(path: str, tuning_folder: str) -> str:
    """The registered rule's selection on ``tuning_folder``, written and committed beside ``path``; its commit."""
    from test_experiments_git import run_git as git

    from sb3_qtopt.experiments import registration as registering

    assert registering.main(["select", path, tuning_folder]) == 0
    repo = Path(path).parent
    git(repo, "add", "when_qtopt.selected.yml")
    git(repo, "commit", "-q", "-m", "select")
    return git(repo, "rev-parse", "HEAD")


def test_the_report_prints_the_tuning_phase_and_refuses_runs_off_its_selection(tmp_path: Path) -> None:
    from test_experiments_git import run_git as git

    from sb3_qtopt.experiments import registration as registering

    path, tuning_folder = tuned_registration(tmp_path)
    registration = load_registration(path)
    with pytest.raises(ValueError, match=r"selected\.yml not found"):
        comparison.read_tuning(registration, tuning_folder)
    assert registering.main(["select", path, tuning_folder]) == 0
    with pytest.raises(ValueError, match="is not committed"):  # not necessarily what the evaluation ran on
        comparison.read_tuning(registration, tuning_folder)
    commit = committed_selection(path, tuning_folder)
    tuning = comparison.read_tuning(registration, tuning_folder)
    assert tuning.selected == SELECTED and tuning.selection_commit == commit
    table = tuning.table
    assert len(table) == 20 and set(table.level) == {"Excavation-v0", "ExcavationOrder-v1"}
    assert len(table[table.selected]) == 10  # both levels' runs of each selected setting
    cat = table[(table.method == "qtopt_maxmin_cat") & (table.setting == 1)].set_index("level").final_task_progress
    assert (cat["Excavation-v0"], cat["ExcavationOrder-v1"]) == (0.7, 0.4)
    # the evaluation ran the selection: the report prints every tuning run's score, the selected setting in bold
    result = analyse(write_dataset(tmp_path / "ok", hyperparams=SELECTED, selection_commit=commit), path, tuning=tuning)
    assert result.notes == [] and result.off_selection == []
    report = comparison.markdown(result, "cmd")
    assert "## Tuning" in report and "every evaluation run ran its method's selected setting" in report
    assert f"equals the committed selection file (commit `{commit[:7]}`)" in report
    assert "With 1 run(s) per setting and level" in report
    assert (
        '| **QtOpt + maxmin + CAT** | **1** | **`{"exploration_fraction": 0.1}`** | **70.0 %** | **40.0 %** | **55.0 %** |'
        in report
    )
    assert '| QtOpt + maxmin + CAT | 0 | `{"exploration_fraction": 0.4}` | 80.0 % | 20.0 % | 50.0 % |' in report
    assert '| **SAC** | **0** | **`{"ent_coef": "auto"}`** | **90.0 %** | **10.0 %** | **50.0 %** |' in report
    # runs of another setting, runs without the setting's key, runs of another selection commit: refused
    for folder, hyperparams, selection_commit, why in (
        ("other", {**SELECTED, "qtopt_maxmin": {"exploration_fraction": 0.1}}, commit,
         "Excavation-v0/qtopt_maxmin/seed0: ran {'exploration_fraction': 0.1}, selected {'exploration_fraction': 0.4}"),
        ("unset", {m: h for m, h in SELECTED.items() if m != "sac"}, commit,
         "Excavation-v0/sac/seed0: ran {'ent_coef': None}, selected {'ent_coef': 'auto'}"),
        ("commit", SELECTED, "beef",
         f"Excavation-v0/qtopt_maxmin/seed0: selection commit beef, the selection file's {commit}"),
    ):  # fmt: skip
        data = write_dataset(tmp_path / folder, hyperparams=hyperparams, selection_commit=selection_commit)
        n = 70 if folder == "commit" else 20
        with pytest.raises(ValueError, match=re.escape(f"{n} evaluation run(s) did not run their method's selected")):
            analyse(data, path, tuning=tuning)
        assert any(why in line for line in analyse(data, path, tuning=tuning, allow_mixed=True).off_selection)
    # --allow-mixed reports them with a warning, and the section says so
    mixed = analyse(data, path, tuning=tuning, allow_mixed=True)
    assert mixed.notes[0].startswith("**Warning: 70 evaluation run(s) did not run")
    assert "70 evaluation run(s) did not run it (the warning above)" in comparison.markdown(mixed, "cmd")
    # a committed selection file that is not the rule's on this dataset is refused
    selection = Path(registration.selection_path)
    selection.write_text(selection.read_text().replace("exploration_fraction: 0.1", "exploration_fraction: 0.4", 1))
    git(Path(path).parent, "commit", "-q", "-am", "another selection")
    with pytest.raises(ValueError, match=r"but the registered rule on .* selects"):
        comparison.read_tuning(registration, tuning_folder)


def test_the_command_writes_the_tuning_phase(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path, tuning_folder = tuned_registration(tmp_path)
    commit = committed_selection(path, tuning_folder)
    folder = write_dataset(tmp_path / "d", hyperparams=SELECTED, selection_commit=commit)
    out = tmp_path / "out"
    argv = [folder, "--registration", path, "--out", str(out), "--bootstrap-reps", str(REPS),
            "--tuning-dataset", tuning_folder]  # fmt: skip
    assert comparison.main(argv) == 0
    assert "## Tuning" in (out / "README.md").read_text()
    written = pd.read_csv(out / "tuning.csv")
    assert len(written) == 20 and written.selected.sum() == 10
    # the tuning phase's dataset is read by default from results/<name>-tuning, missing here
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"results/when_qtopt-tuning/runs\.csv not found"):
        comparison.main(argv[:-2])


def test_refuses_runs_not_of_the_tuning_commit(tmp_path: Path, registration_path: str) -> None:
    folder = write_dataset(tmp_path / "d")
    assert analyse(folder, registration_path, tuning_commits={"c0de"}).notes == []
    with pytest.raises(ValueError, match="tuning phase's"):
        analyse(folder, registration_path, tuning_commits={"beef"})
    with pytest.raises(ValueError, match="tuning phase's"):  # a tuning phase of two commits is no one commit
        analyse(folder, registration_path, tuning_commits={"c0de", "beef"})
    notes = analyse(folder, registration_path, tuning_commits={"beef"}, allow_mixed=True).notes
    assert any(n.startswith("**Warning") and "beef" in n for n in notes)
    with pytest.raises(ValueError, match=r"runs\.csv not found"):
        comparison.tuning_code_commits(str(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "runs.csv").write_text("")
    with pytest.raises(ValueError, match=r"runs\.csv is empty"):
        comparison.tuning_code_commits(str(tmp_path / "empty"))
    assert comparison.tuning_code_commits(folder) == {"c0de"}


#: small one-task datasets: ties and unequal run counts, no difference, X ahead
SMALL_DATASETS = [
    (np.array([1.0, 2.0, 2.0, 3.0]), np.array([1.0, 1.0, 2.0, 2.0, 3.0, 0.0])),
    tuple(np.random.default_rng(1).normal(0.0, 1.0, (2, 5))),
    (np.random.default_rng(2).normal(1.5, 1.0, 5), np.random.default_rng(3).normal(0.0, 1.0, 5)),
]


def _rliable_resamples(x: np.ndarray, y: np.ndarray, reps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The resamples that rliable's bootstrap draws for ``stats.probability_of_improvement(..., seed=seed)``
    (it draws from numpy's global RNG, seeded there), as ``(reps, n_x)`` and ``(reps, n_y)`` arrays."""
    from rliable import library as rly

    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            boot = rly.StratifiedIndependentBootstrap(x[:, None], y[:, None], random_state=np.random.RandomState(seed))
            pairs = [data for data, _ in boot.bootstrap(reps)]
    finally:
        np.random.set_state(state)  # noqa: NPY002
    return np.stack([a[:, 0] for a, _ in pairs]), np.stack([b[:, 0] for _, b in pairs])


@pytest.mark.parametrize(("x", "y"), SMALL_DATASETS)
def test_the_simulations_hand_rolled_interval_is_rliables(x: np.ndarray, y: np.ndarray) -> None:
    """simulate_rule's P(X > Y) interval is hand-rolled for speed; each of its steps is rliable's."""
    from rliable import metrics

    reps = 300
    bx, by = _rliable_resamples(x, y, reps)
    # the statistic of each resample: rliable's probability_of_improvement (ties count a half)
    theirs = np.array([metrics.probability_of_improvement(a[:, None], b[:, None]) for a, b in zip(bx, by, strict=True)])
    np.testing.assert_allclose(comparison.p_of_resamples(bx, by), theirs, rtol=0.0, atol=1e-12)
    # the interval of those resamples: rliable's percentile interval, at both of the rule's sizes
    sizes = (comparison.CONFIDENCE, comparison.WHICH_WHEN_CONFIDENCE)
    expected = [stats.probability_of_improvement(x[:, None], y[:, None], reps=reps, confidence=c)[1:] for c in sizes]
    np.testing.assert_allclose(comparison.p_intervals(theirs, sizes), expected, rtol=0.0, atol=1e-12)
    # the resampling: rliable's distribution of P (each method's runs redrawn independently, with replacement),
    # to its Monte Carlo error (standard errors at 300 resamples: about 0.01 on the mean, 0.007 on the std);
    # the same indices for both methods (dataset 2: std 0.25, not 0.20) or pooled runs (mean 0.5) fail
    ours = comparison.p_of_resamples(*comparison.resample_runs(x, y, np.random.default_rng(0), 20_000))
    assert ours.mean() == pytest.approx(theirs.mean(), abs=0.03)
    assert ours.std() == pytest.approx(theirs.std(), abs=0.02)


def test_the_simulated_rule() -> None:
    sim = comparison.simulate_rule(n_datasets=200, reps=500, seed=0)
    # the wider interval says "ahead" less often, with or without a true difference; power above the false
    # positives (fails if the ends or the confidences are swapped, or power counts the wrong direction)
    assert sim["false_positive_99.4"] < sim["false_positive_95"] < sim["power_95"]
    assert sim["false_positive_99.4"] < sim["power_99.4"] < sim["power_95"]
    assert 0.0 < sim["false_positive_95"] < 0.2
    assert comparison.simulate_rule(n_datasets=200, reps=500, seed=0) == sim
