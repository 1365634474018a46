"""A run interrupted after a checkpoint and resumed equals the uninterrupted run (issue #10).

In process for QtOpt + CAT, SAC and TD3 (the run is aborted by an exception after its first checkpoint,
a new model built the same way resumes it); and end to end through the sweep and the RL Zoo, with the
worker and its training process killed by SIGKILL.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch as th
import yaml
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.noise import NormalActionNoise
from test_experiments_registration import EXAMPLE, committed_registration

from sb3_qtopt import QtOpt
from sb3_qtopt.experiments.callbacks import TaskEvalCallback
from sb3_qtopt.experiments.checkpoint import TrialCheckpointCallback, latest_checkpoint

TIME_COLUMNS = ("wall_time_s", "cpu_time_s", "eval_time_total_s")
STEPS, CHECKPOINT_FREQ, ABORT_AT = 300, 100, 260


class Abort(Exception):
    pass


class AbortAt(BaseCallback):
    def __init__(self, step: int | None) -> None:
        super().__init__()
        self.step = step

    def _on_step(self) -> bool:
        if self.step is not None and self.num_timesteps == self.step:
            raise Abort
        return True


def _model(algo: str, log_dir: Path):
    env = make_vec_env("Excavation-v0", n_envs=1, seed=0, env_kwargs={"image_size": (36, 44)}, monitor_dir=str(log_dir))
    kwargs: dict[str, Any] = dict(
        buffer_size=STEPS, learning_starts=50, batch_size=8, seed=0, policy_kwargs={"net_arch": [16, 16]}
    )
    if algo == "qtopt_cat":
        return QtOpt("CnnPolicy", env, critic_regularizer="cat", exploration_fraction=0.5, **kwargs)
    if algo == "sac":
        return SAC("CnnPolicy", env, **kwargs)
    return TD3("CnnPolicy", env, action_noise=NormalActionNoise(np.zeros(3), np.full(3, 0.3)), **kwargs)


def _learn(algo: str, log_dir: Path, abort_at: int | None):
    model = _model(algo, log_dir)
    evaluation = TaskEvalCallback(
        eval_freq=50, n_eval_episodes=2, n_q_states=2, log_path=str(log_dir), final_n_eval_episodes=2, verbose=0
    )
    checkpoint = TrialCheckpointCallback(str(log_dir / "checkpoints"), save_freq=CHECKPOINT_FREQ, verbose=0)
    model.learn(STEPS, callback=[evaluation, checkpoint, AbortAt(abort_at)])
    return model, checkpoint


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as file:
        return [{k: v for k, v in row.items() if k not in TIME_COLUMNS} for row in csv.DictReader(file)]


@pytest.mark.parametrize("algo", ["qtopt_cat", "sac", "td3"])
def test_resumed_run_equals_uninterrupted_run(algo: str, tmp_path: Path) -> None:
    th.manual_seed(0)
    reference, _ = _learn(algo, tmp_path / "reference", None)
    with pytest.raises(Abort):
        _learn(algo, tmp_path / "resumed", ABORT_AT)
    latest = latest_checkpoint(str(tmp_path / "resumed" / "checkpoints"))
    assert latest is not None and latest.endswith("step_000000000200")
    # A row written after the checkpoint (at 250) exists before the resume: it must not survive it twice
    assert [row["timesteps"] for row in _rows(tmp_path / "resumed" / "task_eval.csv")][-1] == "250"
    th.manual_seed(12345)  # a different global RNG state: the checkpoint's must win
    np.random.seed(12345)  # noqa: NPY002
    resumed, checkpoint = _learn(algo, tmp_path / "resumed", None)
    assert checkpoint.resumed_from == 200
    for name in ("task_eval.csv", "task_eval_episodes.csv", "task_eval_final.csv"):
        expected, got = _rows(tmp_path / "reference" / name), _rows(tmp_path / "resumed" / name)
        assert got == expected, name
    assert [row["timesteps"] for row in _rows(tmp_path / "resumed" / "task_eval.csv")] == [str(s) for s in range(50, 301, 50)]
    # Monitor CSV: the same episodes, once each (after its header line, columns r and l)
    monitor = [(tmp_path / run / "0.monitor.csv").read_text().splitlines()[2:] for run in ("reference", "resumed")]
    assert [line.split(",")[:2] for line in monitor[1]] == [line.split(",")[:2] for line in monitor[0]]
    for key, value in reference.policy.state_dict().items():
        assert th.equal(value, resumed.policy.state_dict()[key]), key
    assert resumed.num_timesteps == reference.num_timesteps == STEPS
    assert resumed._n_updates == reference._n_updates


def test_checkpoint_keeps_only_the_newest_and_rejects_another_algorithm(tmp_path: Path) -> None:
    _learn("td3", tmp_path / "run", None)
    folders = sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir() if p.is_dir())
    assert folders == ["step_000000000200"]  # saved at 100 and 200 (the run ends at 300, before a rollout start)
    model = _model("sac", tmp_path / "other")
    callback = TrialCheckpointCallback(str(tmp_path / "run" / "checkpoints"), save_freq=CHECKPOINT_FREQ, verbose=0)
    with pytest.raises(ValueError, match="written by 'TD3'"):
        model.learn(10, callback=callback)
    other_run = TrialCheckpointCallback(
        str(tmp_path / "run" / "checkpoints"), save_freq=CHECKPOINT_FREQ, run_id="x", verbose=0
    )
    with pytest.raises(ValueError, match="belongs to run None"):
        _model("td3", tmp_path / "third").learn(10, callback=other_run)


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="save_freq"):
        TrialCheckpointCallback("ck", save_freq=0)
    with pytest.raises(ValueError, match="checkpoint_dir"):
        TrialCheckpointCallback("", save_freq=10)


REPO = Path(__file__).resolve().parent.parent


RUN = Path("Excavation-v0") / "qtopt_maxmin_cat" / "seed0"


def _sweep_command(sweep_dir: Path, registration: Path) -> list[str]:
    return [
        sys.executable, "-m", "sb3_qtopt.experiments.sweep", "--registration", str(registration),
        "--sweep-dir", str(sweep_dir), "--n-workers", "1", "--results", str(sweep_dir.parent / f"{sweep_dir.name}_results"),
        "--heartbeat-interval", "1", "--grace-period", "3", "--poll-interval", "0.5",
    ]  # fmt: skip


def _eval_rows(sweep_dir: Path) -> list[dict[str, str]]:
    record = json.loads((sweep_dir / "runs" / RUN / "run.json").read_text())
    (path,) = (sweep_dir / "runs" / RUN / f"trial{record['trial']}").rglob("task_eval.csv")
    # the finished run is also readable as SB3's evaluations.npz (the Zoo's plots, rliable)
    npz = np.load(path.parent / "evaluations.npz")
    assert list(npz["timesteps"]) == [int(row["timesteps"]) for row in _rows(path)]
    assert npz["results"].shape == (len(npz["timesteps"]), 2)  # the registration's n_eval_episodes
    return _rows(path)


def test_sweep_trial_killed_after_its_first_checkpoint_resumes_exactly(tmp_path: Path) -> None:
    """SIGKILL of the worker and its Zoo run after the first checkpoint; the same command resumes it."""
    content = yaml.safe_load(EXAMPLE.read_text())
    del content["tuning"], content["methods"]["sac"]
    content["seeds"] = [0]
    registration = committed_registration(tmp_path, content)
    reference = tmp_path / "reference"
    subprocess.run(_sweep_command(reference, registration), cwd=REPO, check=True, capture_output=True, timeout=600)

    killed = tmp_path / "killed"
    latest = killed / "checkpoints" / RUN / "latest"
    process = subprocess.Popen(
        _sweep_command(killed, registration),
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    deadline = time.time() + 600
    while not latest.exists() and process.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert latest.exists(), "no checkpoint was written"
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    assert not (killed / "runs" / RUN / "run.json").exists()

    result = subprocess.run(
        _sweep_command(killed, registration), cwd=REPO, check=True, capture_output=True, text=True, timeout=600
    )
    assert "COMPLETE: 1, FAIL: 1" in result.stdout  # the killed attempt, then its resumed retry
    logs = sorted((killed / "runs" / RUN).glob("trial*/stdout.log"))
    assert "[checkpoint] resumed from" in logs[-1].read_text()
    assert _eval_rows(killed) == _eval_rows(reference)
    assert [row["timesteps"] for row in _eval_rows(killed)] == ["150", "300"]
    assert not latest.parent.exists()  # deleted once the trial is complete
    # the sweep exported its dataset: the resumed run's rows, once each
    runs = pd.read_csv(tmp_path / "killed_results" / "runs.csv")
    assert list(runs.run_id) == [str(RUN)] and list(runs.status) == ["complete"]
    evaluations = pd.read_csv(tmp_path / "killed_results" / "evaluations.csv")
    assert list(evaluations.timesteps) == [150, 300]
