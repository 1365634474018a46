"""Interface tests of the reference policies and of the one evaluation loop (their success figures are
measured by ``benchmarks/env_studies/reference_policies.py``, not here)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from excavation_env import ENV_ID, ExcavationEnv
from excavation_env import geometry as geo
from excavation_env.evaluation import SUMMARY_KEYS, run_episode, run_episodes, summarize
from excavation_env.policies import (
    GreedyPolicy,
    RandomPolicy,
    ScriptedPolicy,
    evaluate_excavation,
    make_policy,
)


@pytest.mark.parametrize("cls", [RandomPolicy, ScriptedPolicy, GreedyPolicy])
def test_predict_gives_valid_actions(cls):
    env = gym.make(ENV_ID)
    policy = cls(env, seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        action, state = policy.predict(obs, state=None, episode_start=np.ones(1, bool), deterministic=True)
        assert state is None  # SB3's (action, state); no recurrent state
        assert action.shape == (3,) and action.dtype == np.float32
        assert env.action_space.contains(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break


def test_random_policy_is_seeded():
    env = ExcavationEnv()
    a = RandomPolicy(env, seed=1).predict(None)[0]
    b = RandomPolicy(env, seed=1).predict(None)[0]
    c = RandomPolicy(env, seed=2).predict(None)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # the state is handed back unchanged, whatever it is
    marker = object()
    assert RandomPolicy(env, seed=1).predict(None, state=marker)[1] is marker


def test_greedy_leaves_the_env_untouched_and_picks_the_fullest_candidate():
    env = ExcavationEnv()
    env.reset(seed=3)
    env.step(np.array([0.0, 0.5, 1.0], np.float32))
    state = env.get_state()
    policy = GreedyPolicy(env, seed=5, n_candidates=8)
    action, _ = policy.predict(None)
    after = env.get_state()
    assert np.array_equal(after["heights"], state["heights"]) and after["steps"] == state["steps"]
    assert after["rng"] == state["rng"]
    # Re-draw the same candidates and check the choice is the best one.
    candidates = np.random.default_rng(5).uniform(-1, 1, (8, 3)).astype(np.float32)
    fills = []
    for candidate in candidates:
        env.set_state(state)
        fills.append(env.step(candidate)[1])
    env.set_state(state)
    assert np.array_equal(action, candidates[int(np.argmax(fills))])


def test_scripted_digs_from_the_chosen_side_and_is_deterministic():
    env = ExcavationEnv()
    obs, _ = env.reset(seed=0)
    left = ScriptedPolicy(env, side="left").act(obs)
    right = ScriptedPolicy(env, side="right").act(obs)
    assert np.array_equal(left, ScriptedPolicy(env, side="left").predict(obs, deterministic=False)[0])
    assert left[0] < 0 < right[0]
    # It starts where the soil begins, and its first scoop of a fresh pile keeps the episode going.
    _, reward, terminated, *_ = env.step(left)
    assert reward >= env.config.min_fill and not terminated


def test_scripted_on_mirrored_landscape_mirrors_its_action():
    env = ExcavationEnv(image_size=(50, 64))
    x, y = geo.cell_centres()
    heights = 0.6 * np.clip(1 - np.hypot(x - 1.5, y - 6.0) / 2.5, 0, None)
    obs, _ = env.reset(seed=0, options={"heights": heights})
    mirrored, _ = env.reset(seed=0, options={"heights": heights[:, ::-1].copy()})
    a = ScriptedPolicy(env, side="left").act(obs)
    b = ScriptedPolicy(env, side="right").act(mirrored)
    np.testing.assert_allclose(a, [-b[0], b[1], b[2]], atol=1e-6)


def test_policy_argument_validation():
    env = ExcavationEnv()
    with pytest.raises(ValueError, match="side"):
        ScriptedPolicy(env, side="top")
    with pytest.raises(ValueError, match="n_candidates"):
        GreedyPolicy(env, n_candidates=0)
    with pytest.raises(ValueError, match="Unknown policy"):
        make_policy("optimal", env)
    with pytest.raises(TypeError, match="Excavation-v0"):
        RandomPolicy(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate_excavation("random", n_episodes=0)


def test_evaluate_excavation_summary():
    result = evaluate_excavation("scripted", n_episodes=2, seed=0)
    assert set(result) == {"policy", *SUMMARY_KEYS}
    assert result["policy"] == "scripted" and result["n_episodes"] == 2
    assert result["mean_task_progress"] > 0.5  # scripted digging clears most of the target area
    assert result["mean_ep_length"] > 2  # scripted digging lasts many scoops (cut short below)
    # Same seed, same figures; env kwargs are passed through.
    assert evaluate_excavation("scripted", n_episodes=2, seed=0) == result
    short = evaluate_excavation("scripted", n_episodes=2, seed=0, max_steps=2)
    assert short["mean_ep_length"] <= 2
    # The per-episode numbers on request, consistent with the summary.
    detailed = evaluate_excavation("scripted", n_episodes=2, seed=0, return_episodes=True)
    assert {k: v for k, v in detailed.items() if k != "episodes"} == result
    assert [e["seed"] for e in detailed["episodes"]] == [0, 1]
    assert np.mean([e["return"] for e in detailed["episodes"]]) == pytest.approx(result["mean_return"])
    assert np.mean([e["task_progress"] for e in detailed["episodes"]]) == pytest.approx(result["mean_task_progress"])
    assert np.mean([e["is_success"] for e in detailed["episodes"]]) == pytest.approx(result["success_rate"])
    assert np.mean([e["length"] for e in detailed["episodes"]]) == pytest.approx(result["mean_ep_length"])


def test_evaluate_excavation_accepts_factories_and_predict_objects():
    class Fixed:
        def predict(self, observation, state=None, episode_start=None, deterministic=False):
            return np.array([0.0, 1.0, 1.0], np.float32), None

    result = evaluate_excavation(Fixed(), n_episodes=2)
    # an independent rollout of the same constant action on the same seeds
    returns, lengths = [], []
    for seed in (0, 1):
        env = ExcavationEnv()
        env.reset(seed=seed)
        total, steps, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(np.array([0.0, 1.0, 1.0], np.float32))
            total, steps, done = total + float(reward), steps + 1, terminated or truncated
        returns.append(total)
        lengths.append(steps)
    assert result["policy"] == "Fixed"
    assert result["mean_return"] == pytest.approx(np.mean(returns)) and result["mean_ep_length"] == np.mean(lengths)
    random_by_name = {**evaluate_excavation("random", n_episodes=2, seed=3), "policy": "random"}
    by_factory = evaluate_excavation(lambda env, seed: RandomPolicy(env, seed), n_episodes=2, seed=3)
    assert by_factory == random_by_name
    # a ReferencePolicy subclass is a factory too (it has a predict attribute, but it is a class)
    assert evaluate_excavation(RandomPolicy, n_episodes=2, seed=3) == random_by_name
    # an instance is bound to another env: it would plan on that one
    with pytest.raises(TypeError, match="instance"):
        evaluate_excavation(GreedyPolicy(ExcavationEnv()), n_episodes=1)


class Recorder:
    """A policy with SB3's predict that records its calls and counts steps in its recurrent state."""

    def __init__(self, action: np.ndarray) -> None:
        self.action = action
        self.calls: list[tuple[object, bool, bool, object]] = []

    def predict(self, observation, state=None, episode_start=None, deterministic=False):
        self.calls.append((observation, bool(np.asarray(episode_start).all()), deterministic, state))
        return self.action, (0 if state is None else state + 1)


def _independent_rollout(env: ExcavationEnv, seed: int, action: np.ndarray, gamma: float) -> tuple[float, float, int, dict]:
    env.reset(seed=seed)
    info: dict[str, Any]
    total, discounted, steps, done, info = 0.0, 0.0, 0, False, {}
    while not done:
        _, reward, terminated, truncated, info = env.step(action)
        discounted += gamma**steps * float(reward)
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
    return total, discounted, steps, info


def test_run_episode_matches_an_independent_rollout_and_follows_sb3s_predict_protocol():
    env = ExcavationEnv(image_size=(36, 44))
    action = np.array([0.2, 0.6, 0.8], np.float32)
    policy = Recorder(action)
    episode = run_episode(policy, env, seed=7, deterministic=True, gamma=0.9)
    total, discounted, steps, info = _independent_rollout(ExcavationEnv(image_size=(36, 44)), 7, action, 0.9)
    assert episode.seed == 7 and episode.ended and episode.length == steps >= 2
    assert episode.total_return == pytest.approx(total) and episode.discounted_return == pytest.approx(discounted)
    assert episode.discounted_return < episode.total_return  # discounted, not the plain sum
    assert episode.task_progress == pytest.approx(info["task_progress"]) and episode.is_success == float(info["is_success"])
    # episode_start is True on the first step only, the state is handed back, deterministic is passed on
    assert [c[1] for c in policy.calls] == [True] + [False] * (steps - 1)
    assert [c[3] for c in policy.calls] == [None, *range(steps - 1)]
    assert all(c[2] is True for c in policy.calls)
    # the first observation is the one of reset(seed=7)
    np.testing.assert_array_equal(policy.calls[0][0], ExcavationEnv(image_size=(36, 44)).reset(seed=7)[0])


def test_run_episodes_seeds_each_episode_and_preprocesses_only_the_policy_input():
    env = ExcavationEnv(image_size=(36, 44))
    policy = Recorder(np.array([0.0, 1.0, 1.0], np.float32))
    episodes = run_episodes(policy, env, [5, 3, 5], preprocess=lambda obs: obs.astype(np.float32) / 255.0)
    assert [e.seed for e in episodes] == [5, 3, 5]
    assert episodes[0].total_return == episodes[2].total_return != episodes[1].total_return
    assert all(call[0].dtype == np.float32 and call[0].max() <= 1.0 for call in policy.calls)
    assert episodes[0].last_observation.dtype == np.uint8  # the raw observation
    summary = summarize(episodes)
    assert set(summary) == set(SUMMARY_KEYS) and summary["n_episodes"] == 3
    returns = [e.total_return for e in episodes]
    assert summary["mean_return"] == pytest.approx(np.mean(returns)) and summary["std_return"] == pytest.approx(
        np.std(returns)
    )
    assert summary["mean_ep_length"] == pytest.approx(np.mean([e.length for e in episodes]))


def test_run_episode_stops_at_max_steps_and_keeps_the_last_state_before_the_end():
    env = ExcavationEnv(image_size=(36, 44))
    policy = Recorder(np.array([0.0, 1.0, 1.0], np.float32))
    full = run_episode(policy, env, seed=1)
    assert full.ended and full.length >= 2
    # an episode that ends keeps the observation before its last step (the one its last action was for)
    np.testing.assert_array_equal(full.last_observation, policy.calls[full.length - 1][0])
    cut = run_episode(policy, env, seed=1, max_steps=1)
    assert not cut.ended and cut.length == 1
    # after one step the last observation is the one the second step of the full episode saw
    np.testing.assert_array_equal(cut.last_observation, policy.calls[1][0])
    none = run_episode(policy, env, seed=1, max_steps=0)
    assert none.length == 0 and np.isnan(none.task_progress) and np.isnan(none.is_success)
    np.testing.assert_array_equal(none.last_observation, env.reset(seed=1)[0])


def test_run_episode_reports_nan_without_task_infos_and_rejects_bad_input():
    env = gym.make("Pendulum-v1", max_episode_steps=5)
    episode = run_episode(Recorder(np.zeros(1, np.float32)), env, seed=0)
    assert episode.length == 5 and np.isnan(episode.task_progress) and np.isnan(episode.is_success)
    with pytest.raises(ValueError, match="seed"):
        run_episode(Recorder(np.zeros(1, np.float32)), env, seed=-1)
    with pytest.raises(ValueError, match="gamma"):
        run_episode(Recorder(np.zeros(1, np.float32)), env, seed=0, gamma=1.5)
    with pytest.raises(ValueError, match="max_steps"):
        run_episode(Recorder(np.zeros(1, np.float32)), env, seed=0, max_steps=-2)
    with pytest.raises(ValueError, match="predict"):
        run_episode(object(), env, seed=0)
    with pytest.raises(ValueError, match="seeds"):
        run_episodes(Recorder(np.zeros(1, np.float32)), env, [])
    with pytest.raises(ValueError, match="episodes"):
        summarize([])
