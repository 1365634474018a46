import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import LinearSchedule

from sb3_qtopt import CAT, CriticRegularizer, QtOpt
from sb3_qtopt.qtopt.policies import critic_q_values

SMALL = dict(
    learning_starts=50,
    batch_size=16,
    buffer_size=2000,
    policy_kwargs=dict(net_arch=[16, 16]),
    cem_samples=16,
    cem_elites=3,
)


class FakeImageEnv(gym.Env):
    """Tiny 1x36x36 uint8 image env: reward is higher when the action matches the image brightness."""

    observation_space = spaces.Box(0, 255, (1, 36, 36), np.uint8)
    action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def __init__(self):
        self._t = 0
        self._level = 0.0

    def _obs(self) -> np.ndarray:
        return np.full((1, 36, 36), int(255 * self._level), np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        self._level = float(self.np_random.uniform())
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        reward = -float(abs(action[0] - (2 * self._level - 1)))
        self._level = float(self.np_random.uniform())
        return self._obs(), reward, False, self._t >= 20, {}


class FakeDictEnv(gym.Env):
    observation_space = spaces.Dict({"vec": spaces.Box(-1.0, 1.0, (4,), np.float32), "mode": spaces.Discrete(3)})
    action_space = spaces.Box(np.array([0.0, -2.0], np.float32), np.array([1.0, 2.0], np.float32))

    def __init__(self):
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self._t += 1
        return self.observation_space.sample(), float(action[0]), False, self._t >= 15, {}


def test_pendulum_learn_and_logging():
    model = QtOpt("MlpPolicy", "Pendulum-v1", seed=0, **SMALL)
    model.learn(300)
    # SB3 trains once per step after num_timesteps > learning_starts: steps 51..300
    assert model._n_updates == 300 - 50
    values = model.logger.name_to_value
    # train() records were dumped at episode ends; run one more train() and inspect before the dump
    model.train(gradient_steps=2, batch_size=16)
    values = model.logger.name_to_value
    for key in (
        "train/critic_loss",
        "train/regularizer_loss",
        "train/q_value",
        "train/target_q",
        "train/cat_q_change",
        "train/n_updates",
    ):
        assert key in values and np.isfinite(values[key]), key
    obs, _ = gym.make("Pendulum-v1").reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (1,) and -2.0 <= action[0] <= 2.0


def test_cnn_policy_fake_image_env_and_excavation():
    model = QtOpt(
        "CnnPolicy",
        FakeImageEnv(),
        seed=0,
        **{**SMALL, "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16))},
    )
    model.learn(120)
    assert model._n_updates == 120 - SMALL["learning_starts"]
    excavation_env = pytest.importorskip("excavation_env")
    if "Excavation-v0" not in gym.registry:
        pytest.skip("Excavation-v0 not registered yet")
    env = gym.make("Excavation-v0")
    model = QtOpt(
        "CnnPolicy",
        env,
        seed=0,
        **{
            **SMALL,
            "learning_starts": 20,
            "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16)),
        },
    ).learn(40)
    assert model._n_updates == 40 - 20
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    del excavation_env


def test_multi_input_policy_dict_env_scaled_actions():
    model = QtOpt("MultiInputPolicy", FakeDictEnv(), seed=0, **SMALL)
    model.learn(100)
    assert model._n_updates == 100 - SMALL["learning_starts"]
    # actions are stored scaled to [-1, 1] and predicted unscaled to the env's bounds
    assert np.abs(model.replay_buffer.actions[: model.replay_buffer.pos]).max() <= 1.0
    action, _ = model.predict(FakeDictEnv.observation_space.sample(), deterministic=True)
    assert 0.0 <= action[0] <= 1.0 and -2.0 <= action[1] <= 2.0


def test_n_envs_and_epsilon_greedy_per_env():
    env = make_vec_env("Pendulum-v1", n_envs=3, seed=0)
    model = QtOpt("MlpPolicy", env, seed=0, **SMALL)
    model.learn(150)
    obs = env.reset()
    det, _ = model.predict(obs, deterministic=True)
    assert det.shape == (3, 1)
    model.exploration_rate = 1.0
    rand = np.stack([model.predict(obs)[0] for _ in range(20)])
    model.exploration_rate = 0.0
    # epsilon 0: the CEM maximizer with samples from the global RNG (the same as the policy's own search)
    th.manual_seed(1)
    greedy1, _ = model.predict(obs)
    th.manual_seed(1)
    greedy2, _ = model.policy.predict(obs)
    np.testing.assert_array_equal(greedy1, greedy2)
    # deterministic: fixed CEM samples, the same action whatever the global RNG state
    th.manual_seed(2)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], det)
    # uniform random actions: spread over the whole range and independent across envs
    assert rand.std() > 0.8 and not np.allclose(rand[:, 0], rand[:, 1])


def test_epsilon_follows_linear_schedule():
    rates = []

    def record(locals_, globals_):
        rates.append((locals_["self"].num_timesteps, locals_["self"].exploration_rate))
        return True

    model = QtOpt(
        "MlpPolicy",
        "Pendulum-v1",
        seed=0,
        exploration_fraction=0.5,
        exploration_initial_eps=0.9,
        exploration_final_eps=0.1,
        **{**SMALL, "learning_starts": 400},
    )
    model.learn(400, callback=record)
    schedule = LinearSchedule(0.9, 0.1, 0.5)
    # _on_step runs after the callback of step t with progress 1 - t / 400
    for t, rate in rates[1:]:
        assert rate == pytest.approx(schedule(1 - (t - 1) / 400), abs=1e-9)
    assert rates[-1][1] == pytest.approx(0.1)
    assert any(abs(r - 0.5) < 0.01 for _, r in rates)


def _batch_targets(model: QtOpt, replay_data, selection: str, seed: int) -> th.Tensor:
    model.action_selection = selection
    model.policy.action_selection = selection
    th.manual_seed(seed)
    with th.no_grad():
        return model._td_target(replay_data, model.gamma)


def test_maxmin_target_at_least_single_target():
    """eq. (25): max_a min_i Q'_i(s', a) >= min_i Q'_i(s', argmax_a Q'_1(s', a))."""
    model = QtOpt("MlpPolicy", "Pendulum-v1", seed=0, cem_iterations=1, **{**SMALL, "learning_starts": 300})
    model.learn(300)
    # decorrelate the two target critics so that the inequality is strict somewhere
    with th.no_grad():
        for p in model.critic_target.qf1.parameters():
            p.add_(0.3 * th.randn_like(p))
    # with one CEM iteration and the same RNG state both searches see the same candidates: holds per sample
    replay_data = model.replay_buffer.sample(256)
    t_maxmin = _batch_targets(model, replay_data, "maxmin", seed=5)
    t_single = _batch_targets(model, replay_data, "single", seed=5)
    assert (t_maxmin >= t_single - 1e-6).all()
    assert (t_maxmin > t_single + 1e-4).any()
    # with 2 iterations the candidate sets differ: holds in expectation
    model.policy.cem_iterations = 2
    gaps = [
        (_batch_targets(model, replay_data, "maxmin", s) - _batch_targets(model, replay_data, "single", s + 100)).mean().item()
        for s in range(5)
    ]
    assert np.mean(gaps) > 0


def test_target_is_bellman_equation():
    model = QtOpt("MlpPolicy", "Pendulum-v1", seed=0, cem_iterations=1, **{**SMALL, "learning_starts": 300})
    model.learn(300)
    th.manual_seed(3)
    replay_data = model.replay_buffer.sample(64)
    th.manual_seed(4)
    with th.no_grad():
        target = model._td_target(replay_data, 0.9)
        th.manual_seed(4)
        feats = model.critic_target.features_extractor(replay_data.next_observations)
        _, best = model.policy.cem_select(model.critic_target, feats)
    th.testing.assert_close(target, replay_data.rewards + 0.9 * (1 - replay_data.dones) * best.view(-1, 1))


def test_target_policy_online_and_regularizer_variants():
    class Penalty(CriticRegularizer):
        """A CQL-like toy penalty: push Q down at CEM actions."""

        def __init__(self, weight: float = 1.0):
            self.weight = weight

        def loss(self, policy, replay_data, obs, prepared):
            feats = policy.critic.features_extractor(obs)
            with th.no_grad():
                actions, _ = policy.cem_select(policy.critic, feats)
            q = critic_q_values(policy.critic, obs, actions)
            penalty = self.weight * sum(qi.mean() for qi in q)
            return penalty, {"penalty": penalty.item()}

    for reg, kwargs in (
        (None, None),
        (Penalty, dict(weight=0.5)),
        (CAT(epsilon=0.1, adversary="smooth", virtual_target="smooth"), None),
    ):
        model = QtOpt(
            "MlpPolicy",
            "Pendulum-v1",
            seed=0,
            target_policy="online",
            critic_regularizer=reg,
            critic_regularizer_kwargs=kwargs,
            **SMALL,
        )
        model.learn(80)
        model.train(1, 16)
        assert model._n_updates == 80 - SMALL["learning_starts"] + 1
        logged = model.logger.name_to_value
        if reg is None:
            assert model.regularizer is None
            assert "train/regularizer_loss" not in logged
        else:
            assert np.isfinite(logged["train/regularizer_loss"])
        if reg is Penalty:
            assert model.regularizer.weight == 0.5
            assert "train/penalty" in logged
        else:
            assert "train/penalty" not in logged


def test_online_target_policy_picks_with_online_and_scores_with_target_critics():
    """target_policy="online": a' = CEM argmax of the online critics, valued by min_i Q'_i(s', a')."""
    model = QtOpt("MlpPolicy", "Pendulum-v1", seed=0, target_policy="online", **{**SMALL, "learning_starts": 300})
    model.learn(300)
    with th.no_grad():  # make the target critics differ from the online ones
        for p in model.critic_target.parameters():
            p.add_(0.3 * th.randn_like(p))
    replay_data = model.replay_buffer.sample(64)
    with th.no_grad():
        th.manual_seed(4)
        target = model._td_target(replay_data, 0.9)
        th.manual_seed(4)
        actions, _ = model.policy.cem_select(model.critic, model.critic.features_extractor(replay_data.next_observations))
        q_target = th.cat(model.critic_target(replay_data.next_observations, actions), dim=1).min(dim=1, keepdim=True).values
        q_online = th.cat(model.critic(replay_data.next_observations, actions), dim=1).min(dim=1, keepdim=True).values
    expected = replay_data.rewards + 0.9 * (1 - replay_data.dones) * q_target
    th.testing.assert_close(target, expected, rtol=1e-5, atol=1e-5)
    assert not th.allclose(q_target, q_online, atol=1e-3)  # the test can tell the critics apart


def test_regularizer_step_changes_only_critics_in_train():
    """After the TD step and the soft update, the regularizer step moves the critics, not their targets."""
    snapshots = {}

    class Spy(CAT):
        def loss(self, policy, replay_data, obs, prepared):
            snapshots["target"] = [p.clone() for p in policy.critic_target.parameters()]
            snapshots["online"] = [p.clone() for p in policy.critic.parameters()]
            return super().loss(policy, replay_data, obs, prepared)

    model = QtOpt(
        "MlpPolicy", "Pendulum-v1", seed=0, critic_regularizer=Spy, critic_regularizer_kwargs=dict(epsilon=0.5), **SMALL
    )
    model.learn(60)
    target_before_step = [p.clone() for p in model.critic_target.parameters()]
    model.train(1, 16)
    # the soft update happened before the regularizer step ...
    assert any(not th.equal(a, b) for a, b in zip(target_before_step, snapshots["target"], strict=True))
    # ... and the regularizer step did not touch the targets but changed the critics
    assert all(th.equal(a, b) for a, b in zip(snapshots["target"], model.critic_target.parameters(), strict=True))
    assert any(not th.equal(a, b) for a, b in zip(snapshots["online"], model.critic.parameters(), strict=True))


def test_save_load_predict_identical_and_resume(tmp_path):
    model = QtOpt(
        "MlpPolicy",
        "Pendulum-v1",
        seed=0,
        critic_regularizer_kwargs=dict(epsilon=0.05, adversary="smooth"),
        cem_output="mean",
        **SMALL,
    )
    model.learn(120)
    obs = np.stack([model.observation_space.sample() for _ in range(5)])
    th.manual_seed(7)
    before, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = QtOpt.load(tmp_path / "model.zip", env=make_vec_env("Pendulum-v1", n_envs=1))
    th.manual_seed(7)
    after, _ = loaded.predict(obs, deterministic=True)
    np.testing.assert_array_equal(before, after)
    assert (
        isinstance(loaded.regularizer, CAT) and loaded.regularizer.adversary == "smooth" and loaded.regularizer.epsilon == 0.05
    )
    assert loaded.cem_output == loaded.policy.cem_output == "mean"
    for a, b in zip(model.critic_target.parameters(), loaded.critic_target.parameters(), strict=True):
        assert th.equal(a, b)
    assert loaded.critic.optimizer.state_dict()["state"]  # Adam moments restored
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    n_updates = loaded._n_updates
    loaded.learn(30, reset_num_timesteps=False)
    assert loaded._n_updates == n_updates + 30 and loaded.num_timesteps == 150


def test_same_seed_same_learning_curve():
    def run():
        model = QtOpt("MlpPolicy", "Pendulum-v1", seed=3, **SMALL)
        model.learn(150)
        return th.cat([p.detach().flatten() for p in model.critic.parameters()]), model.replay_buffer.rewards[:150].copy()

    (p1, r1), (p2, r2) = run(), run()
    assert th.equal(p1, p2)
    np.testing.assert_array_equal(r1, r2)


def test_hyperparameters_from_yaml():
    """Every QtOpt-specific argument is a plain YAML value, as the RL Zoo passes them."""
    hp = yaml.safe_load(
        """
        cem_samples: 8
        cem_elites: 2
        cem_iterations: 3
        cem_output: mean
        action_selection: single
        target_policy: online
        critic_regularizer: cat
        critic_regularizer_kwargs: {epsilon: 0.02, adversary: smooth, virtual_target: smooth, xi: 1.0e-6}
        exploration_fraction: 0.2
        exploration_initial_eps: 0.5
        exploration_final_eps: 0.01
        target_update_interval: 2
        policy_kwargs: {net_arch: {qf: [8, 8]}}
        """
    )
    model = QtOpt("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=8, **hp)
    assert model.policy.cem_samples == 8 and model.policy.action_selection == "single"
    assert model.regularizer.epsilon == 0.02 and model.regularizer.virtual_target == "smooth"
    model.learn(30)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(cem_elites=10, cem_samples=5), "cem_elites"),
        (dict(cem_samples=0), "cem_samples"),
        (dict(cem_iterations=-1), "cem_iterations"),
        (dict(cem_output="median"), "cem_output"),
        (dict(action_selection="minmax"), "action_selection"),
        (dict(target_policy="actor"), "target_policy"),
        (dict(critic_regularizer="vat"), "critic_regularizer"),
        (dict(critic_regularizer_kwargs=dict(epsilon=-1.0)), "epsilon"),
        (dict(critic_regularizer=None, critic_regularizer_kwargs=dict(epsilon=1.0)), "critic_regularizer_kwargs"),
        (dict(target_update_interval=0), "target_update_interval"),
        (dict(exploration_final_eps=1.5), "exploration_final_eps"),
        (dict(policy_kwargs=dict(cem_samples=4)), "policy_kwargs"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QtOpt("MlpPolicy", "Pendulum-v1", **kwargs)


@pytest.mark.parametrize("env_id", ["CartPole-v1"])
def test_non_box_action_space(env_id):
    with pytest.raises(ValueError, match="Box action space"):
        QtOpt("MlpPolicy", env_id)


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a GPU")
@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_cuda(policy):
    """CEM, the split head and CAT (image perturbations included) run on CUDA."""
    env = "Pendulum-v1" if policy == "MlpPolicy" else FakeImageEnv()
    kwargs = (
        SMALL
        if policy == "MlpPolicy"
        else {**SMALL, "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16))}
    )
    model = QtOpt(policy, env, device="cuda", **kwargs)
    model.learn(100)
    assert next(model.critic.parameters()).is_cuda
    assert model._n_updates == 100 - SMALL["learning_starts"]


def test_deterministic_predict_is_a_function_of_the_observation(tmp_path):
    """SB3's contract (issue #11): same observation, same action, whatever the RNG state, batch or reload."""
    model = QtOpt("MlpPolicy", "Pendulum-v1", seed=0, **SMALL)
    model.learn(120)
    env = gym.make("Pendulum-v1")
    observations = np.stack([env.reset(seed=s)[0] for s in range(6)])
    first = [model.predict(obs, deterministic=True)[0] for obs in observations]
    for seed in (1, 2):
        th.manual_seed(seed)
        np.random.seed(seed)  # noqa: NPY002
        again = [model.predict(obs, deterministic=True)[0] for obs in observations]
        np.testing.assert_array_equal(np.stack(again), np.stack(first))
    # In a batch, in another order: each observation keeps its action (the CEM samples are shared by all states)
    batch, _ = model.predict(observations[::-1], deterministic=True)
    np.testing.assert_allclose(batch[::-1], np.stack(first), atol=1e-5)
    # Deterministic search draws nothing from the global RNG (evaluations do not shift training's stream)
    state = th.get_rng_state()
    model.predict(observations, deterministic=True)
    assert th.equal(th.get_rng_state(), state)
    model.save(tmp_path / "model")
    th.manual_seed(99)
    loaded = QtOpt.load(tmp_path / "model")
    np.testing.assert_array_equal(np.stack([loaded.predict(o, deterministic=True)[0] for o in observations]), np.stack(first))
    # Exploration's greedy action (epsilon 0) and the TD-target CEM stay random
    model.exploration_rate = 0.0
    stochastic = np.stack([model.predict(observations)[0] for _ in range(5)])
    assert not np.allclose(stochastic, stochastic[0])
