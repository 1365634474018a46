"""Fig. 13 analog: heat maps of max over a3 of Q(s, a) over the (a1, a2) grid, beside the depth image.

Usage::

    python -m sb3_qtopt.experiments.qmap logs/qtopt/Excavation-v0_1/Excavation-v0.zip \\
        --states 0:0 0:3 1:6 --out docs/results/qmap.png

A state ``SEED:STEPS`` is the observation after ``reset(seed=SEED)`` and ``STEPS`` deterministic steps of
the model's own policy. For each state the critic's observation features are computed once; the
Q-values of all ``grid x grid x grid_a3`` actions come from the q-network heads in batches
(:func:`sb3_qtopt.qtopt.policies.split_head_q_values`), so the CNN runs once per state. The map shows
``min_i Q_i`` (the maxmin objective of eq. 22) by default, or one critic with ``--critic q1|q2``. Works
for QtOpt, TD3 and SAC models (all use SB3's ``ContinuousCritic``) with 3-dimensional actions.
The vertical axis is a1 and the horizontal axis a2, as in the paper.
"""

from __future__ import annotations

import argparse
import ast
import os
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from excavation_env.evaluation import run_episode
from sb3_qtopt.qtopt.policies import critic_features, preprocess_critic_obs, split_head_q_values


def q_map(
    model: BaseAlgorithm,
    observation: np.ndarray,
    grid: int = 41,
    grid_a3: int = 21,
    critic: str = "min",
    batch_size: int = 8192,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``max_{a3} Q(s, a1, a2, a3)`` on a regular grid of the [-1, 1] (scaled) action box.

    :param model: a model with a ``ContinuousCritic`` at ``model.critic`` and a 3-d Box action space.
    :param observation: one raw observation (no batch axis).
    :param grid: points per axis for a1 and a2.
    :param grid_a3: points for a3 (the maximized axis).
    :param critic: ``"min"`` (min over critics), ``"q1"`` or ``"q2"``.
    :param batch_size: candidate actions evaluated per batch.
    :return: ``(values, argmax_a3, axis)``: values and the maximizing a3 have shape ``(grid, grid)``
        indexed ``[a1, a2]``; ``axis`` is the a1/a2 grid in [-1, 1].
    """
    action_space = model.action_space
    if not isinstance(action_space, gym.spaces.Box) or action_space.shape != (3,):
        raise ValueError(f"q_map needs a 3-dimensional Box action space, got {action_space}")
    for name, value in (("grid", grid), ("grid_a3", grid_a3), ("batch_size", batch_size)):
        if not isinstance(value, (int, np.integer)) or value < 2:
            raise ValueError(f"{name} must be an integer >= 2, got {value!r}")
    if critic not in ("min", "q1", "q2"):
        raise ValueError(f"critic must be 'min', 'q1' or 'q2', got {critic!r}")
    net = getattr(model, "critic", None)
    if net is None:
        raise ValueError(f"{type(model).__name__} has no `critic`: q_map needs QtOpt, TD3 or SAC")
    indices = None if critic == "min" else ((0,) if critic == "q1" else (1,))
    axis = np.linspace(-1.0, 1.0, grid)
    axis_a3 = np.linspace(-1.0, 1.0, grid_a3)
    a1, a2, a3 = np.meshgrid(axis, axis, axis_a3, indexing="ij")
    actions = th.as_tensor(np.stack([a1, a2, a3], axis=-1).reshape(1, -1, 3), dtype=th.float32, device=model.device)
    with th.no_grad():
        obs_tensor, _ = model.policy.obs_to_tensor(observation)
        features = critic_features(net, preprocess_critic_obs(net, obs_tensor))  # once per state
        chunks = [
            split_head_q_values(net, features, actions[:, start : start + batch_size], indices).min(dim=0).values
            for start in range(0, actions.shape[1], batch_size)
        ]
    values = th.cat(chunks, dim=1).view(grid, grid, grid_a3).cpu().numpy()
    return values.max(axis=2), axis_a3[values.argmax(axis=2)], axis


def rollout_state(model: BaseAlgorithm, env: gym.Env, seed: int, steps: int) -> tuple[np.ndarray, int]:
    """Observation after ``reset(seed)`` and up to ``steps`` deterministic policy steps (and steps taken).

    If the episode ends before, the last state before its end is kept. The steps are those of the
    package's one evaluation loop, :func:`excavation_env.evaluation.run_episode`.
    """
    episode = run_episode(model, env, seed, deterministic=True, max_steps=steps)
    return episode.last_observation, episode.length - 1 if episode.ended else episode.length


def load_model(path: str, algo: str | None = None) -> BaseAlgorithm:
    """Load a QtOpt / TD3 / SAC zip; ``algo`` None: guess from a Zoo path ``.../<algo>/<env>_<n>/...``."""
    from stable_baselines3 import SAC, TD3

    from sb3_qtopt import QtOpt

    classes: dict[str, type[BaseAlgorithm]] = {"qtopt": QtOpt, "td3": TD3, "sac": SAC}
    if algo is None:
        parts = os.path.abspath(path).split(os.sep)
        algo = next((p for p in reversed(parts) if p in classes), None)
    if algo is not None:
        if algo not in classes:
            raise ValueError(f"algo must be one of {sorted(classes)}, got {algo!r}")
        return classes[algo].load(path, device="cpu")
    errors = []
    for cls in classes.values():
        try:
            return cls.load(path, device="cpu")
        except Exception as error:
            errors.append(f"{cls.__name__}: {error}")
    raise ValueError(f"Could not load {path!r} as QtOpt, TD3 or SAC: {errors}")


def _env_kwargs_of_run(model_path: str) -> dict[str, Any]:
    """The ``env_kwargs`` the Zoo saved next to the model (``<run>/<env>/args.yml``), {} if none."""
    import glob

    import yaml

    for args_path in glob.glob(os.path.join(os.path.dirname(os.path.abspath(model_path)), "*", "args.yml")):
        with open(args_path) as file:
            args = yaml.unsafe_load(file)  # the Zoo writes it with python tags (OrderedDict)
        return dict(args.get("env_kwargs") or {})
    return {}


def plot_q_maps(
    model: BaseAlgorithm,
    env: gym.Env,
    states: list[tuple[int, int]],
    path: str,
    grid: int = 41,
    grid_a3: int = 21,
    critic: str = "min",
) -> list[dict[str, Any]]:
    """Write a PNG with one row per state: depth image, Q map; return per-state summaries."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(states), 2, figsize=(9, 3.6 * len(states)), squeeze=False)
    summaries = []
    for row, (seed, steps) in enumerate(states):
        observation, taken = rollout_state(model, env, seed, steps)
        values, _, axis = q_map(model, observation, grid=grid, grid_a3=grid_a3, critic=critic)
        action, _ = model.predict(observation, deterministic=True)
        scaled = (
            model.policy.scale_action(np.asarray(action, dtype=np.float32))
            if hasattr(model.policy, "scale_action")
            else action
        )
        best = np.unravel_index(values.argmax(), values.shape)
        image = np.asarray(observation)[0] if np.asarray(observation).ndim == 3 else np.asarray(observation)
        axes[row, 0].imshow(image, cmap="viridis")
        axes[row, 0].set_title(f"depth image, seed {seed}, after {taken} steps", fontsize=9)
        axes[row, 0].axis("off")
        im = axes[row, 1].imshow(values, origin="lower", extent=(-1, 1, -1, 1), cmap="jet", aspect="auto")
        axes[row, 1].plot(axis[best[1]], axis[best[0]], "w*", markersize=12, label="grid max")
        axes[row, 1].plot(scaled[1], scaled[0], "kx", markersize=9, mew=2, label="policy action")
        axes[row, 1].set(xlabel="a2", ylabel="a1", title=f"max over a3 of {critic} Q(s, a)")
        axes[row, 1].legend(fontsize=7, loc="upper right")
        fig.colorbar(im, ax=axes[row, 1])
        summaries.append(
            {
                "seed": seed,
                "steps": taken,
                "q_max": float(values.max()),
                "q_min": float(values.min()),
                "best_a1": float(axis[best[0]]),
                "best_a2": float(axis[best[1]]),
            }
        )
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return summaries


def _parse_state(text: str) -> tuple[int, int]:
    try:
        seed, steps = (int(part) for part in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a state is SEED:STEPS (two integers), got {text!r}") from None
    if seed < 0 or steps < 0:
        raise argparse.ArgumentTypeError(f"SEED and STEPS must be >= 0, got {text!r}")
    return seed, steps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sb3_qtopt.experiments.qmap", description=__doc__.split("\n\n")[0])
    parser.add_argument("model", help="model zip (QtOpt, TD3 or SAC)")
    parser.add_argument("--algo", choices=["qtopt", "td3", "sac"], default=None)
    parser.add_argument("--env", default="Excavation-v0")
    parser.add_argument("--env-kwargs", default=None, help="Python dict literal; default: the Zoo run's env_kwargs")
    parser.add_argument("--states", nargs="+", type=_parse_state, default=[(0, 0), (0, 3), (1, 6)], help="SEED:STEPS ...")
    parser.add_argument("--grid", type=int, default=41)
    parser.add_argument("--grid-a3", type=int, default=21)
    parser.add_argument("--critic", choices=["min", "q1", "q2"], default="min")
    parser.add_argument("--out", default="qmap.png")
    args = parser.parse_args(argv)

    if not os.path.isfile(args.model):
        raise ValueError(f"model {args.model!r} is not a file")
    model = load_model(args.model, args.algo)
    env_kwargs = ast.literal_eval(args.env_kwargs) if args.env_kwargs else _env_kwargs_of_run(args.model)
    env = gym.make(args.env, **env_kwargs)
    summaries = plot_q_maps(model, env, args.states, args.out, args.grid, args.grid_a3, args.critic)
    for summary in summaries:
        print(summary)
    print(f"Wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
