"""The critic of QtOpt, TD3 and SAC: SB3's ``ContinuousCritic``, or one features extractor per q-network.

SB3's ``ContinuousCritic`` (the critic of its TD3 and SAC) puts all ``n_critics`` q-networks on one
features extractor, so twin critics share one CNN. The paper (Osa & Aizawa 2022) trains "two separate
models" for every method it compares. :class:`SeparateFeaturesCritic` is that critic, and
:class:`SeparateCriticsMixin` gives a policy the ``separate_critic_networks`` switch that builds it.
``QtOptPolicy`` (:mod:`sb3_qtopt.qtopt.policies`) and the TD3 and SAC policies of
:mod:`sb3_qtopt.baselines` all build their critics with the mixin's :meth:`~SeparateCriticsMixin.make_critic`,
so the three algorithms get literally the same critic from the same ``policy_kwargs``.

:func:`check_image_size` turns SB3's ``RuntimeError`` for images smaller than ``NatureCNN``'s kernels into
an early ``ValueError`` that states the smallest size the CNN accepts.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, NatureCNN
from torch import nn


class SeparateFeaturesCritic(ContinuousCritic):
    """
    SB3's ``ContinuousCritic`` with one features extractor per q-network: independent critic networks.

    The paper calls the twin critics "two separate models"; SB3's ``ContinuousCritic`` (and so TD3, SAC
    and QtOpt by default) share one features extractor among its q-networks. This subclass gives
    q-network ``i`` its own extractor (issues #10 item 4 and #24 item 1), built like the first one
    (``features_extractor_class`` and kwargs, new weights). Q-network ``i`` sees only extractor ``i``, so
    the loss of critic ``i`` trains only extractor ``i`` and q-network ``i``. Module names: extractor 0 is
    ``features_extractor`` (as in ``ContinuousCritic``), extractor ``i >= 1`` is ``features_extractor{i}``;
    the q-networks stay ``qf0``, ``qf1``, ... With ``n_critics=1`` it is ``ContinuousCritic`` (same
    modules, values and gradients).

    :meth:`forward` and :meth:`q1_forward` keep ``ContinuousCritic``'s contract, so SB3's TD3 and SAC train
    it unchanged: ``forward`` gives every q-network's estimate (TD loss, SAC's actor loss), ``q1_forward``
    the first one with no gradient into its extractor (TD3's actor loss).

    :param observation_space: Observation space
    :param action_space: Action space
    :param net_arch: Network architecture of each q-network
    :param features_extractor: The features extractor of q-network 0
    :param features_dim: Number of features (of every extractor)
    :param extra_features_extractors: The extractors of q-networks 1 to ``n_critics - 1``
    :param activation_fn: Activation function
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param n_critics: Number of critic networks to create
    :param share_features_extractor: As in ``ContinuousCritic``: whether extractor 0 is the actor's (then
        no critic gradient reaches it). :class:`SeparateCriticsMixin` always builds ``False``: each
        critic's own CNN is trained by its own loss.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        extra_features_extractors: Sequence[BaseFeaturesExtractor],
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = False,
    ):
        super().__init__(
            observation_space,
            action_space,
            net_arch,
            features_extractor,
            features_dim,
            activation_fn=activation_fn,
            normalize_images=normalize_images,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )
        if len(extra_features_extractors) != n_critics - 1:
            raise ValueError(f"need {n_critics - 1} extra features extractors, got {len(extra_features_extractors)}")
        for idx, extractor in enumerate(extra_features_extractors, start=1):
            if extractor is features_extractor or any(extractor is other for other in extra_features_extractors[: idx - 1]):
                raise ValueError("the features extractors of a SeparateFeaturesCritic must be distinct modules")
            self.add_module(f"features_extractor{idx}", extractor)

    @property
    def features_extractors(self) -> list[BaseFeaturesExtractor]:
        """The features extractor of every q-network, in q-network order."""
        return [self.features_extractor] + [getattr(self, f"features_extractor{idx}") for idx in range(1, self.n_critics)]

    def q_values_of_preprocessed(
        self, preprocessed_obs: Any, actions: th.Tensor, extractor_grad: bool | None = None
    ) -> tuple[th.Tensor, ...]:
        """
        ``Q_i(s, a)`` of every q-network on already preprocessed observations.

        :param preprocessed_obs: SB3's ``preprocess_obs`` of the observations (possibly perturbed)
        :param actions: Actions scaled to [-1, 1], shape ``(batch, action_dim)``
        :param extractor_grad: Grad mode of the features extractors (``None``: the current one, as for the
            q-networks); :meth:`forward` gives ``not share_features_extractor``, as ``ContinuousCritic.forward``
        :return: One ``(batch, 1)`` tensor per q-network
        """
        with contextlib.nullcontext() if extractor_grad is None else th.set_grad_enabled(extractor_grad):
            features = [extractor(preprocessed_obs) for extractor in self.features_extractors]
        return tuple(q_net(th.cat([f, actions], dim=1)) for f, q_net in zip(features, self.q_networks, strict=True))

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        # As ContinuousCritic.forward: preprocess once, no gradient into an extractor shared with the actor
        preprocessed = preprocess_obs(obs, self.observation_space, normalize_images=self.normalize_images)
        return self.q_values_of_preprocessed(preprocessed, actions, extractor_grad=not self.share_features_extractor)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        # As ContinuousCritic.q1_forward (TD3's actor loss): no gradient into the features extractor
        with th.no_grad():
            features = self.extract_features(obs, self.features_extractor)
        return self.q_networks[0](th.cat([features, actions], dim=1))


def check_separate_critic_networks(separate_critic_networks: Any, share_features_extractor: Any = False) -> bool:
    """
    ``separate_critic_networks`` as a ``bool``, or a ``ValueError`` naming the bad value.

    :param separate_critic_networks: The policy argument
    :param share_features_extractor: TD3/SAC's policy argument. With ``True`` the critic loss trains no
        extractor (``forward`` runs them without gradient, as ``ContinuousCritic``'s) and SB3's SAC leaves every
        parameter named ``features_extractor*`` out of the critic optimizer: the other critics' CNNs would never
        be trained
    :return: the flag
    """
    if not isinstance(separate_critic_networks, bool):
        raise ValueError(f"separate_critic_networks must be True or False, got {separate_critic_networks!r}")
    if separate_critic_networks and share_features_extractor:
        raise ValueError(
            "separate_critic_networks=True needs share_features_extractor=False (SB3's default for TD3 and SAC): "
            "every critic's loss trains its own features extractor, which sharing the actor's would switch off"
        )
    return separate_critic_networks


class SeparateCriticsMixin(BasePolicy):
    """
    Policy base whose :meth:`make_critic` builds SB3's ``ContinuousCritic`` or a :class:`SeparateFeaturesCritic`.

    Put it first in the bases of a policy that has ``critic_kwargs`` (as SB3's ``TD3Policy`` and
    ``SACPolicy`` do) and set ``separate_critic_networks`` before ``_build`` runs (see
    :class:`sb3_qtopt.baselines.TD3Policy`). The policy's ``_build`` then creates the critic, its target
    (``load_state_dict`` copies every extractor), and the critic optimizer over ``critic.parameters()``
    (every extractor and q-network) exactly as before; the algorithm's ``polyak_update`` of
    ``critic.parameters()`` soft-updates every extractor.
    """

    critic_kwargs: dict[str, Any]
    separate_critic_networks: bool = False

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        """
        Create the critic: SB3's ``ContinuousCritic``, exactly as TD3/SAC do, or with
        ``separate_critic_networks=True`` a :class:`SeparateFeaturesCritic`.

        :param features_extractor: Features extractor to share (None: create a new one); with separate critic
            networks, the one of q-network 0 (the others are always new)
        :return: the critic
        """
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        if not self.separate_critic_networks:
            # SB3's TD3Policy.make_critic / SACPolicy.make_critic
            return ContinuousCritic(**critic_kwargs).to(self.device)
        extra = [self.make_features_extractor() for _ in range(critic_kwargs["n_critics"] - 1)]
        return SeparateFeaturesCritic(**critic_kwargs, extra_features_extractors=extra).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["separate_critic_networks"] = self.separate_critic_networks
        return data


def _smallest_conv_input(cnn: nn.Module) -> tuple[int, int]:
    """Smallest (height, width) for which every ``Conv2d`` of ``cnn`` (in order) has an output of at least 1x1."""
    size = [1, 1]
    convs = [module for module in cnn.modules() if isinstance(module, nn.Conv2d)]
    for conv in reversed(convs):
        for dim in range(2):
            kernel, stride, dilation = conv.kernel_size[dim], conv.stride[dim], conv.dilation[dim]
            padding = conv.padding[dim] if isinstance(conv.padding, tuple) else 0
            size[dim] = max(1, (size[dim] - 1) * stride + dilation * (kernel - 1) + 1 - 2 * padding)
    return size[0], size[1]


@functools.cache
def nature_cnn_min_image_size() -> tuple[int, int]:
    """Smallest image (height, width) SB3's ``NatureCNN`` accepts: (36, 36), read from its layers.

    Building the reference CNN initializes its weights from torch's global RNG; ``fork_rng`` gives the RNG
    its state back, so that a seeded model's initial weights do not depend on whether it is the first
    model of the process (the cache makes this call happen only once).
    """
    with th.random.fork_rng(devices=[]):
        reference = NatureCNN(spaces.Box(0, 255, (1, 84, 84), np.uint8))
    return _smallest_conv_input(reference.cnn)


def check_image_size(
    observation_space: spaces.Space,
    features_extractor_class: type[BaseFeaturesExtractor],
    features_extractor_kwargs: dict[str, Any] | None = None,
) -> None:
    """
    Raise a ``ValueError`` stating ``NatureCNN``'s smallest image size if an image it would get is smaller.

    Without it, SB3 builds the CNN and torch fails in a convolution ("Kernel size can't be greater than
    actual input size"). Checked for ``NatureCNN`` (``CnnPolicy``) and for the image entries of a Dict
    space under ``CombinedExtractor`` (``MultiInputPolicy``); other extractors are left to themselves.

    :param observation_space: The policy's observation space
    :param features_extractor_class: The policy's features extractor class
    :param features_extractor_kwargs: Its keyword arguments (``normalized_image`` decides which Dict entries
        ``CombinedExtractor`` treats as images)
    """
    kwargs = features_extractor_kwargs or {}
    if features_extractor_class is NatureCNN and isinstance(observation_space, spaces.Box):  # CnnPolicy
        images: dict[str, spaces.Space] = {"the observation": observation_space}
    elif features_extractor_class is CombinedExtractor and isinstance(observation_space, spaces.Dict):
        normalized = bool(kwargs.get("normalized_image", False))
        images = {
            f"observation[{key!r}]": space
            for key, space in observation_space.spaces.items()
            if is_image_space(space, normalized_image=normalized)
        }
    else:
        return
    min_height, min_width = nature_cnn_min_image_size()
    network = "NatureCNN" if features_extractor_class is NatureCNN else f"NatureCNN (in {features_extractor_class.__name__})"
    for name, space in images.items():
        shape = space.shape
        if shape is None or len(shape) != 3:
            continue  # NatureCNN's own assertion names a non-image space
        # channels-first (SB3's VecTransposeImage makes HxWxC images channels-first before the policy)
        height, width = shape[1:]
        if height < min_height or width < min_width:
            raise ValueError(
                f"{network} needs images of at least {min_height}x{min_width} pixels "
                f"(height x width), but {name} has shape {tuple(shape)} (channels, height, width): use larger "
                f"images (Excavation-v0: image_size=({min_height}, {min_width}) or more) or another features extractor"
            )
