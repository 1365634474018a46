"""Optuna sampler for QtOpt, used by ``python -m rl_zoo3.train --algo qtopt -optimize``.

It follows the conventions of ``rl_zoo3.hyperparams_opt`` (``one_minus_gamma``, ``batch_size_pow``,
``net_arch`` names) and reuses its ``convert_offpolicy_params`` so that a trial's parameters can be
loaded back with ``--trial-id`` like those of any Zoo algorithm.
"""

from __future__ import annotations

from typing import Any

import optuna

NO_REGULARIZER = "none"


def sample_qtopt_params(trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict) -> dict[str, Any]:
    """Sample QtOpt hyperparameters: learning rate, discount, batch, CEM sizes and output, action
    selection, the CAT regularizer and its perturbation size, and the epsilon-greedy schedule.

    :param trial: the Optuna trial
    :param n_actions: dimension of the action space (unused, part of the Zoo's sampler signature)
    :param n_envs: number of environments (unused, part of the Zoo's sampler signature)
    :param additional_args: extra arguments of the Zoo (unused)
    :return: hyperparameters ready for ``QtOpt(**hyperparams)``
    """
    cem_samples = trial.suggest_categorical("cem_samples", [32, 64, 128])
    critic_regularizer = trial.suggest_categorical("critic_regularizer", ["cat", NO_REGULARIZER])
    sampled: dict[str, Any] = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 0.0001, 0.05, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 2e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 5, 8),
        "tau": trial.suggest_float("tau", 0.001, 0.05, log=True),
        "cem_samples": cem_samples,
        # At most a quarter of the smallest sample count, so that CEM still concentrates its search.
        "cem_elites": trial.suggest_int("cem_elites", 2, 8),
        "cem_iterations": trial.suggest_int("cem_iterations", 1, 3),
        "cem_output": trial.suggest_categorical("cem_output", ["best", "mean"]),
        "action_selection": trial.suggest_categorical("action_selection", ["maxmin", "single"]),
        "critic_regularizer": critic_regularizer,
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 0.5),
        "net_arch": trial.suggest_categorical("net_arch", ["small", "medium", "big"]),
    }
    if critic_regularizer == "cat":
        # The Zoo replaces the YAML's critic_regularizer_kwargs with {"epsilon": ...}: CAT's other
        # arguments are then its defaults, which are the YAML's (xi 1e-6, max-Q adversary, conservative target).
        sampled["cat_epsilon"] = trial.suggest_float("cat_epsilon", 1e-3, 1.0, log=True)
    return convert_qtopt_params(sampled)


#: Trial parameters that set the policy's CEM settings (:class:`sb3_qtopt.CEMSettings` fields): ``cem_<field>``
CEM_PARAMS = ("cem_samples", "cem_elites", "cem_iterations", "cem_output")


def convert_qtopt_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Turn sampled (or stored) trial parameters into QtOpt keyword arguments.

    The CEM settings and ``action_selection`` go into ``policy_kwargs`` (the Zoo's ``net_arch`` joins them there).
    """
    from rl_zoo3.hyperparams_opt import convert_offpolicy_params

    params = dict(sampled_params)
    policy_kwargs: dict[str, Any] = {}
    cem = {name.removeprefix("cem_"): params.pop(name) for name in CEM_PARAMS if name in params}
    if cem:
        policy_kwargs["cem"] = cem
    if "action_selection" in params:
        policy_kwargs["action_selection"] = params.pop("action_selection")
    if policy_kwargs:
        params["policy_kwargs"] = policy_kwargs
    epsilon = params.pop("cat_epsilon", None)
    if params.get("critic_regularizer") == NO_REGULARIZER:
        # The Zoo updates the YAML's hyperparameters with these, so the YAML's CAT kwargs would
        # survive and make QtOpt raise outside the Zoo's pruning, aborting the whole study.
        params["critic_regularizer"] = None
        params["critic_regularizer_kwargs"] = None
    elif epsilon is not None:
        params["critic_regularizer_kwargs"] = {"epsilon": epsilon}
    return convert_offpolicy_params(params)
