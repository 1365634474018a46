"""Policies for QtOpt: twin SB3 ``ContinuousCritic`` s (plus target copies) and a CEM actor.

There is no actor network: the action is the CEM maximizer of the critics (eq. 22 or eq. 4 of
Osa & Aizawa 2022). To make CEM cheap, the observation features are computed once per state, and the
first ``Linear`` layer of every q-network is split into an observation part (computed once per state)
and an action part (computed per candidate), see :func:`split_head_q_values`.
"""

from typing import Any, Literal, NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn
from torch.nn import functional as F

from sb3_qtopt.common.cem import CEMSettings
from sb3_qtopt.common.checks import check_int
from sb3_qtopt.common.critics import (
    SeparateCriticsMixin,
    SeparateFeaturesCritic,
    check_image_size,
    check_separate_critic_networks,
)

ActionSelection = Literal["maxmin", "single"]
ACTION_SELECTIONS: tuple[ActionSelection, ...] = ("maxmin", "single")


def check_action_selection(action_selection: Any) -> ActionSelection:
    """``action_selection`` if it is one of :data:`ACTION_SELECTIONS`, else a ``ValueError`` naming it."""
    if action_selection not in ACTION_SELECTIONS:
        raise ValueError(f"action_selection must be one of {ACTION_SELECTIONS}, got {action_selection!r}")
    return cast(ActionSelection, action_selection)


def preprocess_critic_obs(critic: ContinuousCritic, obs: PyTorchObs) -> PyTorchObs:
    """
    Apply SB3's ``preprocess_obs`` exactly as ``ContinuousCritic.extract_features`` does
    (uint8 images / 255, one-hot encoding of discrete spaces, float conversion).

    :param critic: The critic whose observation space and ``normalize_images`` flag are used
    :param obs: Raw observation tensor (or dict of tensors) as stored in the replay buffer
    :return: The preprocessed observation, the input of the critic's features extractor
    """
    return preprocess_obs(obs, critic.observation_space, normalize_images=critic.normalize_images)


def critic_features(critic: ContinuousCritic, preprocessed_obs: PyTorchObs) -> th.Tensor:
    """
    Features of already preprocessed observations (no second normalization).

    :param critic: The critic
    :param preprocessed_obs: Output of :func:`preprocess_critic_obs` (possibly perturbed)
    :return: Features, shape ``(batch, features_dim)`` for SB3's ``ContinuousCritic`` (one features extractor
        shared by the q-networks), ``(n_critics, batch, features_dim)`` for a
        :class:`~sb3_qtopt.common.critics.SeparateFeaturesCritic` (entry ``i`` for q-network ``i``); :class:`SplitQHead`
        and :meth:`QtOptPolicy.cem_select` take either
    """
    if isinstance(critic, SeparateFeaturesCritic):
        return th.stack([extractor(preprocessed_obs) for extractor in critic.features_extractors])
    return critic.features_extractor(preprocessed_obs)


def critic_q_values(critic: ContinuousCritic, preprocessed_obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, ...]:
    """
    ``ContinuousCritic.forward`` on already preprocessed observations, with the same numerics.

    Unlike ``ContinuousCritic.forward`` it does not touch the grad mode, so it can be used for
    gradients with respect to the (perturbed) observation and inside ``no_grad`` blocks alike.

    :param critic: The critic
    :param preprocessed_obs: Output of :func:`preprocess_critic_obs` (possibly perturbed)
    :param actions: Actions scaled to [-1, 1], shape ``(batch, action_dim)``
    :return: One ``(batch, 1)`` tensor per q-network
    """
    if isinstance(critic, SeparateFeaturesCritic):
        return critic.q_values_of_preprocessed(preprocessed_obs, actions)
    features = critic_features(critic, preprocessed_obs)
    qvalue_input = th.cat([features, actions], dim=1)
    return tuple(q_net(qvalue_input) for q_net in critic.q_networks)


def _is_parameter_free(module: nn.Module) -> bool:
    return next(module.parameters(recurse=True), None) is None


class _StackedWeights(NamedTuple):
    hidden: int
    obs_weights: list[th.Tensor]  # views (h, features_dim) of the first layers' weights, float32
    obs_biases: list[th.Tensor | None]
    act_weight: th.Tensor  # (n_q, h, action_dim)
    # Each entry: (weight (n_q, out, in), bias (n_q, out, 1)) of a stacked Linear, or a parameter-free module;
    # None when the layers cannot be stacked (then ``rest`` is evaluated per q-network)
    layers: list[tuple[th.Tensor, th.Tensor | None] | nn.Module] | None
    rest: list[list[nn.Module]]


def _stack(tensors: list[th.Tensor], dtype: th.dtype) -> th.Tensor:
    """``th.stack(tensors).to(dtype)``, without a copy for a single float32 tensor (the CEM of ``"single"``)."""
    return tensors[0].unsqueeze(0).to(dtype) if len(tensors) == 1 else th.stack(tensors).to(dtype)


def _build_stacked_weights(q_nets: list[nn.Sequential], features_dim: int, dtype: th.dtype) -> _StackedWeights:
    first_layers: list[nn.Linear] = [q_net[0] for q_net in q_nets]  # type: ignore[misc]
    weights = [layer.weight for layer in first_layers]
    obs_weights = [w[:, :features_dim] for w in weights]
    obs_biases: list[th.Tensor | None] = [layer.bias for layer in first_layers]
    act_weight = _stack([w[:, features_dim:] for w in weights], dtype)
    rest: list[list[nn.Module]] = [list(q_net)[1:] for q_net in q_nets]
    stackable = all(len(layers) == len(rest[0]) for layers in rest) and all(
        (isinstance(layer, nn.Linear) and all(isinstance(other[k], nn.Linear) for other in rest))
        or (_is_parameter_free(layer) and all(type(other[k]) is type(layer) for other in rest))
        for k, layer in enumerate(rest[0])
    )
    layers: list[tuple[th.Tensor, th.Tensor | None] | nn.Module] | None = None
    if stackable:
        layers = []
        for k, layer in enumerate(rest[0]):
            if isinstance(layer, nn.Linear):
                linears: list[nn.Linear] = [other[k] for other in rest]  # type: ignore[misc]
                weight = _stack([lin.weight for lin in linears], dtype)
                bias = _stack([lin.bias for lin in linears], dtype).unsqueeze(2) if layer.bias is not None else None
                layers.append((weight, bias))
            else:
                layers.append(layer)
    return _StackedWeights(int(weights[0].shape[0]), obs_weights, obs_biases, act_weight, layers, rest)


class SplitQHead:
    """
    Q-values of many candidate actions per state, computing the observation part once per state.

    For a q-network whose first layer is ``Linear(features_dim + action_dim, h)`` with weight
    ``[W_s | W_a]`` and bias ``b``, ``W_s f + b`` is computed once per state (here, at construction) and
    ``W_a a`` once per candidate; the remaining layers run on all candidates of all selected q-networks
    in one batched matrix product (``baddbmm`` over stacked weights) when they are ``Linear`` layers and
    parameter-free activations, as ``create_mlp`` builds them; any other layer falls back to a loop over
    the (two) q-networks. The result equals ``ContinuousCritic.forward`` up to float rounding (tested).
    Build it once per batch of states and call it once per CEM iteration.

    :param critic: The critic
    :param features: Observation features from :func:`critic_features`: shape ``(batch, features_dim)``, or
        ``(n_critics, batch, features_dim)`` with one entry per q-network (a
        :class:`~sb3_qtopt.common.critics.SeparateFeaturesCritic`)
    :param critic_indices: Which q-networks to evaluate (default: all)
    :param dtype: Compute precision of the candidate part (float32 unless opted in); the result is float32
    """

    #: Size (in floats, 1 MB) of the hidden activations processed at once: states are evaluated in
    #: chunks of this many candidate activations so that they stay in the CPU caches (see ``__call__``)
    CHUNK_ELEMENTS = 1 << 18

    def __init__(
        self,
        critic: ContinuousCritic,
        features: th.Tensor,
        critic_indices: tuple[int, ...] | None = None,
        dtype: th.dtype = th.float32,
    ):
        indices = tuple(range(critic.n_critics)) if critic_indices is None else critic_indices
        self.q_nets: list[nn.Sequential] = [critic.q_networks[i] for i in indices]  # type: ignore[misc]
        # The features each selected q-network reads: shared, or its own (one extractor per critic)
        self.q_features: list[th.Tensor] = [features[i] for i in indices] if features.dim() == 3 else [features] * len(indices)
        self.features = features
        self.dtype = dtype
        self.batch, features_dim = features.shape[-2:]
        first: list[nn.Module] = [q_net[0] for q_net in self.q_nets]
        self.split = all(isinstance(layer, nn.Linear) for layer in first)
        if not self.split:
            return
        # Not cached across calls: SB3 updates target weights through ``.data`` (polyak_update), which no
        # version counter sees, so a cache could silently serve stale weights
        stacked = _build_stacked_weights(self.q_nets, features_dim, dtype)
        self.hidden, self.act_weight, self.layers, self.rest = stacked.hidden, stacked.act_weight, stacked.layers, stacked.rest
        # Candidates are laid out along the last dimension ("transposed": (n_q, h, batch * n_cand)), where
        # MKL's GEMM with the tiny inner dimension action_dim is about 3x faster than with rows.
        # Once per state: (n_q, batch, h) -> (n_q, h, batch, 1)
        obs_part = th.stack(
            [F.linear(f, w, b) for f, w, b in zip(self.q_features, stacked.obs_weights, stacked.obs_biases, strict=True)]
        )
        self.obs_part = obs_part.permute(0, 2, 1).unsqueeze(3).to(dtype)

    def __call__(self, actions: th.Tensor) -> th.Tensor:
        """
        :param actions: Candidate actions, shape ``(batch, n_candidates, action_dim)``
        :return: Q-values, shape ``(n_selected_critics, batch, n_candidates)``
        """
        n_q, batch, n_cand = len(self.q_nets), self.batch, actions.shape[1]
        if not self.split:
            # Not a create_mlp network: no split possible, evaluate the concatenated input directly
            flat_actions = actions.reshape(batch * n_cand, -1)
            return th.stack(
                [
                    q_net(th.cat([f.repeat_interleave(n_cand, dim=0), flat_actions], dim=1)).view(batch, n_cand)
                    for f, q_net in zip(self.q_features, self.q_nets, strict=True)
                ]
            )
        # Cache-sized chunks of states: the hidden activations of all candidates (n_q x h x batch x n_cand
        # floats, 33 MB for two critics at batch 256) do not fit in the CPU caches, and every layer then
        # streams them through main memory. Chunks of about CHUNK_ELEMENTS floats made the maxmin CEM
        # head 1.8x faster (single critic: 1.5x); every state is computed as before (bit-identical at the
        # Excavation-v0 sizes on our machines, equal to GEMM rounding in general; benchmarks/speed/cem_head_speed.py).
        # 1 MB (8 states of 64 candidates for two critics, 16 for one) suits the 2 MB L2 cache per core of
        # the Intel machine: at the protocol's batch 64 the TD target took 32 instead of 42 ms (CAT) and
        # 21 instead of 26 ms (plain) with 4 MB (issue #10, docs/speed.md).
        chunk = max(1, self.CHUNK_ELEMENTS // (n_q * self.hidden * n_cand))
        if chunk >= batch:
            return self._q_values(self.obs_part, actions)
        return th.cat(
            [
                self._q_values(self.obs_part[:, :, start : start + chunk], actions[start : start + chunk])
                for start in range(0, batch, chunk)
            ],
            dim=1,
        )

    def _q_values(self, obs_part: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The split head on the states of ``obs_part`` (``(n_q, h, chunk, 1)``) and their candidates."""
        n_q, (batch, n_cand) = len(self.q_nets), actions.shape[:2]
        # (n_q, h, action_dim) @ (1, action_dim, batch * n_cand) -> (n_q, h, batch * n_cand)
        x = th.matmul(self.act_weight, actions.reshape(1, batch * n_cand, -1).transpose(1, 2).to(self.dtype).contiguous())
        # Without autograd, update the large candidate tensors in place to halve the memory traffic
        # (same values, same rounding)
        inplace = not th.is_grad_enabled()
        if inplace:
            x.view(n_q, self.hidden, batch, n_cand).add_(obs_part)
        else:
            x = (x.view(n_q, self.hidden, batch, n_cand) + obs_part).view(n_q, self.hidden, batch * n_cand)
        if self.dtype != th.float32 and self.layers is None:
            x = x.float()
        if self.layers is not None:
            for layer in self.layers:
                if isinstance(layer, tuple):
                    weight, bias = layer
                    x = th.bmm(weight, x) if bias is None else th.baddbmm(bias, weight, x)
                elif inplace and type(layer) is nn.ReLU:
                    x = x.relu_()
                else:
                    x = layer(x)
        else:
            x = th.stack([nn.Sequential(*layers)(x[j].T).T for j, layers in enumerate(self.rest)])
        return x.reshape(n_q, batch, n_cand).float()


def split_head_q_values(
    critic: ContinuousCritic,
    features: th.Tensor,
    actions: th.Tensor,
    critic_indices: tuple[int, ...] | None = None,
) -> th.Tensor:
    """
    Q-values of candidate actions from precomputed features (see :class:`SplitQHead`).

    :param critic: The critic
    :param features: Observation features from :func:`critic_features`: ``(batch, features_dim)``, or
        ``(n_critics, batch, features_dim)`` for separate critic networks
    :param actions: Candidate actions, shape ``(batch, n_candidates, action_dim)``
    :param critic_indices: Which q-networks to evaluate (default: all)
    :return: Q-values, shape ``(n_selected_critics, batch, n_candidates)``
    """
    return SplitQHead(critic, features, critic_indices)(actions)


class QtOptPolicy(SeparateCriticsMixin):
    """
    Policy class for QtOpt: twin critics, their target copies and CEM action selection.

    The critics are SB3's ``ContinuousCritic`` built exactly as TD3 and SAC build theirs
    (same ``net_arch``, ``activation_fn``, ``features_extractor_class`` and ``features_extractor_kwargs``),
    so the three algorithms can be given literally the same critic. Actions are searched in the
    scaled space [-1, 1] (what SB3 stores in the replay buffer) and unscaled by ``predict``.

    :param observation_space: Observation space
    :param action_space: Action space (``spaces.Box`` with finite bounds)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: Critic architecture: a list of hidden layer sizes, or a TD3-style dict whose
        ``"qf"`` entry is used (any ``"pi"`` entry is ignored: QtOpt has no actor).
        Default as TD3: ``[256, 256]`` with ``NatureCNN``, ``[400, 300]`` otherwise
    :param activation_fn: Activation function
    :param features_extractor_class: Features extractor to use
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0 (True by default)
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param n_critics: Number of critic networks (2 in the paper; ``"maxmin"`` needs at least 2 to mean
        anything, but any positive number works)
    :param cem: The CEM search's settings: a :class:`~sb3_qtopt.common.cem.CEMSettings`, a dict of some of its
        fields (``{"samples": 32, "output": "mean"}``, as RL Zoo YAML gives it) or ``None`` (QT-Opt's N=64, M=5,
        2 iterations, best sample)
    :param action_selection: What the CEM maximizes, when acting and in QtOpt's TD target: ``"maxmin"``:
        ``argmax_a min_i Q_i(s, a)`` (eq. 22, target eq. 24); ``"single"``: ``argmax_a Q_1(s, a)``
        (eq. 4, target eq. 3). A policy setting, not a CEM one (the CEM maximizes any score), and not an
        algorithm one: a policy loaded on its own (``QtOptPolicy.load``, an exported agent) must act as trained
    :param separate_critic_networks: ``False`` (default, as SB3's TD3 and SAC): the q-networks share one
        features extractor (``ContinuousCritic``); ``True``: one features extractor per q-network
        (:class:`~sb3_qtopt.common.critics.SeparateFeaturesCritic`, the paper's "two separate models"; issues #10 and #24)
    """

    #: Seed of the CEM samples of ``predict(..., deterministic=True)`` (see :meth:`cem_select`)
    DETERMINISTIC_CEM_SEED: int = 0

    critic: ContinuousCritic
    critic_target: ContinuousCritic
    _action_low: th.Tensor
    _action_high: th.Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        cem: CEMSettings | dict[str, Any] | None = None,
        action_selection: str = "maxmin",
        separate_critic_networks: bool = False,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            # CEM searches in [-1, 1]; squash_output makes predict() unscale to [low, high]
            squash_output=True,
            normalize_images=normalize_images,
        )
        # Checked here, not on every use: QtOpt.__init__ checks them before it makes the env and hands over the
        # validated CEMSettings, which from_value passes through
        cem = CEMSettings.from_value(cem)
        self.action_selection = action_selection  # checked by the property's setter
        n_critics = check_int("n_critics", n_critics, 1)
        separate_critic_networks = check_separate_critic_networks(separate_critic_networks)
        check_image_size(self.observation_space, self.features_extractor_class, self.features_extractor_kwargs)

        if net_arch is None:
            net_arch = [256, 256] if features_extractor_class == NatureCNN else [400, 300]
        if isinstance(net_arch, dict):
            if "qf" not in net_arch:
                raise ValueError(f"net_arch given as a dict needs a 'qf' key (critic layers), got {net_arch!r}")
            critic_arch = net_arch["qf"]
        else:
            critic_arch = net_arch
        if not isinstance(critic_arch, (list, tuple)):
            raise ValueError(f"net_arch must be a list of ints or a dict with a 'qf' list, got {net_arch!r}")
        # numpy integers are taken (as for n_critics), bools are not (an int subclass, but surely a mistake)
        if not all(isinstance(size, (int, np.integer)) and not isinstance(size, bool) and size > 0 for size in critic_arch):
            raise ValueError(f"net_arch layer sizes must be positive integers, got {list(critic_arch)!r}")
        critic_arch = [int(size) for size in critic_arch]

        self.net_arch = net_arch
        self.critic_arch = critic_arch
        self.activation_fn = activation_fn
        self.n_critics = n_critics
        self.cem = cem
        self.separate_critic_networks = separate_critic_networks
        self.critic_kwargs = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "net_arch": critic_arch,
            "activation_fn": activation_fn,
            "normalize_images": normalize_images,
            "n_critics": n_critics,
            # No actor: the critic loss must train the features extractor
            "share_features_extractor": False,
        }
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.critic = self.make_critic(features_extractor=None)
        self.critic_target = self.make_critic(features_extractor=None)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic.optimizer = self.optimizer_class(
            self.critic.parameters(),
            lr=lr_schedule(1),  # type: ignore[call-arg]
            **self.optimizer_kwargs,
        )
        # Target networks are only ever evaluated (and never trained directly)
        self.critic_target.set_training_mode(False)
        self.critic_target.requires_grad_(False)
        # Bounds of the scaled action space in which CEM searches (buffers: follow .to(device), not saved)
        action_dim = int(self.action_space.shape[0])  # type: ignore[index]
        self.register_buffer("_action_low", -th.ones(action_dim), persistent=False)
        self.register_buffer("_action_high", th.ones(action_dim), persistent=False)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                n_critics=self.n_critics,
                lr_schedule=self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                cem=self.cem,
                action_selection=self.action_selection,
            )
        )
        return data

    @property
    def action_selection(self) -> ActionSelection:
        """What the CEM maximizes (see the class docstring); validated when set, not on every use."""
        return self._action_selection

    @action_selection.setter
    def action_selection(self, value: str) -> None:
        self._action_selection = check_action_selection(value)

    def selection_critic_indices(self, action_selection: str | None = None) -> tuple[int, ...]:
        """
        Q-networks whose minimum CEM maximizes: all for ``"maxmin"`` (eq. 22), the first for ``"single"`` (eq. 4).

        :param action_selection: Override of ``self.action_selection`` (checked; ``self.action_selection`` was
            checked when it was set)
        :return: the indices
        """
        selection = self.action_selection if action_selection is None else check_action_selection(action_selection)
        return tuple(range(self.n_critics)) if selection == "maxmin" else (0,)

    def cem_select(
        self,
        critic: ContinuousCritic,
        features: th.Tensor,
        action_selection: str | None = None,
        generator: th.Generator | None = None,
        deterministic: bool = False,
    ) -> tuple[th.Tensor, th.Tensor]:
        """
        CEM search for the action maximizing ``min_{i in selection} Q_i(s, a)`` given precomputed features.

        :param critic: ``self.critic`` or ``self.critic_target``
        :param features: Features of the states from :func:`critic_features` (``(batch, features_dim)``, or
            ``(n_critics, batch, features_dim)`` for separate critic networks), computed once
        :param action_selection: Override of ``self.action_selection``
        :param generator: Optional ``torch.Generator`` for CEM sampling
        :param deterministic: Search with the fixed samples of :meth:`deterministic_generator` shared by
            all states (common random numbers): the same state always gets the same action, whatever the
            global RNG state, the other states of the batch or the call history (SB3's
            ``predict(deterministic=True)`` contract, issue #11); ``generator`` must then be ``None``
        :return: actions in [-1, 1] of shape ``(batch, action_dim)`` and their scores of shape ``(batch,)``
        """
        if deterministic:
            if generator is not None:
                raise ValueError("cem_select: pass either generator or deterministic=True, not both")
            generator = self.deterministic_generator(features.device)
        indices = self.selection_critic_indices(action_selection)
        head = SplitQHead(critic, features, indices, dtype=self.cem.torch_dtype)

        def score_fn(candidates: th.Tensor) -> th.Tensor:
            q = head(candidates)
            return q[0] if q.shape[0] == 1 else q.min(dim=0).values

        def exact_score_fn(candidates: th.Tensor) -> th.Tensor:
            return split_head_q_values(critic, features, candidates, indices).min(dim=0).values

        return self.cem.maximize(
            score_fn,
            self._action_low,
            self._action_high,
            features.shape[-2],
            generator=generator,
            common_noise=deterministic,
            check_box=False,  # the constant [-1, 1] of SB3's scaled actions: nothing to check per call
            # Low precision only decides which candidate wins: the winner's score is computed once, in float32
            output_score_fn=None if self.cem.dtype == "float32" else exact_score_fn,
        )

    @classmethod
    def deterministic_generator(cls, device: th.device | str = "cpu") -> th.Generator:
        """
        A new ``torch.Generator`` seeded with :attr:`DETERMINISTIC_CEM_SEED`: the CEM samples of deterministic search.

        :param device: Device of the generator (that of the features)
        :return: the generator
        """
        return th.Generator(device=device).manual_seed(cls.DETERMINISTIC_CEM_SEED)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # deterministic: CEM with fixed common random numbers (a function of the observation only);
        # otherwise CEM samples from torch's global RNG. Epsilon-greedy exploration is in QtOpt.predict.
        with th.inference_mode():
            features = self.selection_features(self.critic, preprocess_critic_obs(self.critic, observation))
            actions, _ = self.cem_select(self.critic, features, deterministic=deterministic)
        return actions.clone()

    def selection_features(
        self, critic: ContinuousCritic, preprocessed_obs: PyTorchObs, action_selection: str | None = None
    ) -> th.Tensor:
        """
        :func:`critic_features` for :meth:`cem_select` only (acting, QtOpt's ``target_policy="online"`` TD target):
        with separate critic networks and ``"single"``, only the extractor of q-network 0 runs (the CEM evaluates
        no other).

        :param critic: The critic
        :param preprocessed_obs: Output of :func:`preprocess_critic_obs`
        :param action_selection: Override of ``self.action_selection`` (give :meth:`cem_select` the same)
        :return: features as :func:`critic_features` returns them; entries of q-networks outside the selection
            are views of a selected one's and must not be read (``cem_select`` with the same selection does not)
        """
        indices = self.selection_critic_indices(action_selection)
        if not isinstance(critic, SeparateFeaturesCritic) or len(indices) == critic.n_critics:
            return critic_features(critic, preprocessed_obs)
        (index,) = indices  # a selection of one q-network ("single": 0, selection_critic_indices)
        features = critic.features_extractors[index](preprocessed_obs)
        return features.unsqueeze(0).expand(critic.n_critics, *features.shape)

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the policy in either training or evaluation mode (affects batch norm / dropout).

        :param mode: if true, set to training mode, else set to evaluation mode
        """
        # SB3's predict() calls this on every call, and nn.Module.train() re-sets the flag of every
        # submodule through nn.Module.__setattr__ (about a tenth of a single-observation predict):
        # skip it when no module would change
        if any(module.training != mode for module in self.critic.modules()):
            self.critic.set_training_mode(mode)
        self.training = mode


MlpPolicy = QtOptPolicy


class CnnPolicy(QtOptPolicy):
    """
    QtOpt policy with a ``NatureCNN`` features extractor (image observations).

    See :class:`QtOptPolicy` for the parameters.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        cem: CEMSettings | dict[str, Any] | None = None,
        action_selection: str = "maxmin",
        separate_critic_networks: bool = False,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            cem,
            action_selection,
            separate_critic_networks,
        )


class MultiInputPolicy(QtOptPolicy):
    """
    QtOpt policy with a ``CombinedExtractor`` features extractor (Dict observations).

    See :class:`QtOptPolicy` for the parameters.
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        cem: CEMSettings | dict[str, Any] | None = None,
        action_selection: str = "maxmin",
        separate_critic_networks: bool = False,
    ):
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            n_critics,
            cem,
            action_selection,
            separate_critic_networks,
        )
