"""Critic regularizers for QtOpt: the plug-in interface and conservative adversarial training (CAT).

A regularizer adds a second, separate optimizer step on the critics after the TD step of every
gradient step (Algorithm 1 of Osa & Aizawa 2022 minimizes the two terms "separately and alternatively").
"""

import math
import numbers
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.type_aliases import PyTorchObs, ReplayBufferSamples

from sb3_qtopt.common.input_gradients import FoldInputGradConv2d
from sb3_qtopt.qtopt.policies import SeparateFeaturesCritic, critic_features, critic_q_values

if TYPE_CHECKING:
    from sb3_qtopt.qtopt.policies import QtOptPolicy

ADVERSARIES = ("max_q", "smooth")
VIRTUAL_TARGETS = ("conservative", "smooth")
VIRTUAL_TARGET_CRITICS = ("target", "online")


class CriticRegularizer:
    """
    Base class of critic regularizers (the ``critic_regularizer`` hook of :class:`sb3_qtopt.QtOpt`).

    Every gradient step QtOpt calls, in this order:

    1. ``prepare(policy, replay_data, obs, current_q)`` with the critics *before* the TD update
       (Algorithm 1 generates the adversarial samples before updating the critics). It may return
       anything (e.g. perturbations); the default returns ``None``.
    2. the TD update of the critics, then the soft target update;
    3. ``loss(policy, replay_data, obs, prepared)``: returns the loss tensor (a scalar with a graph to
       the parameters of ``policy.critic``) and a dict of floats that QtOpt logs as
       ``train/<key>``. QtOpt back-propagates it and takes a separate ``policy.critic.optimizer`` step.
       Returning ``None`` as loss skips the optimizer step.

    What the hooks receive:

    - ``policy``: the :class:`sb3_qtopt.qtopt.policies.QtOptPolicy`, whose ``critic`` and ``critic_target``
      are SB3 ``ContinuousCritic`` s; helpers :func:`sb3_qtopt.qtopt.policies.critic_q_values` and
      :func:`sb3_qtopt.qtopt.policies.critic_features` evaluate them on *preprocessed* observations,
      and ``policy.cem_select`` runs the CEM search (e.g. for a CQL-style penalty);
    - ``replay_data``: the SB3 ``ReplayBufferSamples`` of the gradient step (actions scaled to [-1, 1]);
    - ``obs``: ``replay_data.observations`` after SB3's ``preprocess_obs`` (uint8 images / 255), a
      tensor or a dict of tensors;
    - ``current_q``: the online Q-values ``Q_i(s, a)`` of the batch before the update (detached).

    Subclasses are instantiated with ``critic_regularizer_kwargs`` when given as a class, so their
    constructor arguments should be plain values. ``setup(policy)`` is called once when the model is
    built (e.g. to validate the observation space).
    """

    def setup(self, policy: "QtOptPolicy") -> None:
        """
        Check the policy / spaces once when the model is built (default: nothing).

        :param policy: The QtOpt policy
        """

    def prepare(
        self,
        policy: "QtOptPolicy",
        replay_data: ReplayBufferSamples,
        obs: PyTorchObs,
        current_q: tuple[th.Tensor, ...],
    ) -> Any:
        """
        Work that needs the critics before the TD update (default: nothing).

        :param policy: The QtOpt policy
        :param replay_data: The sampled batch
        :param obs: The preprocessed observations of the batch
        :param current_q: Detached ``Q_i(s, a)`` of the online critics before the update, one ``(batch, 1)`` each
        :return: anything, handed to :meth:`loss` as ``prepared``
        """
        return None

    def loss(
        self,
        policy: "QtOptPolicy",
        replay_data: ReplayBufferSamples,
        obs: PyTorchObs,
        prepared: Any,
    ) -> tuple[th.Tensor | None, dict[str, float]]:
        """
        The regularization loss, minimized in its own optimizer step after the TD step.

        :param policy: The QtOpt policy
        :param replay_data: The sampled batch
        :param obs: The preprocessed observations of the batch
        :param prepared: What :meth:`prepare` returned
        :return: the scalar loss (or None to skip the step) and values to log
        """
        raise NotImplementedError


def _perturbable_keys(observation_space: spaces.Space) -> list[str] | None:
    """None for a plain Box observation, else the keys of the Box entries of a Dict space."""
    if isinstance(observation_space, spaces.Dict):
        return [key for key, space in observation_space.spaces.items() if isinstance(space, spaces.Box)]
    if isinstance(observation_space, spaces.Box):
        return None
    raise ValueError(f"CAT perturbs Box observations (or Box entries of a Dict), got {observation_space}")


def _reference_size(shape: Any) -> int | None:
    """Number of elements of ``epsilon_reference_shape`` (a shape or a count), or None; ValueError if invalid."""
    if shape is None:
        return None
    dims = [shape] if isinstance(shape, numbers.Integral) else shape
    if (
        isinstance(shape, (str, bytes))
        or not isinstance(dims, Sequence)
        or not dims
        or not all(_is_number(d, numbers.Integral) and int(d) > 0 for d in dims)
    ):
        raise ValueError(f"epsilon_reference_shape must be None, a positive int or a shape of positive ints, got {shape!r}")
    return math.prod(int(d) for d in dims)


def _is_number(value: Any, kind: type = numbers.Real) -> bool:
    """A Python or numpy number of ``kind`` (``numbers.Real`` or ``numbers.Integral``), but not a bool."""
    return isinstance(value, kind) and not isinstance(value, bool)


def _rows(obs: PyTorchObs, rows: slice) -> PyTorchObs:
    """Rows ``rows`` of an observation batch (every entry of a dict)."""
    if isinstance(obs, dict):
        return {key: value[rows] for key, value in obs.items()}
    return obs[rows]


class CAT(CriticRegularizer):
    """
    Conservative adversarial training (Osa & Aizawa 2022, Section IV-A, eqs. 17-21, variants eqs. 27-28).

    Per critic ``i`` and per sample, with ``u`` a random unit vector (one per sample, shared by the critics
    as in eq. 19) and ``d = xi * u``:

    - ``adversary="max_q"`` (eqs. 17-19): ``g_i = grad_d Q_i(s + d, a)``;
      ``adversary="smooth"`` (eq. 27): ``g_i = grad_d (Q_i(s + d, a) - Q_i(s, a))^2``;
    - ``d_i = epsilon * g_i / ||g_i||_2`` (eq. 18), the norm taken per sample over all perturbed inputs;
    - ``virtual_target="conservative"`` (eq. 20): ``y_reg = min_i Q'_i(s + d_i, a)``;
      ``virtual_target="smooth"`` (eq. 28): ``y_reg = min_i Q'_i(s, a)``; detached;
    - loss (eq. 21): ``sum_i mean_batch (Q_i(s + d_i, a) - y_reg)^2``.

    The perturbation acts on the preprocessed observation (after ``preprocess_obs``: images in [0, 1]);
    for Dict observations on every Box entry (one-hot encoded discrete entries are left alone).
    The gradients ``g_i`` come from the online critics before the TD update (Algorithm 1 generates the
    adversarial samples before updating the critics).

    Where the paper is ambiguous: the text of Section IV-A says the virtual target uses "the minimum of
    the two target critics" while eq. 20 writes the online weights ``w_i``; the default follows the text
    (``virtual_target_critic="target"``), ``"online"`` is the other reading.
    With ``adversary="smooth"``, ``Q_i(s + xi u) - Q_i(s)`` can round to exactly 0 in float32 for
    ``xi=1e-6``; for those samples its first-order value ``xi * grad Q_i . u`` gives the sign. If a
    gradient is exactly zero, ``u`` is used as direction so that ``||d_i|| = epsilon`` always.

    :param epsilon: Norm of the perturbation (the paper's ``epsilon``); must be finite and >= 0
    :param xi: Finite-difference scale of the random start ``d = xi * u`` (paper: 1e-6); must be finite and > 0
    :param adversary: ``"max_q"`` (eq. 17-19) or ``"smooth"`` (eq. 27)
    :param virtual_target: ``"conservative"`` (eq. 20) or ``"smooth"`` (eq. 28)
    :param virtual_target_critic: ``"target"`` (default) or ``"online"`` critics for ``y_reg``
    :param log_q_change: Log ``train/cat_q_change``, the mean of ``Q_i(s + d_i, a) - Q_i(s, a)`` with the
        critics of the regularizer step; costs one extra no-grad forward of the batch
    :param epsilon_reference_shape: ``None`` (default): ``epsilon`` is the norm of the perturbation. A shape
        (e.g. ``(1, 65, 84)``) or a number of elements: ``epsilon`` is the norm for an observation of that
        size, and the norm used is ``epsilon * sqrt(n / n_ref)``, with ``n`` the number of perturbed elements
        of the policy's observation (all Box entries of a Dict) and ``n_ref`` that of the reference. This keeps
        the root-mean-square perturbation per element (per pixel) at ``epsilon / sqrt(n_ref)`` whatever the
        image size: ``epsilon=1.0`` set for 1x65x84 images becomes 0.539 on 1x36x44 ones, instead of a 1.86x
        larger perturbation per pixel (issue #10, item 4). See :attr:`effective_epsilon`.
    """

    def __init__(
        self,
        epsilon: float = 0.01,
        xi: float = 1e-6,
        adversary: str = "max_q",
        virtual_target: str = "conservative",
        virtual_target_critic: str = "target",
        log_q_change: bool = True,
        epsilon_reference_shape: int | Sequence[int] | None = None,
    ):
        # Finite: an infinite norm makes every perturbed observation, and so the critics' weights, NaN
        if not _is_number(epsilon) or not 0 <= epsilon < math.inf:
            raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon!r}")
        if not _is_number(xi) or not 0 < xi < math.inf:
            raise ValueError(f"xi must be a finite number > 0, got {xi!r}")
        if adversary not in ADVERSARIES:
            raise ValueError(f"adversary must be one of {ADVERSARIES}, got {adversary!r}")
        if virtual_target not in VIRTUAL_TARGETS:
            raise ValueError(f"virtual_target must be one of {VIRTUAL_TARGETS}, got {virtual_target!r}")
        if virtual_target_critic not in VIRTUAL_TARGET_CRITICS:
            raise ValueError(f"virtual_target_critic must be one of {VIRTUAL_TARGET_CRITICS}, got {virtual_target_critic!r}")
        if not isinstance(log_q_change, (bool, np.bool_)):
            raise ValueError(f"log_q_change must be True or False, got {log_q_change!r}")
        self.epsilon = float(epsilon)
        self.xi = float(xi)
        self.adversary = adversary
        self.virtual_target = virtual_target
        self.virtual_target_critic = virtual_target_critic
        self.log_q_change = bool(log_q_change)
        self._keys: list[str] | None = None
        self.epsilon_reference_shape = epsilon_reference_shape
        self._reference_size = _reference_size(epsilon_reference_shape)
        self._epsilon_scale = 1.0  # sqrt(n / n_ref), set by setup()

    def setup(self, policy: "QtOptPolicy") -> None:
        self._keys = _perturbable_keys(policy.observation_space)
        if self._keys is not None and not self._keys:
            raise ValueError("CAT needs at least one Box entry in the Dict observation space to perturb")
        if self._reference_size is not None:
            space = policy.observation_space
            spaces_ = [space] if self._keys is None else [space[key] for key in self._keys]  # type: ignore[index]
            n_elements = sum(math.prod(s.shape or ()) for s in spaces_)
            self._epsilon_scale = math.sqrt(n_elements / self._reference_size)

    @property
    def effective_epsilon(self) -> float:
        """The norm of the perturbations: ``epsilon``, times ``sqrt(n / n_ref)`` with ``epsilon_reference_shape``."""
        return self.epsilon if self._reference_size is None else self.epsilon * self._epsilon_scale

    # --- helpers on "perturbable parts" of an observation: a list of tensors -----------------------
    def _parts(self, obs: PyTorchObs) -> list[th.Tensor]:
        if self._keys is None:
            assert isinstance(obs, th.Tensor)
            return [obs]
        assert isinstance(obs, dict)
        return [obs[key] for key in self._keys]

    def _with_parts(self, obs: PyTorchObs, parts: list[th.Tensor]) -> PyTorchObs:
        if self._keys is None:
            return parts[0]
        assert isinstance(obs, dict)
        return {**obs, **dict(zip(self._keys, parts, strict=True))}

    @staticmethod
    def _per_sample_dot(a: list[th.Tensor], b: list[th.Tensor]) -> th.Tensor:
        return sum((x * y).flatten(1).sum(dim=1) for x, y in zip(a, b, strict=True))  # type: ignore[return-value]

    @staticmethod
    def _scale(parts: list[th.Tensor], factor: th.Tensor) -> list[th.Tensor]:
        return [p * factor.view(-1, *([1] * (p.dim() - 1))) for p in parts]

    def _unit(self, parts: list[th.Tensor], fallback: list[th.Tensor] | None = None) -> list[th.Tensor]:
        """Normalize per sample over all parts; rows with zero norm take ``fallback`` (already unit)."""
        norm = self._per_sample_dot(parts, parts).sqrt()
        zero = norm == 0
        unit = self._scale(parts, 1.0 / th.where(zero, th.ones_like(norm), norm))
        if fallback is not None and bool(zero.any()):
            mask = zero
            unit = [th.where(mask.view(-1, *([1] * (u.dim() - 1))), f, u) for u, f in zip(unit, fallback, strict=True)]
        return unit

    def perturbations(
        self, policy: "QtOptPolicy", obs: PyTorchObs, actions: th.Tensor, current_q: tuple[th.Tensor, ...] | None = None
    ) -> list[list[th.Tensor]]:
        """
        The adversarial perturbations ``d_i`` (eq. 18), one list of tensors (one per perturbed input) per critic.

        :param policy: The QtOpt policy (its online critic is used)
        :param obs: Preprocessed observations
        :param actions: Actions of the batch, scaled to [-1, 1]
        :param current_q: ``Q_i(s, a)`` of the online critics (only needed by ``adversary="smooth"``;
            computed if not given)
        :return: ``d[i]`` is the perturbation for critic ``i``; each has per-sample norm :attr:`effective_epsilon`
        """
        critic = policy.critic
        parts = [p.detach() for p in self._parts(obs)]
        u = self._unit([th.randn_like(p) for p in parts])
        d = [(self.xi * v).requires_grad_(True) for v in u]
        with th.enable_grad():
            # Only gradients with respect to d are taken from this graph: single-channel image
            # convolutions may use the faster input-gradient path (same values up to rounding)
            with FoldInputGradConv2d():
                q_adv = critic_q_values(
                    critic, self._with_parts(obs, [p + di for p, di in zip(parts, d, strict=True)]), actions
                )
            if self.adversary == "smooth" and current_q is None:
                with th.no_grad():
                    current_q = critic_q_values(critic, obs, actions)
            result = []
            for i, q_i in enumerate(q_adv):
                grads = list(th.autograd.grad(q_i.sum(), d, retain_graph=i < len(q_adv) - 1))
                if self.adversary == "smooth":
                    assert current_q is not None
                    # grad of (Q(s+d) - Q(s))^2 = 2 (Q(s+d) - Q(s)) grad Q(s+d); the positive factor 2
                    # (and the batch mean) vanish in the normalization, the sign matters
                    diff = (q_i.detach() - current_q[i].detach()).view(-1)
                    first_order = self.xi * self._per_sample_dot(grads, u)
                    grads = self._scale(grads, th.where(diff != 0, diff, first_order))
                result.append([self.effective_epsilon * g for g in self._unit(grads, fallback=u)])
        return result

    def prepare(
        self,
        policy: "QtOptPolicy",
        replay_data: ReplayBufferSamples,
        obs: PyTorchObs,
        current_q: tuple[th.Tensor, ...],
    ) -> list[list[th.Tensor]]:
        return self.perturbations(policy, obs, replay_data.actions, current_q)

    def loss(
        self,
        policy: "QtOptPolicy",
        replay_data: ReplayBufferSamples,
        obs: PyTorchObs,
        prepared: list[list[th.Tensor]],
    ) -> tuple[th.Tensor, dict[str, float]]:
        critic = policy.critic
        actions = replay_data.actions
        n_critics, batch = len(prepared), actions.shape[0]
        # All perturbed copies in one batch: rows [k * batch, (k + 1) * batch) hold s + d_k
        stacked_obs = self.stack_perturbed(obs, prepared)
        stacked_actions = actions.repeat(n_critics, 1)

        y_reg = self.virtual_target_values(policy, obs, actions, stacked_obs, stacked_actions, n_critics)
        q_adv = self._own_block_q(critic, stacked_obs, stacked_actions, n_critics, batch)  # (n_critics, batch)
        # eq. 21, summed over the critics
        loss = ((q_adv - y_reg.unsqueeze(0)) ** 2).mean(dim=1).sum()
        logs = {"cat_virtual_target": y_reg.mean().item()}
        if self.log_q_change:
            with th.no_grad():
                q_clean = th.cat(critic_q_values(critic, obs, actions), dim=1).T
            logs["cat_q_change"] = (q_adv.detach() - q_clean).mean().item()
        return loss, logs

    def virtual_target_values(
        self,
        policy: "QtOptPolicy",
        obs: PyTorchObs,
        actions: th.Tensor,
        stacked_obs: PyTorchObs,
        stacked_actions: th.Tensor,
        n_critics: int,
    ) -> th.Tensor:
        """
        The detached virtual target ``y_reg`` of eq. (20) or eq. (28), shape ``(batch,)``.

        :param policy: The QtOpt policy
        :param obs: Preprocessed clean observations
        :param actions: Actions of the batch
        :param stacked_obs: The perturbed observations ``s + d_k`` stacked along the batch dimension, block k for critic k
        :param stacked_actions: ``actions`` repeated ``n_critics`` times
        :param n_critics: Number of critics (blocks)
        :return: ``y_reg``
        """
        vt_critic = policy.critic_target if self.virtual_target_critic == "target" else policy.critic
        with th.no_grad():
            if self.virtual_target == "conservative":
                # eq. 20: y_reg = min_i Q_i(s + d_i, a), critic i at its own perturbation
                q_vt = self._own_block_q(vt_critic, stacked_obs, stacked_actions, n_critics, actions.shape[0])
            else:
                # eq. 28: y_reg = min_i Q_i(s, a)
                q_vt = th.cat(critic_q_values(vt_critic, obs, actions), dim=1).T
            return q_vt.min(dim=0).values

    def stack_perturbed(self, obs: PyTorchObs, perturbations: list[list[th.Tensor]]) -> PyTorchObs:
        """
        ``s + d_k`` for every critic k, stacked along the batch dimension (block k for critic k).

        :param obs: Preprocessed observations
        :param perturbations: What :meth:`perturbations` returned
        :return: the stacked perturbed observations
        """
        n_critics = len(perturbations)
        parts = [p.detach() for p in self._parts(obs)]
        stacked_parts = [th.cat([p + d_k[j] for d_k in perturbations]) for j, p in enumerate(parts)]
        base = (
            {key: value.repeat(n_critics, *([1] * (value.dim() - 1))) for key, value in obs.items()}
            if isinstance(obs, dict)
            else obs
        )
        return self._with_parts(base, stacked_parts)

    @staticmethod
    def _own_block_q(
        critic: Any, stacked_obs: PyTorchObs, stacked_actions: th.Tensor, n_critics: int, batch: int
    ) -> th.Tensor:
        """Q_k on rows block k only (one features pass for all blocks): shape (n_critics, batch)."""
        if isinstance(critic, SeparateFeaturesCritic):
            # One extractor per critic: extractor k only sees block k
            blocks = [slice(k * batch, (k + 1) * batch) for k in range(n_critics)]
            extractors = critic.features_extractors
            return th.stack(
                [
                    critic.q_networks[k](th.cat([extractors[k](_rows(stacked_obs, rows)), stacked_actions[rows]], dim=1)).view(
                        batch
                    )
                    for k, rows in enumerate(blocks)
                ]
            )
        features = critic_features(critic, stacked_obs)
        q_input = th.cat([features, stacked_actions], dim=1)
        return th.stack([critic.q_networks[k](q_input[k * batch : (k + 1) * batch]).view(batch) for k in range(n_critics)])


REGULARIZERS: dict[str, type[CriticRegularizer]] = {"cat": CAT}
