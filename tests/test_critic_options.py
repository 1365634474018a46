"""Critic options of issue #10 item 4 and the CEM settings in ``policy_kwargs`` (issue #11 item 6).

- ``separate_critic_networks=True``: one features extractor per q-network (:class:`SeparateFeaturesCritic`);
- ``CAT(epsilon_reference_shape=...)``: epsilon scaled to the image size;
- the CEM settings written into ``QtOpt.policy_kwargs`` (as SB3's SAC writes ``use_sde``).
"""

import copy
import json
import warnings
import zipfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.save_util import load_from_zip_file, save_to_zip_file
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch.nn import functional as F

from sb3_qtopt import CAT, CEMSettings, QtOpt
from sb3_qtopt.experiments.values import critic_values
from sb3_qtopt.qtopt.policies import (
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    SeparateFeaturesCritic,
    SplitQHead,
    critic_features,
    critic_q_values,
    preprocess_critic_obs,
    split_head_q_values,
)

IMG_SPACE = spaces.Box(0, 255, (1, 36, 44), np.uint8)
VEC_SPACE = spaces.Box(-1.0, 1.0, (5,), np.float32)
DICT_SPACE = spaces.Dict({"img": spaces.Box(0, 255, (1, 36, 36), np.uint8), "vec": VEC_SPACE, "mode": spaces.Discrete(3)})
ACT_SPACE = spaces.Box(-1.0, 1.0, (3,), np.float32)
CNN_KWARGS: dict[str, Any] = dict(net_arch=[16, 16], features_extractor_kwargs=dict(features_dim=16))


def lr(_: float) -> float:
    return 1e-3


def batch(space: spaces.Space, n: int, seed: int = 0) -> tuple[th.Tensor, th.Tensor]:
    space.seed(seed)
    gen = th.Generator().manual_seed(seed)
    obs = th.as_tensor(np.stack([space.sample() for _ in range(n)]))
    return obs, th.rand(n, 3, generator=gen) * 2 - 1


def shared_and_separate(policy_class=CnnPolicy, obs_space=IMG_SPACE, **kwargs):
    """A shared-CNN policy and a separate-CNN policy whose every extractor holds the shared one's weights."""
    th.manual_seed(0)
    shared = policy_class(obs_space, ACT_SPACE, lr, **kwargs)
    separate = policy_class(obs_space, ACT_SPACE, lr, separate_critic_networks=True, **kwargs)
    for critic in ("critic", "critic_target"):
        source, dest = getattr(shared, critic), getattr(separate, critic)
        for extractor in dest.features_extractors:
            extractor.load_state_dict(source.features_extractor.state_dict())
        for q_src, q_dst in zip(source.q_networks, dest.q_networks, strict=True):
            q_dst.load_state_dict(q_src.state_dict())
    return shared, separate


def test_separate_critic_structure():
    th.manual_seed(0)
    policy = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, separate_critic_networks=True, n_critics=3, **CNN_KWARGS)
    for critic in (policy.critic, policy.critic_target):
        assert isinstance(critic, SeparateFeaturesCritic)
        extractors = critic.features_extractors
        assert len(extractors) == 3 and len({id(e) for e in extractors}) == 3
        # distinct weights (each extractor initialized on its own), all trained by the optimizer
        assert not th.equal(extractors[0].cnn[0].weight, extractors[1].cnn[0].weight)
    optimized = {id(p) for group in policy.critic.optimizer.param_groups for p in group["params"]}
    assert all(id(p) in optimized for e in policy.critic.features_extractors for p in e.parameters())
    # the target starts as a copy, with its own modules
    for p, q in zip(policy.critic.parameters(), policy.critic_target.parameters(), strict=True):
        assert th.equal(p, q) and p is not q
    assert {k.split(".")[0] for k in policy.critic.state_dict()} == {
        "features_extractor",
        "features_extractor1",
        "features_extractor2",
        "qf0",
        "qf1",
        "qf2",
    }
    # the default stays SB3's shared critic
    assert type(CnnPolicy(IMG_SPACE, ACT_SPACE, lr, **CNN_KWARGS).critic) is ContinuousCritic
    with pytest.raises(ValueError, match="separate_critic_networks"):
        CnnPolicy(IMG_SPACE, ACT_SPACE, lr, separate_critic_networks="yes", **CNN_KWARGS)


@pytest.mark.parametrize("which", [0, 1])
def test_loss_of_one_critic_trains_only_its_own_cnn(which):
    th.manual_seed(0)
    policy = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, separate_critic_networks=True, **CNN_KWARGS)
    critic = policy.critic
    obs, actions = batch(IMG_SPACE, 8)
    q = critic_q_values(critic, preprocess_critic_obs(critic, obs), actions)
    critic.optimizer.zero_grad()
    q[which].pow(2).mean().backward()
    own, other = critic.features_extractors[which], critic.features_extractors[1 - which]
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in own.parameters())
    assert all(p.grad is None for p in other.parameters())
    assert all(p.grad is None for p in critic.q_networks[1 - which].parameters())
    # The shared critic, for contrast: critic 2's loss reaches the one CNN
    shared = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, **CNN_KWARGS).critic
    q_shared = critic_q_values(shared, preprocess_critic_obs(shared, obs), actions)
    q_shared[1].pow(2).mean().backward()
    assert all(p.grad is not None for p in shared.features_extractor.parameters())


@pytest.mark.parametrize(
    "policy_class, obs_space, kwargs",
    [(CnnPolicy, IMG_SPACE, CNN_KWARGS), (MlpPolicy, VEC_SPACE, dict(net_arch=[16])), (MultiInputPolicy, DICT_SPACE, {})],
)
def test_separate_equals_shared_with_equal_weights(policy_class, obs_space, kwargs):
    """With every extractor holding the shared one's weights, all numbers equal the shared critic's."""
    shared, separate = shared_and_separate(policy_class, obs_space, **kwargs)
    obs_space.seed(1)
    if isinstance(obs_space, spaces.Dict):
        obs = {k: th.as_tensor(np.stack([s.sample() for _ in range(6)])) for k, s in obs_space.spaces.items()}
    else:
        obs = th.as_tensor(np.stack([obs_space.sample() for _ in range(6)]))
    actions = th.rand(6, 3, generator=th.Generator().manual_seed(1)) * 2 - 1
    cands = th.rand(6, 7, 3, generator=th.Generator().manual_seed(2)) * 2 - 1
    a, b = shared.critic, separate.critic
    pa, pb = preprocess_critic_obs(a, obs), preprocess_critic_obs(b, obs)
    with th.no_grad():
        for x, y in zip(a(obs, actions), b(obs, actions), strict=True):  # ContinuousCritic.forward
            assert th.equal(x, y)
        assert th.equal(a.q1_forward(obs, actions), b.q1_forward(obs, actions))
        for x, y in zip(critic_q_values(a, pa, actions), critic_q_values(b, pb, actions), strict=True):
            assert th.equal(x, y)
        fa, fb = critic_features(a, pa), critic_features(b, pb)
        assert fb.shape == (2, *fa.shape)
        assert th.equal(split_head_q_values(a, fa, cands), split_head_q_values(b, fb, cands))
        assert th.equal(split_head_q_values(a, fa, cands, (1,)), split_head_q_values(b, fb, cands, (1,)))
        for selection in ("maxmin", "single"):
            ra = shared.cem_select(a, fa, selection, generator=th.Generator().manual_seed(3))
            rb = separate.cem_select(b, fb, selection, generator=th.Generator().manual_seed(3))
            assert th.equal(ra[0], rb[0]) and th.equal(ra[1], rb[1])
    # TD-style loss: the q-networks get the same gradients, and the separate extractors' gradients add up
    # to the shared extractor's (which sums both critics' terms in one backward pass)
    for critic, pre in ((a, pa), (b, pb)):
        critic.optimizer.zero_grad()
        sum(q.pow(2).mean() for q in critic_q_values(critic, pre, actions)).backward()
    for q_a, q_b in zip(a.q_networks, b.q_networks, strict=True):
        for p, q in zip(q_a.parameters(), q_b.parameters(), strict=True):
            th.testing.assert_close(p.grad, q.grad, rtol=1e-5, atol=1e-7)
    for p, *qs in zip(a.features_extractor.parameters(), *(e.parameters() for e in b.features_extractors), strict=True):
        th.testing.assert_close(p.grad, sum(q.grad for q in qs), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("change", ["first_layer_not_linear", "layer_norm"])
def test_split_head_fallbacks_with_separate_features(change):
    """Networks that are not create_mlp ones are evaluated per critic on its own features."""
    _, separate = shared_and_separate(MlpPolicy, VEC_SPACE, net_arch=[8, 8])
    critic = separate.critic
    for q_net in critic.q_networks:
        if change == "layer_norm":  # split first layer, the rest per critic
            q_net.insert(2, th.nn.LayerNorm(8))
        else:  # no split at all: the concatenated input per critic
            q_net[0] = th.nn.Sequential(q_net[0])
    with th.no_grad():
        for p in critic.features_extractors[1].parameters():  # (no parameters: make the features differ)
            p.add_(1.0)
        critic.features_extractors[1].flatten = th.nn.Sequential(th.nn.Flatten(), th.nn.Tanh())
        obs, _ = batch(VEC_SPACE, 4)
        cands = th.rand(4, 5, 3, generator=th.Generator().manual_seed(0)) * 2 - 1
        features = critic_features(critic, obs)
        assert not th.equal(features[0], features[1])
        assert SplitQHead(critic, features).split == (change == "layer_norm")
        fast = split_head_q_values(critic, features, cands)
        ref = th.stack(critic(obs.repeat_interleave(5, 0), cands.reshape(-1, 3))).view(2, 4, 5)
    th.testing.assert_close(fast, ref, rtol=1e-6, atol=1e-6)


def cat_batch(obs_space: spaces.Space, n: int = 8) -> ReplayBufferSamples:
    obs, actions = batch(obs_space, n)
    return ReplayBufferSamples(obs, actions, obs, th.zeros(n, 1), th.zeros(n, 1))  # type: ignore[arg-type]


def test_cat_with_separate_critics_uses_each_critics_own_network():
    th.manual_seed(0)
    policy = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, separate_critic_networks=True, **CNN_KWARGS)
    with th.no_grad():
        for p in policy.critic_target.parameters():
            p.add_(0.05 * th.randn_like(p))
    cat = CAT(epsilon=0.5, xi=1e-3)
    cat.setup(policy)
    data = cat_batch(IMG_SPACE)
    obs = preprocess_critic_obs(policy.critic, data.observations)
    th.manual_seed(1)
    perturbations = cat.perturbations(policy, obs, data.actions)
    # d_i = epsilon g_i / |g_i| with g_i the gradient of Q_i through critic i's own CNN and head
    th.manual_seed(1)
    u = th.randn_like(obs)
    u = u / u.flatten(1).norm(dim=1).view(-1, 1, 1, 1)
    for i, (extractor, q_net) in enumerate(zip(policy.critic.features_extractors, policy.critic.q_networks, strict=True)):
        d = (1e-3 * u).requires_grad_(True)
        q_i = q_net(th.cat([extractor(obs + d), data.actions], dim=1))
        (g,) = th.autograd.grad(q_i.sum(), d)
        expected = 0.5 * g / g.flatten(1).norm(dim=1).view(-1, 1, 1, 1)
        th.testing.assert_close(perturbations[i][0], expected, rtol=1e-4, atol=1e-6)
    # eq. (20)/(21): critic k at its own perturbation, through its own CNN
    loss, logs = cat.loss(policy, data, obs, perturbations)
    with th.no_grad():
        y = (
            th.stack(
                [
                    q(th.cat([e(obs + perturbations[k][0]), data.actions], 1)).view(-1)
                    for k, (e, q) in enumerate(
                        zip(policy.critic_target.features_extractors, policy.critic_target.q_networks, strict=True)
                    )
                ]
            )
            .min(0)
            .values
        )
    q_adv = [
        q(th.cat([e(obs + perturbations[k][0]), data.actions], 1)).view(-1)
        for k, (e, q) in enumerate(zip(policy.critic.features_extractors, policy.critic.q_networks, strict=True))
    ]
    th.testing.assert_close(loss, sum(F.mse_loss(q, y) for q in q_adv), rtol=1e-5, atol=1e-7)
    assert logs["cat_virtual_target"] == pytest.approx(y.mean().item(), rel=1e-5)


class ImageEnv(gym.Env):
    observation_space = spaces.Box(0, 255, (1, 36, 44), np.uint8)
    action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def _obs(self) -> np.ndarray:
        return self.np_random.integers(0, 256, (1, 36, 44), dtype=np.uint8)

    def step(self, action):
        self._t += 1
        return self._obs(), -float(np.abs(action).sum()), False, self._t >= 10, {}


SMALL = dict(learning_starts=20, batch_size=8, buffer_size=200, seed=0)
SMALL_CEM = dict(samples=8, elites=2)


@pytest.mark.parametrize("selection, regularizer", [("maxmin", "cat"), ("single", None)])
def test_separate_critics_learn_save_load_and_values(tmp_path, selection, regularizer):
    model = QtOpt(
        "CnnPolicy",
        ImageEnv(),
        critic_regularizer=regularizer,
        policy_kwargs=dict(separate_critic_networks=True, action_selection=selection, cem=SMALL_CEM, **CNN_KWARGS),
        **SMALL,
    )
    before = copy.deepcopy(model.critic.state_dict())
    model.learn(30)
    assert isinstance(model.critic, SeparateFeaturesCritic) and isinstance(model.critic_target, SeparateFeaturesCritic)
    # every extractor was trained, and the target critics followed by the soft update
    for key in ("features_extractor.cnn.0.weight", "features_extractor1.cnn.0.weight"):
        assert not th.equal(model.critic.state_dict()[key], before[key])
        assert not th.equal(model.critic_target.state_dict()[key], before[key])
    ImageEnv.observation_space.seed(0)
    obs = np.stack([ImageEnv.observation_space.sample() for _ in range(3)])
    action, _ = model.predict(obs[0], deterministic=True)
    values = critic_values(model, obs)
    # values.py: min_i Q_i at the policy's action, through each critic's own CNN
    with th.no_grad():
        obs_t = th.as_tensor(obs)
        q = th.cat(
            critic_q_values(model.critic, preprocess_critic_obs(model.critic, obs_t), th.as_tensor(values["actions"])), 1
        )
    np.testing.assert_allclose(values["q_min"], q.min(1).values.numpy(), rtol=1e-6)
    model.save(tmp_path / "separate.zip")
    loaded = QtOpt.load(tmp_path / "separate.zip", env=ImageEnv(), device="cpu")
    assert isinstance(loaded.critic, SeparateFeaturesCritic) and loaded.policy.separate_critic_networks
    for name in ("critic", "critic_target"):
        for (k, v), (k2, v2) in zip(
            getattr(model, name).state_dict().items(), getattr(loaded, name).state_dict().items(), strict=True
        ):
            assert k == k2 and th.equal(v, v2)
    np.testing.assert_array_equal(loaded.predict(obs[0], deterministic=True)[0], action)
    np.testing.assert_array_equal(critic_values(loaded, obs)["q_estimate"], values["q_estimate"])
    loaded.learn(5)  # training resumes with the loaded optimizer state


@pytest.mark.parametrize("selection", ["single", "maxmin"])
def test_online_td_target_runs_only_the_online_extractors_the_cem_reads(selection):
    """target_policy="online" with separate critic networks: the CEM on the online critics of "single" reads
    only q-network 0, so only its CNN runs (as when acting); the target is the one of all features."""
    model = QtOpt(
        "CnnPolicy",
        ImageEnv(),
        target_policy="online",
        critic_regularizer=None,
        policy_kwargs=dict(separate_critic_networks=True, action_selection=selection, cem=SMALL_CEM, **CNN_KWARGS),
        **SMALL,
    )
    model.learn(20)  # fills the buffer
    replay_data = model.replay_buffer.sample(8)
    calls = [0, 0]
    for idx, extractor in enumerate(model.critic.features_extractors):
        extractor.register_forward_hook(lambda *_, idx=idx: calls.__setitem__(idx, calls[idx] + 1))
    with th.no_grad():
        th.manual_seed(3)
        target = model._td_target(replay_data, 0.9)
        assert calls == ([1, 0] if selection == "single" else [1, 1])
        th.manual_seed(3)
        next_obs = preprocess_critic_obs(model.critic, replay_data.next_observations)
        actions, _ = model.policy.cem_select(model.critic, critic_features(model.critic, next_obs))
        q_target = th.cat(model.critic_target(replay_data.next_observations, actions), dim=1).min(dim=1, keepdim=True).values
    th.testing.assert_close(target, replay_data.rewards + 0.9 * (1 - replay_data.dones) * q_target, rtol=1e-6, atol=1e-6)


def make_cat_policy(obs_space: spaces.Space):
    th.manual_seed(0)
    if isinstance(obs_space, spaces.Dict):
        return MultiInputPolicy(obs_space, ACT_SPACE, lr, net_arch=[8])
    return CnnPolicy(obs_space, ACT_SPACE, lr, **CNN_KWARGS)


def test_epsilon_reference_shape_scales_the_norm_to_the_image_size():
    policy = make_cat_policy(IMG_SPACE)
    data = cat_batch(IMG_SPACE)
    obs = preprocess_critic_obs(policy.critic, data.observations)
    default, scaled, same = CAT(epsilon=1.0), CAT(epsilon=1.0, epsilon_reference_shape=[1, 65, 84]), CAT(epsilon=1.0)
    for cat in (default, scaled, same):
        cat.setup(policy)
    assert default.effective_epsilon == 1.0
    factor = np.sqrt(36 * 44 / (65 * 84))
    assert scaled.effective_epsilon == pytest.approx(factor) and factor == pytest.approx(0.5386, abs=1e-4)
    assert CAT(epsilon=1.0, epsilon_reference_shape=65 * 84)._reference_size == 65 * 84
    th.manual_seed(2)
    d_default = default.perturbations(policy, obs, data.actions)
    th.manual_seed(2)
    d_scaled = scaled.perturbations(policy, obs, data.actions)
    for a, b in zip(d_default, d_scaled, strict=True):
        # same direction, norm epsilon * sqrt(n / n_ref): the same RMS per pixel as epsilon on 65x84
        th.testing.assert_close(b[0], factor * a[0], rtol=1e-5, atol=1e-8)
        norms = b[0].flatten(1).norm(dim=1)
        th.testing.assert_close(norms, th.full_like(norms, factor), rtol=1e-5, atol=0)
        rms = b[0].flatten(1).pow(2).mean(1).sqrt()
        th.testing.assert_close(rms, th.full_like(rms, 1.0 / np.sqrt(65 * 84)), rtol=1e-5, atol=0)
    # a reference equal to the observation's size changes nothing, bit for bit
    ref_same = CAT(epsilon=1.0, epsilon_reference_shape=IMG_SPACE.shape)
    ref_same.setup(policy)
    th.manual_seed(2)
    for a, b in zip(d_default, ref_same.perturbations(policy, obs, data.actions), strict=True):
        assert th.equal(a[0], b[0])


def test_epsilon_reference_shape_counts_every_perturbed_dict_entry():
    policy = make_cat_policy(DICT_SPACE)
    cat = CAT(epsilon=2.0, epsilon_reference_shape=(4, 10, 10))
    cat.setup(policy)
    # Box entries img (1296) and vec (5); the one-hot discrete entry is not perturbed
    assert cat.effective_epsilon == pytest.approx(2.0 * np.sqrt(1301 / 400))


@pytest.mark.parametrize("bad", [0, -3, (1, 0, 4), (), "65x84", (1.5, 2), True])
def test_epsilon_reference_shape_bad_values(bad):
    with pytest.raises(ValueError, match="epsilon_reference_shape"):
        CAT(epsilon_reference_shape=bad)


def test_epsilon_reference_shape_through_qtopt_and_save_load(tmp_path):
    model = QtOpt(
        "CnnPolicy",
        ImageEnv(),
        critic_regularizer="cat",
        critic_regularizer_kwargs=dict(epsilon=1.0, epsilon_reference_shape=[1, 65, 84]),  # a YAML list
        policy_kwargs=CNN_KWARGS,
        **SMALL,
    )
    assert model.regularizer.effective_epsilon == pytest.approx(np.sqrt(36 * 44 / (65 * 84)))
    model.save(tmp_path / "m.zip")
    assert QtOpt.load(tmp_path / "m.zip").regularizer.effective_epsilon == model.regularizer.effective_epsilon


CEM = CEMSettings(samples=12, elites=3, iterations=3, output="mean")
#: tests/data/qtopt_legacy_cem_args.zip: saved by the code before the CEM settings moved into policy_kwargs
#: (commit 01116e4) with QtOpt("MlpPolicy", "Pendulum-v1", buffer_size=10, learning_starts=5, batch_size=4, seed=1,
#: cem_samples=12, cem_elites=3, cem_iterations=3, cem_output="mean", action_selection="single",
#: target_policy="online", policy_kwargs=dict(net_arch=[8])).learn(8); its deterministic actions on LEGACY_OBS:
LEGACY_ZIP = Path(__file__).parent / "data" / "qtopt_legacy_cem_args.zip"
LEGACY_OBS = np.random.default_rng(0).uniform(-1, 1, (4, 3)).astype(np.float32) * [1, 1, 8]
LEGACY_ACTIONS = np.array([[1.9954448], [-2.0], [1.9954448], [1.9954448]], np.float32)


def test_zip_saved_with_the_cem_settings_as_qtopt_arguments_loads(tmp_path):
    """A file of the earlier layout (CEM settings as QtOpt attributes and copied into policy_kwargs) loads
    with its settings in their new place, acts as it did, and is saved again in the new layout."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing the user could change: no FutureWarning
        loaded = QtOpt.load(LEGACY_ZIP)
    assert loaded.policy.cem == CEM and loaded.policy.action_selection == "single" and loaded.target_policy == "online"
    assert loaded.policy_kwargs == {"net_arch": [8], "cem": CEM.to_dict(), "action_selection": "single"}
    assert not any(name in vars(loaded) for name in ("cem_samples", "cem_output", "action_selection"))
    np.testing.assert_array_equal(loaded.predict(LEGACY_OBS, deterministic=True)[0], LEGACY_ACTIONS)
    loaded.save(tmp_path / "new.zip")
    data, _, _ = load_from_zip_file(tmp_path / "new.zip")
    assert "cem_samples" not in data and data["policy_kwargs"]["cem"] == CEM.to_dict()
    again = QtOpt.load(tmp_path / "new.zip")
    assert again.policy.cem == CEM and again.policy.action_selection == "single"
    np.testing.assert_array_equal(again.predict(LEGACY_OBS, deterministic=True)[0], LEGACY_ACTIONS)
    # the earliest layout (CEM settings only as attributes, none in policy_kwargs) too
    data, params, variables = load_from_zip_file(LEGACY_ZIP)
    data["policy_kwargs"] = dict(net_arch=[8])
    save_to_zip_file(tmp_path / "oldest.zip", data=data, params=params, pytorch_variables=variables)
    assert QtOpt.load(tmp_path / "oldest.zip").policy.cem == CEM


def test_cem_settings_are_saved_as_plain_data(tmp_path):
    """policy_kwargs={"cem": CEMSettings(...)} is saved as the zip's JSON, not as a pickled object."""
    model = QtOpt(
        "MlpPolicy",
        "Pendulum-v1",
        learning_starts=10,
        batch_size=8,
        buffer_size=100,
        policy_kwargs=dict(net_arch=[16], cem=CEM),
    )
    assert model.policy.cem == CEM
    model.save(tmp_path / "new.zip")
    with zipfile.ZipFile(tmp_path / "new.zip") as archive:
        saved = json.loads(archive.read("data"))["policy_kwargs"]
    assert saved["cem"] == CEM.to_dict()
    assert QtOpt.load(tmp_path / "new.zip").policy.cem == CEM


def test_load_takes_the_policy_kwargs_the_model_was_made_with(tmp_path):
    """A partial ``cem`` dict is saved as given, so SB3's ``load(path, policy_kwargs=same)`` accepts it (SB3
    refuses policy_kwargs that differ from the saved ones; a dict completed with defaults would)."""
    policy_kwargs = dict(net_arch=[8], cem=dict(samples=16, elites=4, iterations=2))
    model = QtOpt("MlpPolicy", "Pendulum-v1", learning_starts=10, batch_size=8, buffer_size=100, policy_kwargs=policy_kwargs)
    assert policy_kwargs["cem"] == dict(samples=16, elites=4, iterations=2)  # the caller's dict is not modified
    model.save(tmp_path / "model.zip")
    loaded = QtOpt.load(tmp_path / "model.zip", policy_kwargs=policy_kwargs)
    assert loaded.policy.cem == model.policy.cem == CEMSettings(samples=16, elites=4, iterations=2)


@pytest.mark.parametrize("indices", [None, (1,), (0,)])
def test_split_head_reads_each_critics_own_features(indices):
    """With independently initialized extractors, the CEM head equals SB3-style forward of every critic."""
    th.manual_seed(0)
    critic = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, separate_critic_networks=True, **CNN_KWARGS).critic
    obs, _ = batch(IMG_SPACE, 5)
    cands = th.rand(5, 6, 3, generator=th.Generator().manual_seed(0)) * 2 - 1
    with th.no_grad():
        features = critic_features(critic, preprocess_critic_obs(critic, obs))
        assert not th.equal(features[0], features[1])
        fast = split_head_q_values(critic, features, cands, indices)
        ref = th.stack(critic(obs.repeat_interleave(6, 0), cands.reshape(-1, 3))).view(2, 5, 6)
    th.testing.assert_close(fast, ref if indices is None else ref[list(indices)], rtol=1e-5, atol=1e-6)
