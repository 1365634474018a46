"""The QtOpt Optuna sampler (sb3_qtopt.hyperparams_opt) against the Zoo's use of it: the Zoo updates the
YAML's hyperparameters with the sampled ones, then builds the model outside its pruning, so every
sampled combination must build a QtOpt on top of the YAML's Excavation-v0 entry."""

from __future__ import annotations

from typing import cast

import optuna
import pytest

from sb3_qtopt import CEMSettings, QtOpt
from sb3_qtopt.hyperparams_opt import NO_REGULARIZER, sample_qtopt_params
from sb3_qtopt.qtopt.regularizers import CAT

# The parameters that the sampler draws; FixedTrial fixes them instead of drawing.
FIXED = {
    "cem_samples": 32,
    "one_minus_gamma": 0.01,
    "learning_rate": 1e-3,
    "batch_size_pow": 5,
    "tau": 0.005,
    "cem_elites": 4,
    "cem_iterations": 2,
    "cem_output": "best",
    "action_selection": "maxmin",
    "exploration_final_eps": 0.05,
    "exploration_fraction": 0.2,
    "net_arch": "small",
}
# The regularizer settings of hyperparams/qtopt.yml's Excavation-v0 entry.
YAML = {
    "critic_regularizer": "cat",
    "critic_regularizer_kwargs": {"epsilon": 1.0, "xi": 1e-6, "adversary": "max_q", "virtual_target": "conservative"},
}


def fixed(params: dict) -> optuna.Trial:
    """A trial that returns ``params`` instead of drawing them (FixedTrial duck-types Trial)."""
    return cast("optuna.Trial", optuna.trial.FixedTrial(params))


def build_as_the_zoo_does(sampled: dict) -> QtOpt:
    kwargs = {**YAML, **sampled}  # rl_zoo3's ExperimentManager.objective: kwargs.update(sampled)
    kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "net_arch": [8]}  # net_arch is not under test: a small model
    return QtOpt("MlpPolicy", "Pendulum-v1", buffer_size=100, learning_starts=10, **kwargs)


def test_no_regularizer_drops_the_yaml_cat_kwargs() -> None:
    sampled = sample_qtopt_params(fixed({**FIXED, "critic_regularizer": NO_REGULARIZER}), 1, 1, {})
    assert sampled["critic_regularizer"] is None
    assert sampled["critic_regularizer_kwargs"] is None
    model = build_as_the_zoo_does(sampled)
    assert model.regularizer is None


def test_cat_epsilon_is_sampled_into_the_kwargs() -> None:
    sampled = sample_qtopt_params(fixed({**FIXED, "critic_regularizer": "cat", "cat_epsilon": 0.25}), 1, 1, {})
    assert sampled["critic_regularizer_kwargs"] == {"epsilon": 0.25}
    model = build_as_the_zoo_does(sampled)
    assert isinstance(model.regularizer, CAT)
    assert model.regularizer.epsilon == pytest.approx(0.25)
    assert model.batch_size == 2**5 and model.gamma == pytest.approx(0.99)


def test_cem_settings_and_action_selection_reach_the_policy() -> None:
    """The trial parameters cem_<field> and action_selection (names kept, so stored studies still convert)
    become the policy's settings in policy_kwargs, next to the Zoo's net_arch."""
    params = {**FIXED, "critic_regularizer": NO_REGULARIZER, "cem_output": "mean", "action_selection": "single"}
    sampled = sample_qtopt_params(fixed(params), 1, 1, {})
    assert not any(name.startswith("cem_") or name == "action_selection" for name in sampled)
    assert sampled["policy_kwargs"] == {
        "cem": {"samples": 32, "elites": 4, "iterations": 2, "output": "mean"},
        "action_selection": "single",
        "net_arch": [64, 64],
    }
    model = build_as_the_zoo_does(sampled)
    assert model.policy.cem == CEMSettings(samples=32, elites=4, iterations=2, output="mean")
    assert model.policy.action_selection == "single"
