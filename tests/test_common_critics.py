"""The critic shared by QtOpt, TD3 and SAC (``sb3_qtopt.common.critics``): SB3's math, separate CNNs, image sizes."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.sac.policies import SACPolicy as SB3SACPolicy
from stable_baselines3.td3.policies import TD3Policy as SB3TD3Policy
from test_critic_options import ACT_SPACE, IMG_SPACE, lr  # tests/ is on sys.path (rootdir-less test modules)

from sb3_qtopt.baselines import SACCnnPolicy, SACMultiInputPolicy, TD3CnnPolicy
from sb3_qtopt.common.critics import (
    SeparateFeaturesCritic,
    check_image_size,
    check_separate_critic_networks,
    nature_cnn_min_image_size,
)
from sb3_qtopt.qtopt.policies import CnnPolicy, MultiInputPolicy

FEATURES_DIM = 16


def nature_cnn(seed: int) -> NatureCNN:
    th.manual_seed(seed)
    return NatureCNN(IMG_SPACE, features_dim=FEATURES_DIM)


def separate_critic(n_critics: int, seed: int = 0) -> SeparateFeaturesCritic:
    extractor = nature_cnn(seed)
    extra = [nature_cnn(seed + 1 + i) for i in range(n_critics - 1)]
    th.manual_seed(seed + 100)
    return SeparateFeaturesCritic(
        IMG_SPACE, ACT_SPACE, [16, 16], extractor, FEATURES_DIM, extra, n_critics=n_critics, share_features_extractor=False
    )


def sb3_critic(extractor: NatureCNN, n_critics: int = 1) -> ContinuousCritic:
    return ContinuousCritic(
        IMG_SPACE, ACT_SPACE, [16, 16], extractor, FEATURES_DIM, n_critics=n_critics, share_features_extractor=False
    )


def batch(n: int = 6, seed: int = 0) -> tuple[th.Tensor, th.Tensor]:
    IMG_SPACE.seed(seed)
    obs = th.as_tensor(np.stack([IMG_SPACE.sample() for _ in range(n)]))
    return obs, th.rand(n, 3, generator=th.Generator().manual_seed(seed)) * 2 - 1


def grads(module: th.nn.Module) -> dict[str, th.Tensor]:
    return {name: p.grad.clone() for name, p in module.named_parameters() if p.grad is not None}


def test_one_network_is_sb3_continuous_critic():
    """n_critics=1: the same modules, Q-values and gradients as SB3's ContinuousCritic with the same weights."""
    ours = separate_critic(1)
    reference = sb3_critic(nature_cnn(7))
    reference.load_state_dict(ours.state_dict())  # same keys: strict load
    obs, actions = batch()
    for critic in (ours, reference):
        critic.zero_grad()
        (q,) = critic(obs, actions)
        (q.pow(2).mean() + critic.q1_forward(obs, actions).sum()).backward()
    assert th.equal(ours(obs, actions)[0], reference(obs, actions)[0])
    assert th.equal(ours.q1_forward(obs, actions), reference.q1_forward(obs, actions))
    ours_grads, ref_grads = grads(ours), grads(reference)
    assert ours_grads.keys() == ref_grads.keys() == dict(ours.named_parameters()).keys()
    for name, grad in ours_grads.items():
        th.testing.assert_close(grad, ref_grads[name], rtol=1e-6, atol=1e-8, msg=name)


@pytest.mark.parametrize("n_critics", [2, 3])
def test_each_q_network_is_an_sb3_critic_on_its_own_cnn(n_critics):
    """Q_i equals SB3's one-network ContinuousCritic made of extractor i and q-network i (values and gradients)."""
    critic = separate_critic(n_critics)
    obs, actions = batch()
    critic.zero_grad()
    q_values = critic(obs, actions)
    sum(q.pow(2).mean() for q in q_values).backward()
    for i, (extractor, q_net) in enumerate(zip(critic.features_extractors, critic.q_networks, strict=True)):
        single = sb3_critic(nature_cnn(50 + i))
        single.features_extractor.load_state_dict(extractor.state_dict())
        single.qf0.load_state_dict(q_net.state_dict())
        (q_ref,) = single(obs, actions)
        assert th.equal(q_values[i], q_ref)
        q_ref.pow(2).mean().backward()
        for (name, p), p_ref in zip(extractor.named_parameters(), single.features_extractor.parameters(), strict=True):
            th.testing.assert_close(p.grad, p_ref.grad, rtol=1e-6, atol=1e-8, msg=f"critic {i} {name}")
        for p, p_ref in zip(q_net.parameters(), single.qf0.parameters(), strict=True):
            th.testing.assert_close(p.grad, p_ref.grad, rtol=1e-6, atol=1e-8)
    # and differ from one another: the CNNs have their own weights
    assert not th.equal(q_values[0], q_values[1])


def test_critics_own_their_cnns():
    critic = separate_critic(3)
    extractors = critic.features_extractors
    pointers = [{p.data_ptr() for p in e.parameters()} for e in extractors]
    assert all(not (a & b) for i, a in enumerate(pointers) for b in pointers[i + 1 :])
    # every extractor is a registered submodule: in parameters() (optimizer, polyak_update) and state_dict()
    # (save, target copy)
    assert {id(p) for e in extractors for p in e.parameters()} <= {id(p) for p in critic.parameters()}
    modules = {"features_extractor", "features_extractor1", "features_extractor2", "qf0", "qf1", "qf2"}
    assert {key.split(".")[0] for key in critic.state_dict()} == modules
    with pytest.raises(ValueError, match="distinct"):
        SeparateFeaturesCritic(IMG_SPACE, ACT_SPACE, [8], extractors[0], FEATURES_DIM, [extractors[0]], n_critics=2)
    with pytest.raises(ValueError, match="need 1 extra"):
        SeparateFeaturesCritic(IMG_SPACE, ACT_SPACE, [8], extractors[0], FEATURES_DIM, [], n_critics=2)


def test_td3_actor_loss_reaches_no_cnn():
    """q1_forward (TD3's actor loss) is SB3's: gradient to the actions, none into any features extractor."""
    critic = separate_critic(2)
    obs, actions = batch()
    actions.requires_grad_(True)
    critic.q1_forward(obs, actions).sum().backward()
    assert actions.grad is not None and actions.grad.abs().sum() > 0
    assert all(p.grad is None for e in critic.features_extractors for p in e.parameters())
    assert all(p.grad is not None for p in critic.qf0.parameters()) and all(p.grad is None for p in critic.qf1.parameters())


def test_check_separate_critic_networks():
    assert check_separate_critic_networks(True) is True and check_separate_critic_networks(False, True) is False
    with pytest.raises(ValueError, match="separate_critic_networks must be True or False, got 'yes'"):
        check_separate_critic_networks("yes")
    with pytest.raises(ValueError, match="share_features_extractor=False"):
        check_separate_critic_networks(True, share_features_extractor=True)


def test_nature_cnn_min_image_size_is_what_sb3_accepts():
    """The stated minimum is exact: SB3's NatureCNN builds at 36x36 and fails (torch RuntimeError) one pixel below."""
    height, width = nature_cnn_min_image_size()
    assert (height, width) == (36, 36)
    NatureCNN(spaces.Box(0, 255, (1, height, width), np.uint8))
    for shape in ((1, height - 1, width), (1, height, width - 1)):
        with pytest.raises(RuntimeError):
            NatureCNN(spaces.Box(0, 255, shape, np.uint8))
        check_image_size(spaces.Box(0, 255, shape, np.uint8), FlattenExtractor)  # other extractors: not checked


def test_the_image_size_check_leaves_the_global_rng_alone():
    """The first seeded CnnPolicy of a process gets the same weights as a later one: the cached size check,
    which builds a NatureCNN the first time it runs, draws nothing from torch's global RNG."""
    nature_cnn_min_image_size.cache_clear()  # as in a fresh process
    th.manual_seed(0)
    check_image_size(IMG_SPACE, NatureCNN)
    after_check = th.rand(3)
    th.manual_seed(0)
    assert th.equal(after_check, th.rand(3))

    def weights() -> list[th.Tensor]:
        th.manual_seed(0)
        return [p.detach().clone() for p in CnnPolicy(IMG_SPACE, ACT_SPACE, lr).parameters()]

    nature_cnn_min_image_size.cache_clear()
    first = weights()
    assert all(th.equal(a, b) for a, b in zip(first, weights(), strict=True))


SMALL_IMAGE = spaces.Box(0, 255, (1, 10, 10), np.uint8)
SMALL_MESSAGE = r"NatureCNN needs images of at least 36x36 pixels .* shape \(1, 10, 10\) .* image_size=\(36, 36\)"


@pytest.mark.parametrize("policy_class", [CnnPolicy, TD3CnnPolicy, SACCnnPolicy])
def test_too_small_image_names_the_smallest_size(policy_class):
    """Issue #26 item 5: a clear ValueError before any torch RuntimeError, for QtOpt, TD3 and SAC."""
    with pytest.raises(ValueError, match=SMALL_MESSAGE):
        policy_class(SMALL_IMAGE, ACT_SPACE, lr)
    policy_class(spaces.Box(0, 255, (1, 36, 36), np.uint8), ACT_SPACE, lr, net_arch=[8])  # the smallest that works


@pytest.mark.parametrize("policy_class", [MultiInputPolicy, SACMultiInputPolicy])
def test_too_small_image_in_a_dict_names_its_key(policy_class):
    space = spaces.Dict({"depth": SMALL_IMAGE, "vec": spaces.Box(-1, 1, (2,), np.float32)})
    with pytest.raises(
        ValueError, match=r"NatureCNN \(in CombinedExtractor\) .* observation\['depth'\] has shape \(1, 10, 10\)"
    ):
        policy_class(space, ACT_SPACE, lr)
    # a vector that CombinedExtractor does not treat as an image is not checked
    check_image_size(spaces.Dict({"vec": spaces.Box(-1, 1, (2, 3, 4), np.float32)}), CombinedExtractor)


def test_stock_policies_keep_sb3s_error():
    """SB3's own TD3/SAC CnnPolicy are left alone (their error is torch's)."""
    for policy_class in (SB3TD3Policy, SB3SACPolicy):
        with pytest.raises(RuntimeError, match="Kernel size"):
            policy_class(SMALL_IMAGE, ACT_SPACE, lr, features_extractor_class=NatureCNN)


def test_forward_keeps_sb3s_grad_modes():
    """As ContinuousCritic.forward: no gradient into extractors shared with the actor, no graph at all under no_grad."""
    extractors = [nature_cnn(0), nature_cnn(1)]
    shared = SeparateFeaturesCritic(
        IMG_SPACE, ACT_SPACE, [8], extractors[0], FEATURES_DIM, extractors[1:], n_critics=2, share_features_extractor=True
    )
    obs, actions = batch()
    sum(q.sum() for q in shared(obs, actions)).backward()
    assert all(p.grad is None for e in shared.features_extractors for p in e.parameters())
    assert all(p.grad is not None for q_net in shared.q_networks for p in q_net.parameters())
    with th.no_grad():  # e.g. TD3's target: the TD loss must not reach the target critic through it
        assert not any(q.requires_grad for q in separate_critic(2)(obs, actions))
