"""The paper's methods and figures, and the experiment protocols, in one readable place.

A **method** is an RL Zoo algorithm plus hyperparameter overrides on top of this package's
``hyperparams/<algo>.yml`` entry for the environment (dict-valued overrides such as
``critic_regularizer_kwargs`` are merged into the YAML's dict, so e.g. CAT's ``epsilon`` stays the
YAML's). A **protocol** says how long and how often: steps, seeds, evaluation schedule, env kwargs and
hyperparameters applied to every method (the same for all, so the comparison stays fair;
``algo_hyperparams`` holds those that exist for one algorithm only, such as Qt-Opt's epsilon
schedule), and how often a run checkpoints (``checkpoint_freq``, see
:mod:`sb3_qtopt.experiments.checkpoint`).

The policy's settings, ``action_selection`` and the CEM's (:class:`sb3_qtopt.CEMSettings`), are in
``policy_kwargs``; merged one level deep, a method's ``cem`` replaces the YAML's whole ``cem`` entry (its
other fields are then the defaults, which are the YAML's). Every Qt-Opt variant uses the CEM's best sample
(``cem: {"output": "best"}``, paper Section IV-C) except the one Fig. 9 compares against (``"mean"``).
"Qt-Opt" is the original: single critic for selection (eq. 3-4), no regularizer.
"""

from __future__ import annotations

import copy
from typing import Any

ENV_ID = "Excavation-v0"
CALLBACK = "sb3_qtopt.experiments.callbacks.TaskEvalCallback"

_CAT = {"adversary": "max_q", "virtual_target": "conservative"}
# One CNN per critic, as the paper's "two separate models" (SB3's ContinuousCritic shares one).
_SEPARATE = {"net_arch": [256, 256], "separate_critic_networks": True}  # plain data: it reaches the Zoo in a file

#: method name -> label (as in the paper's legends), RL Zoo algo, hyperparameter overrides.
METHODS: dict[str, dict[str, Any]] = {
    "qtopt_maxmin_cat": {
        "label": "Qt-Opt + maxmin action + cat",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": dict(_CAT),
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
    "qtopt": {
        "label": "Qt-Opt",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": None,
            "critic_regularizer_kwargs": None,
            "policy_kwargs": {"action_selection": "single", "cem": {"output": "best"}},
        },
    },
    "td3": {"label": "TD3", "algo": "td3", "hyperparams": {}},
    "sac": {"label": "SAC", "algo": "sac", "hyperparams": {}},
    # Fig. 8: each of the two techniques alone.
    "qtopt_maxmin": {
        "label": "Qt-Opt + maxmin action",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": None,
            "critic_regularizer_kwargs": None,
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
    "qtopt_cat": {
        "label": "Qt-Opt + cat",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": dict(_CAT),
            "policy_kwargs": {"action_selection": "single", "cem": {"output": "best"}},
        },
    },
    # Fig. 9: CEM output = mean of the last elites instead of the best sample (maxmin + CAT).
    "qtopt_maxmin_cat_cem_mean": {
        "label": "Qt-Opt + maxmin action + cat, CEM mean of elites",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": dict(_CAT),
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "mean"}},
        },
    },
    # Fig. 10: adversary (eq. 17 max-Q / eq. 27 smooth) x virtual target (eq. 20 conservative / eq. 28 smooth).
    "qtopt_maxmin_cat_maxq_smooth": {
        "label": "max-Q adversary + smooth target",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": {"adversary": "max_q", "virtual_target": "smooth"},
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
    "qtopt_maxmin_cat_smooth_conservative": {
        "label": "smooth adversary + conservative target",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": {"adversary": "smooth", "virtual_target": "conservative"},
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
    "qtopt_maxmin_cat_smooth_smooth": {
        "label": "smooth adversary + smooth target",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": {"adversary": "smooth", "virtual_target": "smooth"},
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
    # Issue #10 item 4: two suspects for why maxmin + CAT does not help, one ablation each.
    # CAT's epsilon scaled to the image size: the L2 norm of the whole image's perturbation was set for
    # 1 x 65 x 84; epsilon * sqrt(n / n_ref) keeps the per-pixel perturbation equal (0.54 at 36 x 44).
    "qtopt_maxmin_cat_eps_scaled": {
        "label": "Qt-Opt + maxmin action + cat, epsilon scaled to the image",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": {**_CAT, "epsilon_reference_shape": (1, 65, 84)},
            "policy_kwargs": {"action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
    "qtopt_maxmin_cat_separate": {
        "label": "Qt-Opt + maxmin action + cat, separate critic networks",
        "algo": "qtopt",
        "hyperparams": {
            "critic_regularizer": "cat",
            "critic_regularizer_kwargs": dict(_CAT),
            "policy_kwargs": {**_SEPARATE, "action_selection": "maxmin", "cem": {"output": "best"}},
        },
    },
}
# Its control without CAT, Qt-Opt + maxmin with separate networks: do the separate networks alone remove
# the overestimation? (docs/results.md, "Results of the ablations")
METHODS["qtopt_maxmin_separate"] = {
    "label": "Qt-Opt + maxmin action, separate critic networks",
    "algo": "qtopt",
    "hyperparams": {
        **METHODS["qtopt_maxmin"]["hyperparams"],
        "policy_kwargs": {**METHODS["qtopt_maxmin"]["hyperparams"]["policy_kwargs"], **_SEPARATE},
    },
}

#: The paper's figures (and Table 1) -> the methods they compare. Also usable as ``--methods`` groups.
FIGURES: dict[str, dict[str, Any]] = {
    "table1": {
        "title": "Fig. 6 and 7: return and task progress, proposed vs baselines",
        "methods": ["qtopt_maxmin_cat", "qtopt", "td3", "sac"],
    },
    "fig6": {"title": "Fig. 6: return, proposed vs baselines", "methods": ["qtopt_maxmin_cat", "qtopt", "td3", "sac"]},
    "fig7": {"title": "Fig. 7: task progress, proposed vs baselines", "methods": ["qtopt_maxmin_cat", "qtopt", "td3", "sac"]},
    "fig8": {"title": "Fig. 8: Qt-Opt variants", "methods": ["qtopt_maxmin_cat", "qtopt_maxmin", "qtopt_cat", "qtopt"]},
    "fig9": {
        "title": "Fig. 9: CEM best sample vs mean of elites",
        "methods": ["qtopt_maxmin_cat", "qtopt_maxmin_cat_cem_mean"],
    },
    "fig10": {
        "title": "Fig. 10: adversary x virtual target (all with maxmin)",
        "methods": [
            "qtopt_maxmin_cat",
            "qtopt_maxmin_cat_maxq_smooth",
            "qtopt_maxmin_cat_smooth_conservative",
            "qtopt_maxmin_cat_smooth_smooth",
        ],
    },
    "ablations": {
        "title": "Why maxmin + CAT does not help yet: CAT epsilon per pixel, separate critic networks",
        "methods": [
            "qtopt_maxmin_cat",
            "qtopt_maxmin_cat_eps_scaled",
            "qtopt_maxmin_cat_separate",
            "qtopt_maxmin_separate",
            "qtopt",
        ],
    },
    "fig11": {
        "title": "Fig. 11: Q estimate of initial states vs return obtained",
        "methods": ["qtopt", "qtopt_maxmin", "qtopt_maxmin_cat", "qtopt_maxmin_cat_smooth_smooth", "td3", "sac"],
    },
}

#: Protocols. ``hyperparams`` apply to every method (after the method's overrides are merged in).
PROTOCOLS: dict[str, dict[str, Any]] = {
    # The paper's protocol (Section V-B, Table 1): for a GPU machine or days of CPU.
    "paper": {
        "description": "Paper protocol: 250k steps, 5 seeds, 10 deterministic episodes every 5,000 steps.",
        "env_id": ENV_ID,
        "n_timesteps": 250_000,
        "seeds": [0, 1, 2, 3, 4],
        "eval_freq": 5000,
        "n_eval_episodes": 10,
        "n_q_states": 20,
        "env_kwargs": {},
        "hyperparams": {},
        "num_threads": -1,
    },
    # The CPU protocol: Table 1 (4 methods x 3 seeds = 12 runs) within 150 minutes on a 2-core machine
    # with 2 workers (1 torch thread each). Sized from speeds measured on that machine with both workers
    # busy and other jobs running (benchmarks/speed/sweep_speed.py and the first minutes of a 6k-step sweep;
    # docs/results.md, "CPU protocol"): while learning, Qt-Opt + maxmin + CAT ~1.7 steps/s, Qt-Opt
    # ~3.8 steps/s, TD3 ~8-13 steps/s. Differences from the paper: 3.5k steps instead of 250k, observation
    # 36x44 instead of 65x84, batch 64 instead of 256, learning_starts 500 instead of 5000, the buffer
    # holds the whole run, evaluation every 250 steps instead of 5,000 (still 10 deterministic episodes,
    # 20 Q states).
    "cpu": {
        "description": (
            "CPU protocol: 3.5k steps, 3 seeds, image 36x44, batch 64, learning_starts 500, "
            "10 deterministic episodes every 250 steps."
        ),
        "env_id": ENV_ID,
        "n_timesteps": 3500,
        "seeds": [0, 1, 2],
        "eval_freq": 250,
        "n_eval_episodes": 10,
        "n_q_states": 20,
        "env_kwargs": {"image_size": (36, 44)},
        "hyperparams": {"batch_size": 64, "learning_starts": 500, "buffer_size": 3500},
        "num_threads": 1,
    },
    # The long CPU protocol (issue #10): the CPU protocol at a budget where methods start to succeed.
    # Length chosen by compute before any run: the six methods of Table 1 and Fig. 8 x 3 seeds = 18 runs
    # on 2 workers in about 8 hours, at the steps/s measured at this configuration (36x44, batch 64, one
    # torch thread, loaded machine): Qt-Opt + maxmin + CAT 8.7, Qt-Opt 19.8, TD3 16.7, SAC 10.2 (and
    # about 17 / 9.5 for maxmin / CAT alone): 3 x sum(1 / speed) = 1.46 s per step for all 18 runs,
    # 0.73 s on 2 workers, so 8 h = 39k steps; rounded down to a multiple of the evaluation period.
    # Exploration, decided before the runs on one principle for every method: no method gets an
    # exploration schedule that grows with the run. TD3 (Gaussian noise 0.1) and SAC (entropy) explore
    # the same way at every length; Qt-Opt's epsilon decays over the same 1,400 steps as in the 3.5k
    # protocol (0.4 x 3,500), then stays at 0.05. All methods act uniformly at random for the first
    # 500 steps (learning_starts). Every run ends with a final evaluation of 100 deterministic episodes
    # on landscapes that no training or intermediate evaluation episode uses (seeds 3,000,000 + i).
    "cpu_long": {
        "description": (
            "Long CPU protocol: 37.5k steps, 3 seeds, image 36x44, batch 64, learning_starts 500, "
            "10 deterministic episodes every 2,500 steps, final evaluation of 100 episodes on unseen landscapes."
        ),
        "env_id": ENV_ID,
        "n_timesteps": 37_500,
        "seeds": [0, 1, 2],
        "eval_freq": 2500,
        "n_eval_episodes": 10,
        "n_q_states": 20,
        "final_n_eval_episodes": 100,
        "env_kwargs": {"image_size": (36, 44)},
        "hyperparams": {"batch_size": 64, "learning_starts": 500, "buffer_size": 37_500},
        "algo_hyperparams": {"qtopt": {"exploration_fraction": 1400 / 37_500}},
        "num_threads": 1,
        "checkpoint_freq": 2500,
    },
    # A few hundred steps end to end through the Zoo: for checking an installation, not for results.
    "smoke": {
        "description": "Smoke test: 300 steps, 1 seed, image 36x44, batch 16.",
        "env_id": ENV_ID,
        "n_timesteps": 300,
        "seeds": [0],
        "eval_freq": 150,
        "n_eval_episodes": 2,
        "n_q_states": 2,
        "env_kwargs": {"image_size": (36, 44)},
        "hyperparams": {"batch_size": 16, "learning_starts": 100, "buffer_size": 300},
        "num_threads": 1,
        "checkpoint_freq": 150,
    },
}

# The long CPU protocol on the level where digging order decides (issue #10 item 3, issue #12): the same
# protocol, its own sweep (the four methods of Table 1, started after cpu_long's runs).
PROTOCOLS["cpu_long_order"] = {
    **copy.deepcopy(PROTOCOLS["cpu_long"]),
    "description": "Long CPU protocol on ExcavationOrder-v0 (otherwise as cpu_long).",
    "env_id": "ExcavationOrder-v0",
}


def register_methods(name: str, methods: dict[str, dict[str, Any]]) -> None:
    """Make a registration's methods known to the report (labels, algorithms) and its method set a figure.

    A registered comparison (:mod:`sb3_qtopt.experiments.registration`) names its own methods; its report
    adds them to :data:`METHODS` (a method of the same name takes the registration's label and settings)
    and adds the figure ``"registered"`` comparing them all.

    :param name: the registration's name.
    :param methods: method name -> ``{"label", "algo", "hyperparams"}``.
    """
    for method, entry in methods.items():
        METHODS[method] = {"label": entry["label"], "algo": entry["algo"], "hyperparams": dict(entry["hyperparams"])}
    FIGURES["registered"] = {"title": f"Registration {name}: return and task progress", "methods": list(methods)}


def expand_methods(names: list[str]) -> list[str]:
    """Method names, with figure names (``table1``, ``fig8``, ...) and ``all`` expanded, order kept."""
    result: list[str] = []
    for name in names:
        if name == "all":
            expanded = list(METHODS)
        elif name in FIGURES:
            expanded = FIGURES[name]["methods"]
        elif name in METHODS:
            expanded = [name]
        else:
            raise ValueError(f"Unknown method {name!r}: choose from {sorted(METHODS)}, {sorted(FIGURES)} or 'all'")
        result.extend(m for m in expanded if m not in result)
    return result


def get_protocol(name: str) -> dict[str, Any]:
    """A deep copy of the protocol ``name``."""
    if name not in PROTOCOLS:
        raise ValueError(f"Unknown protocol {name!r}: choose from {sorted(PROTOCOLS)}")
    return copy.deepcopy(PROTOCOLS[name])
