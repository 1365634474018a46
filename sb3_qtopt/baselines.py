"""SB3's TD3 and SAC policies with QtOpt's critic: ``separate_critic_networks`` for the baselines (issue #24).

The paper compares every method with the same critic, two separate models (each with its own CNN).
SB3's TD3 and SAC build ``ContinuousCritic``, whose twin q-networks share one features extractor. The
policies here are SB3's own (``TD3Policy``, ``SACPolicy``: same actor, same training code in
``stable_baselines3.TD3`` / ``SAC``) whose critic is built by
:meth:`~sb3_qtopt.common.critics.SeparateCriticsMixin.make_critic`, the method ``QtOptPolicy`` uses, so that

- ``policy_kwargs=dict(separate_critic_networks=True)`` gives TD3, SAC and QtOpt the same
  :class:`~sb3_qtopt.common.critics.SeparateFeaturesCritic` (one CNN per critic, trained by its own loss; the
  actor keeps its own CNN, SB3's default ``share_features_extractor=False``);
- ``separate_critic_networks=False`` (default) builds exactly SB3's critic (``ContinuousCritic``).

A policy class is passed to the algorithm as usual, or named by its import path in RL Zoo YAML, which
imports a ``policy`` containing a dot (``rl_zoo3.exp_manager``)::

    from stable_baselines3 import TD3
    from sb3_qtopt.baselines import TD3CnnPolicy

    TD3(TD3CnnPolicy, env, policy_kwargs=dict(net_arch=[256, 256], separate_critic_networks=True))

    # hyperparams/td3.yml
    Excavation-v0:
      policy: 'sb3_qtopt.baselines.TD3CnnPolicy'
      policy_kwargs: "dict(net_arch=dict(pi=[256, 256], qf=[256, 256]), separate_critic_networks=True)"

Every class takes the arguments of the SB3 policy it extends, plus ``separate_critic_networks``. They
also raise a ``ValueError`` stating ``NatureCNN``'s smallest image size for too small images
(:func:`~sb3_qtopt.common.critics.check_image_size`) instead of torch's ``RuntimeError``.
"""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.sac import policies as sac_policies
from stable_baselines3.td3 import policies as td3_policies

from sb3_qtopt.common.critics import SeparateCriticsMixin, check_image_size, check_separate_critic_networks


class _SB3PolicyWithCritic(SeparateCriticsMixin):
    """
    The SB3 policy :attr:`sb3_policy_class` (a later base) with ``separate_critic_networks`` and its checks.

    :param args: Positional arguments of :attr:`sb3_policy_class` (``observation_space``, ``action_space``,
        ``lr_schedule``, ...)
    :param separate_critic_networks: ``True``: one features extractor per critic
        (:class:`~sb3_qtopt.common.critics.SeparateFeaturesCritic`; needs ``share_features_extractor=False``);
        ``False`` (default): SB3's ``ContinuousCritic``
    :param kwargs: Keyword arguments of :attr:`sb3_policy_class` (``net_arch``, ``features_extractor_class``, ...)
    """

    #: The SB3 policy class this one extends (it receives every argument but ``separate_critic_networks``)
    sb3_policy_class: ClassVar[type[BasePolicy]]
    #: The features extractor when the arguments name none (SB3's ``MlpPolicy``, ``CnnPolicy``, ``MultiInputPolicy``)
    default_features_extractor_class: ClassVar[type[BaseFeaturesExtractor]] = FlattenExtractor

    def __init__(self, *args: Any, separate_critic_networks: bool = False, **kwargs: Any) -> None:
        given = inspect.signature(self.sb3_policy_class.__init__).bind(self, *args, **kwargs)
        if "features_extractor_class" not in given.arguments:
            kwargs["features_extractor_class"] = given.arguments["features_extractor_class"] = (
                self.default_features_extractor_class
            )
        given.apply_defaults()
        arguments = given.arguments
        check_image_size(
            arguments["observation_space"], arguments["features_extractor_class"], arguments["features_extractor_kwargs"]
        )
        # Read by make_critic, which SB3's __init__ calls (through _build)
        self.separate_critic_networks = check_separate_critic_networks(
            separate_critic_networks, arguments["share_features_extractor"]
        )
        super().__init__(*args, **kwargs)


class TD3Policy(_SB3PolicyWithCritic, td3_policies.TD3Policy):
    """SB3's ``TD3Policy`` (``FlattenExtractor`` by default, as TD3's ``MlpPolicy``) with QtOpt's critic."""

    sb3_policy_class = td3_policies.TD3Policy


class TD3CnnPolicy(TD3Policy):
    """:class:`TD3Policy` with ``NatureCNN`` features by default (TD3's ``CnnPolicy``, image observations)."""

    default_features_extractor_class = NatureCNN


class TD3MultiInputPolicy(TD3Policy):
    """:class:`TD3Policy` with ``CombinedExtractor`` features by default (TD3's ``MultiInputPolicy``, Dict observations)."""

    default_features_extractor_class = CombinedExtractor


class SACPolicy(_SB3PolicyWithCritic, sac_policies.SACPolicy):
    """
    SB3's ``SACPolicy`` (``FlattenExtractor`` by default, as SAC's ``MlpPolicy``) with QtOpt's critic.

    SAC's actor loss ``min_i Q_i(s, pi(s))`` goes through every critic's own CNN (``forward``), as its TD loss.
    """

    sb3_policy_class = sac_policies.SACPolicy


class SACCnnPolicy(SACPolicy):
    """:class:`SACPolicy` with ``NatureCNN`` features by default (SAC's ``CnnPolicy``, image observations)."""

    default_features_extractor_class = NatureCNN


class SACMultiInputPolicy(SACPolicy):
    """:class:`SACPolicy` with ``CombinedExtractor`` features by default (SAC's ``MultiInputPolicy``, Dict observations)."""

    default_features_extractor_class = CombinedExtractor
