"""QtOpt: Q-learning with CEM action search, twin critics, maxmin action selection and a critic regularizer hook."""

import contextvars
import inspect
import io
import pathlib
from typing import Any, ClassVar, TypeVar, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.her.her_replay_buffer import HerReplayBuffer
from torch.nn import functional as F
from torch.profiler import record_function

from sb3_qtopt.common.cem import CEMSettings
from sb3_qtopt.common.checks import check_fraction, check_int, check_learning_rate, check_name, unknown_names
from sb3_qtopt.qtopt.legacy import LEGACY_POLICY_ARGS, legacy_policy_kwargs, warn_legacy
from sb3_qtopt.qtopt.policies import (
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    QtOptPolicy,
    check_action_selection,
    critic_features,
    critic_q_values,
    preprocess_critic_obs,
    split_head_q_values,
)
from sb3_qtopt.qtopt.regularizers import REGULARIZERS, CriticRegularizer

SelfQtOpt = TypeVar("SelfQtOpt", bound="QtOpt")
#: Stands in for the replay buffer while OffPolicyAlgorithm._setup_model runs (see QtOpt._setup_model)
_NOT_YET_ALLOCATED = cast(ReplayBuffer, object())
#: Set while QtOpt.load builds the model: its replay buffer then waits for the first learn()
_LOADING: contextvars.ContextVar[bool] = contextvars.ContextVar("qtopt_loading", default=False)

TARGET_POLICIES = ("target", "online")


def _check_arguments(
    learning_rate: Any,
    target_policy: Any,
    target_update_interval: Any,
    batch_size: Any,
    buffer_size: Any,
    learning_starts: Any,
    tau: Any,
    gamma: Any,
    exploration_fraction: Any,
    exploration_initial_eps: Any,
    exploration_final_eps: Any,
) -> None:
    """Raise a ``ValueError`` naming the bad argument: the checks of ``QtOpt.__init__`` and of ``load(**kwargs)``."""
    check_learning_rate(learning_rate)
    if target_policy not in TARGET_POLICIES:
        raise ValueError(f"target_policy must be one of {TARGET_POLICIES}, got {target_policy!r}")
    check_int("target_update_interval", target_update_interval, 1)
    check_int("batch_size", batch_size, 1)
    check_int("buffer_size", buffer_size, 1)
    check_int("learning_starts", learning_starts, 0)
    check_fraction("tau", tau)
    check_fraction("gamma", gamma)
    check_fraction("exploration_fraction", exploration_fraction)
    check_fraction("exploration_initial_eps", exploration_initial_eps)
    check_fraction("exploration_final_eps", exploration_final_eps)


#: The arguments :func:`_check_arguments` checks, by name (QtOpt keeps each as the attribute of that name)
_CHECKED_ARGS = tuple(inspect.signature(_check_arguments).parameters)


def _check_policy_settings(policy_kwargs: dict[str, Any]) -> None:
    """
    The policy's checks of its ``cem`` and ``action_selection``, before the env is wrapped and the model built.

    The policy checks them again when it is built (once per construction). ``policy_kwargs`` stay as the
    caller gave them: SB3's ``load(path, policy_kwargs=...)`` refuses keyword arguments that differ from the
    saved ones, so the saved ``cem`` must be the caller's dict, not the settings completed with defaults.

    :param policy_kwargs: The policy keyword arguments (not modified)
    """
    check_action_selection(policy_kwargs.get("action_selection", "maxmin"))
    if "cem" in policy_kwargs:
        CEMSettings.from_value(policy_kwargs["cem"])


def _check_regularizer_kwargs(regularizer_class: type, kwargs: dict[str, Any]) -> None:
    """Raise a ``ValueError`` listing the valid names if ``kwargs`` has a name the constructor does not take."""
    try:
        parameters = inspect.signature(regularizer_class).parameters.values()
    except (TypeError, ValueError):  # no signature to read: the constructor itself decides
        return
    if any(param.kind is inspect.Parameter.VAR_KEYWORD for param in parameters):
        return
    keyword_kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    valid = [param.name for param in parameters if param.kind in keyword_kinds]
    unknown = unknown_names(kwargs, valid)
    if unknown:
        name = regularizer_class.__name__
        raise ValueError(f"critic_regularizer_kwargs: {name} has no argument {', '.join(unknown)}; valid names: {valid}")


def _saved_policy_class(path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None) -> Any:
    """The policy class stored in an SB3 zip file, or None if it cannot be read."""
    try:
        data, _, _ = load_from_zip_file(path, custom_objects=custom_objects, device="cpu")
    except Exception:
        return None
    return None if data is None else data.get("policy_class")


def _saved_by(policy_class: type) -> str:
    """Which algorithm a policy class belongs to, e.g. "TD3" for ``stable_baselines3.td3.policies.TD3Policy``."""
    parts = policy_class.__module__.split(".")
    name = f"{policy_class.__module__}.{policy_class.__qualname__}"
    from_sb3 = len(parts) == 3 and parts[0] in ("stable_baselines3", "sb3_contrib") and parts[2] == "policies"
    if from_sb3 and parts[1] != "common":
        return f"{parts[1].upper()} (its policy class is {name})"
    return f"the algorithm whose policy class is {name}"


class QtOpt(OffPolicyAlgorithm):
    """
    QT-Opt (Kalashnikov et al. 2018) with the maxmin action selection and conservative adversarial
    training (CAT) of Osa & Aizawa, "Deep Reinforcement Learning With Adversarial Training for Automated
    Excavation Using Depth Images", IEEE Access 2022 (Algorithm 1).

    There is no actor: actions maximize the critics by the cross-entropy method (CEM). Twin SB3
    ``ContinuousCritic`` s (built from the same ``policy_kwargs`` as TD3/SAC) are trained on the TD target of
    eq. (24) (``action_selection="maxmin"``) or eqs. (3)-(4) (``"single"``), followed by a soft target update
    and, as a separate optimizer step, a regularizer loss (CAT, eq. 21, by default).

    :param policy: The policy model to use (MlpPolicy, CnnPolicy, MultiInputPolicy, or a QtOptPolicy subclass)
    :param env: The environment to learn from (if registered in Gym, can be str); Box action space only
    :param learning_rate: Learning rate for Adam, it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: Size of the replay buffer (a model given by :meth:`load` allocates it at its first
        ``learn()`` unless :meth:`load_replay_buffer` gives it one, so that a model loaded to act allocates none)
    :param learning_starts: How many steps of the model to collect transitions for before learning starts
        (actions are uniformly random until then)
    :param batch_size: Minibatch size for each gradient update
    :param tau: The soft update coefficient ("Polyak update", between 0 and 1)
    :param gamma: The discount factor
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment during the rollout,
        ``0`` to do none (SB3's "no training"; not checked, like ``train_freq`` and ``n_steps``).
    :param replay_buffer_class: Replay buffer class to use (for instance ``HerReplayBuffer``).
        If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer at a cost of more complexity.
    :param n_steps: When n_step > 1, uses n-step return (with the NStepReplayBuffer) when updating the Q-value network.
    :param target_policy: Which critics CEM maximizes in the TD target: ``"target"`` (default, as QT-Opt and TD3:
        everything in the target uses the target critics) or ``"online"`` (double-Q style: the online critics
        pick ``a'``, the target critics evaluate it; costs one more features pass of the next observations)
    :param critic_regularizer: ``"cat"`` (default), ``None`` (plain QT-Opt TD learning), a
        :class:`sb3_qtopt.qtopt.regularizers.CriticRegularizer` subclass (instantiated with
        ``critic_regularizer_kwargs``), or an instance
    :param critic_regularizer_kwargs: Keyword arguments of the regularizer; for ``"cat"``: ``epsilon``, ``xi``,
        ``adversary`` (``"max_q"`` | ``"smooth"``), ``virtual_target`` (``"conservative"`` | ``"smooth"``),
        ``virtual_target_critic`` (``"target"`` | ``"online"``), ``log_q_change``, ``epsilon_reference_shape``
        (``None``: ``epsilon`` is the perturbation norm as given; a shape such as ``(1, 65, 84)`` or a number of
        elements: ``epsilon`` is the norm for an observation of that size, scaled by ``sqrt(n / n_ref)`` to this
        policy's observation; see :class:`sb3_qtopt.qtopt.regularizers.CAT`)
    :param target_update_interval: Soft-update the target critics every ``target_update_interval`` gradient steps
        (1: every step, as in the paper)
    :param exploration_fraction: Fraction of the entire training period over which epsilon is reduced
    :param exploration_initial_eps: Initial probability of a uniformly random action (epsilon-greedy)
    :param exploration_final_eps: Final probability of a uniformly random action
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: The log location for tensorboard (if None, no logging)
    :param policy_kwargs: Additional arguments to be passed to the policy on creation (``net_arch``,
        ``activation_fn``, ``features_extractor_class``, ``features_extractor_kwargs``, ``n_critics``,
        ``cem`` (the CEM settings: a :class:`~sb3_qtopt.common.cem.CEMSettings` or a dict of its fields, such as
        ``{"samples": 64, "elites": 5, "iterations": 2, "output": "best"}``), ``action_selection`` (``"maxmin"``:
        ``argmax_a min_i Q_i`` (eq. 22) for acting and the target of eq. (24); ``"single"``: ``argmax_a Q_1``
        (eq. 4) and eq. (3)), ``separate_critic_networks`` (one features extractor per critic), ...: see
        :class:`~sb3_qtopt.qtopt.policies.QtOptPolicy`; ``net_arch`` is a list of critic layers or a TD3-style dict
        whose ``"qf"`` entry is used)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages (such as device or wrappers used), 2 for
        debug messages
    :param seed: Seed for the pseudo random generators (the CEM samples of exploration and of the TD target come
        from torch's global RNG, seeded by it; ``predict(deterministic=True)`` uses fixed samples, see
        :meth:`sb3_qtopt.qtopt.policies.QtOptPolicy.cem_select`)
    :param device: Device (cpu, cuda, ...) on which the code should be run.
        Setting it to auto, the code will be run on the GPU if possible.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    :param legacy_kwargs: The deprecated arguments ``cem_samples``, ``cem_elites``, ``cem_iterations``,
        ``cem_output``, ``cem_dtype`` and ``action_selection`` (moved into ``policy_kwargs``; a ``FutureWarning``)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: QtOptPolicy
    critic: ContinuousCritic
    critic_target: ContinuousCritic
    regularizer: CriticRegularizer | None
    exploration_schedule: Schedule

    def __init__(
        self,
        policy: str | type[QtOptPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_policy: str = "target",
        critic_regularizer: str | type[CriticRegularizer] | CriticRegularizer | None = "cat",
        critic_regularizer_kwargs: dict[str, Any] | None = None,
        target_update_interval: int = 1,
        exploration_fraction: float = 0.1,
        exploration_initial_eps: float = 1.0,
        exploration_final_eps: float = 0.05,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **legacy_kwargs: Any,
    ) -> None:
        unknown = [name for name in legacy_kwargs if name not in LEGACY_POLICY_ARGS]
        if unknown:  # Python's own error for an unknown keyword
            raise TypeError(f"QtOpt.__init__() got an unexpected keyword argument {unknown[0]!r}")
        warn_legacy(legacy_kwargs)
        if policy_kwargs is not None and not isinstance(policy_kwargs, dict):
            raise ValueError(f"policy_kwargs must be a dict or None, got {policy_kwargs!r}")
        policy_kwargs = legacy_policy_kwargs(policy_kwargs or {}, legacy_kwargs)
        # Validate everything that does not need the env first, so errors come early and name the argument
        # (the policy's own settings too: the CEM settings and action_selection)
        _check_policy_settings(policy_kwargs)
        _check_arguments(
            learning_rate=learning_rate,
            target_policy=target_policy,
            target_update_interval=target_update_interval,
            batch_size=batch_size,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            tau=tau,
            gamma=gamma,
            exploration_fraction=exploration_fraction,
            exploration_initial_eps=exploration_initial_eps,
            exploration_final_eps=exploration_final_eps,
        )
        if critic_regularizer_kwargs is not None and not isinstance(critic_regularizer_kwargs, dict):
            raise ValueError(f"critic_regularizer_kwargs must be a dict or None, got {critic_regularizer_kwargs!r}")
        # Build the regularizer now: its own ValueErrors (e.g. epsilon < 0) surface at construction
        self.critic_regularizer = critic_regularizer
        self.critic_regularizer_kwargs = critic_regularizer_kwargs or {}
        self.regularizer = self._make_regularizer()

        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=None,  # exploration is epsilon-greedy
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            supported_action_spaces=None,  # checked with a ValueError in _wrap_env
            support_multi_env=True,
        )

        self.target_policy = target_policy
        self.target_update_interval = target_update_interval
        self.exploration_initial_eps = exploration_initial_eps
        self.exploration_final_eps = exploration_final_eps
        self.exploration_fraction = exploration_fraction
        # "epsilon" of the epsilon-greedy exploration, updated in _on_step()
        self.exploration_rate = 0.0

        if _init_setup_model:
            self._setup_model()

    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        # SB3's says "Policy CNNPolicy unknown": name the valid aliases and the closest one
        check_name("policy", policy_name, list(self.policy_aliases))
        return super()._get_policy_from_name(policy_name)

    @classmethod
    def _wrap_env(cls, env: GymEnv, verbose: int = 0, monitor_wrapper: bool = True) -> VecEnv:  # type: ignore[override]
        # SB3 wraps every env given to __init__, set_env and load here (as self._wrap_env and cls._wrap_env):
        # the action space is checked before BaseAlgorithm's AssertionError on infinite bounds, so that a bad
        # space is always a ValueError
        wrapped = super()._wrap_env(env, verbose, monitor_wrapper)
        try:
            cls._check_action_space(wrapped.action_space)
        except ValueError:
            wrapped.close()
            raise
        return wrapped

    @staticmethod
    def _check_action_space(action_space: spaces.Space) -> None:
        if not isinstance(action_space, spaces.Box):
            raise ValueError(f"QtOpt needs a Box action space (continuous actions), got {action_space}")
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise ValueError(f"QtOpt needs finite action bounds for the CEM search, got {action_space}")
        if len(action_space.shape) != 1:
            raise ValueError(f"QtOpt needs a 1-D Box action space, got shape {action_space.shape}")
        # SB3 scales actions by 1 / (high - low): a dimension of zero width would make them NaN
        flat = np.flatnonzero(action_space.high <= action_space.low)
        if flat.size:
            raise ValueError(
                f"QtOpt needs low < high in every action dimension, got low == high in dimension(s) {flat.tolist()} "
                f"of {action_space}"
            )

    def _make_regularizer(self) -> CriticRegularizer | None:
        spec, kwargs = self.critic_regularizer, self.critic_regularizer_kwargs
        if spec is None:
            if kwargs:
                raise ValueError(f"critic_regularizer_kwargs {kwargs!r} given but critic_regularizer is None")
            return None
        if isinstance(spec, str):
            if spec.lower() not in REGULARIZERS:
                raise ValueError(
                    f"critic_regularizer must be one of {sorted(REGULARIZERS)}, None, a class or an instance; got {spec!r}"
                )
            _check_regularizer_kwargs(REGULARIZERS[spec.lower()], kwargs)
            return REGULARIZERS[spec.lower()](**kwargs)
        if isinstance(spec, type) and issubclass(spec, CriticRegularizer):
            _check_regularizer_kwargs(spec, kwargs)
            return spec(**kwargs)
        if isinstance(spec, CriticRegularizer):
            if kwargs:
                raise ValueError("critic_regularizer_kwargs cannot be used with a regularizer instance")
            return spec
        raise ValueError(f"critic_regularizer must be 'cat', None, a CriticRegularizer class or instance; got {spec!r}")

    def _setup_model(self) -> None:
        # Files saved before the CEM settings moved into policy_kwargs hold them as attributes (and a copy in
        # policy_kwargs), as do load(path, cem_samples=...)'s kwargs: moved to their place, not saved again.
        # A new dict, so the caller's is left alone.
        legacy = {name: self.__dict__.pop(name) for name in LEGACY_POLICY_ARGS if name in self.__dict__}
        self.policy_kwargs = legacy_policy_kwargs(self.policy_kwargs, legacy)
        # load() sets the attributes without __init__'s checks: checked here too, so that
        # load(path, target_policy="bogus") or the Zoo's `-i model.zip -params ...` fail as __init__ does.
        # (The policy's settings, ``cem`` and ``action_selection``, are the policy's to check when it is built
        # below: __init__ has checked those it was given, and a loaded model builds its policy before anything
        # large, its replay buffer waiting for the first learn().)
        _check_arguments(**{name: getattr(self, name) for name in _CHECKED_ARGS})
        # A loaded model's replay buffer is allocated at its first learn() (_setup_learn), not here: a model
        # loaded to act (rl_zoo3.enjoy and record_video pass buffer_size=1 only for their own list of
        # algorithms, which has no qtopt) then builds no buffer of its training size. A new model gets its
        # buffer now, as in SB3 (it may be filled before learn()). OffPolicyAlgorithm._setup_model builds one
        # only where there is none, so a placeholder stands in for it meanwhile.
        deferred = _LOADING.get() and self.replay_buffer is None
        if deferred:
            self.replay_buffer = _NOT_YET_ALLOCATED
        super()._setup_model()
        if deferred:
            self.replay_buffer = None
        if isinstance(self.policy_kwargs.get("cem"), CEMSettings):  # saved as the zip's JSON, not as a pickle
            self.policy_kwargs["cem"] = self.policy_kwargs["cem"].to_dict()
        self._create_aliases()
        # Running stats (batch norm) are hard-copied, see SB3 GH issue #996
        self.critic_batch_norm_stats = get_parameters_by_name(self.critic, ["running_"])
        self.critic_batch_norm_stats_target = get_parameters_by_name(self.critic_target, ["running_"])
        self.exploration_schedule = LinearSchedule(
            self.exploration_initial_eps, self.exploration_final_eps, self.exploration_fraction
        )
        # (Re)build from the spec: after load() the spec comes from the saved file
        self.regularizer = self._make_regularizer()
        if self.regularizer is not None:
            self.regularizer.setup(self.policy)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        if self.replay_buffer is None:  # the first learn() of a loaded model without load_replay_buffer()
            self.replay_buffer = self._make_replay_buffer()
        return super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)

    def _make_replay_buffer(self) -> ReplayBuffer:
        """
        The replay buffer, as ``OffPolicyAlgorithm._setup_model`` builds it, at the first ``learn()``.

        A copy of SB3's code, as small as it can be: SB3 builds the buffer inline in
        ``OffPolicyAlgorithm._setup_model`` (the ``if self.replay_buffer is None:`` block, lines 201-216 of
        stable_baselines3/common/off_policy_algorithm.py in SB3 2.9), which also builds the policy, and has no
        method or argument that builds only the buffer (``load_replay_buffer`` reads a saved one). The choice of
        ``replay_buffer_class`` (and the n-step kwargs) is left to SB3's ``_setup_model``, which ran at load.
        """
        assert self.replay_buffer_class is not None  # set by OffPolicyAlgorithm._setup_model
        replay_buffer_kwargs = self.replay_buffer_kwargs
        if issubclass(self.replay_buffer_class, HerReplayBuffer):
            assert self.env is not None, "You must pass an environment when using `HerReplayBuffer`"
            # A new dict, as SB3's: the env must not be pickled with the saved kwargs
            replay_buffer_kwargs = {**replay_buffer_kwargs, "env": self.env}
        return self.replay_buffer_class(
            self.buffer_size,
            self.observation_space,
            self.action_space,
            device=self.device,
            n_envs=self.n_envs,
            optimize_memory_usage=self.optimize_memory_usage,
            **replay_buffer_kwargs,
        )

    def _create_aliases(self) -> None:
        self.critic = self.policy.critic
        self.critic_target = self.policy.critic_target

    def _on_step(self) -> None:
        """Update the exploration rate (called in ``collect_rollouts()`` after each environment step)."""
        self.exploration_rate = self.exploration_schedule(self._current_progress_remaining)
        self.logger.record("rollout/exploration_rate", self.exploration_rate)

    def _td_target(self, replay_data: Any, discounts: th.Tensor | float) -> th.Tensor:
        """TD target of eq. (24) (maxmin) or eqs. (3)-(4) (single), shape (batch, 1); call under no_grad."""
        policy = self.policy
        next_obs = preprocess_critic_obs(self.critic_target, replay_data.next_observations)
        target_features = critic_features(self.critic_target, next_obs)
        if self.target_policy == "target":
            next_actions, scores = policy.cem_select(self.critic_target, target_features)
            # eq. (24) (maxmin): the CEM score already is max_a min_i Q'_i(s', a). eq. (3) (single):
            # min_i Q'_i(s', a') with a' = argmax_a Q'_1(s', a) (eq. 4); the score is Q'_1(s', a'), as computed
            # in the search, so only the other target critics are evaluated at a'
            selected = policy.selection_critic_indices()
            others = tuple(i for i in range(policy.n_critics) if i not in selected)
            next_q = scores
            if others:
                q_others = split_head_q_values(self.critic_target, target_features, next_actions.unsqueeze(1), others)
                next_q = th.minimum(scores, q_others.min(dim=0).values.squeeze(1))
        else:
            # The online critic's features only where the CEM reads them (one extractor with separate critic
            # networks and "single"), of the same preprocessed observations (critic and target are built from
            # the same critic_kwargs: same observation space, same normalize_images)
            next_actions, _ = policy.cem_select(self.critic, policy.selection_features(self.critic, next_obs))
            next_q = split_head_q_values(self.critic_target, target_features, next_actions.unsqueeze(1)).min(dim=0).values
            next_q = next_q.squeeze(1)
        return replay_data.rewards + (1 - replay_data.dones) * discounts * next_q.view(-1, 1)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.critic.optimizer])

        critic_losses, reg_losses, q_values, target_qs = [], [], [], []
        reg_logs: dict[str, list[float]] = {}
        for _ in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma

            with th.no_grad(), record_function("qtopt.td_target"):
                target_q = self._td_target(replay_data, discounts)

            obs = preprocess_critic_obs(self.critic, replay_data.observations)
            with record_function("qtopt.td_forward"):
                current_q = critic_q_values(self.critic, obs, replay_data.actions)
            # Algorithm 1: the adversarial samples are generated with the critics before the TD update
            prepared = None
            if self.regularizer is not None:
                with record_function("qtopt.regularizer_prepare"):
                    prepared = self.regularizer.prepare(self.policy, replay_data, obs, tuple(q.detach() for q in current_q))

            # eq. (23), summed over the critics
            critic_loss = sum(F.mse_loss(q, target_q) for q in current_q)
            assert isinstance(critic_loss, th.Tensor)
            with record_function("qtopt.td_update"):
                self.critic.optimizer.zero_grad()
                critic_loss.backward()
                self.critic.optimizer.step()
            critic_losses.append(critic_loss.item())
            q_values.append(current_q[0].mean().item())
            target_qs.append(target_q.mean().item())
            self._n_updates += 1

            if self._n_updates % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)

            if self.regularizer is not None:
                with record_function("qtopt.regularizer_loss"):
                    reg_loss, logs = self.regularizer.loss(self.policy, replay_data, obs, prepared)
                if reg_loss is not None:
                    with record_function("qtopt.regularizer_update"):
                        self.critic.optimizer.zero_grad()
                        reg_loss.backward()
                        self.critic.optimizer.step()
                    reg_losses.append(reg_loss.item())
                for key, value in logs.items():
                    reg_logs.setdefault(key, []).append(value)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/q_value", np.mean(q_values))
        self.logger.record("train/target_q", np.mean(target_qs))
        if reg_losses:
            self.logger.record("train/regularizer_loss", np.mean(reg_losses))
        for key, values in reg_logs.items():
            self.logger.record(f"train/{key}", np.mean(values))

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """
        CEM maximizer of the critics, with epsilon-greedy exploration unless ``deterministic``.

        ``deterministic=True`` returns the same action for the same observation on every call, whatever
        the global RNG state (the CEM then uses fixed common random numbers); otherwise the CEM samples
        come from torch's global RNG.

        With several observations (n_envs > 1), each one is replaced by a uniformly random action
        independently with probability ``exploration_rate``.

        :param observation: the input observation
        :param state: The last states (unused, for recurrent policies)
        :param episode_start: The last masks (unused, for recurrent policies)
        :param deterministic: Whether or not to switch exploration off
        :return: the model's action and the next state (None)
        """
        if deterministic or self.exploration_rate <= 0:
            return self.policy.predict(observation, state, episode_start, deterministic)
        # np.random's global state, as in DQN: seeded by set_random_seed
        if self.policy.is_vectorized_observation(observation):
            first = observation[next(iter(observation))] if isinstance(observation, dict) else observation
            random_mask = np.random.rand(len(first)) < self.exploration_rate  # noqa: NPY002
            if random_mask.all():  # skip the CEM search nobody would use
                return np.stack([self.action_space.sample() for _ in range(len(first))]), state
            action, state = self.policy.predict(observation, state, episode_start, deterministic)
            for idx in np.flatnonzero(random_mask):
                action[idx] = self.action_space.sample()
        elif np.random.rand() < self.exploration_rate:  # noqa: NPY002
            action = np.array(self.action_space.sample())
        else:
            action, state = self.policy.predict(observation, state, episode_start, deterministic)
        return action, state

    def learn(
        self: SelfQtOpt,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "QtOpt",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfQtOpt:
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(
        cls: type[SelfQtOpt],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfQtOpt:
        """
        Load a model saved by :meth:`save` (SB3's ``BaseAlgorithm.load``, same arguments).

        A file saved by another algorithm (TD3, SAC, ...) raises a ``ValueError`` that names the algorithm
        that saved it, read from the file's data (its policy class), instead of the error SB3 gets while
        building the model (``TypeError: TD3Policy.__init__() got an unexpected keyword argument
        'cem_samples'``). The other way round is SB3's: ``TD3.load`` or ``SAC.load`` on a QtOpt file fails
        with ``AttributeError: 'QtOptPolicy' object has no attribute 'actor'``.

        :param path: Path to the file (or a file-like object) to load the model from
        :param env: The new environment to run the loaded model on (None: the saved one, if any)
        :param device: Device on which the code should run
        :param custom_objects: Objects to use instead of the saved ones (as in SB3)
        :param print_system_info: Whether to print the system info of the saved model
        :param force_reset: Force a reset before training (as in SB3)
        :param kwargs: Attributes to change on the model before it is built (as in SB3); the deprecated
            ``cem_samples``, ..., ``action_selection`` (see ``__init__``) set the policy's settings, with a ``FutureWarning``
        :return: the loaded model
        """
        warn_legacy({name: value for name, value in kwargs.items() if name in LEGACY_POLICY_ARGS})
        loading = _LOADING.set(True)
        try:
            return super().load(
                path,
                env=env,
                device=device,
                custom_objects=custom_objects,
                print_system_info=print_system_info,
                force_reset=force_reset,
                **kwargs,
            )
        except Exception as error:
            # Only read the file again when loading failed, so a successful load costs nothing more
            policy_class = _saved_policy_class(path, custom_objects)
            if not isinstance(policy_class, type) or issubclass(policy_class, QtOptPolicy):
                raise
            raise ValueError(
                f"{path} was saved by {_saved_by(policy_class)}, not by QtOpt: load it with that algorithm's load()"
            ) from error
        finally:
            _LOADING.reset(loading)

    def _excluded_save_params(self) -> list[str]:
        # The regularizer is rebuilt from its spec (critic_regularizer + kwargs, which are saved;
        # an instance given as spec is saved by value and must then be picklable)
        return [*super()._excluded_save_params(), "critic", "critic_target", "regularizer"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "critic.optimizer"], []
