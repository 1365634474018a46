"""QtOpt learns: Pendulum-v1 with the settings of ``hyperparams/qtopt.yml`` (slow, ``-m slow``).

The learning check of docs/algorithm.md ("Learning sanity check: Pendulum-v1") as a test. The recorded
runs (``benchmarks/checks/results/pendulum.json``, 10 deterministic episodes after every 5k steps of a
20k-step run, seeds 0-2) start near -1,000 at 5k steps (-995 to -1,089, as a random policy does) and are
all between -190 and -126 at 10k steps; no evaluation at 10k steps or later is below -316. The test
trains seed 0 with the same single ``learn(20_000)`` call (so that the epsilon schedule is the one of the
recorded run), stops it at 10k steps and asks for more than -400: above anything an algorithm that does
not learn reaches, and below every recorded figure of a learning one. About 10-30 min on one CPU thread.
"""

from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest
import yaml
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_qtopt import QtOpt

HYPERPARAMS = Path(__file__).resolve().parents[1] / "hyperparams" / "qtopt.yml"
STOP_AT = 10_000
THRESHOLD = -400.0


def pendulum_settings() -> tuple[str, int, dict[str, Any]]:
    """The policy, the number of steps and the keyword arguments of the YAML's ``Pendulum-v1`` entry."""
    entry = dict(yaml.safe_load(HYPERPARAMS.read_text())["Pendulum-v1"])
    return entry.pop("policy"), int(entry.pop("n_timesteps")), entry


class StopAt(BaseCallback):
    def __init__(self, steps: int):
        super().__init__()
        self.steps = steps

    def _on_step(self) -> bool:
        return self.num_timesteps < self.steps


@pytest.mark.slow
def test_qtopt_learns_pendulum_swing_up():
    seed = 0
    policy, n_timesteps, kwargs = pendulum_settings()
    assert n_timesteps == 20_000  # the recorded runs' length (the schedule's span)
    model = QtOpt(policy, "Pendulum-v1", seed=seed, verbose=0, **kwargs)
    model.learn(n_timesteps, callback=StopAt(STOP_AT))
    assert model.num_timesteps == STOP_AT
    env = Monitor(gym.make("Pendulum-v1"))
    env.reset(seed=10_000 + seed)  # the evaluation seeds of benchmarks/checks/pendulum.py
    mean, _ = evaluate_policy(model, env, n_eval_episodes=10, deterministic=True)
    assert mean > THRESHOLD, f"mean return {mean:.1f} over 10 episodes after {STOP_AT} steps"
