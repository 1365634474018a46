"""dataset: the one reader of a dataset's ``runs.csv`` (export and load round trips are in test_experiments_report)."""

from __future__ import annotations

from pathlib import Path

import pytest

from sb3_qtopt.experiments import dataset

RUNS_CSV = (
    "run_id,status,code_commit,cpu_types,wall_time_s\n"
    "a,complete,0123,CPU A | CPU B,0.10\n"
    "b,partial,4567,,\n"
    "c,complete,NA,None,1e3\n"
)


def test_run_table_cells_are_the_text_the_file_holds(tmp_path: Path) -> None:
    assert dataset.read_run_table(str(tmp_path / "missing")) is None
    (tmp_path / "runs.csv").write_text(RUNS_CSV)
    table = dataset.read_run_table(str(tmp_path))
    assert table is not None
    # no number parsing ("0123" keeps its 0), no missing values ("", "NA", "None" stay text)
    assert table.to_dict("list") == {
        "run_id": ["a", "b", "c"],
        "status": ["complete", "partial", "complete"],
        "code_commit": ["0123", "4567", "NA"],
        "cpu_types": ["CPU A | CPU B", "", "None"],
        "wall_time_s": ["0.10", "", "1e3"],
    }


def test_complete_runs_of_a_dataset(tmp_path: Path) -> None:
    empty = dataset.complete_runs(str(tmp_path))  # no dataset yet: no runs, with the dataset's columns
    assert len(empty) == 0 and list(empty.columns) == dataset.RUN_COLUMNS and dataset.complete_run_ids(str(tmp_path)) == set()
    (tmp_path / "runs.csv").write_text(RUNS_CSV)
    assert list(dataset.complete_runs(str(tmp_path)).run_id) == ["a", "c"]
    assert list(dataset.complete_runs(str(tmp_path), {"b", "c", "z"}).code_commit) == ["NA"]
    assert dataset.complete_run_ids(str(tmp_path)) == {"a", "c"}


def test_load_refuses_a_folder_that_is_not_a_dataset(tmp_path: Path) -> None:
    (tmp_path / "runs.csv").write_text(RUNS_CSV)
    with pytest.raises(ValueError, match=r"is not a dataset \(no sweep\.json and runs\.csv\)"):
        dataset.load(str(tmp_path))


def test_export_refuses_a_damaged_dataset(tmp_path: Path) -> None:
    """A committed dataset with runs.csv but without one of its other tables is not silently rewritten."""
    out = tmp_path / "dataset"
    out.mkdir()
    (out / "runs.csv").write_text(RUNS_CSV)
    (out / "episodes.csv").write_text("run_id\na\n")
    (tmp_path / "sweep").mkdir()
    with pytest.raises(FileNotFoundError, match=r"has runs.csv but no evaluations.csv"):
        dataset.export(str(tmp_path / "sweep"), str(out))
