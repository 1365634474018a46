"""TaskEvalCallback: evaluation schedule, recorded metrics, Q estimates, CSV output, Zoo configuration."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.env_util import make_vec_env

from excavation_env.evaluation import run_episodes
from sb3_qtopt import QtOpt
from sb3_qtopt.experiments.callbacks import SUMMARY_COLUMNS, TaskEvalCallback
from sb3_qtopt.experiments.values import critic_values

ENV_ID = "TaskEvalDummy-v0"


class TaskDummyEnv(gym.Env):
    """Episodes of ``episode_length`` steps, reward 1 + action[0] per step; the final info reports
    ``task_progress = progress`` and ``is_success = progress >= 0.9``."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, episode_length: int = 4, progress: float = 0.75, render_mode: str | None = None) -> None:
        self.observation_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.episode_length = episode_length
        self.progress = progress
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self._t += 1
        done = self._t >= self.episode_length
        info = {"task_progress": self.progress if done else 0.0, "is_success": done and self.progress >= 0.9}
        obs = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        return obs, 1.0 + float(action[0]), done, False, info


if ENV_ID not in gym.registry:
    gym.register(ENV_ID, entry_point=TaskDummyEnv, max_episode_steps=50)  # type: ignore[arg-type]


def _read_csv(path: str) -> list[dict[str, str]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def test_schedule_is_exact_in_env_steps_and_metrics_come_from_final_infos(tmp_path: Path) -> None:
    env = make_vec_env(ENV_ID, n_envs=3, env_kwargs={"episode_length": 5, "progress": 0.95}, monitor_dir=str(tmp_path))
    callback = TaskEvalCallback(eval_freq=20, n_eval_episodes=3, n_q_states=4, verbose=0)
    model = TD3("MlpPolicy", env, learning_starts=10, batch_size=16, seed=0)
    model.learn(70, callback=callback)

    # First step where num_timesteps (a multiple of 3) reaches a multiple of 20, then once at the end.
    assert [e["timesteps"] for e in callback.evaluations] == [21, 42, 60, 72]
    # The CSV is in the run folder (the Monitor folder), one row per evaluation, same numbers.
    assert Path(callback.csv_path).parent == tmp_path
    rows = _read_csv(callback.csv_path)
    assert list(rows[0]) == list(SUMMARY_COLUMNS)
    assert [int(r["timesteps"]) for r in rows] == [21, 42, 60, 72]
    assert np.allclose([float(r["mean_return"]) for r in rows], [e["mean_return"] for e in callback.evaluations])
    # The eval env was built from the training env's spec, kwargs included.
    assert callback.eval_env is not None
    assert callback.eval_env.unwrapped.episode_length == 5  # type: ignore[attr-defined]
    for e in callback.evaluations:
        assert e["n_episodes"] == 3
        assert e["mean_ep_length"] == 5
        assert e["mean_task_progress"] == pytest.approx(0.95)
        assert e["success_rate"] == 1.0
    # Return = sum over the 5 steps of 1 + a (a = the deterministic actor's action). The last evaluation
    # ran after the last gradient step: a replay of the final policy, outside the callback, from the same seeds
    # (reset(seed=eval_seed + i)) gets the same returns, episode by episode.
    episodes = [r for r in _read_csv(callback.episodes_csv_path) if r["kind"] == "eval"]
    assert len(episodes) == 4 * 3
    assert [int(r["seed"]) for r in episodes] == [callback.eval_seed + i for i in range(3)] * 4
    replayed = run_episodes(
        model, TaskDummyEnv(episode_length=5, progress=0.95), range(callback.eval_seed, callback.eval_seed + 3)
    )
    returns = [e.total_return for e in replayed]
    assert len(set(returns)) == 3  # the seeds matter: each landscape gives the actor other observations
    assert [float(r["return"]) for r in episodes[-3:]] == pytest.approx(returns, rel=1e-6)
    assert callback.evaluations[-1]["mean_return"] == pytest.approx(np.mean(returns), rel=1e-6)


def test_q_estimate_and_actual_return_match_an_independent_computation(tmp_path: Path) -> None:
    env = make_vec_env(ENV_ID, n_envs=1, monitor_dir=str(tmp_path))
    callback = TaskEvalCallback(eval_freq=30, n_eval_episodes=2, n_q_states=5, q_seed=123, verbose=0)
    # No gradient step at all (learning_starts > steps): the critic at the evaluation is the final one.
    model = TD3("MlpPolicy", env, learning_starts=1000, batch_size=16, seed=1, gamma=0.9)
    model.learn(30, callback=callback)
    last = callback.evaluations[-1]

    states = np.stack([TaskDummyEnv().reset(seed=123 + i)[0] for i in range(5)])
    with th.no_grad():
        obs = th.as_tensor(states)
        q1, q2 = model.critic(obs, model.actor(obs))
    assert last["q_estimate"] == pytest.approx(th.min(q1, q2).mean().item(), rel=1e-5)
    assert last["q1"] == pytest.approx(q1.mean().item(), rel=1e-5)

    returns, discounted = [], []
    for i in range(5):
        single = TaskDummyEnv()
        o, _ = single.reset(seed=123 + i)
        total, disc, done, t = 0.0, 0.0, False, 0
        while not done:
            action, _ = model.predict(o, deterministic=True)
            o, r, done, _, _ = single.step(action)
            total += r
            disc += 0.9**t * r
            t += 1
        returns.append(total)
        discounted.append(disc)
    assert last["q_states_return"] == pytest.approx(np.mean(returns), rel=1e-5)
    assert last["q_states_discounted_return"] == pytest.approx(np.mean(discounted), rel=1e-5)
    q_rows = [r for r in _read_csv(callback.episodes_csv_path) if r["kind"] == "q_state"]
    assert [int(r["seed"]) for r in q_rows] == [123 + i for i in range(5)]


def test_csv_appends_across_continued_training(tmp_path: Path) -> None:
    env = make_vec_env(ENV_ID, n_envs=1)
    model = SAC("MlpPolicy", env, learning_starts=5, batch_size=8, seed=0)
    model.learn(
        20, callback=TaskEvalCallback(eval_freq=10, n_eval_episodes=1, n_q_states=2, log_path=str(tmp_path), verbose=0)
    )
    model.learn(
        20,
        reset_num_timesteps=False,
        callback=TaskEvalCallback(eval_freq=10, n_eval_episodes=1, n_q_states=2, log_path=str(tmp_path), verbose=0),
    )
    rows = _read_csv(str(tmp_path / "task_eval.csv"))  # one header, rows of both runs
    assert [int(r["timesteps"]) for r in rows] == [10, 20, 30, 40]


def test_qtopt_uses_its_cem_action_and_min_of_critics(tmp_path: Path) -> None:
    env = make_vec_env(ENV_ID, n_envs=2)
    model = QtOpt(
        "MlpPolicy", env, learning_starts=10, batch_size=16, policy_kwargs=dict(cem=dict(samples=16, elites=4)), seed=0
    )
    callback = TaskEvalCallback(eval_freq=20, n_eval_episodes=2, n_q_states=3, log_path=str(tmp_path), verbose=0)
    model.learn(40, callback=callback)
    assert [e["timesteps"] for e in callback.evaluations] == [20, 40]
    states = np.stack([TaskDummyEnv().reset(seed=callback.q_seed + i)[0] for i in range(3)])
    th.manual_seed(7)
    values = critic_values(model, states)
    # the action is the policy's own CEM action (same random numbers), not some other one
    th.manual_seed(7)
    with th.no_grad():
        own = model.policy._predict(model.policy.obs_to_tensor(states)[0], deterministic=True).numpy()
    assert np.array_equal(values["actions"], own)
    with th.no_grad():
        q1, q2 = model.critic(th.as_tensor(states), th.as_tensor(values["actions"]))
    assert np.allclose(values["q_estimate"], th.min(q1, q2).squeeze(1).numpy(), atol=1e-5)
    # The action is the CEM maximizer of min_i Q_i: no worse than the action the actor-free mean would give.
    with th.no_grad():
        q_zero = th.min(*model.critic(th.as_tensor(states), th.zeros(3, 1))).squeeze(1).numpy()
    assert np.all(values["q_estimate"] >= q_zero - 1e-4)
    assert np.isfinite(callback.evaluations[-1]["q_estimate"])


def test_configurable_from_zoo_yaml_and_rejects_bad_values() -> None:
    from rl_zoo3.utils import get_callback_list

    callbacks = get_callback_list(
        {"callback": [{"sb3_qtopt.experiments.callbacks.TaskEvalCallback": {"eval_freq": 5000, "n_eval_episodes": 10}}]}
    )
    assert len(callbacks) == 1 and isinstance(callbacks[0], TaskEvalCallback)
    assert (callbacks[0].eval_freq, callbacks[0].n_eval_episodes, callbacks[0].n_q_states) == (5000, 10, 20)
    with pytest.raises(ValueError, match="eval_freq"):
        TaskEvalCallback(eval_freq=0)
    with pytest.raises(ValueError, match="n_eval_episodes"):
        TaskEvalCallback(n_eval_episodes=2.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_q_states"):
        TaskEvalCallback(n_q_states=-1)
    with pytest.raises(ValueError, match="csv_name"):
        TaskEvalCallback(csv_name="a/b.csv")


def test_sac_estimate_uses_the_deterministic_actor() -> None:
    env = make_vec_env(ENV_ID, n_envs=1)
    model = SAC("MlpPolicy", env, learning_starts=5, batch_size=8, seed=3)
    model.learn(20)
    states = np.stack([TaskDummyEnv().reset(seed=i)[0] for i in range(4)])
    values = critic_values(model, states)
    with th.no_grad():
        obs = th.as_tensor(states)
        actions = model.actor(obs, deterministic=True)
        q1, q2 = model.critic(obs, actions)
    assert np.allclose(values["actions"], actions.numpy())
    assert np.allclose(values["q_estimate"], th.min(q1, q2).squeeze(1).numpy(), atol=1e-6)
    assert np.allclose(values["q1"], q1.squeeze(1).numpy(), atol=1e-6)
    with pytest.raises(ValueError, match="critic"):
        from stable_baselines3 import PPO

        critic_values(PPO("MlpPolicy", env, n_steps=8, batch_size=8), states)


@pytest.mark.parametrize("n_q_states", [0, 2])
def test_verbose_line_shows_q_estimate_only_when_estimated(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], n_q_states: int
) -> None:
    env = make_vec_env(ENV_ID, n_envs=1, env_kwargs={"episode_length": 5}, monitor_dir=str(tmp_path))
    callback = TaskEvalCallback(eval_freq=10, n_eval_episodes=1, n_q_states=n_q_states, verbose=1)
    TD3("MlpPolicy", env, learning_starts=5, batch_size=8, seed=0).learn(10, callback=callback)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("Eval num_timesteps=")]
    assert len(lines) == len(callback.evaluations) >= 1
    assert all(("Q(s0)=" in line) == (n_q_states > 0) for line in lines)
    assert not any("nan" in line for line in lines)


def test_q_states_need_a_critic_and_fail_at_start() -> None:
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", make_vec_env(ENV_ID, n_envs=1), n_steps=16, batch_size=16, seed=0)
    with pytest.raises(ValueError, match="n_q_states"):
        model.learn(16, callback=TaskEvalCallback(eval_freq=1000, n_q_states=2, verbose=0))
    model.learn(16, callback=TaskEvalCallback(eval_freq=8, n_eval_episodes=1, n_q_states=0, verbose=0))


def test_evaluations_npz_has_the_eval_callback_format(tmp_path: Path) -> None:
    from sb3_qtopt.experiments.callbacks import write_evaluations_npz

    rows = [
        "timesteps,kind,episode,seed,return,discounted_return,task_progress,is_success,length,q_estimate",
        "150,eval,1,1000001,2.0,1.0,0.5,1.0,7,",
        "150,eval,0,1000000,1.0,1.0,0.5,,6,",  # episodes out of order; no success reported: False
        "150,q_state,0,2000000,9.0,9.0,0.5,1.0,6,3.0",  # not an evaluation episode
        "300,eval,0,1000000,3.0,1.0,0.5,0.0,5,",
        "300,eval,1,1000001,4.0,1.0,0.5,1.0,4,",
        "300,final,0,3000000,5.0,1.0,0.5,1.0,4,",
    ]
    (tmp_path / "episodes.csv").write_text("\n".join(rows) + "\n")
    data = np.load(write_evaluations_npz(str(tmp_path / "episodes.csv"), str(tmp_path / "evaluations.npz")))
    assert list(data["timesteps"]) == [150, 300]
    np.testing.assert_array_equal(data["results"], [[1.0, 2.0], [3.0, 4.0]])
    np.testing.assert_array_equal(data["ep_lengths"], [[6, 7], [5, 4]])
    np.testing.assert_array_equal(data["successes"], [[False, True], [False, True]])
    (tmp_path / "episodes.csv").write_text("\n".join(rows[:-2]) + "\n")  # 2 episodes at 150, 1 at 300
    with pytest.raises(ValueError, match="different numbers of episodes"):
        write_evaluations_npz(str(tmp_path / "episodes.csv"), str(tmp_path / "evaluations.npz"))
