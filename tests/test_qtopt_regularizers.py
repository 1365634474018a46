import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from torch import nn

from sb3_qtopt.qtopt.policies import (
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    QtOptPolicy,
    critic_q_values,
    preprocess_critic_obs,
)
from sb3_qtopt.qtopt.regularizers import CAT, CriticRegularizer

VEC_SPACE = spaces.Box(-1.0, 1.0, (6,), np.float32)
IMG_SPACE = spaces.Box(0, 255, (1, 36, 36), np.uint8)
DICT_SPACE = spaces.Dict({"img": IMG_SPACE, "vec": VEC_SPACE, "mode": spaces.Discrete(3)})
ACT_SPACE = spaces.Box(-1.0, 1.0, (2,), np.float32)


def lr(_: float) -> float:
    return 1e-3


def make_batch(obs_space: spaces.Space, n: int = 16) -> ReplayBufferSamples:
    obs_space.seed(n)
    th.manual_seed(n)
    obs: th.Tensor | dict[str, th.Tensor]
    if isinstance(obs_space, spaces.Dict):
        obs = {k: th.as_tensor(np.stack([s.sample() for _ in range(n)])) for k, s in obs_space.spaces.items()}
    else:
        obs = th.as_tensor(np.stack([obs_space.sample() for _ in range(n)]))
    actions = th.rand(n, 2) * 2 - 1
    return ReplayBufferSamples(obs, actions, obs, th.zeros(n, 1), th.zeros(n, 1))  # type: ignore[arg-type]


def make_policy(obs_space: spaces.Space = VEC_SPACE, activation_fn: type[nn.Module] = nn.ReLU) -> QtOptPolicy:
    th.manual_seed(0)
    policy: QtOptPolicy
    if isinstance(obs_space, spaces.Dict):
        policy = MultiInputPolicy(obs_space, ACT_SPACE, lr, net_arch=[32])
    elif len(obs_space.shape or ()) == 3:
        policy = CnnPolicy(obs_space, ACT_SPACE, lr, net_arch=[32], features_extractor_kwargs=dict(features_dim=32))
    else:
        policy = MlpPolicy(obs_space, ACT_SPACE, lr, net_arch=[32, 32], activation_fn=activation_fn)
    # make target critics differ from the online ones
    with th.no_grad():
        for p in policy.critic_target.parameters():
            p.add_(0.05 * th.randn_like(p))
    return policy


def per_sample_norm(parts: list[th.Tensor]) -> th.Tensor:
    return th.stack([(p.flatten(1) ** 2).sum(1) for p in parts]).sum(0).sqrt()


@pytest.mark.parametrize("adversary", ["max_q", "smooth"])
@pytest.mark.parametrize("obs_space", [VEC_SPACE, IMG_SPACE, DICT_SPACE])
def test_perturbation_has_norm_epsilon(adversary, obs_space):
    policy = make_policy(obs_space)
    cat = CAT(epsilon=0.3, adversary=adversary)
    cat.setup(policy)
    batch = make_batch(obs_space)
    obs = preprocess_critic_obs(policy.critic, batch.observations)
    d = cat.perturbations(policy, obs, batch.actions)
    assert len(d) == 2
    expected_parts = 2 if isinstance(obs_space, spaces.Dict) else 1  # Dict: only the Box entries img, vec
    for d_i in d:
        assert len(d_i) == expected_parts
        th.testing.assert_close(per_sample_norm(d_i), th.full((16,), 0.3))


def test_max_q_perturbation_is_normalized_gradient_and_raises_q():
    # smooth critics: with ReLU, s + d can cross a kink, where the first-order change below is off
    # (2 seeds in 100 had one sample 26-34 % off)
    policy = make_policy(activation_fn=nn.Tanh)
    eps = 1e-4
    cat = CAT(epsilon=eps, adversary="max_q")
    cat.setup(policy)
    batch = make_batch(VEC_SPACE, 32)
    obs = batch.observations.float()
    d = cat.perturbations(policy, obs, batch.actions)
    with th.no_grad():
        q0 = critic_q_values(policy.critic, obs, batch.actions)
    for i in range(2):
        x = obs.clone().requires_grad_(True)
        (grad,) = th.autograd.grad(critic_q_values(policy.critic, x, batch.actions)[i].sum(), x)
        expected = eps * grad / grad.norm(dim=1, keepdim=True)
        th.testing.assert_close(d[i][0], expected, rtol=1e-3, atol=1e-7)
        with th.no_grad():
            q_adv = critic_q_values(policy.critic, obs + d[i][0], batch.actions)[i]
        change = (q_adv - q0[i]).squeeze(1)
        # first order: Q rises by eps * ||grad Q||, more than along any random direction of the same norm
        assert (change > 0).all()
        th.testing.assert_close(change, eps * grad.norm(dim=1), rtol=0.05, atol=1e-6)


def test_smooth_adversary_direction_is_plus_minus_gradient():
    policy = make_policy()
    cat = CAT(epsilon=0.1, adversary="smooth")
    cat.setup(policy)
    batch = make_batch(VEC_SPACE, 32)
    obs = batch.observations.float()
    d = cat.perturbations(policy, obs, batch.actions)
    for i in range(2):
        x = obs.clone().requires_grad_(True)
        (grad,) = th.autograd.grad(critic_q_values(policy.critic, x, batch.actions)[i].sum(), x)
        cos = th.nn.functional.cosine_similarity(d[i][0], grad, dim=1)
        # eq. 27: grad of (Q(s+d) - Q(s))^2 at d = xi u is parallel to grad Q, with either sign
        th.testing.assert_close(cos.abs(), th.ones(32), rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("adversary", ["max_q", "smooth"])
def test_smooth_adversary_sign_follows_the_q_change_unlike_max_q(adversary):
    """With Q_2 = -Q_1 (critic 2 a copy of critic 1 with its output layer negated), eq. 27 gives both critics
    the same perturbation: sign(Q_i(s + xi u) - Q_i(s)) grad Q_i flips twice. The max-Q adversary (eq. 19)
    follows +grad Q_i, so d_2 = -d_1: a smooth adversary that took the max-Q direction would fail here."""
    policy = make_policy()
    critic = policy.critic
    critic.qf1.load_state_dict(critic.qf0.state_dict())
    with th.no_grad():
        critic.qf1[-1].weight.neg_()
        critic.qf1[-1].bias.neg_()
    batch = make_batch(VEC_SPACE, 32)
    obs = batch.observations.float()
    with th.no_grad():
        q1, q2 = critic_q_values(critic, obs, batch.actions)
    th.testing.assert_close(q2, -q1)
    cat = CAT(epsilon=0.1, adversary=adversary)
    cat.setup(policy)
    d = cat.perturbations(policy, obs, batch.actions)
    if adversary == "smooth":
        th.testing.assert_close(d[1][0], d[0][0])
        # the sign differs between the samples (it depends on the random start u), so it was not fixed to +-grad Q_1
        x = obs.clone().requires_grad_(True)
        (grad,) = th.autograd.grad(critic_q_values(critic, x, batch.actions)[0].sum(), x)
        cos = th.nn.functional.cosine_similarity(d[0][0], grad, dim=1)
        assert (cos > 0.99).any() and (cos < -0.99).any()
    else:
        th.testing.assert_close(d[1][0], -d[0][0])


def test_virtual_targets_conservative_and_smooth_match_equations_and_carry_no_gradient():
    policy = make_policy()
    batch = make_batch(VEC_SPACE)
    obs = batch.observations.float()
    for vt in ("conservative", "smooth"):
        cat = CAT(epsilon=0.2, virtual_target=vt)
        cat.setup(policy)
        d = cat.perturbations(policy, obs, batch.actions)
        stacked = cat.stack_perturbed(obs, d)
        y = cat.virtual_target_values(policy, obs, batch.actions, stacked, batch.actions.repeat(2, 1), 2)
        assert not y.requires_grad
        with th.no_grad():
            if vt == "conservative":
                # eq. 20: min_i Q'_i(s + d_i, a)
                q1 = critic_q_values(policy.critic_target, obs + d[0][0], batch.actions)[0]
                q2 = critic_q_values(policy.critic_target, obs + d[1][0], batch.actions)[1]
            else:
                # eq. 28: min_i Q'_i(s, a)
                q1, q2 = critic_q_values(policy.critic_target, obs, batch.actions)
        th.testing.assert_close(y, th.minimum(q1, q2).squeeze(1))

        # the loss is eq. 21 with a constant target: its gradient only reaches the online critics
        policy.critic.zero_grad()
        loss, logs = cat.loss(policy, batch, obs, d)
        loss.backward()
        assert all(p.grad is None for p in policy.critic_target.parameters())
        with th.no_grad():
            q_adv = [critic_q_values(policy.critic, obs + d[i][0], batch.actions)[i].squeeze(1) for i in range(2)]
        expected = sum(((q - y) ** 2).mean() for q in q_adv)
        th.testing.assert_close(loss.detach(), expected)
        assert "cat_q_change" in logs and np.isfinite(logs["cat_q_change"])


@pytest.mark.parametrize("virtual_target_critic", ["target", "online"])
@pytest.mark.parametrize("virtual_target", ["conservative", "smooth"])
def test_virtual_target_is_a_constant_of_the_loss_gradient(virtual_target, virtual_target_critic):
    """eq. 21 differentiates Q_i(s + d_i, a) only: y_reg carries no gradient, even from critics that require one."""
    policy = make_policy()
    # the target critics are frozen; unfreeze them so that a graph through y_reg would show
    policy.critic_target.requires_grad_(True)
    cat = CAT(epsilon=0.2, virtual_target=virtual_target, virtual_target_critic=virtual_target_critic)
    cat.setup(policy)
    batch = make_batch(VEC_SPACE)
    obs = batch.observations.float()
    d = cat.perturbations(policy, obs, batch.actions)
    y = cat.virtual_target_values(policy, obs, batch.actions, cat.stack_perturbed(obs, d), batch.actions.repeat(2, 1), 2)
    assert not y.requires_grad
    policy.critic.zero_grad()
    loss, _ = cat.loss(policy, batch, obs, d)
    loss.backward()
    assert all(p.grad is None for p in policy.critic_target.parameters())
    # the gradient of eq. 21 with y_reg computed separately, as a constant
    vt_critic = policy.critic_target if virtual_target_critic == "target" else policy.critic
    with th.no_grad():
        if virtual_target == "conservative":
            y_const = th.minimum(*(critic_q_values(vt_critic, obs + d[i][0], batch.actions)[i] for i in range(2)))
        else:
            y_const = th.minimum(*critic_q_values(vt_critic, obs, batch.actions))
    q_adv = [critic_q_values(policy.critic, obs + d[i][0], batch.actions)[i] for i in range(2)]
    expected = sum(((q - y_const) ** 2).mean() for q in q_adv)
    params = list(policy.critic.parameters())
    expected_grads = th.autograd.grad(expected, params)
    for p, g in zip(params, expected_grads, strict=True):
        th.testing.assert_close(p.grad, g)


def test_online_virtual_target_critic_option():
    policy = make_policy()
    batch = make_batch(VEC_SPACE)
    obs = batch.observations.float()
    cat = CAT(epsilon=0.2, virtual_target="smooth", virtual_target_critic="online")
    cat.setup(policy)
    y = cat.virtual_target_values(policy, obs, batch.actions, obs.repeat(2, 1), batch.actions.repeat(2, 1), 2)
    with th.no_grad():
        q1, q2 = critic_q_values(policy.critic, obs, batch.actions)
    th.testing.assert_close(y, th.minimum(q1, q2).squeeze(1))


def test_regularizer_step_changes_only_critics():
    policy = make_policy(IMG_SPACE)
    cat = CAT(epsilon=0.5)
    cat.setup(policy)
    batch = make_batch(IMG_SPACE)
    obs = preprocess_critic_obs(policy.critic, batch.observations)
    before_online = [p.clone() for p in policy.critic.parameters()]
    before_target = [p.clone() for p in policy.critic_target.parameters()]
    loss, _ = cat.loss(policy, batch, obs, cat.perturbations(policy, obs, batch.actions))
    policy.critic.optimizer.zero_grad()
    loss.backward()
    policy.critic.optimizer.step()
    assert any(not th.equal(a, b) for a, b in zip(before_online, policy.critic.parameters(), strict=True))
    assert all(th.equal(a, b) for a, b in zip(before_target, policy.critic_target.parameters(), strict=True))


def test_image_perturbation_acts_on_normalized_obs():
    """The critic sees s/255 + d: the perturbation is not divided by 255 a second time."""
    policy = make_policy(IMG_SPACE)
    cat = CAT(epsilon=1.0)
    cat.setup(policy)
    batch = make_batch(IMG_SPACE, 4)
    obs = preprocess_critic_obs(policy.critic, batch.observations)
    assert obs.max() <= 1.0
    stacked = cat.stack_perturbed(obs, cat.perturbations(policy, obs, batch.actions))
    assert stacked.dtype == th.float32
    diff = stacked[:4] - obs
    th.testing.assert_close(per_sample_norm([diff]), th.ones(4))


def test_dict_perturbation_leaves_discrete_entries():
    policy = make_policy(DICT_SPACE)
    cat = CAT(epsilon=0.5)
    cat.setup(policy)
    batch = make_batch(DICT_SPACE, 4)
    obs = preprocess_critic_obs(policy.critic, batch.observations)
    stacked = cat.stack_perturbed(obs, cat.perturbations(policy, obs, batch.actions))
    th.testing.assert_close(stacked["mode"], obs["mode"].repeat(2, 1))
    assert not th.equal(stacked["vec"][:4], obs["vec"])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(epsilon=-0.1), "epsilon"),
        (dict(xi=0.0), "xi"),
        # an infinite norm would turn every perturbed observation, and then the critics' weights, into NaN
        (dict(epsilon=float("inf")), r"epsilon must be a finite number >= 0, got inf"),
        (dict(epsilon=float("nan")), "epsilon"),
        (dict(xi=float("inf")), r"xi must be a finite number > 0, got inf"),
        (dict(adversary="min_q"), "adversary"),
        (dict(virtual_target="optimistic"), "virtual_target"),
        (dict(virtual_target_critic="both"), "virtual_target_critic"),
        (dict(epsilon=True), "epsilon"),
        (dict(log_q_change="no"), r"log_q_change must be True or False, got 'no'"),
        (dict(epsilon_reference_shape=(1, 0, 84)), "epsilon_reference_shape"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CAT(**kwargs)


def test_numpy_numbers_are_numbers():
    """np.float32(0.1) from a grid is an epsilon like 0.1 (the old message called it not a finite number)."""
    cat = CAT(epsilon=np.float32(0.5), xi=np.float64(1e-6), epsilon_reference_shape=(np.int64(1), 65, np.int32(84)))
    assert cat.epsilon == 0.5 and type(cat.epsilon) is float
    assert cat._reference_size == 65 * 84
    assert CAT(log_q_change=np.False_).log_q_change is False


def test_base_class_defaults():
    reg = CriticRegularizer()
    assert reg.prepare(None, None, None, ()) is None  # type: ignore[arg-type]
    with pytest.raises(NotImplementedError):
        reg.loss(None, None, None, None)  # type: ignore[arg-type]


def test_image_perturbation_is_normalized_input_gradient():
    """On single-channel images (faster input-gradient path of the first convolution) d_i is still eps * g / ||g||."""
    policy = make_policy(IMG_SPACE)
    cat = CAT(epsilon=0.5, adversary="max_q")
    cat.setup(policy)
    batch = make_batch(IMG_SPACE, 8)
    obs = preprocess_critic_obs(policy.critic, batch.observations)
    d = cat.perturbations(policy, obs, batch.actions)
    for i in range(2):
        x = obs.clone().requires_grad_(True)
        (grad,) = th.autograd.grad(critic_q_values(policy.critic, x, batch.actions)[i].sum(), x)
        expected = 0.5 * grad / grad.flatten(1).norm(dim=1).view(-1, 1, 1, 1)
        th.testing.assert_close(d[i][0], expected, rtol=1e-3, atol=1e-6)
