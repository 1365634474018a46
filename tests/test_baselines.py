"""TD3 and SAC with QtOpt's critic (``sb3_qtopt.baselines``), next to QtOpt: the same critic for every method."""

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.policies import ContinuousCritic
from test_critic_options import (  # tests/ is on sys.path (rootdir-less test modules)
    ACT_SPACE,
    CNN_KWARGS,
    IMG_SPACE,
    ImageEnv,
    lr,
)

from sb3_qtopt import QtOpt
from sb3_qtopt.baselines import SACCnnPolicy, SACPolicy, TD3CnnPolicy, TD3MultiInputPolicy, TD3Policy
from sb3_qtopt.common.critics import SeparateFeaturesCritic
from sb3_qtopt.qtopt.policies import CnnPolicy as QtOptCnnPolicy

SEPARATE: dict[str, Any] = dict(separate_critic_networks=True, **CNN_KWARGS)
SMALL = dict(learning_starts=20, batch_size=8, buffer_size=200, seed=0, device="cpu")
#: algorithm -> (class, policy with separate critic networks, extra arguments)
ALGOS: dict[str, tuple[Any, Any, dict[str, Any]]] = {
    # policy_delay=1: the soft update after every step (TD3's default 2 delays it to every second one)
    "td3": (TD3, TD3CnnPolicy, dict(policy_delay=1)),
    "sac": (SAC, SACCnnPolicy, {}),
    "qtopt": (QtOpt, "CnnPolicy", {}),
}
#: algorithm -> its own policy arguments (QtOpt's CEM settings are the policy's)
OWN_POLICY_KWARGS: dict[str, dict[str, Any]] = {"qtopt": dict(cem=dict(samples=8, elites=2))}


def make_model(algo: str, **policy_kwargs: Any) -> Any:
    cls, policy, kwargs = ALGOS[algo]
    own = OWN_POLICY_KWARGS.get(algo, {})
    return cls(policy, ImageEnv(), policy_kwargs={**SEPARATE, **own, **policy_kwargs}, **SMALL, **kwargs)


def parameter_ids(module: th.nn.Module) -> set[int]:
    return {id(p) for p in module.parameters()}


def cnn_tensors(critic: SeparateFeaturesCritic) -> dict[str, th.Tensor]:
    """Every CNN's tensors, read from ``features_extractors`` (so an extractor missing from ``state_dict()`` counts)."""
    return {f"{i}.{key}": value for i, e in enumerate(critic.features_extractors) for key, value in e.state_dict().items()}


@pytest.mark.parametrize("algo", list(ALGOS))
def test_structure_optimizers_and_target(algo):
    """Two critics with their own CNNs, none the actor's; the optimizer covers all; the target copies all."""
    policy = make_model(algo).policy
    critic, target = policy.critic, policy.critic_target
    assert type(critic) is SeparateFeaturesCritic and type(target) is SeparateFeaturesCritic
    extractors = critic.features_extractors
    assert len(extractors) == 2 and not (parameter_ids(extractors[0]) & parameter_ids(extractors[1]))
    assert all(parameter_ids(e) <= parameter_ids(critic) for e in extractors)  # registered: optimized, soft-updated
    optimized = {id(p) for group in critic.optimizer.param_groups for p in group["params"]}
    assert optimized == parameter_ids(critic)  # every CNN and head, nothing else
    assert not parameter_ids(critic) & parameter_ids(target)
    for (name, p), q in zip(critic.state_dict().items(), target.state_dict().values(), strict=True):
        assert th.equal(p, q), name  # the target starts as a copy of every CNN
    online_cnns, target_cnns = cnn_tensors(critic), cnn_tensors(target)
    assert all(th.equal(value, target_cnns[key]) for key, value in online_cnns.items())
    if algo != "qtopt":
        # SB3's TD3/SAC default share_features_extractor=False: the actor has its own CNN, trained by its own loss
        actor_ids = parameter_ids(policy.actor)
        assert not actor_ids & parameter_ids(critic) and not actor_ids & parameter_ids(target)
        assert {id(p) for group in policy.actor.optimizer.param_groups for p in group["params"]} == actor_ids


@pytest.mark.parametrize("algo", list(ALGOS))
def test_train_step_trains_and_soft_updates_every_cnn(algo):
    model = make_model(algo)
    model.learn(SMALL["learning_starts"])  # fills the buffer (random actions), no gradient step yet
    critic_before = copy.deepcopy(model.critic.state_dict())
    target_before = copy.deepcopy(model.critic_target.state_dict())
    model.train(gradient_steps=1, batch_size=8)
    critic_after, target_after = model.critic.state_dict(), model.critic_target.state_dict()
    for key in ("features_extractor.cnn.0.weight", "features_extractor1.cnn.0.weight", "qf0.0.weight", "qf1.0.weight"):
        assert not th.equal(critic_after[key], critic_before[key]), f"{key} not trained"
    for key, value in target_after.items():
        # polyak_update: target <- (1 - tau) target + tau online, for every parameter of every CNN
        th.testing.assert_close(value, (1 - model.tau) * target_before[key] + model.tau * critic_after[key], msg=key)
        assert not th.equal(value, target_before[key]), f"target {key} not updated"


@pytest.mark.parametrize("algo", list(ALGOS))
def test_learn_save_load(algo, tmp_path: Path):
    model = make_model(algo)
    model.learn(30)
    obs = ImageEnv().reset(seed=1)[0]
    action, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "model.zip")
    cls = ALGOS[algo][0]
    loaded = cls.load(tmp_path / "model.zip", env=ImageEnv(), device="cpu")
    assert loaded.policy.separate_critic_networks and type(loaded.critic) is SeparateFeaturesCritic
    for name in ("critic", "critic_target"):
        saved, restored = getattr(model, name).state_dict(), getattr(loaded, name).state_dict()
        assert saved.keys() == restored.keys()
        assert all(th.equal(saved[key], restored[key]) for key in saved), name
        saved, restored = cnn_tensors(getattr(model, name)), cnn_tensors(getattr(loaded, name))
        assert all(th.equal(saved[key], restored[key]) for key in saved), name
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], action)
    loaded.learn(5)  # training resumes with the loaded optimizers
    # the policy alone (policy.save / Policy.load, rebuilt from _get_constructor_parameters): weights only
    model.policy.save(tmp_path / "policy.pth")
    policy = type(model.policy).load(tmp_path / "policy.pth", device="cpu")
    assert policy.separate_critic_networks and type(policy.critic) is SeparateFeaturesCritic
    assert all(th.equal(value, policy.critic.state_dict()[key]) for key, value in model.critic.state_dict().items())


def test_same_critic_for_every_method():
    """Same policy_kwargs -> literally the same critic in QtOpt, TD3 and SAC (modules, keys, Q-values)."""
    critics = {}
    for name, policy_class in (("qtopt", QtOptCnnPolicy), ("td3", TD3CnnPolicy), ("sac", SACCnnPolicy)):
        th.manual_seed(0)
        critics[name] = policy_class(IMG_SPACE, ACT_SPACE, lr, **SEPARATE).critic
    shapes = {key: value.shape for key, value in critics["qtopt"].state_dict().items()}
    for other in ("td3", "sac"):
        assert type(critics[other]) is SeparateFeaturesCritic
        assert {key: value.shape for key, value in critics[other].state_dict().items()} == shapes
    critics["qtopt"].load_state_dict(critics["td3"].state_dict())
    IMG_SPACE.seed(0)
    obs, actions = th.as_tensor(np.stack([IMG_SPACE.sample() for _ in range(4)])), th.zeros(4, 3)
    with th.no_grad():
        for q_qtopt, q_td3 in zip(critics["qtopt"](obs, actions), critics["td3"](obs, actions), strict=True):
            assert th.equal(q_qtopt, q_td3)


@pytest.mark.parametrize(
    "ours, algo",
    [(TD3CnnPolicy, TD3), (SACCnnPolicy, SAC), (TD3Policy, TD3), (SACPolicy, SAC), (TD3MultiInputPolicy, TD3)],
)
def test_default_is_exactly_sb3s_policy(ours, algo):
    """separate_critic_networks=False: SB3's policy, weight for weight (stock TD3/SAC are unchanged)."""
    alias = {"Cnn": "CnnPolicy", "Mul": "MultiInputPolicy"}.get(ours.__name__[3:6], "MlpPolicy")
    space = IMG_SPACE
    if alias == "MlpPolicy":
        space = spaces.Box(-1.0, 1.0, (5,), np.float32)
    elif alias == "MultiInputPolicy":
        space = spaces.Dict({"img": IMG_SPACE, "vec": spaces.Box(-1.0, 1.0, (2,), np.float32)})
    th.manual_seed(0)
    policy = ours(space, ACT_SPACE, lr, net_arch=[8])
    th.manual_seed(0)
    stock = algo.policy_aliases[alias](space, ACT_SPACE, lr, net_arch=[8])
    assert type(policy.critic) is ContinuousCritic and policy.features_extractor_class is stock.features_extractor_class
    assert policy.state_dict().keys() == stock.state_dict().keys()
    assert all(th.equal(value, stock.state_dict()[key]) for key, value in policy.state_dict().items())
    assert not policy.separate_critic_networks


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="share_features_extractor=False"):
        TD3CnnPolicy(IMG_SPACE, ACT_SPACE, lr, share_features_extractor=True, **SEPARATE)
    with pytest.raises(ValueError, match="separate_critic_networks must be True or False, got 1"):
        SACCnnPolicy(IMG_SPACE, ACT_SPACE, lr, separate_critic_networks=1)
    # sharing the actor's CNN stays available with SB3's critic
    assert TD3CnnPolicy(IMG_SPACE, ACT_SPACE, lr, share_features_extractor=True, **CNN_KWARGS).share_features_extractor


@pytest.mark.zoo
@pytest.mark.parametrize("algo, policy", [("td3", "TD3CnnPolicy"), ("sac", "SACCnnPolicy")])
def test_zoo_yaml_names_the_policy(algo, policy, tmp_path: Path):
    """`policy: 'sb3_qtopt.baselines.<...>'` + `separate_critic_networks=True` in policy_kwargs, as in a Zoo YAML file."""
    from test_zoo import SMALL_ACTOR_CRITIC, zoo  # tests/ is on sys.path (pytest rootdir-less test modules)

    policy_kwargs = "dict(net_arch=dict(pi=[256, 256], qf=[256, 256]), separate_critic_networks=True)"
    zoo(
        "train",
        *("--algo", algo, "--env", "Excavation-v0", "-n", "50", "-f", "logs", "--seed", "0"),
        *("-params", *SMALL_ACTOR_CRITIC, f"policy:'sb3_qtopt.baselines.{policy}'", f"policy_kwargs:{policy_kwargs!r}"),
        cwd=tmp_path,
    )
    model = ALGOS[algo][0].load(tmp_path / "logs" / algo / "Excavation-v0_1" / "Excavation-v0.zip", device="cpu")
    assert type(model.policy).__name__ == policy and type(model.critic) is SeparateFeaturesCritic
