"""qmap: the Fig. 13 heat map equals a brute-force max over a3 of the critics, and the CLI writes a PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import TD3

import excavation_env  # noqa: F401  (registers Excavation-v0)
from sb3_qtopt import QtOpt
from sb3_qtopt.experiments import qmap

ENV_KWARGS: dict[str, Any] = {"image_size": (36, 44)}


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = gym.make("Excavation-v0", **ENV_KWARGS)
    model = QtOpt("CnnPolicy", env, buffer_size=100, policy_kwargs=dict(cem=dict(samples=8, elites=2)), seed=0)
    path = tmp_path_factory.mktemp("qmap") / "qtopt" / "Excavation-v0_1" / "Excavation-v0.zip"
    path.parent.mkdir(parents=True)  # the Zoo's run-folder layout
    model.save(path)
    return path


def test_q_map_is_the_max_over_a3_of_min_critics(model_path: Path) -> None:
    model = qmap.load_model(str(model_path))  # algo guessed from the path
    assert isinstance(model, QtOpt)
    env = gym.make("Excavation-v0", **ENV_KWARGS)
    observation, _ = env.reset(seed=3)
    values, best_a3, axis = qmap.q_map(model, observation, grid=5, grid_a3=3)
    assert values.shape == (5, 5) and best_a3.shape == (5, 5)
    a3_axis = np.linspace(-1, 1, 3)
    obs = th.as_tensor(observation[None]).float()
    with th.no_grad():
        for i in (0, 2, 4):
            for j in (1, 3):
                candidates = th.tensor([[axis[i], axis[j], a3] for a3 in a3_axis], dtype=th.float32)
                q1, q2 = model.critic(obs.repeat(3, 1, 1, 1), candidates)
                brute = th.min(q1, q2).squeeze(1)
                assert values[i, j] == pytest.approx(brute.max().item(), rel=1e-4, abs=1e-5)
                assert best_a3[i, j] == pytest.approx(a3_axis[brute.argmax().item()])
    single, _, _ = qmap.q_map(model, observation, grid=5, grid_a3=3, critic="q1")
    assert np.all(single >= values - 1e-5)  # max of Q1 >= max of min(Q1, Q2)


def test_cli_writes_png_for_states_along_the_policy(model_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "maps" / "qmap.png"
    argv = [str(model_path), "--env-kwargs", repr(ENV_KWARGS), "--states", "0:0", "1:2", "--grid", "5", "--grid-a3", "3"]
    assert qmap.main([*argv, "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    with open(out, "rb") as file:
        assert file.read(8) == b"\x89PNG\r\n\x1a\n"


def test_bad_input_is_rejected(model_path: Path, tmp_path: Path) -> None:
    model = qmap.load_model(str(model_path), "qtopt")
    observation, _ = gym.make("Excavation-v0", **ENV_KWARGS).reset(seed=0)
    with pytest.raises(ValueError, match="grid"):
        qmap.q_map(model, observation, grid=1)
    with pytest.raises(ValueError, match="critic"):
        qmap.q_map(model, observation, grid=3, critic="q3")
    pendulum = TD3("MlpPolicy", "Pendulum-v1", buffer_size=10, seed=0)
    with pytest.raises(ValueError, match="3-dimensional"):
        qmap.q_map(pendulum, np.zeros(3, dtype=np.float32))
    with pytest.raises(SystemExit):
        qmap.main([str(model_path), "--states", "zero:1"])
    with pytest.raises(ValueError, match="not a file"):
        qmap.main([str(tmp_path / "missing.zip")])
