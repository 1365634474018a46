import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import NatureCNN
from torch import nn

from sb3_qtopt import CEMSettings
from sb3_qtopt.qtopt.policies import (
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    SplitQHead,
    critic_features,
    critic_q_values,
    preprocess_critic_obs,
    split_head_q_values,
)

IMG_SPACE = spaces.Box(0, 255, (1, 36, 36), np.uint8)
VEC_SPACE = spaces.Box(-2.0, 2.0, (5,), np.float32)
DICT_SPACE = spaces.Dict({"img": IMG_SPACE, "vec": VEC_SPACE, "mode": spaces.Discrete(3)})
ACT_SPACE = spaces.Box(np.array([-2.0, 0.0, 1.0], np.float32), np.array([2.0, 1.0, 5.0], np.float32))


def lr(_: float) -> float:
    return 1e-3


def sample_obs(space: spaces.Space, n: int, seed: int = 0) -> th.Tensor | dict[str, th.Tensor]:
    space.seed(seed)
    if isinstance(space, spaces.Dict):
        return {k: th.as_tensor(np.stack([s.sample() for _ in range(n)])) for k, s in space.spaces.items()}
    return th.as_tensor(np.stack([space.sample() for _ in range(n)]))


@pytest.mark.parametrize(
    "policy_class, obs_space, kwargs",
    [
        (MlpPolicy, VEC_SPACE, dict(net_arch=[32, 16])),
        (CnnPolicy, IMG_SPACE, dict(net_arch=[32, 32], features_extractor_kwargs=dict(features_dim=64))),
        (MultiInputPolicy, DICT_SPACE, dict(net_arch=[16])),
        (MlpPolicy, VEC_SPACE, dict(net_arch=[32, 16], activation_fn=nn.Tanh, n_critics=3)),
    ],
)
def test_split_head_equals_continuous_critic_forward(policy_class, obs_space, kwargs):
    th.manual_seed(0)
    policy = policy_class(obs_space, ACT_SPACE, lr, **kwargs)
    critic = policy.critic
    assert type(critic) is ContinuousCritic
    batch, n_cand = 6, 9
    obs = sample_obs(obs_space, batch)
    cands = th.rand(batch, n_cand, 3) * 2 - 1
    with th.no_grad():
        features = critic.features_extractor(preprocess_critic_obs(critic, obs))
        fast = split_head_q_values(critic, features, cands)
        # reference: SB3's own forward on every (state, candidate) pair
        rep_obs = (
            {k: v.repeat_interleave(n_cand, 0) for k, v in obs.items()}
            if isinstance(obs, dict)
            else obs.repeat_interleave(n_cand, 0)
        )
        ref = th.stack(critic(rep_obs, cands.reshape(-1, 3))).view(critic.n_critics, batch, n_cand)
        # and the raw-preprocessed path, which must not normalize twice
        ref2 = th.stack(critic_q_values(critic, preprocess_critic_obs(critic, rep_obs), cands.reshape(-1, 3)))
    th.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(ref2.view_as(ref), ref)
    # subset of critics
    th.testing.assert_close(split_head_q_values(critic, features, cands, (1,)), fast[1:2])


def test_split_head_generic_fallback():
    """Layers that cannot be stacked (e.g. LayerNorm) are evaluated per critic, still exactly."""
    th.manual_seed(0)
    policy = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[8, 8])
    critic = policy.critic
    for q_net in critic.q_networks:
        q_net.insert(2, nn.LayerNorm(8))
    obs = sample_obs(VEC_SPACE, 4)
    cands = th.rand(4, 5, 3) * 2 - 1
    with th.no_grad():
        fast = split_head_q_values(critic, critic.features_extractor(obs.float()), cands)
        ref = th.stack(critic(obs.repeat_interleave(5, 0), cands.reshape(-1, 3))).view(2, 4, 5)
    th.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)


def test_same_critic_as_td3_and_sac():
    """Given the same policy_kwargs, QtOpt, TD3 and SAC build literally the same critic."""
    kwargs = dict(
        net_arch=dict(pi=[8], qf=[32, 16]), features_extractor_class=NatureCNN, features_extractor_kwargs=dict(features_dim=64)
    )
    th.manual_seed(0)
    qt = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, **kwargs).critic
    td3 = TD3.policy_aliases["CnnPolicy"](IMG_SPACE, ACT_SPACE, lr, **kwargs).critic
    sac = SAC.policy_aliases["CnnPolicy"](IMG_SPACE, ACT_SPACE, lr, **kwargs).critic
    for other in (td3, sac):
        assert type(other) is type(qt)
        shapes = {k: v.shape for k, v in qt.state_dict().items()}
        assert shapes == {k: v.shape for k, v in other.state_dict().items()}
    # weights transfer: the TD3 critic loaded into QtOpt gives TD3's Q-values
    qt.load_state_dict(td3.state_dict())
    obs, act = sample_obs(IMG_SPACE, 3), th.rand(3, 3)
    with th.no_grad():
        for a, b in zip(qt(obs, act), td3(obs, act), strict=True):
            th.testing.assert_close(a, b)


def test_net_arch_list_and_default():
    p_list = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[7, 5])
    p_dict = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=dict(qf=[7, 5]))
    p_default = MlpPolicy(VEC_SPACE, ACT_SPACE, lr)
    p_cnn = CnnPolicy(IMG_SPACE, ACT_SPACE, lr)
    sizes = lambda p: [m.out_features for m in p.critic.qf0 if isinstance(m, nn.Linear)]  # noqa: E731
    assert sizes(p_list) == sizes(p_dict) == [7, 5, 1]
    assert sizes(p_default) == [400, 300, 1]
    assert sizes(p_cnn) == [256, 256, 1]
    with pytest.raises(ValueError, match="qf"):
        MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=dict(pi=[3]))
    with pytest.raises(ValueError, match="action_selection"):
        MlpPolicy(VEC_SPACE, ACT_SPACE, lr, action_selection="max")
    # numpy integers are layer sizes (as for n_critics); bools and a dict's non-list 'qf' are not
    assert sizes(MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[np.int64(7), 5])) == [7, 5, 1]
    for bad in ([True], [8, 0], dict(qf=8), "256"):
        with pytest.raises(ValueError, match="net_arch"):
            MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=bad)


def test_cem_select_rejects_an_unknown_action_selection():
    """An override typo must not silently search Q_1 only (what "single" does)."""
    policy = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[8])
    features = critic_features(policy.critic, th.zeros(2, *VEC_SPACE.shape))
    with pytest.raises(ValueError, match=r"action_selection must be one of .*got 'minmax'"):
        policy.cem_select(policy.critic, features, action_selection="minmax")
    # validated when set, not on every use: a typo set on the policy is refused there, not used as "single"
    with pytest.raises(ValueError, match=r"action_selection must be one of .*got 'minmax'"):
        policy.action_selection = "minmax"
    assert policy.action_selection == "maxmin" and policy.selection_critic_indices() == (0, 1)
    policy.action_selection = "single"
    assert policy.selection_critic_indices() == (0,)


def test_predict_is_cem_maximizer_in_bounds():
    th.manual_seed(0)
    policy = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[16], cem=dict(samples=128, iterations=3))
    obs = sample_obs(VEC_SPACE, 1)[0].numpy()
    action, _ = policy.predict(obs, deterministic=True)
    assert action.shape == (3,)
    assert np.all(action >= ACT_SPACE.low) and np.all(action <= ACT_SPACE.high)
    # the maxmin score of the returned action beats that of random actions
    scaled = th.as_tensor(policy.scale_action(action[None]), dtype=th.float32)
    rand = th.rand(1, 500, 3) * 2 - 1
    with th.no_grad():
        feats = policy.critic.features_extractor(th.as_tensor(obs[None]))
        q_best = split_head_q_values(policy.critic, feats, scaled.unsqueeze(1)).min(0).values
        q_rand = split_head_q_values(policy.critic, feats, rand).min(0).values
    assert q_best.item() >= th.quantile(q_rand, 0.98).item()


def test_cem_select_scores_are_selection_values():
    th.manual_seed(0)
    policy = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[16])
    obs = sample_obs(VEC_SPACE, 8)
    with th.no_grad():
        feats = policy.critic.features_extractor(obs.float())
        for selection, reduce in (("maxmin", lambda q: q.min(0).values), ("single", lambda q: q[0])):
            actions, scores = policy.cem_select(policy.critic, feats, action_selection=selection)
            q = split_head_q_values(policy.critic, feats, actions.unsqueeze(1)).squeeze(2)
            th.testing.assert_close(scores, reduce(q), rtol=1e-5, atol=1e-5)


def test_bfloat16_cem_is_opt_in_and_close():
    th.manual_seed(0)
    exact = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[32, 32])
    assert exact.cem.dtype == "float32"
    fast = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[32, 32], cem=CEMSettings(dtype="bfloat16"))
    fast.load_state_dict(exact.state_dict())
    obs = sample_obs(VEC_SPACE, 64)
    with th.no_grad():
        feats = exact.critic.features_extractor(obs.float())
        cands = th.rand(64, 16, 3) * 2 - 1
        ref = split_head_q_values(exact.critic, feats, cands)
        low = SplitQHead(fast.critic, feats, dtype=th.bfloat16)(cands)
        assert low.dtype == th.float32
        # bfloat16 keeps 8 bits of mantissa: close, but not equal
        assert not th.equal(low, ref)
        th.testing.assert_close(low, ref, rtol=0.05, atol=0.05)
        for output in ("best", "mean"):
            fast.cem = CEMSettings(dtype="bfloat16", output=output)
            th.manual_seed(1)
            actions, scores = fast.cem_select(fast.critic, feats)
            # the reported score of the chosen action is exact float32 (the mean's too, not its bfloat16 score)
            exact_scores = split_head_q_values(exact.critic, feats, actions.unsqueeze(1)).min(0).values[:, 0]
            th.testing.assert_close(scores, exact_scores)
    with pytest.raises(ValueError, match=r"cem.dtype must be one of \('float32', 'bfloat16'\), got 'float16'"):
        MlpPolicy(VEC_SPACE, ACT_SPACE, lr, cem=dict(dtype="float16"))


@pytest.mark.parametrize("chunk_elements", [1, 64, 1000])
@pytest.mark.parametrize("critic_indices", [None, (0,)])
def test_split_head_chunks_equal_whole_batch(monkeypatch, chunk_elements, critic_indices):
    """Evaluating the states in cache-sized chunks gives the same values (to GEMM rounding), with and without autograd."""
    th.manual_seed(0)
    critic = MlpPolicy(VEC_SPACE, ACT_SPACE, lr, net_arch=[32, 16]).critic
    features = critic.features_extractor(sample_obs(VEC_SPACE, 13).float())
    cands = th.rand(13, 7, 3) * 2 - 1
    with th.no_grad():
        whole = SplitQHead(critic, features, critic_indices)(cands)
    monkeypatch.setattr(SplitQHead, "CHUNK_ELEMENTS", chunk_elements)
    with th.no_grad():
        chunked = SplitQHead(critic, features, critic_indices)(cands)
    assert chunked.shape == whole.shape == (1 if critic_indices else 2, 13, 7)
    th.testing.assert_close(chunked, whole, rtol=1e-6, atol=1e-7)
    with_grad = SplitQHead(critic, features, critic_indices)(cands)
    assert with_grad.requires_grad
    th.testing.assert_close(with_grad.detach(), chunked, rtol=1e-6, atol=1e-7)


def test_set_training_mode_reaches_every_critic_module():
    policy = CnnPolicy(IMG_SPACE, ACT_SPACE, lr, net_arch=[8], features_extractor_kwargs=dict(features_dim=8))
    for mode in (True, False, False, True):
        policy.set_training_mode(mode)
        assert policy.training == mode
        assert all(module.training == mode for module in policy.critic.modules())
        assert not any(module.training for module in policy.critic_target.modules())
    # one submodule switched on its own is switched back too
    policy.set_training_mode(False)
    policy.critic.features_extractor.cnn.train(True)
    policy.set_training_mode(False)
    assert not any(module.training for module in policy.critic.modules())


@pytest.mark.parametrize("action_selection", ["single", "maxmin"])
def test_predict_runs_only_the_extractors_the_cem_reads(action_selection):
    """Separate critic networks: acting with "single" runs only q-network 0's CNN, with the same actions."""
    th.manual_seed(0)
    policy = CnnPolicy(
        IMG_SPACE,
        ACT_SPACE,
        lr,
        net_arch=[8],
        features_extractor_kwargs=dict(features_dim=8),
        separate_critic_networks=True,
        action_selection=action_selection,
    )
    calls = [0, 0]
    for idx, extractor in enumerate(policy.critic.features_extractors):
        extractor.register_forward_hook(lambda *_, idx=idx: calls.__setitem__(idx, calls[idx] + 1))
    obs = sample_obs(IMG_SPACE, 5)
    actions = policy._predict(obs, deterministic=True)
    assert calls == ([1, 0] if action_selection == "single" else [1, 1])
    # the same actions as the CEM on all extractors' features
    with th.no_grad():
        all_features = critic_features(policy.critic, preprocess_critic_obs(policy.critic, obs))
        reference, _ = policy.cem_select(policy.critic, all_features, deterministic=True)
    th.testing.assert_close(actions, reference, rtol=0, atol=0)
