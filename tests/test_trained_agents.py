"""sb3_qtopt.trained_agents: a tiny Zoo run exported to the rl-trained-agents layout, then watched with enjoy."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from PIL import Image

from sb3_qtopt import QtOpt
from sb3_qtopt.trained_agents import AgentRecord, export_agent, main

pytestmark = pytest.mark.zoo

ENV = "Excavation-v0"
EVAL = "callback:[{'sb3_qtopt.experiments.callbacks.TaskEvalCallback': dict(eval_freq=150, n_eval_episodes=2, n_q_states=0)}]"


def run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "SDL_VIDEODRIVER": "dummy"}
    result = subprocess.run([sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"{' '.join(args)} failed:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
    return result


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 300-step QtOpt run through the Zoo (200 gradient steps, so the target network lags the online one)."""
    cwd = tmp_path_factory.mktemp("agents")
    run(
        *("rl_zoo3.train", "--algo", "qtopt", "--env", ENV, "-n", "300", "--seed", "1", "-f", "logs", "--num-threads", "1"),
        *("--eval-freq", "-1", "--env-kwargs", "image_size:(36, 44)", "-params", "learning_starts:100", "batch_size:16"),
        *("buffer_size:300", "cem_samples:16", "cem_elites:4", EVAL),
        cwd=cwd,
    )
    return cwd / "logs" / "qtopt" / f"{ENV}_1"


@pytest.fixture(scope="module")
def exported(run_dir: Path) -> tuple[Path, AgentRecord]:
    folder = run_dir.parents[2] / "rl-trained-agents"
    return folder, export_agent(run_dir, folder, commands=["python -m sb3_qtopt.trained_agents ..."])


def test_layout_record_and_index(run_dir: Path, exported: tuple[Path, AgentRecord]) -> None:
    folder, record = exported
    agent = folder / "qtopt" / f"{ENV}_1"
    assert {p.relative_to(agent).as_posix() for p in agent.rglob("*") if p.is_file()} == {
        f"{ENV}.zip",
        f"{ENV}/config.yml",
        f"{ENV}/args.yml",
        "record.json",
    }
    assert AgentRecord.from_json((agent / "record.json").read_text()) == record
    # the Zoo's own command.txt of the run comes first, then the commands given
    assert "rl_zoo3.train --algo qtopt" in record.commands[0] and record.commands[1].startswith("python -m sb3_qtopt")
    assert record.num_timesteps == 300 and record.evaluation_file == "task_eval.csv"
    assert record.evaluation is not None and record.evaluation["timesteps"] == 300 and record.evaluation["n_episodes"] == 2
    # the optimizer's moments and the separate target weights are gone: well under half the size
    assert record.exported_bytes < 0.4 * record.source_bytes
    assert f"| qtopt | {ENV} | 300 |" in (folder / "README.md").read_text()
    with pytest.raises(FileExistsError, match="force"):
        export_agent(run_dir, folder)


def test_exported_model_acts_like_the_run_and_loads_with_a_one_slot_buffer(
    run_dir: Path, exported: tuple[Path, AgentRecord]
) -> None:
    folder, _ = exported
    th.manual_seed(0)
    source = QtOpt.load(run_dir / f"{ENV}.zip", device="cpu")
    agent = QtOpt.load(folder / "qtopt" / f"{ENV}_1" / f"{ENV}.zip", device="cpu")
    assert source.buffer_size == 300 and agent.buffer_size == 1
    assert source.replay_buffer is None and agent.replay_buffer is None  # allocated at a first learn() only
    online, target = agent.policy.critic.state_dict(), agent.policy.critic_target.state_dict()
    assert all(th.equal(online[key], target[key]) for key in online)
    # the source's target network lags its online one, and the export kept the online one
    source_online, source_target = source.policy.critic.state_dict(), source.policy.critic_target.state_dict()
    assert not all(th.equal(source_online[key], source_target[key]) for key in source_online)
    assert all(th.equal(source_online[key], online[key]) for key in online)
    with zipfile.ZipFile(folder / "qtopt" / f"{ENV}_1" / f"{ENV}.zip") as archive:
        assert th.load(archive.open("critic.optimizer.pth"), weights_only=True)["state"] == {}
    env = gym.make(ENV, image_size=(36, 44))
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        th.manual_seed(seed)
        expected, _ = source.predict(obs, deterministic=True)
        th.manual_seed(seed)
        actual, _ = agent.predict(obs, deterministic=True)
        np.testing.assert_array_equal(actual, expected)


def test_enjoy_and_the_command_line_find_the_exported_agent(run_dir: Path, exported: tuple[Path, AgentRecord]) -> None:
    folder, _ = exported
    cwd = folder.parent
    result = run("rl_zoo3.enjoy", "--algo", "qtopt", "--env", ENV, "-f", f"{folder.name}/", "--no-render", "-n", "50", cwd=cwd)
    assert f"Loading {folder.name}/qtopt/{ENV}_1/{ENV}.zip" in result.stdout
    assert re.search(r"Mean reward: \d+\.\d+", result.stdout)
    main([str(run_dir), "-o", str(cwd / "again"), "--command", "cmd one"])
    record = json.loads((cwd / "again" / "qtopt" / f"{ENV}_1" / "record.json").read_text())
    assert record["commands"][-1] == "cmd one"


def test_a_folder_that_is_not_a_run_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a Zoo run folder"):
        export_agent(tmp_path / "logs" / "qtopt" / "Excavation-v0", tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="is the run finished"):
        export_agent(tmp_path / "logs" / "qtopt" / f"{ENV}_1", tmp_path / "out")


def test_a_gif_of_the_exported_agent_on_its_own_image_size(exported: tuple[Path, AgentRecord], tmp_path: Path) -> None:
    from sb3_qtopt import animation

    folder, _ = exported
    model, env_kwargs = animation.trained_agent("qtopt", folder=folder)
    assert env_kwargs == {"image_size": (36, 44)}  # from the run's args.yml: the 65x84 default would not fit the CNN
    assert model.buffer_size == 1 and model.replay_buffer is None
    animation.main(["--algo", "qtopt", "-f", str(folder), "-o", str(tmp_path / "agent.gif"), "--seed", "2"])
    with Image.open(tmp_path / "agent.gif") as image:
        assert image.n_frames >= 2
