"""sb3_qtopt.experiments.reproduce: complete runs of a dataset rerun by the sweep's workers, exported only when
every evaluation episode equals the dataset's.

The training command is replaced (``command_template``) by a script that writes, from the seed alone, the
CSVs a Zoo run writes; ``REPRODUCE_TEST_SHIFT`` makes it compute something else (another CPU type or code).
"""

from __future__ import annotations

import json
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
    import importlib.util, os, sys, zlib
    run_dir, run_id, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
    seed += zlib.crc32(run_id.encode()) % 1000  # every run computes other values
    shift = float(os.environ.get("REPRODUCE_TEST_SHIFT", "0"))
    with open(os.path.join(os.environ["REPRODUCE_TEST_MARKERS"], run_dir.replace(os.sep, "_")), "w") as file:
        file.write(importlib.util.find_spec("sb3_qtopt").origin)  # the code it would run, without importing it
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
        file.write(f"20,final,0,3000,{seed / 5 + shift!r},1.0,0.5,1.0,4,\\n")
    """
)


@pytest.fixture
def original(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[dataset.Dataset, str, str]:
    """A registration's tuning phase run by the sweep with the stand-in trial and exported; its dataset (its runs'
    code commit set to the commit before this checkout's HEAD, which the reruns then snapshot), and the trials'
    command."""
    script = tmp_path / "trial.py"
    script.write_text(TRIAL)
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("REPRODUCE_TEST_MARKERS", str(markers))
    command = f"{{python}} {script} {{run_dir}} {{run_id}} {{seed}}"
    registration = committed_registration(tmp_path)  # 2 methods x 2 settings x 1 tuning seed
    results = tmp_path / "results"
    argv = ["--registration", str(registration), "--phase", "tuning", "--sweep-dir", str(tmp_path / "sweep")]
    argv += ["--results", str(results), "--n-workers", "1", "--command-template", command, "--poll-interval", "0.2"]
    assert sweep.main(argv) == 0
    folder = results  # the results folder is the dataset
    parse = [subprocess.run(["git", "rev-parse", "--verify", "-q", c], cwd=REPO, capture_output=True, text=True)
             for c in ("HEAD~1^{commit}", "HEAD")]  # fmt: skip
    head = next(p.stdout.strip() for p in parse if p.returncode == 0)  # not the working tree's (a shallow clone: HEAD)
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
    reruns = [m for m in markers.iterdir() if "agents" in m.name]  # the trials ran the snapshot's code
    assert [m.read_text() for m in reruns] == [str(tmp_path / "agents" / "code" / "sb3_qtopt" / "__init__.py")] * 2
    for reproduction, folder in zip(reproductions, data.run_table.folder[:2], strict=True):
        assert reproduction.folder.startswith(str(tmp_path / "agents" / "runs" / reproduction.run_id))
        assert reproduction.episodes == 6 and reproduction.code_commit == head and reproduction.original == folder
        assert head[:12] in reproduction.describe() and "6 evaluation episodes equal" in reproduction.describe()
    assert (tmp_path / "agents" / "code" / "SOURCE").read_text() == f"{head}\n"  # the runs' commit, not the work tree
    # resumable: the same call again reruns nothing
    assert reproduce(data, run_ids, str(tmp_path / "agents"), n_workers=1, command_template=command) == reproductions
    assert len(list(markers.iterdir())) == before + 2

    # the folder's rerun of a run is of its spec: a dataset whose run has another spec is refused
    table = data.run_table.copy()
    spec = json.loads(table.spec[0])
    table.loc[0, "spec"] = json.dumps({**spec, "checkpoint_freq": spec["checkpoint_freq"] + 1})
    other = dataset.Dataset(**{**vars(data), "run_table": table})
    with pytest.raises(RuntimeError, match=r"holds a rerun of .* with another spec"):
        reproduce(other, run_ids[:1], str(tmp_path / "agents"), n_workers=1, command_template=command)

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
    for commits in ([head, "beef", head, head], ["uncommitted"] * 4, [f"{head}-dirty"] * 4):
        changed = dataset.Dataset(**{**vars(data), "run_table": table.assign(code_commit=commits)})
        with pytest.raises(ValueError, match="code commits"):
            reproduce(changed, list(table.run_id[:2]), str(tmp_path / "a"), command_template=command)
    # the run's CPU type or torch version is another one: refused before anything is rerun
    for column, value, message in (("cpu_types", "Other CPU / sse2", "ran on the CPU type"), ("torch", "1.0", "torch")):
        changed = dataset.Dataset(**{**vars(data), "run_table": table.assign(**{column: [value, *table[column][1:]]})})
        with pytest.raises(RuntimeError, match=message):
            reproduce(changed, [first], str(tmp_path / "a"), command_template=command)
    assert not (tmp_path / "a").exists()


def test_check_reproduction_compares_every_value_exactly() -> None:
    rng = np.random.default_rng(0)
    rerun = pd.DataFrame(
        {"timesteps": ["10", "10", "20"], "kind": ["eval", "eval", "q_state"], "seed": ["5", "6", "7"],
         "return": [repr(float(x)) for x in rng.normal(size=3)], "q_estimate": ["", "", "0.5"]}
    )  # fmt: skip
    # as episodes.csv has it: reset_seed, the tags, and an empty column of another run's kind
    expected = rerun.rename(columns={"seed": "reset_seed"}).assign(method="sac", seed="100", run_id="r", more="")
    assert check_reproduction(expected, rerun, "r") == 3
    next_float = repr(float(np.nextafter(float(rerun["return"][2]), 9)))  # one unit in the last place
    for column, row, value in (("return", 2, next_float), ("q_estimate", 0, "0.0"), ("kind", 1, "final"),
                               ("seed", 0, "4"), ("return", 0, rerun["return"][1])):  # fmt: skip
        changed = rerun.copy()
        changed.loc[row, column] = value
        name = "reset_seed" if column == "seed" else column
        with pytest.raises(ValueError, match=rf"r: the rerun does not reproduce the run: {name} of episode row {row} "):
            check_reproduction(expected, changed, "r")
    swapped = rerun.iloc[[1, 0, 2]].reset_index(drop=True)  # the same rows in another order
    with pytest.raises(ValueError, match="reset_seed of episode row 0 is '6'"):
        check_reproduction(expected, swapped, "r")
    with pytest.raises(ValueError, match="wrote 2 episodes"):
        check_reproduction(expected, rerun.iloc[:2], "r")
    with pytest.raises(ValueError, match="wrote 3 episodes"):  # a column the run left empty is written by the rerun
        check_reproduction(expected.assign(more=["", "", "1"]), rerun, "r")
    with pytest.raises(ValueError, match="no evaluation episodes"):
        check_reproduction(expected.iloc[:0], rerun, "r")
