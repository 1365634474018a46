"""Interface tests of the reference policies (their success figures are measured by
``benchmarks/reference_policies.py``, not here)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from excavation_env import ENV_ID, ExcavationEnv
from excavation_env import geometry as geo
from excavation_env.policies import (
    GreedyPolicy,
    RandomPolicy,
    ScriptedPolicy,
    evaluate_policy,
    make_policy,
)


@pytest.mark.parametrize("cls", [RandomPolicy, ScriptedPolicy, GreedyPolicy])
def test_predict_gives_valid_actions(cls):
    env = gym.make(ENV_ID)
    policy = cls(env, seed=0)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        action = policy.predict(obs)
        assert action.shape == (3,) and action.dtype == np.float32
        assert env.action_space.contains(action)
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            break


def test_random_policy_is_seeded():
    env = ExcavationEnv()
    a = [RandomPolicy(env, seed=1).predict(None) for _ in range(1)]
    b = [RandomPolicy(env, seed=1).predict(None) for _ in range(1)]
    c = RandomPolicy(env, seed=2).predict(None)
    assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], c)


def test_greedy_leaves_the_env_untouched_and_picks_the_fullest_candidate():
    env = ExcavationEnv()
    env.reset(seed=3)
    env.step(np.array([0.0, 0.5, 1.0], np.float32))
    state = env.get_state()
    policy = GreedyPolicy(env, seed=5, n_candidates=8)
    action = policy.predict(None)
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
    left = ScriptedPolicy(env, side="left").predict(obs)
    right = ScriptedPolicy(env, side="right").predict(obs)
    assert np.array_equal(left, ScriptedPolicy(env, side="left").predict(obs))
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
    a = ScriptedPolicy(env, side="left").predict(obs)
    b = ScriptedPolicy(env, side="right").predict(mirrored)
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
        evaluate_policy("random", n_episodes=0)


def test_evaluate_policy_summary():
    result = evaluate_policy("scripted", n_episodes=2, seed=0)
    assert set(result) == {
        "policy",
        "n_episodes",
        "mean_return",
        "std_return",
        "mean_task_progress",
        "std_task_progress",
        "success_rate",
        "mean_length",
    }
    assert result["policy"] == "scripted" and result["n_episodes"] == 2
    assert 0.0 <= result["mean_task_progress"] <= 1.0 and 0.0 <= result["success_rate"] <= 1.0
    assert result["mean_length"] > 2  # scripted digging lasts many scoops (cut short below)
    # Same seed, same figures; env kwargs are passed through.
    assert evaluate_policy("scripted", n_episodes=2, seed=0) == result
    short = evaluate_policy("scripted", n_episodes=2, seed=0, max_steps=2)
    assert short["mean_length"] <= 2


def test_evaluate_policy_accepts_factories_and_predict_objects():
    class Fixed:
        def predict(self, observation, deterministic=True):
            return np.array([0.0, 1.0, 1.0], np.float32), None

    result = evaluate_policy(Fixed(), n_episodes=2)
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
    assert result["mean_return"] == pytest.approx(np.mean(returns)) and result["mean_length"] == np.mean(lengths)
    random_by_name = {**evaluate_policy("random", n_episodes=2, seed=3), "policy": "random"}
    by_factory = evaluate_policy(lambda env, seed: RandomPolicy(env, seed), n_episodes=2, seed=3)
    assert by_factory == random_by_name
    # a ReferencePolicy subclass is a factory too (it has a predict attribute, but it is a class)
    assert evaluate_policy(RandomPolicy, n_episodes=2, seed=3) == random_by_name
    # an instance is bound to another env: it would plan on that one
    with pytest.raises(TypeError, match="instance"):
        evaluate_policy(GreedyPolicy(ExcavationEnv()), n_episodes=1)
