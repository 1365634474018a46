"""Batched cross-entropy method (CEM) for maximizing a score function over a box.

This module knows nothing about critics: QtOpt hands it a batched score function
(``min_i Q_i(s, .)`` or ``Q_1(s, .)`` for a batch of states) and the action bounds.
Neither SB3 nor sb3-contrib ships a CEM optimizer, hence this small implementation.
"""

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch as th

from sb3_qtopt.common.checks import check_int, unknown_names

CEM_OUTPUTS = ("best", "mean")
CEM_DTYPES = {"float32": th.float32, "bfloat16": th.bfloat16}


class CEMResult(NamedTuple):
    """
    Result of :func:`cem_maximize`.

    :param actions: The maximizer found for every state, shape ``(n_states, action_dim)``
    :param scores: The score of ``actions``, shape ``(n_states,)``
    """

    actions: th.Tensor
    scores: th.Tensor


def validate_cem_arguments(n_samples: int, n_elites: int, n_iterations: int, output: str, prefix: str = "") -> None:
    """
    Raise a ``ValueError`` naming the bad argument if the CEM settings are inconsistent.

    :param n_samples: Number of candidates sampled per iteration (N)
    :param n_elites: Number of best candidates the sampling distribution is refitted to (M)
    :param n_iterations: Number of CEM iterations
    :param output: ``"best"`` or ``"mean"``
    :param prefix: Prefix of the argument names in the error message (``"cem."`` for :class:`CEMSettings`)
    """
    for name, value in (("samples", n_samples), ("elites", n_elites), ("iterations", n_iterations)):
        # an int or a numpy integer (e.g. from np.arange), not a bool (``cem_samples=True`` is surely a mistake)
        check_int(f"{prefix}{name}" if prefix else f"n_{name}", value, 1)
    if n_elites > n_samples:
        elites_arg, samples_arg = (f"{prefix}elites", f"{prefix}samples") if prefix else ("n_elites", "n_samples")
        raise ValueError(f"{elites_arg} ({n_elites}) must not exceed {samples_arg} ({n_samples})")
    if output not in CEM_OUTPUTS:
        arg = f"{prefix}output" if prefix else "output"
        raise ValueError(f"{arg} must be one of {CEM_OUTPUTS}, got {output!r}")


def cem_maximize(
    score_fn: Callable[[th.Tensor], th.Tensor],
    low: th.Tensor,
    high: th.Tensor,
    n_states: int,
    n_samples: int = 64,
    n_elites: int = 5,
    n_iterations: int = 2,
    output: str = "best",
    init_mean: th.Tensor | None = None,
    init_std: th.Tensor | None = None,
    generator: th.Generator | None = None,
    common_noise: bool = False,
    check_box: bool = True,
    output_score_fn: Callable[[th.Tensor], th.Tensor] | None = None,
    check_settings: bool = True,
) -> CEMResult:
    """
    Maximize ``score_fn`` over the box ``[low, high]`` independently for ``n_states`` states.

    Every iteration draws ``n_samples`` candidates per state from a diagonal Gaussian, clips them
    to the box, scores them in one call of ``score_fn`` and refits mean and standard deviation to the
    ``n_elites`` best candidates. All states and candidates are processed as one tensor; the only Python
    loop is over iterations.

    :param score_fn: Batched score function: candidates of shape ``(n_states, n, action_dim)``
        to scores of shape ``(n_states, n)``; higher is better
    :param low: Lower bounds, shape ``(action_dim,)`` (or broadcastable to ``(n_states, action_dim)``); integer
        bounds are converted to torch's default float dtype
    :param high: Upper bounds, same shape as ``low``, ``>= low``
    :param n_states: Number of independent problems (states) in the batch
    :param n_samples: Number of candidates sampled per iteration (N)
    :param n_elites: Number of best candidates the distribution is refitted to (M)
    :param n_iterations: Number of iterations
    :param output: ``"best"``: the highest-scoring candidate seen over all iterations (Osa & Aizawa,
        Section IV-C); ``"mean"``: the mean of the last elites (standard CEM), whose score costs one
        more call of ``score_fn`` (or ``output_score_fn``) with one candidate per state
    :param init_mean: Initial mean, broadcastable to ``(n_states, action_dim)``; default: box centre
    :param init_std: Initial standard deviation (``>= 0``), same convention; default: half the box width
    :param generator: Optional ``torch.Generator`` for the Gaussian samples (default: torch's global RNG)
    :param common_noise: Draw one set of standard normal samples per iteration and use it for every
        state (common random numbers), so the result for a state does not depend on the other states of
        the batch nor on its position in it
    :param check_box: Check that ``low <= high`` are finite and ``init_std >= 0`` (a ``ValueError`` otherwise).
        ``False`` skips those checks (a few small tensor operations per call, and a host-device sync on a
        GPU) for a caller whose box is fixed and known to be valid: :meth:`QtOptPolicy.cem_select
        <sb3_qtopt.qtopt.policies.QtOptPolicy.cem_select>`, on every step, with the constant [-1, 1]
    :param output_score_fn: Score function of the returned actions (candidates of shape ``(n_states, 1,
        action_dim)``), called once instead of ``score_fn`` for them, e.g. an exact one where ``score_fn`` is a
        low-precision one that only has to decide which candidate wins (``None``: the scores of ``score_fn``)
    :param check_settings: Check ``n_samples``, ``n_elites``, ``n_iterations`` and ``output`` (a ``ValueError``
        naming the bad one). ``False`` for settings validated once beforehand: :meth:`CEMSettings.maximize`
    :return: the maximizers and their scores
    """
    if check_settings:
        validate_cem_arguments(n_samples, n_elites, n_iterations, output)
    check_int("n_states", n_states, 1)
    low = th.as_tensor(low)
    if not low.is_floating_point():  # integer bounds: the Gaussian samples need a float dtype
        low = low.to(th.get_default_dtype())
    high = th.as_tensor(high, device=low.device, dtype=low.dtype)
    if init_std is not None:
        init_std = th.as_tensor(init_std, dtype=low.dtype, device=low.device)
    if check_box:
        if bool((low > high).any()) or not bool((th.isfinite(low) & th.isfinite(high)).all()):
            raise ValueError(f"low and high must be finite with low <= high, got low={_brief(low)}, high={_brief(high)}")
        if init_std is not None and (bool((init_std < 0).any()) or not bool(th.isfinite(init_std).all())):
            raise ValueError(f"init_std must be finite and >= 0, got {_brief(init_std)}")
    action_dim = low.shape[-1]
    shape = (n_states, action_dim)
    mean = ((low + high) / 2 if init_mean is None else th.as_tensor(init_mean, dtype=low.dtype, device=low.device)).expand(
        shape
    )
    std = ((high - low) / 2 if init_std is None else th.as_tensor(init_std, dtype=low.dtype, device=low.device)).expand(shape)

    best_actions = None
    best_scores = None
    rows = th.arange(n_states, device=low.device)
    for _ in range(n_iterations):
        noise_shape = (1 if common_noise else n_states, n_samples, action_dim)
        noise = th.randn(noise_shape, generator=generator, device=low.device, dtype=low.dtype)
        candidates = th.clamp(mean.unsqueeze(1) + std.unsqueeze(1) * noise, low, high)
        scores = score_fn(candidates)
        if scores.shape != (n_states, n_samples):
            raise ValueError(f"score_fn must return shape {(n_states, n_samples)}, got {tuple(scores.shape)}")
        elite_scores, elite_idx = th.topk(scores, n_elites, dim=1)
        elites = candidates[rows.unsqueeze(1), elite_idx]
        mean = elites.mean(dim=1)
        std = elites.std(dim=1, correction=0)
        # topk sorts descending: column 0 is this iteration's best candidate
        iter_best_scores, iter_best_actions = elite_scores[:, 0], elites[:, 0]
        if best_scores is None or best_actions is None:
            best_scores, best_actions = iter_best_scores, iter_best_actions
        else:
            improved = iter_best_scores > best_scores
            best_scores = th.where(improved, iter_best_scores, best_scores)
            best_actions = th.where(improved.unsqueeze(1), iter_best_actions, best_actions)

    assert best_actions is not None and best_scores is not None
    if output == "best" and output_score_fn is None:
        return CEMResult(best_actions, best_scores)  # scored in the search
    actions = best_actions if output == "best" else mean
    return CEMResult(actions, (output_score_fn or score_fn)(actions.unsqueeze(1)).squeeze(1))


def _brief(values: th.Tensor) -> str:
    """A tensor for an error message: its values, or its shape and range when it has more than 16."""
    if values.numel() <= 16:
        return str(values.tolist())
    return f"<tensor of shape {tuple(values.shape)}, min {values.min().item():g}, max {values.max().item():g}>"


@dataclass(frozen=True)
class CEMSettings:
    """
    The settings of QtOpt's CEM action search, validated once: the policy's ``cem`` argument.

    Given in ``policy_kwargs`` as an instance or as a plain dict of its fields (what RL Zoo YAML and the
    experiment harness pass; missing fields keep their defaults)::

        QtOpt("CnnPolicy", env, policy_kwargs=dict(cem=CEMSettings(samples=32)))
        QtOpt("CnnPolicy", env, policy_kwargs={"net_arch": [256, 256], "cem": {"samples": 32, "output": "mean"}})

    as sb3-contrib's TQC takes ``n_quantiles`` in ``policy_kwargs``. The defaults are QT-Opt's
    (Kalashnikov et al. 2018) and the paper's (Osa & Aizawa 2022, Section IV-C).

    :param samples: Candidates sampled per iteration (N; 64 in QT-Opt)
    :param elites: Best candidates the sampling distribution is refitted to (M; 5 in QT-Opt), at most ``samples``
    :param iterations: Number of iterations (2 in QT-Opt)
    :param output: ``"best"``: the highest-scoring candidate seen over all iterations (the paper, Section IV-C);
        ``"mean"``: the mean of the last elites (standard CEM)
    :param dtype: Precision of the candidate scoring: ``"float32"`` (default, exact) or, opt-in, ``"bfloat16"``
        (faster matrix products on CPUs with bf16 support; changes which candidate wins when scores are close;
        the returned score of the chosen action is recomputed in float32)
    """

    samples: int = 64
    elites: int = 5
    iterations: int = 2
    output: str = "best"
    dtype: str = "float32"

    def __post_init__(self) -> None:
        validate_cem_arguments(self.samples, self.elites, self.iterations, self.output, prefix="cem.")
        if self.dtype not in CEM_DTYPES:
            raise ValueError(f"cem.dtype must be one of {tuple(CEM_DTYPES)}, got {self.dtype!r}")
        # Plain ints (numpy integers pass the checks): the settings are saved as JSON in the model's zip
        for name in ("samples", "elites", "iterations"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @classmethod
    def from_value(cls, value: "CEMSettings | Mapping[str, Any] | None") -> "CEMSettings":
        """
        The settings ``value`` stands for: itself, the defaults for ``None``, or those of a dict of fields.

        :param value: A :class:`CEMSettings`, a mapping of some of its fields (e.g. ``{"samples": 32}``), or ``None``
        :return: the validated settings
        """
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, Mapping):
            valid = [field.name for field in dataclasses.fields(cls)]
            unknown = unknown_names(value, valid)
            if unknown:
                raise ValueError(f"cem has no setting {', '.join(unknown)}; valid names: {valid}")
            return cls(**value)
        raise ValueError(f"cem must be a CEMSettings, a dict of its fields or None, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data (``CEMSettings(**settings.to_dict()) == settings``)."""
        return dataclasses.asdict(self)

    @property
    def torch_dtype(self) -> th.dtype:
        """:attr:`dtype` as a torch dtype."""
        return CEM_DTYPES[self.dtype]

    def maximize(
        self,
        score_fn: Callable[[th.Tensor], th.Tensor],
        low: th.Tensor,
        high: th.Tensor,
        n_states: int,
        generator: th.Generator | None = None,
        common_noise: bool = False,
        check_box: bool = True,
        output_score_fn: Callable[[th.Tensor], th.Tensor] | None = None,
    ) -> CEMResult:
        """
        Run :func:`cem_maximize` with these settings (:attr:`dtype` is the caller's: it scores the candidates),
        without validating them again: that was done once, at construction.

        :param score_fn: Batched score function ``(n_states, n, action_dim) -> (n_states, n)``
        :param low: Lower bounds of the box
        :param high: Upper bounds of the box
        :param n_states: Number of states in the batch
        :param generator: Optional ``torch.Generator``
        :param common_noise: Use the same standard normal samples for every state (see :func:`cem_maximize`)
        :param check_box: Check the box (see :func:`cem_maximize`)
        :param output_score_fn: Score function of the returned actions (see :func:`cem_maximize`)
        :return: the maximizers and their scores
        """
        return cem_maximize(
            score_fn,
            low,
            high,
            n_states,
            n_samples=self.samples,
            n_elites=self.elites,
            n_iterations=self.iterations,
            output=self.output,
            generator=generator,
            common_noise=common_noise,
            check_box=check_box,
            output_score_fn=output_score_fn,
            check_settings=False,  # validated in __post_init__ (frozen)
        )
