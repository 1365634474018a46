"""Training speed of every compared configuration at the CPU protocol's configuration (issues #10 and #27).

The configuration of ``sb3_qtopt.experiments.protocols`` ``"cpu"`` / ``"cpu_long"``: Excavation-v0 with
``image_size=(36, 44)``, ``CnnPolicy`` with ``policy_kwargs=dict(net_arch=[256, 256])``, batch 64,
``train_freq = gradient_steps = 1``, one torch thread. Every compared configuration is one entry of
:data:`CONFIGS` (algorithm class, policy, policy_kwargs, hyperparameters): QtOpt + maxmin + CAT
(``epsilon=1.0``, as in ``hyperparams/qtopt.yml``), QtOpt + maxmin without a regularizer, plain QtOpt
(``action_selection="single"`` in policy_kwargs, no regularizer) and stock SB3 TD3 and SAC; each also with
separate critic networks (``*_separate``: one CNN per twin critic, the registered comparison's configuration; for
TD3 and SAC the policies ``sb3_qtopt.baselines.TD3CnnPolicy`` / ``SACCnnPolicy`` with
``net_arch=dict(pi=[256, 256], qf=[256, 256]), separate_critic_networks=True``), and opt-in variants that
change numerics.

**Timing** (the default mode). Every model is built and trained past ``learning_starts`` first. Then every
repeat runs ``learn(steps)`` (acting, env step, replay buffer, gradient step, SB3 bookkeeping) of each
model in turn, the order alternating between repeats (:func:`time_interleaved`, the one timing helper of
all speed benchmarks). It records the process CPU time (``time.process_time``; on a shared machine it is
far steadier than the wall clock) and the wall time per step. Each ratio of two configurations is
*paired*: the ratio of their CPU times within one repeat, so that a slow moment of the machine affects
both; the median over repeats is reported::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.protocol_speed --repeats 15 --steps 20

**The FLOP bound.** ``FlopCounterMode`` counts the floating-point operations of the matrix products and
convolutions (forward and backward) of ``learn()`` over a few steps of every model (``gflop_per_step``;
the acting CEM included; TD3's delayed actor update averaged over an even number of steps). The bound of
a speed ratio ``X / Y`` is ``flops(Y) / flops(X)``: the ratio if both ran their arithmetic at the same
rate. It is not a hard limit: kernels differ in efficiency (the CEM head's large GEMMs run at a higher
FLOP rate than the small convolutions of a batch of 64 images of 36x44), so a ratio can exceed it.
The table prints every measured ratio next to its bound and, where the issue set one, its goal:

- ``X / td3`` and ``X / sac`` for every QtOpt configuration (with separate critic networks: against the
  ``td3_separate`` / ``sac_separate`` entry when there is one, else against the shared one);
- ``X_separate / X`` (separate against shared critics): a separate-critic step may cost at most the FLOP
  ratio plus 10 % of the shared one, ``time(X_separate) / time(X) <= FLOP(X_separate) / FLOP(X) + 0.10``;
- an opt-in variant against its default configuration (``variant_of``).

``--gemm-rate`` times the CEM head's hidden-layer GEMM alone (256 x 256 weights, 16 states x 64 candidates:
``baddbmm``, the head's shape) and prints its FLOP rate, the floor of the head's time::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.protocol_speed --gemm-rate --repeats 200

``--breakdown`` runs each model for ``--steps`` steps with every stage of the loop wrapped in a CPU-time
accumulator (exclusive times) and prints where the time of one step goes, and the cost of one
``TaskEvalCallback`` evaluation amortized over the protocol's 2,500 steps::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.protocol_speed --breakdown --steps 150

``--head-chunks`` times the CEM head alone (``SplitQHead``, 64 states x 64 candidates) for several
``SplitQHead.CHUNK_ELEMENTS`` and checks that all give the same bits::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.protocol_speed --head-chunks --repeats 25

``--whole-run`` measures what a run of the registered comparison (issue #24) costs, for its configurations
(:data:`WHOLE_RUN_ALGOS`): the CPU seconds per environment step of the whole ``learn()`` loop after
``learning_starts`` (acting with exploration, env step, replay buffer of the run's size, gradient step), the
CPU seconds of one deterministic evaluation episode of 40 steps (SB3's ``evaluate_policy``) and of one env
reset, all interleaved (:func:`whole_run`); the result file is rewritten after every repeat::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.protocol_speed --whole-run --repeats 15 --steps 40 --learning-starts 500

All modes write their section (``timings``, ``whole_run``, ``breakdown``, ``head_chunks``, ``gemm_rate``, or the name given by
``--section``) into one result file, ``benchmarks/speed/results/protocol_speed.json`` by default, keeping the
other sections. The opt-in variants that change numerics::

    OMP_NUM_THREADS=1 python -m benchmarks.speed.protocol_speed --repeats 11 --steps 20 --section timings_opt_in \\
        --algos qtopt_maxmin_cat qtopt_maxmin_cat_bf16 qtopt_maxmin_cat_fused_adam qtopt_maxmin_cat_nolog \\
                qtopt_plain qtopt_plain_bf16 qtopt_plain_fused_adam td3
"""

import argparse
import contextlib
import dataclasses
import functools
import json
import os
import platform
import statistics
import sys
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import gymnasium as gym
import torch as th
from rl_zoo3.utils import get_class_by_name
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from torch.utils.flop_counter import FlopCounterMode

from sb3_qtopt import QtOpt
from sb3_qtopt.qtopt.policies import SplitQHead, critic_features, preprocess_critic_obs

CAT_KWARGS: dict[str, Any] = dict(epsilon=1.0, xi=1e-6, adversary="max_q", virtual_target="conservative")
CAT: dict[str, Any] = dict(critic_regularizer="cat", critic_regularizer_kwargs=CAT_KWARGS)
PLAIN: dict[str, Any] = dict(critic_regularizer=None)
#: The policy's action selection (policy_kwargs): maxmin for QtOpt + maxmin + CAT, single for plain QtOpt
MAXMIN: dict[str, Any] = dict(action_selection="maxmin")
SINGLE: dict[str, Any] = dict(action_selection="single")
SEPARATE: dict[str, Any] = dict(separate_critic_networks=True)
#: TD3 and SAC with separate critic networks (``sb3_qtopt.baselines``): SB3's actor and its head, one CNN per critic
ACTOR_CRITIC_SEPARATE: dict[str, Any] = dict(net_arch=dict(pi=[256, 256], qf=[256, 256]), **SEPARATE)
FUSED_ADAM: dict[str, Any] = dict(optimizer_kwargs=dict(fused=True))
BF16: dict[str, Any] = dict(cem=dict(dtype="bfloat16"))


@dataclasses.dataclass(frozen=True)
class Config:
    """
    One compared configuration.

    :param algo: The algorithm class (``QtOpt``, ``TD3``, ``SAC``, ...)
    :param policy: Its policy: an alias such as ``"CnnPolicy"``, a class, or a dotted class name as the Zoo's YAML
        names it (``"sb3_qtopt.baselines.TD3CnnPolicy"``)
    :param policy_kwargs: Merged into :attr:`Setup.policy_kwargs` (``net_arch``)
    :param hyperparams: Algorithm arguments on top of :attr:`Setup.common`
    :param shared: For a separate-critic configuration, the name of the same configuration with shared critics
        (their speed ratio is checked against the FLOP ratio)
    :param variant_of: For an opt-in variant, the name of the default configuration it is compared with
    """

    algo: type[OffPolicyAlgorithm]
    policy: str | type = "CnnPolicy"
    policy_kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    hyperparams: dict[str, Any] = dataclasses.field(default_factory=dict)
    shared: str | None = None
    variant_of: str | None = None


#: Every compared configuration by name: adding one is one entry here
CONFIGS: dict[str, Config] = {
    "qtopt_maxmin_cat": Config(QtOpt, policy_kwargs=MAXMIN, hyperparams=CAT),
    "qtopt_plain": Config(QtOpt, policy_kwargs=SINGLE, hyperparams=PLAIN),
    "qtopt_maxmin": Config(QtOpt, policy_kwargs=MAXMIN, hyperparams=PLAIN),
    "td3": Config(TD3),
    "sac": Config(SAC),
    # the comparison's configuration: one CNN per twin critic
    "qtopt_maxmin_cat_separate": Config(
        QtOpt, policy_kwargs={**MAXMIN, **SEPARATE}, hyperparams=CAT, shared="qtopt_maxmin_cat"
    ),
    "qtopt_plain_separate": Config(QtOpt, policy_kwargs={**SINGLE, **SEPARATE}, hyperparams=PLAIN, shared="qtopt_plain"),
    "qtopt_maxmin_separate": Config(QtOpt, policy_kwargs={**MAXMIN, **SEPARATE}, hyperparams=PLAIN, shared="qtopt_maxmin"),
    "td3_separate": Config(TD3, policy="sb3_qtopt.baselines.TD3CnnPolicy", policy_kwargs=ACTOR_CRITIC_SEPARATE, shared="td3"),
    "sac_separate": Config(SAC, policy="sb3_qtopt.baselines.SACCnnPolicy", policy_kwargs=ACTOR_CRITIC_SEPARATE, shared="sac"),
    # opt-in, changes numerics: bfloat16 CEM scoring; torch's fused Adam (rounding-level differences)
    "qtopt_maxmin_cat_bf16": Config(QtOpt, policy_kwargs={**MAXMIN, **BF16}, hyperparams=CAT, variant_of="qtopt_maxmin_cat"),
    "qtopt_plain_bf16": Config(QtOpt, policy_kwargs={**SINGLE, **BF16}, hyperparams=PLAIN, variant_of="qtopt_plain"),
    "qtopt_maxmin_cat_fused_adam": Config(
        QtOpt, policy_kwargs={**MAXMIN, **FUSED_ADAM}, hyperparams=CAT, variant_of="qtopt_maxmin_cat"
    ),
    "qtopt_plain_fused_adam": Config(
        QtOpt, policy_kwargs={**SINGLE, **FUSED_ADAM}, hyperparams=PLAIN, variant_of="qtopt_plain"
    ),
    # without the optional log_q_change diagnostic forward of CAT
    "qtopt_maxmin_cat_nolog": Config(
        QtOpt,
        policy_kwargs=MAXMIN,
        hyperparams={**CAT, "critic_regularizer_kwargs": {**CAT_KWARGS, "log_q_change": False}},
        variant_of="qtopt_maxmin_cat",
    ),
}
#: The stock algorithms every QtOpt configuration is compared with
BASELINES = ("td3", "sac")
#: Goals of issue #27 (speed ratio, steps/s of the first over the second)
GOALS: dict[tuple[str, str], float] = {("qtopt_plain", "td3"): 1.1, ("qtopt_maxmin_cat", "td3"): 0.40}
#: Separate critics: their step may cost at most the FLOP ratio plus this fraction of the shared step
SEPARATE_OVERHEAD = 0.10
#: The configurations whose whole run the registered comparison (issue #24) plans for (``--whole-run``)
WHOLE_RUN_ALGOS = ["qtopt_maxmin_cat_separate", "qtopt_maxmin_separate", "sac_separate", "td3_separate", "sac"]
DEFAULT_ALGOS = [
    "qtopt_maxmin_cat",
    "qtopt_maxmin",
    "qtopt_plain",
    "td3",
    "sac",
    "qtopt_maxmin_cat_separate",
    "qtopt_maxmin_separate",
    "qtopt_plain_separate",
    "td3_separate",
    "sac_separate",
]


@dataclasses.dataclass(frozen=True)
class Setup:
    """The shared settings of a benchmark: the protocol's by default (``train_speed.py``: batch 256 at 65x84)."""

    env_kwargs: dict[str, Any] = dataclasses.field(default_factory=lambda: dict(image_size=(36, 44)))
    policy_kwargs: dict[str, Any] = dataclasses.field(default_factory=lambda: dict(net_arch=[256, 256]))
    common: dict[str, Any] = dataclasses.field(
        default_factory=lambda: dict(batch_size=64, learning_rate=3e-4, gamma=0.99, tau=0.005, train_freq=1, gradient_steps=1)
    )


PROTOCOL = Setup()


def make_env(setup: Setup = PROTOCOL) -> gym.Env:
    import excavation_env  # noqa: F401  (registers Excavation-v0)

    return gym.make("Excavation-v0", **setup.env_kwargs)


def build(name: str, learning_starts: int, seed: int = 0, setup: Setup = PROTOCOL, **extra: Any) -> Any:
    """The model of configuration ``name`` (a new env, a buffer for ``learning_starts`` + 20k transitions)."""
    if name not in CONFIGS:
        raise ValueError(f"unknown configuration {name!r}: one of {list(CONFIGS)}")
    config = CONFIGS[name]
    kwargs: dict[str, Any] = dict(
        setup.common, buffer_size=learning_starts + 20_000, learning_starts=learning_starts, seed=seed, device="cpu"
    )
    kwargs.update(config.hyperparams)
    kwargs.update(extra)
    # a new dict per model: SB3 adds "use_sde" to the policy_kwargs it is given
    policy_kwargs = {**setup.policy_kwargs, **config.policy_kwargs}
    # a dotted name is resolved as the Zoo resolves a YAML's policy
    policy = get_class_by_name(config.policy) if isinstance(config.policy, str) and "." in config.policy else config.policy
    return config.algo(policy, make_env(setup), policy_kwargs=policy_kwargs, **kwargs)


def summary(values: list[float]) -> dict[str, Any]:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "all": values}


def time_interleaved(
    tasks: Mapping[str, Callable[[], Any]],
    repeats: int,
    after_repeat: Callable[[int, dict[str, list[float]]], Any] | None = None,
) -> dict[str, dict[str, list[float]]]:
    """
    Process CPU and wall seconds of every task per repeat, the order of the tasks alternating between repeats.

    :param tasks: The callables to time, by name
    :param repeats: Number of repeats
    :param after_repeat: Called after every repeat with its index and the CPU seconds so far (e.g. to print
        progress or to measure a latency)
    :return: ``{"cpu_s": {name: [seconds per repeat]}, "wall_s": {...}}``
    """
    names = list(tasks)
    cpu: dict[str, list[float]] = {name: [] for name in names}
    wall: dict[str, list[float]] = {name: [] for name in names}
    for rep in range(repeats):
        for name in names if rep % 2 == 0 else reversed(names):
            start_wall, start_cpu = time.perf_counter(), time.process_time()
            tasks[name]()
            cpu[name].append(time.process_time() - start_cpu)
            wall[name].append(time.perf_counter() - start_wall)
        if after_repeat is not None:
            after_repeat(rep, cpu)
    return {"cpu_s": cpu, "wall_s": wall}


def paired_ratio(numerator: list[float], denominator: list[float]) -> dict[str, Any]:
    """The per-repeat ratios of two tasks' times (paired: the same repeat), summarized."""
    return summary([n / d for n, d in zip(numerator, denominator, strict=True)])


def flops_per_step(model: Any, steps: int = 4) -> float:
    """FLOP of matrix products and convolutions per ``learn()`` step (forward and backward, acting included)."""
    counter = FlopCounterMode(display=False)
    with counter:
        model.learn(steps, reset_num_timesteps=False)
    return counter.get_total_flops() / steps


def trained(name: str, learning_starts: int, setup: Setup = PROTOCOL, **extra: Any) -> Any:
    """A model of ``name`` filled past ``learning_starts`` and warmed up by 10 gradient steps (``extra``: to :func:`build`)."""
    model = build(name, learning_starts, setup=setup, **extra)
    model.learn(learning_starts + 2)
    model.learn(10, reset_num_timesteps=False)
    return model


def comparisons(names: list[str]) -> list[tuple[str, str]]:
    """The pairs ``(X, Y)`` whose speed ratio ``X / Y`` is reported (see the module docstring)."""
    pairs = []
    for name in names:
        config = CONFIGS[name]
        if config.algo is QtOpt:
            for base in BASELINES:
                separate_base = f"{base}_separate"
                ref = separate_base if config.shared is not None and separate_base in names else base
                if ref in names:
                    pairs.append((name, ref))
        for other in (config.shared, config.variant_of):
            if other is not None and other in names:
                pairs.append((name, other))
    return pairs


def timing(names: list[str], repeats: int, steps: int, learning_starts: int) -> dict[str, Any]:
    models = {name: trained(name, learning_starts) for name in names}
    gflop = {name: flops_per_step(model) / 1e9 for name, model in models.items()}
    print("GFLOP per step: " + ", ".join(f"{name} {value:.3f}" for name, value in gflop.items()), flush=True)

    def report(rep: int, cpu: dict[str, list[float]]) -> None:
        print(f"repeat {rep}, CPU ms/step: " + ", ".join(f"{n} {1e3 * cpu[n][-1] / steps:.1f}" for n in names), flush=True)

    tasks = {name: functools.partial(model.learn, steps, reset_num_timesteps=False) for name, model in models.items()}
    times = time_interleaved(tasks, repeats, after_repeat=report)
    per_step: dict[str, dict[str, Any]] = {
        name: {
            "cpu_ms_per_step": summary([1e3 * t / steps for t in times["cpu_s"][name]]),
            "steps_per_s": summary([steps / t for t in times["wall_s"][name]]),
            "gflop_per_step": gflop[name],
        }
        for name in names
    }
    print(f"\nmedian [min, max] over {repeats} repeats of {steps} steps, {th.get_num_threads()} torch thread(s):")
    for name, t in per_step.items():
        c, w = t["cpu_ms_per_step"], t["steps_per_s"]
        print(
            f"  {name:28s} {c['median']:6.1f} [{c['min']:.1f}, {c['max']:.1f}] CPU ms/step  "
            f"{w['median']:6.2f} steps/s (wall)  {t['gflop_per_step']:.3f} GFLOP/step  "
            f"{t['gflop_per_step'] / c['median'] * 1e3:5.1f} GFLOP/s"
        )
    ratios = {}
    print("speed ratio X / Y = CPU time of Y / CPU time of X, paired per repeat: median [min, max]")
    print("FLOP bound = FLOP(Y) / FLOP(X); separate / shared: goal = 1 / (1 / bound + 0.10)")
    for x, y in comparisons(names):
        ratio = paired_ratio(times["cpu_s"][y], times["cpu_s"][x])
        bound = gflop[y] / gflop[x]
        goal = GOALS.get((x, y))
        if CONFIGS[x].shared == y:
            # time(X) <= (flop ratio + 10 %) time(Y)  <=>  speed ratio >= 1 / (1 / bound + 0.10)
            goal = 1 / (1 / bound + SEPARATE_OVERHEAD)
        met = None if goal is None else ratio["median"] >= goal
        ratios[f"{x}/{y}"] = {"cpu": ratio, "flop_bound": bound, "goal": goal, "met": met}
        status = "" if goal is None else f"  goal >= {goal:.2f}: {'met' if met else 'NOT met'}"
        if CONFIGS[x].shared == y:
            # the form: cost (CPU time) ratio separate / shared against the FLOP ratio plus 10 %
            cost = paired_ratio(times["cpu_s"][x], times["cpu_s"][y])
            ratios[f"{x}/{y}"]["cost"] = cost
            status += (
                f"; cost ratio {cost['median']:.2f} [{cost['min']:.2f}, {cost['max']:.2f}], FLOP ratio {1 / bound:.2f}, "
                f"limit {1 / bound + SEPARATE_OVERHEAD:.2f}"
            )
        print(
            f"  {x + ' / ' + y:52s} {ratio['median']:.2f} [{ratio['min']:.2f}, {ratio['max']:.2f}]  "
            f"FLOP bound {bound:.2f}{status}"
        )
    return {"per_step": per_step, "ratios": ratios, "repeats": repeats, "steps": steps}


def whole_run(
    names: list[str],
    repeats: int,
    steps: int,
    learning_starts: int,
    buffer_size: int,
    eval_episodes: int,
    write: Callable[[dict[str, Any]], None],
) -> dict[str, Any]:
    """
    CPU seconds per environment step of the whole ``learn()`` loop and per deterministic evaluation episode.

    Every model is trained past ``learning_starts`` with a buffer of ``buffer_size`` (the run's); exploration is
    then at its final rate (QtOpt: ``exploration_final_eps``, so nearly every action is a CEM search; TD3 and SAC
    explore at the same cost throughout). Each repeat times ``learn(steps)`` of every model,
    ``eval_episodes`` episodes of SB3's ``evaluate_policy`` (``model.predict(deterministic=True)``, the env's
    reset included) on a separate env, and one env reset, all interleaved by :func:`time_interleaved`.
    ``write`` gets the result so far after every repeat.

    The evaluation env has ``min_fill=0``, so that every episode runs the full 40 steps as a trained policy's
    does (an untrained policy's episodes end after 1-2 steps); the cost of a step does not depend on it. The
    training env is the protocol's: its episodes are as short as the young model makes them, so the training
    figure includes a reset every few steps (``train_episodes``), more than later in a run; with the reset's
    cost (``cpu_s_per_reset``) the figure for longer episodes follows.
    """
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from excavation_env import MAX_EPISODE_STEPS

    models = {name: trained(name, learning_starts, buffer_size=buffer_size) for name in names}
    full_episodes = dataclasses.replace(PROTOCOL, env_kwargs={**PROTOCOL.env_kwargs, "min_fill": 0.0})
    eval_envs = {name: Monitor(make_env(full_episodes)) for name in names}
    for env in eval_envs.values():
        env.reset(seed=10_000)  # later resets continue this env's own RNG
    reset_env = make_env()
    reset_env.reset(seed=20_000)
    lengths: dict[str, list[int]] = {name: [] for name in names}
    episodes: dict[str, list[int]] = {name: [] for name in names}

    def train(name: str) -> None:
        before = models[name]._episode_num
        models[name].learn(steps, reset_num_timesteps=False)
        episodes[name].append(models[name]._episode_num - before)

    def evaluate(name: str) -> None:
        _, episode_lengths = evaluate_policy(
            models[name], eval_envs[name], n_eval_episodes=eval_episodes, deterministic=True, return_episode_rewards=True
        )
        lengths[name].extend(episode_lengths)  # type: ignore[arg-type]

    # both kinds of task in one interleaved loop, so that they see the same moments of the machine
    tasks: dict[str, Callable[[], Any]] = {
        **{f"train {name}": functools.partial(train, name) for name in names},
        **{f"eval {name}": functools.partial(evaluate, name) for name in names},
        "reset": reset_env.reset,
    }
    result: dict[str, Any] = {}

    def after_repeat(rep: int, cpu: dict[str, list[float]]) -> None:
        result.update(
            {
                name: {
                    "cpu_s_per_env_step": summary([t / steps for t in cpu[f"train {name}"]]),
                    "cpu_s_per_eval_episode": summary([t / eval_episodes for t in cpu[f"eval {name}"]]),
                    # the same with one reset per 40-step episode instead of the measured resets (paired per repeat)
                    "cpu_s_per_env_step_at_full_episodes": summary(
                        [
                            t / steps - reset * (n / steps - 1 / MAX_EPISODE_STEPS)
                            for t, n, reset in zip(cpu[f"train {name}"], episodes[name], cpu["reset"], strict=True)
                        ]
                    ),
                    "eval_episode_lengths": lengths[name],
                    "train_episodes": episodes[name],
                }
                for name in names
            }
        )
        result["cpu_s_per_reset"] = summary(cpu["reset"])
        print(
            f"repeat {rep}: "
            + ", ".join(
                f"{n} {r['cpu_s_per_env_step']['all'][-1]:.3f} s/step {r['cpu_s_per_eval_episode']['all'][-1]:.2f} s/episode"
                for n, r in result.items()
                if n in names
            ),
            flush=True,
        )
        write({"per_config": result, "repeats_done": rep + 1, "steps": steps, "eval_episodes": eval_episodes})

    time_interleaved(tasks, repeats, after_repeat=after_repeat)
    print(
        f"\nmedian [min, max] over {repeats} repeats: {steps} training steps each (after learning_starts, exploration at its "
        f"final rate), {eval_episodes} deterministic evaluation episode(s) each, {th.get_num_threads()} torch thread(s)"
    )
    print(
        f"  {'config':28s} {'CPU s per env step':>24s} {'(at 40-step episodes)':>24s} {'CPU s per eval episode':>24s}"
        "  training episodes per step"
    )
    for name in names:
        r = result[name]
        t, f, e = r["cpu_s_per_env_step"], r["cpu_s_per_env_step_at_full_episodes"], r["cpu_s_per_eval_episode"]
        per_step = sum(r["train_episodes"]) / (steps * repeats)
        print(
            f"  {name:28s} {t['median']:.4f} [{t['min']:.4f}, {t['max']:.4f}] {f['median']:.4f} [{f['min']:.4f}, "
            f"{f['max']:.4f}] {e['median']:.3f} [{e['min']:.3f}, {e['max']:.3f}]  {per_step:.2f}"
        )
    reset = result["cpu_s_per_reset"]
    print(f"  one env reset: {reset['median']:.4f} [{reset['min']:.4f}, {reset['max']:.4f}] CPU s")
    return {"per_config": result, "repeats_done": repeats, "steps": steps, "eval_episodes": eval_episodes}


class StageTimer:
    """Exclusive CPU time per stage: wrapped callables and ``region`` blocks, nested ones subtracted."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[list[Any]] = []  # [stage, start, time of nested stages]

    @contextlib.contextmanager
    def region(self, stage: str) -> Iterator[None]:
        frame: list[Any] = [stage, time.process_time(), 0.0]
        self._stack.append(frame)
        try:
            yield
        finally:
            self._stack.pop()
            elapsed = time.process_time() - frame[1]
            self.totals[stage] += elapsed - frame[2]
            self.calls[stage] += 1
            if self._stack:
                self._stack[-1][2] += elapsed

    def wrap(self, stage: str, func: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            with self.region(stage):
                return func(*args, **kwargs)

        return wrapper


def instrument(model: Any, timer: StageTimer) -> None:
    """Wrap the stages of ``model``'s loop (instance attributes, so other models stay untouched)."""
    from sb3_qtopt.qtopt import qtopt as qtopt_module

    model.train = timer.wrap("gradient step: other (forward passes, losses, bookkeeping)", model.train)
    model.predict = timer.wrap("acting (predict)", model.predict)
    env = model.get_env()
    env.step_wait = timer.wrap("env step (VecEnv)", env.step_wait)
    model.replay_buffer.add = timer.wrap("replay buffer add", model.replay_buffer.add)
    model.replay_buffer.sample = timer.wrap("replay buffer sample", model.replay_buffer.sample)
    model.logger.dump = timer.wrap("logging (logger.dump)", model.logger.dump)
    optimizers = [model.critic.optimizer] + ([model.actor.optimizer] if hasattr(model, "actor") else [])
    for optimizer in optimizers:
        optimizer.step = timer.wrap("optimizer step (Adam)", optimizer.step)
    if isinstance(model, QtOpt):
        # The record_function regions of QtOpt.train become timed regions
        # record_function is a class: mypy rejects assigning a function to it
        qtopt_module.record_function = lambda name: timer.region(f"QtOpt.train region {name}")  # type: ignore[assignment,misc]


@contextlib.contextmanager
def global_stages(timer: StageTimer) -> Iterator[None]:
    """Stages reached through module functions: backward passes and soft updates."""
    import stable_baselines3.sac.sac as sac_module
    import stable_baselines3.td3.td3 as td3_module

    from sb3_qtopt.qtopt import qtopt as qtopt_module

    saved = (th.Tensor.backward, th.autograd.grad, qtopt_module.polyak_update, td3_module.polyak_update)
    th.Tensor.backward = timer.wrap("backward passes (autograd)", th.Tensor.backward)  # type: ignore[method-assign]
    th.autograd.grad = timer.wrap("backward passes (autograd)", th.autograd.grad)
    soft = timer.wrap("soft target update (polyak_update)", qtopt_module.polyak_update)
    qtopt_module.polyak_update = td3_module.polyak_update = sac_module.polyak_update = soft  # type: ignore[assignment]
    try:
        yield
    finally:
        th.Tensor.backward, th.autograd.grad, qtopt_module.polyak_update, td3_module.polyak_update = saved  # type: ignore[method-assign]
        sac_module.polyak_update = saved[2]


def evaluation_ms(model: Any) -> float:
    """CPU ms of one TaskEvalCallback evaluation as in the protocol (10 episodes, 20 Q states)."""
    import tempfile

    from sb3_qtopt.experiments.callbacks import TaskEvalCallback

    with tempfile.TemporaryDirectory() as log_dir:
        callback = TaskEvalCallback(eval_freq=10**9, n_eval_episodes=10, n_q_states=20, log_path=log_dir)
        callback.init_callback(model)
        start = time.process_time()
        callback._evaluate()
        return 1e3 * (time.process_time() - start)


def breakdown(names: list[str], steps: int, learning_starts: int) -> dict[str, Any]:
    results: dict[str, Any] = {}
    for name in names:
        model = trained(name, learning_starts)
        timer = StageTimer()
        instrument(model, timer)
        with global_stages(timer):
            start = time.process_time()
            with timer.region("SB3 loop: other (collect_rollouts, callbacks, schedules)"):
                model.learn(steps, reset_num_timesteps=False)
            total = 1e3 * (time.process_time() - start) / steps
        stages = {stage: 1e3 * t / steps for stage, t in sorted(timer.totals.items(), key=lambda kv: -kv[1])}
        try:
            eval_ms = evaluation_ms(model)
        except Exception as error:  # the evaluation needs the experiments package
            print(f"{name}: evaluation not timed ({error!r})", file=sys.stderr)
            eval_ms = float("nan")
        results[name] = {
            "cpu_ms_per_step": total,
            "stages_ms_per_step": stages,
            "evaluation_cpu_ms": eval_ms,
            "evaluation_ms_per_step_at_eval_freq_2500": eval_ms / 2500,
        }
        print(
            f"== {name}: {total:.1f} CPU ms per step (learn), one evaluation {eval_ms:.0f} CPU ms "
            f"({eval_ms / 2500:.2f} ms per step at eval_freq 2500)"
        )
        for stage, ms in stages.items():
            print(f"  {stage:66s} {ms:7.2f} ms {100 * ms / total:5.1f} %")
    return results


def head_chunks(repeats: int, learning_starts: int) -> dict[str, Any]:
    """CPU ms per CEM-head call (64 states x 64 candidates) by chunk size, interleaved; bit-identity checked."""
    model = trained("qtopt_maxmin_cat", learning_starts)
    batch = PROTOCOL.common["batch_size"]
    data = model.replay_buffer.sample(batch)
    critic = model.critic_target
    candidates = th.rand(batch, 64, 3, generator=th.Generator().manual_seed(0)) * 2 - 1
    heads: dict[str, SplitQHead] = {}
    with th.no_grad():
        features = critic_features(critic, preprocess_critic_obs(critic, data.next_observations))
        for chunk_elements in (1 << 16, 1 << 17, 1 << 18, 1 << 19, 1 << 20, 1 << 22):
            for indices in ((0, 1), (0,)):
                head = SplitQHead(critic, features, indices)
                head.CHUNK_ELEMENTS = chunk_elements
                states = max(1, chunk_elements // (len(indices) * 256 * 64))
                heads[f"{len(indices)} critic(s), chunk {chunk_elements * 4 >> 10} KB = {states} states"] = head
        reference = {n_q: SplitQHead(critic, features, tuple(range(n_q)))(candidates) for n_q in (1, 2)}
        identical = all(th.equal(head(candidates), reference[len(head.q_nets)]) for head in heads.values())
        times = time_interleaved({label: functools.partial(head, candidates) for label, head in heads.items()}, repeats)
    results: dict[str, Any] = {"bit_identical_to_default": identical, "cpu_ms_per_call": {}}
    print(f"CEM head, {batch} states x 64 candidates; all chunk sizes bit-identical: {identical}")
    for label, values in times["cpu_s"].items():
        results["cpu_ms_per_call"][label] = summary([1e3 * v for v in values])
        ms = results["cpu_ms_per_call"][label]
        print(f"  {label:44s} {ms['median']:6.2f} [{ms['min']:.2f}, {ms['max']:.2f}] CPU ms")
    return results


def gemm_rate(repeats: int) -> dict[str, Any]:
    """GFLOP/s of the CEM head's hidden-layer ``baddbmm`` (one critic, one chunk of 16 states x 64 candidates)."""
    generator = th.Generator().manual_seed(0)
    hidden, columns = 256, 16 * 64
    weight = th.randn(1, hidden, hidden, generator=generator)
    bias = th.randn(1, hidden, 1, generator=generator)
    x = th.randn(1, hidden, columns, generator=generator).relu_()
    times = time_interleaved({"baddbmm": functools.partial(th.baddbmm, bias, weight, x)}, repeats)
    rates = [2 * hidden * hidden * columns / t / 1e9 for t in times["cpu_s"]["baddbmm"]]
    result = {"gflop_per_s": summary(rates), "shape": [hidden, hidden, columns]}
    print(
        f"CEM head GEMM (256 x 256) @ (256 x {columns}): median {statistics.median(rates):.1f}, max {max(rates):.1f} GFLOP/s"
    )
    return result


def write_section(output: str, section: str, payload: dict[str, Any]) -> None:
    """Write ``payload`` as ``section`` of the JSON file ``output``, keeping its other sections."""
    results: dict[str, Any] = {}
    if os.path.exists(output):
        with open(output) as f:
            results = json.load(f)
    results[section] = payload
    os.makedirs(os.path.dirname(output) or ".", exist_ok=True)
    with open(output, "w") as f:
        json.dump(results, f, indent=2, default=str)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--steps", type=int, default=20, help="timed steps per repeat and configuration")
    parser.add_argument("--learning-starts", type=int, default=200)
    parser.add_argument(
        "--algos", nargs="+", choices=list(CONFIGS), metavar="NAME", help="default: DEFAULT_ALGOS (WHOLE_RUN_ALGOS)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the protocol uses 1)")
    parser.add_argument("--breakdown", action="store_true", help="CPU time per stage of the loop instead")
    parser.add_argument("--head-chunks", action="store_true", help="time the CEM head by chunk size instead")
    parser.add_argument("--gemm-rate", action="store_true", help="time the CEM head's GEMM alone instead")
    parser.add_argument("--whole-run", action="store_true", help="CPU s per env step and per evaluation episode instead")
    parser.add_argument("--buffer-size", type=int, default=37_500, help="--whole-run: the replay buffer (the run's)")
    parser.add_argument("--eval-episodes", type=int, default=2, help="--whole-run: evaluation episodes per repeat")
    parser.add_argument("--output", default="benchmarks/speed/results/protocol_speed.json")
    parser.add_argument("--section", help="name of the result's section in --output (default: the mode's)")
    args = parser.parse_args()
    if args.algos is None:
        args.algos = WHOLE_RUN_ALGOS if args.whole_run else DEFAULT_ALGOS
    th.set_num_threads(args.threads)
    machine = {
        "python": platform.python_version(),
        "torch": th.__version__,
        "threads": th.get_num_threads(),
        "cpu": platform.processor() or platform.machine(),
        "load_average_start": os.getloadavg(),
    }
    setup = dataclasses.asdict(PROTOCOL)
    configs = {name: {**dataclasses.asdict(CONFIGS[name]), "algo": CONFIGS[name].algo.__name__} for name in args.algos}

    def write(section: str, result: dict[str, Any]) -> None:
        machine["load_average_end"] = os.getloadavg()
        payload = {"setup": setup, "configs": configs, "machine": machine, "args": vars(args), **result}
        write_section(args.output, args.section or section, payload)

    if args.gemm_rate:
        section, result = "gemm_rate", gemm_rate(args.repeats)
    elif args.head_chunks:
        section, result = "head_chunks", head_chunks(args.repeats, args.learning_starts)
    elif args.breakdown:
        section, result = "breakdown", breakdown(args.algos, args.steps, args.learning_starts)
    elif args.whole_run:
        section = "whole_run"
        result = whole_run(
            args.algos,
            args.repeats,
            args.steps,
            args.learning_starts,
            args.buffer_size,
            args.eval_episodes,
            write=functools.partial(write, section),
        )
    else:
        section, result = "timings", timing(args.algos, args.repeats, args.steps, args.learning_starts)
    write(section, result)
    print(f"load average {machine['load_average_start']} -> {machine['load_average_end']}")


if __name__ == "__main__":
    main()
