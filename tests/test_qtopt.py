import copy
import dataclasses
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.utils import LinearSchedule

from excavation_env import ENV_ID as EXCAVATION_ENV_ID  # importing the package registers Excavation-v0
from sb3_qtopt import CAT, CEMSettings, CriticRegularizer, QtOpt
from sb3_qtopt.qtopt.policies import critic_features, critic_q_values, preprocess_critic_obs

SMALL_CEM = dict(samples=16, elites=3)
SMALL: dict[str, Any] = dict(
    learning_starts=50, batch_size=16, buffer_size=2000, policy_kwargs=dict(net_arch=[16, 16], cem=SMALL_CEM)
)


def small(**policy_kwargs: Any) -> dict[str, Any]:
    """SMALL with ``policy_kwargs`` updated (e.g. ``action_selection="single"``, ``cem={...}``)."""
    return {**SMALL, "policy_kwargs": {**SMALL["policy_kwargs"], **policy_kwargs}}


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

    def _obs(self) -> dict:
        # from the env's generator (seeded by reset), not from the class-level space's unseeded one
        return {"vec": self.np_random.uniform(-1, 1, 4).astype(np.float32), "mode": int(self.np_random.integers(3))}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        return self._obs(), float(action[0]), False, self._t >= 15, {}


def filled_model(env="Pendulum-v1", policy="MlpPolicy", **kwargs) -> QtOpt:
    """A small seeded model with 64 random transitions in its replay buffer and no gradient step yet."""
    model = QtOpt(policy, env, seed=0, **{**SMALL, "learning_starts": 64, **kwargs})
    model.learn(64)
    assert model._n_updates == 0
    return model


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
        **{**SMALL, "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16), cem=SMALL_CEM)},
    )
    model.learn(120)
    assert model._n_updates == 120 - SMALL["learning_starts"]
    env = gym.make(EXCAVATION_ENV_ID)  # registered by importing excavation_env (above)
    model = QtOpt(
        "CnnPolicy",
        env,
        seed=0,
        **{
            **SMALL,
            "learning_starts": 20,
            "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16), cem=SMALL_CEM),
        },
    ).learn(40)
    assert model._n_updates == 40 - 20
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)


def test_multi_input_policy_dict_env_scaled_actions():
    model = QtOpt("MultiInputPolicy", FakeDictEnv(), seed=0, **SMALL)
    model.learn(100)
    assert model._n_updates == 100 - SMALL["learning_starts"]
    # actions are stored scaled to [-1, 1] and predicted unscaled to the env's bounds
    assert np.abs(model.replay_buffer.actions[: model.replay_buffer.pos]).max() <= 1.0
    action, _ = model.predict(FakeDictEnv().reset(seed=1)[0], deterministic=True)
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


def ks_distance_to_uniform(values: np.ndarray) -> float:
    """Kolmogorov-Smirnov distance between the sample ``values`` (in [0, 1]) and the uniform distribution."""
    u, n = np.sort(values), len(values)
    return float(max((np.arange(1, n + 1) / n - u).max(), (u - np.arange(n) / n).max()))


@pytest.mark.parametrize("n_envs", [1, 3])
def test_exploration_replaces_the_greedy_action_by_a_uniform_one_with_probability_epsilon(monkeypatch, n_envs):
    """With probability epsilon an action is uniform over [low, high] (each env on its own), else the CEM action."""
    env = make_vec_env(FakeDictEnv, n_envs=n_envs, seed=0)
    model = QtOpt("MultiInputPolicy", env, seed=0, **SMALL)
    greedy = np.array([7.0, 7.0], np.float32)  # outside the action box: marks the policy's (CEM) action

    def policy_predict(observation, state=None, episode_start=None, deterministic=False):
        return (np.tile(greedy, (n_envs, 1)) if n_envs > 1 else greedy.copy()), state

    monkeypatch.setattr(model.policy, "predict", policy_predict)
    obs = env.reset()
    if n_envs == 1:  # the single-observation branch of predict
        obs = {key: value[0] for key, value in obs.items()}
    model.exploration_rate = 0.3
    actions = np.stack([model.predict(obs)[0] for _ in range(3000 // n_envs)]).reshape(-1, 2)
    is_greedy = (actions == greedy).all(axis=1)
    random_actions = actions[~is_greedy]
    # 3000 draws: the fraction of random actions is 0.3 +- 0.0084 (one standard deviation)
    assert abs(len(random_actions) / len(actions) - 0.3) < 0.04
    low, high = model.action_space.low, model.action_space.high
    assert (random_actions >= low).all() and (random_actions <= high).all()
    for dim in range(2):
        # uniform over [low, high] in every dimension: for 900 uniform draws the distance exceeds 0.08 with
        # probability 1e-5 (Kolmogorov's distribution: 2 exp(-2 n 0.08^2))
        assert ks_distance_to_uniform((random_actions[:, dim] - low[dim]) / (high[dim] - low[dim])) < 0.08
    if n_envs > 1:  # each env is replaced independently
        per_env = is_greedy.reshape(-1, n_envs)
        assert 0 < per_env.all(axis=1).mean() < 1 and (per_env.any(axis=1) & ~per_env.all(axis=1)).any()
    model.exploration_rate = 0.0
    assert (model.predict(obs)[0] == greedy).all()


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
    model.policy.action_selection = selection
    th.manual_seed(seed)
    with th.no_grad():
        return model._td_target(replay_data, model.gamma)


def test_maxmin_target_at_least_single_target():
    """eq. (25): max_a min_i Q'_i(s', a) >= min_i Q'_i(s', argmax_a Q'_1(s', a))."""
    model = QtOpt("MlpPolicy", "Pendulum-v1", seed=0, **{**small(cem={**SMALL_CEM, "iterations": 1}), "learning_starts": 300})
    model.learn(300)
    replay_data = model.replay_buffer.sample(256)
    # make the two target critics prefer opposite actions, Q'_2(s', a) = Q'_1(s', -a), so that the inequality is
    # strict somewhere (perturbing critic 2 at random left the targets equal on all 256 samples for 4 seeds in 50:
    # both critics then had the same argmax in the 1-D action)
    target = model.critic_target
    target.qf1.load_state_dict(target.qf0.state_dict())
    with th.no_grad():
        target.qf1[0].weight[:, target.features_extractor.features_dim :].neg_()
    # with one CEM iteration and the same RNG state both searches see the same candidates: holds per sample
    t_maxmin = _batch_targets(model, replay_data, "maxmin", seed=5)
    t_single = _batch_targets(model, replay_data, "single", seed=5)
    assert (t_maxmin >= t_single - 1e-6).all()
    assert (t_maxmin > t_single + 1e-4).any()
    # with 2 iterations the candidate sets differ: holds in expectation
    model.policy.cem = dataclasses.replace(model.policy.cem, iterations=2)
    gaps = [
        (_batch_targets(model, replay_data, "maxmin", s) - _batch_targets(model, replay_data, "single", s + 100)).mean().item()
        for s in range(5)
    ]
    assert np.mean(gaps) > 0


@pytest.mark.parametrize("action_selection", ["maxmin", "single"])
def test_target_is_bellman_equation_with_terminal_transitions(action_selection):
    """eq. (24) / eq. (3): y = r + gamma (1 - done) max_a min_i Q'_i(s', a), resp. min_i Q'_i(s', argmax_a Q'_1(s', a))."""
    model = filled_model(
        policy_kwargs=small(action_selection=action_selection, cem={**SMALL_CEM, "iterations": 1})["policy_kwargs"]
    )
    replay_data = model.replay_buffer.sample(64)
    # Pendulum never terminates: mark every other transition terminal
    dones = (th.arange(64) % 2).float().view(-1, 1)
    replay_data = replay_data._replace(dones=dones)
    th.manual_seed(4)
    with th.no_grad():
        target = model._td_target(replay_data, 0.9)
        th.manual_seed(4)
        feats = model.critic_target.features_extractor(replay_data.next_observations)
        actions, best = model.policy.cem_select(model.critic_target, feats)
        if action_selection == "single":
            best = th.cat(model.critic_target(replay_data.next_observations, actions), dim=1).min(dim=1).values
    assert (best[1::2].abs() > 1e-3).any()  # so that a target ignoring done would differ
    th.testing.assert_close(target, replay_data.rewards + 0.9 * (1 - dones) * best.view(-1, 1))
    # a terminal transition's target is its reward
    th.testing.assert_close(target[1::2], replay_data.rewards[1::2])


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


def test_cat_perturbations_come_from_the_critics_before_the_td_update():
    """Algorithm 1: the adversarial samples are generated with the critics before the TD update, and the
    regularizer step minimizes eq. 21 at those perturbations with the critics after the TD step and soft update."""
    record = {}

    class Spy(CAT):
        def prepare(self, policy, replay_data, obs, current_q):
            record.update(rng=th.get_rng_state(), obs=obs, actions=replay_data.actions)
            return super().prepare(policy, replay_data, obs, current_q)

        def loss(self, policy, replay_data, obs, prepared):
            record["policy"] = copy.deepcopy(policy)
            loss, logs = super().loss(policy, replay_data, obs, prepared)
            record["loss"] = loss.item()
            return loss, logs

    # a large learning rate, so that the TD step visibly moves the gradients of the critics
    model = filled_model(critic_regularizer=Spy, critic_regularizer_kwargs=dict(epsilon=0.5), learning_rate=0.05)
    before = copy.deepcopy(model.policy)
    model.train(1, 16)
    obs, actions, at_loss = record["obs"], record["actions"], record["policy"]

    def eq_21(perturbation_policy):
        th.set_rng_state(record["rng"])  # the same random start u
        d = model.regularizer.perturbations(perturbation_policy, obs, actions)
        with th.no_grad():
            q_target = [critic_q_values(at_loss.critic_target, obs + d[i][0], actions)[i] for i in range(2)]
            q = [critic_q_values(at_loss.critic, obs + d[i][0], actions)[i] for i in range(2)]
        y_reg = th.minimum(*q_target)
        return sum(((q_i - y_reg) ** 2).mean() for q_i in q).item()

    assert record["loss"] == pytest.approx(eq_21(before), rel=1e-5)
    # perturbations from the critics after the TD update give another loss (the test can tell them apart)
    assert eq_21(at_loss) != pytest.approx(eq_21(before), rel=1e-3)


def test_td_step_is_gradient_descent_on_eq_23_then_soft_update():
    """One gradient step (SGD, no regularizer): w <- w - lr grad sum_i mean (y - Q_i(s, a))^2 (eq. 23), then the
    soft update w' <- (1 - tau) w' + tau w."""
    lr, tau = 0.1, 0.2
    model = filled_model(
        critic_regularizer=None,
        learning_rate=lr,
        tau=tau,
        policy_kwargs=dict(net_arch=[16, 16], optimizer_class=th.optim.SGD, cem=SMALL_CEM),
    )
    before = copy.deepcopy(model.policy)
    np_state, th_state = np.random.get_state(), th.get_rng_state()  # noqa: NPY002
    model.train(1, 16)
    # the same batch (numpy's global RNG) and the same CEM samples (torch's) with the critics before the step
    np.random.set_state(np_state)  # noqa: NPY002
    th.set_rng_state(th_state)
    batch = model.replay_buffer.sample(16)
    with th.no_grad():
        next_obs = preprocess_critic_obs(before.critic_target, batch.next_observations)
        _, next_q = before.cem_select(before.critic_target, critic_features(before.critic_target, next_obs))
        y = batch.rewards + model.gamma * (1 - batch.dones) * next_q.view(-1, 1)
    q = critic_q_values(before.critic, batch.observations, batch.actions)
    loss = sum(((y - q_i) ** 2).mean() for q_i in q)
    params = list(before.critic.parameters())
    grads = th.autograd.grad(loss, params)
    assert all(g.abs().max() > 0 for g in grads)  # both q-networks and their first layers get a gradient
    for new, old, grad in zip(model.critic.parameters(), params, grads, strict=True):
        th.testing.assert_close(new, old - lr * grad, rtol=1e-5, atol=1e-6)
    for new_target, old_target, new in zip(
        model.critic_target.parameters(), before.critic_target.parameters(), model.critic.parameters(), strict=True
    ):
        th.testing.assert_close(new_target, (1 - tau) * old_target + tau * new, rtol=1e-5, atol=1e-6)


def test_target_update_interval_counts_gradient_steps():
    model = filled_model(critic_regularizer=None, target_update_interval=2)

    def target_params():
        return [p.clone() for p in model.critic_target.parameters()]

    start = target_params()
    model.train(1, 16)
    after_one = target_params()
    model.train(1, 16)
    assert all(th.equal(a, b) for a, b in zip(start, after_one, strict=True))
    assert any(not th.equal(a, b) for a, b in zip(after_one, model.critic_target.parameters(), strict=True))


def test_save_load_predict_identical_and_resume(tmp_path):
    model = QtOpt(
        "MlpPolicy",
        "Pendulum-v1",
        seed=0,
        critic_regularizer_kwargs=dict(epsilon=0.05, adversary="smooth"),
        **small(cem={**SMALL_CEM, "output": "mean"}),
    )
    model.learn(120)
    model.observation_space.seed(0)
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
    assert loaded.policy.cem == CEMSettings(samples=16, elites=3, output="mean")
    for a, b in zip(model.critic_target.parameters(), loaded.critic_target.parameters(), strict=True):
        assert th.equal(a, b)
    assert loaded.critic.optimizer.state_dict()["state"]  # Adam moments restored
    assert loaded.replay_buffer is None  # allocated at the first learn(), unless loaded
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    buffer = loaded.replay_buffer
    assert buffer.size() == model.replay_buffer.size()
    n_updates = loaded._n_updates
    loaded.learn(30, reset_num_timesteps=False)
    assert loaded._n_updates == n_updates + 30 and loaded.num_timesteps == 150
    assert loaded.replay_buffer is buffer and buffer.size() == 150  # the loaded buffer, continued


def test_replay_buffer_is_allocated_at_the_first_learn(tmp_path):
    """rl_zoo3.enjoy / record_video load qtopt with its saved buffer_size (their buffer_size=1 is for their own list
    of algorithms): the paper's 250k transitions of 65x84 images must not be allocated to act, only to learn.
    A new model has its buffer at once, as in SB3 (it may be filled before learn())."""
    env = gym.make(EXCAVATION_ENV_ID)
    assert env.observation_space.shape[-2:] == (65, 84)
    small_cnn = dict(net_arch=[8], features_extractor_kwargs=dict(features_dim=8), cem=dict(samples=8, elites=2))
    model = QtOpt("CnnPolicy", env, buffer_size=100, learning_starts=5, batch_size=4, seed=0, policy_kwargs=small_cnn)
    assert model.replay_buffer.buffer_size == 100
    model.buffer_size = 250_000  # saved as the paper's protocol would
    model.save(tmp_path / "model.zip")
    for loaded in (QtOpt.load(tmp_path / "model.zip"), QtOpt.load(tmp_path / "model.zip", env=env)):
        assert loaded.replay_buffer is None and loaded.buffer_size == 250_000
        obs, _ = env.reset(seed=0)
        assert env.action_space.contains(loaded.predict(obs, deterministic=True)[0])
    # learn() after load allocates the buffer with the current n_envs and trains
    loaded = QtOpt.load(tmp_path / "model.zip", env=make_vec_env(EXCAVATION_ENV_ID, n_envs=2), buffer_size=50)
    loaded.learn(20)
    assert loaded.replay_buffer.buffer_size == 25 and loaded.replay_buffer.n_envs == 2  # SB3: buffer_size // n_envs
    assert loaded.replay_buffer.size() == 10 and loaded._n_updates > 0
    with pytest.raises(AssertionError, match="The replay buffer is not defined"):
        QtOpt.load(tmp_path / "model.zip").save_replay_buffer(tmp_path / "none.pkl")  # SB3's message: nothing to save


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
        target_policy: online
        critic_regularizer: cat
        critic_regularizer_kwargs: {epsilon: 0.02, adversary: smooth, virtual_target: smooth, xi: 1.0e-6}
        exploration_fraction: 0.2
        exploration_initial_eps: 0.5
        exploration_final_eps: 0.01
        target_update_interval: 2
        policy_kwargs:
          net_arch: {qf: [8, 8]}
          cem: {samples: 8, elites: 2, iterations: 3, output: mean}
          action_selection: single
        """
    )
    model = QtOpt("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=8, seed=0, **hp)
    assert model.policy.cem == CEMSettings(samples=8, elites=2, iterations=3, output="mean")
    assert model.policy.action_selection == "single"
    assert model.regularizer.epsilon == 0.02 and model.regularizer.virtual_target == "smooth"
    model.learn(30)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(policy_kwargs=dict(cem=dict(elites=10, samples=5))), r"cem.elites \(10\) must not exceed cem.samples \(5\)"),
        (dict(policy_kwargs=dict(cem=dict(samples=0))), "cem.samples must be a positive integer, got 0"),
        (dict(policy_kwargs=dict(cem=dict(iterations=-1))), "cem.iterations must be a positive integer, got -1"),
        (dict(policy_kwargs=dict(cem=dict(output="median"))), r"cem.output must be one of \('best', 'mean'\), got 'median'"),
        (dict(policy_kwargs=dict(cem=dict(dtype="float16"))), "cem.dtype must be one of"),
        (dict(policy_kwargs=dict(cem=dict(sample=8))), r"cem has no setting 'sample' \(did you mean 'samples'\?\)"),
        (dict(policy_kwargs=dict(cem=[64, 5])), "cem must be a CEMSettings, a dict of its fields or None"),
        (dict(policy_kwargs=dict(action_selection="minmax")), "action_selection must be one of"),
        (dict(target_policy="actor"), "target_policy"),
        (dict(critic_regularizer="vat"), "critic_regularizer"),
        (dict(critic_regularizer_kwargs=dict(epsilon=-1.0)), "epsilon"),
        (dict(critic_regularizer=None, critic_regularizer_kwargs=dict(epsilon=1.0)), "critic_regularizer_kwargs"),
        # a typo: the valid names are listed, the nearest one suggested
        (
            dict(critic_regularizer_kwargs=dict(epsilonn=1.0)),
            r"CAT has no argument 'epsilonn' \(did you mean 'epsilon'\?\); valid names: \['epsilon', 'xi', 'adversary'",
        ),
        (dict(critic_regularizer=CAT, critic_regularizer_kwargs=dict(adversery="smooth")), r"did you mean 'adversary'"),
        (dict(target_update_interval=0), "target_update_interval"),
        (dict(exploration_final_eps=1.5), "exploration_final_eps"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        QtOpt("MlpPolicy", "Pendulum-v1", **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(target_policy="bogus"), "target_policy must be one of"),
        (dict(target_update_interval=0), "target_update_interval must be a positive integer, got 0"),
        (dict(gamma=2.0), r"gamma must be a number in \[0, 1\], got 2.0"),
        (dict(exploration_fraction=5.0), "exploration_fraction"),
    ],
)
def test_load_checks_its_kwargs_as_init_does(tmp_path, kwargs, match):
    """load(**kwargs) (and the Zoo's ``-i model.zip -params ...``) sets attributes without __init__: same errors."""
    QtOpt("MlpPolicy", "Pendulum-v1", seed=0, **SMALL).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match=match):
        QtOpt.load(tmp_path / "model.zip", **kwargs)
    QtOpt.load(tmp_path / "model.zip", target_policy="online", gamma=0.9)  # valid values still load


def test_cem_settings_reach_the_policy_through_policy_kwargs():
    """As TQC's n_quantiles: an instance or a plain dict of its fields; the algorithm keeps no copy of them."""
    settings = CEMSettings(samples=12, elites=3, iterations=1, output="mean")
    for cem in (settings, settings.to_dict(), {"samples": 12, "elites": 3, "iterations": 1, "output": "mean"}):
        model = QtOpt("MlpPolicy", "Pendulum-v1", **small(cem=cem, action_selection="single"))
        assert model.policy.cem == settings and model.policy.action_selection == "single"
        assert not any(hasattr(model, name) for name in ("cem_samples", "cem_output", "action_selection", "cem"))
    assert QtOpt("MlpPolicy", "Pendulum-v1", buffer_size=10).policy.cem == CEMSettings(64, 5, 2, "best", "float32")


def test_deprecated_cem_arguments_warn_and_set_the_policy(tmp_path):
    """The QtOpt arguments of earlier versions still work, with a FutureWarning that gives the new spelling."""
    settings = {key: value for key, value in SMALL.items() if key != "policy_kwargs"}
    with pytest.warns(
        FutureWarning, match=r"give policy_kwargs=\{'action_selection': 'single', 'cem': \{'samples': 12, 'output': 'mean'\}\}"
    ):
        model = QtOpt(
            "MlpPolicy", "Pendulum-v1", cem_samples=12, cem_output="mean", action_selection="single", **settings, seed=0
        )
    assert model.policy.cem == CEMSettings(samples=12, output="mean") and model.policy.action_selection == "single"
    new = QtOpt(
        "MlpPolicy",
        "Pendulum-v1",
        **settings,
        seed=0,
        policy_kwargs=dict(cem=dict(samples=12, output="mean"), action_selection="single"),
    )
    for a, b in zip(model.policy.parameters(), new.policy.parameters(), strict=True):
        assert th.equal(a, b)
    # a deprecated argument wins over policy_kwargs, field by field (the Zoo's -params cem_samples:16 over the YAML's cem)
    with pytest.warns(FutureWarning):
        both = QtOpt("MlpPolicy", "Pendulum-v1", cem_samples=6, policy_kwargs=dict(cem=dict(samples=8, output="mean")))
    assert both.policy.cem == CEMSettings(samples=6, output="mean")
    with pytest.raises(TypeError, match="unexpected keyword argument 'cem_sample'"):
        QtOpt("MlpPolicy", "Pendulum-v1", cem_sample=12)
    new.save(tmp_path / "new.zip")
    with pytest.warns(FutureWarning, match="cem_samples"):
        loaded = QtOpt.load(tmp_path / "new.zip", cem_samples=16)
    assert loaded.policy.cem == CEMSettings(samples=16, output="mean") and "cem_samples" not in vars(loaded)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        QtOpt.load(tmp_path / "new.zip")  # no warning without deprecated arguments


def test_public_api_has_version_and_all():
    """As stable_baselines3 and sb3_contrib: the package's version is ``sb3_qtopt.__version__``."""
    import sb3_qtopt
    from sb3_qtopt.version import __version__

    assert sb3_qtopt.__version__ == __version__ and "__version__" in sb3_qtopt.__all__
    assert all(hasattr(sb3_qtopt, name) for name in sb3_qtopt.__all__)


def test_numpy_integer_cem_settings_are_stored_as_ints():
    """A grid over np.arange(...) gives numpy integers, accepted as for batch_size; the model keeps plain ints."""
    numpy_ints = dict(samples=np.int64(16), elites=np.int64(3), iterations=np.int64(2))
    model = QtOpt("MlpPolicy", "Pendulum-v1", buffer_size=100, policy_kwargs=dict(net_arch=[8], cem=numpy_ints))
    cem = model.policy.cem
    values = (cem.samples, cem.elites, cem.iterations)
    assert values == (16, 3, 2) and all(type(value) is int for value in values)


@pytest.mark.parametrize("algo", [TD3, SAC])
def test_load_names_the_algorithm_that_saved_the_file(tmp_path, algo):
    algo("MlpPolicy", "Pendulum-v1", buffer_size=10, seed=0, policy_kwargs=dict(net_arch=[8])).save(tmp_path / "other.zip")
    name = algo.__name__
    for env in (None, make_vec_env("Pendulum-v1", n_envs=1, seed=0)):
        with pytest.raises(
            ValueError, match=rf"other.zip was saved by {name} \(its policy class is .*{name}Policy\), not by QtOpt"
        ):
            QtOpt.load(tmp_path / "other.zip", env=env)


def test_load_keeps_the_error_of_a_qtopt_file(tmp_path):
    """A QtOpt file that fails to load for another reason keeps SB3's error."""
    QtOpt("MlpPolicy", "Pendulum-v1", seed=0, **SMALL).save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        QtOpt.load(tmp_path / "model.zip", env=gym.make("MountainCarContinuous-v0"))
    with pytest.raises(FileNotFoundError):
        QtOpt.load(tmp_path / "missing.zip")


@pytest.mark.parametrize("env_id", ["CartPole-v1"])
def test_non_box_action_space(env_id):
    with pytest.raises(ValueError, match="Box action space"):
        QtOpt("MlpPolicy", env_id)


@pytest.mark.parametrize("low, high", [(-np.inf, np.inf), ([-1.0, -np.inf], [1.0, 1.0])])
def test_unbounded_action_space_is_a_value_error(low, high):
    """CEM needs a box to search: a ValueError naming the space (SB3's own check is an AssertionError)."""
    env = FakeDictEnv()
    env.action_space = spaces.Box(np.broadcast_to(low, 2).astype(np.float32), np.broadcast_to(high, 2).astype(np.float32))
    with pytest.raises(ValueError, match=r"QtOpt needs finite action bounds for the CEM search, got Box\(.*inf"):
        QtOpt("MultiInputPolicy", env)


def test_zero_width_action_dimension_is_a_value_error():
    """SB3 scales actions by 1 / (high - low): low == high would make every stored action NaN."""
    env = FakeDictEnv()
    env.action_space = spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 0.0], np.float32))
    with pytest.raises(ValueError, match=r"low == high in dimension\(s\) \[1\]"):
        QtOpt("MultiInputPolicy", env)


def test_unbounded_action_space_is_a_value_error_in_set_env_and_load(tmp_path):
    bounded, unbounded = FakeDictEnv(), FakeDictEnv()
    unbounded.action_space = spaces.Box(-np.inf, np.inf, bounded.action_space.shape, np.float32)
    model = QtOpt("MultiInputPolicy", bounded, **SMALL)
    with pytest.raises(ValueError, match="QtOpt needs finite action bounds"):
        model.set_env(unbounded)
    model.save(tmp_path / "model.zip")
    with pytest.raises(ValueError, match="QtOpt needs finite action bounds"):
        QtOpt.load(tmp_path / "model.zip", env=unbounded)


@pytest.mark.skipif(not th.cuda.is_available(), reason="needs a GPU")
@pytest.mark.parametrize("policy", ["MlpPolicy", "CnnPolicy"])
def test_cuda(policy):
    """CEM, the split head and CAT (image perturbations included) run on CUDA."""
    env = "Pendulum-v1" if policy == "MlpPolicy" else FakeImageEnv()
    kwargs = (
        SMALL
        if policy == "MlpPolicy"
        else {**SMALL, "policy_kwargs": dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16), cem=SMALL_CEM)}
    )
    model = QtOpt(policy, env, device="cuda", seed=0, **kwargs)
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
