"""The RL Zoo commands of the README, end to end, in subprocesses (short runs).

They run outside the repository (``cwd=tmp_path``) so that the *installed* package, its start-up hook
and its hyperparameter files are what the Zoo sees, exactly as for a user after ``pip install .``.
"""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytestmark = pytest.mark.zoo

ENV = "Excavation-v0"
# Small but real settings: the full Excavation-v0 defaults (250k buffer, batch 256) are for long runs.
# The package's evaluation callback (from the YAML files), made small: 2 episodes, 2 Q-estimate states.
CALLBACK = "sb3_qtopt.experiments.callbacks.TaskEvalCallback"
SMALL_EVAL = f"callback:[{{'{CALLBACK}': dict(eval_freq=120, n_eval_episodes=2, n_q_states=2)}}]"
SMALL_ACTOR_CRITIC = ["learning_starts:40", "batch_size:8", "buffer_size:1000", SMALL_EVAL]
SMALL = [*SMALL_ACTOR_CRITIC, "cem_samples:16", "cem_elites:4"]


def zoo(tool: str, *args: str, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg", "SDL_VIDEODRIVER": "dummy"}
    result = subprocess.run(
        [sys.executable, "-m", f"rl_zoo3.{tool}", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )
    assert result.returncode == 0, f"rl_zoo3.{tool} {' '.join(args)} failed:\n{result.stdout[-3000:]}\n{result.stderr[-5000:]}"
    return result


def load_config(run_dir: Path) -> dict:
    # config.yml is a list of [key, value] pairs (an OrderedDict dumped by the Zoo)
    with open(run_dir / ENV / "config.yml") as file:
        return dict(yaml.unsafe_load(file))


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One QtOpt training run with every train flag of the README; later tests reuse its logs."""
    cwd = tmp_path_factory.mktemp("zoo")
    zoo(
        "train",
        *("--algo", "qtopt", "--env", ENV, "-n", "240", "--seed", "3", "-f", "logs"),
        *("--eval-freq", "120", "--eval-episodes", "2", "--save-freq", "120", "-P", "-tb", "tb"),
        *("-params", *SMALL),
        cwd=cwd,
    )
    return cwd


def test_train_qtopt_writes_model_checkpoints_evaluations_and_tensorboard(trained: Path) -> None:
    run_dir = trained / "logs" / "qtopt" / f"{ENV}_1"
    assert (run_dir / f"{ENV}.zip").is_file()
    assert (run_dir / "rl_model_120_steps.zip").is_file()
    evaluations = np.load(run_dir / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [120, 240]
    assert evaluations["results"].shape == (2, 2)
    assert any((trained / "tb").rglob("events.out.tfevents.*"))
    # The evaluation callback of qtopt.yml: return, task progress, success, Q estimate per evaluation.
    with open(run_dir / "task_eval.csv") as file:
        rows = list(csv.DictReader(file))
    assert [int(float(row["timesteps"])) for row in rows] == [120, 240]
    for row in rows:
        assert 0.0 <= float(row["mean_task_progress"]) <= 1.0 and 0.0 <= float(row["success_rate"]) <= 1.0
        assert np.isfinite(float(row["q_estimate"]))
    config = load_config(run_dir)
    # -params override the package's qtopt.yml; the rest comes from it.
    assert config["batch_size"] == 8 and config["cem_samples"] == 16
    assert config["policy_kwargs"]["action_selection"] == "maxmin" and config["critic_regularizer"] == "cat"
    with open(run_dir / ENV / "args.yml") as file:
        assert dict(yaml.unsafe_load(file))["seed"] == 3


def test_enjoy_runs_the_trained_agent(trained: Path) -> None:
    result = zoo("enjoy", "--algo", "qtopt", "--env", ENV, "-f", "logs", "-n", "60", "--no-render", cwd=trained)
    # The Zoo reads is_success from the env's info and reports finished episodes of the trained agent.
    assert re.search(r"Success rate: \d+\.\d+%", result.stdout)
    mean_reward = re.search(r"Mean reward: (-?\d+\.\d+)", result.stdout)
    assert mean_reward is not None
    # Reward is excavated soil in bucket capacities: at most 1 per step, 40 steps per episode.
    assert 0.0 <= float(mean_reward.group(1)) <= 40.0


def test_record_video_writes_a_video(trained: Path) -> None:
    zoo("record_video", "--algo", "qtopt", "--env", ENV, "-f", "logs", "-n", "30", "-o", "videos", cwd=trained)
    videos = list((trained / "videos").rglob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000


def test_plots_read_the_logs(trained: Path) -> None:
    zoo("plots.plot_train", "-a", "qtopt", "-e", ENV, "-f", "logs/", cwd=trained)
    zoo("plots.all_plots", "-a", "qtopt", "-e", ENV, "-f", "logs/", "--no-display", "-o", "all", cwd=trained)
    assert (trained / "all.pkl").is_file()
    # docs/zoo.md's headless commands: the same scripts, their figures saved under plots/ (td3 has no run)
    for tool, algos in (("plot_train", ["qtopt"]), ("all_plots", ["qtopt", "td3"])):
        result = subprocess.run(
            [sys.executable, "-m", "sb3_qtopt.zoo_plots", tool, "-a", *algos, "-e", ENV, "-f", "logs/"],
            cwd=trained,
            env={**os.environ, "MPLBACKEND": "Agg"},
            capture_output=True,
            text=True,
            timeout=300,
            check=False,
        )
        assert result.returncode == 0, result.stderr[-3000:]
        assert list((trained / "plots").glob(f"{tool}_*.png")), result.stdout


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_stock_baselines_use_the_package_hyperparameters(algo: str, tmp_path: Path) -> None:
    zoo("train", "--algo", algo, "--env", ENV, "-n", "60", "-f", "logs", "-params", *SMALL_ACTOR_CRITIC, cwd=tmp_path)
    config = load_config(tmp_path / "logs" / algo / f"{ENV}_1")
    with open(Path(__file__).parents[1] / "hyperparams" / "qtopt.yml") as file:
        qtopt = yaml.safe_load(file)[ENV]
    # The same critic as QtOpt (NatureCNN features + qf layers) and the shared training settings.
    assert "qf=[256, 256]" in config["policy_kwargs"] and qtopt["policy_kwargs"]["net_arch"] == [256, 256]
    assert config["policy"] == qtopt["policy"] == "CnnPolicy"
    for key in ("learning_rate", "gamma", "tau", "train_freq", "gradient_steps"):
        assert config[key] == qtopt[key], key


def test_conf_file_replaces_the_package_hyperparameters(tmp_path: Path) -> None:
    conf = tmp_path / "my.yml"
    conf.write_text(
        f"{ENV}:\n  n_timesteps: 1000\n  policy: CnnPolicy\n  learning_starts: 30\n  buffer_size: 500\n"
        "  batch_size: 8\n  cem_samples: 8\n  cem_elites: 2\n"
    )
    zoo("train", "--algo", "qtopt", "--env", ENV, "-n", "50", "-f", "logs", "--conf-file", str(conf), cwd=tmp_path)
    config = load_config(tmp_path / "logs" / "qtopt" / f"{ENV}_1")
    assert config["cem_samples"] == 8 and "critic_regularizer" not in config


def test_optimize_with_the_qtopt_sampler(tmp_path: Path) -> None:
    result = zoo(
        "train",
        *("--algo", "qtopt", "--env", ENV, "-optimize", "--n-trials", "1", "-n", "60", "--n-evaluations", "1"),
        *("--eval-episodes", "1", "--sampler", "random", "--pruner", "none", "-f", "logs", "--seed", "1"),
        *("-params", "learning_starts:40", "buffer_size:500", SMALL_EVAL),
        cwd=tmp_path,
    )
    assert re.search(r"Number of finished trials:\s+1\b", result.stdout)
    assert "cem_output" in result.stdout and "action_selection" in result.stdout


def test_qtopt_on_pendulum(tmp_path: Path) -> None:
    zoo(
        "train",
        "--algo",
        "qtopt",
        "--env",
        "Pendulum-v1",
        "-n",
        "200",
        "-f",
        "logs",
        "-params",
        "learning_starts:100",
        "batch_size:32",
        "cem_samples:16",
        "cem_elites:4",
        cwd=tmp_path,
    )
    assert (tmp_path / "logs" / "qtopt" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()


def test_qtopt_trains_on_an_env_its_yaml_does_not_list(tmp_path: Path) -> None:
    """qtopt.yml's ``default:`` entry, as in the Zoo's td3.yml: an unlisted env trains instead of failing with
    "Hyperparameters not found"."""
    (tmp_path / "unlisted_env.py").write_text(
        "from gymnasium.envs.registration import register\n"
        "register(id='UnlistedPendulum-v0', entry_point='gymnasium.envs.classic_control.pendulum:PendulumEnv',"
        " max_episode_steps=200)\n"
    )
    result = zoo(
        "train",
        *("--algo", "qtopt", "--env", "UnlistedPendulum-v0", "--gym-packages", "unlisted_env", "-n", "150"),
        *("-f", "logs", "-params", "learning_starts:100", "batch_size:16", "buffer_size:500", "cem_samples:8"),
        cwd=tmp_path,
    )
    assert "Using 'default' hyperparameters" in result.stdout
    config = dict(yaml.unsafe_load((tmp_path / "logs/qtopt/UnlistedPendulum-v0_1/UnlistedPendulum-v0/config.yml").read_text()))
    assert config["policy"] == "MlpPolicy" and config["train_freq"] == 1 and config["gradient_steps"] == 1
    assert (tmp_path / "logs/qtopt/UnlistedPendulum-v0_1/UnlistedPendulum-v0.zip").is_file()
