"""sb3_qtopt.experiments.reproduce: complete runs of a dataset rerun by the sweep's workers, exported only when
every evaluation episode equals the dataset's.

The training command is replaced (``command_template``) by a script that writes, from the seed alone, the
CSVs a Zoo run writes; ``REPRODUCE_TEST_SHIFT`` makes it compute something else (another CPU type or code).
"""

from __future__ import annotations

import subprocess
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_experiments_registration import committed_registration

from sb3_qtopt.experiments import dataset, sweep
from sb3_qtopt.experiments.reproduce import check_reproduction, reproduce

REPO = Path(__file__).resolve().parent.parent

TRIAL = textwrap.dedent(
    """
    import os, sys
    run_dir, seed, trial = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    shift = float(os.environ.get("REPRODUCE_TEST_SHIFT", "0"))
    open(os.path.join(os.environ["REPRODUCE_TEST_MARKERS"], run_dir.replace(os.sep, "_")), "w").close()  # one per run
    folder = os.path.join(run_dir, "algo", "Env_1")
    os.makedirs(folder, exist_ok=True)
    with open(os.path.join(folder, "task_eval.csv"), "w") as file:
        file.write(f"timesteps,mean_return\\n10,0.5\\n20,{seed / 3}\\n")
    with open(os.path.join(folder, "task_eval_episodes.csv"), "w") as file:
        file.write("timesteps,kind,episode,seed,return,discounted_return,task_progress,is_success,length,q_estimate\\n")
        for steps in (10, 20):
            for episode in range(2):
                value = seed / 7 + steps / 11 + episode / 13 + shift
                file.write(f"{steps},eval,{episode},{1000 + episode},{value!r},{value / 2!r},0.25,0.0,5,\\n")
        file.write(f"20,q_state,0,2000,,,,,,{seed / 9!r}\\n")
    """
)


@pytest.fixture
def original(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[dataset.Dataset, str, str]:
    """A registration's tuning phase run by the sweep with the stand-in trial and exported; its dataset (its runs'
    code commit set to this checkout's HEAD, which the reruns then snapshot), and the trials' command."""
    script = tmp_path / "trial.py"
    script.write_text(TRIAL)
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("REPRODUCE_TEST_MARKERS", str(markers))
    command = f"{{python}} {script} {{run_dir}} {{seed}} {{trial_number}}"
    registration = committed_registration(tmp_path)  # 2 methods x 2 settings x 1 tuning seed
    results = tmp_path / "results"
    argv = ["--registration", str(registration), "--phase", "tuning", "--sweep-dir", str(tmp_path / "sweep")]
    argv += ["--results", str(results), "--n-workers", "1", "--command-template", command, "--poll-interval", "0.2"]
    assert sweep.main(argv) == 0
    folder = results  # the results folder is the dataset
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout.strip()
    runs = pd.read_csv(folder / "runs.csv", dtype=str, keep_default_na=False)
    assert list(runs.status) == ["complete"] * 4
    runs.assign(code_commit=head).to_csv(folder / "runs.csv", index=False)
    return dataset.load(str(folder)), head, command


def test_reruns_that_reproduce_their_runs_are_accepted_once_and_any_difference_is_refused(
    original: tuple[dataset.Dataset, str, str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data, head, command = original
    run_ids = list(data.run_table.run_id[:2])
    markers = tmp_path / "markers"
    before = len(list(markers.iterdir()))
    reproductions = reproduce(data, run_ids, str(tmp_path / "agents"), n_workers=1, command_template=command)
    assert [r.run_id for r in reproductions] == run_ids and len(list(markers.iterdir())) == before + 2
    for reproduction, folder in zip(reproductions, data.run_table.folder[:2], strict=True):
        assert reproduction.folder.startswith(str(tmp_path / "agents" / "runs" / reproduction.run_id))
        assert reproduction.episodes == 5 and reproduction.code_commit == head and reproduction.original == folder
        assert head[:12] in reproduction.describe() and "5 evaluation episodes equal" in reproduction.describe()
    assert (tmp_path / "agents" / "code" / "SOURCE").read_text() == f"{head}\n"  # the runs' commit, not the work tree
    # resumable: the same call again reruns nothing
    assert reproduce(data, run_ids, str(tmp_path / "agents"), n_workers=1, command_template=command) == reproductions
    assert len(list(markers.iterdir())) == before + 2

    # one digit of one episode computed otherwise: not a reproduction
    monkeypatch.setenv("REPRODUCE_TEST_SHIFT", "1e-12")
    with pytest.raises(ValueError, match=r"does not reproduce the run: return of episode row 0 is .* not exported"):
        reproduce(data, run_ids[:1], str(tmp_path / "shifted"), n_workers=1, command_template=command)


def test_only_complete_runs_of_one_commit_are_rerun_on_their_cpu_type(
    original: tuple[dataset.Dataset, str, str], tmp_path: Path
) -> None:
    data, head, command = original
    table = data.run_table
    first = str(table.run_id.iloc[0])
    with pytest.raises(ValueError, match=r"not complete runs of .*\['nope'\]"):
        reproduce(data, [first, "nope"], str(tmp_path / "a"), command_template=command)
    mixed = dataset.Dataset(**{**vars(data), "run_table": table.assign(code_commit=[head, "beef", head, head])})
    with pytest.raises(ValueError, match="code commits"):
        reproduce(mixed, list(table.run_id[:2]), str(tmp_path / "a"), command_template=command)
    folder = Path(data.folder)  # the runs' CPU type is another one: refused before anything is rerun
    table.assign(cpu_types="Other CPU / sse2").to_csv(folder / "runs.csv", index=False)
    with pytest.raises(RuntimeError, match="not that of the comparison's complete runs"):
        reproduce(dataset.load(str(folder)), [first], str(tmp_path / "a"), command_template=command)
    assert not (tmp_path / "a").exists()


def test_check_reproduction_compares_every_value_exactly() -> None:
    rng = np.random.default_rng(0)
    rerun = pd.DataFrame(
        {"timesteps": [10, 10, 20], "kind": ["eval", "eval", "q_state"], "seed": [5, 6, 7],
         "return": rng.normal(size=3), "q_estimate": [np.nan, np.nan, 0.5]}
    )  # fmt: skip
    expected = rerun.rename(columns={"seed": "reset_seed"}).assign(method="sac", seed="100", run_id="r")
    assert check_reproduction(expected, rerun, "r") == 3
    for column, row, value in (("return", 2, np.nextafter(rerun["return"][2], 9)), ("q_estimate", 0, 0.0),
                               ("kind", 1, "final"), ("seed", 0, 4)):  # fmt: skip
        changed = rerun.copy()
        changed.loc[row, column] = value
        name = "reset_seed" if column == "seed" else column
        with pytest.raises(ValueError, match=rf"r: the rerun does not reproduce the run: {name} of episode row {row} "):
            check_reproduction(expected, changed, "r")
    with pytest.raises(ValueError, match="wrote 2 episodes"):
        check_reproduction(expected, rerun.iloc[:2], "r")
    with pytest.raises(ValueError, match="no evaluation episodes"):
        check_reproduction(expected.iloc[:0], rerun, "r")
